//! The outbox's task: sends the history file's unacknowledged records to the fleet, one signed
//! batch at a time, and removes them from the file once the fleet's signed acknowledgement of
//! that batch comes back. It only moves messages: [`Outbox`] decides.

use super::command::SiteKey;
use super::history::{fit, open_ack, Outbox, MAX_BATCH_BYTES, MAX_BATCH_RECORDS};
use super::Topics;
use crate::history::outbox::{OutboxFile, Pending};
use crate::history::HistoryError;
use crate::mqtt::Mqtt;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use tokio::sync::Notify;
use tokio_util::sync::CancellationToken;

/// What the outbox needs of the history: its file, and the writer's word after each commit.
pub(crate) struct HistoryFile {
    pub(crate) path: PathBuf,
    pub(crate) committed: Arc<Notify>,
}

/// Starts the outbox of `history` for `robot`, until `shutdown`.
pub(crate) fn spawn(
    history: HistoryFile,
    topics: Topics,
    robot: String,
    key: SiteKey,
    mqtt: &Mqtt,
    shutdown: CancellationToken,
) -> Result<tokio::task::JoinHandle<()>, HistoryError> {
    let file = OutboxFile::open(&history.path)?;
    match file.backlog() {
        Ok(0) => {}
        Ok(n) => tracing::info!(records = n, "history: records wait for the fleet"),
        Err(e) => tracing::warn!("history: cannot count the outbox: {e}"),
    }
    let session = mqtt.session(
        "site-history",
        vec![topics.history_ack.clone()],
        shutdown.child_token(),
    );
    Ok(tokio::spawn(run(
        file,
        history.committed,
        topics,
        robot,
        key,
        session,
        shutdown,
    )))
}

async fn run(
    file: OutboxFile,
    committed: Arc<Notify>,
    topics: Topics,
    robot: String,
    key: SiteKey,
    mut session: crate::mqtt::MqttSession,
    shutdown: CancellationToken,
) {
    let origin = file.origin().to_owned();
    let mut outbox = Outbox::new(&origin);
    let file = Arc::new(Mutex::new(file));
    let began = tokio::time::Instant::now();
    // Whether the file may hold records not sent yet.
    let mut more = true;
    loop {
        let now = began.elapsed();
        let up = *session.subscribed.borrow();
        if up && more && outbox.may_send(now) {
            match read(&file).await {
                Ok(pending) if pending.is_empty() => more = false,
                Ok(pending) => {
                    let pending = fit(pending, &origin, &robot, &key);
                    let batch = outbox.send(pending, nonce(), now, rand::random());
                    let sealed = batch.seal(&robot, &key);
                    match serde_json::to_vec(&sealed) {
                        Ok(json) => {
                            session
                                .publisher
                                .publish_reliably(&topics.history, json, false);
                        }
                        Err(e) => tracing::warn!("history: cannot encode a batch: {e}"),
                    }
                }
                Err(e) => {
                    tracing::warn!("history: cannot read the outbox: {e}");
                    // Tried again after the wait a batch would have had.
                    outbox.send(Pending::default(), nonce(), now, rand::random());
                }
            }
        }
        let wake = outbox.wake_at().filter(|_| up && more);
        let again = async {
            match wake {
                Some(at) => tokio::time::sleep_until(began + at).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = committed.notified() => more = true,
            _ = again => {}
            changed = session.subscribed.changed() => {
                if changed.is_err() {
                    break;
                }
                if *session.subscribed.borrow_and_update() {
                    outbox.reconnected();
                    more = true;
                }
            }
            message = session.messages.recv() => {
                let Some(message) = message else { break };
                let ack = match open_ack(&message.payload, &robot, &key) {
                    Ok(ack) => ack,
                    Err(why) => {
                        tracing::warn!(%why, "history: an acknowledgement ignored");
                        continue;
                    }
                };
                let Some(acked) = outbox.acked(&ack) else {
                    tracing::debug!("history: an acknowledgement of another batch ignored");
                    continue;
                };
                let file = file.clone();
                let removed = tokio::task::spawn_blocking(move || {
                    file.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .remove(&acked.runs, &acked.events)
                })
                .await;
                match removed {
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => tracing::warn!("history: cannot empty the outbox: {e}"),
                    Err(e) => tracing::warn!("history: the outbox failed: {e}"),
                }
                more = true;
            }
        }
    }
}

/// The next batch, read off the async workers.
async fn read(file: &Arc<Mutex<OutboxFile>>) -> Result<Pending, HistoryError> {
    let file = file.clone();
    tokio::task::spawn_blocking(move || {
        file.lock()
            .unwrap_or_else(|e| e.into_inner())
            .pending(MAX_BATCH_RECORDS, MAX_BATCH_BYTES)
    })
    .await
    .map_err(|e| HistoryError::BadRecord(format!("the outbox's reader failed: {e}")))?
}

/// A fresh nonce: 96 random bits in hex.
fn nonce() -> String {
    let bytes: [u8; 12] = rand::random();
    crate::hex::encode(&bytes)
}

//! A gateway on a site: several robots, each with its own gateway, meeting on one broker.
//!
//! Under `ddr/<site>/<robot>/` the gateway says it is there (`presence`: `online`, retained,
//! and `offline` by its last will when it vanishes, or plainly when it stops), publishes its
//! state (`state`, retained, by the task that publishes the gateway's own state topic), and
//! takes START and STOP on `command`. A command is obeyed only when signed with the site's key,
//! for this robot, on time and never seen before ([`command::Verifier`]); the gateway then
//! applies its own rules (R-Start, the conditions) and answers on `answer` with the request id,
//! whether it was accepted, and why not. Commands that fail the check get no answer: whoever
//! sent them has no business being told.
//!
//! With its history on, the gateway also sends every run (once ended) and every event to the
//! fleet on `history`, until the fleet acknowledges them on `history-ack` ([`outbox`]).
//!
//! Without `[site]` none of this runs, and a gateway keeps to itself as before.
//!
//! # Layout
//! - [`config`]: the `[site]` table (a leaf: the configuration imports it).
//! - [`command`]: the signed commands and their verifier, pure.
//! - [`history`]: the signed batches of runs and events, their acknowledgements and the
//!   outbox's decisions, pure.
//! - [`outbox`]: the task that sends the history file's outbox to the fleet.
//! - this file: the key's file and the task.

pub(crate) mod command;
pub(crate) mod config;
pub(crate) mod history;
pub(crate) mod outbox;

pub use command::{Answer, Order, SignedAnswer, SiteCommand, SiteKey};
pub use config::SiteConfig;

use crate::app::AppHandle;
use crate::app::{StartError, StopError};
use crate::mqtt::Mqtt;
use command::Verifier;
use rumqttc::{LastWill, QoS};
use shared::api::ErrorCode;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The topics of one robot on a site.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topics {
    pub presence: String,
    pub state: String,
    pub command: String,
    pub answer: String,
    /// The gateway's signed batches of runs and events, for the fleet.
    pub history: String,
    /// The fleet's signed acknowledgements of them.
    pub history_ack: String,
}

impl Topics {
    pub fn new(site: &str, robot: &str) -> Topics {
        let base = config::topic_base(site, robot);
        Topics {
            presence: format!("{base}/presence"),
            state: format!("{base}/state"),
            command: format!("{base}/command"),
            answer: format!("{base}/answer"),
            history: format!("{base}/history"),
            history_ack: format!("{base}/history-ack"),
        }
    }
}

/// Why a site cannot be joined.
#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    #[error("the site key {path}: {problem}")]
    Key { path: PathBuf, problem: String },
    #[error("the history's outbox: {0}")]
    Outbox(#[from] crate::history::HistoryError),
}

/// The site's key from `path`: made (64 random letters and digits, 0600) when there is no file,
/// to be copied to the fleet and the other gateways.
pub fn load_or_create_key(path: &Path) -> Result<SiteKey, SiteError> {
    let err = |problem: String| SiteError::Key {
        path: path.to_owned(),
        problem,
    };
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            use rand::distributions::{Alphanumeric, DistString};
            let fresh = Alphanumeric.sample_string(&mut rand::rngs::OsRng, 64);
            crate::files::write_atomic(path, fresh.as_bytes(), crate::files::Access::Private)
                .map_err(|e| err(e.to_string()))?;
            tracing::warn!(file = %path.display(), "made the site's key: copy it to the fleet and to every gateway of the site");
            fresh.into_bytes()
        }
        Err(e) => return Err(err(e.to_string())),
    };
    let trimmed = bytes.trim_ascii_end();
    SiteKey::new(trimmed).ok_or_else(|| err(format!("at least {} bytes", command::MIN_KEY)))
}

/// How soon after a connection `online` is said once more: a clustered broker whose node has
/// just died may acknowledge a retained message it could not store (NATS does, while its
/// streams elect new leaders), and the retained presence would stay `offline`.
const PRESENCE_RECHECK: Duration = Duration::from_secs(5);

/// How often `online` is said again while connected, for the same reason, later.
const PRESENCE_EVERY: Duration = Duration::from_secs(60);

/// How long the last presence may wait for the broker at the end.
const LAST_WAIT: Duration = Duration::from_secs(2);

/// Joins the site `config` names on `mqtt`: the state topic, the presence-and-commands task,
/// and with a `history` file the outbox. All end at `shutdown`, the presence saying `offline`
/// first.
pub(crate) fn spawn(
    config: &SiteConfig,
    state_topic: &str,
    mqtt: &Mqtt,
    app: AppHandle,
    history: Option<outbox::HistoryFile>,
    shutdown: CancellationToken,
) -> Result<Vec<tokio::task::JoinHandle<()>>, SiteError> {
    let key = load_or_create_key(&config.key_file)?;
    let robot = config.robot_name();
    let topics = Topics::new(&config.name, &robot);
    tracing::info!(site = %config.name, %robot, "joining the site");
    let mut tasks = Vec::new();
    // The gateway's own state topic is the site's unless it was set elsewhere by hand.
    if state_topic != topics.state {
        tasks.push(crate::observers::spawn_state_topic(
            mqtt,
            topics.state.clone(),
            app.clone(),
            shutdown.clone(),
        ));
    }
    if let Some(history) = history {
        tasks.push(outbox::spawn(
            history,
            topics.clone(),
            robot.clone(),
            load_or_create_key(&config.key_file)?,
            mqtt,
            shutdown.clone(),
        )?);
    }
    let verifier = Verifier::new(key, &robot, config.command_window_ms);
    // The answers' key: the verifier keeps its own copy.
    let key = load_or_create_key(&config.key_file)?;
    let presence = tokio::spawn(run(
        topics,
        robot,
        key,
        verifier,
        mqtt.clone(),
        app,
        shutdown,
    ));
    tasks.push(presence);
    Ok(tasks)
}

async fn run(
    topics: Topics,
    robot: String,
    key: SiteKey,
    mut verifier: Verifier,
    mqtt: Mqtt,
    app: AppHandle,
    shutdown: CancellationToken,
) {
    let will = LastWill::new(&topics.presence, "offline", QoS::AtLeastOnce, true);
    let end = CancellationToken::new();
    let mut session = mqtt.session_with_will(
        "site",
        vec![topics.command.clone()],
        Some(will),
        end.clone(),
    );
    let _end = end.drop_guard();
    // When to say `online` again while connected (never, while not).
    let mut again: Option<tokio::time::Instant> = None;
    loop {
        let say_again = async {
            match again {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shutdown.cancelled() => break,
            ready = session.subscribed.changed() => {
                if ready.is_err() {
                    break;
                }
                // Online once commands can reach it, on every connection: the broker may have
                // lost what was retained.
                if *session.subscribed.borrow_and_update() {
                    session.publisher.publish_reliably(&topics.presence, "online", true);
                    again = Some(tokio::time::Instant::now() + PRESENCE_RECHECK);
                } else {
                    again = None;
                }
            }
            _ = say_again => {
                session.publisher.publish_reliably(&topics.presence, "online", true);
                again = Some(tokio::time::Instant::now() + PRESENCE_EVERY);
            }
            message = session.messages.recv() => {
                let Some(message) = message else { break };
                let command = match verifier.verify(&message.payload, crate::clock::wall_now_ms()) {
                    Ok(command) => command,
                    Err(why) => {
                        tracing::warn!(%why, "a site command ignored");
                        continue;
                    }
                };
                let answer = obey(&app, &command).await;
                match serde_json::to_vec(&answer.sign(&robot, &key)) {
                    Ok(json) => {
                        session.publisher.publish_reliably(&topics.answer, json, false);
                    }
                    Err(e) => tracing::warn!("cannot encode an answer: {e}"),
                }
            }
        }
    }
    // Said plainly rather than left to the last will, which comes only after the keep-alive.
    if session.publisher.is_connected() {
        let before = *session.acknowledged.borrow();
        let sent = session
            .publisher
            .publish_reliably(&topics.presence, "offline", true);
        session
            .acknowledged_by(before + u64::from(sent), LAST_WAIT)
            .await;
    }
}

/// Carries out a command that passed the check, by the gateway's own rules.
async fn obey(app: &AppHandle, command: &SiteCommand) -> Answer {
    let refusal = match command.order {
        Order::Start => app.start(&command.user).await.err().map(|e| {
            let (error, refusals) = match &e {
                StartError::AlreadyRunning => (ErrorCode::AlreadyRunning, Vec::new()),
                StartError::Refused(why) => (ErrorCode::Refused, why.clone()),
                StartError::Unavailable => (ErrorCode::Unavailable, Vec::new()),
            };
            (e.reason(), error, refusals)
        }),
        Order::Stop => app.stop(&command.user).await.err().map(|e| {
            let error = match e {
                StopError::NotRunning => ErrorCode::NotRunning,
                StopError::Unavailable => ErrorCode::Unavailable,
            };
            (e.to_string(), error, Vec::new())
        }),
    };
    let accepted = refusal.is_none();
    let (reason, error, refusals) = match refusal {
        Some((reason, error, refusals)) => (Some(reason), Some(error), refusals),
        None => (None, None, Vec::new()),
    };
    tracing::info!(
        request = %command.request,
        order = ?command.order,
        user = %crate::web::users::for_log(&command.user),
        accepted,
        "site command"
    );
    Answer {
        request: command.request.clone(),
        order: command.order,
        accepted,
        reason,
        error,
        refusals,
    }
}

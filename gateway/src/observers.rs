//! Tasks that watch the application's published state and tell the world outside: the run
//! counter behind `GET /metrics` and the retained state topic. They sit above [`crate::app`]:
//! the supervisor knows nothing of them.

use crate::app::{AppHandle, LAST_WORDS};
use crate::mqtt::Mqtt;
use shared::state::Phase;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Counts every run that ends, once, from the published state.
pub(crate) fn spawn_run_counter(
    app: AppHandle,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    crate::metrics::handle();
    let mut watch = app.watch();
    drop(app);
    tokio::spawn(async move {
        // The start of the last run counted: a run is known by when it started.
        let mut counted: Option<Option<u64>> = None;
        loop {
            {
                let published = watch.borrow_and_update();
                let run = &published.state.run;
                if run.phase == Phase::Ended && counted != Some(run.started_at_ms) {
                    counted = Some(run.started_at_ms);
                    if let Some(reason) = &run.reason {
                        metrics::counter!(crate::metrics::RUNS, "outcome" => crate::metrics::outcome(reason)).increment(1);
                    }
                    metrics::counter!(crate::metrics::ACTIONS).increment(run.actions);
                    metrics::counter!(crate::metrics::BUMPS).increment(run.bumps);
                }
            }
            tokio::select! {
                _ = shutdown.cancelled() => break,
                gone = watch.changed() => if gone.is_err() { break },
            }
        }
    })
}

/// How often the state topic may carry a new state: what a fleet's viewers wait at most for a
/// change, beside the fleet's own frame interval, while a robot is busy.
const STATE_INTERVAL: Duration = Duration::from_millis(100);

/// How long the state topic's last publication, at shutdown, may wait for the broker.
const LAST_STATE_WAIT: Duration = Duration::from_secs(2);

/// Publishes the state, retained, on `topic` for other consumers: only ever the latest. At most
/// one publication is in flight: the next waits for the broker's acknowledgement, and the state
/// is read only when it is sent, so a broker that stalls gets one stale state, never a queue of
/// them, and a reconnection gets the current state once. It ends after the application, with
/// its final state published (for at most [`LAST_STATE_WAIT`]).
pub(crate) fn spawn_state_topic(
    mqtt: &Mqtt,
    topic: String,
    app: AppHandle,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    // Its own end, after the last state is out.
    let session_end = CancellationToken::new();
    let session = mqtt.session("state", Vec::new(), session_end.clone());
    tokio::spawn(async move {
        // The whole session, not only the fields used: it ends when its receiver is dropped.
        let mut session = session;
        let mut watch = app.watch();
        drop(app);
        // The state has changed since it was last published on this connection.
        let mut dirty = true;
        // The acknowledgement count that marks the publication in flight as taken.
        let mut in_flight: Option<u64> = None;
        let mut next_at = tokio::time::Instant::now();
        // Set once the application has ended: the time to stop waiting for the broker.
        let mut last_by: Option<tokio::time::Instant> = None;
        let mut hard_by: Option<tokio::time::Instant> = None;
        loop {
            let connected = session.publisher.is_connected();
            if let Some(by) = last_by {
                let done = !dirty && in_flight.is_none();
                if done || !connected || tokio::time::Instant::now() >= by {
                    if !done {
                        tracing::warn!("the final state may not have reached the broker");
                    }
                    break;
                }
            }
            let now = tokio::time::Instant::now();
            if connected && dirty && in_flight.is_none() && now >= next_at {
                let published = watch.borrow_and_update().clone();
                match serde_json::to_vec(&published.state) {
                    Ok(json) => {
                        let acknowledged = *session.acknowledged.borrow();
                        if session.publisher.publish_reliably(&topic, json, true) {
                            in_flight = Some(acknowledged + 1);
                            dirty = false;
                            next_at = now + STATE_INTERVAL;
                        } else {
                            tracing::debug!("state not published");
                        }
                    }
                    Err(e) => {
                        tracing::warn!("cannot encode the state: {e}");
                        dirty = false;
                    }
                }
            }
            let wait_turn = dirty && in_flight.is_none() && connected && now < next_at;
            tokio::select! {
                changed = watch.changed(), if last_by.is_none() => {
                    dirty = true;
                    if changed.is_err() {
                        // The application has ended; its final state goes out last.
                        last_by = Some(tokio::time::Instant::now() + LAST_STATE_WAIT);
                    }
                }
                up = session.connected.changed() => {
                    if up.is_err() {
                        break;
                    }
                    // A new connection is a clean session: nothing of the old one is in
                    // flight, and the broker may have lost the retained state.
                    in_flight = None;
                    dirty = true;
                }
                acked = session.acknowledged.changed() => {
                    if acked.is_err() {
                        break;
                    }
                    let count = *session.acknowledged.borrow_and_update();
                    if in_flight.is_some_and(|wanted| count >= wanted) {
                        in_flight = None;
                    }
                }
                _ = tokio::time::sleep_until(next_at), if wait_turn => {}
                _ = tokio::time::sleep_until(last_by.unwrap_or(now)), if last_by.is_some() => {}
                // Should the application not end, the shutdown still ends this.
                _ = shutdown.cancelled(), if hard_by.is_none() => {
                    hard_by = Some(tokio::time::Instant::now() + LAST_WORDS);
                }
                _ = tokio::time::sleep_until(hard_by.unwrap_or(now)), if hard_by.is_some() => break,
            }
        }
        session_end.cancel();
    })
}

//! The fleet's side of the site's history: takes each gateway's signed batches off
//! `ddr/<site>/+/history`, keeps them in PostgreSQL, and acknowledges each batch, signed, once
//! it is committed. With the database away it goes on serving the live site but acknowledges
//! nothing, so the gateways keep their backlogs, and it reconnects with backoff; a batch sent
//! again after an acknowledgement was lost is kept once.

use super::postgres::{DatabaseError, SiteDatabase};
use crate::history::outbox::{SentEvent, SentRun};
use crate::mqtt::Mqtt;
use crate::site::history::{open_batch, Batch};
use crate::site::{SiteKey, Topics};
use shared::Backoff;
use std::time::Duration;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// The waits between attempts to reach the database.
const RECONNECT_MIN: Duration = Duration::from_millis(250);
const RECONNECT_MAX: Duration = Duration::from_secs(30);

/// How often old runs and events are deleted (real time).
const PRUNE_EVERY: Duration = Duration::from_secs(24 * 3600);

/// The longest text kept from a gateway (an event's line, a reason, a name).
const MAX_TEXT: usize = 4096;

/// The longest map or path kept.
const MAX_BLOB: usize = 256 * 1024;

/// Follows the site's history on `mqtt` into the database at `url` until `shutdown`.
pub(crate) fn spawn(
    site: &str,
    key: SiteKey,
    url: String,
    keep_days: u32,
    database: Option<SiteDatabase>,
    mqtt: &Mqtt,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    let session = mqtt.session(
        "fleet-history",
        vec![format!("ddr/{site}/+/history")],
        shutdown.child_token(),
    );
    tokio::spawn(run(
        site.to_owned(),
        key,
        url,
        keep_days,
        database,
        session,
        shutdown,
    ))
}

#[allow(clippy::too_many_arguments)]
async fn run(
    site: String,
    key: SiteKey,
    url: String,
    keep_days: u32,
    mut database: Option<SiteDatabase>,
    mut session: crate::mqtt::MqttSession,
    shutdown: CancellationToken,
) {
    let mut backoff = Backoff::new(RECONNECT_MIN, RECONNECT_MAX);
    let mut retry_at = Instant::now();
    let keep = Duration::from_secs(u64::from(keep_days) * 24 * 3600);
    let mut prune = tokio::time::interval(PRUNE_EVERY);
    prune.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        if database.as_ref().is_some_and(SiteDatabase::is_closed) {
            tracing::warn!(
                "the site's history database went away: nothing is acknowledged until it is back"
            );
            database = None;
        }
        let reconnect = async {
            match database {
                Some(_) => std::future::pending().await,
                None => tokio::time::sleep_until(retry_at).await,
            }
        };
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = reconnect => {
                match SiteDatabase::connect(&url).await {
                    Ok(db) => {
                        tracing::info!(attempts = backoff.attempts(), "the site's history database is back");
                        backoff.reset();
                        database = Some(db);
                        // What fell out of keep_days while it was away goes now.
                        prune.reset_immediately();
                    }
                    Err(e) => {
                        let wait = backoff.next_wait(rand::random());
                        tracing::warn!("cannot reach the site's history database (again in {wait:?}): {e}");
                        retry_at = Instant::now() + wait;
                    }
                }
            }
            _ = prune.tick() => {
                if let Some(db) = &mut database {
                    let before = crate::clock::wall_now_ms().saturating_sub(crate::clock::millis(keep));
                    match db.prune(i64::try_from(before).unwrap_or(0)).await {
                        Ok((0, 0)) => {}
                        Ok((runs, events)) => tracing::info!(runs, events, "the site's history: deleted what is older than {keep_days} days"),
                        Err(e) => tracing::warn!("the site's history: cannot prune: {e}"),
                    }
                }
            }
            message = session.messages.recv() => {
                let Some(message) = message else { break };
                let Some(robot) = robot_of(&site, &message.topic) else {
                    tracing::debug!(topic = %message.topic.chars().take(200).collect::<String>(), "not a robot's history");
                    continue;
                };
                let batch = match open_batch(&message.payload, robot, &key) {
                    Ok(batch) => batch,
                    Err(why) => {
                        tracing::warn!(%robot, %why, "a history batch ignored");
                        continue;
                    }
                };
                let Some(db) = &mut database else {
                    tracing::debug!(%robot, "no database: a history batch left for later");
                    continue;
                };
                match keep_batch(db, robot, &batch).await {
                    Ok(()) => {
                        let ack = batch.ack().seal(robot, &key);
                        match serde_json::to_vec(&ack) {
                            Ok(json) => {
                                let topic = Topics::new(&site, robot).history_ack;
                                session.publisher.publish_reliably(&topic, json, false);
                            }
                            Err(e) => tracing::warn!("cannot encode an acknowledgement: {e}"),
                        }
                    }
                    Err(e) => {
                        tracing::warn!(%robot, "a history batch not kept (it will come again): {e}");
                        if e.is_closed() {
                            database = None;
                            retry_at = Instant::now();
                        }
                    }
                }
            }
        }
    }
}

/// Keeps what `batch` holds that is fit to keep; what is not is dropped with a log line (its
/// robot signed it: sending it again would change nothing).
async fn keep_batch(
    db: &mut SiteDatabase,
    robot: &str,
    batch: &Batch,
) -> Result<(), DatabaseError> {
    let (runs, events) = checked(batch);
    let dropped = batch.runs.len() + batch.events.len() - runs.len() - events.len();
    if dropped > 0 {
        tracing::warn!(%robot, dropped, "history records that cannot be kept were dropped");
    }
    db.insert(robot, &batch.origin, &runs, &events).await
}

/// The robot whose history `topic` is, on `site`.
fn robot_of<'a>(site: &str, topic: &'a str) -> Option<&'a str> {
    let robot = topic
        .strip_prefix("ddr/")?
        .strip_prefix(site)?
        .strip_prefix('/')?
        .strip_suffix("/history")?;
    crate::site::config::is_topic_name(robot).then_some(robot)
}

/// The records of `batch` fit to keep: texts of sane length without NUL (which PostgreSQL
/// refuses, and a batch it refused would come back for ever), maps that parse, paths that
/// read, times and counts not below zero. Pure.
pub(crate) fn checked(batch: &Batch) -> (Vec<SentRun>, Vec<SentEvent>) {
    if !valid_origin(&batch.origin) {
        return (Vec::new(), Vec::new());
    }
    let runs = batch.runs.iter().filter(|r| run_ok(r)).cloned().collect();
    let events = batch
        .events
        .iter()
        .filter(|e| e.id > 0 && e.wall_ms >= 0 && e.gateway_ms >= 0 && text_ok(&e.text))
        .cloned()
        .collect();
    (runs, events)
}

fn valid_origin(origin: &str) -> bool {
    (1..=64).contains(&origin.len()) && origin.bytes().all(|b| b.is_ascii_hexdigit())
}

fn text_ok(text: &str) -> bool {
    text.len() <= MAX_TEXT && !text.contains('\0')
}

fn run_ok(run: &SentRun) -> bool {
    let texts = [
        Some(&run.started_by),
        run.outcome.as_ref(),
        run.reason.as_ref(),
    ];
    run.id > 0
        && run.started_ms >= 0
        && run.ended_ms.is_none_or(|ms| ms >= 0)
        && run.actions >= 0
        && run.bumps >= 0
        && texts.into_iter().flatten().all(|t| text_ok(t))
        && run.path.len() <= MAX_BLOB
        && crate::history::sqlite::decode_path(&run.path).is_ok()
        && run
            .map
            .as_ref()
            .is_none_or(|m| m.len() <= MAX_BLOB && shared::mapfile::parse(m).is_ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(id: i64) -> SentRun {
        SentRun {
            id,
            started_by: "ada".into(),
            started_ms: 1,
            started_offset: 0,
            ended_ms: Some(2),
            ended_offset: Some(0),
            outcome: Some("completed".into()),
            reason: Some("done".into()),
            actions: 3,
            bumps: 0,
            tiles_cleaned: 1,
            tiles_reachable: 1,
            duration_ms: Some(1),
            map: None,
            path: "0,0N 0,0E".into(),
        }
    }

    fn event(id: i64, text: &str) -> SentEvent {
        SentEvent {
            id,
            wall_ms: 1,
            wall_offset: 0,
            gateway_ms: 1,
            warning: false,
            text: text.into(),
            run: None,
        }
    }

    #[test]
    fn attack_records_the_database_would_refuse_are_dropped_not_kept_for_ever() {
        let mut bad_path = run(2);
        bad_path.path = "north".into();
        let mut bad_map = run(3);
        bad_map.map = Some("not a map".into());
        let mut nul = run(4);
        nul.started_by = "a\0b".into();
        let batch = Batch {
            origin: "0123abcd".into(),
            nonce: "n".into(),
            runs: vec![run(1), bad_path, bad_map, nul],
            events: vec![
                event(1, "fine"),
                event(2, "nul \0 inside"),
                event(3, &"x".repeat(MAX_TEXT + 1)),
                event(-4, "negative id"),
            ],
        };
        let (runs, events) = checked(&batch);
        assert_eq!(runs, [run(1)]);
        assert_eq!(events, [event(1, "fine")]);
        let elsewhere = Batch {
            origin: "../../etc".into(),
            ..batch
        };
        assert_eq!(checked(&elsewhere), (Vec::new(), Vec::new()));
    }

    #[test]
    fn only_a_robots_own_history_topic_names_it() {
        assert_eq!(
            robot_of("home", "ddr/home/kitchen/history"),
            Some("kitchen")
        );
        for other in [
            "ddr/home/kitchen/state",
            "ddr/away/kitchen/history",
            "ddr/home/a/b/history",
            "ddr/home//history",
            "ddr/home/+/history",
        ] {
            assert_eq!(robot_of("home", other), None, "{other}");
        }
    }
}

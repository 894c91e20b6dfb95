//! The outbox's side in the file: the records a gateway on a site has not had acknowledged by
//! its fleet, read in bounded batches, and removed once the fleet has them.
//!
//! The writer puts each event, and each run as it ends, in the `outbox` table in the same
//! transaction that writes it ([`super::sqlite::SqliteStore::open_with`]), so a record is in
//! the outbox exactly when it is in the file, across restarts and kills. Records go out as the
//! file holds them, each with the file's id and the file's origin: the fleet keeps one copy per
//! (robot, origin, id), so a record sent twice is kept once.

use super::sqlite::{KIND_EVENT, KIND_RUN};
use super::HistoryError;
use rusqlite::{params, Connection, OpenFlags, Row};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;

/// A run as it travels to the fleet: the row as the gateway keeps it.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SentRun {
    /// The gateway's id of the run.
    pub id: i64,
    pub started_by: String,
    /// Wall-clock ms since the Unix epoch, and the local offset then (seconds east).
    pub started_ms: i64,
    pub started_offset: i32,
    pub ended_ms: Option<i64>,
    pub ended_offset: Option<i32>,
    pub outcome: Option<String>,
    pub reason: Option<String>,
    pub actions: i64,
    pub bumps: i64,
    pub tiles_cleaned: u32,
    pub tiles_reachable: u32,
    pub duration_ms: Option<i64>,
    /// The map in the saved map's text format.
    pub map: Option<String>,
    /// The path as compact text (`x,yH` per pose).
    pub path: String,
}

/// An event as it travels to the fleet.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SentEvent {
    /// The gateway's id of the event.
    pub id: i64,
    pub wall_ms: i64,
    pub wall_offset: i32,
    pub gateway_ms: i64,
    pub warning: bool,
    pub text: String,
    /// The gateway's id of the run it belongs to.
    pub run: Option<i64>,
}

/// What the outbox holds, or one batch of it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pending {
    pub runs: Vec<SentRun>,
    pub events: Vec<SentEvent>,
}

impl Pending {
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty() && self.events.is_empty()
    }
}

/// The most runs in one batch: a run carries its map and path.
const MAX_RUNS: usize = 16;

/// What one record costs in a batch besides its text, in bytes (field names, numbers).
const RECORD_OVERHEAD: usize = 320;

/// How long a statement waits for the writer's lock.
const BUSY: Duration = Duration::from_secs(5);

/// The outbox of one history file, on a connection of its own.
#[derive(Debug)]
pub struct OutboxFile {
    conn: Connection,
    origin: String,
}

impl OutboxFile {
    /// Opens the outbox of `path`, which [`super::sqlite::SqliteStore::open_with`] has created
    /// and migrated.
    pub fn open(path: &Path) -> Result<OutboxFile, HistoryError> {
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        conn.busy_timeout(BUSY)?;
        let origin: String =
            conn.query_row("SELECT value FROM meta WHERE key = 'origin'", [], |row| {
                row.get(0)
            })?;
        Ok(OutboxFile { conn, origin })
    }

    /// The file's origin: a random name given when the outbox was made.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// How many records wait for the fleet.
    pub fn backlog(&self) -> Result<u64, HistoryError> {
        let n: i64 = self
            .conn
            .query_row("SELECT COUNT(*) FROM outbox", [], |row| row.get(0))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    /// The oldest records waiting, at most `max_records` and about `max_bytes` of text (always
    /// at least one record when any waits; a run too big for a batch goes without its path,
    /// then without its map, and says so in the log).
    pub fn pending(&self, max_records: usize, max_bytes: usize) -> Result<Pending, HistoryError> {
        let mut batch = Pending::default();
        let mut bytes = 0;
        let limit = |n: usize| i64::try_from(n).unwrap_or(i64::MAX);
        let mut runs = self.conn.prepare_cached(
            "SELECT r.id, r.started_by, r.started_ms, r.started_offset, r.ended_ms,
                r.ended_offset, r.outcome, r.reason, r.actions, r.bumps, r.tiles_cleaned,
                r.tiles_reachable, r.duration_ms, r.map, r.path
             FROM outbox o JOIN runs r ON r.id = o.id
             WHERE o.kind = ?1 ORDER BY o.id LIMIT ?2",
        )?;
        for run in runs.query_map(
            params![KIND_RUN, limit(MAX_RUNS.min(max_records))],
            sent_run,
        )? {
            let run = fit(run?, max_bytes);
            let size = run_size(&run);
            if !batch.runs.is_empty() && bytes + size > max_bytes {
                break;
            }
            bytes += size;
            batch.runs.push(run);
        }
        let room = max_records.saturating_sub(batch.runs.len());
        if room == 0 || bytes >= max_bytes {
            return Ok(batch);
        }
        let mut events = self.conn.prepare_cached(
            "SELECT e.id, e.wall_ms, e.wall_offset, e.gateway_ms, e.warning, e.text, e.run_id
             FROM outbox o JOIN events e ON e.id = o.id
             WHERE o.kind = ?1 ORDER BY o.id LIMIT ?2",
        )?;
        for event in events.query_map(params![KIND_EVENT, limit(room)], sent_event)? {
            let event = event?;
            let size = RECORD_OVERHEAD + event.text.len();
            if !batch.is_empty() && bytes + size > max_bytes {
                break;
            }
            bytes += size;
            batch.events.push(event);
        }
        Ok(batch)
    }

    /// Removes the records the fleet has acknowledged from the outbox, in one transaction; how
    /// many were there.
    pub fn remove(&mut self, runs: &[i64], events: &[i64]) -> Result<usize, HistoryError> {
        let tx = self.conn.transaction()?;
        let mut removed = 0;
        {
            let mut delete = tx.prepare_cached("DELETE FROM outbox WHERE kind = ?1 AND id = ?2")?;
            for id in runs {
                removed += delete.execute(params![KIND_RUN, id])?;
            }
            for id in events {
                removed += delete.execute(params![KIND_EVENT, id])?;
            }
        }
        tx.commit()?;
        Ok(removed)
    }
}

fn sent_run(row: &Row<'_>) -> rusqlite::Result<SentRun> {
    Ok(SentRun {
        id: row.get(0)?,
        started_by: row.get(1)?,
        started_ms: row.get(2)?,
        started_offset: row.get(3)?,
        ended_ms: row.get(4)?,
        ended_offset: row.get(5)?,
        outcome: row.get(6)?,
        reason: row.get(7)?,
        actions: row.get(8)?,
        bumps: row.get(9)?,
        tiles_cleaned: row.get(10)?,
        tiles_reachable: row.get(11)?,
        duration_ms: row.get(12)?,
        map: row.get(13)?,
        path: row.get(14)?,
    })
}

fn sent_event(row: &Row<'_>) -> rusqlite::Result<SentEvent> {
    Ok(SentEvent {
        id: row.get(0)?,
        wall_ms: row.get(1)?,
        wall_offset: row.get(2)?,
        gateway_ms: row.get(3)?,
        warning: row.get(4)?,
        text: row.get(5)?,
        run: row.get(6)?,
    })
}

/// What a run costs in a batch, about.
fn run_size(run: &SentRun) -> usize {
    RECORD_OVERHEAD
        + run.started_by.len()
        + run.reason.as_ref().map_or(0, String::len)
        + run.map.as_ref().map_or(0, String::len)
        + run.path.len()
}

/// `run`, made to fit in `max_bytes`: a path too long to travel is left behind first, then
/// the map. Pure.
fn fit(mut run: SentRun, max_bytes: usize) -> SentRun {
    if run_size(&run) > max_bytes && !run.path.is_empty() {
        tracing::warn!(
            run = run.id,
            bytes = run.path.len(),
            "history: a run's path is too long to send to the fleet; it goes without"
        );
        run.path.clear();
    }
    if run_size(&run) > max_bytes && run.map.is_some() {
        tracing::warn!(
            run = run.id,
            "history: a run's map is too big to send to the fleet; it goes without"
        );
        run.map = None;
    }
    run
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::history::sqlite::SqliteStore;
    use crate::history::{HistoryStore, Record};
    use shared::state::{Level, LogEntry};

    fn entry(wall_ms: u64) -> Record {
        Record::Event(LogEntry {
            at_ms: wall_ms,
            wall_ms,
            level: Level::Info,
            text: format!("event at {wall_ms}"),
        })
    }

    #[test]
    fn only_a_store_with_an_outbox_fills_it_and_acknowledged_records_leave_it() {
        let dir = tempfile::tempdir().unwrap();
        let alone = dir.path().join("alone.sqlite3");
        let mut store = SqliteStore::open(&alone).unwrap();
        store.append(&[entry(1), entry(2)]).unwrap();
        assert!(
            OutboxFile::open(&alone).is_err(),
            "a file without a site has no outbox"
        );

        let path = dir.path().join("site.sqlite3");
        let mut store = SqliteStore::open_with(&path, true).unwrap();
        store
            .append(&[
                Record::RunStarted {
                    by: "ada".into(),
                    wall_ms: 1,
                },
                entry(2),
                entry(3),
            ])
            .unwrap();
        let mut outbox = OutboxFile::open(&path).unwrap();
        assert_eq!(outbox.origin().len(), 16);
        // The run going is not sent until it ends; its events are.
        let batch = outbox.pending(100, 1 << 16).unwrap();
        assert!(batch.runs.is_empty());
        assert_eq!(batch.events.len(), 2);
        assert_eq!(batch.events[0].run, Some(1));
        // Bounded by count and by size, never empty while something waits.
        assert_eq!(outbox.pending(1, 1 << 16).unwrap().events.len(), 1);
        assert_eq!(outbox.pending(100, 1).unwrap().events.len(), 1);
        let ids: Vec<i64> = batch.events.iter().map(|e| e.id).collect();
        assert_eq!(outbox.remove(&[], &ids).unwrap(), 2);
        assert_eq!(outbox.remove(&[], &ids).unwrap(), 0, "a repeat is harmless");
        assert!(outbox.pending(100, 1 << 16).unwrap().is_empty());
        // Killed mid-run: at the next start the run is closed as interrupted and goes out.
        drop(store);
        let _store = SqliteStore::open_with(&path, true).unwrap();
        let batch = outbox.pending(100, 1 << 16).unwrap();
        assert_eq!(batch.runs.len(), 1);
        assert_eq!(batch.runs[0].outcome.as_deref(), Some("interrupted"));
    }

    #[test]
    fn a_run_too_big_for_a_batch_travels_without_its_path() {
        let run = SentRun {
            id: 1,
            started_by: "ada".into(),
            started_ms: 0,
            started_offset: 0,
            ended_ms: Some(1),
            ended_offset: Some(0),
            outcome: Some("completed".into()),
            reason: None,
            actions: 0,
            bumps: 0,
            tiles_cleaned: 0,
            tiles_reachable: 0,
            duration_ms: Some(1),
            map: Some("m".repeat(100)),
            path: "0,0N ".repeat(1000),
        };
        let fitted = fit(run.clone(), 1_000);
        assert!(fitted.path.is_empty());
        assert_eq!(fitted.map, run.map);
        assert_eq!(fit(run.clone(), 100).map, None);
        assert_eq!(fit(run.clone(), 1 << 20), run);
    }
}

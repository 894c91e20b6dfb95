//! The history in one SQLite file: the bundled library, so nothing needs installing.
//!
//! The schema is versioned with `PRAGMA user_version` and migrated at start, one transaction
//! per step. Before anything is written the file is looked at read-only: a version newer than
//! [`SCHEMA_VERSION`], or a file SQLite cannot read, is refused and the file left as it was.
//! WAL with `synchronous = NORMAL`: a commit is in the log once it returns, so a killed
//! gateway loses nothing committed (a power cut may lose the last commits, never the file).
//!
//! Times are kept as wall-clock ms since the Unix epoch with the local time zone's offset at
//! that moment, and given out as RFC 3339. A run's path is compact text, `x,yH` per pose
//! (`0,0N 0,0E 1,0E`), its map the saved map's text format with every tile state.

use super::store::{count, page};
use super::{FinishedRun, HistoryError, HistoryReader, HistoryStore, Pruned, Record};
use chrono::{FixedOffset, Local, Offset, SecondsFormat, TimeZone};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, Row};
use shared::api::{EventsPage, HistoryEvent, RunDetail, RunSummary, RunsPage};
use shared::state::{Level, LogEntry};
use shared::{Heading, Pose};
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

/// The schema, one step per version: version `n` is the first `n` steps applied.
const MIGRATIONS: &[&str] = &[
    // 1: runs and events.
    "CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        started_by TEXT NOT NULL,
        started_ms INTEGER NOT NULL,
        started_offset INTEGER NOT NULL,
        ended_ms INTEGER,
        ended_offset INTEGER,
        outcome TEXT,
        reason TEXT,
        actions INTEGER NOT NULL DEFAULT 0,
        bumps INTEGER NOT NULL DEFAULT 0,
        tiles_cleaned INTEGER NOT NULL DEFAULT 0,
        tiles_reachable INTEGER NOT NULL DEFAULT 0,
        duration_ms INTEGER,
        map TEXT,
        path TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX runs_started ON runs (started_ms);
    CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        wall_ms INTEGER NOT NULL,
        wall_offset INTEGER NOT NULL,
        gateway_ms INTEGER NOT NULL,
        warning INTEGER NOT NULL,
        text TEXT NOT NULL,
        run_id INTEGER
    );
    CREATE INDEX events_wall ON events (wall_ms);
    CREATE INDEX events_run ON events (run_id) WHERE run_id IS NOT NULL;",
    // 2: the outbox of a gateway on a site (the records its fleet has not acknowledged), and
    // the file's origin, a random name that keeps its ids apart from those of a file made
    // anew.
    "CREATE TABLE outbox (
        kind INTEGER NOT NULL,
        id INTEGER NOT NULL,
        PRIMARY KEY (kind, id)
    ) WITHOUT ROWID;
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    INSERT INTO meta (key, value) VALUES ('origin', lower(hex(randomblob(8))));",
];

/// The outbox's `kind` of a run.
pub(crate) const KIND_RUN: i64 = 0;
/// The outbox's `kind` of an event.
pub(crate) const KIND_EVENT: i64 = 1;

/// The schema version this gateway writes.
pub(crate) const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// The version a gateway without a site needs: it has no outbox, so its file is not migrated
/// past it (and a gateway that predates the outbox can still read it).
const WITHOUT_OUTBOX: i64 = 1;

/// How long a statement waits for the other connection's lock.
const BUSY: Duration = Duration::from_secs(5);

/// The outcome of a run the gateway stopped without ending (killed, power cut).
pub(crate) const INTERRUPTED: &str = "interrupted";

/// The write side: one connection, owned by the writer task.
pub struct SqliteStore {
    conn: Connection,
    /// The run going: the events written meanwhile are its.
    open_run: Option<i64>,
    /// Whether each event, and each run as it ends, goes into the outbox for the fleet.
    outbox: bool,
}

impl SqliteStore {
    /// Opens `path`, creating it and its folder if need be, and migrates it to
    /// [`SCHEMA_VERSION`]. Runs that never ended (the gateway was killed) are closed as
    /// [`INTERRUPTED`].
    pub fn open(path: &Path) -> Result<SqliteStore, HistoryError> {
        Self::open_with(path, false)
    }

    /// [`SqliteStore::open`] for a gateway on a site when `outbox`: every event written, and
    /// every run as it ends, is also put in the outbox until the fleet has it.
    pub fn open_with(path: &Path, outbox: bool) -> Result<SqliteStore, HistoryError> {
        inspect(path)?;
        // Created 0600 in a 0700 folder before SQLite opens it: SQLite gives the -wal and -shm
        // files the database's own permissions. An older file is made 0600 too.
        let private = |source| HistoryError::Folder {
            path: path.to_owned(),
            source,
        };
        drop(crate::files::open_private(path).map_err(private)?);
        // Its folder is the gateway's data folder (the saved map's too): nobody else's.
        if let Some(folder) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            crate::files::make_private_dir(folder).map_err(private)?;
        }
        for suffix in ["-wal", "-shm"] {
            let mut side = path.as_os_str().to_owned();
            side.push(suffix);
            crate::files::make_private(Path::new(&side)).map_err(private)?;
        }
        let corrupt = |e: rusqlite::Error| corrupt(path, e);
        let mut conn = Connection::open(path).map_err(corrupt)?;
        conn.busy_timeout(BUSY)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(corrupt)?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        migrate(
            &mut conn,
            path,
            if outbox {
                SCHEMA_VERSION
            } else {
                WITHOUT_OUTBOX
            },
        )?;
        if outbox {
            conn.execute(
                "INSERT OR IGNORE INTO outbox (kind, id)
                 SELECT ?1, id FROM runs WHERE ended_ms IS NULL",
                [KIND_RUN],
            )?;
        }
        let interrupted = conn.execute(
            "UPDATE runs SET outcome = ?1, reason = 'the gateway stopped during the run',
                ended_ms = COALESCE(
                    (SELECT MAX(wall_ms) FROM events WHERE run_id = runs.id), started_ms),
                ended_offset = started_offset,
                duration_ms = (SELECT MAX(gateway_ms) - MIN(gateway_ms)
                    FROM events WHERE run_id = runs.id)
             WHERE ended_ms IS NULL",
            [INTERRUPTED],
        )?;
        if interrupted > 0 {
            tracing::warn!("history: {interrupted} run(s) had no end (the gateway stopped during them): kept as interrupted");
        }
        Ok(SqliteStore {
            conn,
            open_run: None,
            outbox,
        })
    }
}

/// Looks at an existing file without changing it: refuses a newer schema and a file SQLite
/// cannot read.
fn inspect(path: &Path) -> Result<(), HistoryError> {
    if !path.exists() {
        return Ok(());
    }
    let corrupt = |e: rusqlite::Error| corrupt(path, e);
    let conn =
        Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(corrupt)?;
    conn.busy_timeout(BUSY)?;
    let found: i64 = conn
        .query_row("PRAGMA user_version", [], |row| row.get(0))
        .map_err(corrupt)?;
    if found > SCHEMA_VERSION {
        return Err(HistoryError::TooNew {
            path: path.to_owned(),
            found,
            known: SCHEMA_VERSION,
        });
    }
    let check: String = conn
        .query_row("PRAGMA quick_check", [], |row| row.get(0))
        .map_err(corrupt)?;
    if check != "ok" {
        return Err(HistoryError::Corrupt {
            path: path.to_owned(),
            problem: check,
        });
    }
    Ok(())
}

fn corrupt(path: &Path, e: rusqlite::Error) -> HistoryError {
    HistoryError::Corrupt {
        path: path.to_owned(),
        problem: e.to_string(),
    }
}

/// Migrates the file to version `target` at least (it may be newer, up to [`SCHEMA_VERSION`]).
fn migrate(conn: &mut Connection, path: &Path, target: i64) -> Result<(), HistoryError> {
    let found: i64 = conn.query_row("PRAGMA user_version", [], |row| row.get(0))?;
    if found > SCHEMA_VERSION {
        return Err(HistoryError::TooNew {
            path: path.to_owned(),
            found,
            known: SCHEMA_VERSION,
        });
    }
    let steps = MIGRATIONS.iter().take(target.max(0) as usize);
    for (done, step) in steps.enumerate().skip(found.max(0) as usize) {
        let tx = conn.transaction()?;
        tx.execute_batch(step)?;
        tx.pragma_update(None, "user_version", done as i64 + 1)?;
        tx.commit()?;
        tracing::info!("history: {} at schema version {}", path.display(), done + 1);
    }
    Ok(())
}

impl HistoryStore for SqliteStore {
    fn append(&mut self, records: &[Record]) -> Result<(), HistoryError> {
        let tx = self.conn.transaction()?;
        let mut open_run = self.open_run;
        for record in records {
            match record {
                Record::RunStarted { by, wall_ms } => {
                    if let Some(id) = open_run {
                        // Its end was dropped: it cannot stay "going" for ever, and it ends
                        // with its last event, as a run the gateway never ended.
                        tx.prepare_cached(
                            "UPDATE runs SET outcome = ?2, reason = 'its end was not recorded',
                                ended_ms = COALESCE(
                                    (SELECT MAX(wall_ms) FROM events WHERE run_id = runs.id),
                                    started_ms),
                                ended_offset = started_offset
                             WHERE id = ?1 AND ended_ms IS NULL",
                        )?
                        .execute(params![id, INTERRUPTED])?;
                        if self.outbox {
                            to_outbox(&tx, KIND_RUN, id)?;
                        }
                    }
                    tx.prepare_cached(
                        "INSERT INTO runs (started_by, started_ms, started_offset)
                         VALUES (?1, ?2, ?3)",
                    )?
                    .execute(params![
                        by,
                        int(*wall_ms),
                        offset_at(*wall_ms)
                    ])?;
                    open_run = Some(tx.last_insert_rowid());
                }
                Record::Event(entry) => {
                    tx.prepare_cached(
                        "INSERT INTO events (wall_ms, wall_offset, gateway_ms, warning, text,
                            run_id)
                         VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                    )?
                    .execute(params![
                        int(entry.wall_ms),
                        offset_at(entry.wall_ms),
                        int(entry.at_ms),
                        entry.level == Level::Warning,
                        entry.text,
                        open_run
                    ])?;
                    if self.outbox {
                        to_outbox(&tx, KIND_EVENT, tx.last_insert_rowid())?;
                    }
                }
                Record::RunMoved { poses } => {
                    if let Some(id) = open_run {
                        tx.prepare_cached(
                            "UPDATE runs SET path = CASE path WHEN '' THEN ?2
                                ELSE path || ' ' || ?2 END
                             WHERE id = ?1 AND ended_ms IS NULL",
                        )?
                        .execute(params![id, encode_path(poses)])?;
                    }
                }
                Record::RunEnded(run) => {
                    let id = open_run.take();
                    let id = write_end(&tx, id, run)?;
                    if self.outbox {
                        to_outbox(&tx, KIND_RUN, id)?;
                    }
                }
            }
        }
        tx.commit()?;
        self.open_run = open_run;
        Ok(())
    }

    fn prune(&mut self, before_ms: u64) -> Result<Pruned, HistoryError> {
        let tx = self.conn.transaction()?;
        if self.outbox {
            // What is deleted will never be sent: its place in the outbox goes with it.
            tx.execute(
                "DELETE FROM outbox WHERE kind = ?1
                    AND id IN (SELECT id FROM events WHERE wall_ms < ?2)",
                params![KIND_EVENT, int(before_ms)],
            )?;
            tx.execute(
                "DELETE FROM outbox WHERE kind = ?1
                    AND id IN (SELECT id FROM runs WHERE started_ms < ?2 AND id IS NOT ?3)",
                params![KIND_RUN, int(before_ms), self.open_run],
            )?;
        }
        let events = tx.execute("DELETE FROM events WHERE wall_ms < ?1", [int(before_ms)])?;
        let runs = tx.execute(
            "DELETE FROM runs WHERE started_ms < ?1 AND id IS NOT ?2",
            params![int(before_ms), self.open_run],
        )?;
        tx.commit()?;
        Ok(Pruned { runs, events })
    }
}

/// Puts record `id` of `kind` in the outbox (once: a second time changes nothing).
fn to_outbox(tx: &rusqlite::Transaction<'_>, kind: i64, id: i64) -> Result<(), HistoryError> {
    tx.prepare_cached("INSERT OR IGNORE INTO outbox (kind, id) VALUES (?1, ?2)")?
        .execute(params![kind, id])?;
    Ok(())
}

/// Writes a run's end: onto its row when its start was written (`id`), else the whole run.
/// The run's id.
fn write_end(
    tx: &rusqlite::Transaction<'_>,
    id: Option<i64>,
    run: &FinishedRun,
) -> Result<i64, HistoryError> {
    let (outcome, reason) = (outcome(&run.reason), run.reason.to_string());
    let (map, path) = (shared::mapfile::render(&run.map), encode_path(&run.path));
    let (started, ended) = (int(run.started_ms), int(run.ended_ms));
    let (started_offset, ended_offset) = (offset_at(run.started_ms), offset_at(run.ended_ms));
    let (actions, bumps, duration) = (int(run.actions), int(run.bumps), int(run.duration_ms));
    let values = params![
        id,
        run.started_by,
        started,
        started_offset,
        ended,
        ended_offset,
        outcome,
        reason,
        actions,
        bumps,
        run.tiles_cleaned,
        run.tiles_reachable,
        duration,
        map,
        path,
    ];
    let updated = match id {
        Some(_) => tx
            .prepare_cached(
                "UPDATE runs SET started_by = ?2, started_ms = ?3, started_offset = ?4,
                    ended_ms = ?5, ended_offset = ?6, outcome = ?7, reason = ?8, actions = ?9,
                    bumps = ?10, tiles_cleaned = ?11, tiles_reachable = ?12, duration_ms = ?13,
                    map = ?14, path = ?15
                 WHERE id = ?1",
            )?
            .execute(values)?,
        None => 0,
    };
    if updated == 0 {
        tx.prepare_cached(
            "INSERT INTO runs (id, started_by, started_ms, started_offset, ended_ms,
                ended_offset, outcome, reason, actions, bumps, tiles_cleaned, tiles_reachable,
                duration_ms, map, path)
             VALUES (NULL, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
        )?
        .execute(values)?;
        return Ok(tx.last_insert_rowid());
    }
    Ok(id.unwrap_or_default())
}

/// The `kind` of an end reason, as the state's JSON says it (`completed`, `too_hot`, …).
fn outcome(reason: &shared::state::EndReason) -> String {
    serde_json::to_value(reason)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_owned))
        .unwrap_or_else(|| "unknown".into())
}

/// The read side: its own read-only connection, so reads never wait on the writer's
/// transaction (WAL lets them run side by side).
#[derive(Debug)]
pub struct SqliteReader {
    conn: Mutex<Connection>,
}

impl SqliteReader {
    /// Opens `path` to read; [`SqliteStore::open`] must have created it.
    pub fn open(path: &Path) -> Result<SqliteReader, HistoryError> {
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| corrupt(path, e))?;
        conn.busy_timeout(BUSY)?;
        Ok(SqliteReader {
            conn: Mutex::new(conn),
        })
    }

    fn with<T>(
        &self,
        read: impl FnOnce(&Connection) -> Result<T, HistoryError>,
    ) -> Result<T, HistoryError> {
        // A panic while reading leaves nothing half-done: a read changes nothing.
        let conn = self.conn.lock().unwrap_or_else(|e| e.into_inner());
        read(&conn)
    }
}

const RUN_COLUMNS: &str = "id, started_by, started_ms, started_offset, ended_ms, ended_offset,
    outcome, reason, actions, bumps, tiles_cleaned, tiles_reachable, duration_ms";

fn summary(row: &Row<'_>) -> rusqlite::Result<RunSummary> {
    let ended_ms: Option<i64> = row.get(4)?;
    let ended_offset: Option<i32> = row.get(5)?;
    Ok(RunSummary {
        id: row.get(0)?,
        robot: None,
        started_by: row.get(1)?,
        started_at: rfc3339(row.get(2)?, row.get(3)?),
        ended_at: ended_ms.map(|ms| rfc3339(ms, ended_offset.unwrap_or(0))),
        outcome: row.get(6)?,
        reason: row.get(7)?,
        actions: count(row.get(8)?),
        bumps: count(row.get(9)?),
        tiles_cleaned: row.get(10)?,
        tiles_reachable: row.get(11)?,
        duration_ms: row.get::<_, Option<i64>>(12)?.map(count),
    })
}

const EVENT_COLUMNS: &str = "id, wall_ms, wall_offset, gateway_ms, warning, text, run_id";

fn event(row: &Row<'_>) -> rusqlite::Result<HistoryEvent> {
    let wall_ms: i64 = row.get(1)?;
    let warning: bool = row.get(4)?;
    Ok(HistoryEvent {
        id: row.get(0)?,
        robot: None,
        at: rfc3339(wall_ms, row.get(2)?),
        run: row.get(6)?,
        entry: LogEntry {
            at_ms: count(row.get(3)?),
            wall_ms: count(wall_ms),
            level: if warning { Level::Warning } else { Level::Info },
            text: row.get(5)?,
        },
    })
}

impl HistoryReader for SqliteReader {
    fn runs(&self, before: Option<i64>, limit: u32) -> Result<RunsPage, HistoryError> {
        self.with(|conn| {
            let mut statement = conn.prepare_cached(&format!(
                "SELECT {RUN_COLUMNS} FROM runs WHERE id < ?1 ORDER BY id DESC LIMIT ?2"
            ))?;
            let rows = statement
                .query_map(
                    params![before.unwrap_or(i64::MAX), i64::from(limit) + 1],
                    summary,
                )?
                .collect::<Result<Vec<_>, _>>()?;
            let (runs, next_before) = page(rows, limit, |r| r.id);
            Ok(RunsPage { runs, next_before })
        })
    }

    fn run(&self, id: i64) -> Result<Option<RunDetail>, HistoryError> {
        self.with(|conn| {
            let found = conn
                .prepare_cached(&format!(
                    "SELECT {RUN_COLUMNS}, map, path FROM runs WHERE id = ?1"
                ))?
                .query_row([id], |row| {
                    Ok((
                        summary(row)?,
                        row.get::<_, Option<String>>(13)?,
                        row.get::<_, String>(14)?,
                    ))
                })
                .optional()?;
            let Some((summary, map, path)) = found else {
                return Ok(None);
            };
            let map = map
                .map(|text| shared::mapfile::parse(&text))
                .transpose()
                .map_err(|e| HistoryError::BadRecord(format!("run {id}'s map: {e}")))?;
            let path = decode_path(&path)
                .map_err(|e| HistoryError::BadRecord(format!("run {id}'s path: {e}")))?;
            Ok(Some(RunDetail { summary, map, path }))
        })
    }

    fn run_events(&self, id: i64) -> Result<Vec<HistoryEvent>, HistoryError> {
        self.with(|conn| {
            let mut statement = conn.prepare_cached(&format!(
                "SELECT {EVENT_COLUMNS} FROM events WHERE run_id = ?1 ORDER BY id"
            ))?;
            let events = statement
                .query_map([id], event)?
                .collect::<Result<Vec<_>, _>>()?;
            Ok(events)
        })
    }

    fn events(&self, before: Option<i64>, limit: u32) -> Result<EventsPage, HistoryError> {
        self.with(|conn| {
            let mut statement = conn.prepare_cached(&format!(
                "SELECT {EVENT_COLUMNS} FROM events WHERE id < ?1 ORDER BY id DESC LIMIT ?2"
            ))?;
            let rows = statement
                .query_map(
                    params![before.unwrap_or(i64::MAX), i64::from(limit) + 1],
                    event,
                )?
                .collect::<Result<Vec<_>, _>>()?;
            let (events, next_before) = page(rows, limit, |e| e.id);
            Ok(EventsPage {
                events,
                next_before,
            })
        })
    }
}

/// A value for an INTEGER column (SQLite's are signed 64-bit).
fn int(value: u64) -> i64 {
    i64::try_from(value).unwrap_or(i64::MAX)
}

/// The local time zone's offset from UTC at `wall_ms`, in seconds east.
pub(crate) fn offset_at(wall_ms: u64) -> i32 {
    Local
        .timestamp_millis_opt(int(wall_ms))
        .single()
        .map_or(0, |t| t.offset().fix().local_minus_utc())
}

/// `wall_ms` as RFC 3339 in the zone `offset` seconds east of UTC, to the millisecond.
pub(crate) fn rfc3339(wall_ms: i64, offset: i32) -> String {
    FixedOffset::east_opt(offset)
        .or_else(|| FixedOffset::east_opt(0))
        .and_then(|zone| zone.timestamp_millis_opt(wall_ms).single())
        .map(|t| t.to_rfc3339_opts(SecondsFormat::Millis, false))
        .unwrap_or_default()
}

/// A path as compact text: `x,yH` per pose, separated by spaces.
pub(crate) fn encode_path(path: &[Pose]) -> String {
    let mut text = String::with_capacity(path.len() * 5);
    for (i, pose) in path.iter().enumerate() {
        if i > 0 {
            text.push(' ');
        }
        text.push_str(&format!(
            "{},{}{}",
            pose.pos.x,
            pose.pos.y,
            pose.heading.letter()
        ));
    }
    text
}

/// Reads [`encode_path`]'s text back.
pub(crate) fn decode_path(text: &str) -> Result<Vec<Pose>, String> {
    text.split_whitespace()
        .map(|step| {
            let bad = || format!("{step:?} is not x,yH");
            let (at, heading) = step.split_at(step.len().saturating_sub(1));
            let heading = match heading {
                "N" => Heading::North,
                "E" => Heading::East,
                "S" => Heading::South,
                "W" => Heading::West,
                _ => return Err(bad()),
            };
            let (x, y) = at.split_once(',').ok_or_else(bad)?;
            let x = x.parse().map_err(|_| bad())?;
            let y = y.parse().map_err(|_| bad())?;
            Ok(Pose::new(x, y, heading))
        })
        .collect()
}

#[cfg(test)]
mod tests;

//! What the history keeps, and the two faces of a database that keeps it: [`HistoryStore`]
//! writes, [`HistoryReader`] reads.

use shared::api::{EventsPage, HistoryEvent, RunDetail, RunsPage};
use shared::state::{EndReason, LogEntry};
use shared::{Pose, TileMap};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum HistoryError {
    #[error("the history database {path} has schema version {found}, newer than this gateway knows ({known}); it was left untouched: run a newer ddr, or move the file away to start a new history")]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    #[error("the history database {path} is unreadable ({problem}); it was left untouched: move it away to start a new history")]
    Corrupt { path: PathBuf, problem: String },
    #[error("cannot create the history database {path} or its folder: {source}")]
    Folder {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the history database: {0}")]
    Database(#[from] rusqlite::Error),
    #[error("the history database holds a run that cannot be read: {0}")]
    BadRecord(String),
}

/// What the writer is asked to keep.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// A run began; the events that follow belong to it until it ends.
    RunStarted { by: String, wall_ms: u64 },
    /// A line of the event log.
    Event(LogEntry),
    /// The poses the robot took in the run going since the last of these, so a run the
    /// gateway never gets to end keeps its path so far.
    RunMoved { poses: Vec<Pose> },
    /// A run ended: all of it, so it is kept whole even when its start was not.
    RunEnded(Box<FinishedRun>),
}

/// A run as it ended.
#[derive(Clone, Debug, PartialEq)]
pub struct FinishedRun {
    pub started_by: String,
    /// Wall-clock start and end, ms since the Unix epoch.
    pub started_ms: u64,
    pub ended_ms: u64,
    pub reason: EndReason,
    pub actions: u64,
    pub bumps: u64,
    pub tiles_cleaned: u32,
    pub tiles_reachable: u32,
    /// In gateway time.
    pub duration_ms: u64,
    pub map: TileMap,
    pub path: Vec<Pose>,
}

/// How many rows a prune deleted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Pruned {
    pub(crate) runs: usize,
    pub(crate) events: usize,
}

/// The write side of a history database; owned by the writer task, which calls it off the
/// async workers.
pub trait HistoryStore: Send + 'static {
    /// Keeps `records`, in order, all or none.
    fn append(&mut self, records: &[Record]) -> Result<(), HistoryError>;
    /// Deletes the runs that started and the events that happened before `before_ms` (wall
    /// clock, ms since the Unix epoch).
    fn prune(&mut self, before_ms: u64) -> Result<Pruned, HistoryError>;
}

/// The read side, shared by the web handlers (called off the async workers).
pub trait HistoryReader: Send + Sync + std::fmt::Debug + 'static {
    /// Runs with an id below `before` (all when `None`), newest first, at most `limit`.
    fn runs(&self, before: Option<i64>, limit: u32) -> Result<RunsPage, HistoryError>;
    /// One run with its map and path.
    fn run(&self, id: i64) -> Result<Option<RunDetail>, HistoryError>;
    /// The events of run `id`, oldest first.
    fn run_events(&self, id: i64) -> Result<Vec<HistoryEvent>, HistoryError>;
    /// Events with an id below `before`, newest first, at most `limit`.
    fn events(&self, before: Option<i64>, limit: u32) -> Result<EventsPage, HistoryError>;
}

/// The first `limit` of `rows` (which holds one more when there is a next page), and the
/// cursor of the next page: how either database's page of runs or events is cut.
pub(crate) fn page<T>(
    mut rows: Vec<T>,
    limit: u32,
    id: impl Fn(&T) -> i64,
) -> (Vec<T>, Option<i64>) {
    let limit = limit as usize;
    let more = rows.len() > limit;
    rows.truncate(limit);
    let next = more.then(|| rows.last().map(&id)).flatten();
    (rows, next)
}

/// A count back from a signed 64-bit column (SQLite's INTEGER, PostgreSQL's BIGINT).
pub(crate) fn count(value: i64) -> u64 {
    u64::try_from(value).unwrap_or(0)
}

/// `wall_ms` (ms since the Unix epoch) as RFC 3339 in the local time zone, as the history
/// gives times out.
pub(crate) fn wall_time(wall_ms: u64) -> String {
    super::sqlite::rfc3339(
        i64::try_from(wall_ms).unwrap_or(i64::MAX),
        super::sqlite::offset_at(wall_ms),
    )
}

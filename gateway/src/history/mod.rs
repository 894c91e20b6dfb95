//! The history: every run and every event, kept across restarts.
//!
//! The rest of the gateway sees only this module's narrow interface: the app hands each
//! published batch of updates to a [`Recorder`], which turns them into [`Record`]s, and a
//! [`Writer`] queues those for the task that owns the database; the web layer reads through a
//! [`HistoryReader`]. The database behind them is a [`HistoryStore`] and a [`HistoryReader`];
//! today one SQLite file ([`sqlite`]), and a server database for fleets would be another pair
//! of implementations, with nothing else changed.
//!
//! Writes never wait: the queue is bounded and filled with `try_send`, so a slow or broken
//! disk costs the supervisor and the robot link nothing; what does not fit is counted, and the
//! app says so once in the event log (and the gateway's log) per outage, and again when it
//! ends ([`HistoryNews`]). The writer commits each batch as it comes, so a gateway killed mid-run
//! loses only what was still queued (milliseconds' worth).

pub(crate) mod sqlite;

use crate::clock::{millis, wall_now_ms, WallTime};
use serde::{Deserialize, Serialize};
use shared::api::{EventsPage, HistoryEvent, RunDetail, RunsPage};
use shared::state::{EndReason, LogEntry, Phase, State, Update};
use shared::{Pose, TileMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;

/// The `[history]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HistoryConfig {
    /// Keep the history at all; off, the event log lives in memory only.
    pub enabled: bool,
    /// The database file; unset: `history.sqlite3` in `maps_dir`.
    pub(crate) file: Option<PathBuf>,
    /// Runs and events older than this many days are deleted, at start and daily.
    pub(crate) keep_days: u32,
    /// Records that may wait for the database; past it they are dropped (and said so once).
    pub(crate) queue: usize,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        HistoryConfig {
            enabled: true,
            file: None,
            keep_days: 365,
            queue: 4096,
        }
    }
}

impl HistoryConfig {
    /// The database file, given the folder the maps are saved in.
    pub(crate) fn path(&self, maps_dir: &Path) -> PathBuf {
        self.file
            .clone()
            .unwrap_or_else(|| maps_dir.join(FILE_NAME))
    }

    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.keep_days == 0 {
            return Err("keep_days: zero would delete every run as it is written".into());
        }
        if self.queue == 0 {
            return Err("queue: zero".into());
        }
        Ok(())
    }
}

/// The default file name, in `maps_dir`.
pub const FILE_NAME: &str = "history.sqlite3";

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

/// Turns the app's published updates into records. Pure: it sees each batch of updates with
/// the state after them, and the clock's wall time at its zero, to stamp the run.
#[derive(Debug)]
pub struct Recorder {
    wall: WallTime,
    /// Where the robot stood last, so a run's path starts where the run does.
    pose: Pose,
    /// The path of the run going.
    path: Option<Vec<Pose>>,
    /// How much of it has gone out in [`Record::RunMoved`].
    sent: usize,
}

/// The fewest new poses a [`Record::RunMoved`] carries; at least an eighth of the path so far,
/// so a long path is rewritten a few dozen times, not once per chunk.
const MOVED_AT_LEAST: usize = 32;

impl Recorder {
    pub fn new(wall: WallTime, initial: &State) -> Recorder {
        Recorder {
            wall,
            pose: initial.pose,
            path: None,
            sent: 0,
        }
    }

    /// The wall-clock time of gateway time `at_ms`.
    fn wall_ms(&self, at_ms: u64) -> u64 {
        self.wall.ms_at(Duration::from_millis(at_ms))
    }

    /// The records for one batch of `updates`, after which the state is `state`. A run's end
    /// goes last, so the event that says why it ended still belongs to it.
    pub fn record<'a>(
        &mut self,
        updates: impl IntoIterator<Item = &'a Update>,
        state: &State,
    ) -> Vec<Record> {
        let mut records = Vec::new();
        let mut ended = None;
        for update in updates {
            match update {
                Update::Pose { pose } => {
                    self.pose = *pose;
                    if let Some(path) = &mut self.path {
                        if path.last() != Some(pose) {
                            path.push(*pose);
                        }
                    }
                }
                Update::Run { run } if run.phase == Phase::Cleaning && self.path.is_none() => {
                    self.path = Some(vec![self.pose]);
                    self.sent = 0;
                    records.push(Record::RunStarted {
                        by: run.started_by.clone().unwrap_or_default(),
                        wall_ms: self.wall_ms(run.started_at_ms.unwrap_or_default()),
                    });
                }
                Update::Run { run } if run.phase == Phase::Ended => {
                    if let (Some(path), Some(reason)) = (self.path.take(), run.reason.clone()) {
                        let started = run.started_at_ms.unwrap_or_default();
                        let ended_at = run.ended_at_ms.unwrap_or(started);
                        let (cleaned, reachable) = state.progress();
                        ended = Some(Record::RunEnded(Box::new(FinishedRun {
                            started_by: run.started_by.clone().unwrap_or_default(),
                            started_ms: self.wall_ms(started),
                            ended_ms: self.wall_ms(ended_at),
                            reason,
                            actions: run.actions,
                            bumps: run.bumps,
                            tiles_cleaned: u32::try_from(cleaned).unwrap_or(u32::MAX),
                            tiles_reachable: u32::try_from(reachable).unwrap_or(u32::MAX),
                            duration_ms: ended_at.saturating_sub(started),
                            map: state.map.clone(),
                            path,
                        })));
                    }
                }
                Update::Event { entry } => records.push(Record::Event(entry.clone())),
                _ => {}
            }
        }
        if let Some(path) = &self.path {
            let new = path.len() - self.sent.min(path.len());
            if new >= MOVED_AT_LEAST.max(path.len() / 8) {
                records.push(Record::RunMoved {
                    poses: path[self.sent..].to_vec(),
                });
                self.sent = path.len();
            }
        }
        records.extend(ended);
        records
    }
}

/// The app's end of the queue. Never waits: a full queue or a database that is gone drops the
/// record and counts it; [`Writer::outage`] says why, for the app to tell its users once.
#[derive(Clone, Debug)]
pub struct Writer {
    queue: mpsc::Sender<Record>,
    health: Arc<Health>,
}

/// What the writer's two ends know of how writing goes.
#[derive(Debug, Default)]
struct Health {
    /// Records never written: dropped at a full queue, or lost with a failed write.
    lost: AtomicU64,
    /// Why records are being lost now; `None` while writing works.
    outage: Mutex<Option<String>>,
}

impl Health {
    /// Counts `n` lost records; the first loss of an outage says why.
    fn lose(&self, n: usize, why: &str) {
        self.lost.fetch_add(n as u64, Ordering::Relaxed);
        let mut outage = self.outage.lock().unwrap_or_else(|e| e.into_inner());
        if outage.is_none() {
            *outage = Some(why.to_owned());
        }
    }

    /// A write went through: the outage, if any, is over.
    fn recovered(&self) {
        *self.outage.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }
}

impl Writer {
    /// Queues `record` for the database, or drops it.
    pub fn send(&self, record: Record) {
        match self.queue.try_send(record) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => self
                .health
                .lose(1, "the database is not keeping up (queue full)"),
            Err(mpsc::error::TrySendError::Closed(_)) => {
                self.health.lose(1, "the database writer has stopped")
            }
        }
    }

    /// Records never written since the start.
    pub fn lost(&self) -> u64 {
        self.health.lost.load(Ordering::Relaxed)
    }

    /// Why records are being dropped now; `None` while writing works.
    pub(crate) fn outage(&self) -> Option<String> {
        self.health
            .outage
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// An open history: the writer's queue, a reader, and the task that writes.
pub struct History {
    pub writer: Writer,
    pub(crate) reader: Arc<dyn HistoryReader>,
    /// Ends once every [`Writer`] is dropped and what they queued is written.
    pub task: tokio::task::JoinHandle<()>,
}

/// `wall_ms` (ms since the Unix epoch) as RFC 3339 in the local time zone, as the history
/// gives times out.
pub(crate) fn wall_time(wall_ms: u64) -> String {
    sqlite::rfc3339(
        i64::try_from(wall_ms).unwrap_or(i64::MAX),
        sqlite::offset_at(wall_ms),
    )
}

/// How often old runs and events are pruned (real time).
const PRUNE_EVERY: Duration = Duration::from_secs(24 * 3600);
/// The most records one transaction takes.
const BATCH: usize = 512;

/// Opens (creating and migrating) the SQLite history `config` names and starts its writer.
/// A database newer than this gateway, or one that cannot be read, is refused and left as it
/// is. Must run inside a tokio runtime.
pub(crate) fn open(config: &HistoryConfig, maps_dir: &Path) -> Result<History, HistoryError> {
    let path = config.path(maps_dir);
    let store = sqlite::SqliteStore::open(&path)?;
    let reader = sqlite::SqliteReader::open(&path)?;
    Ok(spawn(
        Box::new(store),
        Arc::new(reader),
        config.queue,
        config.keep_days,
    ))
}

/// Starts the writer task over `store`.
pub fn spawn(
    store: Box<dyn HistoryStore>,
    reader: Arc<dyn HistoryReader>,
    queue: usize,
    keep_days: u32,
) -> History {
    let (tx, rx) = mpsc::channel(queue.max(1));
    let health = Arc::new(Health::default());
    let task = tokio::spawn(write(store, rx, health.clone(), keep_days));
    History {
        writer: Writer { queue: tx, health },
        reader,
        task,
    }
}

/// The writer task: each batch in one transaction, off the async workers; pruning at start
/// and daily.
async fn write(
    mut store: Box<dyn HistoryStore>,
    mut queue: mpsc::Receiver<Record>,
    health: Arc<Health>,
    keep_days: u32,
) {
    let keep = Duration::from_secs(u64::from(keep_days) * 24 * 3600);
    let mut prune = tokio::time::interval(PRUNE_EVERY);
    prune.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut batch = Vec::with_capacity(BATCH);
    loop {
        let work = tokio::select! {
            // The queue first: records are what must not wait.
            biased;
            n = queue.recv_many(&mut batch, BATCH) => {
                if n == 0 {
                    break;
                }
                Work::Append(std::mem::take(&mut batch))
            }
            _ = prune.tick() => Work::Prune(wall_now_ms().saturating_sub(millis(keep))),
        };
        let done = tokio::task::spawn_blocking(move || {
            let result = match &work {
                Work::Append(records) => store.append(records).map(|()| None),
                Work::Prune(before) => store.prune(*before).map(Some),
            };
            (store, work, result)
        })
        .await;
        let (back, work, result) = match done {
            Ok(done) => done,
            Err(e) => {
                tracing::error!("history: the writer failed ({e}); history is off until restart");
                health.lose(0, "the database writer has stopped");
                return;
            }
        };
        store = back;
        match (work, result) {
            (Work::Append(records), Ok(_)) => {
                health.recovered();
                batch = records;
                batch.clear();
            }
            (Work::Append(records), Err(e)) => {
                health.lose(records.len(), &format!("cannot write: {e}"));
                batch = records;
                batch.clear();
            }
            (Work::Prune(_), Ok(Some(pruned))) if pruned != Pruned::default() => {
                tracing::info!(
                    runs = pruned.runs,
                    events = pruned.events,
                    "history: deleted what is older than {keep_days} days"
                )
            }
            (Work::Prune(_), Ok(_)) => {}
            (Work::Prune(_), Err(e)) => tracing::warn!("history: cannot prune: {e}"),
        }
    }
}

enum Work {
    Append(Vec<Record>),
    Prune(u64),
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::state::{Level, Run, Settings};
    use shared::{Heading, Pos, TimeOfDay};

    fn idle() -> State {
        let settings = Settings {
            width: 3,
            height: 2,
            max_temperature: 25.0,
            window_start: TimeOfDay::hm(9, 0),
            window_end: TimeOfDay::hm(11, 0),
            sonar_distance: 5,
            lamp_period_ms: 1000,
            start_sonar: "sonar1".into(),
            virtual_clock: true,
            virtual_thermometer: true,
        };
        State::idle(TileMap::new(3, 2).unwrap(), settings)
    }

    fn run(phase: Phase, at: u64, reason: Option<EndReason>) -> Update {
        Update::Run {
            run: Run {
                phase,
                started_by: Some("ada".into()),
                started_at_ms: Some(1000),
                ended_at_ms: (phase == Phase::Ended).then_some(at),
                reason,
                actions: 4,
                bumps: 1,
                commands: 5,
                unsure: 0,
            },
        }
    }

    fn event(at_ms: u64, text: &str) -> Update {
        Update::Event {
            entry: LogEntry {
                at_ms,
                wall_ms: 0,
                level: Level::Info,
                text: text.into(),
            },
        }
    }

    #[test]
    fn a_run_is_recorded_from_its_start_pose_to_its_end_after_its_last_event() {
        let mut state = idle();
        // Twice as fast as real time, from a wall clock at 1 000 000 ms.
        let mut recorder = Recorder::new(
            WallTime {
                origin_ms: 1_000_000,
                scale: 2.0,
            },
            &state,
        );
        let start = [run(Phase::Cleaning, 1000, None), event(1000, "started")];
        for u in &start {
            state.apply(u, 10);
        }
        let records = recorder.record(&start, &state);
        assert_eq!(
            records[0],
            Record::RunStarted {
                by: "ada".into(),
                wall_ms: 1_000_500
            }
        );
        assert!(matches!(&records[1], Record::Event(e) if e.text == "started"));

        let east = Pose::new(0, 0, Heading::East);
        let moved = Pose::new(1, 0, Heading::East);
        let steps = [
            Update::Pose { pose: east },
            Update::Tile {
                pos: Pos::new(1, 0),
                tile: shared::Tile::Cleaned,
            },
            Update::Pose { pose: moved },
        ];
        for u in &steps {
            state.apply(u, 10);
        }
        assert!(recorder.record(&steps, &state).is_empty());

        let end = [
            run(
                Phase::Ended,
                5000,
                Some(EndReason::Stopped { by: "bo".into() }),
            ),
            event(5000, "cleaning ended"),
        ];
        for u in &end {
            state.apply(u, 10);
        }
        let records = recorder.record(&end, &state);
        assert!(matches!(&records[0], Record::Event(e) if e.text == "cleaning ended"));
        let Record::RunEnded(finished) = &records[1] else {
            panic!("the run's end comes last: {records:?}");
        };
        assert_eq!(finished.started_ms, 1_000_500);
        assert_eq!(finished.ended_ms, 1_002_500);
        assert_eq!(finished.duration_ms, 4000);
        assert_eq!((finished.actions, finished.bumps), (4, 1));
        assert_eq!((finished.tiles_cleaned, finished.tiles_reachable), (1, 6));
        assert_eq!(
            finished.path,
            [Pose::new(0, 0, Heading::North), east, moved]
        );
        assert_eq!(finished.map, state.map);
    }

    #[test]
    fn a_run_going_sends_its_path_in_chunks() {
        let mut state = idle();
        let mut recorder = Recorder::new(
            WallTime {
                origin_ms: 0,
                scale: 1.0,
            },
            &state,
        );
        let start = [run(Phase::Cleaning, 1000, None)];
        state.apply(&start[0], 10);
        recorder.record(&start, &state);
        let mut moved = Vec::new();
        for i in 0..100u16 {
            let pose = Update::Pose {
                pose: Pose::new(i % 3, 0, Heading::ALL[usize::from(i) % 4]),
            };
            state.apply(&pose, 10);
            for record in recorder.record([&pose], &state) {
                if let Record::RunMoved { poses } = record {
                    moved.push(poses);
                }
            }
        }
        assert_eq!(moved.len(), 3, "{moved:?}");
        assert_eq!(moved[0].len(), MOVED_AT_LEAST);
        assert_eq!(
            moved[0][0],
            Pose::new(0, 0, Heading::North),
            "from the start pose"
        );
        let sent: usize = moved.iter().map(Vec::len).sum();
        assert_eq!(sent, 96);
        // The end carries the whole path, whatever went out before.
        let end = [run(Phase::Ended, 5000, Some(EndReason::Completed))];
        state.apply(&end[0], 10);
        let records = recorder.record(&end, &state);
        let Some(Record::RunEnded(finished)) = records.last() else {
            panic!("{records:?}");
        };
        // The start pose, then 99: the first update repeats the start pose and is not a step.
        assert_eq!(finished.path.len(), 100);
    }

    #[test]
    fn the_file_defaults_to_the_maps_folder_and_nonsense_is_refused() {
        let config = HistoryConfig::default();
        assert_eq!(
            config.path(Path::new("data")),
            Path::new("data").join(FILE_NAME)
        );
        let mine = HistoryConfig {
            file: Some("/srv/ddr/runs.sqlite3".into()),
            ..HistoryConfig::default()
        };
        assert_eq!(
            mine.path(Path::new("data")),
            Path::new("/srv/ddr/runs.sqlite3")
        );
        assert!(config.validate().is_ok());
        for bad in [
            HistoryConfig {
                keep_days: 0,
                ..HistoryConfig::default()
            },
            HistoryConfig {
                queue: 0,
                ..HistoryConfig::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    /// A database that refuses every write.
    #[derive(Debug)]
    struct Gone;

    impl HistoryStore for Gone {
        fn append(&mut self, _: &[Record]) -> Result<(), HistoryError> {
            Err(HistoryError::BadRecord("the disk is gone".into()))
        }
        fn prune(&mut self, _: u64) -> Result<Pruned, HistoryError> {
            Ok(Pruned::default())
        }
    }

    impl HistoryReader for Gone {
        fn runs(&self, _: Option<i64>, _: u32) -> Result<RunsPage, HistoryError> {
            Err(HistoryError::BadRecord("the disk is gone".into()))
        }
        fn run(&self, _: i64) -> Result<Option<RunDetail>, HistoryError> {
            Ok(None)
        }
        fn run_events(&self, _: i64) -> Result<Vec<HistoryEvent>, HistoryError> {
            Ok(Vec::new())
        }
        fn events(&self, _: Option<i64>, _: u32) -> Result<EventsPage, HistoryError> {
            Err(HistoryError::BadRecord("the disk is gone".into()))
        }
    }

    fn a_record(i: u64) -> Record {
        Record::Event(LogEntry {
            at_ms: i,
            wall_ms: i,
            level: Level::Info,
            text: format!("event {i}"),
        })
    }

    #[tokio::test]
    async fn a_full_queue_drops_records_at_once_and_counts_them() {
        // On this single-threaded runtime the writer cannot take anything off the queue
        // until the test yields: exactly the queue's capacity gets in.
        let history = spawn(Box::new(Gone), Arc::new(Gone), 2, 365);
        for i in 0..10 {
            history.writer.send(a_record(i));
        }
        assert_eq!(history.writer.lost(), 8);
        let why = history.writer.outage().expect("an outage");
        assert!(why.contains("queue full"), "{why}");
    }

    #[tokio::test]
    async fn a_database_that_fails_loses_the_batch_and_the_writer_goes_on() {
        let history = spawn(Box::new(Gone), Arc::new(Gone), 16, 365);
        let health = history.writer.health.clone();
        for i in 0..3 {
            history.writer.send(a_record(i));
        }
        drop(history.writer);
        // The writer takes the batch, fails, counts it, and ends when the queue closes.
        history.task.await.unwrap();
        assert_eq!(health.lost.load(Ordering::Relaxed), 3);
        let why = health.outage.lock().unwrap().clone().expect("an outage");
        assert!(why.contains("the disk is gone"), "{why}");
    }
}

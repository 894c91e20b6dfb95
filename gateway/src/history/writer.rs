//! The task that owns the database: it takes records off a bounded queue that never makes
//! anyone wait, commits each batch, and prunes old runs.

use super::{HistoryConfig, HistoryError, HistoryReader, HistoryStore, Pruned, Record};
use crate::clock::{millis, wall_now_ms};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, Notify};

/// The app's end of the queue. Never waits: a full queue or a database that is gone drops the
/// record and counts it; [`Writer::outage`] says why, for the app to tell its users once.
#[derive(Clone, Debug)]
pub struct Writer {
    queue: mpsc::Sender<Record>,
    health: Arc<Health>,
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

/// An open history: the writer's queue, a reader, and the task that writes.
pub struct History {
    pub writer: Writer,
    pub(crate) reader: Arc<dyn HistoryReader>,
    /// Told after every commit: the outbox, if any, has something new to send.
    pub(crate) committed: Arc<Notify>,
    /// Ends once every [`Writer`] is dropped and what they queued is written.
    pub task: tokio::task::JoinHandle<()>,
}

/// How often old runs and events are pruned (real time).
const PRUNE_EVERY: Duration = Duration::from_secs(24 * 3600);

/// The most records one transaction takes.
const BATCH: usize = 512;

/// Opens (creating and migrating) the SQLite history `config` names and starts its writer;
/// with `outbox` (a gateway on a site), every record also goes into the outbox for the fleet.
/// A database newer than this gateway, or one that cannot be read, is refused and left as it
/// is. Must run inside a tokio runtime.
pub(crate) fn open(
    config: &HistoryConfig,
    maps_dir: &Path,
    outbox: bool,
) -> Result<History, HistoryError> {
    let path = config.path(maps_dir);
    let store = super::sqlite::SqliteStore::open_with(&path, outbox)?;
    let reader = super::sqlite::SqliteReader::open(&path)?;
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
    let committed = Arc::new(Notify::new());
    let task = tokio::spawn(write(
        store,
        rx,
        health.clone(),
        committed.clone(),
        keep_days,
    ));
    History {
        writer: Writer { queue: tx, health },
        reader,
        committed,
        task,
    }
}

/// The writer task: each batch in one transaction, off the async workers; pruning at start
/// and daily.
async fn write(
    mut store: Box<dyn HistoryStore>,
    mut queue: mpsc::Receiver<Record>,
    health: Arc<Health>,
    committed: Arc<Notify>,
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
                committed.notify_one();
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
    use shared::api::{EventsPage, HistoryEvent, RunDetail, RunsPage};
    use shared::state::{Level, LogEntry};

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

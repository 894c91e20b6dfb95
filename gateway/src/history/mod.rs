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

//!
//! # Layout
//! - [`config`]: the `[history]` table (a leaf: the configuration imports it).
//! - [`store`]: the records and the two interfaces of a database.
//! - [`recorder`]: published updates into records, pure.
//! - [`writer`]: the task that owns the database and its queue.
//! - [`sqlite`]: the database there is.
//! - [`outbox`]: on a site, the records the fleet has not acknowledged yet, in the same file.

pub(crate) mod config;
pub(crate) mod outbox;
pub(crate) mod recorder;
pub(crate) mod sqlite;
pub(crate) mod store;
pub(crate) mod writer;

pub use config::{HistoryConfig, FILE_NAME};
pub use recorder::Recorder;
pub(crate) use store::wall_time;
pub use store::{FinishedRun, HistoryError, HistoryReader, HistoryStore, Pruned, Record};
pub(crate) use writer::open;
pub use writer::{spawn, Writer};

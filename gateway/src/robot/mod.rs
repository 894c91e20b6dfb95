//! The robot link: the one task that owns the TCP connection to the robot.
//!
//! The application asks for cleaner actions ([`RobotRequest`]); the link turns each into timed
//! protocol commands and reports, as [`RobotEvent`]s, when the action is done, when a forward
//! move was blocked, what the sonars see, and whether the robot is reachable. It must drive the
//! original three.js environment unchanged, so it keeps to what that environment survives:
//! whole frames in one write, no turn under 50 ms, nothing sent while a turn runs, and only a
//! collision during a forward move counts.
//!
//! # Layout
//! - [`config`]: the `[robot]` settings.
//! - [`driver`]: the actions as a pure state machine (commands, timing, collisions).
//! - [`link`]: the connection: connect with backoff, frames in and out, the driver against the
//!   clock.
//!
//! # Contract
//! - One action at a time: wait for `Done`, or for `Blocked` (then send `Act(BackUp)`), before
//!   the next. An action requested while one runs is logged and rejected.
//! - `Alarm` stops the robot at once and cancels the action under way, which then reports
//!   nothing. During a turn it is sent when the turn ends.
//! - The link starts disconnected. It reports `Connected` on every connection and
//!   `Disconnected` when one is lost (or the first attempt fails); an action under way when the
//!   connection drops is forgotten, and requests while disconnected are dropped.
//! - Every (re)connection begins with an `alarm`, so a robot left moving by an earlier run
//!   stops.

pub(crate) mod config;
pub(crate) mod driver;
pub(crate) mod link;

pub use config::RobotConfig;

use crate::clock::Clock;
use crate::supervisor::{RobotEvent, RobotRequest};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

/// Requests waiting for the link; the application sends one action at a time, so a few suffice.
pub(crate) const REQUEST_BACKLOG: usize = 16;

/// Events waiting for the application. Sonar reports beyond this are dropped (each sonar
/// repeats itself every 0.8 s); the other events wait for room.
pub(crate) const EVENT_BACKLOG: usize = 64;

/// The application's end of a running link.
#[derive(Debug)]
pub struct RobotLink {
    /// Where requests go.
    pub requests: mpsc::Sender<RobotRequest>,
    /// Where events come from.
    pub events: mpsc::Receiver<RobotEvent>,
    /// The link's task: it ends after its last alarm at shutdown.
    pub(crate) task: tokio::task::JoinHandle<()>,
}

/// Starts the link to the robot at `address` (`host:port`) for a grid of `tiles`, timed by
/// `clock`.
///
/// It runs until `shutdown` is cancelled (it then sends a last `alarm` unless a turn runs), or
/// until the application drops its end. Must be called inside a tokio runtime.
pub fn spawn(
    config: RobotConfig,
    tiles: (u16, u16),
    address: String,
    announce: Option<link::Announce>,
    clock: Clock,
    shutdown: CancellationToken,
) -> RobotLink {
    let (requests, request_rx) = mpsc::channel(REQUEST_BACKLOG);
    let (event_tx, events) = mpsc::channel(EVENT_BACKLOG);
    let span = tracing::info_span!("robot_link", robot = %address);
    let task = tokio::spawn(
        link::run(
            config, tiles, address, announce, clock, shutdown, request_rx, event_tx,
        )
        .instrument(span),
    );
    RobotLink {
        requests,
        events,
        task,
    }
}

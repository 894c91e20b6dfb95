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

pub mod config;
pub mod driver;
pub mod link;

pub use config::{RobotConfig, RobotConfigError};

use crate::clock::Clock;
use shared::pose::{Axis, Estimate};
use shared::{Action, Pos, Pose};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Requests waiting for the link; the application sends one action at a time, so a few suffice.
pub const REQUEST_BACKLOG: usize = 16;

/// Events waiting for the application. Sonar reports beyond this are dropped (each sonar
/// repeats itself every 0.8 s); the other events wait for room.
pub const EVENT_BACKLOG: usize = 64;

/// What the application asks of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotRequest {
    /// A run begins with the robot on this tile pose: keep its pose estimate from here.
    Begin(Pose),
    /// Carry out one cleaner action.
    Act(Action),
    /// From now on a tile forward takes this many milliseconds (a calibration measured it);
    /// until the link reconnects.
    Retime { tile_ms: u64 },
    /// Stop now.
    Alarm,
    /// A move of `ms` outside any action, for measuring (`ddr calibrate`): answered with
    /// [`RobotEvent::Nudged`]. The tile pose is no longer followed until the next `Begin`.
    Nudge { forward: bool, ms: u64 },
}

/// What the link reports.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotEvent {
    /// The robot is reachable; nothing is under way.
    Connected,
    /// The robot is unreachable; any action under way is lost.
    Disconnected {
        /// Why, for the user.
        reason: String,
    },
    /// A [`RobotRequest::Nudge`] has ended, stopped by something (`blocked`) or not.
    Nudged { blocked: bool },
    /// The action's time has passed: it is complete.
    Done(Action),
    /// The forward move hit something; the robot stands where it stopped. Send
    /// `Act(BackUp)` to return to the tile it left. `wall` when it was the room's edge
    /// (`floor-border`), which the grid says is never in the way: the robot has drifted and
    /// now stands flush against the wall.
    Blocked { wall: bool },
    /// A sonar sees the robot.
    Sonar(SonarReading),
    /// The robot was found far from where it was believed along an axis (more than half a
    /// tile): it may not have been on these tiles, entered since that axis was last fixed,
    /// when they were counted as its. They are to be cleaned again (the cleaner's
    /// `Input::Doubt`).
    Doubt { tiles: Vec<Pos> },
    /// The robot did not move when told to: a move that only a wall could end met none in
    /// far more than the time to cross the room (a page that stopped rendering, a stuck
    /// wheel). The action under way is cancelled and the robot told to stop; the estimate is
    /// lost until the next `Begin`.
    Stalled,
    /// What the action reported next (`Done`, `Blocked` or `Stalled`) cost: every command sent
    /// for it, its own and the corrections after it, and why the driver ended it unsure of
    /// where the robot is, if it did.
    Effort {
        commands: u32,
        unsure: Option<Unsure>,
    },
    /// Where the robot is believed to be, in floor units; with the correction that moved the
    /// estimate, when it is worth telling.
    Pose {
        estimate: Estimate,
        correction: Option<PoseCorrection>,
    },
}

/// An absolute signal moved the pose estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseCorrection {
    /// How far, in floor units.
    pub by: f64,
    pub axis: Axis,
    /// What told: `sonar` or `wall`.
    pub cause: &'static str,
}

/// Why an action ended without the driver knowing where the robot is as well as it should.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unsure {
    /// A touch of the wall met no wall, and the move on until the wall was not tried.
    NoTouch,
    /// A correction was stopped by something other than a wall.
    CorrectionBlocked,
    /// The action's commands ran out ([`driver::MAX_COMMANDS_PER_ACTION`]) before the robot
    /// was back on its tile's centre.
    BudgetSpent,
}

impl std::fmt::Display for Unsure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Unsure::NoTouch => "a touch of the wall met no wall",
            Unsure::CorrectionBlocked => "a correction was stopped by an obstacle",
            Unsure::BudgetSpent => "its corrections ran out",
        })
    }
}

/// A sonar's report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SonarReading {
    /// Which sonar.
    pub sonar: Sonar,
    /// Signed distance in whole floor units along `axis`, as the sonar reports it.
    pub distance: i64,
    /// The axis it measures along, `x` or `y`.
    pub axis: String,
    /// The tile along `axis` (a column for `x`, a row for `y`) the reading puts the robot's
    /// centre on, by `[robot.geometry]`; `None` for a sonar the geometry does not place.
    pub tile: Option<u16>,
}

/// A sonar, told apart by the names configured in [`RobotConfig`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sonar {
    /// The one at the start-point (`sonar_start`, sonar1).
    Start,
    /// The one at the end-point (`sonar_end`, sonar2).
    End,
    /// Any other, by name.
    Other(String),
}

/// The application's end of a running link.
#[derive(Debug)]
pub struct RobotLink {
    /// Where requests go.
    pub requests: mpsc::Sender<RobotRequest>,
    /// Where events come from.
    pub events: mpsc::Receiver<RobotEvent>,
    /// The link's task: it ends after its last alarm at shutdown.
    pub task: tokio::task::JoinHandle<()>,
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
    let task = tokio::spawn(link::run(
        config, tiles, address, announce, clock, shutdown, request_rx, event_tx,
    ));
    RobotLink {
        requests,
        events,
        task,
    }
}

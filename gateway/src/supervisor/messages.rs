//! What the supervisor hears from the devices and tells them, in its own words: the robot
//! link's requests and events, the sensors' readings, the blinker's commands, the Hue bridge's
//! health, the saved map as loaded and the history's news. The adapters convert to and from
//! these; nothing here knows a socket, a topic or a file.

use shared::pose::{Axis, Estimate};
use shared::{Action, Pos, Pose, TileMap};
use std::path::PathBuf;
use std::time::Duration;

/// What the application asks of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotRequest {
    /// A run begins with the robot on this tile pose: keep its pose estimate from here.
    Begin {
        pose: Pose,
        /// The run's id in the logs: when it started, in wall-clock milliseconds.
        run: u64,
    },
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
    pub(crate) by: f64,
    pub(crate) axis: Axis,
    /// What told: `sonar` or `wall`.
    pub(crate) cause: &'static str,
}

/// Why an action ended without the driver knowing where the robot is as well as it should.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unsure {
    /// A touch of the wall met no wall, and the move on until the wall was not tried.
    NoTouch,
    /// A correction was stopped by something other than a wall.
    CorrectionBlocked,
    /// The action's commands ran out ([`crate::robot::driver::MAX_COMMANDS_PER_ACTION`]) before the robot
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

/// A sonar, told apart by the names configured in [`crate::robot::RobotConfig`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sonar {
    /// The one at the start-point (`sonar_start`, sonar1).
    Start,
    /// The one at the end-point (`sonar_end`, sonar2).
    End,
    /// Any other, by name.
    Other(String),
}

/// A value a sensor reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reading {
    /// Degrees Celsius, finite and within [`crate::sensors::MIN_TEMPERATURE`]..=[`crate::sensors::MAX_TEMPERATURE`].
    Temperature(f64),
    /// Seconds since midnight, below [`crate::sensors::SECONDS_PER_DAY`].
    TimeOfDay(u32),
}

/// A reading and when it arrived.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorReading {
    pub reading: Reading,
    /// The clock's [`crate::clock::Clock::now`] when the reading was received.
    pub at: Duration,
}

/// What the application logic tells the blinker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlinkerCommand {
    /// Cleaning started: blink, starting with the lamp on. Ignored while already blinking.
    Start,
    /// Cleaning ended: stop blinking and switch the lamp off.
    Stop,
}

/// How the bridge is doing, as the adapter last found it; the application logic turns it into
/// the lamp health of the published state.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BridgeHealth {
    /// The bridge's address (never with the credential).
    pub(crate) bridge: String,
    /// How many wanted states every light has confirmed so far.
    pub confirmed: u64,
    /// Why the last attempt failed, in words; `None` once one succeeds.
    pub error: Option<String>,
    /// The check at start: what was found, or what is wrong. `None` until it has run.
    pub check: Option<Result<String, String>>,
}

/// What loading found.
#[derive(Debug)]
pub enum Loaded {
    /// No map saved yet.
    None,
    Map(TileMap),
    /// The file was unusable and has been moved to `moved_to`.
    Corrupt {
        problem: String,
        moved_to: Option<PathBuf>,
    },
}

/// A change in how writing goes, for the event log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HistoryNews {
    /// Records are being dropped, and why.
    Dropping { why: String },
    /// Writing works again; `lost` records were lost since the start.
    Writing { lost: u64 },
}

impl std::fmt::Display for HistoryNews {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HistoryNews::Dropping { why } => write!(
                f,
                "history: {why}; runs and events are not being recorded, the cleaning goes on"
            ),
            HistoryNews::Writing { lost } => {
                write!(f, "history: recording again ({lost} records were lost)")
            }
        }
    }
}

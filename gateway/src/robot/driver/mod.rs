//! The robot's actions as a pure state machine: which commands to send, when an action is done,
//! what a collision means, and where the robot really is. No I/O and no clock: the link feeds
//! it the time, the requests, the robot's collisions and the sonars' readings, and carries out
//! what it returns, so every rule here is tested by stepping it.
//!
//! The protocol has no "move finished" message, so an action is done when its time has passed:
//! its duration plus a settling margin, so the next command never lands on a running move or
//! turn (the original drops or bends commands sent during a turn).
//!
//! Timing alone drifts (the original moves a step per animation frame, so a move covers a frame
//! more or less; a real robot slips), so once a run has begun ([`RobotRequest::Begin`]) the
//! driver keeps a [`PoseEstimator`] beside the tile pose: every move updates it, and sonar
//! readings, walls and bumps correct it. Before an action counts as done the driver closes the
//! loop on the axis it travels along:
//! - against a wall with too much doubt along it, it **touches** the wall (a forward move a
//!   little longer than the gap) and takes the collision as a fix;
//! - more than `recentre_tolerance` off the tile's centre, it **recentres** with a short
//!   forward or backward move;
//! - a bump's back-up returns by the estimate to the tile's centre, not by a fixed time;
//! - a wall met while moving onto a tile that lies against it means the robot arrived (it
//!   overshot), not that the tile is blocked.
//!
//! The clock is believed less than the sensors, and no correction is tried without end:
//! - a touch that meets no wall is not a touch: the robot is short of the wall (the page
//!   renders slower than it did, or not at all), so it moves on until the wall stops it, and
//!   the collision's timing teaches the estimate the new speed. A move that only a wall can end
//!   and that meets none in the time to cross the room at the slowest speed the estimate
//!   learns means the robot does not move: the driver stops it and reports
//!   [`RobotEvent::Stalled`];
//! - a fix that finds the robot far from where it was believed puts the tiles it entered
//!   since the last fix on that axis in doubt (cleaned again, what was found on them found
//!   again); a wall stop that finds the speed other than moves were timed with also puts in
//!   doubt every tile entered since the speed was last confirmed that the difference, times
//!   how far from its axis's last fix the robot was, misplaced by half a tile: a robot that
//!   drove out from a wall and back to it at a misjudged speed comes back where it is
//!   believed, having cleaned the wrong tiles at the far end, so that fix alone cannot tell;
//! - an object that touched the robot while it stood still or turned moves (nothing fixed
//!   can): a forward move it blocks at once gives way, as to one touching the robot, and is
//!   sent again when it has gone, within the action's command budget, rather than marking the
//!   tile ahead; a cat sitting across the way to the end-point is waited for, not walled in;
//! - a correction stopped by an obstacle is not tried again;
//! - one action sends at most [`MAX_COMMANDS_PER_ACTION`] commands, its own and every
//!   correction together; what is left undone then is reported as [`Unsure`], with the count,
//!   in a [`RobotEvent::Effort`] before the action's end.
//!
//! Headings are exact quarter turns (the original tweens exactly ±90°); nothing in the protocol
//! could correct them anyway.

mod collision;
mod tracker;

use super::config::{RobotConfig, MIN_TURN_MS};
use crate::protocol::Command;
use crate::supervisor::{PoseCorrection, RobotEvent, RobotRequest, Unsure};
use shared::pose::{Estimate, Geometry, PoseEstimator, SonarPlace};
use shared::{Action, Heading, Pos, Pose};
use std::time::Duration;
use tracing::{debug, info, warn};
use tracker::Tracker;

/// One animation frame of the original at 60 frames per second: a back-up shorter than this
/// would not move the robot at all, so it is not sent.
pub(crate) const FRAME: Duration = Duration::from_micros(16_667);

/// A collision heard this soon before a forward move's command, with no move under way, is a
/// moving obstacle touching the robot (it sends one every frame while in reach, at 25 fps and
/// up): a collision right after the command is then more of the same, not the tile ahead.
const TOUCH_RECENT: Duration = Duration::from_millis(100);

/// The most moving obstacles the driver remembers by name, and the longest name it keeps: the
/// names come from the robot, and a room has a few.
const MOST_MOVERS: usize = 16;
const LONGEST_MOVER_NAME: usize = 64;

/// How long without a touch before a move the robot gave way with is sent again.
const TOUCH_QUIET: Duration = Duration::from_millis(250);

/// The longest the robot gives way to a moving obstacle that keeps touching it; then the move
/// counts as blocked, as any other.
const MAX_GIVE_WAY: Duration = Duration::from_secs(15);

/// The most commands one action sends: its own, and every touch, recentring, back-up or move
/// again after giving way. A correction that does not correct stops being tried, so a run sends
/// a bounded number of commands per action whatever the robot does.
pub(crate) const MAX_COMMANDS_PER_ACTION: u32 = 6;

/// How many times a tile may be put in doubt in one run. Once was too few: a tile re-cleaned
/// while the estimate was still off (the speed not yet learned after the page's rate changed)
/// kept its wrong state, and the obstacle on it went missing from the map.
const MAX_DOUBTS_PER_TILE: u8 = 2;

/// A move that only a wall can end is given this many times the time to cross the room at the
/// speed believed, and at least the time to cross it at the slowest speed the estimate would
/// learn, before the robot counts as not moving.
const REACH_PATIENCE: f64 = 3.0;

/// The least real time waited after an action, whatever the clock's scale. Network and
/// scheduling delays are real time: at a scale of 50 a 30 ms margin would be 0.6 real
/// milliseconds, less than it takes a command to reach the robot.
pub(crate) const MIN_SETTLE_REAL: Duration = Duration::from_millis(10);

/// How long the link's actions take, in simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Timing {
    /// One tile forward.
    pub(crate) tile: Duration,
    /// One 90° turn; never below [`MIN_TURN_MS`].
    pub(crate) turn: Duration,
    /// The margin after each action.
    pub(crate) settle: Duration,
    /// The round trip of a command and its collision report (see `RobotConfig::latency_ms`).
    pub(crate) latency: Duration,
}

impl Timing {
    /// The timing `config` asks for, on a clock running `scale` times real time.
    pub(crate) fn new(config: &RobotConfig, scale: f64) -> Self {
        if config.turn_ms < MIN_TURN_MS {
            warn!(
                turn_ms = config.turn_ms,
                "robot.turn_ms below {MIN_TURN_MS}: turns take {MIN_TURN_MS} ms"
            );
        }
        Timing {
            tile: Duration::from_millis(config.tile_ms),
            turn: Duration::from_millis(config.turn_ms.max(MIN_TURN_MS)),
            settle: Duration::from_millis(config.settle_ms).max(MIN_SETTLE_REAL.mul_f64(scale)),
            // Latency is real time: on a faster clock it covers more simulated time.
            latency: Duration::from_millis(config.latency_ms).mul_f64(scale),
        }
    }
}

/// What the driver needs to keep the pose estimate: the room, the sonars, the robot's
/// clearances and how closely to keep it on its tiles.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Locale {
    pub(crate) geometry: Geometry,
    /// The start sonar's name and place, then the end sonar's.
    pub(crate) sonars: [(String, SonarPlace); 2],
    /// How far off the tile's centre along the travel counts as drift.
    pub(crate) tolerance: f64,
    /// How far an obstacle keeps the robot's centre.
    pub(crate) obstacle_clearance: f64,
    /// One standard deviation of the latency, in simulated time.
    pub(crate) latency_jitter: Duration,
}

impl Locale {
    /// The locale `config` describes for a grid of `tiles`, on a clock `scale` times real
    /// time; `None` when pose correction is off.
    pub(crate) fn new(config: &RobotConfig, tiles: (u16, u16), scale: f64) -> Option<Locale> {
        if !config.pose_correction {
            return None;
        }
        let g = &config.geometry;
        Some(Locale {
            geometry: Geometry {
                floor: (g.floor_x, g.floor_y),
                tiles,
                wall_clearance: config.wall_clearance,
                sonar_band: g.sonar_band,
            },
            sonars: [
                (config.sonar_start.clone(), g.sonar_start_at.clone()),
                (config.sonar_end.clone(), g.sonar_end_at.clone()),
            ],
            tolerance: config.recentre_tolerance,
            obstacle_clearance: config.obstacle_clearance,
            latency_jitter: Duration::from_millis(config.latency_jitter_ms).mul_f64(scale),
        })
    }
}

/// What the driver asks the link to do.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Output {
    /// Write this command to the robot.
    Send(Command),
    /// Tell the application.
    Emit(RobotEvent),
}

/// What the robot is doing for the action under way.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    /// The action's own command.
    Action,
    /// A short move of `distance` units along the heading (negative: backward) to the tile's
    /// centre.
    Recentre { distance: f64 },
    /// A forward move of up to `distance` units towards the wall ahead, to be stopped by it;
    /// `endless` once a timed one met no wall: then until the wall stops it.
    Touch { distance: f64, endless: bool },
    /// A backward move of up to `distance` units towards the wall behind, to be stopped by it:
    /// how a bump's back-up learns where the robot is (see [`Driver::back_up`]); `endless` as
    /// for a touch.
    Behind { distance: f64, endless: bool },
    /// A [`RobotRequest::Nudge`]: its own command, nothing after it.
    Nudge,
    /// Nothing sent: a moving obstacle is touching the robot, which waits for it to go and
    /// then sends its forward move again. A robot in a mover's reach cannot step in any
    /// direction, so taking those collisions for the tiles around would wall it in.
    GiveWay { since: Duration },
}

/// The action under way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Running {
    action: Action,
    step: Step,
    /// When the step's command was sent.
    started: Duration,
    /// When the step counts as done.
    done_at: Duration,
}

impl Running {
    /// Whether the robot is moving along its heading, so that a sonar reading describes a
    /// place the estimate has not caught up with.
    fn translating(&self) -> bool {
        !matches!(
            (self.action, self.step),
            (Action::TurnLeft | Action::TurnRight, Step::Action) | (_, Step::GiveWay { .. })
        )
    }
}

/// The action state machine of one connection. A new connection starts a new one, so an action
/// pending when the link drops is forgotten.
#[derive(Debug)]
pub(crate) struct Driver {
    timing: Timing,
    running: Option<Running>,
    /// How long the last forward move had moved when it was blocked, kept for the back-up.
    blocked_after: Option<Duration>,
    /// An alarm asked for during a turn: sent, and the turn cancelled, when the turn is over.
    alarm_after_turn: bool,
    /// The last collision heard with no forward move under way (a moving obstacle in reach).
    touched_at: Option<Duration>,
    /// The objects that touched the robot while it stood still or turned: only something that
    /// moves can, so a forward move one of them blocks at once waits for it to go.
    movers: Vec<String>,
    tracker: Option<Tracker>,
    /// The commands sent for the action under way, or the last one.
    commands: u32,
    /// Why the action under way will end unsure of the robot's place, if it will.
    unsure: Option<Unsure>,
}

impl Driver {
    /// An idle driver that times its moves only.
    pub(crate) fn new(timing: Timing) -> Self {
        Driver {
            timing,
            running: None,
            blocked_after: None,
            alarm_after_turn: false,
            touched_at: None,
            movers: Vec::new(),
            tracker: None,
            commands: 0,
            unsure: None,
        }
    }

    /// An idle driver that keeps a pose estimate in `locale` once a run begins.
    pub(crate) fn with_locale(timing: Timing, locale: Option<Locale>) -> Self {
        let mut driver = Driver::new(timing);
        driver.tracker = locale.map(|locale| Tracker {
            estimate: PoseEstimator::new(locale.geometry.clone(), Pos::new(0, 0), Heading::North),
            visited: Vec::new(),
            since_fix: [Vec::new(), Vec::new()],
            doubted: Vec::new(),
            since_speed: Vec::new(),
            locale,
            pose: None,
            backing: 0.0,
        });
        driver
    }

    /// When [`Driver::tick`] must be called next, if an action is under way.
    pub(crate) fn deadline(&self) -> Option<Duration> {
        self.running.map(|r| r.done_at)
    }

    /// Whether a turn is under way, when the robot must not be sent anything.
    pub(crate) fn is_turning(&self) -> bool {
        self.running.is_some_and(|r| {
            matches!(r.action, Action::TurnLeft | Action::TurnRight) && r.step == Step::Action
        })
    }

    /// The pose estimate, once a run has begun.
    pub(crate) fn estimate(&self) -> Option<Estimate> {
        self.tracker
            .as_ref()
            .filter(|t| t.pose.is_some())
            .map(|t| t.estimate.estimate())
    }

    /// Floor units per millisecond of a move: as `tile_ms` says, times what the wall stops
    /// have shown of the real speed.
    fn speed(&self, tracker: &Tracker) -> f64 {
        let tile = tracker
            .locale
            .geometry
            .tile_along(tracker.estimate.heading());
        tile / (self.timing.tile.as_secs_f64() * 1000.0).max(1.0) * tracker.estimate.speed_factor()
    }

    /// How long a forward move of one tile is sent for: `tile_ms`, at the learned speed.
    fn tile_time(&self) -> Duration {
        match &self.tracker {
            Some(tracker) => self
                .timing
                .tile
                .div_f64(tracker.estimate.speed_factor())
                .max(FRAME),
            None => self.timing.tile,
        }
    }

    /// What a turn waits beyond its own time for the page's frames: the original ends a turn
    /// only at the first frame after its tween, and drops a turn that comes before that, so at
    /// 10 frames a second a turn needs up to 100 ms more than it says. The page's frame time
    /// follows the speed learned (its robot steps once a frame, about 15 steps a tile at the
    /// original's default speed): a tenth of a tile's time is about one and a half frames.
    fn turn_frames(&self) -> Duration {
        if self.tracker.is_some() {
            self.tile_time() / 10
        } else {
            Duration::ZERO
        }
    }

    /// The application asks for something at `now`.
    ///
    /// One action at a time: an action requested while another runs is a bug in the caller; it
    /// is logged and rejected (not queued), since a queued move would start from a pose the
    /// caller has not seen yet.
    pub(crate) fn request(&mut self, now: Duration, request: RobotRequest, out: &mut Vec<Output>) {
        let action = match request {
            RobotRequest::Alarm => return self.alarm(out),
            RobotRequest::Begin { pose, .. } => return self.begin(pose, out),
            RobotRequest::Retime { tile_ms } => {
                self.timing.tile = Duration::from_millis(tile_ms.max(1));
                return;
            }
            RobotRequest::Nudge { forward, ms } => return self.nudge(now, forward, ms, out),
            RobotRequest::Act(action) => action,
        };
        if let Some(running) = self.running {
            warn!(
                ?action,
                running = ?running.action,
                "action requested while another runs: rejected"
            );
            return;
        }
        let timing = self.timing;
        self.commands = 0;
        self.unsure = None;
        let (took, step) = match action {
            Action::Forward => {
                let tile = self.tile_time();
                self.send(Command::MoveForward(millis(tile)), out);
                (tile, Step::Action)
            }
            Action::TurnLeft => {
                self.send(Command::TurnLeft(millis(timing.turn)), out);
                (timing.turn + self.turn_frames(), Step::Action)
            }
            Action::TurnRight => {
                self.send(Command::TurnRight(millis(timing.turn)), out);
                (timing.turn + self.turn_frames(), Step::Action)
            }
            Action::BackUp => self.back_up(out),
        };
        self.blocked_after = None;
        // A move meant to be stopped also waits for the collision's way back.
        let report = if matches!(step, Step::Behind { .. }) {
            timing.latency
        } else {
            Duration::ZERO
        };
        self.running = Some(Running {
            action,
            step,
            started: now,
            done_at: now + took + timing.settle + report,
        });
    }

    /// Sends `command` for the action under way, and counts it.
    fn send(&mut self, command: Command, out: &mut Vec<Output>) {
        self.commands = self.commands.saturating_add(1);
        out.push(Output::Send(command));
    }

    /// Whether the action under way may send one more command; if not, it ends unsure.
    fn may_send(&mut self) -> bool {
        if self.commands < MAX_COMMANDS_PER_ACTION {
            return true;
        }
        debug!(
            commands = self.commands,
            "the action's commands are spent: no more corrections"
        );
        self.unsure.get_or_insert(Unsure::BudgetSpent);
        false
    }

    /// Reports the action's end, `event`, after what it cost.
    fn finish(&mut self, event: RobotEvent, out: &mut Vec<Output>) {
        if let Some(unsure) = self.unsure {
            info!(%unsure, "the action ends unsure of where the robot is");
        }
        out.push(Output::Emit(RobotEvent::Effort {
            commands: self.commands,
            unsure: self.unsure.take(),
        }));
        out.push(Output::Emit(event));
    }

    /// How long a move that only a wall can end gets before the robot counts as not moving:
    /// [`REACH_PATIENCE`] times the time to cross the room along the heading at the speed
    /// believed, at least the time to cross it at the slowest speed the estimate learns (a
    /// page far slower than calibrated is slow, not stalled), and the delays.
    fn reach_patience(&self) -> Duration {
        let Some(tracker) = self.tracker.as_ref() else {
            return self.timing.tile + self.timing.settle;
        };
        let g = &tracker.locale.geometry;
        let heading = tracker.estimate.heading();
        let across = match shared::pose::axis_of(heading) {
            shared::pose::Axis::X => g.floor.0,
            shared::pose::Axis::Y => g.floor.1,
        };
        let tiles = across / g.tile_along(heading).max(f64::EPSILON);
        let slowest = self
            .timing
            .tile
            .mul_f64(tiles / shared::pose::SPEED_LIMITS.0);
        self.move_time(across).mul_f64(REACH_PATIENCE).max(slowest)
            + 2 * self.timing.latency
            + self.timing.settle
    }

    /// A short timed move for measuring; whole frames, so never under one.
    fn nudge(&mut self, now: Duration, forward: bool, ms: u64, out: &mut Vec<Output>) {
        if let Some(running) = self.running {
            warn!(running = ?running.action, "nudge requested while an action runs: rejected");
            return;
        }
        let took = Duration::from_millis(ms).max(FRAME);
        let (command, action) = if forward {
            (Command::MoveForward(millis(took)), Action::Forward)
        } else {
            (Command::MoveBackward(millis(took)), Action::BackUp)
        };
        out.push(Output::Send(command));
        if let Some(tracker) = &mut self.tracker {
            tracker.pose = None;
        }
        self.running = Some(Running {
            action,
            step: Step::Nudge,
            started: now,
            done_at: now + took + self.timing.settle,
        });
    }

    /// A run begins with the robot on `pose`: track it from there.
    fn begin(&mut self, pose: Pose, out: &mut Vec<Output>) {
        let Some(tracker) = &mut self.tracker else {
            return;
        };
        tracker.estimate.reset(pose.pos, pose.heading);
        tracker.pose = Some(pose);
        let (across, down) = tracker.locale.geometry.tiles;
        tracker.visited = vec![false; usize::from(across) * usize::from(down)];
        tracker.since_fix = [Vec::new(), Vec::new()];
        tracker.since_speed = Vec::new();
        tracker.doubted = vec![0; tracker.visited.len()];
        tracker.visit();
        let estimate = tracker.estimate.estimate();
        out.push(Output::Emit(RobotEvent::Pose {
            estimate,
            correction: None,
        }));
    }

    /// The back-up after a blocked forward move: by the estimate to the tile's centre when
    /// tracking, else for as long as the blocked move had moved.
    ///
    /// How far a blocked move got is known only as well as the relay's delay (the original's
    /// first frame comes 7–160 ms after a command: up to a unit either way), and once the robot
    /// turns that doubt is across its path, where half a unit is enough to brush the padded
    /// obstacle beside it. So when the doubt is more than half the tolerance and the robot has
    /// stood on every tile behind it, it backs up until the wall behind stops it, and the
    /// follow-up brings it forward to the tile's centre by the corrected estimate.
    fn back_up(&mut self, out: &mut Vec<Output>) -> (Duration, Step) {
        let step = self.distance(FRAME);
        if let Some((tracker, pos)) = self.tracked() {
            let doubt = tracker.estimate.sigma_along();
            if doubt > tracker.locale.tolerance / 2.0 {
                if let Some(tiles) = tracker.clear_behind() {
                    let geometry = &tracker.locale.geometry;
                    let heading = tracker.estimate.heading();
                    let side = geometry.tile_along(heading);
                    let stop = f64::from(tiles) * side + side / 2.0 - geometry.wall_clearance;
                    let gap = stop + tracker.estimate.offset_along(pos);
                    let distance = (gap + 3.0 * doubt + 2.0 * step).max(2.0 * step);
                    let took = self.move_time(distance);
                    debug!(distance, tiles, "backing up to the wall behind");
                    self.send(Command::MoveBackward(millis(took)), out);
                    return (
                        took,
                        Step::Behind {
                            distance,
                            endless: false,
                        },
                    );
                }
            }
            let distance = tracker.estimate.offset_along(pos).max(0.0);
            let took = self.move_time(distance);
            let sent = took >= FRAME;
            if let Some(tracker) = self.tracker.as_mut() {
                tracker.backing = if sent { distance } else { 0.0 };
            }
            if sent {
                self.send(Command::MoveBackward(millis(took)), out);
                return (took, Step::Action);
            }
            debug!(distance, "back-up shorter than a frame: not sent");
            return (Duration::ZERO, Step::Action);
        }
        let moved = self.blocked_after.unwrap_or_else(|| {
            warn!("back-up without a blocked forward move: nothing to back up");
            Duration::ZERO
        });
        if moved >= FRAME {
            self.send(Command::MoveBackward(millis(moved)), out);
            (moved, Step::Action)
        } else {
            debug!(?moved, "back-up shorter than a frame: not sent");
            (Duration::ZERO, Step::Action)
        }
    }

    /// The tracker and the tile the robot is on, while a run is tracked.
    fn tracked(&self) -> Option<(&Tracker, Pos)> {
        let tracker = self.tracker.as_ref()?;
        Some((tracker, tracker.pose?.pos))
    }

    /// How long a move of `distance` units takes.
    fn move_time(&self, distance: f64) -> Duration {
        let Some(tracker) = &self.tracker else {
            return Duration::ZERO;
        };
        let ms = distance.abs() / self.speed(tracker);
        Duration::from_secs_f64((ms / 1000.0).clamp(0.0, 3600.0))
    }

    /// The distance a move of `time` covers.
    fn distance(&self, time: Duration) -> f64 {
        self.tracker
            .as_ref()
            .map_or(0.0, |t| self.speed(t) * time.as_secs_f64() * 1000.0)
    }

    /// Stops the robot now and cancels the action under way without reporting it done; during a
    /// turn the alarm waits for the turn's end, as the original breaks on commands mid-turn.
    fn alarm(&mut self, out: &mut Vec<Output>) {
        self.blocked_after = None;
        if self.is_turning() {
            debug!("alarm during a turn: sent when the turn ends");
            self.alarm_after_turn = true;
            return;
        }
        if let Some(running) = self.running.take() {
            info!(action = ?running.action, "action cancelled by an alarm");
            let tile = self.distance(self.timing.tile);
            if let Some(tracker) = &mut self.tracker {
                // Stopped somewhere along the move: the estimate no longer knows where.
                tracker.estimate.moved_until_stopped(0.0, tile);
                tracker.pose = None;
            }
        }
        out.push(Output::Send(Command::Alarm));
    }

    /// A sonar reported `distance` at `now`.
    pub(crate) fn sonar(&mut self, name: &str, distance: i64, out: &mut Vec<Output>) {
        if self.running.is_some_and(|r| r.translating()) {
            // Heard mid-move: the estimate has not moved yet; the sonar repeats itself.
            return;
        }
        let Some(tracker) = &mut self.tracker else {
            return;
        };
        let Some((_, place)) = tracker.locale.sonars.iter().find(|(n, _)| n == name) else {
            return;
        };
        let c = tracker.estimate.sonar(place, distance);
        if tracker.pose.is_some() {
            let correction = PoseCorrection {
                by: c.by,
                axis: c.axis,
                cause: "sonar",
            };
            self.fixed(c.axis, c.drift, out);
            self.note(Some(correction), out);
        }
    }

    /// Tells the tiles in doubt when a fix along `axis` found the robot `drift` units from
    /// where it was believed (see [`Tracker::fixed`]).
    fn fixed(&mut self, axis: shared::pose::Axis, drift: f64, out: &mut Vec<Output>) {
        self.fixed_at_speed(axis, drift, None, out);
    }

    /// As [`Driver::fixed`], for a wall stop that also learned the speed: `speed` is the
    /// factor moves were timed with before it and the one learned. The tiles entered since
    /// the speed was last confirmed that the difference misplaced are in doubt too.
    fn fixed_at_speed(
        &mut self,
        axis: shared::pose::Axis,
        drift: f64,
        speed: Option<(f64, f64)>,
        out: &mut Vec<Output>,
    ) {
        let Some(tracker) = self.tracker.as_mut() else {
            return;
        };
        let mut tiles = tracker.fixed(axis, drift).unwrap_or_default();
        if !tiles.is_empty() {
            info!(
                drift,
                tiles = tiles.len(),
                "the robot was far from where it was believed: its last tiles in doubt"
            );
        }
        if let Some((before, learned)) = speed {
            let misplaced = tracker.speed_learned(before, learned, &tiles);
            if !misplaced.is_empty() {
                info!(
                    before,
                    learned,
                    tiles = misplaced.len(),
                    "the speed was misjudged: the tiles entered far from their walls in doubt"
                );
            }
            tiles.extend(misplaced);
        }
        if !tiles.is_empty() {
            out.push(Output::Emit(RobotEvent::Doubt { tiles }));
        }
    }

    /// Emits the estimate with `correction` if it is worth a line in the log.
    fn note(&self, correction: Option<PoseCorrection>, out: &mut Vec<Output>) {
        let Some(tracker) = &self.tracker else { return };
        if correction.is_some() {
            // A wall's correction is measured against the timing of the move it stopped, which
            // is only as good as the relay's delay: below that it says nothing about drift.
            let timing = self.distance(2 * tracker.locale.latency_jitter + FRAME);
            let worth = correction.filter(|c| {
                let noise = if c.cause == "wall" { timing } else { 0.0 };
                c.by.abs() > tracker.locale.tolerance / 2.0 + noise
            });
            self.emit_estimate(worth, out);
        }
    }

    fn emit_estimate(&self, correction: Option<PoseCorrection>, out: &mut Vec<Output>) {
        if let Some(estimate) = self.estimate() {
            out.push(Output::Emit(RobotEvent::Pose {
                estimate,
                correction,
            }));
        }
    }

    /// Time has passed: reports the action under way done once its time is up.
    pub(crate) fn tick(&mut self, now: Duration, out: &mut Vec<Output>) {
        let Some(running) = self.running else { return };
        if now < running.done_at {
            return;
        }
        self.running = None;
        if running.step == Step::Nudge {
            out.push(Output::Emit(RobotEvent::Nudged { blocked: false }));
            return;
        }
        if let Step::GiveWay { .. } = running.step {
            if !self.may_send() {
                info!("a moving obstacle keeps coming back: blocked");
                self.blocked_after = Some(Duration::ZERO);
                if self.tracked().is_some() {
                    self.emit_estimate(None, out);
                }
                return self.finish(RobotEvent::Blocked { wall: false }, out);
            }
            debug!("no touch for a while: the forward move again");
            let tile = self.tile_time();
            self.send(Command::MoveForward(millis(tile)), out);
            self.running = Some(Running {
                action: running.action,
                step: Step::Action,
                started: now,
                done_at: now + tile + self.timing.settle,
            });
            return;
        }
        if std::mem::take(&mut self.alarm_after_turn) {
            self.send(Command::Alarm, out);
            // The turn ran to its end: the robot faces where it was turning to.
            if let Some(tracker) = self.tracker.as_mut() {
                let tiles = tracker.locale.geometry.tiles;
                if let Some(after) = tracker
                    .pose
                    .and_then(|pose| pose.after(running.action, tiles.0, tiles.1))
                {
                    tracker.estimate.turned(after.heading);
                    tracker.pose = Some(after);
                    self.emit_estimate(None, out);
                }
            }
            return;
        }
        let tile_sigma = self.distance(FRAME);
        let speed = self.tracker.as_ref().map_or(0.0, |t| self.speed(t));
        let Some((tracker, pose)) = self
            .tracker
            .as_mut()
            .and_then(|t| t.pose.map(|pose| (t, pose)))
        else {
            self.finish(RobotEvent::Done(running.action), out);
            return;
        };
        let tiles = tracker.locale.geometry.tiles;
        match running.step {
            Step::Action => {
                match running.action {
                    Action::Forward => {
                        let tile = tracker.locale.geometry.tile_along(pose.heading);
                        tracker.estimate.moved(tile, tile_sigma);
                        tracker.pose = pose.after(Action::Forward, tiles.0, tiles.1).or(Some(pose));
                        tracker.visit();
                    }
                    Action::TurnLeft | Action::TurnRight => {
                        if let Some(after) = pose.after(running.action, tiles.0, tiles.1) {
                            tracker.estimate.turned(after.heading);
                            tracker.pose = Some(after);
                        }
                    }
                    Action::BackUp => {
                        let back = std::mem::take(&mut tracker.backing);
                        tracker.estimate.moved(-back, tile_sigma / 2.0);
                    }
                }
                self.follow_up(now, running.action, out);
            }
            // Sent again, or answered, above.
            Step::GiveWay { .. } | Step::Nudge => {}
            Step::Recentre { distance } => {
                tracker.estimate.moved(distance, tile_sigma / 2.0);
                self.done(running.action, out);
            }
            Step::Touch {
                endless: true,
                distance,
            }
            | Step::Behind {
                endless: true,
                distance,
            } => {
                // Far longer than the room takes to cross, and still no wall: the robot is not
                // moving, and nothing it is told will show where it is.
                warn!(
                    distance,
                    speed, "the robot does not move: a move only a wall can end met none"
                );
                tracker.pose = None;
                self.send(Command::Alarm, out);
                self.finish(RobotEvent::Stalled, out);
            }
            Step::Touch { distance, .. } | Step::Behind { distance, .. } => {
                // No wall where the estimate puts one within its doubt: the robot is short of
                // it, slower than believed or not moving. Not a touch: the move it was timed
                // for counts as sent, and the robot goes on until the wall stops it, whose
                // timing tells how far it really was.
                let back = matches!(running.step, Step::Behind { .. });
                tracker
                    .estimate
                    .moved(if back { -distance } else { distance }, tile_sigma);
                if !self.may_send() {
                    warn!(distance, "touching the wall: no collision came");
                    self.unsure = Some(Unsure::NoTouch);
                    self.done(running.action, out);
                    return;
                }
                info!(
                    distance,
                    speed, "touching the wall: no collision came; on until the wall"
                );
                let patience = self.reach_patience();
                let (command, step) = if back {
                    (
                        Command::MoveBackward(-1),
                        Step::Behind {
                            distance,
                            endless: true,
                        },
                    )
                } else {
                    (
                        Command::MoveForward(-1),
                        Step::Touch {
                            distance,
                            endless: true,
                        },
                    )
                };
                self.send(command, out);
                self.running = Some(Running {
                    action: running.action,
                    step,
                    started: now,
                    done_at: now + patience,
                });
            }
        }
    }

    /// After an action's own command: closes the loop on the axis of travel (touch the wall,
    /// or recentre), then reports the action done.
    fn follow_up(&mut self, now: Duration, action: Action, out: &mut Vec<Output>) {
        let step = self.distance(FRAME);
        if let Some((tracker, pos)) = self.tracked() {
            let heading = tracker.estimate.heading();
            let geometry = tracker.locale.geometry.clone();
            let doubt = tracker.estimate.sigma_along();
            if geometry.against_wall(pos, heading) && doubt > tracker.locale.tolerance / 2.0 {
                // Where a wall stop would leave the centre, past the tile's centre.
                let half = geometry.tile_along(heading) / 2.0;
                let stop = half - geometry.wall_clearance;
                let gap = stop - tracker.estimate.offset_along(pos);
                let distance = (gap + 3.0 * doubt + 2.0 * step).max(2.0 * step);
                let took = self.move_time(distance);
                if took >= FRAME && self.may_send() {
                    debug!(
                        distance,
                        "touching the wall ahead to know where the robot is"
                    );
                    self.send(Command::MoveForward(millis(took)), out);
                    self.running = Some(Running {
                        action,
                        step: Step::Touch {
                            distance,
                            endless: false,
                        },
                        started: now,
                        done_at: now + took + self.timing.settle + self.timing.latency,
                    });
                    return;
                }
            }
        }
        if !self.recentre(now, action, out) {
            self.done(action, out);
        }
    }

    /// Sends a short move to the tile's centre if the estimate is off it by more than the
    /// tolerance; `false` if none is needed or possible.
    fn recentre(&mut self, now: Duration, action: Action, out: &mut Vec<Output>) -> bool {
        let Some((tracker, pos)) = self.tracked() else {
            return false;
        };
        let offset = tracker.estimate.offset_along(pos);
        if offset.abs() <= tracker.locale.tolerance {
            return false;
        }
        let took = self.move_time(offset);
        if took < FRAME || !self.may_send() {
            return false;
        }
        let command = if offset > 0.0 {
            Command::MoveBackward(millis(took))
        } else {
            Command::MoveForward(millis(took))
        };
        debug!(offset, "recentring on the tile");
        self.send(command, out);
        self.running = Some(Running {
            action,
            step: Step::Recentre { distance: -offset },
            started: now,
            done_at: now + took + self.timing.settle,
        });
        true
    }

    /// Reports `action` done, with the estimate.
    fn done(&mut self, action: Action, out: &mut Vec<Output>) {
        self.emit_estimate(None, out);
        self.finish(RobotEvent::Done(action), out);
    }
}

/// A duration as the protocol's whole milliseconds.
fn millis(duration: Duration) -> i64 {
    i64::try_from(crate::clock::millis(duration)).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests;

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
//! - a correction stopped by an obstacle is not tried again;
//! - one action sends at most [`MAX_COMMANDS_PER_ACTION`] commands, its own and every
//!   correction together; what is left undone then is reported as [`Unsure`], with the count,
//!   in a [`RobotEvent::Effort`] before the action's end.
//!
//! Headings are exact quarter turns (the original tweens exactly ±90°); nothing in the protocol
//! could correct them anyway.

use super::config::{RobotConfig, MIN_TURN_MS};
use crate::protocol::Command;
use crate::supervisor::{PoseCorrection, RobotEvent, RobotRequest, Unsure};
use shared::pose::{Estimate, Geometry, PoseEstimator, SonarPlace};
use shared::{Action, Heading, Pos, Pose};
use std::time::Duration;
use tracing::{debug, info, warn};

/// One animation frame of the original at 60 frames per second: a back-up shorter than this
/// would not move the robot at all, so it is not sent.
pub(crate) const FRAME: Duration = Duration::from_micros(16_667);

/// A collision heard this soon before a forward move's command, with no move under way, is a
/// moving obstacle touching the robot (it sends one every frame while in reach, at 25 fps and
/// up): a collision right after the command is then more of the same, not the tile ahead.
const TOUCH_RECENT: Duration = Duration::from_millis(100);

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

/// The estimate, and the tile pose it is kept to.
#[derive(Debug)]
struct Tracker {
    locale: Locale,
    estimate: PoseEstimator,
    /// The tile pose, as the cleaner has it; `None` until a run begins.
    pose: Option<Pose>,
    /// How far the back-up under way drives back.
    backing: f64,
    /// The tiles the robot's centre has stood on this run, row by row: free of anything fixed,
    /// so a move back over them meets nothing but a moving obstacle.
    visited: Vec<bool>,
    /// Per axis (x, y), the tiles entered since that coordinate was last fixed by a wall or a
    /// sonar: the ones in doubt if the fix finds the robot far from where it was believed.
    since_fix: [Vec<Pos>; 2],
    /// How often each tile was put in doubt this run: each is cleaned again
    /// [`MAX_DOUBTS_PER_TILE`] times at most, so a page whose rate keeps swinging cannot keep
    /// the run re-cleaning for ever.
    doubted: Vec<u8>,
}

impl Tracker {
    fn index(&self, pos: Pos) -> usize {
        usize::from(pos.y) * usize::from(self.locale.geometry.tiles.0) + usize::from(pos.x)
    }

    /// Notes that the robot stands on its tile.
    fn visit(&mut self) {
        if let Some(pose) = self.pose {
            let i = self.index(pose.pos);
            if let Some(seen) = self.visited.get_mut(i) {
                *seen = true;
            }
            self.note_since_fix(pose.pos);
        }
    }

    /// Notes `pos` among the tiles since the last fix on each axis: a tile entered, or one
    /// found blocked by where the robot was believed, in doubt if a fix finds it far off.
    fn note_since_fix(&mut self, pos: Pos) {
        let most = self.visited.len();
        for tiles in &mut self.since_fix {
            if tiles.len() < most && tiles.last() != Some(&pos) {
                tiles.push(pos);
            }
        }
    }

    /// Notes that the robot was not on `pos` after all.
    fn unvisit(&mut self, pos: Pos) {
        let i = self.index(pos);
        if let Some(seen) = self.visited.get_mut(i) {
            *seen = false;
        }
    }

    /// A fix moved the estimate by `by` along `axis`: of the tiles entered (or found blocked)
    /// since the last fix on it, those where the drift had already grown past half a tile are
    /// in doubt, and no longer count as visited. Drift grows with the distance driven (a speed
    /// misjudged), so the k-th of n tiles is taken to be `by × k / n` off: a lane misjudged by
    /// a tile at its end cleans its second half again, not all of it.
    fn fixed(&mut self, axis: shared::pose::Axis, by: f64) -> Option<Vec<Pos>> {
        let (i, side) = match axis {
            shared::pose::Axis::X => (0, self.locale.geometry.tile().0),
            shared::pose::Axis::Y => (1, self.locale.geometry.tile().1),
        };
        let tiles = std::mem::take(&mut self.since_fix[i]);
        if by.abs() < side / 2.0 || tiles.is_empty() || self.pose.is_none() {
            return None;
        }
        let n = tiles.len() as f64;
        let tiles: Vec<Pos> = tiles
            .into_iter()
            .enumerate()
            .filter(|&(k, _)| by.abs() * (k as f64 + 1.0) / n >= side / 2.0)
            .map(|(_, pos)| pos)
            .filter(|pos| {
                let j = self.index(*pos);
                match self.doubted.get_mut(j) {
                    Some(times) if *times < MAX_DOUBTS_PER_TILE => {
                        *times += 1;
                        true
                    }
                    _ => false,
                }
            })
            .collect();
        for &pos in &tiles {
            self.unvisit(pos);
        }
        (!tiles.is_empty()).then_some(tiles)
    }

    /// How many tiles lie behind the robot up to the wall, if it has stood on all of them.
    fn clear_behind(&self) -> Option<u16> {
        let pose = self.pose?;
        let (across, down) = self.locale.geometry.tiles;
        let back = pose.heading.opposite();
        let mut pos = pose.pos;
        let mut tiles = 0;
        while let Some(next) = pos.step(back, across, down) {
            if !self.visited.get(self.index(next)).copied().unwrap_or(false) {
                return None;
            }
            pos = next;
            tiles += 1;
        }
        Some(tiles)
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
            RobotRequest::Begin(pose) => return self.begin(pose, out),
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
            let tracker = self.tracker.as_mut().expect("tracked");
            if took >= FRAME {
                tracker.backing = distance;
                self.send(Command::MoveBackward(millis(took)), out);
                return (took, Step::Action);
            }
            tracker.backing = 0.0;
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

    /// The robot reported a collision at `now`. Only one during a forward move means the tile
    /// ahead is blocked; any other is a moving obstacle brushing a robot that is not advancing.
    pub(crate) fn collision(&mut self, now: Duration, object: &str, out: &mut Vec<Output>) {
        let wall = object == crate::protocol::FLOOR_BORDER;
        let Some(running) = self.running else {
            if !wall {
                self.touched_at = Some(now);
            }
            return debug!(object, "collision ignored: standing still");
        };
        if running.step == Step::Nudge {
            if running.action == Action::Forward {
                self.running = None;
                out.push(Output::Emit(RobotEvent::Nudged { blocked: true }));
            }
            return;
        }
        // A page that answers is rendering.
        let forward = match running.step {
            Step::Action => running.action == Action::Forward,
            Step::Recentre { distance } => distance > 0.0,
            Step::Touch { .. } | Step::Behind { .. } => true,
            // Answered above.
            Step::Nudge => return,
            Step::GiveWay { since } => {
                if now.saturating_sub(since) < MAX_GIVE_WAY {
                    self.touched_at = Some(now);
                    self.running = Some(Running {
                        done_at: now + TOUCH_QUIET,
                        ..running
                    });
                    return;
                }
                info!(
                    object,
                    "a moving obstacle keeps touching the robot: blocked"
                );
                self.running = None;
                self.blocked_after = Some(Duration::ZERO);
                if self.tracked().is_some() {
                    self.emit_estimate(None, out);
                }
                return self.finish(RobotEvent::Blocked { wall }, out);
            }
        };
        if !forward {
            if !wall {
                self.touched_at = Some(now);
            }
            return debug!(object, action = ?running.action, "collision ignored");
        }
        let elapsed = now.saturating_sub(running.started);
        let at_once = elapsed <= 2 * FRAME + self.timing.latency;
        let touched = self
            .touched_at
            .is_some_and(|t| t + TOUCH_RECENT >= running.started);
        if at_once && touched && !wall && running.step == Step::Action {
            info!(
                object,
                "a moving obstacle is touching the robot: waiting for it to go"
            );
            self.touched_at = Some(now);
            self.running = Some(Running {
                step: Step::GiveWay { since: now },
                started: now,
                done_at: now + TOUCH_QUIET,
                ..running
            });
            return;
        }
        // A collision heard within two frames and the latency of sending the command is one
        // the robot met at once, before moving: the usual bump into a tile-sized obstacle next
        // to it. Backing up then would only push it off the grid. Otherwise the move began at
        // the robot's first frame after the command came, half a frame late on average: take
        // that off with the latency.
        let moved = if at_once {
            Duration::ZERO
        } else {
            elapsed.saturating_sub(self.timing.latency + FRAME / 2)
        };
        self.running = None;
        if self.tracked().is_none() {
            info!(object, ?moved, "forward move blocked");
            self.blocked_after = Some(moved.min(self.timing.tile));
            self.finish(RobotEvent::Blocked { wall }, out);
            return;
        }
        let step = self.distance(FRAME);
        let speed = self.tracker.as_ref().map_or(0.0, |t| self.speed(t));
        let tracker = self.tracker.as_mut().expect("tracked");
        let jitter = speed * tracker.locale.latency_jitter.as_secs_f64() * 1000.0 + step;
        let pose = tracker.pose.expect("tracked");
        let geometry = tracker.locale.geometry.clone();
        let got = speed * moved.as_secs_f64() * 1000.0;
        let behind = matches!(running.step, Step::Behind { .. });
        let correction = wall.then(|| {
            // What the wall corrects is where the timing alone would have put the robot.
            tracker
                .estimate
                .moved(if behind { -got } else { got }, jitter);
            let factor = tracker.estimate.speed_factor();
            let c = if behind {
                tracker.estimate.at_wall_behind(step)
            } else {
                tracker.estimate.at_wall(step)
            };
            let learned = tracker.estimate.speed_factor();
            if (learned - factor).abs() > 0.002 {
                debug!(factor = learned, "speed learned from a wall stop");
            }
            (
                PoseCorrection {
                    by: c.by,
                    axis: c.axis,
                    cause: "wall",
                },
                c.drift,
            )
        });
        if let Some((c, drift)) = correction {
            self.fixed(c.axis, drift, out);
        }
        let correction = correction.map(|(c, _)| c);
        let Some(tracker) = self.tracker.as_mut() else {
            return;
        };
        match running.step {
            Step::Action => {
                let ahead = pose
                    .pos
                    .step(pose.heading, geometry.tiles.0, geometry.tiles.1);
                if wall && ahead.is_some() {
                    // It overshot onto the tile ahead, or (believed short of it) was further
                    // on than believed: the wall, which stands beyond the room's last tiles,
                    // put the estimate right. Arrived, and the follow-up brings the robot back
                    // to the tile's centre; a wall is never an obstacle on a tile.
                    if ahead.is_some_and(|b| geometry.against_wall(b, pose.heading)) {
                        info!("the wall stopped the robot on the tile it was moving onto");
                    } else {
                        info!("the wall stopped the robot: it was further on than believed");
                    }
                    tracker.pose = pose
                        .after(Action::Forward, geometry.tiles.0, geometry.tiles.1)
                        .or(Some(pose));
                    tracker.visit();
                    self.note(correction, out);
                    self.follow_up(now, Action::Forward, out);
                    return;
                }
                if !wall {
                    if let Some(ahead) = ahead {
                        tracker.note_since_fix(ahead);
                    }
                    // The obstacle's edge is unknown; the robot got no further than a tile and
                    // a half, less the clearance the obstacle keeps.
                    let limit =
                        1.5 * geometry.tile_along(pose.heading) - tracker.locale.obstacle_clearance;
                    tracker
                        .estimate
                        .moved_until_stopped(got.clamp(0.0, limit.max(0.0)), jitter);
                }
                info!(object, ?moved, "forward move blocked");
                self.note(correction, out);
                self.emit_estimate(None, out);
                self.finish(RobotEvent::Blocked { wall }, out);
            }
            // A robot giving way, or nudged, has returned above.
            Step::Nudge => {}
            Step::Recentre { .. }
            | Step::Touch { .. }
            | Step::Behind { .. }
            | Step::GiveWay { .. } => {
                if !wall {
                    // Stopped by something else (a moving obstacle): timed only.
                    let got = got.max(0.0);
                    tracker
                        .estimate
                        .moved_until_stopped(if behind { -got } else { got }, jitter);
                }
                self.note(correction, out);
                if !wall
                    && matches!(running.step, Step::Touch { .. })
                    && running.action == Action::Forward
                {
                    // A wall was to be touched and something else stopped the robot: it was
                    // short of the tile believed, with that something between it and the wall.
                    // The move onto the tile was blocked after all: the tile stays unentered,
                    // found blocked, and the back-up (by the wall behind, the estimate being
                    // unsure) finds out how far short the robot was.
                    info!(
                        object,
                        "touching the wall, the robot met something else: short of its tile"
                    );
                    let back =
                        pose.pos
                            .step(pose.heading.opposite(), geometry.tiles.0, geometry.tiles.1);
                    if let (Some(back), Some(tracker)) = (back, self.tracker.as_mut()) {
                        tracker.unvisit(pose.pos);
                        tracker.note_since_fix(pose.pos);
                        tracker.pose = Some(Pose {
                            pos: back,
                            heading: pose.heading,
                        });
                        self.blocked_after = Some(moved.min(self.timing.tile));
                        self.emit_estimate(None, out);
                        return self.finish(RobotEvent::Blocked { wall: false }, out);
                    }
                }
                if !wall && matches!(running.step, Step::Recentre { .. }) {
                    // A recentring that something stops would only meet it again: the estimate
                    // and the room disagree, and trying again does not correct.
                    info!(object, "a recentring was blocked: not tried again");
                    self.unsure.get_or_insert(Unsure::CorrectionBlocked);
                    self.done(running.action, out);
                    return;
                }
                // Back from the wall (or whatever stopped it) to the tile's centre.
                if !self.recentre(now, running.action, out) {
                    self.done(running.action, out);
                }
            }
        }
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
        let Some(tracker) = self.tracker.as_mut() else {
            return;
        };
        if let Some(tiles) = tracker.fixed(axis, drift) {
            info!(
                drift,
                tiles = tiles.len(),
                "the robot was far from where it was believed: its last tiles in doubt"
            );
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
        let Some(tracker) = self.tracker.as_mut().filter(|t| t.pose.is_some()) else {
            self.finish(RobotEvent::Done(running.action), out);
            return;
        };
        let pose = tracker.pose.expect("tracked");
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
mod tests {
    use super::*;
    use shared::{Heading, Pos, Pose};

    const TIMING: Timing = Timing {
        tile: Duration::from_millis(250),
        turn: Duration::from_millis(300),
        settle: Duration::from_millis(30),
        latency: Duration::ZERO,
    };

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    struct Harness {
        driver: Driver,
    }

    impl Harness {
        fn new() -> Self {
            Harness {
                driver: Driver::new(TIMING),
            }
        }
        fn request(&mut self, at: u64, request: RobotRequest) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.request(ms(at), request, &mut out);
            strip(out)
        }
        fn act(&mut self, at: u64, action: Action) -> Vec<Output> {
            self.request(at, RobotRequest::Act(action))
        }
        fn collision(&mut self, at: u64) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.collision(ms(at), "table", &mut out);
            strip(out)
        }
        fn tick(&mut self, at: u64) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.tick(ms(at), &mut out);
            strip(out)
        }
    }

    /// What the driver said, less the cost reports before each end.
    fn strip(mut out: Vec<Output>) -> Vec<Output> {
        out.retain(|o| !matches!(o, Output::Emit(RobotEvent::Effort { .. })));
        out
    }

    /// The cost reports among what the driver said.
    fn efforts(out: &[Output]) -> Vec<(u32, Option<Unsure>)> {
        out.iter()
            .filter_map(|o| match o {
                Output::Emit(RobotEvent::Effort { commands, unsure }) => Some((*commands, *unsure)),
                _ => None,
            })
            .collect()
    }

    fn done(action: Action) -> Vec<Output> {
        vec![Output::Emit(RobotEvent::Done(action))]
    }

    #[test]
    fn the_latency_is_taken_off_a_blocked_move_and_an_immediate_bump_backs_up_nothing() {
        let timing = Timing {
            latency: ms(40),
            ..TIMING
        };
        let mut driver = Driver::new(timing);
        let mut out = Vec::new();
        // Heard 70 ms after sending: within two frames and the latency: it never moved.
        driver.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        driver.collision(ms(70), "table", &mut out);
        out.clear();
        driver.request(ms(60), RobotRequest::Act(Action::BackUp), &mut out);
        assert!(out.is_empty(), "no back-up sent: {out:?}");
        driver.tick(ms(60) + timing.settle, &mut out);
        assert_eq!(strip(out.clone()), done(Action::BackUp));
        // Heard 198 ms after sending: it had moved for about 150 (less half a frame).
        out.clear();
        driver.request(ms(1000), RobotRequest::Act(Action::Forward), &mut out);
        driver.collision(ms(1199), "cat", &mut out);
        out.clear();
        driver.request(ms(1200), RobotRequest::Act(Action::BackUp), &mut out);
        assert_eq!(out, vec![Output::Send(Command::MoveBackward(150))]);
    }

    #[test]
    fn a_forward_move_is_done_after_a_tile_and_the_settling_time() {
        let mut h = Harness::new();
        assert_eq!(
            h.act(1000, Action::Forward),
            vec![Output::Send(Command::MoveForward(250))]
        );
        assert_eq!(h.driver.deadline(), Some(ms(1280)));
        assert_eq!(h.tick(1279), vec![]);
        assert_eq!(h.tick(1280), done(Action::Forward));
        assert_eq!(h.driver.deadline(), None);
    }

    #[test]
    fn turns_take_the_turn_time_and_block_other_actions() {
        let mut h = Harness::new();
        assert_eq!(
            h.act(0, Action::TurnLeft),
            vec![Output::Send(Command::TurnLeft(300))]
        );
        assert!(h.driver.is_turning());
        assert_eq!(h.act(100, Action::Forward), vec![], "rejected mid-turn");
        assert_eq!(h.tick(330), done(Action::TurnLeft));
        assert_eq!(
            h.act(330, Action::TurnRight),
            vec![Output::Send(Command::TurnRight(300))]
        );
        assert_eq!(h.tick(660), done(Action::TurnRight));
    }

    #[test]
    fn a_turn_is_never_shorter_than_50_ms() {
        let config = RobotConfig {
            turn_ms: 10,
            ..RobotConfig::default()
        };
        let mut driver = Driver::new(Timing::new(&config, 1.0));
        let mut out = Vec::new();
        driver.request(ms(0), RobotRequest::Act(Action::TurnRight), &mut out);
        assert_eq!(out, vec![Output::Send(Command::TurnRight(50))]);
    }

    #[test]
    fn the_settling_time_is_never_under_the_real_minimum() {
        let config = RobotConfig::default();
        assert_eq!(Timing::new(&config, 1.0).settle, ms(30));
        assert_eq!(Timing::new(&config, 50.0).settle, ms(500));
    }

    #[test]
    fn r_avoid_mobile_a_mover_touching_the_robot_is_waited_for_not_taken_for_the_tile_ahead() {
        let mut h = Harness::new();
        // A moving obstacle in reach of the robot standing still: a collision every frame.
        for at in [0, 40, 80] {
            assert_eq!(h.collision(at), vec![], "standing still");
        }
        h.act(90, Action::Forward);
        // More of the same right after the command: the tile ahead is not what stopped it.
        assert_eq!(h.collision(100), vec![]);
        assert_eq!(h.collision(140), vec![]);
        assert_eq!(h.tick(389), vec![], "touched 250 ms ago at most");
        assert_eq!(
            h.tick(390),
            vec![Output::Send(Command::MoveForward(250))],
            "gone: the move again"
        );
        assert_eq!(h.tick(669), vec![]);
        assert_eq!(h.tick(670), done(Action::Forward));
    }

    #[test]
    fn r_avoid_mobile_a_mover_that_stays_in_reach_blocks_the_move_in_the_end() {
        let mut h = Harness::new();
        h.collision(0);
        h.act(10, Action::Forward);
        let mut at = 20;
        let blocked = loop {
            let out = h.collision(at);
            if !out.is_empty() {
                break out;
            }
            assert!(at < 16_000, "gave way for ever");
            at += 40;
        };
        assert_eq!(
            blocked,
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
        assert!(at >= 15_000, "gave way for 15 s first, not {at} ms");
        // Blocked at once: the back-up has nothing to undo, so sends nothing.
        assert_eq!(h.act(at, Action::BackUp), vec![]);
    }

    #[test]
    fn a_collision_at_once_with_no_touch_before_still_blocks() {
        let mut h = Harness::new();
        h.collision(0);
        h.act(500, Action::Forward);
        assert_eq!(
            h.collision(510),
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
    }

    #[test]
    fn a_collision_during_a_forward_move_blocks_it_and_the_back_up_undoes_it() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.collision(120),
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
        assert_eq!(h.driver.deadline(), None, "a blocked move is over");
        assert_eq!(h.tick(1000), vec![], "and never reported done");
        // 120 ms, less half a frame for the first frame's wait.
        assert_eq!(
            h.act(1000, Action::BackUp),
            vec![Output::Send(Command::MoveBackward(111))]
        );
        assert_eq!(h.tick(1140), vec![]);
        assert_eq!(h.tick(1142), done(Action::BackUp));
    }

    #[test]
    fn a_collision_late_in_the_settling_time_still_blocks_and_backs_up_one_tile_at_most() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.collision(270),
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
        assert_eq!(
            h.act(300, Action::BackUp),
            vec![Output::Send(Command::MoveBackward(250))]
        );
    }

    #[test]
    fn a_back_up_shorter_than_a_frame_is_not_sent_but_still_done() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        h.collision(16);
        assert_eq!(h.act(20, Action::BackUp), vec![]);
        assert_eq!(h.tick(49), vec![]);
        assert_eq!(h.tick(50), done(Action::BackUp));
    }

    #[test]
    fn a_back_up_remembers_only_the_last_blocked_move() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        h.collision(100);
        h.act(100, Action::TurnLeft);
        h.tick(430);
        assert_eq!(h.act(430, Action::BackUp), vec![], "nothing left to undo");
        assert_eq!(h.tick(460), done(Action::BackUp));
    }

    #[test]
    fn collisions_outside_a_forward_move_are_ignored() {
        let mut h = Harness::new();
        assert_eq!(h.collision(0), vec![], "standing still");
        h.act(0, Action::TurnRight);
        assert_eq!(h.collision(100), vec![], "turning");
        assert_eq!(h.tick(330), done(Action::TurnRight));
        h.act(330, Action::Forward);
        h.collision(400);
        h.act(400, Action::BackUp);
        assert_eq!(h.collision(420), vec![], "backing up");
        assert_eq!(h.tick(500), done(Action::BackUp));
    }

    #[test]
    fn an_alarm_stops_at_once_and_cancels_the_action() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.request(100, RobotRequest::Alarm),
            vec![Output::Send(Command::Alarm)]
        );
        assert_eq!(h.tick(1000), vec![], "never reported done");
        assert_eq!(
            h.request(1000, RobotRequest::Alarm),
            vec![Output::Send(Command::Alarm)],
            "idle: sent too"
        );
    }

    #[test]
    fn an_alarm_during_a_turn_waits_for_its_end_and_cancels_it() {
        let mut h = Harness::new();
        h.act(0, Action::TurnLeft);
        assert_eq!(h.request(100, RobotRequest::Alarm), vec![]);
        assert_eq!(h.tick(329), vec![]);
        assert_eq!(h.tick(330), vec![Output::Send(Command::Alarm)]);
        assert_eq!(h.driver.deadline(), None);
        assert_eq!(
            h.act(330, Action::Forward),
            vec![Output::Send(Command::MoveForward(250))],
            "the next action is accepted"
        );
    }

    #[test]
    fn an_action_requested_while_another_runs_is_rejected() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(h.act(10, Action::TurnLeft), vec![]);
        assert_eq!(
            h.tick(280),
            done(Action::Forward),
            "the first one is unharmed"
        );
    }

    /// A driver keeping the estimate of a point robot (the original's) on the shipped 8×8 grid
    /// of 3-unit tiles: a tile forward is 250 ms, so 0.012 units per ms.
    fn tracking(at: Pose) -> (Driver, Vec<Output>) {
        let config = RobotConfig {
            wall_clearance: 0.0,
            obstacle_clearance: 2.0,
            latency_jitter_ms: 0,
            ..RobotConfig::default()
        };
        let mut driver = Driver::with_locale(TIMING, Locale::new(&config, (8, 8), 1.0));
        let mut out = Vec::new();
        driver.request(ms(0), RobotRequest::Begin(at), &mut out);
        (driver, out)
    }

    fn pose(x: u16, y: u16, heading: Heading) -> Pose {
        Pose {
            pos: Pos::new(x, y),
            heading,
        }
    }

    fn sent(out: &[Output]) -> Vec<Command> {
        out.iter()
            .filter_map(|o| match o {
                Output::Send(c) => Some(*c),
                _ => None,
            })
            .collect()
    }

    fn events(out: &[Output]) -> Vec<RobotEvent> {
        out.iter()
            .filter_map(|o| match o {
                Output::Emit(
                    e @ (RobotEvent::Done(_) | RobotEvent::Blocked { .. } | RobotEvent::Stalled),
                ) => Some(e.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn r_stop_an_alarm_during_a_turn_leaves_the_estimate_facing_where_it_turned() {
        let (mut d, _) = tracking(pose(2, 2, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::TurnRight), &mut out);
        d.request(ms(100), RobotRequest::Alarm, &mut out);
        out.clear();
        // The turn's time, the settling time and a frame of the page at the speed believed.
        assert_eq!(d.deadline(), Some(ms(355)));
        d.tick(ms(355), &mut out);
        assert_eq!(sent(&out), vec![Command::Alarm]);
        assert_eq!(d.estimate().unwrap().heading, Heading::South);
    }

    #[test]
    fn r_floor_clean_a_drift_a_sonar_shows_is_recentred_before_the_move_counts_done() {
        // Column 0, row 3 (centre y = 10.5), facing south; sonar1 (y = 0) reads −9: y in
        // [9, 10), a unit short of the centre.
        let (mut d, _) = tracking(pose(0, 3, Heading::South));
        let mut out = Vec::new();
        d.sonar("sonar1", -9, &mut out);
        assert!(matches!(
            out.as_slice(),
            [Output::Emit(RobotEvent::Pose {
                correction: Some(_),
                ..
            })]
        ));
        out.clear();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        assert_eq!(sent(&out), vec![Command::MoveForward(250)]);
        out.clear();
        d.tick(ms(280), &mut out);
        // Still about a unit short of row 4's centre (13.5): a short move forward first.
        let commands = sent(&out);
        assert!(
            matches!(commands.as_slice(), [Command::MoveForward(t)] if (70..=95).contains(t)),
            "{commands:?}"
        );
        assert!(events(&out).is_empty(), "not done yet");
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        let e = d.estimate().unwrap();
        assert!((e.y - 13.5).abs() < 0.1, "{e:?}");
    }

    #[test]
    fn r_avoid_fix_the_back_up_returns_to_the_tile_centre_by_the_estimate() {
        let (mut d, _) = tracking(pose(2, 2, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        // Heard 100 ms in: about 92 ms of moving, 1.1 units.
        d.collision(ms(100), "table", &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
        let e = d.estimate().unwrap();
        assert!((e.x - 8.6).abs() < 0.05, "{e:?}");
        out.clear();
        d.request(ms(150), RobotRequest::Act(Action::BackUp), &mut out);
        assert_eq!(sent(&out), vec![Command::MoveBackward(91)]);
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::BackUp)]);
        assert!((d.estimate().unwrap().x - 7.5).abs() < 0.05);
    }

    #[test]
    fn r_avoid_fix_a_bump_after_a_swept_lane_backs_up_to_the_wall_and_returns_centred() {
        // Along row 2 from the west wall: (0, 2) and (1, 2) swept, then blocked on the way to
        // (3, 2) after 90 ms or so, which the relay's delay leaves a unit in doubt.
        let config = RobotConfig {
            wall_clearance: 0.0,
            obstacle_clearance: 2.0,
            latency_jitter_ms: 80,
            ..RobotConfig::default()
        };
        let mut d = Driver::with_locale(TIMING, Locale::new(&config, (8, 8), 1.0));
        let mut out = Vec::new();
        d.request(
            ms(0),
            RobotRequest::Begin(pose(0, 2, Heading::East)),
            &mut out,
        );
        let mut now = 0;
        for _ in 0..2 {
            d.request(ms(now), RobotRequest::Act(Action::Forward), &mut out);
            now = d.deadline().unwrap().as_millis() as u64;
            out.clear();
            d.tick(ms(now), &mut out);
            assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        }
        d.request(ms(now), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        d.collision(ms(now + 100), "table", &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
        out.clear();
        now += 150;
        d.request(ms(now), RobotRequest::Act(Action::BackUp), &mut out);
        let commands = sent(&out);
        // Back past the west wall: 7.5 units and more, never a turn.
        assert!(
            matches!(commands.as_slice(), [Command::MoveBackward(t)] if *t > 625),
            "{commands:?}"
        );
        // The wall stops it at x = 0, less up to a step: truly the robot was at 8.0, not 8.6.
        out.clear();
        d.collision(ms(now + 667), crate::protocol::FLOOR_BORDER, &mut out);
        assert!(events(&out).is_empty(), "not done until back on the tile");
        let commands = sent(&out);
        assert!(
            matches!(commands.as_slice(), [Command::MoveForward(t)] if (600..=630).contains(t)),
            "{commands:?}"
        );
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::BackUp)]);
        let e = d.estimate().unwrap();
        assert!((e.x - 7.5).abs() < 0.05 && e.sigma_x < 0.2, "{e:?}");
        assert_eq!(e.heading, Heading::East);
    }

    #[test]
    fn r_floor_clean_the_wall_met_moving_onto_the_last_tile_means_arrived_and_recentred() {
        let (mut d, _) = tracking(pose(6, 0, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        // The robot ran fast: the wall beyond tile 7 (x = 24) stopped it.
        d.collision(ms(200), crate::protocol::FLOOR_BORDER, &mut out);
        assert!(events(&out).is_empty(), "not blocked: arrived");
        let commands = sent(&out);
        // About 1.4 units back to tile 7's centre (22.5).
        assert!(
            matches!(commands.as_slice(), [Command::MoveBackward(t)] if (110..=125).contains(t)),
            "{commands:?}"
        );
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        assert!((d.estimate().unwrap().x - 22.5).abs() < 0.1);
    }

    #[test]
    fn r_avoid_fix_the_wall_met_tiles_short_of_it_is_no_obstacle_the_robot_comes_back_to_its_tile()
    {
        let (mut d, _) = tracking(pose(3, 0, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        // The page ran far faster than believed: the wall at x = 24 stopped the robot, which
        // was believed to be moving from tile 3 onto tile 4.
        d.collision(ms(240), crate::protocol::FLOOR_BORDER, &mut out);
        assert!(
            !events(&out)
                .iter()
                .any(|e| matches!(e, RobotEvent::Blocked { .. })),
            "a wall is not an obstacle on a tile: {out:?}"
        );
        let commands = sent(&out);
        // From x = 24 back to tile 4's centre (13.5), at the speed the stop taught.
        assert!(
            matches!(commands.as_slice(), [Command::MoveBackward(_)]),
            "{commands:?}"
        );
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(
            events(&out).last(),
            Some(&RobotEvent::Done(Action::Forward))
        );
        assert!(
            (d.estimate().unwrap().x - 13.5).abs() < 0.1,
            "{:?}",
            d.estimate()
        );
    }

    #[test]
    fn r_floor_clean_only_the_tiles_the_drift_had_reached_are_in_doubt() {
        use shared::pose::Axis;
        let (mut d, _) = tracking(pose(0, 0, Heading::East));
        let t = d.tracker.as_mut().unwrap();
        let lane: Vec<Pos> = (1..=6).map(|x| Pos::new(x, 0)).collect();
        t.since_fix[0] = lane.clone();
        // A tile off (3 units) after six: half a tile off from the third on.
        assert_eq!(t.fixed(Axis::X, -3.0), Some(lane[2..].to_vec()));
        t.since_fix[0] = vec![Pos::new(1, 1), Pos::new(2, 1)];
        assert_eq!(t.fixed(Axis::X, 1.0), None, "under half a tile");
    }

    #[test]
    fn r_avoid_fix_a_tile_found_blocked_before_the_robot_was_found_far_off_is_in_doubt() {
        let (mut d, _) = tracking(pose(2, 0, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        // Blocked at once by something on the tile ahead, (3, 0).
        d.collision(ms(20), "box", &mut out);
        assert!(events(&out).contains(&RobotEvent::Blocked { wall: false }));
        // Then a sonar finds the robot two tiles west of where it was believed.
        let t = d.tracker.as_mut().unwrap();
        let doubted = t.fixed(shared::pose::Axis::X, -6.0).unwrap_or_default();
        assert!(doubted.contains(&Pos::new(3, 0)), "{doubted:?}");
    }

    /// A point robot in the shipped room (24×24 units, tiles of 3) that moves `real` times as
    /// far as [`TIMING`]'s tile says, for exactly as long as each command says, turns exactly,
    /// and is stopped by the walls.
    struct FastRobot {
        driver: Driver,
        now: Duration,
        at: (f64, f64),
        heading: Heading,
        real: f64,
        /// What each forward action sent first, its move of a tile, in ms.
        tiles_sent: Vec<i64>,
        /// The tiles put in doubt, as the driver told them.
        doubts: Vec<Vec<Pos>>,
    }

    impl FastRobot {
        /// A robot `real` times as fast as calibrated, driven from tile (1, 0) onto the west
        /// wall's tile (a touch starts the span) and turned to face east along row 0.
        fn on_the_west_wall(real: f64) -> FastRobot {
            let (driver, _) = tracking(pose(1, 0, Heading::West));
            let mut robot = FastRobot {
                driver,
                now: ms(0),
                at: (4.5, 1.5),
                heading: Heading::West,
                real,
                tiles_sent: Vec::new(),
                doubts: Vec::new(),
            };
            robot.act(Action::Forward);
            robot.act(Action::TurnRight);
            robot.act(Action::TurnRight);
            robot
        }

        /// Acts, answering every command as the robot would, until the action is done.
        fn act(&mut self, action: Action) {
            let mut out = Vec::new();
            self.driver
                .request(self.now, RobotRequest::Act(action), &mut out);
            let mut first = true;
            loop {
                let mut stopped = None;
                for o in &out {
                    if let Output::Emit(RobotEvent::Doubt { tiles }) = o {
                        self.doubts.push(tiles.clone());
                    }
                }
                for command in sent(&out) {
                    let (ms, sign) = match command {
                        Command::MoveForward(ms) => (ms, 1.0),
                        Command::MoveBackward(ms) => (ms, -1.0),
                        Command::TurnLeft(_) => {
                            self.heading = self.heading.left();
                            continue;
                        }
                        Command::TurnRight(_) => {
                            self.heading = self.heading.right();
                            continue;
                        }
                        Command::Alarm => continue,
                    };
                    if action == Action::Forward && std::mem::take(&mut first) {
                        self.tiles_sent.push(ms);
                    }
                    // Until something is hit: further than the room.
                    let ms = if ms < 0 { 100_000 } else { ms };
                    let speed = 3.0 / 250.0 * self.real;
                    let (dx, dy) = self.heading.delta();
                    let travel = sign * speed * ms as f64;
                    let to = (
                        self.at.0 + f64::from(dx) * travel,
                        self.at.1 + f64::from(dy) * travel,
                    );
                    let inside = (to.0.clamp(0.0, 24.0), to.1.clamp(0.0, 24.0));
                    if inside != to {
                        let short = (inside.0 - self.at.0).abs() + (inside.1 - self.at.1).abs();
                        let took = short / speed;
                        stopped = Some(self.now + Duration::from_secs_f64(took / 1000.0));
                    }
                    self.at = inside;
                }
                if events(&out).contains(&RobotEvent::Done(action)) {
                    return;
                }
                out.clear();
                match stopped {
                    Some(at) => {
                        self.now = at;
                        self.driver
                            .collision(at, crate::protocol::FLOOR_BORDER, &mut out);
                    }
                    None => {
                        self.now = self.driver.deadline().expect("an action under way");
                        self.driver.tick(self.now, &mut out);
                    }
                }
            }
        }
    }

    #[test]
    fn r_floor_clean_a_robot_faster_than_calibrated_is_timed_right_after_one_lane() {
        // Onto the west wall's tile (a touch starts the span), facing east along the lane.
        let mut robot = FastRobot::on_the_west_wall(1.05);
        for _ in 0..7 {
            robot.act(Action::Forward);
        }
        assert!(
            robot.tiles_sent.iter().all(|&t| t == 250),
            "{:?}",
            robot.tiles_sent
        );
        // The east wall ends the span. Down the column and back west along row 1, each tile
        // is sent for 250 / 1.05 ms, and the robot stays where it is believed to be.
        robot.act(Action::TurnRight);
        robot.tiles_sent.clear();
        robot.act(Action::Forward);
        robot.act(Action::TurnRight);
        for _ in 0..6 {
            robot.act(Action::Forward);
            let believed = robot.driver.estimate().unwrap();
            assert!(
                (believed.x - robot.at.0).abs() < 0.3,
                "{believed:?} vs {:?}",
                robot.at
            );
        }
        assert!(
            robot.tiles_sent.iter().all(|&t| (234..=242).contains(&t)),
            "{:?}",
            robot.tiles_sent
        );
        // Tile 1 of row 1, within a few hundredths across the lane as well as along it.
        assert!((robot.at.0 - 4.5).abs() < 0.25, "{:?}", robot.at);
        assert!((robot.at.1 - 4.5).abs() < 0.1, "{:?}", robot.at);
    }

    #[test]
    fn r_floor_clean_a_lane_at_half_the_speed_puts_its_tiles_in_doubt_and_teaches_the_speed() {
        let mut robot = FastRobot::on_the_west_wall(1.0);
        // The page's frame rate halves: each tile covers half a tile.
        robot.real = 0.5;
        for _ in 0..7 {
            robot.act(Action::Forward);
        }
        // The touch at the lane's end met no wall and went on until it: the robot is at the
        // east wall after all, and the lane is in doubt.
        assert!((robot.at.0 - 22.5).abs() < 0.3, "{:?}", robot.at);
        let believed = robot.driver.estimate().unwrap();
        assert!((believed.x - robot.at.0).abs() < 0.3, "{believed:?}");
        assert_eq!(robot.doubts.len(), 1, "{:?}", robot.doubts);
        let lane: Vec<Pos> = (1..=7).map(|x| Pos::new(x, 0)).collect();
        assert!(
            lane.iter().all(|p| robot.doubts[0].contains(p)),
            "{:?}",
            robot.doubts
        );
        // The next lane is timed for the new speed.
        robot.act(Action::TurnRight);
        robot.tiles_sent.clear();
        robot.act(Action::Forward);
        let sent = robot.tiles_sent[0];
        assert!((440..=560).contains(&sent), "{sent} ms for a tile");
    }

    #[test]
    fn r_floor_clean_a_tile_is_put_in_doubt_twice_a_run_at_most() {
        use shared::pose::Axis;
        let (mut d, _) = tracking(pose(0, 0, Heading::East));
        let t = d.tracker.as_mut().unwrap();
        let (a, b, c) = (Pos::new(1, 0), Pos::new(2, 0), Pos::new(3, 0));
        t.since_fix[0] = vec![a, b];
        assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![a, b]));
        t.since_fix[0] = vec![b, c];
        assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![b, c]));
        t.since_fix[0] = vec![b, c];
        assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![c]));
        t.since_fix[0] = vec![b, c];
        assert_eq!(t.fixed(Axis::X, 5.0), None, "cleaned again twice already");
    }

    #[test]
    fn r_end_unsure_along_a_wall_the_robot_touches_it_and_comes_back_centred() {
        // Begun on the end tile with only the tile's width of doubt.
        let (mut d, _) = tracking(pose(6, 7, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        d.tick(ms(280), &mut out);
        let touch = sent(&out);
        assert!(
            matches!(touch.as_slice(), [Command::MoveForward(t)] if *t > 125),
            "a touch longer than the gap to the wall: {touch:?}"
        );
        out.clear();
        d.collision(ms(400), crate::protocol::FLOOR_BORDER, &mut out);
        assert!(matches!(sent(&out).as_slice(), [Command::MoveBackward(_)]));
        assert!(events(&out).is_empty());
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        let e = d.estimate().unwrap();
        assert!((e.x - 22.5).abs() < 0.15 && e.sigma_x < 0.15, "{e:?}");
    }

    #[test]
    fn r_avoid_fix_a_touch_stopped_short_of_the_wall_by_an_obstacle_is_a_blocked_move() {
        let (mut d, _) = tracking(pose(6, 7, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        d.tick(ms(280), &mut out);
        assert!(matches!(sent(&out).last(), Some(Command::MoveForward(t)) if *t > 0));
        out.clear();
        // The page had slowed down: the robot was still a tile short, and a box between it and
        // the wall stopped the touch.
        d.collision(ms(300), "box", &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
        assert!(sent(&out).is_empty());
        let t = d.tracker.as_ref().unwrap();
        assert_eq!(
            t.pose,
            Some(pose(6, 7, Heading::East)),
            "the tile not entered"
        );
        assert!(!t.visited[t.index(Pos::new(7, 7))]);
        assert!(
            t.since_fix[0].contains(&Pos::new(7, 7)),
            "in doubt if far off"
        );
    }

    #[test]
    fn r_end_a_touch_that_meets_no_wall_is_no_touch_the_robot_goes_on_until_the_wall() {
        // On the end tile's west neighbour, facing east; the page has dropped to half its
        // frame rate, so the robot covers half what it is timed for.
        let (mut d, _) = tracking(pose(6, 7, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        out.clear();
        d.tick(ms(280), &mut out);
        assert!(matches!(sent(&out).as_slice(), [Command::MoveForward(t)] if *t > 0));
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        // No collision came: not a touch. On until the wall, never back off as if touched.
        assert_eq!(sent(&out), vec![Command::MoveForward(-1)]);
        assert!(events(&out).is_empty());
        out.clear();
        d.collision(at + ms(300), crate::protocol::FLOOR_BORDER, &mut out);
        assert!(matches!(sent(&out).as_slice(), [Command::MoveBackward(_)]));
        let at = d.deadline().unwrap();
        out.clear();
        d.tick(at, &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        assert_eq!(
            efforts(&out),
            vec![(4, None)],
            "the tile, the touch, on, back"
        );
        let e = d.estimate().unwrap();
        assert!((e.x - 22.5).abs() < 0.15 && e.sigma_x < 0.15, "{e:?}");
    }

    #[test]
    fn r_stop_a_page_that_stops_rendering_stalls_the_run_within_seconds() {
        let (mut d, _) = tracking(pose(6, 7, Heading::East));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        d.tick(ms(280), &mut out);
        let at = d.deadline().unwrap();
        d.tick(at, &mut out);
        assert_eq!(sent(&out).last(), Some(&Command::MoveForward(-1)));
        // Nothing comes back, ever: the page renders no frame.
        let give_up = d.deadline().unwrap();
        // The room crossed at a quarter of the calibrated speed, 8 s, and the settling.
        assert!(
            give_up - at <= Duration::from_millis(8_100),
            "noticed within a few seconds, not {give_up:?}"
        );
        out.clear();
        d.tick(give_up - ms(1), &mut out);
        assert!(out.is_empty());
        d.tick(give_up, &mut out);
        assert_eq!(
            sent(&out),
            vec![Command::Alarm],
            "the robot is told to stop"
        );
        assert_eq!(events(&out), vec![RobotEvent::Stalled]);
        assert_eq!(d.estimate(), None, "nothing known of where it is");
        assert_eq!(d.deadline(), None);
    }

    #[test]
    fn r_avoid_fix_a_recentring_the_obstacle_blocks_is_not_tried_again() {
        // As in the sonar test above: a unit short of row 4's centre after the move, so a
        // recentring forward; the obstacle ahead answers it at once, again and again.
        let (mut d, _) = tracking(pose(0, 3, Heading::South));
        let mut out = Vec::new();
        d.sonar("sonar1", -9, &mut out);
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        d.tick(ms(280), &mut out);
        assert!(matches!(sent(&out).last(), Some(Command::MoveForward(t)) if *t > 0));
        out.clear();
        d.collision(ms(290), "table", &mut out);
        assert!(sent(&out).is_empty(), "not sent again: {out:?}");
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        assert_eq!(efforts(&out), vec![(2, Some(Unsure::CorrectionBlocked))]);
        assert_eq!(d.deadline(), None);
    }

    #[test]
    fn r_floor_clean_no_action_sends_more_than_its_budget_whatever_the_robot_answers() {
        // A robot answering each command at random: collisions with walls and obstacles at
        // any moment, sonar readings that disagree, silence until the deadline.
        let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move |n: u64| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed % n
        };
        let actions = [
            Action::Forward,
            Action::TurnRight,
            Action::Forward,
            Action::BackUp,
            Action::TurnLeft,
        ];
        for start in 0..200u64 {
            let at = pose((start % 8) as u16, ((start / 8) % 8) as u16, Heading::East);
            let (mut d, _) = tracking(at);
            let mut now = ms(0);
            for action in actions.iter().cycle().take(40) {
                let mut out = Vec::new();
                d.request(now, RobotRequest::Act(*action), &mut out);
                let mut sends = sent(&out).len();
                let mut steps = 0;
                let ended = loop {
                    if let Some(e) = events(&out).into_iter().next() {
                        break e;
                    }
                    steps += 1;
                    assert!(steps < 1000, "an action that never ends");
                    out.clear();
                    let Some(deadline) = d.deadline() else {
                        panic!("no end and nothing under way");
                    };
                    match next(8) {
                        0..=2 => {
                            now += ms(next(200));
                            let at = now.min(deadline);
                            d.collision(at, crate::protocol::FLOOR_BORDER, &mut out);
                        }
                        3..=5 => {
                            now += ms(next(200));
                            d.collision(now.min(deadline), "table", &mut out);
                        }
                        6 => d.sonar("sonar1", -(next(24) as i64), &mut out),
                        _ => {
                            now = now.max(deadline);
                            d.tick(now, &mut out);
                        }
                    }
                    sends += sent(&out).len();
                };
                assert!(
                    sends <= MAX_COMMANDS_PER_ACTION as usize,
                    "{action:?} sent {sends} commands"
                );
                if ended == RobotEvent::Stalled {
                    break;
                }
                if let RobotEvent::Blocked { .. } = ended {
                    if *action != Action::Forward {
                        continue;
                    }
                }
                now += ms(10);
            }
        }
    }

    #[test]
    fn without_a_run_begun_or_with_correction_off_moves_are_timed_only() {
        let config = RobotConfig {
            pose_correction: false,
            ..RobotConfig::default()
        };
        assert!(Locale::new(&config, (8, 8), 1.0).is_none());
        let mut d = Driver::with_locale(TIMING, Locale::new(&RobotConfig::default(), (8, 8), 1.0));
        let mut out = Vec::new();
        d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        d.tick(ms(280), &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
        assert_eq!(d.estimate(), None);
    }
}

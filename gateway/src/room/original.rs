//! The original environment's physics: a point robot that steps once per animation frame.
//!
//! Pure, like [`super::world`]: no clock and no I/O. Time is simulated milliseconds since the
//! room started. A command is handed over with the time it arrived ([`OriginalWorld::receive`]);
//! the world says when its next frame is due ([`OriginalWorld::next_frame_ms`]) and is stepped
//! one frame at a time ([`OriginalWorld::step`]) or up to a time ([`OriginalWorld::advance_to`]).
//! Its randomness (the frame rate's jitter, the relay's delay) comes from a seeded generator, so
//! the same commands at the same times replay the same room.
//!
//! The rules, as the original's page runs them:
//! - **Frames.** Each frame lasts `1000 / fps` ms, `fps` drawn afresh from the configured range
//!   for every frame, times the rate change's factor once it has begun. During a stall no
//!   frame runs: the page handles what reaches it and its timers run out, but the robot does
//!   not move, nothing collides and no sonar looks, until the first frame after it.
//! - **Relay.** A command reaches the page a delay after it arrived, drawn from the configured
//!   range (7–160 ms); commands keep their order.
//! - **Moves.** `moveForward`/`moveBackward` set the move going when they reach the page and
//!   start a timer of `arg` ms (none for a negative `arg`: until something is hit); the timer
//!   ends the move. A new move replaces the one going, timer and all. On every frame while a
//!   move goes, the robot's centre steps `speed` units along its heading, if the next position
//!   collides with nothing; otherwise one `collision` is sent and the move ends, the robot where
//!   it was.
//! - **Point robot.** Only the centre collides: with the floor's edge when it would leave the
//!   floor, with a static obstacle when it would enter the obstacle's box padded by
//!   `obstacle_padding` on every side, with a moving obstacle when it would come closer than
//!   `mover_reach` times the obstacle's radius.
//! - **Standing still**, the robot's own position is checked every frame: a moving obstacle
//!   within reach sends a `collision` on every frame (a burst).
//! - **Turns** turn the heading by exactly 90° over `arg − 50` ms (quadratic in-out), from when
//!   they reach the page; the heading is a whole quarter again at the first frame after. A turn
//!   that reaches the page while one runs is dropped.
//! - **Sonars** sense on every frame: when the centre is within 1.5 units of a sonar's line,
//!   it reports `trunc(sonar − robot)` along its axis, at most once every 0.8 s.
//! - `alarm` ends a move; nothing ends a turn.
//!
//! Where this room decides what the original leaves open:
//! - A turn of under 50 ms makes the original spin for ever and drop every later turn. Here it
//!   is refused on arrival ([`Outcome::Ignored`]) and the robot keeps its heading, so a client's
//!   mistake shows without wrecking the room.
//! - A move that reaches the page during a turn steps along the heading of each frame, so it
//!   follows the turn's curve, as in the original: the robot then leaves its grid line, which is
//!   what a client that sends during a turn (or whose commands the relay bunches up) gets from
//!   the original too. `alarm` during a turn ends the move and leaves the turn running.
//! - The original mirrors a static obstacle's y; this room does not (see [`super::config`]).

use super::config::{
    AxisFlags, ConfigError, Heading, PhysicsConfig, Range, RateChange, RoomConfig, Stall,
};
use super::snapshot::{Activity, ObstacleView, Point, RobotView, RoomSnapshot, Size, SonarView};
use super::world::{Outcome, SONAR_BAND};
use crate::protocol::{Axis, Command, Event, SonarReport, FLOOR_BORDER};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::VecDeque;

/// A sonar reports at most this often, in simulated milliseconds.
pub(crate) const SONAR_PERIOD_MS: f64 = 800.0;

/// The original subtracts this from a turn's `arg` for its tween's duration, and spins for ever
/// on less.
pub(crate) const TURN_OVERHEAD_MS: f64 = 50.0;

/// The room under the original's physics: the robot, the obstacles, the sonars and the time.
#[derive(Debug, Clone)]
pub(crate) struct OriginalWorld {
    floor: Size,
    robot: Robot,
    static_obstacles: Vec<StaticObstacle>,
    moving_obstacles: Vec<MovingObstacle>,
    sonars: Vec<Sonar>,
    fps: Range,
    rate_change: Option<RateChange>,
    stall: Option<Stall>,
    relay_ms: Range,
    mover_reach: f64,
    rng: StdRng,
    /// When the last frame ran (0 before the first).
    now_ms: f64,
    next_frame_ms: f64,
    /// Commands on their way to the page: when each gets there.
    relay: VecDeque<(f64, Command)>,
    /// When the last command reaches the page, so none overtakes another.
    last_delivery_ms: f64,
    frames: u64,
    commands: u64,
}

#[derive(Debug, Clone, Copy)]
struct Robot {
    center: Point,
    /// Quarter turns clockwise from north, turns ended so far.
    quarter: u8,
    /// Floor units per frame.
    speed: f64,
    drive: Option<Drive>,
    turn: Option<Turn>,
}

/// A move going: the original's "key down" flag and its timer.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Drive {
    forward: bool,
    /// When the timer ends the move; `None` until something is hit.
    until_ms: Option<f64>,
}

/// A turn's tween.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Turn {
    right: bool,
    start_ms: f64,
    duration_ms: f64,
}

#[derive(Debug, Clone)]
struct StaticObstacle {
    name: String,
    center: Point,
    size: Size,
    /// Half its size plus the padding: the centre may not come closer along each axis.
    reach: Size,
}

#[derive(Debug, Clone)]
struct MovingObstacle {
    name: String,
    origin: Point,
    axis: AxisFlags,
    /// Radians per second.
    speed: f64,
    range: f64,
    radius: f64,
    center: Point,
}

#[derive(Debug, Clone)]
struct Sonar {
    name: String,
    position: Point,
    senses: AxisFlags,
    last_report_ms: Option<f64>,
}

impl Turn {
    /// How far the tween has got at `at_ms`, eased, from 0 to 1.
    fn progress(&self, at_ms: f64) -> f64 {
        if self.duration_ms <= 0.0 {
            return if at_ms >= self.start_ms { 1.0 } else { 0.0 };
        }
        let k = ((at_ms - self.start_ms) / self.duration_ms).clamp(0.0, 1.0);
        // Quadratic in-out, as the original's tween library.
        if k < 0.5 {
            2.0 * k * k
        } else {
            1.0 - (2.0 - 2.0 * k).powi(2) / 2.0
        }
    }

    fn is_over(&self, at_ms: f64) -> bool {
        at_ms >= self.start_ms + self.duration_ms
    }
}

impl Robot {
    /// Compass degrees at `at_ms`, the turn's tween as it stands then.
    fn heading_deg(&self, at_ms: f64) -> f64 {
        let base = f64::from(self.quarter) * 90.0;
        let turned = self.turn.map_or(0.0, |turn| {
            let part = 90.0 * turn.progress(at_ms);
            if turn.right {
                part
            } else {
                -part
            }
        });
        (base + turned).rem_euclid(360.0)
    }

    /// The unit vector it faces at `at_ms`: exact on a whole quarter, so a straight move keeps
    /// the other coordinate unchanged.
    fn facing(&self, at_ms: f64) -> (f64, f64) {
        let quarter = |q: u8| match q % 4 {
            0 => (0.0, -1.0),
            1 => (1.0, 0.0),
            2 => (0.0, 1.0),
            _ => (-1.0, 0.0),
        };
        match self.turn.map(|turn| (turn, turn.progress(at_ms))) {
            None => quarter(self.quarter),
            Some((_, progress)) if progress <= 0.0 => quarter(self.quarter),
            Some((turn, progress)) if progress >= 1.0 => {
                quarter(self.quarter + if turn.right { 1 } else { 3 })
            }
            Some(_) => {
                let radians = self.heading_deg(at_ms).to_radians();
                (radians.sin(), -radians.cos())
            }
        }
    }
}

impl StaticObstacle {
    /// Whether the robot's centre at `at` would be inside the padded box.
    fn holds(&self, at: Point) -> bool {
        (at.x - self.center.x).abs() < self.reach.x && (at.y - self.center.y).abs() < self.reach.y
    }
}

impl MovingObstacle {
    /// Where the original's `position + range·sin(t·speed)` puts it at `seconds`.
    fn center_at(&self, seconds: f64) -> Point {
        let offset = self.range * (seconds * self.speed).sin();
        Point {
            x: self.origin.x + if self.axis.x { offset } else { 0.0 },
            y: self.origin.y + if self.axis.y { offset } else { 0.0 },
        }
    }
}

fn to_floor(fraction: super::config::Vec2, floor: Size) -> Point {
    Point {
        x: fraction.x * floor.x,
        y: fraction.y * floor.y,
    }
}

fn draw(rng: &mut StdRng, range: Range) -> f64 {
    if range.max > range.min {
        rng.gen_range(range.min..=range.max)
    } else {
        range.min
    }
}

impl OriginalWorld {
    /// Builds the room a config describes, at time zero with the robot idle. The config's
    /// physics parameters apply whatever its model says.
    pub(crate) fn new(config: &RoomConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let physics: PhysicsConfig = config.physics;
        let floor = Size {
            x: config.floor.size.x,
            y: config.floor.size.y,
        };
        let robot = Robot {
            center: to_floor(config.player.position, floor),
            quarter: match config.player.heading {
                Heading::North => 0,
                Heading::East => 1,
                Heading::South => 2,
                Heading::West => 3,
            },
            speed: config.player.speed,
            drive: None,
            turn: None,
        };
        let static_obstacles = config
            .static_obstacles
            .iter()
            .map(|o| {
                let size = Size {
                    x: o.size.x * floor.x,
                    y: o.size.y * floor.y,
                };
                StaticObstacle {
                    name: o.name.clone(),
                    center: to_floor(o.center_position, floor),
                    size,
                    reach: Size {
                        x: size.x / 2.0 + physics.obstacle_padding,
                        y: size.y / 2.0 + physics.obstacle_padding,
                    },
                }
            })
            .collect();
        let moving_obstacles = config
            .moving_obstacles
            .iter()
            .map(|o| {
                let origin = to_floor(o.position, floor);
                let side = o
                    .size
                    .map_or(super::config::DEFAULT_MOVING_OBSTACLE_SIDE, |s| {
                        (s.x * floor.x).max(s.y * floor.y)
                    });
                MovingObstacle {
                    name: o.name.clone(),
                    origin,
                    axis: o.direction_axis,
                    speed: o.speed,
                    range: o.range,
                    radius: side / 2.0,
                    center: origin,
                }
            })
            .collect();
        let sonars = config
            .sonars
            .iter()
            .map(|s| Sonar {
                name: s.name.clone(),
                position: to_floor(s.position, floor),
                senses: s.sense_axis,
                last_report_ms: None,
            })
            .collect();
        let rng = StdRng::seed_from_u64(physics.seed);
        let mut world = OriginalWorld {
            floor,
            robot,
            static_obstacles,
            moving_obstacles,
            sonars,
            fps: physics.fps,
            rate_change: physics.rate_change,
            stall: physics.stall,
            relay_ms: physics.first_frame_ms,
            mover_reach: physics.mover_reach,
            rng,
            now_ms: 0.0,
            next_frame_ms: 0.0,
            relay: VecDeque::new(),
            last_delivery_ms: 0.0,
            frames: 0,
            commands: 0,
        };
        world.next_frame_ms = world.frame_after(0.0);
        match world.fixed_blocker(world.robot.center) {
            None => Ok(world),
            Some(blocker) => Err(ConfigError::Invalid {
                field: "player.position".into(),
                problem: if blocker == FLOOR_BORDER {
                    "the robot must start on the floor"
                } else {
                    "the robot must not start inside an obstacle's padded box"
                },
            }),
        }
    }

    /// When the last frame ran, in simulated milliseconds since the start.
    pub(crate) fn time_ms(&self) -> f64 {
        self.now_ms
    }

    /// When the next frame is due.
    pub(crate) fn next_frame_ms(&self) -> f64 {
        self.next_frame_ms
    }

    /// Frames run since the start.
    #[cfg(test)]
    fn frame(&self) -> u64 {
        self.frames
    }

    /// The robot's centre, in floor units.
    #[cfg(test)]
    fn robot_position(&self) -> Point {
        self.robot.center
    }

    /// The robot's compass heading in degrees, [0, 360), as of the last frame.
    pub(crate) fn robot_heading_deg(&self) -> f64 {
        self.robot.heading_deg(self.now_ms)
    }

    /// Whether the robot is neither moving nor turning, and no command is on its way to it.
    #[cfg(test)]
    fn is_idle(&self) -> bool {
        self.robot.drive.is_none() && self.robot.turn.is_none() && self.relay.is_empty()
    }

    /// A command arrived at `at_ms` (not before the last frame); it reaches the page after the
    /// relay's delay.
    pub(crate) fn receive(&mut self, command: Command, at_ms: f64) -> Outcome {
        self.commands += 1;
        if let Command::TurnLeft(ms) | Command::TurnRight(ms) = command {
            if (ms as f64) < TURN_OVERHEAD_MS {
                return Outcome::Ignored("a turn under 50 ms would spin the original for ever");
            }
        }
        let delay = draw(&mut self.rng, self.relay_ms);
        let delivery = (at_ms.max(self.now_ms) + delay).max(self.last_delivery_ms);
        self.last_delivery_ms = delivery;
        self.relay.push_back((delivery, command));
        Outcome::Accepted
    }

    /// Runs every frame due up to `at_ms` and returns what happened.
    #[cfg(test)]
    fn advance_to(&mut self, at_ms: f64) -> Vec<Event> {
        let mut events = Vec::new();
        while self.next_frame_ms <= at_ms {
            events.extend(self.step());
        }
        events
    }

    /// Runs the next frame and returns what happened in it.
    pub(crate) fn step(&mut self) -> Vec<Event> {
        let at_ms = self.next_frame_ms;
        let mut events = Vec::new();
        // Between frames the page handles what reached it: commands, then the move's timer.
        while let Some(&(delivery, command)) = self.relay.front() {
            if delivery > at_ms {
                break;
            }
            self.relay.pop_front();
            self.deliver(command, delivery);
        }
        if let Some(Drive {
            until_ms: Some(until),
            ..
        }) = self.robot.drive
        {
            if until <= at_ms {
                self.robot.drive = None;
            }
        }
        // The frame: obstacles move, then the robot steps (with the heading the tween had at
        // the last frame), then the tween advances, and the sonars look.
        let seconds = at_ms / 1000.0;
        for obstacle in &mut self.moving_obstacles {
            obstacle.center = obstacle.center_at(seconds);
        }
        self.step_robot(&mut events);
        if let Some(turn) = self.robot.turn {
            if turn.is_over(at_ms) {
                self.robot.quarter = (self.robot.quarter + if turn.right { 1 } else { 3 }) % 4;
                self.robot.turn = None;
            }
        }
        self.sense(at_ms, &mut events);
        self.now_ms = at_ms;
        self.frames += 1;
        self.next_frame_ms = self.frame_after(at_ms);
        events
    }

    /// When the frame after one at `at_ms` runs: a frame's time at the rate of the moment,
    /// or the end of a stall it would fall in.
    fn frame_after(&mut self, at_ms: f64) -> f64 {
        let factor = match self.rate_change {
            Some(change) if at_ms >= change.at_ms => change.factor,
            _ => 1.0,
        };
        let next = at_ms + 1000.0 / (draw(&mut self.rng, self.fps) * factor);
        match self.stall {
            Some(stall) if next >= stall.at_ms && next < stall.at_ms + stall.for_ms => {
                stall.at_ms + stall.for_ms
            }
            _ => next,
        }
    }

    /// A command reaches the page at `at_ms`.
    fn deliver(&mut self, command: Command, at_ms: f64) {
        match command {
            Command::MoveForward(ms) | Command::MoveBackward(ms) => {
                self.robot.drive = Some(Drive {
                    forward: matches!(command, Command::MoveForward(_)),
                    until_ms: (ms >= 0).then_some(at_ms + ms as f64),
                });
            }
            Command::TurnLeft(ms) | Command::TurnRight(ms) => {
                if self.robot.turn.is_none() {
                    self.robot.turn = Some(Turn {
                        right: matches!(command, Command::TurnRight(_)),
                        start_ms: at_ms,
                        duration_ms: ms as f64 - TURN_OVERHEAD_MS,
                    });
                }
            }
            Command::Alarm => self.robot.drive = None,
        }
    }

    fn step_robot(&mut self, events: &mut Vec<Event>) {
        let Some(drive) = self.robot.drive else {
            // Standing still, its own position is checked: only a moving obstacle can be there.
            if let Some(name) = self.mover_at(self.robot.center) {
                events.push(Event::collision(name.to_owned()));
            }
            return;
        };
        let (dx, dy) = self.robot.facing(self.now_ms);
        let step = if drive.forward {
            self.robot.speed
        } else {
            -self.robot.speed
        };
        let next = Point {
            x: self.robot.center.x + dx * step,
            y: self.robot.center.y + dy * step,
        };
        let blocker = self
            .fixed_blocker(next)
            .or_else(|| self.mover_at(next))
            .map(str::to_owned);
        match blocker {
            Some(name) => {
                tracing::debug!(
                    x = self.robot.center.x,
                    y = self.robot.center.y,
                    forward = drive.forward,
                    object = %name,
                    "the room stopped the robot"
                );
                events.push(Event::collision(name));
                self.robot.drive = None;
            }
            None => self.robot.center = next,
        }
    }

    /// The floor's edge or the static obstacle that a centre at `at` would collide with.
    fn fixed_blocker(&self, at: Point) -> Option<&str> {
        if at.x < 0.0 || at.y < 0.0 || at.x > self.floor.x || at.y > self.floor.y {
            return Some(FLOOR_BORDER);
        }
        self.static_obstacles
            .iter()
            .find(|o| o.holds(at))
            .map(|o| o.name.as_str())
    }

    /// The moving obstacle within reach of a centre at `at`.
    fn mover_at(&self, at: Point) -> Option<&str> {
        self.moving_obstacles
            .iter()
            .find(|o| (at.x - o.center.x).hypot(at.y - o.center.y) < self.mover_reach * o.radius)
            .map(|o| o.name.as_str())
    }

    fn sense(&mut self, at_ms: f64, events: &mut Vec<Event>) {
        let robot = self.robot.center;
        for sonar in &mut self.sonars {
            if sonar
                .last_report_ms
                .is_some_and(|last| at_ms - last < SONAR_PERIOD_MS)
            {
                continue;
            }
            let reading = if sonar.senses.x && (robot.y - sonar.position.y).abs() <= SONAR_BAND {
                Some((sonar.position.x - robot.x, Axis::X))
            } else if sonar.senses.y && (robot.x - sonar.position.x).abs() <= SONAR_BAND {
                Some((sonar.position.y - robot.y, Axis::Y))
            } else {
                None
            };
            if let Some((distance, axis)) = reading {
                sonar.last_report_ms = Some(at_ms);
                events.push(Event::SonarActivated(SonarReport {
                    sonar_name: sonar.name.clone(),
                    distance: distance.trunc() as i64,
                    axis,
                }));
            }
        }
    }

    /// A copy of the ground truth: the robot's centre, and the obstacles as they stand (their
    /// boxes without the padding; a moving obstacle as its sphere's square).
    pub(crate) fn snapshot(&self) -> RoomSnapshot {
        RoomSnapshot {
            time_ms: self.now_ms,
            commands: self.commands,
            floor: self.floor,
            robot: RobotView {
                position: self.robot.center,
                heading_deg: self.robot_heading_deg(),
                footprint: 0.0,
                activity: match (self.robot.turn, self.robot.drive) {
                    (Some(Turn { right: false, .. }), _) => Activity::TurningLeft,
                    (Some(Turn { right: true, .. }), _) => Activity::TurningRight,
                    (None, Some(Drive { forward: true, .. })) => Activity::MovingForward,
                    (None, Some(Drive { forward: false, .. })) => Activity::MovingBackward,
                    (None, None) => Activity::Idle,
                },
            },
            static_obstacles: self
                .static_obstacles
                .iter()
                .map(|o| ObstacleView {
                    name: o.name.clone(),
                    center: o.center,
                    size: o.size,
                })
                .collect(),
            moving_obstacles: self
                .moving_obstacles
                .iter()
                .map(|o| ObstacleView {
                    name: o.name.clone(),
                    center: o.center,
                    size: Size {
                        x: 2.0 * o.radius,
                        y: 2.0 * o.radius,
                    },
                })
                .collect(),
            sonars: self
                .sonars
                .iter()
                .map(|s| SonarView {
                    name: s.name.clone(),
                    position: s.position,
                    senses_x: s.senses.x,
                    senses_y: s.senses.y,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::room::config::{MovingObstacleConfig, PhysicsModel, StaticObstacleConfig, Vec2};

    /// The default room's floor and sonars, nothing on it, the robot at (`x`, `y`) floor units
    /// facing north; the original physics at exactly 60 frames per second and no relay delay,
    /// unless `tune` says otherwise.
    fn room(x: f64, y: f64, tune: impl FnOnce(&mut RoomConfig)) -> OriginalWorld {
        let mut config = RoomConfig::default_room().unwrap();
        config.static_obstacles.clear();
        config.moving_obstacles.clear();
        config.player.position = Vec2 {
            x: x / 24.0,
            y: y / 24.0,
        };
        config.physics = PhysicsConfig {
            model: PhysicsModel::Original,
            fps: Range {
                min: 60.0,
                max: 60.0,
            },
            first_frame_ms: Range { min: 0.0, max: 0.0 },
            ..PhysicsConfig::default()
        };
        tune(&mut config);
        OriginalWorld::new(&config).unwrap()
    }

    fn a_box(name: &str, (x, y): (f64, f64), (w, d): (f64, f64)) -> StaticObstacleConfig {
        StaticObstacleConfig {
            name: name.into(),
            center_position: Vec2 {
                x: x / 24.0,
                y: y / 24.0,
            },
            size: Vec2 {
                x: w / 24.0,
                y: d / 24.0,
            },
        }
    }

    /// A moving obstacle that stands still at (`x`, `y`), 2 units wide.
    fn a_still_mover((x, y): (f64, f64)) -> MovingObstacleConfig {
        MovingObstacleConfig {
            name: "cat".into(),
            position: Vec2 {
                x: x / 24.0,
                y: y / 24.0,
            },
            direction_axis: AxisFlags { x: true, y: false },
            speed: 0.0,
            range: 4.0,
            size: None,
        }
    }

    fn collisions(events: &[Event]) -> Vec<String> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Collision(c) => Some(c.object_name.clone()),
                _ => None,
            })
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn a_move_covers_one_step_per_frame_rendered_while_its_timer_runs() {
        let mut world = room(1.5, 22.5, |_| {});
        assert_eq!(
            world.receive(Command::MoveForward(250), 5.0),
            Outcome::Accepted
        );
        let events = world.advance_to(1000.0);
        assert!(collisions(&events).is_empty());
        // Frames at 16.7, 33.3, ... 250 ms fall inside the timer's 5–255 ms: 15 steps of 0.2.
        assert!(
            close(world.robot_position().y, 22.5 - 3.0),
            "{:?}",
            world.robot_position()
        );
        assert!(close(world.robot_position().x, 1.5));
        assert!(world.is_idle());
    }

    #[test]
    fn the_timer_starts_when_the_command_reaches_the_page() {
        let mut world = room(1.5, 22.5, |c| {
            c.physics.first_frame_ms = Range {
                min: 90.0,
                max: 90.0,
            }
        });
        world.receive(Command::MoveForward(250), 0.0);
        world.advance_to(89.0);
        assert!(close(world.robot_position().y, 22.5), "not there yet");
        world.advance_to(1000.0);
        // Reaches the page at 90 ms, runs to 340 ms: frames 6 (100 ms) to 20, 15 steps.
        assert!(
            close(world.robot_position().y, 19.5),
            "{:?}",
            world.robot_position()
        );
    }

    #[test]
    fn a_frame_rate_that_halves_mid_run_halves_the_ground_a_move_covers() {
        let mut world = room(1.5, 22.5, |c| {
            c.physics.rate_change = Some(RateChange {
                at_ms: 1000.0,
                factor: 0.5,
            })
        });
        world.receive(Command::MoveForward(250), 0.0);
        world.advance_to(900.0);
        // 60 frames a second: 15 steps of 0.2.
        assert!(close(world.robot_position().y, 19.5));
        world.receive(Command::MoveForward(250), 1000.0);
        world.advance_to(2000.0);
        // 30 a second from 1 s on: about 7 or 8 steps.
        let moved = 19.5 - world.robot_position().y;
        assert!((1.3..=1.7).contains(&moved), "{moved}");
    }

    #[test]
    fn during_a_stall_nothing_moves_nothing_collides_and_no_sonar_reports() {
        let mut world = room(1.5, 1.5, |c| {
            c.physics.stall = Some(Stall {
                at_ms: 100.0,
                for_ms: 5000.0,
            })
        });
        world.advance_to(99.0);
        let before = world.frame();
        // Into the top wall, a tile away: in any frame this would collide.
        world.receive(Command::MoveForward(-1), 100.0);
        world.receive(Command::MoveBackward(2000), 200.0);
        let events = world.advance_to(5099.0);
        assert!(events.is_empty(), "{events:?}");
        assert_eq!(world.frame(), before, "no frame ran");
        assert!(close(world.robot_position().y, 1.5));
        // Back: the backward move's timer ran out meanwhile, so nothing moves after it either.
        world.advance_to(6000.0);
        assert!(world.frame() > before);
        assert!(close(world.robot_position().y, 1.5));
        assert!(world.is_idle());
    }

    #[test]
    fn a_lower_frame_rate_covers_less_ground_in_the_same_time() {
        let mut world = room(1.5, 22.5, |c| {
            c.physics.fps = Range {
                min: 25.0,
                max: 25.0,
            }
        });
        world.receive(Command::MoveForward(250), 5.0);
        world.advance_to(1000.0);
        // Frames every 40 ms: 40, 80, ... 240 inside 5–255 ms, 6 steps.
        assert!(
            close(world.robot_position().y, 22.5 - 1.2),
            "{:?}",
            world.robot_position()
        );
    }

    #[test]
    fn frames_jitter_within_the_configured_rate() {
        let mut world = room(1.5, 1.5, |c| {
            c.physics.fps = Range {
                min: 25.0,
                max: 30.0,
            }
        });
        let mut gaps = Vec::new();
        let mut last = 0.0;
        for _ in 0..500 {
            world.step();
            gaps.push(world.time_ms() - last);
            last = world.time_ms();
        }
        assert!(gaps
            .iter()
            .all(|&g| (1000.0 / 30.0 - 1e-9..=40.0 + 1e-9).contains(&g)));
        let shortest = gaps.iter().copied().fold(f64::INFINITY, f64::min);
        let longest = gaps.iter().copied().fold(0.0, f64::max);
        assert!(
            longest - shortest > 5.0,
            "the rate varies: {shortest}..{longest}"
        );
    }

    #[test]
    fn the_relay_delays_each_command_within_its_range_and_keeps_their_order() {
        let mut starts = Vec::new();
        for seed in 0..40 {
            let mut world = room(1.5, 22.5, |c| {
                c.physics.first_frame_ms = Range {
                    min: 7.0,
                    max: 160.0,
                };
                c.physics.seed = seed;
            });
            // An endless move and the alarm right after it: if the alarm overtook the move,
            // the robot would drive on until the wall.
            world.receive(Command::MoveForward(-1), 0.0);
            world.receive(Command::Alarm, 0.0);
            let mut first_step = None;
            while world.time_ms() < 1000.0 {
                world.step();
                if first_step.is_none() && world.robot_position().y < 22.5 {
                    first_step = Some(world.time_ms());
                }
            }
            assert!(
                world.robot_position().y > 22.5 - 3.0,
                "the alarm came after the move"
            );
            if let Some(at) = first_step {
                assert!((7.0..=160.0 + 1000.0 / 60.0).contains(&at), "{at}");
                starts.push(at);
            }
        }
        let (earliest, latest) = starts
            .iter()
            .fold((f64::INFINITY, 0.0_f64), |(lo, hi), &s| {
                (lo.min(s), hi.max(s))
            });
        assert!(
            latest - earliest > 50.0,
            "delays vary: {earliest}..{latest}"
        );
    }

    #[test]
    fn a_wall_stops_the_centre_within_one_step_of_the_floor_edge_with_one_collision() {
        let mut world = room(1.5, 1.5, |_| {});
        world.receive(Command::MoveForward(-1), 0.0);
        let events = world.advance_to(2000.0);
        assert_eq!(collisions(&events), [FLOOR_BORDER]);
        let y = world.robot_position().y;
        assert!((0.0..0.2).contains(&y), "{y}");
        assert!(world.is_idle(), "the collision ended the endless move");
    }

    #[test]
    fn a_static_obstacle_is_padded_by_two_units_and_keeps_its_y_as_written() {
        // A 1-unit box on tile (3,2), y as written (the original would mirror it to row 5).
        let mut world = room(10.5, 22.5, |c| {
            c.static_obstacles = vec![a_box("box", (10.5, 7.5), (1.0, 1.0))]
        });
        world.receive(Command::MoveForward(-1), 0.0);
        let events = world.advance_to(10_000.0);
        assert_eq!(collisions(&events), ["box"]);
        // Its padded box ends at 7.5 + 0.5 + 2 = 10.
        let y = world.robot_position().y;
        assert!((10.0..10.2).contains(&y), "{y}");
    }

    #[test]
    fn the_padding_is_configurable() {
        let mut world = room(10.5, 22.5, |c| {
            c.static_obstacles = vec![a_box("box", (10.5, 7.5), (1.0, 1.0))];
            c.physics.obstacle_padding = 0.0;
        });
        world.receive(Command::MoveForward(-1), 0.0);
        world.advance_to(10_000.0);
        let y = world.robot_position().y;
        assert!((8.0..8.2).contains(&y), "{y}");
    }

    #[test]
    fn a_moving_obstacle_near_a_robot_standing_still_sends_a_collision_every_frame() {
        // 2 units wide, so it reaches 3 × 1 unit; the robot stands 2.5 units from it.
        let mut world = room(10.5, 10.5, |c| {
            c.moving_obstacles = vec![a_still_mover((13.0, 10.5))]
        });
        let mut burst = Vec::new();
        for _ in 0..10 {
            burst.extend(collisions(&world.step()));
        }
        assert_eq!(burst, vec!["cat"; 10]);
    }

    #[test]
    fn a_forward_step_into_a_movers_reach_is_blocked_once_and_ends_the_move() {
        let mut world = room(10.5, 10.5, |c| {
            c.moving_obstacles = vec![a_still_mover((10.5, 5.0))]
        });
        world.receive(Command::MoveForward(-1), 0.0);
        let events = world.advance_to(5000.0);
        assert_eq!(collisions(&events), ["cat"]);
        let distance = world.robot_position().y - 5.0;
        assert!((3.0..3.2).contains(&distance), "{distance}");
        assert!(world.is_idle());
    }

    #[test]
    fn a_turn_is_exactly_a_quarter_over_its_time_less_50_ms() {
        // 50 frames per second: frames on whole multiples of 20 ms.
        let mut world = room(10.5, 10.5, |c| {
            c.physics.fps = Range {
                min: 50.0,
                max: 50.0,
            }
        });
        world.receive(Command::TurnRight(300), 0.0);
        let mut during = Vec::new();
        while world.time_ms() < 250.0 - 1e-9 {
            world.step();
            during.push(world.robot_heading_deg());
        }
        // The first frame after 250 ms (260 ms) ends the 250 ms tween.
        assert_eq!(world.robot_heading_deg(), 90.0);
        assert!(during[..during.len() - 1]
            .iter()
            .all(|&h| h > 0.0 && h < 90.0));
        assert!(during.windows(2).all(|w| w[0] <= w[1]));
        world.receive(Command::TurnLeft(300), world.time_ms());
        world.advance_to(1000.0);
        assert_eq!(world.robot_heading_deg(), 0.0);
        assert_eq!(world.robot_position(), Point { x: 10.5, y: 10.5 });
    }

    #[test]
    fn a_turn_that_reaches_the_page_during_a_turn_is_dropped() {
        let mut world = room(10.5, 10.5, |_| {});
        world.receive(Command::TurnRight(300), 0.0);
        world.advance_to(100.0);
        world.receive(Command::TurnRight(300), 100.0);
        world.advance_to(2000.0);
        assert_eq!(world.robot_heading_deg(), 90.0);
    }

    #[test]
    fn a_turn_under_50_ms_is_refused_instead_of_spinning_for_ever() {
        let mut world = room(10.5, 10.5, |_| {});
        assert!(matches!(
            world.receive(Command::TurnLeft(40), 0.0),
            Outcome::Ignored(_)
        ));
        world.advance_to(1000.0);
        assert_eq!(world.robot_heading_deg(), 0.0);
        world.receive(Command::TurnLeft(50), world.time_ms());
        world.advance_to(2000.0);
        assert_eq!(world.robot_heading_deg(), 270.0, "50 ms turns at once");
    }

    #[test]
    fn a_move_during_a_turn_follows_the_curve() {
        let mut world = room(10.5, 10.5, |_| {});
        world.receive(Command::TurnRight(300), 0.0);
        world.receive(Command::MoveForward(200), 50.0);
        world.advance_to(2000.0);
        let at = world.robot_position();
        assert!(at.x > 10.5 + 0.5 && at.y < 10.5 - 0.5, "{at:?}");
        assert_eq!(world.robot_heading_deg(), 90.0);
    }

    #[test]
    fn a_new_move_replaces_the_one_going_and_alarm_ends_it() {
        let mut world = room(10.5, 10.5, |c| {
            c.physics.fps = Range {
                min: 50.0,
                max: 50.0,
            }
        });
        world.receive(Command::MoveForward(1000), 0.0);
        world.advance_to(100.0);
        world.receive(Command::MoveBackward(120), 100.0);
        world.advance_to(1500.0);
        // Five steps forward (20 to 100 ms), five back (120 to 200 ms, the timer ending at
        // 220): the forward move's timer no longer counts.
        assert!(
            close(world.robot_position().y, 10.5),
            "{:?}",
            world.robot_position()
        );
        world.receive(Command::MoveForward(-1), world.time_ms());
        world.advance_to(1600.0);
        world.receive(Command::Alarm, world.time_ms());
        world.advance_to(1620.0);
        let stopped = world.robot_position();
        world.advance_to(3000.0);
        assert_eq!(world.robot_position(), stopped);
        assert!(stopped.y < 10.5);
    }

    #[test]
    fn a_sonar_reports_the_truncated_distance_at_most_every_800_ms() {
        // sonar1 stands at (1.5, 0) and senses along y.
        let mut world = room(2.9, 4.7, |_| {});
        let reports: Vec<_> = world
            .advance_to(2000.0)
            .into_iter()
            .filter_map(|e| match e {
                Event::SonarActivated(r) => Some((r.sonar_name, r.distance)),
                _ => None,
            })
            .collect();
        assert_eq!(reports, vec![("sonar1".to_owned(), -4); 3]);
        let mut outside = room(3.1, 4.7, |_| {});
        assert!(
            outside.advance_to(2000.0).is_empty(),
            "out of its 1.5-unit band"
        );
    }

    #[test]
    fn the_same_seed_replays_the_same_room() {
        let run = |seed| {
            let mut world = room(1.5, 22.5, |c| {
                c.physics = PhysicsConfig {
                    model: PhysicsModel::Original,
                    seed,
                    ..PhysicsConfig::default()
                }
            });
            world.receive(Command::MoveForward(250), 0.0);
            world.advance_to(300.0);
            world.receive(Command::TurnRight(300), 300.0);
            world.advance_to(2000.0);
            world.snapshot()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1).time_ms, run(2).time_ms);
    }

    #[test]
    fn the_snapshot_shows_a_point_robot_where_it_really_is() {
        let mut world = room(1.5, 22.5, |c| {
            c.static_obstacles = vec![a_box("box", (10.5, 7.5), (1.0, 1.0))]
        });
        world.receive(Command::MoveForward(-1), 0.0);
        world.advance_to(100.0);
        let snapshot = world.snapshot();
        assert_eq!(snapshot.robot.footprint, 0.0);
        assert_eq!(snapshot.robot.activity, Activity::MovingForward);
        assert_eq!(snapshot.robot.position, world.robot_position());
        assert_eq!(snapshot.static_obstacles[0].size, Size { x: 1.0, y: 1.0 });
        assert_eq!(snapshot.time_ms, world.time_ms());
    }

    #[test]
    fn the_robot_may_not_start_inside_a_padded_box() {
        let mut config = RoomConfig::default_room().unwrap();
        config.moving_obstacles.clear();
        config.static_obstacles = vec![a_box("box", (3.0, 1.5), (1.0, 1.0))];
        let error = OriginalWorld::new(&config).unwrap_err().to_string();
        assert!(error.contains("player.position"), "{error}");
    }
}

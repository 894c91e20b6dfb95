//! The room's physics: a pure world stepped one animation frame at a time.
//!
//! No clock and no I/O: the server decides when to step, tests step it directly. One step is one
//! frame of the original page at 60 frames per second, so a robot `speed` is floor units per
//! step, as in the original.
//!
//! Rules, and where they differ from the original on purpose:
//! - The robot's footprint is an axis-aligned square. Turns happen in place and always end on a
//!   multiple of 90°, so the footprint never needs rotating.
//! - A move step is taken only if the footprint's next position overlaps nothing; otherwise one
//!   `collision` is emitted and the move ends (walls and static obstacles end a move in the
//!   original too; we do the same for moving obstacles so a client sees one collision per
//!   blocked move). Touching exactly is not overlapping: the robot can drive along a wall.
//! - A moving obstacle passes through the robot rather than stopping. When it comes into contact
//!   with the robot it emits one `collision` (the original sends one per frame while in contact).
//! - A turn cannot be interrupted: while it runs every command is ignored (the original drops a
//!   turn sent during a turn and bends a move into the turn's curve; ignoring is the safe choice).
//!   A turn shorter than [`MIN_TURN_MS`] takes [`MIN_TURN_MS`] (the original spins forever).
//! - A move sent during a move replaces it; a turn sent during a move ends the move first.
//! - `alarm` ends a move and is ignored during a turn.

use super::config::{AxisFlags, ConfigError, Heading, RoomConfig};
use super::snapshot::{Activity, ObstacleView, Point, RobotView, RoomSnapshot, Size, SonarView};
use crate::protocol::{Axis, Command, Event, SonarReport, FLOOR_BORDER};

/// Frames per simulated second.
pub const FRAMES_PER_SECOND: f64 = 60.0;

/// One step of the world, in simulated milliseconds.
pub const FRAME_MS: f64 = 1000.0 / FRAMES_PER_SECOND;

/// The shortest turn; shorter requests are stretched to this.
pub const MIN_TURN_MS: f64 = 50.0;

/// A sonar reports at most once per this many frames (0.8 s), as the original.
pub const SONAR_PERIOD_FRAMES: u64 = 48;

/// Half the width of the band in which a sonar sees the robot, in floor units.
pub(crate) const SONAR_BAND: f64 = 1.5;

/// Overlaps thinner than this are rounding, not contact.
const EPSILON: f64 = 1e-9;

/// What became of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The robot does it.
    Accepted,
    /// The robot ignores it, for this reason.
    Ignored(&'static str),
}

/// The virtual room: the robot, the obstacles, the sonars and the time.
#[derive(Debug, Clone)]
pub struct World {
    floor: Size,
    robot: Robot,
    static_obstacles: Vec<StaticObstacle>,
    moving_obstacles: Vec<MovingObstacle>,
    sonars: Vec<Sonar>,
    /// Steps taken since the start: the simulated time, exactly.
    frame: u64,
    commands: u64,
}

#[derive(Debug, Clone, Copy)]
struct Robot {
    center: Point,
    footprint: f64,
    /// Quarter turns clockwise from north.
    quarter: u8,
    /// Floor units per frame.
    speed: f64,
    motion: Motion,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Idle,
    /// `remaining_ms` is `None` for "until something is hit".
    Moving {
        forward: bool,
        remaining_ms: Option<f64>,
    },
    Turning {
        right: bool,
        duration_ms: f64,
        elapsed_ms: f64,
    },
}

#[derive(Debug, Clone)]
struct StaticObstacle {
    name: String,
    bounds: Rect,
}

#[derive(Debug, Clone)]
struct MovingObstacle {
    name: String,
    origin: Point,
    axis: AxisFlags,
    /// Radians per second.
    speed: f64,
    range: f64,
    size: Size,
    center: Point,
    /// Whether it overlapped the robot after the last step, so contact is reported once.
    touching: bool,
}

#[derive(Debug, Clone)]
struct Sonar {
    name: String,
    position: Point,
    senses: AxisFlags,
    last_report: Option<u64>,
}

/// An axis-aligned rectangle in floor units.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rect {
    min: Point,
    max: Point,
}

impl Rect {
    fn centered(center: Point, size: Size) -> Self {
        Rect {
            min: Point {
                x: center.x - size.x / 2.0,
                y: center.y - size.y / 2.0,
            },
            max: Point {
                x: center.x + size.x / 2.0,
                y: center.y + size.y / 2.0,
            },
        }
    }

    /// Overlap of more than rounding; shared edges do not count.
    fn overlaps(&self, other: &Rect) -> bool {
        self.min.x < other.max.x - EPSILON
            && other.min.x < self.max.x - EPSILON
            && self.min.y < other.max.y - EPSILON
            && other.min.y < self.max.y - EPSILON
    }

    fn within(&self, floor: Size) -> bool {
        self.min.x >= -EPSILON
            && self.min.y >= -EPSILON
            && self.max.x <= floor.x + EPSILON
            && self.max.y <= floor.y + EPSILON
    }
}

impl Robot {
    fn bounds_at(&self, center: Point) -> Rect {
        Rect::centered(
            center,
            Size {
                x: self.footprint,
                y: self.footprint,
            },
        )
    }

    /// The unit vector it faces; exact, so straight moves keep the other coordinate unchanged.
    fn facing(&self) -> (f64, f64) {
        match self.quarter % 4 {
            0 => (0.0, -1.0),
            1 => (1.0, 0.0),
            2 => (0.0, 1.0),
            _ => (-1.0, 0.0),
        }
    }

    fn heading_deg(&self) -> f64 {
        let base = f64::from(self.quarter % 4) * 90.0;
        let turned = match self.motion {
            Motion::Turning {
                right,
                duration_ms,
                elapsed_ms,
            } => {
                let part = 90.0 * (elapsed_ms / duration_ms).min(1.0);
                if right {
                    part
                } else {
                    -part
                }
            }
            _ => 0.0,
        };
        (base + turned).rem_euclid(360.0)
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

    fn bounds(&self) -> Rect {
        Rect::centered(self.center, self.size)
    }
}

fn to_floor(fraction: super::config::Vec2, floor: Size) -> Point {
    Point {
        x: fraction.x * floor.x,
        y: fraction.y * floor.y,
    }
}

impl World {
    /// Builds the room a config describes, at time zero with the robot idle.
    pub fn new(config: &RoomConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let floor = Size {
            x: config.floor.size.x,
            y: config.floor.size.y,
        };
        let robot = Robot {
            center: to_floor(config.player.position, floor),
            footprint: config.footprint(),
            quarter: match config.player.heading {
                Heading::North => 0,
                Heading::East => 1,
                Heading::South => 2,
                Heading::West => 3,
            },
            speed: config.player.speed,
            motion: Motion::Idle,
        };
        let static_obstacles = config
            .static_obstacles
            .iter()
            .map(|o| StaticObstacle {
                name: o.name.clone(),
                bounds: Rect::centered(
                    to_floor(o.center_position, floor),
                    Size {
                        x: o.size.x * floor.x,
                        y: o.size.y * floor.y,
                    },
                ),
            })
            .collect();
        let moving_obstacles = config
            .moving_obstacles
            .iter()
            .map(|o| {
                let origin = to_floor(o.position, floor);
                let size = o.size.map_or(
                    Size {
                        x: super::config::DEFAULT_MOVING_OBSTACLE_SIDE,
                        y: super::config::DEFAULT_MOVING_OBSTACLE_SIDE,
                    },
                    |s| Size {
                        x: s.x * floor.x,
                        y: s.y * floor.y,
                    },
                );
                MovingObstacle {
                    name: o.name.clone(),
                    origin,
                    axis: o.direction_axis,
                    speed: o.speed,
                    range: o.range,
                    size,
                    center: origin,
                    touching: false,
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
                last_report: None,
            })
            .collect();
        let mut world = World {
            floor,
            robot,
            static_obstacles,
            moving_obstacles,
            sonars,
            frame: 0,
            commands: 0,
        };
        let start = world.robot.bounds_at(world.robot.center);
        if let Some(blocker) = world.blocker(&start) {
            return Err(ConfigError::Invalid {
                field: "player.position".into(),
                problem: if blocker == FLOOR_BORDER {
                    "the robot's footprint must lie on the floor"
                } else {
                    "the robot must not start inside an obstacle"
                },
            });
        }
        for obstacle in &mut world.moving_obstacles {
            obstacle.touching = obstacle.bounds().overlaps(&start);
        }
        Ok(world)
    }

    /// Simulated time since the start, in milliseconds.
    pub(crate) fn time_ms(&self) -> f64 {
        self.frame as f64 * FRAME_MS
    }

    /// Steps taken since the start.
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// The robot's centre, in floor units.
    pub fn robot_position(&self) -> Point {
        self.robot.center
    }

    /// The robot's compass heading in degrees, [0, 360).
    pub fn robot_heading_deg(&self) -> f64 {
        self.robot.heading_deg()
    }

    /// Whether the robot is standing still.
    pub fn is_idle(&self) -> bool {
        self.robot.motion == Motion::Idle
    }

    /// Hands the robot a command; it takes effect from the next step.
    pub fn command(&mut self, command: Command) -> Outcome {
        self.commands += 1;
        if matches!(self.robot.motion, Motion::Turning { .. }) {
            return Outcome::Ignored("a turn cannot be interrupted");
        }
        self.robot.motion = match command {
            Command::MoveForward(ms) | Command::MoveBackward(ms) => {
                let forward = matches!(command, Command::MoveForward(_));
                match ms {
                    0 => Motion::Idle,
                    ms if ms < 0 => Motion::Moving {
                        forward,
                        remaining_ms: None,
                    },
                    ms => Motion::Moving {
                        forward,
                        remaining_ms: Some(ms as f64),
                    },
                }
            }
            Command::TurnLeft(ms) | Command::TurnRight(ms) => Motion::Turning {
                right: matches!(command, Command::TurnRight(_)),
                duration_ms: (ms as f64).max(MIN_TURN_MS),
                elapsed_ms: 0.0,
            },
            Command::Alarm => Motion::Idle,
        };
        Outcome::Accepted
    }

    /// Advances the world by one frame and returns what happened.
    pub fn step(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        self.frame += 1;
        self.step_robot(&mut events);
        self.step_moving_obstacles(&mut events);
        self.sense(&mut events);
        events
    }

    fn step_robot(&mut self, events: &mut Vec<Event>) {
        match self.robot.motion {
            Motion::Idle => {}
            Motion::Turning {
                right,
                duration_ms,
                elapsed_ms,
            } => {
                let elapsed_ms = elapsed_ms + FRAME_MS;
                if elapsed_ms >= duration_ms - EPSILON {
                    self.robot.quarter = (self.robot.quarter + if right { 1 } else { 3 }) % 4;
                    self.robot.motion = Motion::Idle;
                } else {
                    self.robot.motion = Motion::Turning {
                        right,
                        duration_ms,
                        elapsed_ms,
                    };
                }
            }
            Motion::Moving {
                forward,
                remaining_ms,
            } => {
                let step_ms = remaining_ms.map_or(FRAME_MS, |r| r.min(FRAME_MS));
                let distance = self.robot.speed * step_ms / FRAME_MS;
                let (dx, dy) = self.robot.facing();
                let sign = if forward { 1.0 } else { -1.0 };
                let next = Point {
                    x: self.robot.center.x + sign * dx * distance,
                    y: self.robot.center.y + sign * dy * distance,
                };
                if let Some(blocker) = self.blocker(&self.robot.bounds_at(next)) {
                    events.push(Event::collision(blocker));
                    // Stop against what is in the way rather than a whole step short of it,
                    // as a real robot does: a drifted robot that meets a wall is square on
                    // its tile again.
                    self.robot.center = self.farthest_free(next);
                    self.robot.motion = Motion::Idle;
                    return;
                }
                self.robot.center = next;
                self.robot.motion = match remaining_ms.map(|r| r - step_ms) {
                    Some(r) if r <= EPSILON => Motion::Idle,
                    remaining_ms => Motion::Moving {
                        forward,
                        remaining_ms,
                    },
                };
            }
        }
    }

    /// The farthest point on the way from the robot's centre to `to` where it overlaps nothing
    /// (its centre, if it overlaps something already).
    fn farthest_free(&self, to: Point) -> Point {
        let from = self.robot.center;
        if self.blocker(&self.robot.bounds_at(from)).is_some() {
            return from;
        }
        let at = |f: f64| Point {
            x: from.x + (to.x - from.x) * f,
            y: from.y + (to.y - from.y) * f,
        };
        // Bisection: `free` never overlaps, `blocked` does; a step is at most 0.2 units, so
        // 30 halvings leave far less than a float's worth of a tile.
        let (mut free, mut blocked) = (0.0, 1.0);
        for _ in 0..30 {
            let mid = (free + blocked) / 2.0;
            if self.blocker(&self.robot.bounds_at(at(mid))).is_some() {
                blocked = mid;
            } else {
                free = mid;
            }
        }
        // Already touching: stay put exactly, rather than a hair's breadth closer.
        if free * (to.x - from.x).hypot(to.y - from.y) < 1e-6 {
            return from;
        }
        at(free)
    }

    /// The name of the first thing `bounds` overlaps, if any.
    fn blocker(&self, bounds: &Rect) -> Option<&str> {
        if !bounds.within(self.floor) {
            return Some(FLOOR_BORDER);
        }
        if let Some(o) = self
            .static_obstacles
            .iter()
            .find(|o| o.bounds.overlaps(bounds))
        {
            return Some(&o.name);
        }
        self.moving_obstacles
            .iter()
            .find(|o| o.bounds().overlaps(bounds))
            .map(|o| o.name.as_str())
    }

    fn step_moving_obstacles(&mut self, events: &mut Vec<Event>) {
        let seconds = self.frame as f64 / FRAMES_PER_SECOND;
        let robot = self.robot.bounds_at(self.robot.center);
        for obstacle in &mut self.moving_obstacles {
            obstacle.center = obstacle.center_at(seconds);
            let touching = obstacle.bounds().overlaps(&robot);
            if touching && !obstacle.touching {
                events.push(Event::collision(obstacle.name.clone()));
            }
            obstacle.touching = touching;
        }
    }

    fn sense(&mut self, events: &mut Vec<Event>) {
        let robot = self.robot.center;
        for sonar in &mut self.sonars {
            if sonar
                .last_report
                .is_some_and(|last| self.frame - last < SONAR_PERIOD_FRAMES)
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
                sonar.last_report = Some(self.frame);
                events.push(Event::SonarActivated(SonarReport {
                    sonar_name: sonar.name.clone(),
                    distance: distance.trunc() as i64,
                    axis,
                }));
            }
        }
    }

    /// A copy of the ground truth.
    pub fn snapshot(&self) -> RoomSnapshot {
        let obstacle = |name: &str, bounds: Rect| ObstacleView {
            name: name.to_owned(),
            center: Point {
                x: (bounds.min.x + bounds.max.x) / 2.0,
                y: (bounds.min.y + bounds.max.y) / 2.0,
            },
            size: Size {
                x: bounds.max.x - bounds.min.x,
                y: bounds.max.y - bounds.min.y,
            },
        };
        RoomSnapshot {
            time_ms: self.time_ms(),
            commands: self.commands,
            floor: self.floor,
            robot: RobotView {
                position: self.robot.center,
                heading_deg: self.robot.heading_deg(),
                footprint: self.robot.footprint,
                activity: match self.robot.motion {
                    Motion::Idle => Activity::Idle,
                    Motion::Moving { forward: true, .. } => Activity::MovingForward,
                    Motion::Moving { forward: false, .. } => Activity::MovingBackward,
                    Motion::Turning { right: false, .. } => Activity::TurningLeft,
                    Motion::Turning { right: true, .. } => Activity::TurningRight,
                },
            },
            static_obstacles: self
                .static_obstacles
                .iter()
                .map(|o| obstacle(&o.name, o.bounds))
                .collect(),
            moving_obstacles: self
                .moving_obstacles
                .iter()
                .map(|o| ObstacleView {
                    name: o.name.clone(),
                    center: o.center,
                    size: o.size,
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

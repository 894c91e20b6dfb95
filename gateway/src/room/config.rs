//! The room's configuration: the original environment's scene config, as JSON.
//!
//! Field names are the original's (`floor`, `player`, `sonars`, `staticObstacles`,
//! `movingObstacles`, ...), so one of its scenes can be loaded as it is. Positions are fractions
//! of the floor, (0,0) top-left and (1,1) bottom-right. What the original does not have is
//! optional, with a documented default.
//!
//! One deliberate difference: the original mirrors a static obstacle's y (config y 0.3 stands at
//! 0.7). Our room uses y as written for everything, in both physics: the mirroring is a quirk of
//! how the original draws its boxes, and a scene is easier to read with y as written.
//!
//! `physics` (ours only) picks the rules the room runs by: `"square"` (the default, see
//! [`super::world`]) or `"original"` (the original's point robot, see [`super::original`]), as a
//! name or as an object with the original's parameters.

use serde::{Deserialize, Deserializer, Serialize};

/// The room shipped with the gateway, used when no other is given.
pub(crate) const DEFAULT_ROOM: &str = include_str!("../../../maps/rooms/default.json");

/// How many tiles the gateway's default grid has along the floor's shorter side; the robot's
/// footprint defaults to one such tile.
pub(crate) const DEFAULT_TILES_PER_SIDE: f64 = 8.0;

/// The side of a moving obstacle when its config gives no size, in floor units: the diameter of
/// the original's sphere.
pub(crate) const DEFAULT_MOVING_OBSTACLE_SIDE: f64 = 2.0;

/// A whole room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct RoomConfig {
    /// The floor.
    pub floor: FloorConfig,
    /// The robot. The original's later versions call it `robot`; both names are read.
    #[serde(alias = "robot")]
    pub player: PlayerConfig,
    /// The sonars.
    #[serde(default)]
    pub(crate) sonars: Vec<SonarConfig>,
    /// Obstacles that never move.
    #[serde(default)]
    pub static_obstacles: Vec<StaticObstacleConfig>,
    /// Obstacles that move back and forth.
    #[serde(default)]
    pub moving_obstacles: Vec<MovingObstacleConfig>,
    /// The rules the room runs by. Not in the original; defaults to the square robot.
    #[serde(default, deserialize_with = "physics")]
    pub physics: PhysicsConfig,
}

/// Which rules the room runs by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PhysicsModel {
    /// A square robot one tile wide on a fixed 60 frames per second, stopping flush against
    /// what it meets: a robot that keeps to the grid.
    #[default]
    Square,
    /// The original environment's physics: a point robot stepping once per animation frame at a
    /// jittering frame rate, obstacles padded, commands reaching the page late.
    Original,
}

/// The rules the room runs by, with the original physics' parameters (unused by the square
/// robot).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// The rules.
    pub model: PhysicsModel,
    /// The page's frame rate, drawn afresh for every frame from this range (frames per second).
    /// The original renders at the browser's rate: 55–60 in a small headless window, 25–30 in a
    /// large one.
    pub fps: Range,
    /// How long after a command arrives the page receives it (ms), drawn for every command; the
    /// original's relay takes 7–160 ms. Commands keep their order.
    pub first_frame_ms: Range,
    /// How far a static obstacle's box reaches beyond its size on every side for the robot's
    /// centre, in floor units (2 in the original).
    pub(crate) obstacle_padding: f64,
    /// A moving obstacle collides when the robot's centre is closer than this many times its
    /// radius (about 3 in the original).
    pub(crate) mover_reach: f64,
    /// Seeds the frame rate's and the relay's randomness, so a room replays the same way.
    pub seed: u64,
    /// The frame rate changing mid-run, as a browser's does when other work takes the machine
    /// or the window changes; `null`: the same all along.
    pub rate_change: Option<RateChange>,
    /// A time the page renders no frame at all (a hidden tab, a closed laptop lid, a crashed
    /// page): the robot does not move, collides with nothing and no sonar reports it, while the
    /// page's timers still run. `null`: none.
    pub stall: Option<Stall>,
}

/// From `atMs` on, the page renders `factor` times as many frames a second.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct RateChange {
    pub at_ms: f64,
    pub factor: f64,
}

/// No frame from `atMs` for `forMs`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct Stall {
    pub at_ms: f64,
    pub for_ms: f64,
}

/// The longest stall a room takes, in ms: a day, for a page that never comes back.
pub const MAX_STALL_MS: f64 = 86_400_000.0;

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            model: PhysicsModel::Square,
            fps: Range {
                min: 55.0,
                max: 60.0,
            },
            first_frame_ms: Range {
                min: 7.0,
                max: 160.0,
            },
            obstacle_padding: 2.0,
            mover_reach: 3.0,
            seed: 0,
            rate_change: None,
            stall: None,
        }
    }
}

/// A closed range of numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    /// The least.
    pub min: f64,
    /// The most.
    pub max: f64,
}

impl Range {
    fn is_valid(&self) -> bool {
        self.min.is_finite() && self.max.is_finite() && self.min <= self.max
    }
}

/// Reads `physics` as a model's name (`"original"`, with the default parameters) or as a whole
/// object.
fn physics<'de, D: Deserializer<'de>>(deserializer: D) -> Result<PhysicsConfig, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Physics {
        Model(PhysicsModel),
        Config(PhysicsConfig),
    }
    Ok(match Physics::deserialize(deserializer)? {
        Physics::Model(model) => PhysicsConfig {
            model,
            ..PhysicsConfig::default()
        },
        Physics::Config(config) => config,
    })
}

/// The floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorConfig {
    /// Width and depth in floor units.
    pub size: Vec2,
}

/// The robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct PlayerConfig {
    /// Where its centre starts, as fractions of the floor.
    pub position: Vec2,
    /// Floor units per animation frame (60 frames per second).
    pub speed: f64,
    /// The side of its square footprint in floor units. Not in the original; defaults to one
    /// tile of an 8×8 grid over the floor's shorter side.
    #[serde(default)]
    pub(crate) footprint: Option<f64>,
    /// Where it faces at the start. Not in the original; defaults to north (the top wall).
    #[serde(default)]
    pub heading: Heading,
}

/// A sonar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub(crate) struct SonarConfig {
    /// The name its reports carry.
    pub(crate) name: String,
    /// Where it stands, as fractions of the floor.
    pub(crate) position: Vec2,
    /// Which axes it measures along.
    pub(crate) sense_axis: AxisFlags,
}

/// An obstacle that never moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct StaticObstacleConfig {
    /// The name a collision with it carries.
    pub name: String,
    /// Its centre, as fractions of the floor (y as written, not mirrored).
    pub center_position: Vec2,
    /// Its width and depth, as fractions of the floor.
    pub size: Vec2,
}

/// An obstacle that moves back and forth along its axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct MovingObstacleConfig {
    /// The name a collision with it carries.
    pub name: String,
    /// The centre of its swing, as fractions of the floor.
    pub position: Vec2,
    /// The axes it moves along (both: diagonally).
    pub direction_axis: AxisFlags,
    /// Angular frequency of the swing in radians per second, as the original's `sin(t·speed)`.
    pub speed: f64,
    /// Amplitude of the swing in floor units either side of `position`.
    #[serde(default = "default_range")]
    pub range: f64,
    /// Its width and depth as fractions of the floor. Not in the original; defaults to 2×2
    /// floor units.
    #[serde(default)]
    pub size: Option<Vec2>,
}

/// The original's amplitude before `range` existed.
fn default_range() -> f64 {
    4.0
}

/// A pair of numbers: a position, a size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vec2 {
    /// Left to right.
    pub x: f64,
    /// Top to bottom.
    pub y: f64,
}

/// A flag per axis. The original wrote them as booleans, and in early scenes as 0/1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisFlags {
    /// Along x.
    #[serde(deserialize_with = "flag")]
    pub x: bool,
    /// Along y.
    #[serde(deserialize_with = "flag")]
    pub y: bool,
}

/// Reads a boolean written as `true`/`false` or as a number (non-zero is true).
fn flag<'de, D: Deserializer<'de>>(deserializer: D) -> Result<bool, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Flag {
        Bool(bool),
        Number(f64),
    }
    Ok(match Flag::deserialize(deserializer)? {
        Flag::Bool(b) => b,
        Flag::Number(n) => n != 0.0,
    })
}

/// Where the robot faces. North is the top wall (-y).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Heading {
    /// Towards the top wall.
    #[default]
    North,
    /// Towards the right wall.
    East,
    /// Towards the bottom wall.
    South,
    /// Towards the left wall.
    West,
}

/// A room config that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not JSON, or not a room.
    #[error("not a room config: {0}")]
    Parse(#[from] serde_json::Error),
    /// A value out of range.
    #[error("{field}: {problem}")]
    Invalid {
        /// Which value.
        field: String,
        /// What is wrong with it.
        problem: &'static str,
    },
}

impl RoomConfig {
    /// Parses and checks a room config.
    pub fn from_json(text: &str) -> Result<Self, ConfigError> {
        let config: RoomConfig = serde_json::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// The shipped default room.
    pub fn default_room() -> Result<Self, ConfigError> {
        Self::from_json(DEFAULT_ROOM)
    }

    /// The robot's footprint side in floor units, its default applied.
    pub(crate) fn footprint(&self) -> f64 {
        self.player
            .footprint
            .unwrap_or_else(|| self.floor.size.x.min(self.floor.size.y) / DEFAULT_TILES_PER_SIDE)
    }

    /// Checks the values serde cannot: sizes, finiteness, the robot's start.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |field: String, problem| Err(ConfigError::Invalid { field, problem });
        let floor = self.floor.size;
        if !(positive(floor.x) && positive(floor.y)) {
            return invalid("floor.size".into(), "must be positive");
        }
        if !fraction(self.player.position) {
            return invalid("player.position".into(), "must be fractions 0..1");
        }
        if !positive(self.player.speed) {
            return invalid("player.speed".into(), "must be positive");
        }
        let footprint = self.footprint();
        if !positive(footprint) || footprint > floor.x.min(floor.y) {
            return invalid(
                "player.footprint".into(),
                "must be positive and fit the floor",
            );
        }
        for (i, sonar) in self.sonars.iter().enumerate() {
            if !fraction(sonar.position) {
                return invalid(format!("sonars[{i}].position"), "must be fractions 0..1");
            }
        }
        for (i, obstacle) in self.static_obstacles.iter().enumerate() {
            if !finite(obstacle.center_position) {
                return invalid(
                    format!("staticObstacles[{i}].centerPosition"),
                    "must be finite",
                );
            }
            if !non_negative(obstacle.size) {
                return invalid(format!("staticObstacles[{i}].size"), "must not be negative");
            }
        }
        let physics = &self.physics;
        if !(physics.fps.is_valid() && physics.fps.min > 0.0 && physics.fps.max <= 1000.0) {
            return invalid(
                "physics.fps".into(),
                "must be a range above 0 and at most 1000",
            );
        }
        if !(physics.first_frame_ms.is_valid() && physics.first_frame_ms.min >= 0.0) {
            return invalid("physics.firstFrameMs".into(), "must be a range not below 0");
        }
        if !(physics.obstacle_padding.is_finite() && physics.obstacle_padding >= 0.0) {
            return invalid("physics.obstaclePadding".into(), "must not be negative");
        }
        if !(physics.mover_reach.is_finite() && physics.mover_reach >= 0.0) {
            return invalid("physics.moverReach".into(), "must not be negative");
        }
        if let Some(change) = physics.rate_change {
            let fps = |f: f64| f * change.factor;
            if !(change.at_ms.is_finite()
                && change.at_ms >= 0.0
                && change.factor.is_finite()
                && fps(physics.fps.min) > 0.0
                && fps(physics.fps.max) <= 1000.0)
            {
                return invalid(
                    "physics.rateChange".into(),
                    "must start at a time not below 0 and keep the rate above 0 and at most 1000",
                );
            }
        }
        if let Some(stall) = physics.stall {
            if !(stall.at_ms.is_finite()
                && stall.at_ms >= 0.0
                && (0.0..=MAX_STALL_MS).contains(&stall.for_ms))
            {
                return invalid(
                    "physics.stall".into(),
                    "must start at a time not below 0 and last at most a day",
                );
            }
        }
        for (i, obstacle) in self.moving_obstacles.iter().enumerate() {
            let field = |name: &str| format!("movingObstacles[{i}].{name}");
            if !finite(obstacle.position) {
                return invalid(field("position"), "must be finite");
            }
            if !(obstacle.speed.is_finite() && obstacle.range.is_finite()) {
                return invalid(field("speed/range"), "must be finite");
            }
            if obstacle.size.is_some_and(|size| !non_negative(size)) {
                return invalid(field("size"), "must not be negative");
            }
        }
        Ok(())
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn finite(v: Vec2) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

fn fraction(v: Vec2) -> bool {
    (0.0..=1.0).contains(&v.x) && (0.0..=1.0).contains(&v.y)
}

fn non_negative(v: Vec2) -> bool {
    finite(v) && v.x >= 0.0 && v.y >= 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_room_loads() {
        let room = RoomConfig::default_room().unwrap();
        assert_eq!(room.floor.size, Vec2 { x: 24.0, y: 24.0 });
        assert_eq!(room.footprint(), 3.0);
        assert_eq!(room.player.heading, Heading::North);
        let names: Vec<_> = room.sonars.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["sonar1", "sonar2"]);
        assert_eq!(room.static_obstacles.len(), 1);
        assert_eq!(room.moving_obstacles.len(), 1);
        assert_eq!(room.physics, PhysicsConfig::default());
        assert_eq!(room.physics.model, PhysicsModel::Square);
    }

    #[test]
    fn physics_is_a_model_name_or_an_object_with_its_parameters() {
        let with = |physics: &str| {
            let mut room: serde_json::Value = serde_json::from_str(DEFAULT_ROOM).unwrap();
            room["physics"] = serde_json::from_str(physics).unwrap();
            RoomConfig::from_json(&room.to_string())
        };
        let named = with(r#""original""#).unwrap().physics;
        assert_eq!(named.model, PhysicsModel::Original);
        assert_eq!(
            named.fps,
            Range {
                min: 55.0,
                max: 60.0
            }
        );
        assert_eq!(
            named.first_frame_ms,
            Range {
                min: 7.0,
                max: 160.0
            }
        );
        assert_eq!((named.obstacle_padding, named.mover_reach), (2.0, 3.0));
        let object = with(r#"{"model":"original","fps":{"min":25,"max":30},"seed":7}"#)
            .unwrap()
            .physics;
        assert_eq!(
            object.fps,
            Range {
                min: 25.0,
                max: 30.0
            }
        );
        assert_eq!(object.seed, 7);
        assert_eq!(object.first_frame_ms, named.first_frame_ms);
        assert!(with(r#""round""#).is_err());
        assert!(with(r#"{"model":"original","fsp":{"min":25,"max":30}}"#).is_err());
        let error = with(r#"{"model":"original","fps":{"min":30,"max":25}}"#)
            .unwrap_err()
            .to_string();
        assert!(error.contains("physics.fps"), "{error}");
    }

    #[test]
    fn an_original_scene_loads_as_written() {
        let scene = r#"{
            "floor": { "size": { "x": 40, "y": 40 } },
            "robot": { "position": { "x": 0.5, "y": 0.8 }, "speed": 0.2 },
            "sonars": [ { "name": "sonar-1", "position": { "x": 0.8, "y": 0.8 },
                          "senseAxis": { "x": true, "y": false } } ],
            "movingObstacles": [ { "name": "moving-obstacle-1", "position": { "x": 0.5, "y": 0.5 },
                                   "directionAxis": { "x": 1, "y": 0 }, "speed": 1 } ],
            "staticObstacles": [ { "name": "static-obstacle-1",
                                   "centerPosition": { "x": 0.2, "y": 0.5 },
                                   "size": { "x": 0.5, "y": 0.01 } } ]
        }"#;
        let room = RoomConfig::from_json(scene).unwrap();
        assert_eq!(room.footprint(), 5.0);
        assert!(room.moving_obstacles[0].direction_axis.x);
        assert!(!room.moving_obstacles[0].direction_axis.y);
        assert_eq!(room.moving_obstacles[0].range, 4.0);
    }

    #[test]
    fn bad_values_are_refused_with_their_field() {
        let base = RoomConfig::default_room().unwrap();
        let mut room = base.clone();
        room.player.speed = 0.0;
        assert!(room
            .validate()
            .unwrap_err()
            .to_string()
            .contains("player.speed"));
        let mut room = base.clone();
        room.floor.size.x = f64::NAN;
        assert!(room
            .validate()
            .unwrap_err()
            .to_string()
            .contains("floor.size"));
        let mut room = base;
        room.player.position.x = 1.5;
        assert!(room
            .validate()
            .unwrap_err()
            .to_string()
            .contains("player.position"));
        assert!(matches!(
            RoomConfig::from_json(r#"{"floor":{}}"#),
            Err(ConfigError::Parse(_))
        ));
    }
}

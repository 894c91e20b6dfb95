//! The `[robot]` table of the gateway's configuration: where the robot is and how long its moves
//! take.

use serde::{Deserialize, Serialize};
use shared::pose::{Axis, SonarPlace};

/// The shortest turn the link ever sends: the original environment spins forever on a shorter one.
pub(crate) const MIN_TURN_MS: u64 = 50;

/// How the gateway reaches and times the robot.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// The robot's `host:port`, for example the original three.js environment on port 8999.
    /// Absent: the gateway starts its built-in virtual room on loopback and drives that.
    pub address: Option<String>,
    /// How long `moveForward` runs to cover one tile, in milliseconds. It depends on the robot's
    /// speed (in the original, on the browser's frame rate): `ddr calibrate --write` measures it.
    pub tile_ms: u64,
    /// How long a 90° turn takes, in milliseconds. Never below 50: the original spins forever on
    /// a shorter turn, so the link stretches it to 50.
    pub turn_ms: u64,
    /// A margin waited after each move or turn before it counts as done, in milliseconds, so the
    /// next command never lands on a move or turn that is still running.
    pub settle_ms: u64,
    /// The real time, in milliseconds, that a command and the collision it causes spend
    /// travelling and waiting to be handled (for the original environment, also the delay
    /// before its first frame moves the robot: 7 to 160 ms). A blocked forward move is timed
    /// from sending the command to hearing of the collision, so this much is taken off before
    /// backing up; otherwise every bump would leave the robot a little off its tile.
    pub latency_ms: u64,
    /// The name the sonar at the start-point (top-left, sonar1) reports with. The original's
    /// default scene calls it `sonar-1`.
    pub sonar_start: String,
    /// The name the sonar at the end-point (bottom-right, sonar2) reports with.
    pub sonar_end: String,
    /// The first wait before reconnecting to a robot that is unreachable or hung up, in
    /// milliseconds; it doubles after every failed attempt.
    pub reconnect_min_ms: u64,
    /// The longest wait between two connection attempts, in milliseconds.
    pub reconnect_max_ms: u64,
    /// Keep an estimate of the robot's position in floor units, correct it with the sonars,
    /// walls and bumps, and recentre the robot on its tile when it drifts. Off: moves are
    /// open-loop, timed only.
    pub pose_correction: bool,
    /// How far (floor units) the estimate may stand off the tile's centre along the direction
    /// of travel before a short move recentres the robot.
    pub recentre_tolerance: f64,
    /// Floor units from the robot's centre to the wall when a wall stops it: about 0 for the
    /// original's point robot, half a tile for a square robot that stops flush.
    pub wall_clearance: f64,
    /// Floor units an obstacle keeps the robot's centre away from it (2 in the original, half
    /// a tile for a square robot): a bumped robot can have driven at most a tile and a half
    /// less this.
    pub obstacle_clearance: f64,
    /// How much the latency varies from one command to the next (ms, one standard deviation):
    /// the doubt in how far a blocked move got.
    pub latency_jitter_ms: u64,
    /// The room as the sonars measure it.
    pub geometry: GeometryConfig,
}

/// The floor and the sonars, in floor units with (0, 0) at the top-left corner, `x` to the
/// right and `y` down; the defaults are the shipped room (`maps/rooms/default.json`).
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GeometryConfig {
    /// The floor's width and depth.
    pub(crate) floor_x: f64,
    pub(crate) floor_y: f64,
    /// Where the start-point's sonar (sonar1) stands and the axis it measures along.
    pub(crate) sonar_start_at: SonarPlace,
    /// Where the end-point's sonar (sonar2) stands.
    pub(crate) sonar_end_at: SonarPlace,
    /// How far across its axis a sonar sees the robot.
    pub(crate) sonar_band: f64,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        GeometryConfig {
            floor_x: 24.0,
            floor_y: 24.0,
            sonar_start_at: SonarPlace {
                x: 1.5,
                y: 0.0,
                axis: Axis::Y,
            },
            sonar_end_at: SonarPlace {
                x: 24.0,
                y: 22.5,
                axis: Axis::X,
            },
            sonar_band: 1.5,
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            address: None,
            tile_ms: 250,
            turn_ms: 300,
            settle_ms: 30,
            latency_ms: 3,
            sonar_start: "sonar1".into(),
            sonar_end: "sonar2".into(),
            reconnect_min_ms: 200,
            reconnect_max_ms: 5000,
            pose_correction: true,
            recentre_tolerance: 0.25,
            wall_clearance: 1.5,
            obstacle_clearance: 1.5,
            latency_jitter_ms: 5,
            geometry: GeometryConfig::default(),
        }
    }
}

/// A `[robot]` setting that cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum RobotConfigError {
    /// A setting is out of its range.
    #[error("robot.{field}: {problem}")]
    Invalid {
        /// The key under `[robot]`.
        field: &'static str,
        /// What is wrong with it.
        problem: &'static str,
    },
}

impl RobotConfig {
    /// Checks the settings a robot could not be driven with.
    ///
    /// [`crate::robot::spawn`] copes with a config that fails this (it stretches a short turn,
    /// for one), but a configuration loader should refuse it so the user learns of the mistake.
    pub(crate) fn validate(&self) -> Result<(), RobotConfigError> {
        let invalid = |field, problem| Err(RobotConfigError::Invalid { field, problem });
        if self.tile_ms == 0 {
            return invalid("tile_ms", "must be above 0");
        }
        if self.turn_ms < MIN_TURN_MS {
            return invalid("turn_ms", "must be at least 50 (shorter turns never end)");
        }
        if self.sonar_start.is_empty() || self.sonar_end.is_empty() {
            return invalid("sonar_start", "sonar names must not be empty");
        }
        if self.sonar_start == self.sonar_end {
            return invalid("sonar_end", "must differ from sonar_start");
        }
        if self.reconnect_min_ms == 0 {
            return invalid("reconnect_min_ms", "must be above 0");
        }
        if self.reconnect_max_ms < self.reconnect_min_ms {
            return invalid("reconnect_max_ms", "must be at least reconnect_min_ms");
        }
        let g = &self.geometry;
        let finite_positive = |v: f64| v.is_finite() && v > 0.0;
        if !(finite_positive(g.floor_x) && finite_positive(g.floor_y)) {
            return invalid("geometry.floor_x", "the floor's size must be above 0");
        }
        if !(finite_positive(self.recentre_tolerance)) {
            return invalid("recentre_tolerance", "must be above 0");
        }
        let clearances = [self.wall_clearance, self.obstacle_clearance, g.sonar_band];
        if !clearances.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return invalid(
                "wall_clearance",
                "clearances and the sonar band must be 0 or more",
            );
        }
        if self.address.as_deref().is_some_and(str::is_empty) {
            return invalid(
                "address",
                "must be host:port, or absent for the virtual room",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_valid_and_as_documented() {
        let config = RobotConfig::default();
        assert_eq!(config.validate(), Ok(()));
        assert_eq!(
            (config.tile_ms, config.turn_ms, config.settle_ms),
            (250, 300, 30)
        );
        assert_eq!(
            (config.sonar_start.as_str(), config.sonar_end.as_str()),
            ("sonar1", "sonar2")
        );
        assert_eq!(
            (config.reconnect_min_ms, config.reconnect_max_ms),
            (200, 5000)
        );
        assert_eq!(config.address, None);
    }

    /// Spoils one setting of a config.
    type Spoil = fn(&mut RobotConfig);

    #[test]
    fn settings_that_cannot_work_are_refused() {
        let cases: [(Spoil, &str); 5] = [
            (|c| c.turn_ms = 49, "turn_ms"),
            (|c| c.tile_ms = 0, "tile_ms"),
            (|c| c.sonar_end = "sonar1".into(), "sonar_end"),
            (|c| c.reconnect_max_ms = 100, "reconnect_max_ms"),
            (|c| c.reconnect_min_ms = 0, "reconnect_min_ms"),
        ];
        for (spoil, field) in cases {
            let mut config = RobotConfig::default();
            spoil(&mut config);
            let error = config.validate().unwrap_err().to_string();
            assert!(error.starts_with(&format!("robot.{field}:")), "{error}");
        }
    }

    #[test]
    fn unknown_keys_are_refused_and_missing_ones_default() {
        let json = serde_json::json!({ "tile_ms": 400, "sonar_start": "sonar-1" });
        let config: RobotConfig = serde_json::from_value(json).unwrap();
        assert_eq!(config.tile_ms, 400);
        assert_eq!(config.sonar_start, "sonar-1");
        assert_eq!(config.turn_ms, 300);
        let typo = serde_json::json!({ "tile_msec": 400 });
        assert!(serde_json::from_value::<RobotConfig>(typo).is_err());
    }
}

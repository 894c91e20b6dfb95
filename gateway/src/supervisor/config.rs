//! The `[cleaning]` settings: the room's size, the conditions and the run's timings.

use serde::{Deserialize, Serialize};
use shared::TimeOfDay;

/// What the cleaning needs and when it may work.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CleaningConfig {
    /// Tiles across the room (1 to 256); the robot's footprint is one tile.
    pub width: u16,
    /// Tiles down the room (1 to 256).
    pub height: u16,
    /// The robot works only while the temperature is at most this, in °C (R-TempOk).
    pub max_temperature: f64,
    /// The working window's start, `HH:MM` or `HH:MM:SS` (R-TimeOk). A window whose start is
    /// after its end runs across midnight.
    pub window_start: TimeOfDay,
    /// The working window's end (exclusive).
    pub window_end: TimeOfDay,
    /// START needs sonar1 to have seen the robot within this distance (floor units) (R-Start).
    pub sonar_distance: i64,
    /// ...and that recently, in milliseconds (the sonar reports every 0.8 s while it sees it).
    pub start_seen_within_ms: u64,
    /// A sensor reading older than this (milliseconds) counts as unknown, and unknown is not
    /// OK: START is refused and a run ends.
    pub stale_after_ms: u64,
    /// How long to wait for sonar2 to confirm the robot is on the end-point, in milliseconds.
    pub end_confirm_ms: u64,
    /// The retained MQTT topic the state is published on for other consumers.
    pub state_topic: String,
    /// How many events the log keeps.
    pub events_kept: usize,
}

impl Default for CleaningConfig {
    fn default() -> Self {
        CleaningConfig {
            width: 8,
            height: 8,
            max_temperature: 25.0,
            window_start: TimeOfDay::hm(9, 0),
            window_end: TimeOfDay::hm(11, 0),
            sonar_distance: 5,
            start_seen_within_ms: 3000,
            stale_after_ms: 10_000,
            end_confirm_ms: 3000,
            state_topic: "ddr/state".into(),
            events_kept: 200,
        }
    }
}

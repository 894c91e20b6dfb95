//! The room's ground truth as plain data, for the console's optional "true room" overlay.
//!
//! It is a read-only copy: nothing in it can drive the robot. All positions and sizes are in
//! floor units, (0,0) the top-left corner, y growing towards the bottom wall.

use serde::{Deserialize, Serialize};

/// Everything in the room at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct RoomSnapshot {
    /// Simulated time since the room started, in milliseconds.
    pub time_ms: f64,
    /// How many commands the robot has received (accepted or ignored); lets a watcher tell that
    /// a command it sent has arrived.
    pub commands: u64,
    /// The floor's width and depth.
    pub floor: Size,
    /// The robot.
    pub robot: RobotView,
    /// Obstacles that never move.
    pub static_obstacles: Vec<ObstacleView>,
    /// Obstacles that move, where they are now.
    pub moving_obstacles: Vec<ObstacleView>,
    /// The sonars.
    pub sonars: Vec<SonarView>,
}

/// The robot's pose and what it is doing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct RobotView {
    /// Its centre.
    pub position: Point,
    /// Compass degrees in [0, 360): 0 faces the top wall, 90 the right wall.
    pub heading_deg: f64,
    /// The side of its square footprint.
    pub footprint: f64,
    /// What it is doing.
    pub activity: Activity,
}

/// What the robot is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub enum Activity {
    /// Standing still.
    Idle,
    /// Moving forward.
    MovingForward,
    /// Moving backward.
    MovingBackward,
    /// Turning left.
    TurningLeft,
    /// Turning right.
    TurningRight,
}

/// An obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObstacleView {
    /// Its name, as collisions report it.
    pub name: String,
    /// Its centre.
    pub center: Point,
    /// Its width and depth.
    pub size: Size,
}

/// A sonar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct SonarView {
    /// Its name, as its reports carry it.
    pub name: String,
    /// Where it stands.
    pub position: Point,
    /// Whether it measures along x (sees the robot in a horizontal band).
    pub senses_x: bool,
    /// Whether it measures along y (sees the robot in a vertical band).
    pub senses_y: bool,
}

/// A point on the floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Left to right.
    pub x: f64,
    /// Top to bottom.
    pub y: f64,
}

/// A width and a depth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Size {
    /// Along x.
    pub x: f64,
    /// Along y.
    pub y: f64,
}

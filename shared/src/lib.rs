//! The cleaning core that the gateway and the browser share.
//!
//! Everything here is pure: no I/O, no clocks, no threads. It compiles to
//! `wasm32-unknown-unknown`, so the console previews a run with the very planner the gateway
//! drives the robot with.
//!
//! # Layout
//! - [`geom`]: tile positions, headings, poses and the robot's actions.
//! - [`map`]: the tile map the cleaner learns (`0`, `1`, `t`, `p`, `x`).
//! - [`mapfile`]: the text format of a saved map, with typed parse errors.
//! - [`planner`]: A* over (tile, heading), with buffers reused from one plan to the next.
//! - [`pose`]: where the robot is in floor units, corrected by sonars, walls and bumps.
//! - [`cleaner`]: the cleaner as a state machine: events in, robot actions and map changes out.
//! - [`state`]: the state the gateway publishes and the updates to it, for every view.
//! - [`api`]: the REST and WebSocket messages between the gateway and the console.
//! - [`backoff`]: the waits between reconnection attempts, doubling, with jitter.
//! - [`time`]: the time of day (`HH:MM[:SS]`) and the working window.
//! - [`sweep`]: the arithmetic of a sweep of an empty room: the coverage yardstick, the lanes
//!   the cleaner prefers, the bound on a run's actions.
//! - [`sim`]: a ground-truth room in memory that answers the cleaner's actions, for tests and
//!   `ddr simulate`.

pub mod api;
pub mod backoff;
pub mod cleaner;
pub mod geom;
pub mod map;
pub mod mapfile;
pub mod planner;
pub mod pose;
pub mod sim;
pub mod state;
pub mod sweep;
pub mod time;

pub use backoff::Backoff;
pub use cleaner::{Cleaner, CleanerError, Input, Outcome, Output};
pub use geom::{Action, Heading, Pos, Pose};
pub use map::{Tile, TileMap};
pub use time::TimeOfDay;

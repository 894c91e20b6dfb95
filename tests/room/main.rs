//! The virtual room: its pure world (kinematics, sonars, moving obstacles, the snapshot), its
//! server against every kind of client, scaled time, and `ddr room` as a program.

#[path = "../support/mod.rs"]
mod support;

mod cli;
mod framing;
mod kinematics;
mod moving_obstacles;
mod original;
mod snapshot;
mod sonars;
mod time_scale;

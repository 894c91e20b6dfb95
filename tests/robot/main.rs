//! The robot link against the virtual room and a fake robot, and `ddr calibrate` against the
//! virtual room.

#[path = "../support/mod.rs"]
mod support;

mod calibrate;
mod link;

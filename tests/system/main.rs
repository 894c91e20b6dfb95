//! The whole system end to end in scaled time: runs that meet the requirements, and faults it
//! survives. The tests take turns (see `support::my_turn`).

#[path = "../support/mod.rs"]
mod support;

mod faults;
mod fleet;
mod history;
mod runs;
mod site;

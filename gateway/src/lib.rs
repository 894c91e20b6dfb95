//! The gateway: the imperative shell around the `shared` cleaning core.
//!
//! # Layout
//! - [`simulate`]: `ddr simulate`, the cleaner against a text room, instantly.
//! - [`room`]: the virtual room, a robot that speaks the virtual robot's TCP protocol.
//! - [`protocol`]: that protocol's messages and its `;`-delimited JSON framing, for both ends.

pub mod protocol;
pub mod room;
pub mod simulate;

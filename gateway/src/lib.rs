//! The gateway: the imperative shell around the `shared` cleaning core.
//!
//! # Layout
//! - [`clock`]: the scaled clock every task reads time from.
//! - [`simulate`]: `ddr simulate`, the cleaner against a text room, instantly.
//! - [`room`]: the virtual room, a robot that speaks the virtual robot's TCP protocol.
//! - [`protocol`]: that protocol's messages and its `;`-delimited JSON framing, for both ends.
//! - [`robot`]: the robot link, the task that turns cleaner actions into timed protocol commands.
//! - [`calibrate`]: `ddr calibrate`, measuring how long one tile forward takes with sonar1.
//! - [`mqtt`]: the embedded MQTT broker and the reconnecting clients the device tasks use.
//! - [`sensors`]: the thermometer and the clock over MQTT, their payloads, the virtual sensors.
//! - [`sensor_cmd`]: `ddr sensor`, publishing one sensor value to watch the system react.
//! - [`lamp`]: the blinker, the `ctrlEvent` control topic, the mock lamp and the Hue adapter.
//! - [`config`]: the configuration, from a TOML file, the environment and flags.
//! - [`files`]: files replaced whole (temporary file, sync, rename, sync the folder).
//! - [`maps`]: the saved map on disk, written atomically.
//! - [`history`]: every run and event in an SQLite file, written by a task of its own.
//! - [`supervisor`]: the application logic as a pure state machine: START/STOP, the
//!   conditions, the run's end and the published state.
//! - [`app`]: the task around the supervisor, and the handle the web layer uses.
//! - [`serve`]: `ddr serve`, every part wired together.
//! - [`metrics`]: the counters behind `GET /metrics`.
//! - [`homeassistant`]: the robot in Home Assistant, over MQTT discovery.
//! - [`web`]: login, the REST API, the live WebSocket and the console's files; `ddr user`.

pub mod app;
pub mod calibrate;
pub mod clock;
pub mod config;
pub mod files;
pub mod history;
pub mod homeassistant;
pub mod lamp;
pub mod maps;
pub mod metrics;
pub mod mqtt;
pub mod observers;
pub mod protocol;
pub mod robot;
pub mod room;
pub mod sensor_cmd;
pub mod sensors;
pub mod serve;
pub mod simulate;
pub mod supervisor;
pub mod user_cmd;
pub mod web;

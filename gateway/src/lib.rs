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
//! - [`web`]: login, the REST API, the live WebSocket and the console's files.
//! - [`fleet`]: following every robot of a site and sending them START and STOP, signed.
//! - [`fleet_cmd`]: `ddr fleet`, the site's console.
//! - [`user_cmd`]: `ddr user`, managing the console's users.
//! - [`observers`]: the tasks that watch the published state (run counter, state topic).
//!
//! Every module is private to the crate. What the binary needs is [`commands`]; what the
//! integration tests and examples reach into is [`testing`], and nothing else is public, so
//! the compiler reports what nothing uses.

mod accept;
mod app;
mod calibrate;
mod clock;
mod config;
mod files;
mod fleet;
mod fleet_cmd;
mod hex;
mod history;
mod homeassistant;
mod lamp;
mod maps;
mod metrics;
mod mqtt;
mod observers;
mod protocol;
mod robot;
mod room;
mod sensor_cmd;
mod sensors;
mod serve;
mod simulate;
mod site;
mod supervisor;
mod user_cmd;
mod web;

/// The subcommands of `ddr`: their arguments and entry points, all the binary uses.
pub mod commands {
    pub use crate::calibrate::{run as calibrate, Args as CalibrateArgs};
    pub use crate::fleet_cmd::{run as fleet, Args as FleetArgs};
    pub use crate::room::{run as room, Args as RoomArgs};
    pub use crate::sensor_cmd::{run as sensor, Args as SensorArgs};
    pub use crate::serve::{run as serve, Args as ServeArgs};
    pub use crate::simulate::{run as simulate, Args as SimulateArgs};
    pub use crate::user_cmd::{run as user, Args as UserArgs};
}

/// What the integration tests, the examples and the benchmarks drive: each part on its own,
/// against real sockets, brokers and files. Not an interface for other crates.
#[doc(hidden)]
pub mod testing {
    pub mod app {
        pub use crate::app::{StartError, StopError};
    }
    pub mod calibrate {
        pub use crate::calibrate::{measure, read_robot_config, CalibrateError, Calibration, Plan};
    }
    pub mod clock {
        pub use crate::clock::{Clock, WallTime};
    }
    pub mod config {
        pub use crate::config::Config;
    }
    pub mod fleet {
        pub use crate::fleet::config::FleetConfig;
        pub use crate::fleet::postgres::{DatabaseError, Filter, SiteDatabase, SiteReader};
        pub use crate::fleet_cmd::Fleet;
    }
    pub mod history {
        pub use crate::history::{
            spawn, FinishedRun, HistoryError, HistoryReader, HistoryStore, Record, Recorder,
            Writer, FILE_NAME,
        };
        pub mod sqlite {
            pub use crate::history::sqlite::{SqliteReader, SqliteStore};
        }
        pub mod outbox {
            pub use crate::history::outbox::{OutboxFile, SentEvent, SentRun};
        }
    }
    pub mod homeassistant {
        pub use crate::homeassistant::HomeAssistantConfig;
    }
    pub mod lamp {
        pub use crate::lamp::{
            spawn_lamps, spawn_mock_lamp, HueApi, HueColor, HueConfig, LampConfig,
        };
        pub mod hue {
            pub use crate::lamp::hue::{spawn_hue, Hue, HueError};
        }
    }
    pub mod maps {
        pub use crate::maps::MapStore;
    }
    pub mod mqtt {
        #[cfg(feature = "embedded-broker")]
        pub use crate::mqtt::start_embedded_broker;
        pub use crate::mqtt::{
            BrokerAddress, Credentials, EmbeddedBroker, Message, Mqtt, MqttConfig, MqttError,
            MqttSession,
        };
    }
    pub mod protocol {
        pub use crate::protocol::{Axis, Command, Event, JsonFrames, SonarReport, FLOOR_BORDER};
    }
    pub mod robot {
        pub use crate::robot::{spawn, RobotConfig, RobotLink};
    }
    pub mod room {
        pub use crate::room::{
            spawn, PhysicsModel, RoomConfig, RoomHandle, RoomSnapshot, World, MAX_CLIENTS,
        };
        pub mod config {
            pub use crate::room::config::{
                AxisFlags, Heading, MovingObstacleConfig, Range, RateChange, Stall,
                StaticObstacleConfig, Vec2, MAX_STALL_MS,
            };
        }
        pub mod snapshot {
            pub use crate::room::snapshot::{Activity, Point, RoomSnapshot};
        }
        pub mod truth {
            pub use crate::room::truth::{
                tiles_a_mover_can_block, tiles_blocked_by_static_obstacles,
            };
        }
        pub mod world {
            pub use crate::room::world::{
                Outcome, FRAMES_PER_SECOND, FRAME_MS, MIN_TURN_MS, SONAR_PERIOD_FRAMES,
            };
        }
    }
    pub mod sensors {
        pub use crate::sensors::{spawn_sensors, spawn_virtual_sensors, SensorsConfig};
    }
    pub mod serve {
        pub use crate::serve::System;
    }
    pub mod site {
        pub use crate::site::command::Signed;
        pub use crate::site::history::{open_ack, open_batch, Ack, Batch};
        pub use crate::site::{
            load_or_create_key, Order, SignedAnswer, SiteCommand, SiteConfig, SiteKey, Topics,
        };
    }
    pub mod supervisor {
        pub use crate::supervisor::{
            BlinkerCommand, BridgeHealth, CleaningConfig, Input, Loaded, Output, Reading,
            RobotEvent, RobotRequest, SensorReading, Setup, Sonar, SonarReading, Supervisor,
        };
    }
    pub mod web {
        pub use crate::web::{router, start, WebServer};
        pub mod config {
            pub use crate::web::config::MetricsAccess;
        }
        pub mod tokens {
            pub use crate::web::tokens::Tokens;
        }
        pub mod users {
            pub use crate::web::users::{random_password, Role, Users};
        }
        pub mod ws {
            pub use crate::web::ws::{feed, Frame, Updates, CLOSE_EXPIRED};
        }
    }
}

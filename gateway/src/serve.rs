//! `ddr serve`: the whole system, wired together.
//!
//! With no configuration everything runs on loopback: the embedded MQTT broker, the built-in
//! virtual room, the virtual thermometer and clock, and the mock lamp. Each can be swapped for
//! the real thing in the configuration. [`System::start`] does the wiring and is what the
//! system tests and the web layer build on.

use crate::app::{self, AppHandle};
use crate::clock::Clock;
use crate::config::{Config, MqttOverride, Overrides, RobotOverride, WebOverride};
use crate::lamp;
use crate::maps::MapStore;
use crate::mqtt::{self, EmbeddedBroker};
use crate::robot;
use crate::room::{self, RoomConfig, RoomHandle};
use crate::sensors;
use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Arguments of `ddr serve`; each overrides the configuration file and the environment.
#[derive(clap::Args, Debug, Default)]
pub struct Args {
    /// The configuration file (default: ddr.toml in the current folder, if there is one).
    #[arg(long, env = "DDR_CONFIG")]
    pub config: Option<PathBuf>,
    /// Run this many times faster than real time (only sensible with the built-in room).
    #[arg(long)]
    pub time_scale: Option<f64>,
    /// Drive the robot at HOST:PORT instead of the built-in virtual room.
    #[arg(long)]
    pub robot: Option<String>,
    /// Use the MQTT broker at this URL (mqtt://host:port or mqtts://host:port) instead of the
    /// embedded one.
    #[arg(long)]
    pub broker: Option<String>,
    /// The folder the learned map is saved in.
    #[arg(long)]
    pub maps_dir: Option<PathBuf>,
    /// Serve the console and the API on this address (e.g. 0.0.0.0:8080).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
}

impl Args {
    fn overrides(&self) -> Overrides {
        Overrides {
            time_scale: self.time_scale,
            maps_dir: self.maps_dir.clone(),
            robot: self.robot.clone().map(|address| RobotOverride { address }),
            mqtt: self.broker.clone().map(|broker| MqttOverride { broker }),
            web: self.listen.map(|listen| WebOverride { listen }),
        }
    }
}

/// Runs `ddr serve` until Ctrl-C.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let config = Config::load(args.config.as_deref(), &args.overrides())?;
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let system = System::start(config).await?;
        let web = crate::web::start(system.app.clone(), &system.config)
            .await
            .context("cannot start the web server")?;
        if let Some(password) = &web.first_password {
            // Shown once, on the terminal only: the users file keeps just its hash.
            eprintln!(
                "created the operator \"admin\" with the password {password}\n\
                 (in {}; change it with `ddr user`)",
                system.config.web.users_file.display()
            );
        }
        tracing::info!(
            robot = %system.robot_address,
            broker = %system.broker_address,
            console = %web.local_addr,
            "the gateway is running; Ctrl-C stops it"
        );
        tokio::signal::ctrl_c()
            .await
            .context("cannot listen for Ctrl-C")?;
        tracing::info!("shutting down");
        web.shutdown().await;
        system.shutdown().await;
        Ok(ExitCode::SUCCESS)
    })
}

/// A running system.
pub struct System {
    pub app: AppHandle,
    pub clock: Clock,
    pub config: Config,
    /// Where the robot link connects: the built-in room or the configured robot.
    pub robot_address: String,
    /// The MQTT broker everything uses.
    pub broker_address: String,
    /// The built-in virtual room, when no robot is configured.
    pub room: Option<RoomHandle>,
    /// Makes clients of the broker everything uses.
    pub mqtt: mqtt::Mqtt,
    broker: Option<EmbeddedBroker>,
    shutdown: CancellationToken,
    /// The tasks whose last words (alarm, lamp off, state) the shutdown waits for.
    last_words: Vec<tokio::task::JoinHandle<()>>,
}

/// The longest the shutdown waits for a task's last words (real time).
pub const LAST_WORDS: Duration = Duration::from_secs(5);

impl System {
    /// Starts every part the configuration asks for. Must run inside a tokio runtime.
    pub async fn start(config: Config) -> anyhow::Result<System> {
        config.validate()?;
        let clock = Clock::scaled(config.time_scale)?;
        let shutdown = CancellationToken::new();
        let (mqtt, broker) = mqtt::start(&config.mqtt).context("cannot start MQTT")?;
        let broker_address = match &broker {
            Some(b) => format!("embedded broker on {}", b.local_addr()),
            None => config.mqtt.broker.clone().unwrap_or_default(),
        };

        let (robot_address, room) = match &config.robot.address {
            Some(address) => (address.clone(), None),
            None => {
                let mut room_config = match &config.room.config {
                    Some(path) => {
                        let text = std::fs::read_to_string(path)
                            .with_context(|| format!("cannot read the room {}", path.display()))?;
                        RoomConfig::from_json(&text)
                            .with_context(|| format!("the room {}", path.display()))?
                    }
                    None => RoomConfig::default_room()?,
                };
                if let Some(model) = config.room.physics {
                    room_config.physics.model = model;
                }
                let listen = config
                    .room
                    .listen
                    .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 0)));
                let room = room::spawn(room_config, listen, config.time_scale)
                    .await
                    .context("cannot start the built-in virtual room")?;
                (room.local_addr().to_string(), Some(room))
            }
        };

        let link = robot::spawn(
            config.robot.clone(),
            (config.cleaning.width, config.cleaning.height),
            robot_address.clone(),
            clock,
            shutdown.child_token(),
        );
        let readings =
            sensors::spawn_sensors(&mqtt, config.sensors.clone(), clock, shutdown.child_token());
        sensors::spawn_virtual_sensors(
            &mqtt,
            config.sensors.clone(),
            clock,
            shutdown.child_token(),
        )?;
        let lamps = lamp::spawn_lamps(config.lamp.clone(), &mqtt, clock, shutdown.child_token());
        let store = MapStore::new(
            &config.maps_dir,
            config.cleaning.width,
            config.cleaning.height,
        );
        let (app, app_task) = app::spawn(
            config.cleaning.clone(),
            config.lamp.period_ms,
            store,
            app::Parts {
                robot_requests: link.requests,
                robot_events: link.events,
                sensors: readings,
                blinker: lamps.blinker.commands,
                lamp: lamps.blinker.lamp,
            },
            clock,
            shutdown.child_token(),
        )?;
        let state_task = spawn_state_topic(
            &mqtt,
            config.cleaning.state_topic.clone(),
            app.clone(),
            shutdown.child_token(),
        );
        // Joined in this order at shutdown: the app's last words go to the link and the
        // blinker, which pass them on before they end.
        let last_words = vec![app_task, link.task, lamps.blinker.task, state_task];
        Ok(System {
            app,
            clock,
            config,
            robot_address,
            broker_address,
            room,
            mqtt,
            broker,
            shutdown,
            last_words,
        })
    }

    /// Stops every task: a run going ends, the robot gets its alarm, the lamp goes off. Waits
    /// for the tasks that have last words to end (each for at most [`LAST_WORDS`]).
    pub async fn shutdown(self) {
        self.shutdown.cancel();
        for task in self.last_words {
            if tokio::time::timeout(LAST_WORDS, task).await.is_err() {
                tracing::warn!("a task did not end within {LAST_WORDS:?} of the shutdown");
            }
        }
        if let Some(room) = self.room {
            room.shutdown().await;
        }
        if let Some(broker) = self.broker {
            // Stopping joins the broker's threads: not on a runtime worker.
            tokio::task::spawn_blocking(move || broker.stop())
                .await
                .ok();
        }
    }
}

/// Publishes the state, retained, on `topic` for other consumers: at most four times a second,
/// always the latest, and again on every new connection (a restarted broker has lost it).
fn spawn_state_topic(
    mqtt: &mqtt::Mqtt,
    topic: String,
    app: AppHandle,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    let session = mqtt.session("state", Vec::new(), shutdown.clone());
    tokio::spawn(async move {
        // The whole session, not only the fields used: it ends when its receiver is dropped.
        let mut session = session;
        let mut watch = app.watch();
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                changed = watch.changed() => if changed.is_err() { break },
                up = session.connected.changed() => if up.is_err() { break },
            }
            if !session.publisher.is_connected() {
                continue;
            }
            let published = watch.borrow_and_update().clone();
            match serde_json::to_vec(&published.state) {
                Ok(json) => {
                    if !session.publisher.publish_reliably(&topic, json, true) {
                        tracing::debug!("state not published");
                    }
                }
                Err(e) => tracing::warn!("cannot encode the state: {e}"),
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    })
}

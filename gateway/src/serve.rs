//! `ddr serve`: the whole system, wired together.
//!
//! With no configuration everything runs on loopback: the embedded MQTT broker, the built-in
//! virtual room, the virtual thermometer and clock, and the mock lamp. Each can be swapped for
//! the real thing in the configuration. [`System::start`] does the wiring and is what the
//! system tests and the web layer build on.

use crate::app::{self, AppHandle, LAST_WORDS};
use crate::clock::Clock;
use crate::config::{Config, MqttOverride, Overrides, RobotOverride, WebOverride};
use crate::homeassistant;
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
use tokio_util::sync::CancellationToken;

/// Arguments of `ddr serve`; each overrides the configuration file and the environment.
#[derive(clap::Args, Debug, Default)]
pub struct Args {
    /// The configuration file (default: ddr.toml in the current folder, if there is one).
    #[arg(long, env = "DDR_CONFIG")]
    pub(crate) config: Option<PathBuf>,
    /// Run this many times faster than real time (only sensible with the built-in room).
    #[arg(long)]
    pub(crate) time_scale: Option<f64>,
    /// Drive the robot at HOST:PORT instead of the built-in virtual room.
    #[arg(long)]
    pub(crate) robot: Option<String>,
    /// Use the MQTT broker at this URL (mqtt://host:port or mqtts://host:port) instead of the
    /// embedded one.
    #[arg(long)]
    pub(crate) broker: Option<String>,
    /// The folder the gateway keeps its own files in (users, secrets, maps; default: data).
    #[arg(long)]
    pub(crate) data_dir: Option<PathBuf>,
    /// The folder the learned map is saved in (relative: within the data folder).
    #[arg(long)]
    pub(crate) maps_dir: Option<PathBuf>,
    /// Serve the console and the API on this address (e.g. 0.0.0.0:8080).
    #[arg(long)]
    pub(crate) listen: Option<SocketAddr>,
}

impl Args {
    fn overrides(&self) -> Overrides {
        Overrides {
            time_scale: self.time_scale,
            data_dir: self.data_dir.clone(),
            maps_dir: self.maps_dir.clone(),
            robot: self.robot.clone().map(|address| RobotOverride { address }),
            mqtt: self.broker.clone().map(|broker| MqttOverride { broker }),
            web: self.listen.map(|listen| WebOverride { listen }),
        }
    }
}

/// Runs `ddr serve` until SIGTERM or SIGINT (Ctrl-C); either runs the orderly shutdown (the
/// run ends, the robot gets its alarm, the lamp goes off, the state is published) and exits 0.
/// A second signal during it exits at once.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let config = Config::load(args.config.as_deref(), &args.overrides())?;
    for file in config.data_left_behind() {
        // Never moved for the user: the old file may belong to another gateway.
        tracing::warn!(
            "{} is in the current folder, but the gateway keeps its data in {}: move it there, \
             or set data_dir = \".\" to keep using it",
            file.display(),
            config.data_dir.display()
        );
    }
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        // Listening from the start: a signal that comes while starting up still shuts down
        // in order.
        let mut signals = Signals::new().context("cannot listen for signals")?;
        let system = System::start(config).await?;
        let web = crate::web::start(system.app.clone(), &system.config)
            .await
            .context("cannot start the web server")?;
        if let Some(file) = &web.first_password {
            // The password itself stays out of the log stream, which may end up in a journal.
            tracing::warn!(
                "created the operator \"admin\"; its password is in {} (readable only by you): \
                 log in, then delete the file or change the password with `ddr user password admin`",
                file.display()
            );
        }
        tracing::info!(
            robot = %system.robot_address,
            broker = %system.broker_address,
            console = %web.local_addr,
            "the gateway is running; Ctrl-C or SIGTERM stops it"
        );
        let signal = signals.next().await;
        tracing::info!("{signal}: shutting down (a second signal exits at once)");
        tokio::spawn(async move {
            let signal = signals.next().await;
            tracing::warn!("{signal} again: exiting without finishing the shutdown");
            std::process::exit(1);
        });
        web.shutdown().await;
        system.shutdown().await;
        tracing::info!("shut down");
        Ok(ExitCode::SUCCESS)
    })
}

/// The signals that stop the gateway: SIGTERM (systemd, Docker, `kill`) and SIGINT (Ctrl-C).
pub(crate) struct Signals {
    #[cfg(unix)]
    terminate: tokio::signal::unix::Signal,
    #[cfg(unix)]
    interrupt: tokio::signal::unix::Signal,
}

impl Signals {
    pub(crate) fn new() -> std::io::Result<Self> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            Ok(Signals {
                terminate: signal(SignalKind::terminate())?,
                interrupt: signal(SignalKind::interrupt())?,
            })
        }
        #[cfg(not(unix))]
        Ok(Signals {})
    }

    /// Waits for the next signal and names it.
    pub(crate) async fn next(&mut self) -> &'static str {
        #[cfg(unix)]
        {
            tokio::select! {
                _ = self.terminate.recv() => "SIGTERM",
                _ = self.interrupt.recv() => "SIGINT",
            }
        }
        #[cfg(not(unix))]
        {
            match tokio::signal::ctrl_c().await {
                Ok(()) => "Ctrl-C",
                Err(_) => std::future::pending().await,
            }
        }
    }
}

/// A running system.
pub struct System {
    pub app: AppHandle,
    pub clock: Clock,
    pub config: Config,
    /// Where the robot link connects: the built-in room or the configured robot.
    pub(crate) robot_address: String,
    /// The MQTT broker everything uses.
    pub(crate) broker_address: String,
    /// The built-in virtual room, when no robot is configured.
    pub room: Option<RoomHandle>,
    /// Makes clients of the broker everything uses.
    pub mqtt: mqtt::Mqtt,
    broker: Option<EmbeddedBroker>,
    shutdown: CancellationToken,
    /// Ends the app first, so its last words (the run's end, the alarm, the lamp off) reach
    /// the other tasks before they are told to end.
    app_shutdown: CancellationToken,
    /// The tasks whose last words (alarm, lamp off, state) the shutdown waits for.
    last_words: Vec<tokio::task::JoinHandle<()>>,
}

impl System {
    /// Starts every part the configuration asks for. Must run inside a tokio runtime.
    pub async fn start(config: Config) -> anyhow::Result<System> {
        let config = config.on_site();
        config.validate()?;
        // First: a history that cannot be opened stops the start before anything runs.
        let history = if config.history.enabled {
            Some(
                crate::history::open(&config.history, &config.maps_dir, config.site.is_some())
                    .context("cannot open the history")?,
            )
        } else {
            None
        };
        let clock = Clock::scaled(config.time_scale)?;
        let shutdown = CancellationToken::new();
        let (mqtt, broker) = mqtt::start(&config.mqtt)
            .await
            .context("cannot start MQTT")?;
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
            room.as_ref()
                .map(|room| -> robot::link::Announce { std::sync::Arc::new(room.reserve_for()) }),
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
        let app_shutdown = shutdown.child_token();
        let (history_parts, history_task, history_file) = match history {
            Some(h) => {
                let file = crate::site::outbox::HistoryFile {
                    path: config.history.path(&config.maps_dir),
                    committed: h.committed,
                };
                (Some((h.writer, h.reader)), Some(h.task), Some(file))
            }
            None => (None, None, None),
        };
        let (app, app_task) = app::spawn(
            config.cleaning.clone(),
            setup(&config, &clock),
            store,
            app::Parts {
                robot_requests: link.requests,
                robot_events: link.events,
                sensors: readings,
                blinker: lamps.blinker.commands,
                lamp: lamps.blinker.lamp,
                bridge: lamps.blinker.bridge,
                history: history_parts,
            },
            clock,
            app_shutdown.clone(),
        )?;
        let state_task = crate::observers::spawn_state_topic(
            &mqtt,
            config.cleaning.state_topic.clone(),
            app.clone(),
            shutdown.child_token(),
        );
        crate::observers::spawn_run_counter(app.clone(), shutdown.child_token());
        let home_assistant = homeassistant::spawn(
            config.homeassistant.clone(),
            mqtt.clone(),
            app.clone(),
            shutdown.child_token(),
        );
        // Joined in this order at shutdown: the app's last words go to the link and the
        // blinker, which pass them on before they end; the history writes what the app
        // queued once the app has dropped its end of the queue.
        let site = match &config.site {
            Some(site) => crate::site::spawn(
                site,
                &config.cleaning.state_topic,
                &mqtt,
                app.clone(),
                history_file,
                shutdown.child_token(),
            )
            .context("cannot join the site")?,
            None => Vec::new(),
        };
        let mut last_words = vec![
            app_task,
            link.task,
            lamps.blinker.task,
            state_task,
            home_assistant,
        ];
        last_words.extend(site);
        last_words.extend(history_task);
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
            app_shutdown,
            last_words,
        })
    }

    /// Stops every task: a run going ends, the robot gets its alarm, the lamp goes off. Waits
    /// for the tasks that have last words to end (each for at most [`LAST_WORDS`]).
    pub async fn shutdown(self) {
        // The app first: it ends a run going ("gateway shutting down") and hands the alarm
        // and the lamp's "off" to the link and the blinker while they still listen.
        self.app_shutdown.cancel();
        let mut last_words = self.last_words.into_iter();
        if let Some(app) = last_words.next() {
            if tokio::time::timeout(LAST_WORDS, app).await.is_err() {
                tracing::warn!("the app did not end within {LAST_WORDS:?} of the shutdown");
            }
        }
        self.shutdown.cancel();
        for task in last_words {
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

/// What the supervisor is told of the rest of the configuration.
fn setup(config: &Config, clock: &Clock) -> crate::supervisor::Setup {
    crate::supervisor::Setup {
        lamp_period_ms: config.lamp.period_ms,
        start_sonar: config.robot.sonar_start.clone(),
        virtual_clock: config.sensors.virtual_clock,
        virtual_thermometer: config.sensors.virtual_thermometer,
        wall: clock.wall_time(),
    }
}

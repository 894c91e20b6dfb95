//! `ddr fleet`: the console of a whole site. No robot of its own: it follows the robots whose
//! gateways joined the site (`[site]`, the same name and key) on the site's broker, and serves
//! the console and the API with the same users, tokens and throttles as `ddr serve`.

use crate::config::{Config, MqttOverride, Overrides, WebOverride};
use crate::fleet::postgres::{DatabaseError, SiteDatabase, SiteReader};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use tokio_util::sync::CancellationToken;

/// Arguments of `ddr fleet`; each overrides the configuration file and the environment.
#[derive(clap::Args, Debug, Default)]
pub struct Args {
    /// The configuration file (default: ddr.toml in the current folder, if there is one); it
    /// needs `[site]` with the site's name and key.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// The site's MQTT broker (mqtt://host:port or mqtts://host:port); unset, the fleet runs
    /// the embedded one for the site.
    #[arg(long)]
    pub(crate) broker: Option<String>,
    /// The folder the fleet keeps its own files in (users, secrets; default: data).
    #[arg(long)]
    pub(crate) data_dir: Option<PathBuf>,
    /// Serve the console and the API on this address (e.g. 0.0.0.0:8080).
    #[arg(long)]
    pub(crate) listen: Option<SocketAddr>,
}

/// A running fleet: the site's follower and its web server.
pub struct Fleet {
    pub web: crate::web::WebServer,
    broker: Option<crate::mqtt::EmbeddedBroker>,
    shutdown: CancellationToken,
    task: tokio::task::JoinHandle<()>,
    history: Option<tokio::task::JoinHandle<()>>,
}

impl Fleet {
    /// Starts following the site `config` names and serving its console.
    pub async fn start(config: Config) -> anyhow::Result<Fleet> {
        config.validate()?;
        let site = config
            .site
            .clone()
            .context("`ddr fleet` needs [site] with the site's name (and its key_file)")?;
        let key = crate::site::load_or_create_key(&site.key_file)?;
        let (mqtt, broker) = crate::mqtt::start(&config.mqtt)
            .await
            .context("cannot start MQTT")?;
        let broker_address = match &broker {
            Some(b) => format!("embedded broker on {}", b.local_addr()),
            None => config.mqtt.broker.clone().unwrap_or_default(),
        };
        let shutdown = CancellationToken::new();
        let history = match &config.fleet {
            Some(fleet) => {
                // A newer schema stops the start; a database that is away only waits.
                let database = match SiteDatabase::connect(&fleet.database).await {
                    Ok(db) => Some(db),
                    Err(e @ DatabaseError::TooNew { .. }) => return Err(e.into()),
                    Err(e) => {
                        tracing::warn!("the site's history waits for its database: {e}");
                        None
                    }
                };
                let key = crate::site::load_or_create_key(&site.key_file)?;
                Some(crate::fleet::history::spawn(
                    &site.name,
                    key,
                    fleet.database.clone(),
                    config.history.keep_days,
                    database,
                    &mqtt,
                    shutdown.child_token(),
                ))
            }
            None => None,
        };
        let reader = config
            .fleet
            .as_ref()
            .map(|fleet| std::sync::Arc::new(SiteReader::new(&fleet.database)));
        let (fleet, task) =
            crate::fleet::spawn(&site.name, key, &mqtt, reader, shutdown.child_token());
        let web = crate::web::start_fleet(fleet, &config)
            .await
            .context("cannot start the web server")?;
        tracing::info!(site = %site.name, broker = %broker_address, console = %web.local_addr, "the fleet is running");
        Ok(Fleet {
            web,
            broker,
            shutdown,
            task,
            history,
        })
    }

    /// Stops serving and following the site.
    pub async fn shutdown(self) {
        self.web.shutdown().await;
        self.shutdown.cancel();
        self.task.await.ok();
        if let Some(history) = self.history {
            history.await.ok();
        }
        if let Some(broker) = self.broker {
            tokio::task::spawn_blocking(move || broker.stop())
                .await
                .ok();
        }
    }
}

/// Runs `ddr fleet` until SIGTERM or SIGINT.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let overrides = Overrides {
        data_dir: args.data_dir.clone(),
        mqtt: args.broker.clone().map(|broker| MqttOverride { broker }),
        web: args.listen.map(|listen| WebOverride { listen }),
        ..Overrides::default()
    };
    let config = Config::load(args.config.as_deref(), &overrides)?;
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let mut signals = crate::serve::Signals::new().context("cannot listen for signals")?;
        let fleet = Fleet::start(config).await?;
        if let Some(file) = &fleet.web.first_password {
            tracing::warn!(
                "created the operator \"admin\"; its password is in {} (readable only by you)",
                file.display()
            );
        }
        let signal = signals.next().await;
        tracing::info!("{signal}: shutting down");
        fleet.shutdown().await;
        Ok(ExitCode::SUCCESS)
    })
}

//! The embedded broker (rumqttd, MQTT 3.1.1) on loopback: what a new user gets with no broker
//! configured. Behind the `embedded-broker` feature, so a deployment against mosquitto builds
//! without it.

use super::client::Mqtt;
use super::config::{BrokerAddress, Credentials, MqttConfig, MqttError};
use super::MAX_PACKET_SIZE;
use std::fmt;
use std::net::{SocketAddr, TcpListener};
use std::thread::JoinHandle;
use std::time::Duration;
use tokio::sync::oneshot;

/// The embedded broker, running on threads of its own until [`EmbeddedBroker::stop`] or drop.
///
/// rumqttd's `Broker::start` cannot be stopped, so this runs rumqttd's router and its MQTT 3.1.1
/// server directly, the server on a runtime of its own: stopping drops that runtime, which closes
/// the listener and every client connection, as a broker that goes away would. The router's
/// thread (subscriptions, queues) cannot be stopped; it stays idle, and a broker started again
/// gets a fresh one, forgetting every subscription like a restarted broker.
pub struct EmbeddedBroker {
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

/// Starts the embedded broker on `listen`, accepting only clients that log in with
/// `credentials` (without them, anyone on loopback; off loopback that is refused). Port 0 picks
/// a free port; [`EmbeddedBroker::address`] tells which. Fails if something already listens
/// there (say, a mosquitto already running).
///
/// rumqttd checks the user name and password at CONNECT (in constant time); it has no topic
/// ACLs, so every client that logs in may publish and subscribe to every topic.
pub async fn start_embedded_broker(
    listen: SocketAddr,
    credentials: Option<&Credentials>,
) -> Result<EmbeddedBroker, MqttError> {
    if credentials.is_none() && !listen.ip().is_loopback() {
        return Err(MqttError::Anonymous(listen));
    }
    if !listen.ip().is_loopback() {
        tracing::warn!(%listen, "the embedded MQTT broker listens off loopback, without TLS: its password travels in the clear");
    }
    // rumqttd binds inside its server task and reports a failure only in its log, so bind here
    // first: this learns the port when 0 was asked for and fails early if the port is taken.
    let addr = TcpListener::bind(listen)
        .and_then(|probe| probe.local_addr())
        .map_err(|source| MqttError::Listen {
            addr: listen,
            source,
        })?;

    let connections = rumqttd::ConnectionSettings {
        connection_timeout_ms: 5_000,
        max_payload_size: MAX_PACKET_SIZE,
        max_inflight_count: 100,
        auth: credentials.map(|c| [(c.username.clone(), c.password.clone())].into()),
        external_auth: None,
        dynamic_filters: true,
    };
    let server = rumqttd::ServerSettings {
        name: "ddr-embedded-v4".to_owned(),
        listen: addr,
        tls: None,
        next_connection_delay_ms: 1,
        connections,
    };
    let router = rumqttd::RouterConfig {
        max_connections: 1_000,
        max_outgoing_packet_count: 200,
        max_segment_size: 1 << 20,
        max_segment_count: 10,
        ..Default::default()
    };

    let (stop_tx, stop_rx) = oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("mqtt-broker".to_owned())
        .spawn(move || run_embedded_broker(router, server, stop_rx))
        .map_err(MqttError::Thread)?;
    let mut broker = EmbeddedBroker {
        addr,
        stop: Some(stop_tx),
        thread: Some(thread),
    };
    if let Err(problem) = wait_until_ready(&broker, credentials).await {
        broker.shut_down();
        return Err(MqttError::Listen {
            addr,
            source: std::io::Error::other(problem.to_string()),
        });
    }
    tracing::info!(%addr, "embedded MQTT broker started");
    Ok(broker)
}

/// How long the embedded broker may take to start listening.
const READY_TIMEOUT: Duration = Duration::from_secs(5);

/// Waits until the broker takes a client, so that it is listening when
/// [`start_embedded_broker`] returns (and a second broker on the same port is refused).
/// rumqttd says nothing when it is ready, so this asks it with the gateway's own client
/// ([`Mqtt::answers`]), again after a short wait while it does not answer yet.
async fn wait_until_ready(
    broker: &EmbeddedBroker,
    credentials: Option<&Credentials>,
) -> Result<(), MqttError> {
    let mut mqtt = Mqtt::new(&MqttConfig::default(), broker.address())?;
    if let Some(credentials) = credentials {
        mqtt = mqtt.with_credentials(credentials.clone());
    }
    let deadline = tokio::time::Instant::now() + READY_TIMEOUT;
    let mut backoff = shared::Backoff::new(Duration::from_millis(5), Duration::from_millis(100));
    loop {
        if broker.thread.as_ref().is_none_or(|t| t.is_finished()) {
            return Err(MqttError::NoAnswer(
                "the broker stopped at start (see its log)".into(),
            ));
        }
        match tokio::time::timeout_at(deadline, mqtt.answers()).await {
            Err(_) => {
                return Err(MqttError::NoAnswer(format!(
                    "the broker did not start listening within {READY_TIMEOUT:?}"
                )))
            }
            Ok(Ok(())) => return Ok(()),
            Ok(Err(_)) => tokio::time::sleep(backoff.next_wait(0.5)).await,
        }
    }
}

fn run_embedded_broker(
    router: rumqttd::RouterConfig,
    server: rumqttd::ServerSettings,
    stop: oneshot::Receiver<()>,
) {
    let addr = server.listen;
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(err) => {
            tracing::error!(%err, "the embedded MQTT broker has no runtime");
            return;
        }
    };
    let router_tx = rumqttd::Router::new(0, router).spawn();
    let mut server = rumqttd::Server::new(server, router_tx, rumqttd::protocol::v4::V4);
    runtime.block_on(async move {
        tokio::select! {
            result = server.start(rumqttd::LinkType::Remote) => {
                if let Err(err) = result {
                    tracing::error!(%addr, error = ?err, "the embedded MQTT broker stopped");
                }
            }
            _ = stop => {}
        }
    });
    // Dropping the runtime ends every connection task it still runs.
    drop(runtime);
}

impl EmbeddedBroker {
    /// The socket address the broker listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address clients use to reach it.
    pub fn address(&self) -> BrokerAddress {
        BrokerAddress::tcp(self.addr)
    }

    /// Stops the broker: closes its listener and drops every client. Blocks (briefly) until the
    /// port is free again, so the same address can be started again right after.
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!(addr = %self.addr, "the embedded MQTT broker's thread panicked");
            }
            tracing::info!(addr = %self.addr, "embedded MQTT broker stopped");
        }
    }
}

impl Drop for EmbeddedBroker {
    fn drop(&mut self) {
        self.shut_down();
    }
}

impl fmt::Debug for EmbeddedBroker {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EmbeddedBroker")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

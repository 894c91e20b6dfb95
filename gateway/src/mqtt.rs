//! MQTT: the embedded broker and the clients every device task uses.
//!
//! The sensors and the lamp talk over MQTT, as in the 2018 design. With no broker configured the
//! gateway starts its own ([`start_embedded_broker`], rumqttd, MQTT 3.1.1) on loopback, so a new
//! user needs nothing else installed; a real deployment points [`MqttConfig::broker`] at
//! mosquitto or any MQTT 3.1.1/5 broker, with a user name, a password and TLS if it wants them.
//!
//! Every device task gets its own connection through [`Mqtt::session`]: a task that polls the
//! client's event loop, reconnects with backoff, and subscribes again after every CONNACK, since a
//! restarted broker has forgotten every subscription (sessions are clean). Publishing never waits:
//! a publication made while the broker is away is dropped, because every device message here is
//! periodic or a "latest state", and a stale burst after a reconnect would be worse than a gap.

use bytes::Bytes;
use rumqttc::{
    AsyncClient, ConnectReturnCode, ConnectionError, Event, EventLoop, LastWill, MqttOptions,
    Packet, QoS, TlsConfiguration, Transport,
};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// The largest packet a client accepts or sends. A sensor payload is a few bytes; anything bigger
/// than this is a mistake, and the client drops the connection and reconnects rather than buffer it.
pub(crate) const MAX_PACKET_SIZE: usize = 64 * 1024;

/// How many incoming messages wait for a slow task before newer ones are dropped.
const INCOMING_CAPACITY: usize = 64;

/// How many requests (publications, subscriptions) wait for the event loop.
const REQUEST_CAPACITY: usize = 64;

/// Reconnection backoff. Real time, not the scaled clock: a broker comes back at its own pace.
const BACKOFF_MIN: Duration = Duration::from_millis(50);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// The `[mqtt]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MqttConfig {
    /// An external broker, `mqtt://host:port` or `mqtts://host:port` (TLS). Unset: the gateway
    /// starts its own broker on `embedded_listen`.
    pub broker: Option<String>,
    /// Where the embedded broker listens (MQTT 3.1.1, plain TCP: the password travels in the
    /// clear, so keep it on loopback unless the network is trusted).
    pub embedded_listen: SocketAddr,
    /// The user name to log in to the broker with, if it wants one. For the embedded broker,
    /// the one user it accepts; unset, it is made up and kept in `credentials_file`.
    pub username: Option<String>,
    /// The password that goes with `username`.
    pub password: Option<String>,
    /// A PEM file of the certificate authorities to trust for `mqtts://`; unset: the usual
    /// public roots.
    pub(crate) ca_file: Option<PathBuf>,
    /// The embedded broker's user name and password, generated at first start (mode 0600), for
    /// the gateway's own clients, `ddr sensor` and the user's sensors.
    pub credentials_file: PathBuf,
    /// The start of every MQTT client id the gateway uses (`ddr-sensors-...`), so a shared broker's
    /// logs tell its clients apart.
    pub(crate) client_prefix: String,
}

impl Default for MqttConfig {
    fn default() -> Self {
        MqttConfig {
            broker: None,
            embedded_listen: SocketAddr::from(([127, 0, 0, 1], 1883)),
            username: None,
            password: None,
            ca_file: None,
            credentials_file: PathBuf::from("mqtt-credentials.toml"),
            client_prefix: "ddr".to_owned(),
        }
    }
}

/// A user name and password for the embedded broker.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    pub username: String,
    pub password: String,
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Credentials")
            .field("username", &self.username)
            .finish_non_exhaustive()
    }
}

impl MqttConfig {
    /// The embedded broker's credentials: the configured ones, else those in
    /// `credentials_file`, made up and written there (0600) if it does not exist yet.
    pub(crate) fn embedded_credentials(&self) -> Result<Credentials, MqttError> {
        if let (Some(username), Some(password)) = (&self.username, &self.password) {
            return Ok(Credentials {
                username: username.clone(),
                password: password.clone(),
            });
        }
        if let Some(credentials) = self.stored_credentials()? {
            return Ok(credentials);
        }
        use rand::distributions::{Alphanumeric, DistString};
        let credentials = Credentials {
            username: self.username.clone().unwrap_or_else(|| "ddr".to_owned()),
            password: Alphanumeric.sample_string(&mut rand::rngs::OsRng, 24),
        };
        let err = |e: String| MqttError::Credentials {
            path: self.credentials_file.clone(),
            problem: e,
        };
        let text = toml::to_string(&credentials).map_err(|e| err(e.to_string()))?;
        crate::files::write_atomic(
            &self.credentials_file,
            text.as_bytes(),
            crate::files::Access::Private,
        )
        .map_err(|e| err(e.to_string()))?;
        tracing::warn!(
            file = %self.credentials_file.display(),
            user = %credentials.username,
            "generated the embedded MQTT broker's credentials; give them to your own sensors"
        );
        Ok(credentials)
    }

    /// The credentials in `credentials_file`, if it exists.
    pub(crate) fn stored_credentials(&self) -> Result<Option<Credentials>, MqttError> {
        let err = |e: String| MqttError::Credentials {
            path: self.credentials_file.clone(),
            problem: e,
        };
        match std::fs::read_to_string(&self.credentials_file) {
            Ok(text) => toml::from_str(&text)
                .map(Some)
                .map_err(|e| err(e.to_string())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(err(e.to_string())),
        }
    }
}

/// What can go wrong setting up MQTT.
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    #[error("`{0}` is not a broker address: expected mqtt://host:port or mqtts://host:port")]
    BadAddress(String),
    #[error("the embedded broker's credentials {path}: {problem}")]
    Credentials { path: PathBuf, problem: String },
    #[error("the embedded broker would listen on {0}, off loopback, without credentials")]
    Anonymous(SocketAddr),
    #[error("the embedded broker cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the embedded broker's thread did not start: {0}")]
    Thread(std::io::Error),
    #[error("cannot read the CA file {path}: {source}")]
    CaFile {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the CA file {0} holds no usable certificate")]
    NoCertificate(PathBuf),
    #[error("TLS setup failed: {0}")]
    Tls(#[from] rustls::Error),
    #[error("the broker did not answer a connection: {0}")]
    NoAnswer(String),
}

/// Where clients reach a broker.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrokerAddress {
    pub(crate) host: String,
    pub(crate) port: u16,
    /// `mqtts://`: TLS over TCP.
    pub(crate) tls: bool,
}

impl BrokerAddress {
    /// Plain MQTT at a socket address, as the embedded broker offers.
    pub fn tcp(addr: SocketAddr) -> Self {
        BrokerAddress {
            host: addr.ip().to_string(),
            port: addr.port(),
            tls: false,
        }
    }

    /// Parses `mqtt://host:port` or `mqtts://host:port`; the port defaults to 1883 or 8883.
    pub fn parse(url: &str) -> Result<Self, MqttError> {
        let bad = || MqttError::BadAddress(url.to_owned());
        let (tls, rest) = if let Some(rest) = url.strip_prefix("mqtt://") {
            (false, rest)
        } else if let Some(rest) = url.strip_prefix("mqtts://") {
            (true, rest)
        } else {
            return Err(bad());
        };
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.is_empty() || rest.contains('/') || rest.contains('@') {
            return Err(bad());
        }
        let default_port = if tls { 8883 } else { 1883 };
        // An IPv6 literal is bracketed: [::1]:1883.
        let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
            let (host, after) = v6.split_once(']').ok_or_else(bad)?;
            match after {
                "" => (host, default_port),
                _ => {
                    let port = after.strip_prefix(':').ok_or_else(bad)?;
                    (host, port.parse().map_err(|_| bad())?)
                }
            }
        } else {
            match rest.rsplit_once(':') {
                Some((host, port)) => (host, port.parse().map_err(|_| bad())?),
                None => (rest, default_port),
            }
        };
        if host.is_empty() || port == 0 {
            return Err(bad());
        }
        Ok(BrokerAddress {
            host: host.to_owned(),
            port,
            tls,
        })
    }
}

impl fmt::Display for BrokerAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = if self.tls { "mqtts" } else { "mqtt" };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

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
pub fn start_embedded_broker(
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
    if let Err(source) = wait_until_ready(&broker, credentials) {
        broker.shut_down();
        return Err(MqttError::Listen { addr, source });
    }
    tracing::info!(%addr, "embedded MQTT broker started");
    Ok(broker)
}

/// The readiness probe's CONNECT: MQTT 3.1.1, clean session, keep-alive 10 s, client id
/// "ddr-ready", logging in with `credentials` if the broker wants them.
fn ready_connect(credentials: Option<&Credentials>) -> Vec<u8> {
    fn string(out: &mut Vec<u8>, s: &[u8]) {
        let len = u16::try_from(s.len()).unwrap_or(u16::MAX);
        out.extend_from_slice(&len.to_be_bytes());
        out.extend_from_slice(&s[..usize::from(len)]);
    }
    let mut flags = 0x02;
    if credentials.is_some() {
        flags |= 0x80 | 0x40;
    }
    let mut body = Vec::new();
    string(&mut body, b"MQTT");
    body.extend_from_slice(&[4, flags, 0, 10]);
    string(&mut body, b"ddr-ready");
    if let Some(c) = credentials {
        string(&mut body, c.username.as_bytes());
        string(&mut body, c.password.as_bytes());
    }
    let mut packet = vec![0x10];
    // The remaining length, seven bits at a time.
    let mut len = body.len();
    loop {
        let byte = (len % 128) as u8;
        len /= 128;
        packet.push(if len > 0 { byte | 0x80 } else { byte });
        if len == 0 {
            break;
        }
    }
    packet.extend_from_slice(&body);
    packet
}

/// How long the embedded broker may take to start listening.
const READY_TIMEOUT: Duration = Duration::from_secs(5);

/// Waits until the broker answers an MQTT CONNECT, so that it is listening when
/// [`start_embedded_broker`] returns (and a second broker on the same port is refused). rumqttd
/// says nothing when it is ready, so this asks it, every few milliseconds, with a real MQTT
/// handshake: a bare TCP probe would show up in its log as a failed connection.
fn wait_until_ready(
    broker: &EmbeddedBroker,
    credentials: Option<&Credentials>,
) -> std::io::Result<()> {
    use std::io::{Error, ErrorKind, Read, Write};

    let connect = ready_connect(credentials);
    const CONNACK: [u8; 4] = [0x20, 2, 0, 0];
    const PINGREQ: &[u8] = &[0xc0, 0];
    const DISCONNECT: &[u8] = &[0xe0, 0];

    let started = std::time::Instant::now();
    loop {
        if broker.thread.as_ref().is_none_or(|t| t.is_finished()) {
            return Err(Error::other("the broker stopped at start (see its log)"));
        }
        if started.elapsed() > READY_TIMEOUT {
            return Err(Error::new(
                ErrorKind::TimedOut,
                "the broker did not start listening",
            ));
        }
        if let Ok(mut stream) = std::net::TcpStream::connect_timeout(&broker.addr, READY_TIMEOUT) {
            stream.set_read_timeout(Some(READY_TIMEOUT))?;
            stream.write_all(&connect)?;
            let mut answer = [0u8; 4];
            stream.read_exact(&mut answer)?;
            if answer != CONNACK {
                return Err(Error::other(format!("unexpected answer {answer:?}")));
            }
            // A ping round trip before leaving: the router has then registered the connection,
            // and the goodbye does not race it (which rumqttd would log as an error).
            stream.write_all(PINGREQ)?;
            let mut pong = [0u8; 2];
            stream.read_exact(&mut pong)?;
            let _ = stream.write_all(DISCONNECT);
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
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

/// Starts what `config` asks for: the embedded broker when no broker is configured, and the
/// [`Mqtt`] connector for the chosen broker. Keep the broker alive as long as the gateway runs.
pub(crate) fn start(config: &MqttConfig) -> Result<(Mqtt, Option<EmbeddedBroker>), MqttError> {
    match &config.broker {
        Some(url) => Ok((Mqtt::new(config, BrokerAddress::parse(url)?)?, None)),
        None => {
            let credentials = config.embedded_credentials()?;
            let broker = start_embedded_broker(config.embedded_listen, Some(&credentials))?;
            let mqtt = Mqtt::new(config, broker.address())?.with_credentials(credentials);
            Ok((mqtt, Some(broker)))
        }
    }
}

/// Makes clients for one broker. Cheap to clone; the TLS setup is done once, in [`Mqtt::new`].
#[derive(Clone)]
pub struct Mqtt {
    broker: BrokerAddress,
    client_prefix: String,
    credentials: Option<(String, String)>,
    tls: Option<Arc<rustls::ClientConfig>>,
}

impl fmt::Debug for Mqtt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Mqtt")
            .field("broker", &self.broker)
            .field("client_prefix", &self.client_prefix)
            .field("tls", &self.tls.is_some())
            .finish_non_exhaustive()
    }
}

/// Tells client ids of one process apart (several tasks, several test systems).
static CLIENT_SERIAL: AtomicU32 = AtomicU32::new(0);

impl Mqtt {
    /// A connector for `broker` with the credentials and TLS settings of `config` (its `broker`
    /// field is not read: `broker` is where to go).
    pub fn new(config: &MqttConfig, broker: BrokerAddress) -> Result<Self, MqttError> {
        let tls = if broker.tls {
            Some(Arc::new(tls_config(config.ca_file.as_ref())?))
        } else {
            None
        };
        let credentials = config
            .username
            .as_ref()
            .map(|user| (user.clone(), config.password.clone().unwrap_or_default()));
        Ok(Mqtt {
            broker,
            client_prefix: config.client_prefix.clone(),
            credentials,
            tls,
        })
    }

    /// The same connector, logging in as `credentials`.
    pub(crate) fn with_credentials(mut self, credentials: Credentials) -> Self {
        self.credentials = Some((credentials.username, credentials.password));
        self
    }

    /// The client options for one connection, named `{prefix}-{suffix}-{pid}-{serial}`: unique, so
    /// two gateways (or two tasks) never kick each other off a shared broker.
    pub(crate) fn options(&self, client_id_suffix: &str) -> MqttOptions {
        let mut options = self.anonymous_options(client_id_suffix);
        if let Some((user, password)) = &self.credentials {
            options.set_credentials(user.clone(), password.clone());
        }
        options
    }

    /// [`Mqtt::options`] without the login.
    fn anonymous_options(&self, client_id_suffix: &str) -> MqttOptions {
        let serial = CLIENT_SERIAL.fetch_add(1, Ordering::Relaxed);
        let id = format!(
            "{}-{}-{}-{}",
            self.client_prefix,
            client_id_suffix,
            std::process::id(),
            serial
        );
        let mut options = MqttOptions::new(id, self.broker.host.clone(), self.broker.port);
        options
            .set_keep_alive(Duration::from_secs(5))
            .set_clean_session(true)
            .set_max_packet_size(MAX_PACKET_SIZE, MAX_PACKET_SIZE)
            .set_request_channel_capacity(REQUEST_CAPACITY);
        if let Some(tls) = &self.tls {
            options.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(
                tls.clone(),
            )));
        }
        options
    }

    /// A connection kept up by a task of its own: it reconnects with backoff, subscribes to
    /// `topics` after every CONNACK, and hands on every message it receives. It ends when
    /// `shutdown` is cancelled or when the [`MqttSession::messages`] receiver is dropped.
    pub fn session(
        &self,
        client_id_suffix: &str,
        topics: Vec<String>,
        shutdown: CancellationToken,
    ) -> MqttSession {
        self.session_with_will(client_id_suffix, topics, None, shutdown)
    }

    /// [`Mqtt::session`] with a last will, which the broker publishes when the connection
    /// ends without a goodbye.
    pub(crate) fn session_with_will(
        &self,
        client_id_suffix: &str,
        topics: Vec<String>,
        will: Option<LastWill>,
        shutdown: CancellationToken,
    ) -> MqttSession {
        let mut options = self.options(client_id_suffix);
        if let Some(will) = will {
            options.set_last_will(will);
        }
        let (client, eventloop) = AsyncClient::new(options, REQUEST_CAPACITY);
        let (messages_tx, messages_rx) = mpsc::channel(INCOMING_CAPACITY);
        let (connected_tx, connected_rx) = watch::channel(false);
        let (subscribed_tx, subscribed_rx) = watch::channel(false);
        let (acknowledged_tx, acknowledged_rx) = watch::channel(0);
        let name = client_id_suffix.to_owned();
        let broker = self.broker.clone();
        tokio::spawn(run_session(Session {
            name,
            broker,
            client: client.clone(),
            eventloop,
            topics,
            messages: messages_tx,
            connected: connected_tx,
            subscribed: subscribed_tx,
            acknowledged: acknowledged_tx,
            shutdown,
        }));
        MqttSession {
            publisher: Publisher {
                client,
                connected: connected_rx.clone(),
            },
            messages: messages_rx,
            connected: connected_rx,
            subscribed: subscribed_rx,
            acknowledged: acknowledged_rx,
        }
    }
}

impl Mqtt {
    /// Whether the broker turns away a client that does not log in: connects once without
    /// credentials and reads the answer. Whoever can publish without a login on a broker that
    /// takes anonymous clients could otherwise give the gateway commands.
    pub(crate) async fn refuses_anonymous(&self) -> Result<bool, MqttError> {
        let (client, mut eventloop) =
            AsyncClient::new(self.anonymous_options("probe"), REQUEST_CAPACITY);
        let answer = tokio::time::timeout(Duration::from_secs(5), eventloop.poll()).await;
        let refused = match answer {
            Err(_) => return Err(MqttError::NoAnswer("no CONNACK within 5 s".into())),
            Ok(Ok(Event::Incoming(Packet::ConnAck(ack)))) => ack.code != ConnectReturnCode::Success,
            Ok(Ok(other)) => return Err(MqttError::NoAnswer(format!("{other:?}"))),
            Ok(Err(ConnectionError::ConnectionRefused(_))) => true,
            // Some brokers (the embedded one among them) hang up on a client they will not
            // take instead of answering: the connection was made, the login was not.
            Ok(Err(ConnectionError::MqttState(rumqttc::StateError::ConnectionAborted))) => true,
            Ok(Err(ConnectionError::MqttState(rumqttc::StateError::Io(e))))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::UnexpectedEof
                ) =>
            {
                true
            }
            Ok(Err(e)) => return Err(MqttError::NoAnswer(e.to_string())),
        };
        if !refused {
            let _ = client.try_disconnect();
            let _ = tokio::time::timeout(Duration::from_millis(200), eventloop.poll()).await;
        }
        Ok(refused)
    }
}

/// The TLS client settings: the CAs of `ca_file`, or the public web roots.
fn tls_config(ca_file: Option<&PathBuf>) -> Result<rustls::ClientConfig, MqttError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::CertificateDer;

    let mut roots = rustls::RootCertStore::empty();
    match ca_file {
        Some(path) => {
            let pem = std::fs::read(path).map_err(|source| MqttError::CaFile {
                path: path.clone(),
                source,
            })?;
            let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&pem)
                .filter_map(Result::ok)
                .collect();
            let (added, _ignored) = roots.add_parsable_certificates(certs);
            if added == 0 {
                return Err(MqttError::NoCertificate(path.clone()));
            }
        }
        None => roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned()),
    }
    // ring, not aws-lc-rs: it builds without cmake, and the Hue client uses it too. rustls marks
    // it deprecated for lacking post-quantum key exchange, which MQTT brokers do not offer yet.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    Ok(rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_root_certificates(roots)
        .with_no_client_auth())
}

/// A message received on a subscribed topic.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Message {
    pub topic: String,
    pub payload: Bytes,
}

/// One connection kept up by its own task; see [`Mqtt::session`].
#[derive(Debug)]
pub struct MqttSession {
    pub publisher: Publisher,
    /// Every message received on the session's topics, in order.
    pub messages: mpsc::Receiver<Message>,
    /// Whether the connection is up (set at CONNACK, cleared at the first error).
    pub connected: watch::Receiver<bool>,
    /// Whether the broker has acknowledged the subscriptions of this connection (at CONNACK for
    /// a session without topics): from then on, nothing published on them is missed.
    pub subscribed: watch::Receiver<bool>,
    /// How many QoS 1 publications the broker has acknowledged on this session.
    pub(crate) acknowledged: watch::Receiver<u64>,
}

impl MqttSession {
    /// Waits, for at most `patience`, until the broker has acknowledged `count` QoS 1
    /// publications on this session; whether it has.
    pub(crate) async fn acknowledged_by(&mut self, count: u64, patience: Duration) -> bool {
        let reached = self.acknowledged.wait_for(|n| *n >= count);
        matches!(tokio::time::timeout(patience, reached).await, Ok(Ok(_)))
    }

    /// The next message, or `None` once `shutdown` is cancelled or the session has ended: the
    /// loop every subscriber task runs.
    pub(crate) async fn next_message(&mut self, shutdown: &CancellationToken) -> Option<Message> {
        tokio::select! {
            _ = shutdown.cancelled() => None,
            message = self.messages.recv() => message,
        }
    }
}

/// Publishes on a session's connection without ever waiting.
#[derive(Clone, Debug)]
pub struct Publisher {
    client: AsyncClient,
    connected: watch::Receiver<bool>,
}

impl Publisher {
    /// Publishes at QoS 0, not retained. Returns false when the message was dropped: the broker
    /// is away or the connection is backed up. Device messages are periodic or "latest state", so
    /// the next one makes up for it.
    pub fn publish(&self, topic: &str, payload: impl Into<Vec<u8>>) -> bool {
        self.send(topic, payload.into(), QoS::AtMostOnce, false)
    }

    /// Publishes at QoS 1, retained if `retain`: for a state that a consumer connecting later
    /// must find, or a value the sender waits to see acknowledged
    /// ([`MqttSession::acknowledged`]). Dropped, like [`Publisher::publish`], while the broker
    /// is away: the caller publishes again once [`MqttSession::connected`] says it is back.
    pub fn publish_reliably(&self, topic: &str, payload: impl Into<Vec<u8>>, retain: bool) -> bool {
        self.send(topic, payload.into(), QoS::AtLeastOnce, retain)
    }

    fn send(&self, topic: &str, payload: Vec<u8>, qos: QoS, retain: bool) -> bool {
        if !*self.connected.borrow() {
            tracing::debug!(topic, "not connected to the broker; message dropped");
            return false;
        }
        match self.client.try_publish(topic, qos, retain, payload) {
            Ok(()) => true,
            Err(err) => {
                tracing::debug!(topic, %err, "message dropped");
                false
            }
        }
    }

    /// Whether the connection is up now.
    pub(crate) fn is_connected(&self) -> bool {
        *self.connected.borrow()
    }
}

struct Session {
    name: String,
    broker: BrokerAddress,
    client: AsyncClient,
    eventloop: EventLoop,
    topics: Vec<String>,
    messages: mpsc::Sender<Message>,
    connected: watch::Sender<bool>,
    subscribed: watch::Sender<bool>,
    acknowledged: watch::Sender<u64>,
    shutdown: CancellationToken,
}

async fn run_session(mut s: Session) {
    let mut backoff = shared::Backoff::new(BACKOFF_MIN, BACKOFF_MAX);
    // Warn once per outage, not at every attempt.
    let mut outage_reported = false;
    loop {
        let event = tokio::select! {
            _ = s.shutdown.cancelled() => break,
            _ = s.messages.closed() => break,
            event = s.eventloop.poll() => event,
        };
        match event {
            Ok(Event::Incoming(Packet::ConnAck(_))) => {
                backoff.reset();
                if outage_reported {
                    tracing::info!(session = %s.name, broker = %s.broker, "reconnected to the MQTT broker");
                    metrics::counter!(crate::metrics::MQTT_RECONNECTS, "session" => s.name.clone())
                        .increment(1);
                } else {
                    tracing::debug!(session = %s.name, broker = %s.broker, "connected to the MQTT broker");
                }
                outage_reported = false;
                s.connected.send_replace(true);
                if s.topics.is_empty() {
                    s.subscribed.send_replace(true);
                }
                // Sessions are clean: subscribe again every time. Through a task, because the
                // request goes through the event loop this task must keep polling.
                if !s.topics.is_empty() {
                    let client = s.client.clone();
                    let filters: Vec<_> = s
                        .topics
                        .iter()
                        .map(|topic| rumqttc::SubscribeFilter::new(topic.clone(), QoS::AtMostOnce))
                        .collect();
                    let name = s.name.clone();
                    tokio::spawn(async move {
                        if let Err(err) = client.subscribe_many(filters).await {
                            tracing::warn!(session = %name, %err, "cannot subscribe");
                        }
                    });
                }
            }
            Ok(Event::Incoming(Packet::Publish(publish))) => {
                let message = Message {
                    topic: publish.topic,
                    payload: publish.payload,
                };
                if let Err(mpsc::error::TrySendError::Full(message)) = s.messages.try_send(message)
                {
                    tracing::warn!(session = %s.name, topic = %message.topic, "too many messages waiting; one dropped");
                }
            }
            Ok(Event::Incoming(Packet::PubAck(_))) => {
                s.acknowledged.send_modify(|count| *count += 1);
            }
            Ok(Event::Incoming(Packet::SubAck(ack))) => {
                let refused = ack
                    .return_codes
                    .iter()
                    .any(|code| matches!(code, rumqttc::SubscribeReasonCode::Failure));
                if refused {
                    tracing::warn!(session = %s.name, topics = ?s.topics, "the broker refused a subscription");
                } else {
                    s.subscribed.send_replace(true);
                }
            }
            Ok(_) => {}
            Err(err) => {
                s.connected.send_replace(false);
                s.subscribed.send_replace(false);
                if outage_reported {
                    tracing::debug!(session = %s.name, broker = %s.broker, %err, "MQTT broker still unreachable");
                } else {
                    tracing::warn!(session = %s.name, broker = %s.broker, %err, "MQTT connection lost or refused; retrying");
                    outage_reported = true;
                }
                tokio::select! {
                    _ = s.shutdown.cancelled() => break,
                    _ = tokio::time::sleep(backoff.next_wait(rand::random())) => {}
                }
            }
        }
    }
    s.connected.send_replace(false);
    s.subscribed.send_replace(false);
    // Say goodbye when still connected; a broker that is away needs no DISCONNECT.
    if s.client.try_disconnect().is_ok() {
        let _ = tokio::time::timeout(Duration::from_millis(200), async {
            while let Ok(event) = s.eventloop.poll().await {
                if matches!(event, Event::Outgoing(rumqttc::Outgoing::Disconnect)) {
                    break;
                }
            }
        })
        .await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_addresses_parse() {
        assert_eq!(
            BrokerAddress::parse("mqtt://127.0.0.1:1884").unwrap(),
            BrokerAddress {
                host: "127.0.0.1".into(),
                port: 1884,
                tls: false
            }
        );
        let tls = BrokerAddress::parse("mqtts://broker.example").unwrap();
        assert_eq!(
            (tls.host.as_str(), tls.port, tls.tls),
            ("broker.example", 8883, true)
        );
        let v6 = BrokerAddress::parse("mqtt://[::1]:1999").unwrap();
        assert_eq!((v6.host.as_str(), v6.port), ("::1", 1999));
        assert_eq!(v6.to_string(), "mqtt://[::1]:1999");
        assert_eq!(BrokerAddress::parse("mqtt://h").unwrap().port, 1883);
        for bad in [
            "",
            "tcp://h:1",
            "mqtt://",
            "mqtt://h:x",
            "mqtt://h:0",
            "mqtt://u@h",
            "h:1883",
            "mqtt://h:1/a",
        ] {
            assert!(BrokerAddress::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_default_config_starts_the_embedded_broker_on_loopback() {
        let config = MqttConfig::default();
        assert_eq!(config.broker, None);
        assert_eq!(
            config.embedded_listen,
            SocketAddr::from(([127, 0, 0, 1], 1883))
        );
        assert_eq!(config.client_prefix, "ddr");
        let parsed: MqttConfig = toml::from_str("broker = \"mqtt://h:1\"").unwrap();
        assert_eq!(parsed.broker.as_deref(), Some("mqtt://h:1"));
        assert!(toml::from_str::<MqttConfig>("brokr = \"x\"").is_err());
    }

    #[test]
    fn tls_uses_the_public_roots_or_the_ca_file() {
        assert!(tls_config(None).is_ok());
        let missing = PathBuf::from("/nonexistent/ca.pem");
        assert!(matches!(
            tls_config(Some(&missing)),
            Err(MqttError::CaFile { .. })
        ));
        let dir = std::env::temp_dir().join(format!("ddr-ca-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let empty = dir.join("empty.pem");
        std::fs::write(&empty, "not a certificate").unwrap();
        assert!(matches!(
            tls_config(Some(&empty)),
            Err(MqttError::NoCertificate(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn client_ids_are_unique() {
        let mqtt = Mqtt::new(
            &MqttConfig::default(),
            BrokerAddress::parse("mqtt://h:1").unwrap(),
        )
        .unwrap();
        let a = mqtt.options("sensors").client_id();
        let b = mqtt.options("sensors").client_id();
        assert!(a.starts_with("ddr-sensors-"), "{a}");
        assert_ne!(a, b);
    }
}

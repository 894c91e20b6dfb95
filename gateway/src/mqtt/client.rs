//! The clients: a connector per broker, and sessions that each keep one connection up for a
//! device task, with its subscriptions, its publisher and its news.

use super::config::{BrokerAddress, Credentials, MqttConfig, MqttError};
use super::MAX_PACKET_SIZE;
use bytes::Bytes;
use rumqttc::{
    AsyncClient, ConnectReturnCode, ConnectionError, Event, EventLoop, LastWill, MqttOptions,
    Packet, QoS, TlsConfiguration, Transport,
};
use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

/// How many incoming messages wait for a slow task before newer ones are dropped.
const INCOMING_CAPACITY: usize = 64;

/// How many requests (publications, subscriptions) wait for the event loop.
const REQUEST_CAPACITY: usize = 64;

/// Reconnection backoff. Real time, not the scaled clock: a broker comes back at its own pace.
const BACKOFF_MIN: Duration = Duration::from_millis(50);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// Makes clients for one broker, or one cluster of broker nodes tried in turn. Cheap to clone;
/// the TLS setup is done once, in [`Mqtt::new`].
#[derive(Clone)]
pub struct Mqtt {
    /// Never empty: the first node, then the failover nodes.
    brokers: Arc<[BrokerAddress]>,
    client_prefix: String,
    credentials: Option<(String, String)>,
    tls: Option<Arc<rustls::ClientConfig>>,
}

impl fmt::Debug for Mqtt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Mqtt")
            .field("brokers", &self.brokers)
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
        Self::with_failover(config, broker, Vec::new())
    }

    /// A connector for the nodes of one broker cluster: every connection starts on `first` and
    /// moves to the next node when the one it is on goes away.
    pub fn with_failover(
        config: &MqttConfig,
        first: BrokerAddress,
        failover: Vec<BrokerAddress>,
    ) -> Result<Self, MqttError> {
        let mut nodes = vec![first];
        nodes.extend(failover);
        let tls = if nodes.iter().any(|node| node.tls) {
            Some(Arc::new(tls_config(config.ca_file.as_ref())?))
        } else {
            None
        };
        let credentials = config
            .username
            .as_ref()
            .map(|user| (user.clone(), config.password.clone().unwrap_or_default()));
        Ok(Mqtt {
            brokers: nodes.into(),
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

    /// A client id `{prefix}-{suffix}-{pid}-{serial}`: unique, so two gateways (or two tasks)
    /// never kick each other off a shared broker.
    pub(crate) fn client_id(&self, client_id_suffix: &str) -> String {
        let serial = CLIENT_SERIAL.fetch_add(1, Ordering::Relaxed);
        format!(
            "{}-{}-{}-{}",
            self.client_prefix,
            client_id_suffix,
            std::process::id(),
            serial
        )
    }

    /// The options of client `id` on node `node` (round the list), with the login.
    fn options_at(&self, id: &str, node: usize) -> MqttOptions {
        let mut options = self.anonymous_options_at(id, node);
        if let Some((user, password)) = &self.credentials {
            options.set_credentials(user.clone(), password.clone());
        }
        options
    }

    /// [`Mqtt::options_at`] without the login.
    fn anonymous_options_at(&self, id: &str, node: usize) -> MqttOptions {
        let broker = &self.brokers[node % self.brokers.len()];
        let mut options = MqttOptions::new(id, broker.host.clone(), broker.port);
        options
            .set_keep_alive(Duration::from_secs(5))
            .set_clean_session(true)
            .set_max_packet_size(MAX_PACKET_SIZE, MAX_PACKET_SIZE)
            .set_request_channel_capacity(REQUEST_CAPACITY);
        if let (true, Some(tls)) = (broker.tls, &self.tls) {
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
        let id = self.client_id(client_id_suffix);
        let mut options = self.options_at(&id, 0);
        if let Some(will) = will.clone() {
            options.set_last_will(will);
        }
        let (client, eventloop) = AsyncClient::new(options, REQUEST_CAPACITY);
        let (messages_tx, messages_rx) = mpsc::channel(INCOMING_CAPACITY);
        let (connected_tx, connected_rx) = watch::channel(false);
        let (subscribed_tx, subscribed_rx) = watch::channel(false);
        let (acknowledged_tx, acknowledged_rx) = watch::channel(0);
        let name = client_id_suffix.to_owned();
        tokio::spawn(run_session(Session {
            name,
            mqtt: self.clone(),
            id,
            will,
            node: 0,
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
    /// With failover nodes, the first that answers says.
    pub(crate) async fn refuses_anonymous(&self) -> Result<bool, MqttError> {
        let id = self.client_id("probe");
        let mut last = None;
        for node in 0..self.brokers.len() {
            match self.node_refuses_anonymous(&id, node).await {
                Ok(refused) => return Ok(refused),
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or_else(|| MqttError::NoAnswer("no broker".into())))
    }

    async fn node_refuses_anonymous(&self, id: &str, node: usize) -> Result<bool, MqttError> {
        let (client, mut eventloop) =
            AsyncClient::new(self.anonymous_options_at(id, node), REQUEST_CAPACITY);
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

#[cfg(feature = "embedded-broker")]
impl Mqtt {
    /// Connects once, subscribes once and says goodbye: `Ok` when the broker took all three.
    /// The subscription's acknowledgement shows the broker holds the connection, so the goodbye
    /// does not race its registration (which rumqttd would log as an error). The embedded
    /// broker's readiness probe.
    pub(crate) async fn answers(&self) -> Result<(), MqttError> {
        let (client, mut eventloop) = AsyncClient::new(
            self.options_at(&self.client_id("ready"), 0),
            REQUEST_CAPACITY,
        );
        let no_answer = |what: String| MqttError::NoAnswer(what);
        let mut subscribed = false;
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(ack))) => {
                    if ack.code != ConnectReturnCode::Success {
                        return Err(no_answer(format!("{:?}", ack.code)));
                    }
                    client
                        .try_subscribe("ddr/ready", QoS::AtMostOnce)
                        .map_err(|e| no_answer(e.to_string()))?;
                }
                Ok(Event::Incoming(Packet::SubAck(_))) => {
                    subscribed = true;
                    client
                        .try_disconnect()
                        .map_err(|e| no_answer(e.to_string()))?;
                }
                Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) if subscribed => return Ok(()),
                Ok(_) => {}
                Err(e) => return Err(no_answer(e.to_string())),
            }
        }
    }
}

/// The TLS client settings: the CAs of `ca_file`, or the public web roots.
pub(crate) fn tls_config(ca_file: Option<&PathBuf>) -> Result<rustls::ClientConfig, MqttError> {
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
    pub async fn acknowledged_by(&mut self, count: u64, patience: Duration) -> bool {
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
    /// The connector: where the next node is, when the one in use goes away.
    mqtt: Mqtt,
    id: String,
    will: Option<LastWill>,
    /// The node in use, as an index into the connector's list.
    node: usize,
    client: AsyncClient,
    eventloop: EventLoop,
    topics: Vec<String>,
    messages: mpsc::Sender<Message>,
    connected: watch::Sender<bool>,
    subscribed: watch::Sender<bool>,
    acknowledged: watch::Sender<u64>,
    shutdown: CancellationToken,
}

impl Session {
    fn broker(&self) -> &BrokerAddress {
        &self.mqtt.brokers[self.node % self.mqtt.brokers.len()]
    }

    /// Points the next connection attempt at the next node; whether every node has been tried
    /// since `first`, the node of the last good connection.
    fn next_node(&mut self, first: usize) -> bool {
        let nodes = self.mqtt.brokers.len();
        if nodes == 1 {
            return true;
        }
        self.node = (self.node + 1) % nodes;
        let mut options = self.mqtt.options_at(&self.id, self.node);
        if let Some(will) = self.will.clone() {
            options.set_last_will(will);
        }
        self.eventloop.mqtt_options = options;
        self.node == first
    }
}

async fn run_session(mut s: Session) {
    let mut backoff = shared::Backoff::new(BACKOFF_MIN, BACKOFF_MAX);
    // Warn once per outage, not at every attempt.
    let mut outage_reported = false;
    // The node the round of attempts began on: only once every node has failed does the
    // session wait before the next round.
    let mut round_from = s.node;
    loop {
        let event = tokio::select! {
            _ = s.shutdown.cancelled() => break,
            _ = s.messages.closed() => break,
            event = s.eventloop.poll() => event,
        };
        match event {
            Ok(Event::Incoming(Packet::ConnAck(_))) => {
                backoff.reset();
                round_from = s.node;
                if outage_reported {
                    tracing::info!(session = %s.name, broker = %s.broker(), "reconnected to the MQTT broker");
                    metrics::counter!(crate::metrics::MQTT_RECONNECTS, "session" => s.name.clone())
                        .increment(1);
                } else {
                    tracing::debug!(session = %s.name, broker = %s.broker(), "connected to the MQTT broker");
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
                    tracing::debug!(session = %s.name, broker = %s.broker(), %err, "MQTT broker still unreachable");
                } else {
                    tracing::warn!(session = %s.name, broker = %s.broker(), %err, "MQTT connection lost or refused; retrying");
                    outage_reported = true;
                }
                if !s.next_node(round_from) {
                    continue; // another node of the cluster, at once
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

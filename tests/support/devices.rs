//! Shared by the device tests: a real broker on a free loopback port, a test MQTT client, a
//! scaled clock, a recording Hue bridge, and a mosquitto of the test's own.
#![allow(dead_code)]

use gateway::clock::Clock;
use gateway::mqtt::{
    start_embedded_broker, BrokerAddress, EmbeddedBroker, Mqtt, MqttConfig, MqttSession,
};
use gateway::sensors::{Reading, SensorReading};
use std::future::Future;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Every device test runs time this much faster than real time.
pub const SCALE: f64 = 50.0;

/// A failure guard: nothing here should take this long in real time.
pub const GUARD: Duration = Duration::from_secs(20);

pub fn init_logs() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_test_writer()
        .try_init();
}

pub fn clock() -> Clock {
    Clock::scaled(SCALE).unwrap()
}

/// The embedded broker on a free loopback port.
pub fn broker() -> EmbeddedBroker {
    init_logs();
    start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0))).unwrap()
}

/// Stops a broker without blocking the runtime's worker.
pub async fn stop_broker(broker: EmbeddedBroker) {
    tokio::task::spawn_blocking(move || broker.stop())
        .await
        .unwrap();
}

pub fn mqtt(address: BrokerAddress) -> Mqtt {
    Mqtt::new(&MqttConfig::default(), address).unwrap()
}

/// Fails the test with `what` if `future` takes longer than the guard.
pub async fn within<T>(what: &str, future: impl Future<Output = T>) -> T {
    match tokio::time::timeout(GUARD, future).await {
        Ok(value) => value,
        Err(_) => panic!("timed out: {what}"),
    }
}

/// A client of the test's own, subscribed to `topics`.
pub struct TestClient {
    pub session: MqttSession,
    _shutdown: tokio_util::sync::DropGuard,
}

impl TestClient {
    pub fn new(mqtt: &Mqtt, topics: &[&str]) -> Self {
        let shutdown = CancellationToken::new();
        let session = mqtt.session(
            "test",
            topics.iter().map(|t| t.to_string()).collect(),
            shutdown.clone(),
        );
        TestClient {
            session,
            _shutdown: shutdown.drop_guard(),
        }
    }

    pub async fn connected(&mut self) {
        let mut connected = self.session.connected.clone();
        within("the test client connects", connected.wait_for(|up| *up))
            .await
            .unwrap();
    }

    /// Publishes once the client is connected.
    pub async fn publish(&mut self, topic: &str, payload: &str) {
        self.connected().await;
        assert!(
            self.session.publisher.publish(topic, payload),
            "publish {payload} on {topic}"
        );
    }

    /// The next message on the client's topics.
    pub async fn next_message(&mut self) -> gateway::mqtt::Message {
        within("a message arrives", self.session.messages.recv())
            .await
            .unwrap()
    }
}

/// Publishes `payload` until a reading that `wanted` accepts arrives, and returns that reading.
///
/// A QoS 0 message sent before the sensors' subscription is active (just after start, or after a
/// broker restart) is lost by design, and nothing outside the session tells when it is active;
/// so the test repeats its publication. Readings that do not match are skipped.
pub async fn publish_until(
    client: &mut TestClient,
    topic: &str,
    payload: &str,
    readings: &mut mpsc::Receiver<SensorReading>,
    wanted: impl Fn(&Reading) -> bool,
) -> SensorReading {
    within(&format!("a reading after publishing {payload}"), async {
        loop {
            client.publish(topic, payload).await;
            let deadline = tokio::time::sleep(Duration::from_millis(100));
            tokio::pin!(deadline);
            loop {
                tokio::select! {
                    _ = &mut deadline => break,
                    reading = readings.recv() => {
                        let reading = reading.expect("the sensors task ended");
                        if wanted(&reading.reading) {
                            return reading;
                        }
                    }
                }
            }
        }
    })
    .await
}

/// The next reading that `wanted` accepts.
pub async fn next_reading(
    readings: &mut mpsc::Receiver<SensorReading>,
    wanted: impl Fn(&Reading) -> bool,
) -> SensorReading {
    within("a reading arrives", async {
        loop {
            let reading = readings.recv().await.expect("the sensors task ended");
            if wanted(&reading.reading) {
                return reading;
            }
        }
    })
    .await
}

pub fn is_temperature(reading: &Reading) -> bool {
    matches!(reading, Reading::Temperature(_))
}

pub fn is_time(reading: &Reading) -> bool {
    matches!(reading, Reading::TimeOfDay(_))
}

/// A free loopback port (bound and released; fine for tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// What the fake Hue bridge answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BridgeAnswer {
    /// 200 with a v1 success list.
    Success,
    /// 200 with a v1 error list, as a bridge does for an unknown user.
    V1Error,
    /// 503.
    Unavailable,
}

/// One request the fake bridge received.
#[derive(Clone, Debug)]
pub struct HueRequest {
    pub method: String,
    pub path: String,
    /// Header names in lower case.
    pub headers: Vec<(String, String)>,
    pub body: serde_json::Value,
    pub at: Instant,
}

impl HueRequest {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The `on` a v1 (`{"on":true}`) or v2 (`{"on":{"on":true}}`) body asks for.
    pub fn on(&self) -> bool {
        match &self.body["on"] {
            serde_json::Value::Bool(on) => *on,
            other => other["on"].as_bool().expect("an on field"),
        }
    }
}

/// A small HTTP/1.1 server that records every request and answers as told.
pub struct FakeBridge {
    pub addr: SocketAddr,
    pub requests: mpsc::UnboundedReceiver<HueRequest>,
}

impl FakeBridge {
    pub async fn start(answer: BridgeAnswer) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                let tx = tx.clone();
                tokio::spawn(serve(stream, answer, tx));
            }
        });
        FakeBridge { addr, requests: rx }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub async fn next_request(&mut self) -> HueRequest {
        within("the bridge gets a request", self.requests.recv())
            .await
            .unwrap()
    }
}

/// Serves the requests of one connection (reqwest keeps connections alive).
async fn serve(
    stream: tokio::net::TcpStream,
    answer: BridgeAnswer,
    tx: mpsc::UnboundedSender<HueRequest>,
) {
    let mut stream = tokio::io::BufReader::new(stream);
    loop {
        let mut request_line = String::new();
        if stream.read_line(&mut request_line).await.unwrap_or(0) == 0 {
            return;
        }
        let mut parts = request_line.split_whitespace();
        let method = parts.next().unwrap_or_default().to_owned();
        let path = parts.next().unwrap_or_default().to_owned();
        let mut headers = Vec::new();
        loop {
            let mut line = String::new();
            if stream.read_line(&mut line).await.unwrap_or(0) == 0 {
                return;
            }
            let line = line.trim_end();
            if line.is_empty() {
                break;
            }
            if let Some((name, value)) = line.split_once(':') {
                headers.push((name.trim().to_ascii_lowercase(), value.trim().to_owned()));
            }
        }
        let length: usize = headers
            .iter()
            .find(|(n, _)| n == "content-length")
            .and_then(|(_, v)| v.parse().ok())
            .unwrap_or(0);
        let mut body = vec![0; length];
        if stream.read_exact(&mut body).await.is_err() {
            return;
        }
        let body = serde_json::from_slice(&body).unwrap_or(serde_json::Value::Null);
        let _ = tx.send(HueRequest {
            method,
            path,
            headers,
            body,
            at: Instant::now(),
        });
        let (status, reply) = match answer {
            BridgeAnswer::Success => ("200 OK", r#"[{"success":{"/lights/1/state/on":true}}]"#),
            BridgeAnswer::V1Error => (
                "200 OK",
                r#"[{"error":{"type":1,"address":"/lights/1/state","description":"unauthorized user"}}]"#,
            ),
            BridgeAnswer::Unavailable => (
                "503 Service Unavailable",
                r#"{"errors":[{"description":"busy"}]}"#,
            ),
        };
        let response = format!(
            "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{reply}",
            reply.len()
        );
        if stream
            .get_mut()
            .write_all(response.as_bytes())
            .await
            .is_err()
        {
            return;
        }
    }
}

#[allow(unused_imports)] // not every test binary starts a mosquitto
pub use super::mosquitto::{mosquitto_binary, Mosquitto};

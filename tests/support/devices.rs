//! What the device tests use: a real broker on a free loopback port, a test MQTT client, a
//! scaled clock (and, from the module above, the fake Hue bridge and mosquitto).
#![allow(dead_code)]

use gateway::testing::clock::Clock;
use gateway::testing::mqtt::{
    start_embedded_broker, BrokerAddress, EmbeddedBroker, Mqtt, MqttConfig, MqttSession,
};
use gateway::testing::supervisor::{Reading, SensorReading};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Every device test runs time this much faster than real time.
pub const SCALE: f64 = 50.0;

pub fn clock() -> Clock {
    Clock::scaled(SCALE).unwrap()
}

/// The embedded broker on a free loopback port.
pub async fn broker() -> EmbeddedBroker {
    show_logs();
    start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap()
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
    pub async fn next_message(&mut self) -> gateway::testing::mqtt::Message {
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

#[allow(unused_imports)] // not every test binary starts a mosquitto
pub use super::mosquitto::{mosquitto_or_skip, Mosquitto};
#[allow(unused_imports)] // each test binary uses some
pub use super::{free_port, show_logs, within, BridgeAnswer, FakeBridge, HueRequest};

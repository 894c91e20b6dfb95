//! The sensors: a thermometer and a clock, read over MQTT (the 2018 `sensorEvent`).
//!
//! [`spawn_sensors`] subscribes to both topics and turns every payload that parses into a
//! [`SensorReading`] stamped with the simulated time it arrived; the application logic judges
//! staleness from that stamp. [`spawn_virtual_sensors`] runs a virtual thermometer and a virtual
//! clock that publish on the same topics, so the system works with nothing else installed.
//!
//! # Payloads
//!
//! - Temperature, in °C: a plain number (`21.5`), or a JSON object holding the configured field
//!   (`{"temperature": 21.5}`, as Zigbee2MQTT publishes), whose value is a number or a string
//!   holding one. Values outside -50..=100 °C are refused: no room gets there, so such a value is
//!   a broken sensor or a typo, and cleaning on it would be wrong either way.
//! - Time of day: `HH:MM`, `HH:MM:SS`, or seconds since midnight (`34200`, as the 2018 clock
//!   sent), plain or in the configured JSON field.
//!
//! A payload that does not parse is logged and ignored; the last good reading stands until it
//! goes stale.

//!
//! # Layout
//! - [`config`]: the `[sensors]` table (a leaf: the configuration imports it).
//! - [`payload`]: the payloads, parsed and made, as pure functions.
//! - [`virtual_sensors`]: the virtual thermometer and clock.
//! - this file: the task that reads both sensors over MQTT.

pub(crate) mod config;
pub(crate) mod payload;
pub(crate) mod virtual_sensors;

pub use config::SensorsConfig;
pub(crate) use config::SensorsConfigError;
pub(crate) use payload::{
    excerpt, parse_temperature, parse_time_of_day, temperature_payload, time_of_day_payload,
    PayloadError,
};
pub use virtual_sensors::spawn_virtual_sensors;

use crate::clock::Clock;
use crate::mqtt::{Message, Mqtt};
use crate::supervisor::{Reading, SensorReading};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Which sensor a topic belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Sensor {
    Thermometer,
    Clock,
}

impl Sensor {
    fn topic(self, config: &SensorsConfig) -> &str {
        match self {
            Sensor::Thermometer => &config.temperature_topic,
            Sensor::Clock => &config.clock_topic,
        }
    }

    fn parse(self, payload: &[u8], config: &SensorsConfig) -> Result<Reading, PayloadError> {
        match self {
            Sensor::Thermometer => parse_temperature(payload, config.temperature_field.as_deref())
                .map(Reading::Temperature),
            Sensor::Clock => {
                parse_time_of_day(payload, config.clock_field.as_deref()).map(Reading::TimeOfDay)
            }
        }
    }

    /// The sensor whose topic (a filter: wildcards allowed) matches `topic`.
    fn of_topic(topic: &str, config: &SensorsConfig) -> Option<Sensor> {
        [Sensor::Thermometer, Sensor::Clock]
            .into_iter()
            .find(|sensor| rumqttc::matches(topic, sensor.topic(config)))
    }
}

/// Logs a payload that did not parse; `warn`, since it means a sensor or a user got it wrong.
fn log_rejected(message: &Message, err: &PayloadError) {
    let text = String::from_utf8_lossy(&message.payload[..message.payload.len().min(64)]);
    tracing::warn!(
        topic = %message.topic,
        payload = %excerpt(&text),
        %err,
        "sensor payload ignored"
    );
}

/// Subscribes to the thermometer's and the clock's topics and reports every reading that parses.
/// The task ends when `shutdown` is cancelled or the receiver is dropped.
pub fn spawn_sensors(
    mqtt: &Mqtt,
    config: SensorsConfig,
    clock: Clock,
    shutdown: CancellationToken,
) -> mpsc::Receiver<SensorReading> {
    let (readings_tx, readings_rx) = mpsc::channel(64);
    let topics = vec![config.temperature_topic.clone(), config.clock_topic.clone()];
    let mut session = mqtt.session("sensors", topics, shutdown.clone());
    tokio::spawn(async move {
        while let Some(message) = session.next_message(&shutdown).await {
            let Some(sensor) = Sensor::of_topic(&message.topic, &config) else {
                continue;
            };
            match sensor.parse(&message.payload, &config) {
                Ok(reading) => {
                    tracing::debug!(topic = %message.topic, ?reading, "sensor reading");
                    let reading = SensorReading {
                        reading,
                        at: clock.now(),
                    };
                    if readings_tx.send(reading).await.is_err() {
                        break;
                    }
                }
                Err(err) => log_rejected(&message, &err),
            }
        }
    });
    readings_rx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_match_filters() {
        let config = SensorsConfig {
            temperature_topic: "zigbee2mqtt/+/temp".into(),
            ..SensorsConfig::default()
        };
        assert_eq!(
            Sensor::of_topic("zigbee2mqtt/kitchen/temp", &config),
            Some(Sensor::Thermometer)
        );
        assert_eq!(
            Sensor::of_topic("ddr/sensors/clock", &config),
            Some(Sensor::Clock)
        );
        assert_eq!(Sensor::of_topic("other", &config), None);
    }
}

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

use crate::clock::Clock;
use crate::mqtt::{Message, Mqtt, Publisher};
use crate::supervisor::{Reading, SensorReading};
use serde::{Deserialize, Serialize};
use shared::TimeOfDay;
use std::collections::VecDeque;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// The coldest temperature accepted, in °C.
pub(crate) const MIN_TEMPERATURE: f64 = -50.0;
/// The hottest temperature accepted, in °C.
pub(crate) const MAX_TEMPERATURE: f64 = 100.0;
/// Payloads longer than this are refused unread: a sensor value is a few bytes.
pub(crate) const MAX_PAYLOAD_LEN: usize = 1024;
/// Seconds in a day; a time of day is below this.
pub(crate) use shared::time::SECONDS_PER_DAY;

/// The `[sensors]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsConfig {
    /// The topic the thermometer publishes on.
    pub temperature_topic: String,
    /// The JSON field holding the temperature (`{"temperature": 21.5}`); a plain number is always
    /// accepted too. Unset: plain numbers only.
    pub temperature_field: Option<String>,
    /// The topic the clock publishes on.
    pub clock_topic: String,
    /// The JSON field holding the time of day (`{"time": "09:30:00"}`); a plain `HH:MM[:SS]` or
    /// seconds since midnight is always accepted too. Unset: plain values only.
    pub clock_field: Option<String>,
    /// Run the virtual thermometer, which publishes `initial_temperature` on the temperature topic
    /// until someone publishes another value there. Turn off when a real thermometer publishes.
    pub virtual_thermometer: bool,
    /// Run the virtual clock, which publishes a time of day advancing with the (scaled) clock from
    /// `initial_time`, or from any time someone publishes there. Turn off for a real clock.
    pub virtual_clock: bool,
    /// The virtual thermometer's first value, in °C.
    pub initial_temperature: f64,
    /// The virtual clock's first time of day, `HH:MM[:SS]`; inside the default working window so
    /// a new user can start cleaning at once.
    pub initial_time: TimeOfDay,
    /// How often the virtual sensors publish, in milliseconds of simulated time.
    pub publish_period_ms: u64,
}

impl Default for SensorsConfig {
    fn default() -> Self {
        SensorsConfig {
            temperature_topic: "ddr/sensors/thermometer".to_owned(),
            temperature_field: Some("temperature".to_owned()),
            clock_topic: "ddr/sensors/clock".to_owned(),
            clock_field: Some("time".to_owned()),
            virtual_thermometer: true,
            virtual_clock: true,
            initial_temperature: 21.0,
            initial_time: TimeOfDay::hm(9, 30),
            publish_period_ms: 1000,
        }
    }
}

/// A value in the `[sensors]` table that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorsConfigError {
    #[error("sensors.initial_temperature: {0}")]
    InitialTemperature(PayloadError),
    #[error("sensors.publish_period_ms must be above 0")]
    ZeroPeriod,
    #[error("sensors.{0} must not be empty")]
    EmptyTopic(&'static str),
}

impl SensorsConfig {
    /// Checks the values the virtual sensors start from, so a typo fails at start-up.
    pub(crate) fn validate(&self) -> Result<(), SensorsConfigError> {
        check_temperature(self.initial_temperature)
            .map_err(SensorsConfigError::InitialTemperature)?;
        if self.publish_period_ms == 0 {
            return Err(SensorsConfigError::ZeroPeriod);
        }
        if self.temperature_topic.is_empty() {
            return Err(SensorsConfigError::EmptyTopic("temperature_topic"));
        }
        if self.clock_topic.is_empty() {
            return Err(SensorsConfigError::EmptyTopic("clock_topic"));
        }
        Ok(())
    }
}

/// Why a payload is not a reading.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PayloadError {
    #[error("payload of {0} bytes is too long (at most {MAX_PAYLOAD_LEN})")]
    TooLong(usize),
    #[error("payload is not UTF-8 text")]
    NotText,
    #[error("payload is empty")]
    Empty,
    #[error("`{0}` is not a number")]
    NotANumber(String),
    #[error("{0} is not a finite number")]
    NotFinite(f64),
    #[error("{0} °C is outside {MIN_TEMPERATURE}..={MAX_TEMPERATURE} °C")]
    TemperatureOutOfRange(f64),
    #[error("`{0}` is not a time of day (HH:MM, HH:MM:SS or seconds since midnight)")]
    NotATime(String),
    #[error("the JSON object has no field `{0}`")]
    MissingField(String),
    #[error("a JSON object, but no field is configured to read it from")]
    NoFieldConfigured,
    #[error("not valid JSON: {0}")]
    BadJson(String),
}

/// A short, printable piece of a payload, for error messages and logs.
fn excerpt(text: &str) -> String {
    const LEN: usize = 40;
    let mut out: String = text.chars().take(LEN).collect();
    if text.chars().count() > LEN {
        out.push('…');
    }
    out.escape_debug().to_string()
}

/// The payload as trimmed text, within the size limit.
fn payload_text(payload: &[u8]) -> Result<&str, PayloadError> {
    if payload.len() > MAX_PAYLOAD_LEN {
        return Err(PayloadError::TooLong(payload.len()));
    }
    let text = std::str::from_utf8(payload)
        .map_err(|_| PayloadError::NotText)?
        .trim();
    if text.is_empty() {
        return Err(PayloadError::Empty);
    }
    Ok(text)
}

/// The value a payload carries: the configured field of a JSON object, or the payload itself.
/// A JSON string (`"10:00"`) is unquoted.
fn payload_value(text: &str, field: Option<&str>) -> Result<serde_json::Value, PayloadError> {
    if text.starts_with('{') {
        let serde_json::Value::Object(mut object) =
            serde_json::from_str(text).map_err(|err| PayloadError::BadJson(err.to_string()))?
        else {
            return Err(PayloadError::BadJson(excerpt(text)));
        };
        let field = field.ok_or(PayloadError::NoFieldConfigured)?;
        object
            .remove(field)
            .ok_or_else(|| PayloadError::MissingField(field.to_owned()))
    } else if text.starts_with('"') {
        serde_json::from_str(text).map_err(|err| PayloadError::BadJson(err.to_string()))
    } else {
        Ok(serde_json::Value::String(text.to_owned()))
    }
}

fn check_temperature(celsius: f64) -> Result<f64, PayloadError> {
    if !celsius.is_finite() {
        return Err(PayloadError::NotFinite(celsius));
    }
    if !(MIN_TEMPERATURE..=MAX_TEMPERATURE).contains(&celsius) {
        return Err(PayloadError::TemperatureOutOfRange(celsius));
    }
    Ok(celsius)
}

/// A decimal number as people and sensors write it. Rust's `f64` parser also takes `NaN`, `inf`
/// and `infinity`; those are not readings.
fn parse_number(text: &str) -> Result<f64, PayloadError> {
    let text = text.trim();
    let plain = !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_digit() || matches!(c, '-' | '+' | '.' | 'e' | 'E'));
    if !plain {
        return Err(PayloadError::NotANumber(excerpt(text)));
    }
    text.parse::<f64>()
        .map_err(|_| PayloadError::NotANumber(excerpt(text)))
}

/// Parses a thermometer payload; `field` is the JSON field to read, if configured.
pub(crate) fn parse_temperature(payload: &[u8], field: Option<&str>) -> Result<f64, PayloadError> {
    let text = payload_text(payload)?;
    let celsius = match payload_value(text, field)? {
        serde_json::Value::Number(number) => number
            .as_f64()
            .ok_or_else(|| PayloadError::NotANumber(number.to_string()))?,
        serde_json::Value::String(text) => parse_number(&text)?,
        other => return Err(PayloadError::NotANumber(excerpt(&other.to_string()))),
    };
    check_temperature(celsius)
}

/// Parses `HH:MM`, `HH:MM:SS` (as [`TimeOfDay`] does) or whole seconds since midnight.
fn parse_time_text(text: &str) -> Result<u32, PayloadError> {
    let bad = || PayloadError::NotATime(excerpt(text));
    if !text.contains(':') {
        return seconds_of_day(parse_number(text).map_err(|_| bad())?).ok_or_else(bad);
    }
    TimeOfDay::parse(text)
        .map(TimeOfDay::seconds)
        .map_err(|_| bad())
}

/// Seconds since midnight from a number: non-negative, below a day; a fraction is dropped.
fn seconds_of_day(seconds: f64) -> Option<u32> {
    if seconds.is_finite() && (0.0..f64::from(SECONDS_PER_DAY)).contains(&seconds) {
        // In range, so the cast is exact after flooring.
        Some(seconds.floor() as u32)
    } else {
        None
    }
}

/// Parses a clock payload; `field` is the JSON field to read, if configured.
pub(crate) fn parse_time_of_day(payload: &[u8], field: Option<&str>) -> Result<u32, PayloadError> {
    let text = payload_text(payload)?;
    match payload_value(text, field)? {
        serde_json::Value::Number(number) => number
            .as_f64()
            .and_then(seconds_of_day)
            .ok_or_else(|| PayloadError::NotATime(number.to_string())),
        serde_json::Value::String(text) => parse_time_text(text.trim()),
        other => Err(PayloadError::NotATime(excerpt(&other.to_string()))),
    }
}

/// `HH:MM:SS` for a time of day in seconds since midnight (past a day, the day is dropped).
pub(crate) fn format_time_of_day(seconds: u32) -> String {
    TimeOfDay::from_seconds(seconds % SECONDS_PER_DAY)
        .unwrap_or_default()
        .to_string()
}

/// The payload a thermometer publishes: `{"<field>": 21.5}`, or a plain number with no field.
pub(crate) fn temperature_payload(celsius: f64, field: Option<&str>) -> String {
    let number = serde_json::Value::from(celsius);
    match field {
        Some(field) => serde_json::json!({ field: number }).to_string(),
        None => number.to_string(),
    }
}

/// The payload a clock publishes: `{"<field>": "09:30:00"}`, or plain `09:30:00` with no field.
pub(crate) fn time_of_day_payload(seconds: u32, field: Option<&str>) -> String {
    let text = format_time_of_day(seconds);
    match field {
        Some(field) => serde_json::json!({ field: text }).to_string(),
        None => text,
    }
}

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

/// The field a virtual sensor's JSON publications carry to tell their echo, when they come
/// back on its own subscription, from a value someone else set: `{"temperature": 21.0,
/// "source": "ddr-virtual-…"}`, an id of its own. Readers take only the configured field.
pub(crate) const SOURCE_FIELD: &str = "source";

/// Who published a payload, as a virtual sensor tells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Origin {
    /// A JSON object with this sensor's own [`SOURCE_FIELD`].
    Ours,
    /// Any other JSON object: someone else.
    Outside,
    /// A plain value, which carries no mark: only [`OwnEchoes`] can tell.
    Unmarked,
}

fn origin(payload: &[u8], marker: &str) -> Origin {
    let Ok(serde_json::Value::Object(object)) = serde_json::from_slice(payload) else {
        return Origin::Unmarked;
    };
    match object.get(SOURCE_FIELD).and_then(serde_json::Value::as_str) {
        Some(source) if source == marker => Origin::Ours,
        _ => Origin::Outside,
    }
}

/// A JSON object payload with [`SOURCE_FIELD`] set to `marker`; `None` for a plain value.
fn marked(payload: &str, marker: &str) -> Option<String> {
    let Ok(serde_json::Value::Object(mut object)) = serde_json::from_str(payload) else {
        return None;
    };
    object.insert(SOURCE_FIELD.to_owned(), marker.into());
    Some(serde_json::Value::Object(object).to_string())
}

/// A virtual sensor's own plain publications (no JSON field configured, so no
/// [`SOURCE_FIELD`]) still on their way back to it, oldest first, to tell their echo on its
/// subscription from a value someone else sets.
///
/// A reading is a fact with its own time, not a change: an outside value is taken even when it
/// equals one the sensor published before (a thermometer back at an earlier reading, or
/// repeating it, as most do every minute). So only the echo is skipped, and only once: a broker
/// hands one client's publications back in the order they were sent, so an incoming value that
/// equals the oldest one in flight is that echo, and anything else is someone else's. Whatever
/// the broker lost never comes back: the list is cleared on every (re)connection, entries older
/// than [`OwnEchoes::PATIENCE`] are forgotten, and it never holds more than [`OwnEchoes::KEEP`].
/// An outside value equal to the oldest one in flight is taken for the echo, and the real echo
/// that follows for a value set: harmless, unless another outside value came between them
/// within the echo's few milliseconds. Only plain payloads run that risk; JSON ones are told
/// apart by their mark.
#[derive(Debug)]
struct OwnEchoes<T> {
    in_flight: VecDeque<(T, std::time::Instant)>,
}

impl<T> Default for OwnEchoes<T> {
    fn default() -> Self {
        OwnEchoes {
            in_flight: VecDeque::new(),
        }
    }
}

impl<T: PartialEq> OwnEchoes<T> {
    /// At one publication a period, far more than are ever in flight at once.
    const KEEP: usize = 8;
    /// An echo takes milliseconds; one not back after this was lost. Real time: it is the
    /// network's delay, not the scaled clock's.
    const PATIENCE: Duration = Duration::from_secs(3);

    /// Notes a publication made at `now`.
    fn sent(&mut self, value: T, now: std::time::Instant) {
        if self.in_flight.len() == Self::KEEP {
            self.in_flight.pop_front();
        }
        self.in_flight.push_back((value, now));
    }

    /// Whether `value`, received at `now`, is the echo of the oldest publication in flight (which
    /// is then no longer in flight).
    fn is_echo(&mut self, value: &T, now: std::time::Instant) -> bool {
        while self
            .in_flight
            .front()
            .is_some_and(|(_, at)| now.saturating_duration_since(*at) > Self::PATIENCE)
        {
            self.in_flight.pop_front();
        }
        if self.in_flight.front().is_some_and(|(v, _)| v == value) {
            self.in_flight.pop_front();
            true
        } else {
            false
        }
    }

    /// Forgets everything in flight: the connection it went out on is gone.
    fn clear(&mut self) {
        self.in_flight.clear();
    }
}

/// Starts the virtual thermometer and the virtual clock that `config` asks for. Each publishes on
/// its topic every `publish_period_ms` of simulated time and adopts a value anyone else publishes
/// there (`mosquitto_pub -t ddr/sensors/thermometer -m 30`, or `ddr sensor temperature 30`).
pub fn spawn_virtual_sensors(
    mqtt: &Mqtt,
    config: SensorsConfig,
    clock: Clock,
    shutdown: CancellationToken,
) -> Result<(), SensorsConfigError> {
    config.validate()?;
    if config.virtual_thermometer {
        let session = mqtt.session(
            "virtual-thermometer",
            vec![config.temperature_topic.clone()],
            shutdown.clone(),
        );
        let state = VirtualThermometer {
            celsius: config.initial_temperature,
        };
        tokio::spawn(run_virtual(
            state,
            session,
            config.clone(),
            clock,
            shutdown.clone(),
        ));
    }
    if config.virtual_clock {
        let session = mqtt.session(
            "virtual-clock",
            vec![config.clock_topic.clone()],
            shutdown.clone(),
        );
        let state = VirtualClock {
            set_to: config.initial_time.seconds(),
            set_at: clock.now(),
        };
        tokio::spawn(run_virtual(state, session, config, clock, shutdown));
    }
    Ok(())
}

/// What a virtual sensor publishes and how it takes a value set from outside.
trait VirtualSensor: Send + 'static {
    type Value: PartialEq + Copy + std::fmt::Debug + Send;
    const SENSOR: Sensor;
    fn current(&self, now: Duration) -> Self::Value;
    fn payload(value: Self::Value, config: &SensorsConfig) -> String;
    fn from_reading(reading: Reading) -> Option<Self::Value>;
    fn set(&mut self, value: Self::Value, now: Duration);
}

struct VirtualThermometer {
    celsius: f64,
}

impl VirtualSensor for VirtualThermometer {
    type Value = f64;
    const SENSOR: Sensor = Sensor::Thermometer;
    fn current(&self, _now: Duration) -> f64 {
        self.celsius
    }
    fn payload(value: f64, config: &SensorsConfig) -> String {
        temperature_payload(value, config.temperature_field.as_deref())
    }
    fn from_reading(reading: Reading) -> Option<f64> {
        match reading {
            Reading::Temperature(celsius) => Some(celsius),
            Reading::TimeOfDay(_) => None,
        }
    }
    fn set(&mut self, value: f64, _now: Duration) {
        tracing::info!(celsius = value, "virtual thermometer set");
        self.celsius = value;
    }
}

/// A time of day that advances with the scaled clock from the last time it was set.
struct VirtualClock {
    set_to: u32,
    set_at: Duration,
}

impl VirtualSensor for VirtualClock {
    type Value = u32;
    const SENSOR: Sensor = Sensor::Clock;
    fn current(&self, now: Duration) -> u32 {
        let elapsed = now.saturating_sub(self.set_at).as_secs() % u64::from(SECONDS_PER_DAY);
        // Both terms are below a day, so the sum fits and the result is below a day.
        ((u64::from(self.set_to) + elapsed) % u64::from(SECONDS_PER_DAY)) as u32
    }
    fn payload(value: u32, config: &SensorsConfig) -> String {
        time_of_day_payload(value, config.clock_field.as_deref())
    }
    fn from_reading(reading: Reading) -> Option<u32> {
        match reading {
            Reading::TimeOfDay(seconds) => Some(seconds),
            Reading::Temperature(_) => None,
        }
    }
    fn set(&mut self, value: u32, now: Duration) {
        tracing::info!(time = %format_time_of_day(value), "virtual clock set");
        self.set_to = value;
        self.set_at = now;
    }
}

async fn run_virtual<S: VirtualSensor>(
    mut sensor: S,
    mut session: crate::mqtt::MqttSession,
    config: SensorsConfig,
    clock: Clock,
    shutdown: CancellationToken,
) {
    let period = Duration::from_millis(config.publish_period_ms);
    let topic = S::SENSOR.topic(&config).to_owned();
    let marker = format!("ddr-virtual-{:016x}", rand::random::<u64>());
    let mut echoes = OwnEchoes::<S::Value>::default();
    let mut next = clock.now();
    // Publish only once subscribed: whoever sees a publication may answer with a value of their
    // own at once, and that one must not be missed.
    let mut subscribed = session.subscribed.clone();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = clock.sleep_until(next) => {
                if *subscribed.borrow() {
                    publish_current(&sensor, &session.publisher, &topic, &config, &clock, &marker, &mut echoes);
                }
                next += period;
                // After a long stall (a suspended laptop), start the schedule again from now
                // rather than publish a burst.
                let now = clock.now();
                if next < now {
                    next = now + period;
                }
            }
            // Publish as soon as the connection is (again) up, not a period later.
            changed = subscribed.changed() => {
                if changed.is_err() {
                    break;
                }
                // A new connection: what was in flight on the old one is not coming back.
                echoes.clear();
                if *subscribed.borrow_and_update() {
                    publish_current(&sensor, &session.publisher, &topic, &config, &clock, &marker, &mut echoes);
                }
            }
            message = session.messages.recv() => {
                let Some(message) = message else { break };
                match S::SENSOR.parse(&message.payload, &config) {
                    Ok(reading) => {
                        if let Some(value) = S::from_reading(reading) {
                            let echo = match origin(&message.payload, &marker) {
                                Origin::Ours => true,
                                Origin::Outside => false,
                                Origin::Unmarked => echoes.is_echo(&value, std::time::Instant::now()),
                            };
                            if !echo {
                                sensor.set(value, clock.now());
                            }
                        }
                    }
                    // spawn_sensors logs the bad payload; once is enough.
                    Err(err) => tracing::debug!(topic = %message.topic, %err, "virtual sensor ignores a payload"),
                }
            }
        }
    }
}

fn publish_current<S: VirtualSensor>(
    sensor: &S,
    publisher: &Publisher,
    topic: &str,
    config: &SensorsConfig,
    clock: &Clock,
    marker: &str,
    echoes: &mut OwnEchoes<S::Value>,
) {
    let value = sensor.current(clock.now());
    let payload = S::payload(value, config);
    let payload = match marked(&payload, marker) {
        Some(marked) => marked,
        None => payload,
    };
    let plain = !payload.starts_with('{');
    if publisher.publish(topic, payload) && plain {
        echoes.sent(value, std::time::Instant::now());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Option<&str> = Some("temperature");

    #[test]
    fn temperatures_parse_as_plain_numbers_or_json() {
        assert_eq!(parse_temperature(b"21.5", T), Ok(21.5));
        assert_eq!(parse_temperature(b" -3 \n", None), Ok(-3.0));
        assert_eq!(parse_temperature(b"1e1", None), Ok(10.0));
        assert_eq!(
            parse_temperature(br#"{"temperature": 22.25}"#, T),
            Ok(22.25)
        );
        assert_eq!(
            parse_temperature(br#"{"battery":90,"temperature":"23.5","humidity":40}"#, T),
            Ok(23.5)
        );
        assert_eq!(parse_temperature(br#""24""#, None), Ok(24.0));
        assert_eq!(parse_temperature(b"100", None), Ok(100.0));
        assert_eq!(parse_temperature(b"-50", None), Ok(-50.0));
    }

    #[test]
    fn bad_temperatures_are_refused() {
        assert_eq!(
            parse_temperature(br#"{"humidity": 40}"#, T),
            Err(PayloadError::MissingField("temperature".into()))
        );
        assert_eq!(
            parse_temperature(br#"{"temperature": 20}"#, None),
            Err(PayloadError::NoFieldConfigured)
        );
        assert!(matches!(
            parse_temperature(b"warm", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"NaN", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"inf", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"-infinity", T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"1e400", T),
            Err(PayloadError::NotFinite(_))
        ));
        assert!(matches!(
            parse_temperature(br#"{"temperature": 1e400}"#, T),
            Err(PayloadError::BadJson(_)) | Err(PayloadError::NotFinite(_))
        ));
        assert_eq!(
            parse_temperature(b"100.5", T),
            Err(PayloadError::TemperatureOutOfRange(100.5))
        );
        assert_eq!(
            parse_temperature(b"-273", T),
            Err(PayloadError::TemperatureOutOfRange(-273.0))
        );
        assert_eq!(parse_temperature(b"", T), Err(PayloadError::Empty));
        assert_eq!(parse_temperature(b"   ", T), Err(PayloadError::Empty));
        assert_eq!(
            parse_temperature(&[0xff, 0xfe], T),
            Err(PayloadError::NotText)
        );
        assert!(matches!(
            parse_temperature(b"{not json", T),
            Err(PayloadError::BadJson(_))
        ));
        assert!(matches!(
            parse_temperature(br#"{"temperature": true}"#, T),
            Err(PayloadError::NotANumber(_))
        ));
        assert!(matches!(
            parse_temperature(b"21,5", T),
            Err(PayloadError::NotANumber(_))
        ));
        let huge = vec![b'1'; MAX_PAYLOAD_LEN + 1];
        assert_eq!(
            parse_temperature(&huge, T),
            Err(PayloadError::TooLong(MAX_PAYLOAD_LEN + 1))
        );
        let huge_json = format!(r#"{{"temperature": 20, "pad": "{}"}}"#, "x".repeat(5000));
        assert!(matches!(
            parse_temperature(huge_json.as_bytes(), T),
            Err(PayloadError::TooLong(_))
        ));
    }

    const F: Option<&str> = Some("time");

    #[test]
    fn times_parse_in_every_accepted_form() {
        assert_eq!(parse_time_of_day(b"09:30", F), Ok(9 * 3600 + 30 * 60));
        assert_eq!(parse_time_of_day(b"9:05:07", F), Ok(9 * 3600 + 5 * 60 + 7));
        assert_eq!(parse_time_of_day(b"23:59:59", None), Ok(86_399));
        assert_eq!(parse_time_of_day(b"00:00", None), Ok(0));
        assert_eq!(parse_time_of_day(b"34200", F), Ok(34_200));
        assert_eq!(parse_time_of_day(b"34200.9", F), Ok(34_200));
        assert_eq!(parse_time_of_day(br#"{"time":"10:59:30"}"#, F), Ok(39_570));
        assert_eq!(parse_time_of_day(br#"{"time":36000}"#, F), Ok(36_000));
        assert_eq!(parse_time_of_day(br#""11:00""#, None), Ok(39_600));
    }

    #[test]
    fn bad_times_are_refused() {
        for bad in [
            &b"24:00"[..],
            b"12:60",
            b"12:00:60",
            b"1:2:3:4",
            b"12:",
            b":30",
            b"-1",
            b"86400",
            b"NaN",
            b"noon",
            b"12:3x",
            b"123:00",
            b"+1:00",
        ] {
            let result = parse_time_of_day(bad, F);
            assert!(
                matches!(result, Err(PayloadError::NotATime(_))),
                "{}: {result:?}",
                String::from_utf8_lossy(bad)
            );
        }
        assert_eq!(
            parse_time_of_day(br#"{"clock":"10:00"}"#, F),
            Err(PayloadError::MissingField("time".into()))
        );
        assert!(matches!(
            parse_time_of_day(br#"{"time":90000}"#, F),
            Err(PayloadError::NotATime(_))
        ));
        assert!(matches!(
            parse_time_of_day(br#"{"time":[1]}"#, F),
            Err(PayloadError::NotATime(_))
        ));
        assert_eq!(
            parse_time_of_day(&vec![b'1'; 4096], F),
            Err(PayloadError::TooLong(4096))
        );
    }

    #[test]
    fn published_payloads_parse_back() {
        for celsius in [21.0, -12.75, 99.9] {
            for field in [T, None] {
                let payload = temperature_payload(celsius, field);
                assert_eq!(parse_temperature(payload.as_bytes(), field), Ok(celsius));
            }
        }
        assert_eq!(temperature_payload(21.0, T), r#"{"temperature":21.0}"#);
        assert_eq!(time_of_day_payload(34_200, F), r#"{"time":"09:30:00"}"#);
        assert_eq!(time_of_day_payload(39_570, None), "10:59:30");
        for seconds in [0, 1, 34_200, 86_399] {
            for field in [F, None] {
                let payload = time_of_day_payload(seconds, field);
                assert_eq!(parse_time_of_day(payload.as_bytes(), field), Ok(seconds));
            }
        }
    }

    #[test]
    fn the_default_config_is_valid_and_starts_inside_the_working_window() {
        let config = SensorsConfig::default();
        assert_eq!(config.validate(), Ok(()));
        let start = config.initial_time;
        assert!(start.in_window(TimeOfDay::hm(9, 0), TimeOfDay::hm(11, 0)));
        assert!(config.initial_temperature <= 25.0);
        let bad = SensorsConfig {
            initial_temperature: f64::NAN,
            ..SensorsConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(SensorsConfigError::InitialTemperature(_))
        ));
        let bad = SensorsConfig {
            publish_period_ms: 0,
            ..SensorsConfig::default()
        };
        assert_eq!(bad.validate(), Err(SensorsConfigError::ZeroPeriod));
        assert!(toml::from_str::<SensorsConfig>("temperature_topik = \"x\"").is_err());
    }

    #[test]
    fn the_virtual_clock_advances_and_wraps_at_midnight() {
        let mut clock = VirtualClock {
            set_to: 86_390,
            set_at: Duration::from_secs(100),
        };
        assert_eq!(clock.current(Duration::from_secs(100)), 86_390);
        assert_eq!(clock.current(Duration::from_millis(109_999)), 86_399);
        assert_eq!(clock.current(Duration::from_secs(110)), 0);
        clock.set(3600, Duration::from_secs(200));
        assert_eq!(clock.current(Duration::from_secs(260)), 3660);
        // Before the time it was set (cannot happen, but must not panic).
        assert_eq!(clock.current(Duration::from_secs(0)), 3600);
    }

    #[test]
    fn r_temp_ok_only_the_echo_of_an_own_publication_is_skipped() {
        let t0 = std::time::Instant::now();
        let mut echoes = OwnEchoes::default();
        // The thermometer published 21 and got it back.
        echoes.sent(21.0, t0);
        assert!(echoes.is_echo(&21.0, t0));
        // Then someone set 30; it published 30 twice, one echo back so far.
        assert!(!echoes.is_echo(&30.0, t0));
        echoes.sent(30.0, t0);
        echoes.sent(30.0, t0);
        assert!(echoes.is_echo(&30.0, t0));
        // Someone sets 21, an earlier value of its own, five times: each one is taken.
        for _ in 0..5 {
            assert!(!echoes.is_echo(&21.0, t0));
        }
        // The second 30 comes back after them, and is still its echo.
        assert!(echoes.is_echo(&30.0, t0));
        assert!(!echoes.is_echo(&30.0, t0), "an echo is skipped once");
    }

    #[test]
    fn r_temp_ok_a_marked_publication_is_the_echo_and_nothing_else_is() {
        let ours = marked(&temperature_payload(21.0, T), "ddr-virtual-1").unwrap();
        assert_eq!(parse_temperature(ours.as_bytes(), T), Ok(21.0));
        assert_eq!(origin(ours.as_bytes(), "ddr-virtual-1"), Origin::Ours);
        assert_eq!(origin(ours.as_bytes(), "ddr-virtual-2"), Origin::Outside);
        // `ddr sensor` and anyone else: the same value, no mark.
        let theirs = temperature_payload(21.0, T);
        assert_eq!(origin(theirs.as_bytes(), "ddr-virtual-1"), Origin::Outside);
        assert_eq!(origin(b"21", "ddr-virtual-1"), Origin::Unmarked);
        assert_eq!(marked("21", "ddr-virtual-1"), None);
        let time = marked(&time_of_day_payload(36_000, F), "m").unwrap();
        assert_eq!(parse_time_of_day(time.as_bytes(), F), Ok(36_000));
    }

    #[test]
    fn lost_publications_are_forgotten() {
        let t0 = std::time::Instant::now();
        let mut echoes = OwnEchoes::default();
        echoes.sent(30.0, t0);
        let later = t0 + OwnEchoes::<f64>::PATIENCE + Duration::from_millis(1);
        assert!(!echoes.is_echo(&30.0, later), "lost long ago: someone's 30");
        echoes.sent(30.0, t0);
        echoes.clear();
        assert!(!echoes.is_echo(&30.0, t0), "cleared at a reconnection");
        for n in 0..100 {
            echoes.sent(f64::from(n), t0);
        }
        assert_eq!(echoes.in_flight.len(), OwnEchoes::<f64>::KEEP);
    }

    #[test]
    fn r_time_ok_a_time_set_again_is_not_an_echo() {
        let t0 = std::time::Instant::now();
        let mut echoes = OwnEchoes::default();
        // The clock was set to 10:00:00 and published it.
        echoes.sent(36_000u32, t0);
        assert!(echoes.is_echo(&36_000, t0));
        // Set to 10:30:00, then to 10:00:00 again: both taken.
        assert!(!echoes.is_echo(&37_800, t0));
        assert!(!echoes.is_echo(&36_000, t0));
    }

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

    #[test]
    fn excerpts_are_short_and_printable() {
        let long = "a\n".repeat(100);
        let short = excerpt(&long);
        assert!(short.chars().count() < 100, "{short}");
        assert!(!short.contains('\n'));
    }
}

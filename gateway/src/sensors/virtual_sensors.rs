//! The virtual thermometer and clock: they publish on the sensors' topics in scaled time and
//! take a value anyone else publishes there, telling their own echoes apart.

use super::payload::{
    format_time_of_day, temperature_payload, time_of_day_payload, SECONDS_PER_DAY,
};
use super::{Sensor, SensorsConfig, SensorsConfigError};
use crate::clock::Clock;
use crate::mqtt::{Mqtt, Publisher};
use crate::supervisor::Reading;
use std::collections::VecDeque;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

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

struct VirtualThermometer {
    celsius: f64,
}

/// A time of day that advances with the scaled clock from the last time it was set.
struct VirtualClock {
    set_to: u32,
    set_at: Duration,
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
    use crate::sensors::payload::{parse_temperature, parse_time_of_day};

    const T: Option<&str> = Some("temperature");
    const F: Option<&str> = Some("time");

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
}

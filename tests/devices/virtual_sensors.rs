//! The virtual thermometer and clock: periodic publications in scaled time, and values set by
//! anyone publishing on their topics.

use crate::support::devices::*;
use gateway::testing::sensors::{spawn_sensors, spawn_virtual_sensors, SensorsConfig};
use gateway::testing::supervisor::{Reading, SensorReading};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

const THERMOMETER: &str = "ddr/sensors/thermometer";
const CLOCK: &str = "ddr/sensors/clock";

/// The next `n` readings of one kind.
async fn collect(
    readings: &mut mpsc::Receiver<SensorReading>,
    n: usize,
    kind: fn(&Reading) -> bool,
) -> Vec<SensorReading> {
    let mut out = Vec::new();
    while out.len() < n {
        out.push(next_reading(readings, kind).await);
    }
    out
}

fn seconds(reading: &SensorReading) -> u32 {
    match reading.reading {
        Reading::TimeOfDay(seconds) => seconds,
        other => panic!("not a time: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_sensors_publish_every_period_and_the_clock_advances() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    let period = Duration::from_millis(config.publish_period_ms);
    let mut readings = spawn_sensors(&mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(&mqtt, config, clock, shutdown.clone()).unwrap();

    // Readings are stamped when they arrive, and one that comes late shortens the next interval,
    // so the test judges the mean over many; it skips the first two, which may come close
    // together (one on connection, one on schedule).
    let temperatures = collect(&mut readings, 18, is_temperature).await;
    for reading in &temperatures {
        assert_eq!(reading.reading, Reading::Temperature(21.0));
    }
    let span = temperatures[17].at - temperatures[2].at;
    let mean = span / 15;
    assert!(
        mean >= period.mul_f64(0.75) && mean <= period.mul_f64(1.5),
        "the thermometer publishes every {period:?} of simulated time, not every {mean:?}"
    );

    let times = collect(&mut readings, 12, is_time).await;
    let start = seconds(&times[0]);
    assert!(
        (9 * 3600 + 30 * 60..9 * 3600 + 35 * 60).contains(&start),
        "the virtual clock starts at 09:30:00, not {start}"
    );
    for pair in times.windows(2) {
        assert!(
            seconds(&pair[1]) >= seconds(&pair[0]),
            "the clock never goes back"
        );
    }
    // The time of day advances with simulated time: as many seconds as the clock ran.
    let advanced = f64::from(seconds(&times[11]) - seconds(&times[1]));
    let ran = (times[11].at - times[1].at).as_secs_f64();
    assert!(
        advanced >= 8.0 && (advanced - ran).abs() <= 3.0,
        "the time of day advanced {advanced} s while {ran} s of simulated time passed"
    );
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_thermometer_adopts_a_value_someone_publishes() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    let mut readings = spawn_sensors(&mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(&mqtt, config, clock, shutdown.clone()).unwrap();
    next_reading(&mut readings, |r| *r == Reading::Temperature(21.0)).await;

    // As `mosquitto_pub -t ddr/sensors/thermometer -m 30` would.
    let mut client = TestClient::new(&mqtt, &[]);
    client.publish(THERMOMETER, "30").await;
    next_reading(&mut readings, |r| *r == Reading::Temperature(30.0)).await;
    // One publication of 21 may have been on its way; after that, the thermometer says 30.
    let mut in_a_row = 0;
    within("the thermometer keeps saying 30", async {
        while in_a_row < 4 {
            let reading = next_reading(&mut readings, is_temperature).await;
            in_a_row = if reading.reading == Reading::Temperature(30.0) {
                in_a_row + 1
            } else {
                0
            };
        }
    })
    .await;
    let later = collect(&mut readings, 4, is_temperature).await;
    assert!(
        later
            .iter()
            .all(|r| r.reading == Reading::Temperature(30.0)),
        "{later:?}"
    );

    // A JSON payload works too, and so does a value someone sets back.
    client
        .publish(THERMOMETER, r#"{"temperature": 24.5}"#)
        .await;
    next_reading(&mut readings, |r| *r == Reading::Temperature(24.5)).await;
    let later = collect(&mut readings, 6, is_temperature).await;
    assert!(
        later[2..]
            .iter()
            .all(|r| r.reading == Reading::Temperature(24.5)),
        "{later:?}"
    );
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_clock_continues_from_a_time_someone_sets() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    let mut readings = spawn_sensors(&mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(&mqtt, config, clock, shutdown.clone()).unwrap();
    let before = next_reading(&mut readings, is_time).await;
    assert!(seconds(&before) < 10 * 3600);

    let mut client = TestClient::new(&mqtt, &[]);
    client.publish(CLOCK, "10:59:30").await;
    let set = next_reading(&mut readings, |r| *r == Reading::TimeOfDay(39_570)).await;
    // From then on the virtual clock says 10:59:30 and later, and passes 11:00 after about 30
    // simulated seconds: it continues from the time set, it does not jump back to 09:30.
    let passed = within("the clock passes 11:00", async {
        loop {
            let reading = next_reading(&mut readings, is_time).await;
            let now = seconds(&reading);
            if now < 39_570 {
                // Only a publication already on its way when the time was set.
                assert!(now < 10 * 3600, "the clock went back to {now}");
                continue;
            }
            if now >= 39_600 {
                return reading;
            }
        }
    })
    .await;
    let took = (passed.at - set.at).as_secs_f64();
    assert!(
        (28.0..=36.0).contains(&took),
        "from 10:59:30 to 11:00:00 took {took} simulated seconds"
    );
    // Seconds since midnight set the clock too.
    client.publish(CLOCK, "3600").await;
    next_reading(&mut readings, |r| *r == Reading::TimeOfDay(3600)).await;
    let later = collect(&mut readings, 6, is_time).await;
    assert!(
        later[2..]
            .iter()
            .all(|r| (3600..3700).contains(&seconds(r))),
        "{later:?}"
    );
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn virtual_sensors_publish_plain_values_without_fields_and_can_be_turned_off() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig {
        temperature_field: None,
        clock_field: None,
        virtual_clock: false,
        initial_temperature: 19.5,
        ..SensorsConfig::default()
    };
    let mut client = TestClient::new(&mqtt, &[THERMOMETER, CLOCK]);
    client.connected().await;
    spawn_virtual_sensors(&mqtt, config, clock, shutdown.clone()).unwrap();
    let mut plain = 0;
    within("three plain publications", async {
        while plain < 3 {
            let message = client.next_message().await;
            assert_eq!(message.topic, THERMOMETER, "the virtual clock is off");
            assert_eq!(&message.payload[..], b"19.5");
            plain += 1;
        }
    })
    .await;
    shutdown.cancel();
}

/// Waits until the virtual thermometer says `celsius` four times in a row (one publication of
/// the value before may have been on its way).
async fn thermometer_keeps(readings: &mut mpsc::Receiver<SensorReading>, celsius: f64) {
    within(&format!("the thermometer keeps saying {celsius}"), async {
        let mut in_a_row = 0;
        while in_a_row < 4 {
            let reading = next_reading(readings, is_temperature).await;
            in_a_row = if reading.reading == Reading::Temperature(celsius) {
                in_a_row + 1
            } else {
                0
            };
        }
    })
    .await;
}

/// Waits until the virtual clock says a time in `from..from + 60` four times in a row.
async fn clock_keeps(readings: &mut mpsc::Receiver<SensorReading>, from: u32) {
    within(&format!("the clock continues from {from}"), async {
        let mut in_a_row = 0;
        while in_a_row < 4 {
            let now = seconds(&next_reading(readings, is_time).await);
            in_a_row = if (from..from + 60).contains(&now) {
                in_a_row + 1
            } else {
                0
            };
        }
    })
    .await;
}

/// The issue's sequence for the thermometer, on any broker: it reads 30, then someone publishes
/// 21 (once its own first value) five times; each is taken, and it says 21 from then on.
pub async fn a_repeated_temperature_is_taken(mqtt: &gateway::testing::mqtt::Mqtt) {
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    assert_eq!(config.initial_temperature, 21.0);
    let mut readings = spawn_sensors(mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(mqtt, config, clock, shutdown.clone()).unwrap();
    thermometer_keeps(&mut readings, 21.0).await;

    let mut client = TestClient::new(mqtt, &[]);
    client.publish(THERMOMETER, "30").await;
    thermometer_keeps(&mut readings, 30.0).await;
    for _ in 0..5 {
        client.publish(THERMOMETER, "21").await;
        thermometer_keeps(&mut readings, 21.0).await;
    }
    // Back to 30 and to 21 once more: a value is never refused for having been seen before.
    client.publish(THERMOMETER, "30").await;
    thermometer_keeps(&mut readings, 30.0).await;
    client.publish(THERMOMETER, r#"{"temperature": 21}"#).await;
    thermometer_keeps(&mut readings, 21.0).await;
    shutdown.cancel();
}

/// The same for the clock: set to 10:00:00, then 10:30:00, then 10:00:00 again.
pub async fn a_time_set_again_is_taken(mqtt: &gateway::testing::mqtt::Mqtt) {
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    let mut readings = spawn_sensors(mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(mqtt, config, clock, shutdown.clone()).unwrap();
    next_reading(&mut readings, is_time).await;

    let mut client = TestClient::new(mqtt, &[]);
    for (payload, seconds) in [
        ("10:00:00", 36_000),
        ("10:30:00", 37_800),
        ("10:00:00", 36_000),
        ("10:00:00", 36_000),
    ] {
        client.publish(CLOCK, payload).await;
        clock_keeps(&mut readings, seconds).await;
    }
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ok_a_temperature_the_thermometer_read_before_is_taken_again() {
    let broker = broker().await;
    a_repeated_temperature_is_taken(&mqtt(broker.address())).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_time_ok_a_time_the_clock_was_set_to_before_is_taken_again() {
    let broker = broker().await;
    a_time_set_again_is_taken(&mqtt(broker.address())).await;
}

//! The sensors task against the real embedded broker: readings, bad payloads, broker restarts.

use crate::support::devices::*;
use gateway::testing::mqtt::start_embedded_broker;
use gateway::testing::sensors::{spawn_sensors, SensorsConfig};
use gateway::testing::supervisor::Reading;
use tokio_util::sync::CancellationToken;

const THERMOMETER: &str = "ddr/sensors/thermometer";
const CLOCK: &str = "ddr/sensors/clock";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readings_published_by_a_client_arrive_with_their_time() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let mut readings = spawn_sensors(&mqtt, SensorsConfig::default(), clock, shutdown.clone());
    let mut client = TestClient::new(&mqtt, &[]);

    let reading = publish_until(
        &mut client,
        THERMOMETER,
        "22.5",
        &mut readings,
        is_temperature,
    )
    .await;
    assert_eq!(reading.reading, Reading::Temperature(22.5));
    assert!(reading.at <= clock.now());

    // Every accepted form, in order, on a live subscription.
    let cases = [
        (
            THERMOMETER,
            r#"{"temperature": 23.25, "humidity": 40}"#,
            Reading::Temperature(23.25),
        ),
        (THERMOMETER, "-4", Reading::Temperature(-4.0)),
        (CLOCK, "10:15", Reading::TimeOfDay(10 * 3600 + 15 * 60)),
        (
            CLOCK,
            "10:15:30",
            Reading::TimeOfDay(10 * 3600 + 15 * 60 + 30),
        ),
        (CLOCK, "36000", Reading::TimeOfDay(36_000)),
        (
            CLOCK,
            r#"{"time": "09:00:01"}"#,
            Reading::TimeOfDay(9 * 3600 + 1),
        ),
        (CLOCK, r#"{"time": 40000}"#, Reading::TimeOfDay(40_000)),
    ];
    let mut last_at = reading.at;
    for (topic, payload, expected) in cases {
        client.publish(topic, payload).await;
        let reading = next_reading(&mut readings, |_| true).await;
        assert_eq!(reading.reading, expected, "{payload} on {topic}");
        assert!(reading.at >= last_at, "readings are stamped in order");
        last_at = reading.at;
    }
    shutdown.cancel();
}

/// A reading is a fact with its own time, not a change: the sensors task hands on every one,
/// the same value again included, each stamped when it arrived.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ok_and_r_time_ok_every_repeated_reading_arrives_with_its_own_time() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let mut readings = spawn_sensors(&mqtt, SensorsConfig::default(), clock, shutdown.clone());
    let mut client = TestClient::new(&mqtt, &[]);
    let first = publish_until(&mut client, THERMOMETER, "30", &mut readings, |r| {
        *r == Reading::Temperature(30.0)
    })
    .await;
    let sequence = [
        (THERMOMETER, "21", Reading::Temperature(21.0)),
        (THERMOMETER, "21", Reading::Temperature(21.0)),
        (THERMOMETER, "21", Reading::Temperature(21.0)),
        (THERMOMETER, "21", Reading::Temperature(21.0)),
        (THERMOMETER, "21", Reading::Temperature(21.0)),
        (CLOCK, "10:00:00", Reading::TimeOfDay(36_000)),
        (CLOCK, "10:30:00", Reading::TimeOfDay(37_800)),
        (CLOCK, "10:00:00", Reading::TimeOfDay(36_000)),
        (CLOCK, "10:00:00", Reading::TimeOfDay(36_000)),
    ];
    let mut last_at = first.at;
    for (topic, payload, expected) in sequence {
        client.publish(topic, payload).await;
        let reading = next_reading(&mut readings, |_| true).await;
        assert_eq!(reading.reading, expected, "{payload} on {topic}");
        assert!(reading.at >= last_at, "each reading has its own time");
        last_at = reading.at;
    }
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_payloads_on_each_topic_are_ignored_and_the_next_good_one_arrives() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let shutdown = CancellationToken::new();
    let mut readings = spawn_sensors(&mqtt, SensorsConfig::default(), clock(), shutdown.clone());
    let mut client = TestClient::new(&mqtt, &[]);
    publish_until(
        &mut client,
        THERMOMETER,
        "20",
        &mut readings,
        is_temperature,
    )
    .await;
    publish_until(&mut client, CLOCK, "09:00", &mut readings, is_time).await;

    let huge = format!(
        "{{\"temperature\": 99, \"pad\": \"{}\"}}",
        "x".repeat(16 * 1024)
    );
    let bad_temperatures = [
        "warm",
        "NaN",
        "inf",
        "1e400",
        "150",
        "-80",
        "",
        "{\"humidity\": 3}",
        "{\"temperature\": \"hot\"}",
        "[21]",
        "{not json",
        huge.as_str(),
    ];
    for (i, bad) in bad_temperatures.iter().enumerate() {
        client.publish(THERMOMETER, bad).await;
        // The next good value is the next reading: the bad one produced none.
        let good = 10.0 + i as f64;
        client.publish(THERMOMETER, &good.to_string()).await;
        let reading = next_reading(&mut readings, |_| true).await;
        assert_eq!(
            reading.reading,
            Reading::Temperature(good),
            "after {:.40}",
            bad
        );
    }

    let bad_times = [
        "24:00",
        "12:60",
        "noon",
        "-1",
        "86400",
        "NaN",
        "{\"clock\": \"10:00\"}",
        "1:2:3:4",
        huge.as_str(),
    ];
    for (i, bad) in bad_times.iter().enumerate() {
        client.publish(CLOCK, bad).await;
        let good = 36_000 + i as u32;
        client.publish(CLOCK, &good.to_string()).await;
        let reading = next_reading(&mut readings, |_| true).await;
        assert_eq!(
            reading.reading,
            Reading::TimeOfDay(good),
            "after {:.40}",
            bad
        );
    }
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sensors_resubscribe_after_the_broker_restarts() {
    let mut broker = broker().await;
    let addr = broker.local_addr();
    let mqtt = mqtt(broker.address());
    let shutdown = CancellationToken::new();
    let mut readings = spawn_sensors(&mqtt, SensorsConfig::default(), clock(), shutdown.clone());
    let mut client = TestClient::new(&mqtt, &[]);
    let first = publish_until(
        &mut client,
        THERMOMETER,
        "21",
        &mut readings,
        is_temperature,
    )
    .await;
    assert_eq!(first.reading, Reading::Temperature(21.0));

    for (round, value) in [(1, 26.5), (2, 18.0)] {
        let mut connected = client.session.connected.clone();
        stop_broker(broker).await;
        // The broker is gone: clients see their connection drop.
        within(
            "the client notices the broker is gone",
            connected.wait_for(|up| !*up),
        )
        .await
        .unwrap();
        broker = start_embedded_broker(addr, None).await.unwrap();
        assert_eq!(broker.local_addr(), addr);
        // The restarted broker knows no subscription: a reading arrives only if the sensors
        // task subscribed again.
        let reading = publish_until(
            &mut client,
            THERMOMETER,
            &value.to_string(),
            &mut readings,
            |r| *r == Reading::Temperature(value),
        )
        .await;
        assert!(reading.at >= first.at, "round {round}");
        // Both topics are subscribed again, not just one.
        let time = publish_until(&mut client, CLOCK, "10:00", &mut readings, is_time).await;
        assert_eq!(time.reading, Reading::TimeOfDay(36_000), "round {round}");
    }
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_port_in_use_is_refused_and_port_zero_picks_one() {
    let broker = broker().await;
    assert_ne!(broker.local_addr().port(), 0);
    assert!(start_embedded_broker(broker.local_addr(), None)
        .await
        .is_err());
}

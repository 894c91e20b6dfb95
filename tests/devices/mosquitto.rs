//! The sensors flow against a real mosquitto, including a restart of it. Skipped (with a note)
//! when mosquitto is not installed, except under CI, where a missing mosquitto is a failure.

use crate::support::devices::*;
use gateway::testing::sensors::{spawn_sensors, spawn_virtual_sensors, SensorsConfig};
use gateway::testing::supervisor::Reading;
use tokio_util::sync::CancellationToken;

const THERMOMETER: &str = "ddr/sensors/thermometer";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sensors_work_against_mosquitto_and_survive_its_restart() {
    show_logs();
    let Some(binary) = mosquitto_or_skip("this test") else {
        return;
    };
    let port = free_port();
    let mosquitto = Mosquitto::start(&binary, port);
    let mqtt = mqtt(mosquitto.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let config = SensorsConfig::default();
    let mut readings = spawn_sensors(&mqtt, config.clone(), clock, shutdown.clone());
    spawn_virtual_sensors(&mqtt, config, clock, shutdown.clone()).unwrap();

    // The virtual sensors publish through mosquitto.
    next_reading(&mut readings, |r| *r == Reading::Temperature(21.0)).await;
    next_reading(&mut readings, is_time).await;

    // Someone sets the temperature; the virtual thermometer keeps it.
    let mut client = TestClient::new(&mqtt, &[]);
    client.publish(THERMOMETER, "27.5").await;
    next_reading(&mut readings, |r| *r == Reading::Temperature(27.5)).await;
    within("the thermometer keeps 27.5", async {
        let mut in_a_row = 0;
        while in_a_row < 3 {
            let reading = next_reading(&mut readings, is_temperature).await;
            in_a_row = if reading.reading == Reading::Temperature(27.5) {
                in_a_row + 1
            } else {
                0
            };
        }
    })
    .await;
    // Bad payloads are ignored.
    client.publish(THERMOMETER, "NaN").await;
    client.publish(THERMOMETER, "{\"temperature\": 500}").await;

    // mosquitto restarts (no persistence: it forgets every subscription).
    let mut connected = client.session.connected.clone();
    drop(mosquitto);
    within(
        "the client notices mosquitto is gone",
        connected.wait_for(|up| !*up),
    )
    .await
    .unwrap();
    let mosquitto = Mosquitto::start(&binary, port);

    // The virtual sensors reconnect and publish again, and the sensors task, subscribed again,
    // receives them; the thermometer still holds the value set before the restart.
    next_reading(&mut readings, |r| *r == Reading::Temperature(27.5)).await;
    let time = next_reading(&mut readings, is_time).await;
    // And values from any client arrive again.
    let reading = publish_until(&mut client, THERMOMETER, "19", &mut readings, |r| {
        *r == Reading::Temperature(19.0)
    })
    .await;
    assert!(
        reading.at >= time.at,
        "readings are stamped in the order they arrive"
    );
    shutdown.cancel();
    drop(mosquitto);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ok_a_temperature_the_thermometer_read_before_is_taken_again_on_mosquitto() {
    let Some(binary) = mosquitto_or_skip("this test") else {
        return;
    };
    let mosquitto = Mosquitto::start(&binary, free_port());
    crate::virtual_sensors::a_repeated_temperature_is_taken(&mqtt(mosquitto.address())).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_time_ok_a_time_the_clock_was_set_to_before_is_taken_again_on_mosquitto() {
    let Some(binary) = mosquitto_or_skip("this test") else {
        return;
    };
    let mosquitto = Mosquitto::start(&binary, free_port());
    crate::virtual_sensors::a_time_set_again_is_taken(&mqtt(mosquitto.address())).await;
}

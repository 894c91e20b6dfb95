//! `ddr sensor`, the binary, against the embedded broker.

use crate::support::devices::*;
use gateway::testing::sensors::{spawn_sensors, SensorsConfig};
use gateway::testing::supervisor::Reading;
use std::process::Output;
use tokio_util::sync::CancellationToken;

async fn ddr(args: Vec<String>) -> Output {
    within(
        "ddr sensor exits",
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
                .args(args)
                .output()
                .unwrap()
        }),
    )
    .await
    .unwrap()
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|a| a.to_string()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ddr_sensor_publishes_a_checked_value_and_exits() {
    let broker = broker().await;
    let url = broker.address().to_string();
    let mqtt = mqtt(broker.address());
    let shutdown = CancellationToken::new();
    let mut readings = spawn_sensors(&mqtt, SensorsConfig::default(), clock(), shutdown.clone());
    // Make sure the sensors are subscribed before the command's single publication.
    let mut client = TestClient::new(&mqtt, &[]);
    publish_until(
        &mut client,
        "ddr/sensors/thermometer",
        "20",
        &mut readings,
        is_temperature,
    )
    .await;

    let out = ddr(args(&["sensor", "temperature", "30", "--broker", &url])).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        next_reading(&mut readings, |_| true).await.reading,
        Reading::Temperature(30.0)
    );

    let out = ddr(args(&["sensor", "time", "10:59:30", "--broker", &url])).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        next_reading(&mut readings, |_| true).await.reading,
        Reading::TimeOfDay(39_570)
    );

    let out = ddr(args(&["sensor", "temperature", "-5", "--broker", &url])).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        next_reading(&mut readings, |_| true).await.reading,
        Reading::Temperature(-5.0)
    );

    // A bad value is refused before anything is sent.
    for bad in [
        &["temperature", "hot"][..],
        &["temperature", "150"],
        &["time", "25:00"],
    ] {
        let mut list = vec!["sensor"];
        list.extend_from_slice(bad);
        list.extend_from_slice(&["--broker", &url]);
        let out = ddr(args(&list)).await;
        assert!(!out.status.success(), "{bad:?} was accepted");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("ddr:"),
            "{bad:?}"
        );
    }
    // Nothing arrived from those: the next reading is this one.
    client.publish("ddr/sensors/thermometer", "22").await;
    assert_eq!(
        next_reading(&mut readings, |_| true).await.reading,
        Reading::Temperature(22.0)
    );
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ddr_sensor_reads_topics_fields_and_broker_from_the_config_file() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let mut client = TestClient::new(&mqtt, &["home/thermo"]);
    within("subscribed", client.session.subscribed.wait_for(|s| *s))
        .await
        .unwrap();
    let dir = std::env::temp_dir().join(format!("ddr-sensor-cmd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("ddr.toml");
    std::fs::write(
        &config,
        format!(
            "[mqtt]\nbroker = \"{}\"\n\n[sensors]\ntemperature_topic = \"home/thermo\"\ntemperature_field = \"temp\"\n\n[lamp]\nperiod_ms = 500\n",
            broker.address()
        ),
    )
    .unwrap();
    let out = ddr(args(&[
        "sensor",
        "temperature",
        "26",
        "--config",
        config.to_str().unwrap(),
    ]))
    .await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let message = client.next_message().await;
    assert_eq!(message.topic, "home/thermo");
    assert_eq!(&message.payload[..], br#"{"temp":26.0}"#);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ddr_sensor_fails_when_the_broker_is_unreachable() {
    let port = free_port();
    let out = ddr(args(&[
        "sensor",
        "temperature",
        "30",
        "--broker",
        &format!("mqtt://127.0.0.1:{port}"),
    ]))
    .await;
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("broker"), "{stderr}");
    let out = ddr(args(&[
        "sensor",
        "temperature",
        "30",
        "--broker",
        "tcp://x",
    ]))
    .await;
    assert!(!out.status.success());
}

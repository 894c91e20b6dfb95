//! The whole system when things go wrong: a robot link that drops and comes back, a broker that
//! restarts, a Hue bridge that is down, sensors that go quiet or talk nonsense, a corrupt saved
//! map, and the same flow against a real mosquitto. It fails safe (the robot stops, nothing is
//! saved) and recovers when the device returns.

use crate::support::*;
use gateway::lamp::HueConfig;
use gateway::mqtt::start_embedded_broker;
use gateway::room::{self, RoomConfig};
use gateway::serve::System;
use shared::state::{EndReason, Phase, Refusal};
use shared::Tile;
use std::net::SocketAddr;

async fn start(config: gateway::config::Config) -> System {
    System::start(config).await.expect("the system starts")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_the_robot_link_drops_mid_run_and_comes_back() {
    let _turn = my_turn().await;
    let dir = temp_dir("link-drop");
    let room = room::spawn(
        RoomConfig::default_room().unwrap(),
        SocketAddr::from(([127, 0, 0, 1], 0)),
        SCALE,
    )
    .await
    .unwrap();
    let addr = room.local_addr();
    let mut config = config(&dir);
    config.robot.address = Some(addr.to_string());
    config.robot.reconnect_max_ms = 1000;
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "a few tiles", |s| s.map.count(Tile::Cleaned) >= 4).await;
    room.shutdown().await;
    let end = wait_ended(&system).await;
    assert!(
        matches!(end.run.reason, Some(EndReason::RobotLinkLost { .. })),
        "{:?}",
        end.run.reason
    );
    assert!(!end.conditions.robot_connected);
    match system.app.start("alice").await {
        Err(gateway::app::StartError::Refused(why)) => {
            assert!(why.contains(&Refusal::RobotUnreachable), "{why:?}")
        }
        other => panic!("{other:?}"),
    }
    // The robot comes back (a fresh room, on the same port): the link reconnects by itself.
    let room = room::spawn(RoomConfig::default_room().unwrap(), addr, SCALE)
        .await
        .unwrap();
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "cleaning again", |s| {
        s.run.phase == Phase::Cleaning && s.map.count(Tile::Cleaned) >= 3
    })
    .await;
    system.app.stop("alice").await.unwrap();
    system.shutdown().await;
    room.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_the_broker_restarts_mid_run_and_the_sensors_resubscribe() {
    let _turn = my_turn().await;
    let dir = temp_dir("broker-restart");
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0))).unwrap();
    let addr = broker.local_addr();
    let mut config = config(&dir);
    config.mqtt.broker = Some(format!("mqtt://{addr}"));
    // Long enough for the readings to outlive the restart.
    config.cleaning.stale_after_ms = 120_000;
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "a few tiles", |s| s.map.count(Tile::Cleaned) >= 3).await;
    tokio::task::spawn_blocking(move || broker.stop())
        .await
        .unwrap();
    let _broker = start_embedded_broker(addr).unwrap();
    // Still cleaning, and the sensors hear a value published after the restart.
    let mqtt = Publisher::connect(&system).await;
    let mut published = false;
    let end = {
        let end = wait_for(&system, "the run to end too hot", |s| {
            s.run.phase == Phase::Ended
        });
        tokio::pin!(end);
        loop {
            tokio::select! {
                end = &mut end => break end,
                _ = tokio::time::sleep(std::time::Duration::from_millis(100)) => {
                    // Resubscription takes a moment: publish until the run reacts.
                    mqtt.publish("ddr/sensors/thermometer", "40");
                    published = true;
                }
            }
        }
    };
    assert!(published);
    assert_eq!(end.run.reason, Some(EndReason::TooHot { celsius: 40.0 }));
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_a_hue_bridge_that_is_down_never_stops_the_cleaning() {
    let _turn = my_turn().await;
    let dir = temp_dir("hue-down");
    // A port nothing listens on.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = closed.local_addr().unwrap();
    drop(closed);
    let mut config = calm_config(&dir);
    let hue: HueConfig = toml::from_str(&format!(
        "bridge = \"http://{addr}\"\nuser = \"u\"\nlights = [\"1\"]\ntimeout_ms = 200\n"
    ))
    .unwrap();
    config.lamp.hue = Some(hue);
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    // The lamp state still blinks (the blinker and the mock lamp do not wait for the bridge).
    wait_for(&system, "the lamp on", |s| s.lamp_on).await;
    wait_for(&system, "the lamp off", |s| {
        !s.lamp_on && s.run.phase == Phase::Cleaning
    })
    .await;
    let end = wait_ended(&system).await;
    assert!(
        matches!(end.run.reason, Some(EndReason::Completed)),
        "{:?} {:?}",
        end.run.reason,
        end.map.rows().collect::<Vec<_>>()
    );
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_stale_sensor_readings_count_as_unknown() {
    let _turn = my_turn().await;
    let dir = temp_dir("stale");
    let mut config = config(&dir);
    config.sensors.virtual_thermometer = false;
    config.cleaning.stale_after_ms = 5_000;
    let system = start(config).await;
    let mqtt = Publisher::connect(&system).await;
    wait_for(&system, "the robot at the start and the time", |s| {
        s.conditions.at_start && s.conditions.time_ok
    })
    .await;
    match system.app.start("alice").await {
        Err(gateway::app::StartError::Refused(why)) => {
            assert_eq!(why, vec![Refusal::TemperatureUnknown])
        }
        other => panic!("{other:?}"),
    }
    mqtt.publish("ddr/sensors/thermometer", "20");
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    // Nobody publishes again: after 5 s of silence the temperature is unknown, so the run ends.
    let end = wait_ended(&system).await;
    assert_eq!(
        end.run.reason,
        Some(EndReason::SensorLost {
            sensor: "thermometer".into()
        })
    );
    assert_eq!(end.conditions.temperature, None);
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_malformed_payloads_on_every_topic_are_ignored() {
    let _turn = my_turn().await;
    let dir = temp_dir("malformed");
    let system = start(calm_config(&dir)).await;
    wait_ready(&system).await;
    let mqtt = Publisher::connect(&system).await;
    system.app.start("alice").await.unwrap();
    // Over the sensors' 1 KiB limit, under the broker's 64 KiB packet limit.
    let huge = "9".repeat(60_000);
    for topic in [
        "ddr/sensors/thermometer",
        "ddr/sensors/clock",
        "ddr/lamp/ctrl",
        "ddr/state",
    ] {
        for payload in [
            "",
            "NaN",
            "{",
            "{\"temperature\":\"hot\"}",
            "25:99",
            "-1e999",
            &huge,
        ] {
            mqtt.publish(topic, payload);
        }
    }
    mqtt.publish("ddr/sensors/thermometer", "\u{0}\u{1}binary");
    // Nothing broke: the run goes on to the end, and a good reading is still heard.
    mqtt.publish("ddr/sensors/thermometer", "22.5");
    wait_for(&system, "the good reading", |s| {
        s.conditions.temperature == Some(22.5)
    })
    .await;
    let end = wait_ended(&system).await;
    assert!(
        matches!(end.run.reason, Some(EndReason::Completed)),
        "{:?} {:?}",
        end.run.reason,
        end.events
    );
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_a_corrupt_saved_map_is_moved_aside_and_the_run_starts_empty() {
    let _turn = my_turn().await;
    let dir = temp_dir("corrupt-map");
    std::fs::write(dir.join("map-8x8.map"), "ddr-map v1 8x8\n0000\nnot a map\n").unwrap();
    let system = start(calm_config(&dir)).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    let running = wait_for(&system, "the warning", |s| {
        s.events
            .iter()
            .any(|e| e.text.contains("the saved map is unusable"))
    })
    .await;
    assert_eq!(running.run.phase, Phase::Cleaning);
    assert!(dir.join("map-8x8.map.corrupt-1").exists());
    let end = wait_ended(&system).await;
    assert!(
        matches!(end.run.reason, Some(EndReason::Completed)),
        "{:?} {:?}",
        end.run.reason,
        end.map.rows().collect::<Vec<_>>()
    );
    // A good map replaces it; the corrupt one is kept for the user to look at.
    let saved = std::fs::read_to_string(dir.join("map-8x8.map")).unwrap();
    assert!(shared::mapfile::parse(&saved).is_ok());
    assert!(dir.join("map-8x8.map.corrupt-1").exists());
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ko_and_r_end_against_a_real_mosquitto() {
    let _turn = my_turn().await;
    let Some(binary) = mosquitto_binary() else {
        assert!(
            std::env::var_os("CI").is_none(),
            "mosquitto is not installed, and CI must run this test"
        );
        eprintln!("skipped: mosquitto is not installed");
        return;
    };
    let dir = temp_dir("mosquitto");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mosquitto = Mosquitto::start(&binary, port);
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(format!("mqtt://127.0.0.1:{}", mosquitto.port));

    // A run ended by a temperature published through mosquitto (R-TempKo).
    let system = start(config.clone()).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "a few tiles", |s| s.map.count(Tile::Cleaned) >= 3).await;
    let mqtt = Publisher::connect(&system).await;
    mqtt.publish("ddr/sensors/thermometer", r#"{"temperature": 26}"#);
    let end = wait_ended(&system).await;
    assert_eq!(end.run.reason, Some(EndReason::TooHot { celsius: 26.0 }));
    system.shutdown().await;

    // A full run to the end-point through mosquitto, in a fresh room (R-End, R-Map).
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    let end = wait_ended(&system).await;
    assert!(
        matches!(end.run.reason, Some(EndReason::Completed)),
        "{:?}",
        end.run.reason
    );
    assert!(dir.join("map-8x8.map").exists());
    system.shutdown().await;
}

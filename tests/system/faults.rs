//! The whole system when things go wrong: a robot link that drops and comes back, a broker that
//! restarts, a Hue bridge that is down, sensors that go quiet or talk nonsense, a corrupt saved
//! map, and the same flow against a real mosquitto. It fails safe (the robot stops, nothing is
//! saved) and recovers when the device returns.

use crate::support::*;
use gateway::testing::lamp::HueConfig;
use gateway::testing::mqtt::start_embedded_broker;
use gateway::testing::room::{self, RoomConfig};
use gateway::testing::serve::System;
use shared::state::{EndReason, Phase, Refusal};
use shared::Tile;
use std::net::SocketAddr;

async fn start(config: gateway::testing::config::Config) -> System {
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
        Err(gateway::testing::app::StartError::Refused(why)) => {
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
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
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
    let _broker = start_embedded_broker(addr, None).await.unwrap();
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
        Err(gateway::testing::app::StartError::Refused(why)) => {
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
async fn fault_a_refused_start_touches_no_file_a_corrupt_map_stays_where_it_is() {
    let _turn = my_turn().await;
    let dir = temp_dir("refused-corrupt-map");
    let corrupt = "ddr-map v1 8x8\n0000\nnot a map\n";
    std::fs::write(dir.join("map-8x8.map"), corrupt).unwrap();
    let system = start(calm_config(&dir)).await;
    wait_ready(&system).await;
    let mqtt = Publisher::connect(&system).await;
    thermometer_reads(&system, &mqtt, 30.0).await;
    let refused = system.app.start("alice").await;
    assert!(
        matches!(refused, Err(gateway::testing::app::StartError::Refused(_))),
        "{refused:?}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("map-8x8.map")).unwrap(),
        corrupt
    );
    assert!(!dir.join("map-8x8.map.corrupt-1").exists());
    assert!(!system
        .app
        .state()
        .state
        .events
        .iter()
        .any(|e| e.text.contains("saved map")));
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ko_and_r_end_against_a_real_mosquitto() {
    let _turn = my_turn().await;
    let Some(binary) = mosquitto_or_skip("this test") else {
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

/// The latest states on the broker's state topic, as a consumer sees them.
struct StateWatcher {
    client: gateway::testing::mqtt::MqttSession,
    _end: tokio_util::sync::DropGuard,
}

impl StateWatcher {
    async fn connect(mqtt: &gateway::testing::mqtt::Mqtt) -> StateWatcher {
        let end = tokio_util::sync::CancellationToken::new();
        let mut client = mqtt.session("test-state", vec!["ddr/state".into()], end.clone());
        within(
            "the state watcher subscribes",
            client.subscribed.wait_for(|s| *s),
        )
        .await
        .unwrap();
        StateWatcher {
            client,
            _end: end.drop_guard(),
        }
    }

    /// The next state published.
    async fn next(&mut self) -> shared::state::State {
        let message = within("a state on the topic", self.client.messages.recv())
            .await
            .expect("the watcher's session runs");
        serde_json::from_slice(&message.payload).expect("the state topic carries a State")
    }

    /// States until one satisfies `done`; returns it.
    async fn until(
        &mut self,
        done: impl Fn(&shared::state::State) -> bool,
    ) -> shared::state::State {
        loop {
            let state = self.next().await;
            if done(&state) {
                return state;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_mid_run_stops_robot_and_lamp() {
    let _turn = my_turn().await;
    let dir = temp_dir("sigterm");
    let room_config =
        RoomConfig::from_json(&std::fs::read_to_string(calm_room(&dir)).unwrap()).unwrap();
    let room = room::spawn(room_config, SocketAddr::from(([127, 0, 0, 1], 0)), SCALE)
        .await
        .unwrap();
    // Between the gateway and the robot, to see what the gateway says last.
    let link = Proxy::start(room.local_addr()).await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let bridge = FakeBridge::start(
        BridgeAnswer::Success,
        gateway::testing::clock::Clock::scaled(SCALE).unwrap(),
    )
    .await;
    let mut config = web_config(config(&dir), &dir);
    config.robot.address = Some(link.addr.to_string());
    config.mqtt.broker = Some(format!("mqtt://{}", broker.local_addr()));
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], free_port()));
    config.lamp.hue = Some(HueConfig {
        bridge: bridge.url(),
        user: "bridge-secret-user".into(),
        lights: vec!["1".into()],
        timeout_ms: 500,
        ..HueConfig::default()
    });
    let file = dir.join("ddr.toml");
    std::fs::write(&file, toml::to_string(&config).unwrap()).unwrap();
    let mut users = gateway::testing::web::users::Users::load(&config.web.users_file).unwrap();
    users
        .add(
            "olga",
            gateway::testing::web::users::Role::Operator,
            "a long enough password",
        )
        .unwrap();
    users.save().unwrap();

    let mqtt = gateway::testing::mqtt::Mqtt::new(&config.mqtt, broker.address()).unwrap();
    let mut states = StateWatcher::connect(&mqtt).await;
    let log = std::fs::File::create(dir.join("ddr.log")).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
        .args(["serve", "--config"])
        .arg(&file)
        .env("RUST_LOG", "info")
        .stderr(log)
        .spawn()
        .expect("ddr starts");
    states
        .until(|s| s.conditions.refusals(&s.settings).is_empty())
        .await;
    let http = reqwest::Client::new();
    let base = format!("http://{}", config.web.listen);
    let login: shared::api::LoginResponse = http
        .post(format!("{base}/api/login"))
        .json(&serde_json::json!({"username": "olga", "password": "a long enough password"}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let started = http
        .post(format!("{base}/api/clean/start"))
        .bearer_auth(&login.token)
        .send()
        .await
        .unwrap();
    assert!(started.status().is_success(), "{:?}", started.text().await);
    states
        .until(|s| s.run.phase == Phase::Cleaning && s.map.count(Tile::Cleaned) >= 3)
        .await;
    let before = link.sent().len();

    // SAFETY: kill only sends a signal to the child this test started.
    let pid = i32::try_from(child.id()).unwrap();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let status = within(
        "the gateway to exit",
        tokio::task::spawn_blocking(move || child.wait()),
    )
    .await
    .unwrap()
    .unwrap();
    assert_eq!(status.code(), Some(0), "exits 0 after the orderly shutdown");

    // The robot got its alarm after the signal.
    let said = String::from_utf8_lossy(&link.sent()[before..]).into_owned();
    assert!(
        said.contains(r#""type":"alarm""#),
        "the robot heard: {said}"
    );
    // The lamp went off, confirmed by the bridge.
    let last = bridge.switches().pop().expect("the lamp was switched");
    assert!(!last.on(), "the lamp ends off: {last:?}");
    // The last state says why the run ended, with the lamp off (a state between the two, the
    // run ended and the lamp not yet off, may come first).
    let end = states
        .until(|s| s.run.phase == Phase::Ended && !s.lamp_on)
        .await;
    assert_eq!(end.run.reason, Some(EndReason::Shutdown));
    assert_eq!(
        end.run.reason.as_ref().map(|r| r.to_string()).as_deref(),
        Some("gateway shutting down")
    );
    // No credential in the log or the events.
    let logged = std::fs::read_to_string(dir.join("ddr.log")).unwrap();
    assert!(logged.contains("SIGTERM"), "{logged}");
    assert!(!logged.contains("bridge-secret-user"), "{logged}");
    assert!(end
        .events
        .iter()
        .all(|e| !e.text.contains("bridge-secret-user")));
    assert!(
        end.events.iter().any(|e| e.text.contains("lights 1 found")),
        "the bridge check is an event: {:?}",
        end.events
    );
    room.shutdown().await;
    tokio::task::spawn_blocking(move || broker.stop())
        .await
        .unwrap();
}

/// A state topic that keeps only the latest: through a link to `broker` that stalls while the
/// run moves on, then breaks, the consumer gets at most the one state in flight before the
/// current one, never the states made meanwhile.
async fn assert_no_backlog(broker: SocketAddr, name: &str) {
    let dir = temp_dir(name);
    let link = Proxy::start(broker).await;
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(format!("mqtt://{}", link.addr));
    let system = start(config.clone()).await;
    let direct = gateway::testing::mqtt::Mqtt::new(
        &config.mqtt,
        gateway::testing::mqtt::BrokerAddress::tcp(broker),
    )
    .unwrap();
    let mut states = StateWatcher::connect(&direct).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    states.until(|s| s.run.phase == Phase::Cleaning).await;
    let actions = system.app.state().state.run.actions;
    // The link stalls: what the gateway publishes now waits in its socket.
    link.freeze();
    wait_for(&system, "the run to move on", |s| {
        s.run.actions >= actions + 16
    })
    .await;
    system.app.stop("alice").await.unwrap();
    let current = wait_ended(&system).await;
    // Nothing has reached the broker since the stall: what the watcher holds is older. Now
    // the link resumes.
    while states.client.messages.try_recv().is_ok() {}
    link.thaw();
    let mut stale = 0;
    let last = loop {
        let state = states.next().await;
        if state.run.phase == Phase::Ended {
            break state;
        }
        stale += 1;
    };
    assert!(
        stale <= 1,
        "{stale} stale states arrived before the current one"
    );
    assert_eq!(last.run, current.run);
    // And after a break, the new connection carries the current state once.
    link.cut();
    let again = states.next().await;
    assert_eq!(again.run, current.run);
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_topic_has_no_backlog_after_outage() {
    let _turn = my_turn().await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    assert_no_backlog(broker.local_addr(), "backlog-embedded").await;
    tokio::task::spawn_blocking(move || broker.stop())
        .await
        .unwrap();
    if let Some(binary) = mosquitto_or_skip("the mosquitto half") {
        let mosquitto = Mosquitto::start(&binary, free_port());
        let addr = SocketAddr::from(([127, 0, 0, 1], mosquitto.port));
        assert_no_backlog(addr, "backlog-mosquitto").await;
    }
}

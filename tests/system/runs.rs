//! The whole system at work: `System::start` with the embedded MQTT broker, the built-in
//! virtual room over real TCP, the virtual sensors, the blinker and a recording Hue bridge, all
//! on loopback in scaled time. Tests are named after the requirement ids.

use crate::support::*;
use gateway::testing::app::{StartError, StopError};
use gateway::testing::clock::Clock;
use gateway::testing::lamp::{HueApi, HueConfig};
use gateway::testing::serve::System;
use shared::state::{EndReason, Phase, Refusal, State};
use shared::{Pos, Tile};

async fn start(config: gateway::testing::config::Config) -> System {
    System::start(config).await.expect("the system starts")
}

/// Tiles still `0` that the learned map says can be reached from the start.
fn uncleaned_reachable(state: &State) -> usize {
    let map = &state.map;
    let mut seen = vec![false; map.len()];
    let mut stack = vec![map.start()];
    seen[0] = true;
    let mut uncleaned = 0;
    while let Some(pos) = stack.pop() {
        if map.get(pos) == Some(Tile::Uncleaned) {
            uncleaned += 1;
        }
        for h in shared::Heading::ALL {
            if let Some(next) = map.neighbor(pos, h) {
                let i = map.index(next);
                if !seen[i] && !map.get(next).is_some_and(|t| t.is_blocked()) {
                    seen[i] = true;
                    stack.push(next);
                }
            }
        }
    }
    uncleaned
}

fn hue(recorder: &FakeBridge) -> HueConfig {
    let mut hue: HueConfig = toml::from_str(&format!(
        "bridge = \"http://{}\"\nuser = \"test-user\"\nlights = [\"1\"]\n",
        recorder.addr
    ))
    .unwrap();
    hue.api = HueApi::V1;
    hue
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_floor_clean_r_end_r_map_r_blink_hue_a_full_run_of_the_default_room() {
    let _turn = my_turn().await;
    let dir = temp_dir("full");
    let recorder = FakeBridge::start(BridgeAnswer::Success, Clock::scaled(SCALE).unwrap()).await;
    let mut config = calm_config(&dir);
    config.lamp.hue = Some(hue(&recorder));
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    assert_eq!(
        system.app.start("bob").await,
        Err(StartError::AlreadyRunning)
    );
    let running = wait_for(&system, "cleaning", |s| s.run.phase == Phase::Cleaning).await;
    assert_eq!(running.run.started_by.as_deref(), Some("alice"));
    let end = wait_ended(&system).await;
    assert_eq!(
        end.run.reason,
        Some(EndReason::Completed),
        "{:?}",
        end.events
    );
    // R-FloorClean: nothing reachable is left; the table is an obstacle; the robot is home.
    assert_eq!(
        uncleaned_reachable(&end),
        0,
        "{:?}",
        end.map.rows().collect::<Vec<_>>()
    );
    assert!(
        end.map.count(Tile::Cleaned) >= 56,
        "{:?}",
        end.map.rows().collect::<Vec<_>>()
    );
    assert_eq!(end.map.get(Pos::new(2, 3)), Some(Tile::Obstacle));
    assert_eq!(end.map.get(Pos::new(3, 3)), Some(Tile::Obstacle));
    assert_eq!(end.pose.pos, Pos::new(7, 7));
    let room = system.room.as_ref().unwrap().snapshot();
    assert!(
        (room.robot.position.x - 22.5).abs() < 1.0 && (room.robot.position.y - 22.5).abs() < 1.0,
        "the real robot is on the end-point: {:?}",
        room.robot
    );
    // R-Map: saved after completion, obstacles as x, the rest 0.
    let saved = std::fs::read_to_string(dir.join("map-8x8.map")).unwrap();
    let saved = shared::mapfile::parse(&saved).unwrap();
    assert_eq!(saved.get(Pos::new(2, 3)), Some(Tile::Obstacle));
    assert!(saved
        .tiles()
        .iter()
        .all(|t| matches!(t, Tile::Uncleaned | Tile::Obstacle)));
    // R-BlinkHue: on, off, on... at the period while cleaning, and off at the end.
    let lamp = wait_for(&system, "the lamp off", |s| !s.lamp_on).await;
    assert!(!lamp.lamp_on);
    let requests = tokio::time::timeout(PATIENCE, async {
        loop {
            // The switches; the check at start is a GET of the lights.
            let r = recorder.switches();
            if r.last().is_some_and(|r| r.body["on"] == false) && r.len() >= 4 {
                return r;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the bridge hears the lamp go off");
    assert!(requests.iter().all(|r| r.method == "PUT"));
    assert!(requests
        .iter()
        .all(|r| r.path == "/api/test-user/lights/1/state"));
    for pair in requests.windows(2) {
        assert_ne!(
            pair[0].body["on"], pair[1].body["on"],
            "alternating: {requests:?}"
        );
    }
    assert_eq!(requests[0].body["on"], true);
    let gaps: Vec<u128> = requests
        .windows(2)
        .take(requests.len().saturating_sub(2))
        .map(|p| (p[1].at - p[0].at).as_millis())
        .collect();
    assert!(
        gaps.iter().all(|&g| (700..=1400).contains(&g)),
        "the period is 1 s of simulated time: {gaps:?}"
    );
    system.shutdown().await;

    // R-Map, the next start: the saved map is loaded; known obstacles are not found again.
    let system = start(config_again(&dir)).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    let second = wait_ended(&system).await;
    assert!(matches!(second.run.reason, Some(EndReason::Completed)));
    assert!(
        second.events.iter().any(|e| e.text.contains(&format!(
            "starting from the saved map ({} known obstacles)",
            saved.count(Tile::Obstacle)
        ))),
        "{:?}",
        second.events
    );
    system.shutdown().await;
}

fn config_again(dir: &std::path::Path) -> gateway::testing::config::Config {
    calm_config(dir)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_start_refused_when_sonar1_does_not_see_the_robot() {
    let _turn = my_turn().await;
    let dir = temp_dir("not-at-start");
    let mut config = config(&dir);
    // The robot stands in the middle of the room, far from sonar1.
    config.room.config = Some(room_file(&dir, |room| {
        room["player"]["position"] = serde_json::json!({ "x": 0.5625, "y": 0.8125 });
    }));
    let system = start(config).await;
    wait_for(&system, "the sensors and the robot", |s| {
        s.conditions.robot_connected && s.conditions.temperature_ok && s.conditions.time_ok
    })
    .await;
    match system.app.start("alice").await {
        Err(StartError::Refused(why)) => {
            assert_eq!(
                why,
                vec![Refusal::NotAtStart {
                    sonar: "sonar1".to_owned(),
                    distance: 5
                }]
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(system.app.state().state.run.phase, Phase::Idle);
    assert_eq!(system.app.stop("alice").await, Err(StopError::NotRunning));
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ok_and_r_time_ok_start_needs_both() {
    let _turn = my_turn().await;
    let dir = temp_dir("conditions");
    let system = start(config(&dir)).await;
    wait_ready(&system).await;
    let mqtt = Publisher::connect(&system).await;
    thermometer_reads(&system, &mqtt, 30.0).await;
    mqtt.publish("ddr/sensors/clock", "12:00");
    wait_for(&system, "out of hours", |s| !s.conditions.time_ok).await;
    match system.app.start("alice").await {
        Err(StartError::Refused(why)) => {
            assert!(
                why.iter().any(|r| matches!(
                    r,
                    Refusal::TooHot { celsius, max, .. } if *celsius == 30.0 && *max == 25.0
                )),
                "{why:?}"
            );
            assert!(
                why.iter().any(|r| matches!(r, Refusal::OutOfHours { .. })),
                "{why:?}"
            );
        }
        other => panic!("{other:?}"),
    }
    // Zigbee2MQTT style and exactly at the threshold: OK (R-TempOk is "not above").
    mqtt.publish("ddr/sensors/thermometer", r#"{"temperature": 25.0}"#);
    mqtt.publish("ddr/sensors/clock", "10:00:00");
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    system.app.stop("alice").await.unwrap();
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_stop_ends_the_run_and_the_robot_stops() {
    let _turn = my_turn().await;
    let dir = temp_dir("stop");
    let system = start(config(&dir)).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "a few tiles", |s| s.map.count(Tile::Cleaned) >= 5).await;
    system.app.stop("bob").await.unwrap();
    let end = wait_ended(&system).await;
    assert_eq!(
        end.run.reason,
        Some(EndReason::Stopped { by: "bob".into() })
    );
    assert!(
        !std::path::Path::new(&dir.join("map-8x8.map")).exists(),
        "R-Map: nothing saved"
    );
    // The robot stands still once the alarm has reached it: its pose does not change any more.
    let room = system.room.as_ref().unwrap();
    system
        .clock
        .sleep(std::time::Duration::from_millis(300))
        .await;
    let before = room.snapshot();
    system.clock.sleep(std::time::Duration::from_secs(2)).await;
    let after = room.snapshot();
    assert_eq!(
        (before.robot.position.x, before.robot.position.y),
        (after.robot.position.x, after.robot.position.y)
    );
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_temp_ko_too_hot_ends_the_run() {
    let _turn = my_turn().await;
    let dir = temp_dir("temp-ko");
    let system = start(config(&dir)).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    wait_for(&system, "a few tiles", |s| s.map.count(Tile::Cleaned) >= 3).await;
    let mqtt = Publisher::connect(&system).await;
    mqtt.publish("ddr/sensors/thermometer", "25.5");
    let end = wait_ended(&system).await;
    assert_eq!(end.run.reason, Some(EndReason::TooHot { celsius: 25.5 }));
    assert!(!dir.join("map-8x8.map").exists());
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_time_ko_leaving_the_window_ends_the_run() {
    let _turn = my_turn().await;
    let dir = temp_dir("time-ko");
    let mut config = config(&dir);
    // The virtual clock starts ten seconds before the window closes.
    config.sensors.initial_time = "10:59:50".parse().unwrap();
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    let end = wait_ended(&system).await;
    match &end.run.reason {
        Some(EndReason::OutOfHours { time }) => {
            assert!(time.to_string().starts_with("11:00"), "{time}")
        }
        other => panic!("{other:?}"),
    }
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_obstacle_a_bar_across_the_room_ends_with_the_end_point_unreachable() {
    let _turn = my_turn().await;
    let dir = temp_dir("bar");
    let mut config = config(&dir);
    let bar = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/rooms/bar.json");
    config.room.config = Some(bar);
    let system = start(config).await;
    wait_ready(&system).await;
    system.app.start("alice").await.unwrap();
    let end = wait_ended(&system).await;
    assert_eq!(
        end.run.reason,
        Some(EndReason::EndUnreachable),
        "{:?}",
        end.events
    );
    assert_eq!(uncleaned_reachable(&end), 0);
    assert_eq!(end.map.rows().nth(4).unwrap(), "xxxxxxxx");
    assert!(!dir.join("map-8x8.map").exists(), "R-Map: nothing saved");
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_avoid_fix_and_r_avoid_mobile_in_the_real_room() {
    let _turn = my_turn().await;
    // The default room: a table, and a cat that swings across row 5 and bumps into the robot.
    let dir = temp_dir("avoid");
    let system = start(config(&dir)).await;
    wait_ready(&system).await;
    let mut updates = system.app.subscribe().0;
    // Every tile's changes, read as they come (a reader that waits for the end would find the
    // earliest gone from the bounded broadcast), until the run's end.
    let tiles = tokio::spawn(async move {
        let mut history: std::collections::HashMap<Pos, Vec<Tile>> = Default::default();
        loop {
            match updates.recv().await {
                Ok(stamped) => match &stamped.update {
                    shared::state::Update::Tile { pos, tile } => {
                        history.entry(*pos).or_default().push(*tile)
                    }
                    shared::state::Update::Run { run } if run.phase == Phase::Ended => {
                        return history
                    }
                    _ => {}
                },
                Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                    panic!("the reader fell {n} updates behind")
                }
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return history,
            }
        }
    });
    system.app.start("alice").await.unwrap();
    let end = wait_ended(&system).await;
    // A cat can wall the robot in with tiles it blocked twice; either way the run ends itself.
    assert!(
        matches!(
            end.run.reason,
            Some(EndReason::Completed | EndReason::EndUnreachable)
        ),
        "{:?}",
        end.run.reason
    );
    assert_eq!(uncleaned_reachable(&end), 0);
    // Every tile that became x went through t (detected) and p (rechecked) first.
    let history = tiles.await.unwrap();
    let obstacles: Vec<_> = history
        .iter()
        .filter(|(_, h)| h.last() == Some(&Tile::Obstacle))
        .collect();
    assert!(!obstacles.is_empty(), "{history:?}");
    for (pos, h) in obstacles {
        let t = h.iter().position(|&t| t == Tile::Detected);
        let p = h.iter().position(|&t| t == Tile::Rechecking);
        assert!(t.is_some() && p.is_some() && t < p, "{pos:?}: {h:?}");
    }
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_state_is_published_on_mqtt_for_other_consumers() {
    let _turn = my_turn().await;
    let dir = temp_dir("state-topic");
    let system = start(config(&dir)).await;
    wait_ready(&system).await;
    // Any MQTT client can follow the whole state as JSON.
    let end = tokio_util::sync::CancellationToken::new();
    let mut session = system
        .mqtt
        .session("state-reader", vec!["ddr/state".into()], end.clone());
    let state = tokio::time::timeout(PATIENCE, async {
        loop {
            let message = session.messages.recv().await.expect("the session runs");
            let state: State = serde_json::from_slice(&message.payload).expect("a State in JSON");
            if state.conditions.robot_connected {
                return state;
            }
        }
    })
    .await
    .expect("the state arrives");
    assert_eq!((state.settings.width, state.settings.height), (8, 8));
    assert_eq!(state.settings.max_temperature, 25.0);
    assert_eq!(state.run.phase, Phase::Idle);
    end.cancel();
    system.shutdown().await;
}

//! `ddr calibrate` against the virtual room: the speed it measures with sonar1, the robot back
//! where it started, and `--write` editing the config file without losing the user's comments.

use gateway::testing::calibrate::{self, CalibrateError, Calibration, Plan};
use gateway::testing::clock::Clock;
use gateway::testing::robot::{self, RobotConfig};
use gateway::testing::room::{self, RoomConfig, RoomSnapshot};
use std::net::SocketAddr;
use std::process::Command;
use tokio_util::sync::CancellationToken;

const SCALE: f64 = 50.0;

fn default_room() -> RoomConfig {
    RoomConfig::from_json(include_str!("../../maps/rooms/default.json")).unwrap()
}

fn within_ten_percent_of_250(tile_ms: u64) -> bool {
    (225..=275).contains(&tile_ms)
}

/// Calibrates against `room_config` with the link set up by `robot`, returning what was
/// measured and the room's ground truth afterwards.
async fn calibrate_in(
    room_config: RoomConfig,
    robot: RobotConfig,
) -> (Result<Calibration, CalibrateError>, RoomSnapshot) {
    let room = room::spawn(room_config, SocketAddr::from(([127, 0, 0, 1], 0)), SCALE)
        .await
        .unwrap();
    let clock = Clock::scaled(SCALE).unwrap();
    let shutdown = CancellationToken::new();
    let mut link = robot::spawn(
        robot.clone(),
        (8, 8),
        room.local_addr().to_string(),
        None,
        clock,
        shutdown.clone(),
    );
    let result = calibrate::measure(&mut link, clock, &robot, Plan::for_room(8, 24.0)).await;
    shutdown.cancel();
    let snapshot = room.snapshot();
    room.shutdown().await;
    (result, snapshot)
}

fn assert_back_at_the_start(snapshot: &RoomSnapshot) {
    let robot = snapshot.robot;
    assert!(
        (robot.position.y - 1.5).abs() < 0.5 && robot.position.x == 1.5,
        "{robot:?}"
    );
    assert_eq!(robot.heading_deg, 0.0, "facing north again");
}

#[tokio::test]
async fn the_default_room_measures_250_ms_a_tile_and_the_robot_comes_back() {
    let (result, snapshot) = calibrate_in(default_room(), RobotConfig::default()).await;
    let calibration = result.unwrap();
    assert_eq!(calibration.samples.len(), 8, "{calibration:?}");
    assert_eq!(calibration.samples[0].distance, -1);
    assert!(
        calibration
            .samples
            .windows(2)
            .all(|w| w[1].distance < w[0].distance),
        "sonar1 keeps seeing the robot, further each time: {calibration:?}"
    );
    assert!(
        within_ten_percent_of_250(calibration.tile_ms),
        "{calibration:?}"
    );
    assert!((calibration.speed - 0.012).abs() < 0.0012);
    assert_eq!(calibration.back_at, Some(-1));
    assert_back_at_the_start(&snapshot);
    // The built-in robot stops flush against the wall: its centre half a tile out.
    let clearance = calibration.wall_clearance.expect("wall_clearance measured");
    assert!((clearance.units - 1.5).abs() <= 0.3, "{clearance:?}");
}

#[tokio::test]
async fn a_robot_faster_than_assumed_stops_at_the_wall_and_is_still_measured() {
    // Assuming 400 ms a tile, the fifth move reaches the bottom wall and is blocked.
    let robot = RobotConfig {
        tile_ms: 400,
        ..RobotConfig::default()
    };
    let (result, snapshot) = calibrate_in(default_room(), robot).await;
    let calibration = result.unwrap();
    assert_eq!(calibration.samples.len(), 5, "{calibration:?}");
    assert!(
        within_ten_percent_of_250(calibration.tile_ms),
        "{calibration:?}"
    );
    assert_back_at_the_start(&snapshot);
}

#[tokio::test]
async fn a_robot_away_from_the_start_point_is_refused() {
    let mut room_config = default_room();
    // The middle of the top row, out of sonar1's band.
    room_config.player.position.x = 0.5;
    let (result, snapshot) = calibrate_in(room_config, RobotConfig::default()).await;
    let error = result.unwrap_err();
    assert!(
        matches!(&error, CalibrateError::NotSeen { sonar } if sonar == "sonar1"),
        "{error}"
    );
    assert_eq!(snapshot.robot.position.x, 12.0, "it did not move");
}

#[test]
fn write_stores_tile_ms_and_wall_clearance_and_keeps_the_users_comments() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ddr.toml");
    let original = "# Lab gateway; the robot is the three.js room on the lab PC.\n\
                    [robot]\n\
                    # measured last spring\n\
                    tile_ms = 250\n\
                    turn_ms = 300\n\
                    \n\
                    [lamp]\n\
                    period_ms = 1000 # the 2018 default\n";
    std::fs::write(&path, original).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_ddr"))
        .args(["calibrate", "--time-scale", "25", "--write", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("tile_ms = "), "{stdout}");
    assert!(stdout.contains("floor units per ms"), "{stdout}");
    assert!(stdout.contains("back at the start-point"), "{stdout}");
    let written = std::fs::read_to_string(&path).unwrap();
    for kept in [
        "# Lab gateway; the robot is the three.js room on the lab PC.\n[robot]\n# measured last spring\ntile_ms = ",
        "\nturn_ms = 300\n",
        "\n[lamp]\nperiod_ms = 1000 # the 2018 default\n",
        // The built-in room's robot stops flush: its centre half a tile from the wall.
        "\nwall_clearance = 1.5\n",
    ] {
        assert!(written.contains(kept), "{written}");
    }
    let tile_ms = calibrate::read_robot_config(Some(&path), &Default::default())
        .unwrap()
        .tile_ms;
    assert!(within_ten_percent_of_250(tile_ms), "{written}");
    assert!(
        stdout.contains(&format!("wrote tile_ms = {tile_ms}")),
        "{stdout}"
    );
}

#[test]
fn write_needs_a_config_file() {
    let output = Command::new(env!("CARGO_BIN_EXE_ddr"))
        .args(["calibrate", "--write"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--config"));
}

#[tokio::test]
async fn r_start_calibration_under_the_originals_physics_ends_centred_on_the_start_tile() {
    // The original's point robot at 25–60 frames a second, its commands relayed 7–160 ms late:
    // the user's [robot] table for it, then `ddr calibrate`.
    for (seed, fps) in [(1, (55.0, 60.0)), (2, (25.0, 30.0)), (3, (40.0, 45.0))] {
        let mut room_config = default_room();
        room_config.physics.model = room::PhysicsModel::Original;
        room_config.physics.fps = room::config::Range {
            min: fps.0,
            max: fps.1,
        };
        room_config.physics.seed = seed;
        let robot = RobotConfig {
            wall_clearance: 0.0,
            obstacle_clearance: 2.0,
            settle_ms: 160,
            latency_ms: 2,
            latency_jitter_ms: 1,
            ..RobotConfig::default()
        };
        let (result, snapshot) = calibrate_in(room_config, robot).await;
        let calibration = result.unwrap();
        let at = snapshot.robot.position;
        let off = (at.x - 1.5).hypot(at.y - 1.5);
        assert!(
            off <= 0.3,
            "{fps:?} fps: {off:.2} units from the start tile's centre, at {at:?}; {calibration:?}"
        );
        // The point robot stops within one step (0.2 units) of the wall.
        let clearance = calibration.wall_clearance.expect("wall_clearance measured");
        assert!(
            (clearance.units - 0.1).abs() <= 0.3,
            "{fps:?} fps: wall_clearance {clearance:?}"
        );
    }
}

//! Scaled time: the room runs its world against the clock times the scale, and the scale changes
//! only how soon things happen, never where the robot ends up.

use crate::support::room::*;
use gateway::testing::protocol::{Axis, Command, Event, SonarReport};
use gateway::testing::room::snapshot::Point;
use gateway::testing::room::{self, World};
use std::time::Instant;

/// A drive through the empty room: turns of several lengths (one under the minimum), moves
/// forward and backward, one of a length that is not a whole number of frames.
const SEQUENCE: [Command; 8] = [
    Command::TurnRight(300),
    Command::MoveForward(500),
    Command::TurnRight(200),
    Command::MoveForward(755),
    Command::MoveBackward(250),
    Command::TurnLeft(30),
    Command::MoveForward(120),
    Command::Alarm,
];

fn in_the_world_alone() -> (Point, f64) {
    let mut world = World::new(&room("empty")).unwrap();
    for command in SEQUENCE {
        world.command(command);
        run_until_idle(&mut world);
    }
    (world.robot_position(), world.robot_heading_deg())
}

/// Drives the sequence over TCP at `scale`; returns the final pose and the ratio of simulated
/// to real time.
async fn over_tcp(scale: f64) -> (Point, f64, f64) {
    show_logs();
    let started = Instant::now();
    let room = room::spawn(room("empty"), "127.0.0.1:0".parse().unwrap(), scale)
        .await
        .unwrap();
    let mut client = Client::connect(&room).await;
    for command in SEQUENCE {
        drive(&room, &mut client, command).await;
    }
    let snapshot = room.snapshot();
    let ratio = snapshot.time_ms / started.elapsed().as_secs_f64() / 1000.0;
    room.shutdown().await;
    (snapshot.robot.position, snapshot.robot.heading_deg, ratio)
}

#[tokio::test]
async fn the_same_commands_give_the_same_pose_at_1x_and_at_50x() {
    let (position, heading) = in_the_world_alone();
    assert!(
        (position.x - (1.5 + 6.0 + 1.44)).abs() < 1e-9,
        "{position:?}"
    );
    assert!(
        (position.y - (1.5 + 9.06 - 3.0)).abs() < 1e-9,
        "{position:?}"
    );
    assert_eq!(heading, 90.0);

    let (real_position, real_heading, real_ratio) = over_tcp(1.0).await;
    let (fast_position, fast_heading, fast_ratio) = over_tcp(50.0).await;
    assert_eq!(real_position, position);
    assert_eq!(fast_position, position);
    assert_eq!(real_heading, heading);
    assert_eq!(fast_heading, heading);
    assert!(
        (0.8..=1.01).contains(&real_ratio),
        "1x ran at {real_ratio}x"
    );
    assert!(
        (40.0..=50.5).contains(&fast_ratio),
        "50x ran at {fast_ratio}x"
    );
}

#[tokio::test]
async fn a_serpentine_over_the_whole_room_ends_at_sonar2_in_seconds() {
    // Every tile of the empty 8×8 room, row by row, at 100x: about 26 s of robot time.
    show_logs();
    let started = Instant::now();
    let room = room::spawn(room("empty"), "127.0.0.1:0".parse().unwrap(), 100.0)
        .await
        .unwrap();
    let mut client = Client::connect(&room).await;
    let tile_ms = 250;
    drive(&room, &mut client, Command::TurnRight(300)).await;
    for row in 0..8 {
        drive(&room, &mut client, Command::MoveForward(7 * tile_ms)).await;
        if row == 7 {
            break;
        }
        let turn = if row % 2 == 0 {
            Command::TurnRight(300)
        } else {
            Command::TurnLeft(300)
        };
        drive(&room, &mut client, turn).await;
        drive(&room, &mut client, Command::MoveForward(tile_ms)).await;
        drive(&room, &mut client, turn).await;
    }
    // Row 7 was driven westwards: back to the end-point.
    drive(&room, &mut client, Command::TurnRight(300)).await;
    drive(&room, &mut client, Command::TurnRight(300)).await;
    let end = drive(&room, &mut client, Command::MoveForward(7 * tile_ms)).await;
    assert!(
        (end.robot.position.x - 22.5).abs() < 1e-6,
        "{:?}",
        end.robot
    );
    assert!(
        (end.robot.position.y - 22.5).abs() < 1e-6,
        "{:?}",
        end.robot
    );
    assert!(
        started.elapsed().as_secs() < 5,
        "took {:?}",
        started.elapsed()
    );

    let sonar2 = Event::SonarActivated(SonarReport {
        sonar_name: "sonar2".into(),
        distance: 1,
        axis: Axis::X,
    });
    loop {
        match client.next_event().await {
            Event::Collision(c) => panic!("collision with {} on a free floor", c.object_name),
            event if event == sonar2 => break,
            _ => {}
        }
    }
}

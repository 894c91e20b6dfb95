//! The virtual room under the original physics, over real TCP: the server runs the point robot
//! against the clock, frame by frame, and clients see the original's collisions.

use crate::support::room::*;
use gateway::testing::protocol::{Command, FLOOR_BORDER};
use gateway::testing::room::config::Heading;
use gateway::testing::room::snapshot::Activity;
use gateway::testing::room::{spawn, PhysicsModel};
use std::net::SocketAddr;

/// Fast enough for a test; the frames are simulated, so the physics is the same at any scale.
const SCALE: f64 = 10.0;

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

#[tokio::test]
async fn a_timed_move_covers_whole_steps_of_speed_over_tcp() {
    show_logs();
    let mut config = room_with_robot("empty", 1.5, 22.5, Heading::North);
    config.physics.model = PhysicsModel::Original;
    let room = spawn(config, loopback(), SCALE).await.unwrap();
    let mut client = Client::connect(&room).await;
    client.send(Command::MoveForward(250)).await;
    let moved = wait_for_room(&room, "the move to end", |s| {
        s.robot.position.y < 22.5 - 2.0 && s.robot.activity == Activity::Idle
    })
    .await;
    // 250 ms at 55–60 frames per second: 13 to 16 frames, 0.2 units each.
    let steps = (22.5 - moved.robot.position.y) / 0.2;
    assert!(
        (13.0 - 1e-6..=16.0 + 1e-6).contains(&steps) && (steps - steps.round()).abs() < 1e-6,
        "{steps} steps"
    );
    assert_eq!(
        moved.robot.position.x, 1.5,
        "a straight move keeps x exactly"
    );
    assert_eq!(moved.robot.footprint, 0.0, "a point robot");
    room.shutdown().await;
}

#[tokio::test]
async fn a_wall_stops_the_point_robot_within_a_step_with_one_collision_over_tcp() {
    show_logs();
    let mut config = room_with_robot("empty", 1.5, 4.5, Heading::North);
    config.physics.model = PhysicsModel::Original;
    let room = spawn(config, loopback(), SCALE).await.unwrap();
    let mut client = Client::connect(&room).await;
    client.send(Command::MoveForward(-1)).await;
    assert_eq!(client.next_collision().await, FLOOR_BORDER);
    let stopped = wait_for_room(&room, "the robot to stop", |s| {
        s.robot.activity == Activity::Idle && s.robot.position.y < 0.2
    })
    .await;
    assert!(stopped.robot.position.y >= 0.0);
    room.shutdown().await;
}

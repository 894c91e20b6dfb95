//! The room's ground truth as JSON, for the console's "true room" overlay.

use crate::support::room::*;
use gateway::testing::protocol::Command;
use gateway::testing::room::snapshot::{Activity, RoomSnapshot};
use gateway::testing::room::World;

#[test]
fn the_snapshot_holds_the_room_in_floor_units() {
    let mut world = World::new(&room("default")).unwrap();
    world.command(Command::TurnRight(300));
    world.step();
    let snapshot = world.snapshot();
    assert_eq!((snapshot.floor.x, snapshot.floor.y), (24.0, 24.0));
    assert_eq!(
        (snapshot.robot.position.x, snapshot.robot.position.y),
        (1.5, 1.5)
    );
    assert_eq!(snapshot.robot.footprint, 3.0);
    assert_eq!(snapshot.robot.activity, Activity::TurningRight);
    assert!(snapshot.robot.heading_deg > 0.0 && snapshot.robot.heading_deg < 90.0);
    assert_eq!(snapshot.commands, 1);
    assert!((snapshot.time_ms - 1000.0 / 60.0).abs() < 1e-9);
    let table = &snapshot.static_obstacles[0];
    assert_eq!(table.name, "table");
    assert_eq!((table.center.x, table.center.y), (9.0, 10.5));
    assert_eq!((table.size.x, table.size.y), (6.0, 3.0));
    assert_eq!(snapshot.moving_obstacles[0].name, "cat");
    let sonars: Vec<_> = snapshot
        .sonars
        .iter()
        .map(|s| {
            (
                s.name.as_str(),
                s.position.x,
                s.position.y,
                s.senses_x,
                s.senses_y,
            )
        })
        .collect();
    assert_eq!(
        sonars,
        [
            ("sonar1", 1.5, 0.0, false, true),
            ("sonar2", 24.0, 22.5, true, false)
        ]
    );
}

#[test]
fn the_snapshot_round_trips_through_json_with_camel_case_fields() {
    let snapshot = World::new(&room("default")).unwrap().snapshot();
    let json = serde_json::to_value(&snapshot).unwrap();
    assert_eq!(json["robot"]["headingDeg"], 0.0);
    assert_eq!(json["robot"]["activity"], "idle");
    assert_eq!(json["staticObstacles"][0]["name"], "table");
    assert_eq!(json["movingObstacles"][0]["center"]["y"], 16.5);
    assert_eq!(json["sonars"][1]["sensesX"], true);
    assert_eq!(json["timeMs"], 0.0);
    let back: RoomSnapshot = serde_json::from_value(json).unwrap();
    assert_eq!(back, snapshot);
}

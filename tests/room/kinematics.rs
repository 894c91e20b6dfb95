//! The virtual room's kinematics, by stepping the pure world: distance, turns, collisions, alarm.

use crate::support::room::*;
use gateway::testing::protocol::{Command, FLOOR_BORDER};
use gateway::testing::room::config::Heading;
use gateway::testing::room::world::{Outcome, FRAME_MS, MIN_TURN_MS};
use gateway::testing::room::World;

/// Floor units per millisecond of the shipped rooms' robot: 0.2 per frame at 60 frames/s.
const UNITS_PER_MS: f64 = 0.2 * 60.0 / 1000.0;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn moving_forward_for_t_ms_covers_speed_times_t() {
    for ms in [250_i64, 100, 1000, 17, 1] {
        let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::South)).unwrap();
        assert_eq!(world.command(Command::MoveForward(ms)), Outcome::Accepted);
        let events = run_until_idle(&mut world);
        assert!(collisions(&events).is_empty(), "{events:?}");
        let position = world.robot_position();
        let expected = 1.5 + UNITS_PER_MS * ms as f64;
        assert!(
            close(position.y, expected),
            "{ms} ms: y {} ≠ {expected}",
            position.y
        );
        assert_eq!(
            position.x, 1.5,
            "a straight move keeps the other coordinate exactly"
        );
        let frames = (ms as f64 / FRAME_MS).ceil() as u64;
        assert_eq!(world.frame(), frames, "{ms} ms takes {frames} frames");
    }
}

#[test]
fn a_tile_of_the_shipped_rooms_takes_250_ms() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::East)).unwrap();
    world.command(Command::MoveForward(250));
    run_until_idle(&mut world);
    assert!(
        close(world.robot_position().x, 4.5),
        "{:?}",
        world.robot_position()
    );
}

#[test]
fn moving_backward_goes_the_other_way_the_same_distance() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::North)).unwrap();
    world.command(Command::MoveBackward(500));
    run_until_idle(&mut world);
    assert!(close(world.robot_position().y, 1.5 + UNITS_PER_MS * 500.0));
    assert_eq!(world.robot_heading_deg(), 0.0);
}

#[test]
fn a_turn_changes_the_heading_by_exactly_90_degrees() {
    let mut world = World::new(&room("empty")).unwrap();
    let start = world.robot_position();
    let mut expected = [90.0, 180.0, 270.0, 0.0].into_iter();
    for _ in 0..4 {
        world.command(Command::TurnRight(300));
        world.step();
        let midway = world.robot_heading_deg();
        run_until_idle(&mut world);
        let heading = world.robot_heading_deg();
        assert_eq!(heading, expected.next().unwrap());
        assert_ne!(midway, heading, "the heading turns gradually");
    }
    world.command(Command::TurnLeft(300));
    run_until_idle(&mut world);
    assert_eq!(world.robot_heading_deg(), 270.0);
    assert_eq!(world.robot_position(), start, "a turn happens in place");
}

#[test]
fn a_turn_takes_its_time() {
    let mut world = World::new(&room("empty")).unwrap();
    world.command(Command::TurnLeft(300));
    run_until_idle(&mut world);
    assert_eq!(world.frame(), 18);
}

#[test]
fn a_turn_shorter_than_the_minimum_is_stretched_not_broken() {
    let min_frames = (MIN_TURN_MS / FRAME_MS).ceil() as u64;
    for ms in [49_i64, 10, 0, -300] {
        let mut world = World::new(&room("empty")).unwrap();
        assert_eq!(world.command(Command::TurnRight(ms)), Outcome::Accepted);
        run_until_idle(&mut world);
        assert_eq!(world.frame(), min_frames, "turn of {ms} ms");
        assert_eq!(world.robot_heading_deg(), 90.0);
        world.command(Command::TurnLeft(ms));
        run_until_idle(&mut world);
        assert_eq!(world.robot_heading_deg(), 0.0, "later turns still work");
    }
}

#[test]
fn a_turn_cannot_be_interrupted() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::East)).unwrap();
    world.command(Command::TurnRight(300));
    world.step();
    for command in [
        Command::TurnRight(300),
        Command::TurnLeft(300),
        Command::MoveForward(500),
        Command::Alarm,
    ] {
        assert!(
            matches!(world.command(command), Outcome::Ignored(_)),
            "{command:?}"
        );
    }
    run_until_idle(&mut world);
    assert_eq!(
        world.robot_heading_deg(),
        180.0,
        "only the first turn happened"
    );
    assert_eq!(world.robot_position().x, 1.5);
    assert_eq!(world.robot_position().y, 1.5);
    assert_eq!(world.snapshot().commands, 5);
}

#[test]
fn a_blocked_move_emits_one_collision_and_the_robot_stays() {
    // At the start the robot faces the top wall it touches.
    let mut world = World::new(&room("default")).unwrap();
    let start = world.robot_position();
    for round in 1..=3 {
        world.command(Command::MoveForward(1000));
        let events = run_until_idle(&mut world);
        assert_eq!(collisions(&events), [FLOOR_BORDER], "round {round}");
        assert_eq!(world.robot_position(), start);
    }
}

#[test]
fn a_wall_ends_an_endless_move_just_before_it() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::South)).unwrap();
    world.command(Command::MoveForward(-1));
    let events = run_until_idle(&mut world);
    assert_eq!(collisions(&events), [FLOOR_BORDER]);
    let bottom_edge = world.robot_position().y + 1.5;
    assert!(
        bottom_edge <= 24.0 + 1e-9 && bottom_edge > 24.0 - 0.2,
        "{bottom_edge}"
    );
}

#[test]
fn touching_a_wall_is_not_a_collision() {
    // Along the top wall, in the lane it touches, from the left wall to the right one.
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::East)).unwrap();
    world.command(Command::MoveForward(1750));
    let events = run_until_idle(&mut world);
    assert!(collisions(&events).is_empty(), "{events:?}");
    assert!(close(world.robot_position().x, 22.5));
    assert_eq!(world.robot_position().y, 1.5);
    world.command(Command::MoveForward(100));
    assert_eq!(collisions(&run_until_idle(&mut world)), [FLOOR_BORDER]);
}

#[test]
fn a_static_obstacle_blocks_and_is_named() {
    // The default room's table covers x 6..12, y 9..12; column 2 runs into it from above.
    let mut world = World::new(&room_with_robot("default", 7.5, 1.5, Heading::South)).unwrap();
    world.command(Command::MoveForward(-1));
    let events = run_until_idle(&mut world);
    assert_eq!(collisions(&events), ["table"]);
    let front = world.robot_position().y + 1.5;
    assert!(front <= 9.0 + 1e-9 && front > 9.0 - 0.2, "{front}");
}

#[test]
fn a_lane_beside_a_static_obstacle_is_free() {
    // Column 1 (x 3..6) passes the table's left side (x 6) exactly.
    let mut world = World::new(&room_with_robot("default", 4.5, 1.5, Heading::South)).unwrap();
    world.command(Command::MoveForward(1500));
    let events = run_until_idle(&mut world);
    assert!(collisions(&events).is_empty(), "{events:?}");
    assert!(close(world.robot_position().y, 19.5));
}

#[test]
fn the_bar_cannot_be_passed_in_any_column() {
    for column in 0..8 {
        let x = 1.5 + 3.0 * column as f64;
        let mut world = World::new(&room_with_robot("bar", x, 1.5, Heading::South)).unwrap();
        world.command(Command::MoveForward(-1));
        assert_eq!(
            collisions(&run_until_idle(&mut world)),
            ["bar"],
            "column {column}"
        );
        assert!(world.robot_position().y < 12.0);
    }
}

#[test]
fn the_cut_off_corner_cannot_be_entered() {
    // From below (tile (7,3) facing north) and from the left (tile (4,0) facing east).
    let mut world = World::new(&room_with_robot("cut-off", 22.5, 10.5, Heading::North)).unwrap();
    world.command(Command::MoveForward(250));
    assert_eq!(collisions(&run_until_idle(&mut world)), ["wardrobe-front"]);
    let mut world = World::new(&room_with_robot("cut-off", 13.5, 1.5, Heading::East)).unwrap();
    world.command(Command::MoveForward(250));
    assert_eq!(collisions(&run_until_idle(&mut world)), ["wardrobe-side"]);
}

#[test]
fn alarm_stops_a_move() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::South)).unwrap();
    world.command(Command::MoveForward(-1));
    run_frames(&mut world, 10);
    assert_eq!(world.command(Command::Alarm), Outcome::Accepted);
    assert!(world.is_idle());
    let events = run_frames(&mut world, 30);
    assert!(collisions(&events).is_empty());
    assert!(close(world.robot_position().y, 1.5 + 10.0 * 0.2));
}

#[test]
fn a_new_move_replaces_the_current_one() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 12.0, Heading::South)).unwrap();
    world.command(Command::MoveForward(1000));
    run_frames(&mut world, 5);
    world.command(Command::MoveBackward(250));
    run_until_idle(&mut world);
    assert!(close(world.robot_position().y, 12.0 + 1.0 - 3.0));
}

#[test]
fn the_robot_cannot_start_outside_the_floor_or_inside_an_obstacle() {
    assert!(World::new(&room_with_robot("empty", 1.0, 1.5, Heading::North)).is_err());
    assert!(World::new(&room_with_robot("default", 7.5, 10.5, Heading::North)).is_err());
}

#[test]
fn a_robot_that_meets_a_wall_stops_against_it_not_a_step_short() {
    // A robot a little off its tile, facing the top wall: a whole step would cross it.
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.63, Heading::North)).unwrap();
    world.command(Command::MoveForward(250));
    let mut collisions = 0;
    for _ in 0..30 {
        collisions += world
            .step()
            .iter()
            .filter(|e| matches!(e, gateway::testing::protocol::Event::Collision(_)))
            .count();
    }
    assert_eq!(collisions, 1);
    let y = world.robot_position().y;
    assert!(
        (y - 1.5).abs() < 1e-6,
        "flush against the wall at y = 1.5, not {y}"
    );
}

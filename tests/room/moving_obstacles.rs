//! The virtual room's moving obstacles: where they are over time, and what they block.

use crate::support::room::*;
use gateway::testing::protocol::Command;
use gateway::testing::room::config::Heading;
use gateway::testing::room::world::FRAMES_PER_SECOND;
use gateway::testing::room::World;

#[test]
fn a_moving_obstacle_swings_on_its_axis_by_its_speed_and_range() {
    // The default room's cat: centre (13.5, 16.5), along x, 0.5 rad/s, range 6.
    let mut world = World::new(&room("default")).unwrap();
    let (mut min_x, mut max_x) = (f64::MAX, f64::MIN);
    let period_frames = (2.0 * std::f64::consts::PI / 0.5 * FRAMES_PER_SECOND) as u64;
    for _ in 0..period_frames {
        world.step();
        let t = world.frame() as f64 / FRAMES_PER_SECOND;
        let cat = &world.snapshot().moving_obstacles[0];
        assert_eq!(cat.name, "cat");
        let expected = 13.5 + 6.0 * (0.5 * t).sin();
        assert!(
            (cat.center.x - expected).abs() < 1e-9,
            "t {t}: {} ≠ {expected}",
            cat.center.x
        );
        assert_eq!(cat.center.y, 16.5, "it stays on its axis");
        min_x = min_x.min(cat.center.x);
        max_x = max_x.max(cat.center.x);
    }
    assert!(max_x <= 19.5 && max_x > 19.49, "{max_x}");
    assert!((7.5..7.51).contains(&min_x), "{min_x}");
}

#[test]
fn a_diagonal_obstacle_moves_on_both_axes() {
    let mut config = room("empty");
    config.moving_obstacles = room("default").moving_obstacles;
    config.moving_obstacles[0].direction_axis.y = true;
    let mut world = World::new(&config).unwrap();
    run_frames(&mut world, 60);
    let cat = &world.snapshot().moving_obstacles[0];
    let offset = 6.0 * 0.5_f64.sin();
    assert!((cat.center.x - (13.5 + offset)).abs() < 1e-9);
    assert!((cat.center.y - (16.5 + offset)).abs() < 1e-9);
}

#[test]
fn a_moving_obstacle_reaching_a_standing_robot_reports_one_contact_per_pass() {
    // Tile (6, 5) is at the end of the cat's swing: it comes near once per period.
    let mut world = World::new(&room_with_robot("default", 19.5, 16.5, Heading::North)).unwrap();
    let period_frames = (2.0 * std::f64::consts::PI / 0.5 * FRAMES_PER_SECOND) as u64;
    let events = run_frames(&mut world, period_frames);
    assert_eq!(collisions(&events), ["cat"]);
    assert_eq!(world.robot_position().x, 19.5, "the robot is not pushed");
}

#[test]
fn a_moving_obstacle_in_the_way_blocks_a_move() {
    // Below the cat's row, facing it, when the cat is at the far right of its swing.
    let mut world = World::new(&room_with_robot("default", 19.5, 19.5, Heading::North)).unwrap();
    let quarter_period = (std::f64::consts::PI / 0.5 * FRAMES_PER_SECOND / 2.0) as u64;
    run_frames(&mut world, quarter_period);
    world.command(Command::MoveForward(250));
    let events = run_until_idle(&mut world);
    assert_eq!(collisions(&events), ["cat"]);
    assert_eq!(world.robot_position().y, 19.5);
}

#[test]
fn a_robot_can_pass_once_the_obstacle_has_gone() {
    let mut world = World::new(&room_with_robot("default", 19.5, 19.5, Heading::North)).unwrap();
    let three_quarters = (3.0 * std::f64::consts::PI / 0.5 * FRAMES_PER_SECOND / 2.0) as u64;
    run_frames(&mut world, three_quarters);
    world.command(Command::MoveForward(250));
    let events = run_until_idle(&mut world);
    assert!(collisions(&events).is_empty(), "{events:?}");
    assert!((world.robot_position().y - 16.5).abs() < 1e-9);
}

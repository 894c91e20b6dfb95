//! The virtual room's sonars: who reports, with which distance and axis, and how often.

use crate::support::room::*;
use gateway::testing::protocol::{Axis, Command, Event, SonarReport};
use gateway::testing::room::config::Heading;
use gateway::testing::room::world::{FRAMES_PER_SECOND, SONAR_PERIOD_FRAMES};
use gateway::testing::room::World;

/// Every sonar report, with the frame it came in.
fn reports(world: &mut World, frames: u64) -> Vec<(u64, SonarReport)> {
    let mut out = Vec::new();
    for _ in 0..frames {
        for event in world.step() {
            if let Event::SonarActivated(report) = event {
                out.push((world.frame(), report));
            }
        }
    }
    out
}

fn report(sonar: &str, distance: i64, axis: Axis) -> SonarReport {
    SonarReport {
        sonar_name: sonar.into(),
        distance,
        axis,
    }
}

#[test]
fn sonar1_sees_the_robot_on_the_start_point_above_it() {
    let mut world = World::new(&room("default")).unwrap();
    let seen = reports(&mut world, 1);
    assert_eq!(seen, [(1, report("sonar1", -1, Axis::Y))]);
}

#[test]
fn sonar2_sees_the_robot_on_the_end_point_to_its_left() {
    let mut world = World::new(&room_with_robot("default", 22.5, 22.5, Heading::North)).unwrap();
    let seen = reports(&mut world, 1);
    assert_eq!(seen, [(1, report("sonar2", 1, Axis::X))]);
}

#[test]
fn both_sonars_report_while_the_robot_is_in_both_bands() {
    // The bottom-left tile is in sonar1's column and in sonar2's row.
    let mut world = World::new(&room_with_robot("empty", 1.5, 22.5, Heading::North)).unwrap();
    let seen: Vec<_> = reports(&mut world, 1).into_iter().map(|(_, r)| r).collect();
    assert_eq!(
        seen,
        [
            report("sonar1", -22, Axis::Y),
            report("sonar2", 22, Axis::X)
        ]
    );
}

#[test]
fn a_sonar_reports_every_0_8_s_while_the_robot_stays() {
    let mut world = World::new(&room("default")).unwrap();
    let seen = reports(&mut world, 10 * SONAR_PERIOD_FRAMES);
    let frames: Vec<u64> = seen.iter().map(|(frame, _)| *frame).collect();
    let expected: Vec<u64> = (0..10).map(|i| 1 + i * SONAR_PERIOD_FRAMES).collect();
    assert_eq!(frames, expected);
    assert_eq!(SONAR_PERIOD_FRAMES as f64 / FRAMES_PER_SECOND, 0.8);
    assert!(seen
        .iter()
        .all(|(_, r)| *r == report("sonar1", -1, Axis::Y)));
}

#[test]
fn a_moving_robot_is_reported_with_its_current_distance_at_most_every_0_8_s() {
    // Down sonar1's column: the distance grows more negative as the robot moves away.
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::South)).unwrap();
    world.command(Command::MoveForward(1750));
    let seen: Vec<_> = reports(&mut world, 105)
        .into_iter()
        .filter(|(_, r)| r.sonar_name == "sonar1")
        .collect();
    // The robot's centre is at 1.5 + 0.2·frame: 1.7, 11.3 and 20.9 at frames 1, 49 and 97.
    let distances: Vec<(u64, i64)> = seen.iter().map(|(f, r)| (*f, r.distance)).collect();
    assert_eq!(distances, [(1, -1), (49, -11), (97, -20)]);
    assert!(world.is_idle());
}

#[test]
fn a_robot_out_of_every_band_is_not_reported() {
    let mut world = World::new(&room_with_robot("empty", 1.5, 1.5, Heading::East)).unwrap();
    world.command(Command::MoveForward(500));
    let seen = reports(&mut world, 30);
    assert_eq!(seen.len(), 1, "only at the start: {seen:?}");
    assert!(reports(&mut world, 5 * SONAR_PERIOD_FRAMES).is_empty());
}

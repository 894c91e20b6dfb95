//! The driver stepped by hand: commands, timing, collisions and the pose estimate.

use super::*;
use shared::{Heading, Pos, Pose};

const TIMING: Timing = Timing {
    tile: Duration::from_millis(250),
    turn: Duration::from_millis(300),
    settle: Duration::from_millis(30),
    latency: Duration::ZERO,
};

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

struct Harness {
    driver: Driver,
}

impl Harness {
    fn new() -> Self {
        Harness {
            driver: Driver::new(TIMING),
        }
    }
    fn request(&mut self, at: u64, request: RobotRequest) -> Vec<Output> {
        let mut out = Vec::new();
        self.driver.request(ms(at), request, &mut out);
        strip(out)
    }
    fn act(&mut self, at: u64, action: Action) -> Vec<Output> {
        self.request(at, RobotRequest::Act(action))
    }
    fn collision(&mut self, at: u64) -> Vec<Output> {
        self.collision_with(at, "table")
    }
    fn collision_with(&mut self, at: u64, object: &str) -> Vec<Output> {
        let mut out = Vec::new();
        self.driver.collision(ms(at), object, &mut out);
        strip(out)
    }
    fn tick(&mut self, at: u64) -> Vec<Output> {
        let mut out = Vec::new();
        self.driver.tick(ms(at), &mut out);
        strip(out)
    }
}

/// What the driver said, less the cost reports before each end.
fn strip(mut out: Vec<Output>) -> Vec<Output> {
    out.retain(|o| !matches!(o, Output::Emit(RobotEvent::Effort { .. })));
    out
}

/// The cost reports among what the driver said.
fn efforts(out: &[Output]) -> Vec<(u32, Option<Unsure>)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Emit(RobotEvent::Effort { commands, unsure }) => Some((*commands, *unsure)),
            _ => None,
        })
        .collect()
}

fn done(action: Action) -> Vec<Output> {
    vec![Output::Emit(RobotEvent::Done(action))]
}

#[test]
fn the_latency_is_taken_off_a_blocked_move_and_an_immediate_bump_backs_up_nothing() {
    let timing = Timing {
        latency: ms(40),
        ..TIMING
    };
    let mut driver = Driver::new(timing);
    let mut out = Vec::new();
    // Heard 70 ms after sending: within two frames and the latency: it never moved.
    driver.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    driver.collision(ms(70), "table", &mut out);
    out.clear();
    driver.request(ms(60), RobotRequest::Act(Action::BackUp), &mut out);
    assert!(out.is_empty(), "no back-up sent: {out:?}");
    driver.tick(ms(60) + timing.settle, &mut out);
    assert_eq!(strip(out.clone()), done(Action::BackUp));
    // Heard 198 ms after sending: it had moved for about 150 (less half a frame).
    out.clear();
    driver.request(ms(1000), RobotRequest::Act(Action::Forward), &mut out);
    driver.collision(ms(1199), "cat", &mut out);
    out.clear();
    driver.request(ms(1200), RobotRequest::Act(Action::BackUp), &mut out);
    assert_eq!(out, vec![Output::Send(Command::MoveBackward(150))]);
}

#[test]
fn a_forward_move_is_done_after_a_tile_and_the_settling_time() {
    let mut h = Harness::new();
    assert_eq!(
        h.act(1000, Action::Forward),
        vec![Output::Send(Command::MoveForward(250))]
    );
    assert_eq!(h.driver.deadline(), Some(ms(1280)));
    assert_eq!(h.tick(1279), vec![]);
    assert_eq!(h.tick(1280), done(Action::Forward));
    assert_eq!(h.driver.deadline(), None);
}

#[test]
fn turns_take_the_turn_time_and_block_other_actions() {
    let mut h = Harness::new();
    assert_eq!(
        h.act(0, Action::TurnLeft),
        vec![Output::Send(Command::TurnLeft(300))]
    );
    assert!(h.driver.is_turning());
    assert_eq!(h.act(100, Action::Forward), vec![], "rejected mid-turn");
    assert_eq!(h.tick(330), done(Action::TurnLeft));
    assert_eq!(
        h.act(330, Action::TurnRight),
        vec![Output::Send(Command::TurnRight(300))]
    );
    assert_eq!(h.tick(660), done(Action::TurnRight));
}

#[test]
fn a_turn_is_never_shorter_than_50_ms() {
    let config = RobotConfig {
        turn_ms: 10,
        ..RobotConfig::default()
    };
    let mut driver = Driver::new(Timing::new(&config, 1.0));
    let mut out = Vec::new();
    driver.request(ms(0), RobotRequest::Act(Action::TurnRight), &mut out);
    assert_eq!(out, vec![Output::Send(Command::TurnRight(50))]);
}

#[test]
fn the_settling_time_is_never_under_the_real_minimum() {
    let config = RobotConfig::default();
    assert_eq!(Timing::new(&config, 1.0).settle, ms(30));
    assert_eq!(Timing::new(&config, 50.0).settle, ms(500));
}

#[test]
fn r_avoid_mobile_a_mover_touching_the_robot_is_waited_for_not_taken_for_the_tile_ahead() {
    let mut h = Harness::new();
    // A moving obstacle in reach of the robot standing still: a collision every frame.
    for at in [0, 40, 80] {
        assert_eq!(h.collision(at), vec![], "standing still");
    }
    h.act(90, Action::Forward);
    // More of the same right after the command: the tile ahead is not what stopped it.
    assert_eq!(h.collision(100), vec![]);
    assert_eq!(h.collision(140), vec![]);
    assert_eq!(h.tick(389), vec![], "touched 250 ms ago at most");
    assert_eq!(
        h.tick(390),
        vec![Output::Send(Command::MoveForward(250))],
        "gone: the move again"
    );
    assert_eq!(h.tick(669), vec![]);
    assert_eq!(h.tick(670), done(Action::Forward));
}

#[test]
fn r_avoid_mobile_a_mover_that_stays_in_reach_blocks_the_move_in_the_end() {
    let mut h = Harness::new();
    h.collision(0);
    h.act(10, Action::Forward);
    let mut at = 20;
    let blocked = loop {
        let out = h.collision(at);
        if !out.is_empty() {
            break out;
        }
        assert!(at < 16_000, "gave way for ever");
        at += 40;
    };
    assert_eq!(
        blocked,
        vec![Output::Emit(RobotEvent::Blocked { wall: false })]
    );
    assert!(at >= 15_000, "gave way for 15 s first, not {at} ms");
    // Blocked at once: the back-up has nothing to undo, so sends nothing.
    assert_eq!(h.act(at, Action::BackUp), vec![]);
}

#[test]
fn a_collision_at_once_with_no_touch_before_still_blocks() {
    let mut h = Harness::new();
    h.collision_with(0, "cat");
    h.act(500, Action::Forward);
    assert_eq!(
        h.collision(510),
        vec![Output::Emit(RobotEvent::Blocked { wall: false })]
    );
}

#[test]
fn r_avoid_mobile_a_move_blocked_at_once_by_what_touched_the_robot_standing_still_waits_for_it() {
    let mut h = Harness::new();
    // The cat brushed the robot while it stood still, long ago: the cat moves.
    assert_eq!(h.collision_with(0, "cat"), vec![]);
    h.act(2_000, Action::Forward);
    // Now it stands on the tile ahead: the move waits for it to go rather than mark the tile.
    assert_eq!(h.collision_with(2_010, "cat"), vec![]);
    assert_eq!(
        h.tick(2_260),
        vec![Output::Send(Command::MoveForward(250))],
        "gone: the move again"
    );
    // Still there, time after time: the action's command budget ends it, blocked.
    let mut at = 2_270;
    let blocked = loop {
        let out = h.collision_with(at, "cat");
        if !out.is_empty() {
            break out;
        }
        at += 250;
        let again = h.tick(at);
        if again.iter().any(|o| matches!(o, Output::Emit(_))) {
            break again;
        }
        assert!(
            matches!(again.as_slice(), [Output::Send(Command::MoveForward(_))]),
            "{again:?}"
        );
        at += 10;
        assert!(at < 10_000, "waited without end");
    };
    assert_eq!(
        blocked.last(),
        Some(&Output::Emit(RobotEvent::Blocked { wall: false })),
        "{blocked:?}"
    );
    // A box that never touched the robot standing still blocks at once, as before.
    h.act(20_000, Action::Forward);
    assert_eq!(
        h.collision_with(20_010, "box"),
        vec![Output::Emit(RobotEvent::Blocked { wall: false })]
    );
}

#[test]
fn a_collision_during_a_forward_move_blocks_it_and_the_back_up_undoes_it() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    assert_eq!(
        h.collision(120),
        vec![Output::Emit(RobotEvent::Blocked { wall: false })]
    );
    assert_eq!(h.driver.deadline(), None, "a blocked move is over");
    assert_eq!(h.tick(1000), vec![], "and never reported done");
    // 120 ms, less half a frame for the first frame's wait.
    assert_eq!(
        h.act(1000, Action::BackUp),
        vec![Output::Send(Command::MoveBackward(111))]
    );
    assert_eq!(h.tick(1140), vec![]);
    assert_eq!(h.tick(1142), done(Action::BackUp));
}

#[test]
fn a_collision_late_in_the_settling_time_still_blocks_and_backs_up_one_tile_at_most() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    assert_eq!(
        h.collision(270),
        vec![Output::Emit(RobotEvent::Blocked { wall: false })]
    );
    assert_eq!(
        h.act(300, Action::BackUp),
        vec![Output::Send(Command::MoveBackward(250))]
    );
}

#[test]
fn a_back_up_shorter_than_a_frame_is_not_sent_but_still_done() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    h.collision(16);
    assert_eq!(h.act(20, Action::BackUp), vec![]);
    assert_eq!(h.tick(49), vec![]);
    assert_eq!(h.tick(50), done(Action::BackUp));
}

#[test]
fn a_back_up_remembers_only_the_last_blocked_move() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    h.collision(100);
    h.act(100, Action::TurnLeft);
    h.tick(430);
    assert_eq!(h.act(430, Action::BackUp), vec![], "nothing left to undo");
    assert_eq!(h.tick(460), done(Action::BackUp));
}

#[test]
fn collisions_outside_a_forward_move_are_ignored() {
    let mut h = Harness::new();
    assert_eq!(h.collision(0), vec![], "standing still");
    h.act(0, Action::TurnRight);
    assert_eq!(h.collision(100), vec![], "turning");
    assert_eq!(h.tick(330), done(Action::TurnRight));
    h.act(330, Action::Forward);
    h.collision(400);
    h.act(400, Action::BackUp);
    assert_eq!(h.collision(420), vec![], "backing up");
    assert_eq!(h.tick(500), done(Action::BackUp));
}

#[test]
fn an_alarm_stops_at_once_and_cancels_the_action() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    assert_eq!(
        h.request(100, RobotRequest::Alarm),
        vec![Output::Send(Command::Alarm)]
    );
    assert_eq!(h.tick(1000), vec![], "never reported done");
    assert_eq!(
        h.request(1000, RobotRequest::Alarm),
        vec![Output::Send(Command::Alarm)],
        "idle: sent too"
    );
}

#[test]
fn an_alarm_during_a_turn_waits_for_its_end_and_cancels_it() {
    let mut h = Harness::new();
    h.act(0, Action::TurnLeft);
    assert_eq!(h.request(100, RobotRequest::Alarm), vec![]);
    assert_eq!(h.tick(329), vec![]);
    assert_eq!(h.tick(330), vec![Output::Send(Command::Alarm)]);
    assert_eq!(h.driver.deadline(), None);
    assert_eq!(
        h.act(330, Action::Forward),
        vec![Output::Send(Command::MoveForward(250))],
        "the next action is accepted"
    );
}

#[test]
fn an_action_requested_while_another_runs_is_rejected() {
    let mut h = Harness::new();
    h.act(0, Action::Forward);
    assert_eq!(h.act(10, Action::TurnLeft), vec![]);
    assert_eq!(
        h.tick(280),
        done(Action::Forward),
        "the first one is unharmed"
    );
}

/// A driver keeping the estimate of a point robot (the original's) on the shipped 8×8 grid
/// of 3-unit tiles: a tile forward is 250 ms, so 0.012 units per ms.
fn tracking(at: Pose) -> (Driver, Vec<Output>) {
    let config = RobotConfig {
        wall_clearance: 0.0,
        obstacle_clearance: 2.0,
        latency_jitter_ms: 0,
        ..RobotConfig::default()
    };
    let mut driver = Driver::with_locale(TIMING, Locale::new(&config, (8, 8), 1.0));
    let mut out = Vec::new();
    driver.request(ms(0), RobotRequest::Begin { pose: at, run: 1 }, &mut out);
    (driver, out)
}

fn pose(x: u16, y: u16, heading: Heading) -> Pose {
    Pose {
        pos: Pos::new(x, y),
        heading,
    }
}

fn sent(out: &[Output]) -> Vec<Command> {
    out.iter()
        .filter_map(|o| match o {
            Output::Send(c) => Some(*c),
            _ => None,
        })
        .collect()
}

fn events(out: &[Output]) -> Vec<RobotEvent> {
    out.iter()
        .filter_map(|o| match o {
            Output::Emit(
                e @ (RobotEvent::Done(_) | RobotEvent::Blocked { .. } | RobotEvent::Stalled),
            ) => Some(e.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn r_stop_an_alarm_during_a_turn_leaves_the_estimate_facing_where_it_turned() {
    let (mut d, _) = tracking(pose(2, 2, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::TurnRight), &mut out);
    d.request(ms(100), RobotRequest::Alarm, &mut out);
    out.clear();
    // The turn's time, the settling time and a frame of the page at the speed believed.
    assert_eq!(d.deadline(), Some(ms(355)));
    d.tick(ms(355), &mut out);
    assert_eq!(sent(&out), vec![Command::Alarm]);
    assert_eq!(d.estimate().unwrap().heading, Heading::South);
}

#[test]
fn r_floor_clean_a_drift_a_sonar_shows_is_recentred_before_the_move_counts_done() {
    // Column 0, row 3 (centre y = 10.5), facing south; sonar1 (y = 0) reads −9: y in
    // [9, 10), a unit short of the centre.
    let (mut d, _) = tracking(pose(0, 3, Heading::South));
    let mut out = Vec::new();
    d.sonar("sonar1", -9, &mut out);
    assert!(matches!(
        out.as_slice(),
        [Output::Emit(RobotEvent::Pose {
            correction: Some(_),
            ..
        })]
    ));
    out.clear();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    assert_eq!(sent(&out), vec![Command::MoveForward(250)]);
    out.clear();
    d.tick(ms(280), &mut out);
    // Still about a unit short of row 4's centre (13.5): a short move forward first.
    let commands = sent(&out);
    assert!(
        matches!(commands.as_slice(), [Command::MoveForward(t)] if (70..=95).contains(t)),
        "{commands:?}"
    );
    assert!(events(&out).is_empty(), "not done yet");
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    let e = d.estimate().unwrap();
    assert!((e.y - 13.5).abs() < 0.1, "{e:?}");
}

#[test]
fn r_avoid_fix_the_back_up_returns_to_the_tile_centre_by_the_estimate() {
    let (mut d, _) = tracking(pose(2, 2, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    // Heard 100 ms in: about 92 ms of moving, 1.1 units.
    d.collision(ms(100), "table", &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
    let e = d.estimate().unwrap();
    assert!((e.x - 8.6).abs() < 0.05, "{e:?}");
    out.clear();
    d.request(ms(150), RobotRequest::Act(Action::BackUp), &mut out);
    assert_eq!(sent(&out), vec![Command::MoveBackward(91)]);
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::BackUp)]);
    assert!((d.estimate().unwrap().x - 7.5).abs() < 0.05);
}

#[test]
fn r_avoid_fix_a_bump_after_a_swept_lane_backs_up_to_the_wall_and_returns_centred() {
    // Along row 2 from the west wall: (0, 2) and (1, 2) swept, then blocked on the way to
    // (3, 2) after 90 ms or so, which the relay's delay leaves a unit in doubt.
    let config = RobotConfig {
        wall_clearance: 0.0,
        obstacle_clearance: 2.0,
        latency_jitter_ms: 80,
        ..RobotConfig::default()
    };
    let mut d = Driver::with_locale(TIMING, Locale::new(&config, (8, 8), 1.0));
    let mut out = Vec::new();
    d.request(
        ms(0),
        RobotRequest::Begin {
            pose: pose(0, 2, Heading::East),
            run: 1,
        },
        &mut out,
    );
    let mut now = 0;
    for _ in 0..2 {
        d.request(ms(now), RobotRequest::Act(Action::Forward), &mut out);
        now = d.deadline().unwrap().as_millis() as u64;
        out.clear();
        d.tick(ms(now), &mut out);
        assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    }
    d.request(ms(now), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    d.collision(ms(now + 100), "table", &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
    out.clear();
    now += 150;
    d.request(ms(now), RobotRequest::Act(Action::BackUp), &mut out);
    let commands = sent(&out);
    // Back past the west wall: 7.5 units and more, never a turn.
    assert!(
        matches!(commands.as_slice(), [Command::MoveBackward(t)] if *t > 625),
        "{commands:?}"
    );
    // The wall stops it at x = 0, less up to a step: truly the robot was at 8.0, not 8.6.
    out.clear();
    d.collision(ms(now + 667), crate::protocol::FLOOR_BORDER, &mut out);
    assert!(events(&out).is_empty(), "not done until back on the tile");
    let commands = sent(&out);
    assert!(
        matches!(commands.as_slice(), [Command::MoveForward(t)] if (600..=630).contains(t)),
        "{commands:?}"
    );
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::BackUp)]);
    let e = d.estimate().unwrap();
    assert!((e.x - 7.5).abs() < 0.05 && e.sigma_x < 0.2, "{e:?}");
    assert_eq!(e.heading, Heading::East);
}

#[test]
fn r_floor_clean_the_wall_met_moving_onto_the_last_tile_means_arrived_and_recentred() {
    let (mut d, _) = tracking(pose(6, 0, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    // The robot ran fast: the wall beyond tile 7 (x = 24) stopped it.
    d.collision(ms(200), crate::protocol::FLOOR_BORDER, &mut out);
    assert!(events(&out).is_empty(), "not blocked: arrived");
    let commands = sent(&out);
    // About 1.4 units back to tile 7's centre (22.5).
    assert!(
        matches!(commands.as_slice(), [Command::MoveBackward(t)] if (110..=125).contains(t)),
        "{commands:?}"
    );
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    assert!((d.estimate().unwrap().x - 22.5).abs() < 0.1);
}

#[test]
fn r_avoid_fix_the_wall_met_tiles_short_of_it_is_no_obstacle_the_robot_comes_back_to_its_tile() {
    let (mut d, _) = tracking(pose(3, 0, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    // The page ran far faster than believed: the wall at x = 24 stopped the robot, which
    // was believed to be moving from tile 3 onto tile 4.
    d.collision(ms(240), crate::protocol::FLOOR_BORDER, &mut out);
    assert!(
        !events(&out)
            .iter()
            .any(|e| matches!(e, RobotEvent::Blocked { .. })),
        "a wall is not an obstacle on a tile: {out:?}"
    );
    let commands = sent(&out);
    // From x = 24 back to tile 4's centre (13.5), at the speed the stop taught.
    assert!(
        matches!(commands.as_slice(), [Command::MoveBackward(_)]),
        "{commands:?}"
    );
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(
        events(&out).last(),
        Some(&RobotEvent::Done(Action::Forward))
    );
    assert!(
        (d.estimate().unwrap().x - 13.5).abs() < 0.1,
        "{:?}",
        d.estimate()
    );
}

#[test]
fn r_floor_clean_only_the_tiles_the_drift_had_reached_are_in_doubt() {
    use shared::pose::Axis;
    let (mut d, _) = tracking(pose(0, 0, Heading::East));
    let t = d.tracker.as_mut().unwrap();
    let lane: Vec<Pos> = (1..=6).map(|x| Pos::new(x, 0)).collect();
    t.since_fix[0] = lane.clone();
    // A tile off (3 units) after six: half a tile off from the third on.
    assert_eq!(t.fixed(Axis::X, -3.0), Some(lane[2..].to_vec()));
    t.since_fix[0] = vec![Pos::new(1, 1), Pos::new(2, 1)];
    assert_eq!(t.fixed(Axis::X, 1.0), None, "under half a tile");
}

#[test]
fn r_floor_clean_a_speed_misjudged_puts_in_doubt_the_tiles_it_misplaced_since_it_was_confirmed() {
    use super::tracker::Entered;
    use shared::pose::Axis;
    let (mut d, _) = tracking(pose(0, 0, Heading::East));
    let t = d.tracker.as_mut().unwrap();
    let entered = |x: u16, from_fix: f64| Entered {
        pos: Pos::new(x, 2),
        axis: Axis::X,
        from_fix,
        factor: 1.0,
    };
    // Entered 3, 9 and 18 units from the west wall; then a wall stop finds the robot ran at
    // 0.8 of the speed believed: 0.6, 1.8 and 3.6 units off.
    t.since_speed = vec![entered(1, 3.0), entered(3, 9.0), entered(6, 18.0)];
    let doubted = t.speed_learned(1.0, 0.8, &[Pos::new(6, 2)]);
    assert_eq!(doubted, vec![Pos::new(3, 2)], "(6, 2) is in doubt already");
    // Not confirmed: the first stays, to be judged by the next speed learned.
    assert_eq!(t.since_speed, vec![entered(1, 3.0)]);
    assert_eq!(t.speed_learned(1.0, 0.5, &[]), vec![Pos::new(1, 2)]);
    t.since_speed = vec![entered(1, 3.0)];
    assert_eq!(t.speed_learned(1.0, 0.5, &[]), vec![Pos::new(1, 2)]);
    // Twice in doubt is as often as a tile may be.
    t.since_speed = vec![entered(1, 3.0)];
    assert!(t.speed_learned(1.0, 0.5, &[]).is_empty());
    // A speed learned within 5% of the one moves were timed with confirms it.
    t.since_speed = vec![entered(2, 6.0)];
    assert!(t.speed_learned(1.0, 1.03, &[]).is_empty());
    assert!(t.since_speed.is_empty());
}

#[test]
fn r_avoid_fix_a_tile_found_blocked_before_the_robot_was_found_far_off_is_in_doubt() {
    let (mut d, _) = tracking(pose(2, 0, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    // Blocked at once by something on the tile ahead, (3, 0).
    d.collision(ms(20), "box", &mut out);
    assert!(events(&out).contains(&RobotEvent::Blocked { wall: false }));
    // Then a sonar finds the robot two tiles west of where it was believed.
    let t = d.tracker.as_mut().unwrap();
    let doubted = t.fixed(shared::pose::Axis::X, -6.0).unwrap_or_default();
    assert!(doubted.contains(&Pos::new(3, 0)), "{doubted:?}");
}

/// A point robot in the shipped room (24×24 units, tiles of 3) that moves `real` times as
/// far as [`TIMING`]'s tile says, for exactly as long as each command says, turns exactly,
/// and is stopped by the walls.
struct FastRobot {
    driver: Driver,
    now: Duration,
    at: (f64, f64),
    heading: Heading,
    real: f64,
    /// What each forward action sent first, its move of a tile, in ms.
    tiles_sent: Vec<i64>,
    /// The tiles put in doubt, as the driver told them.
    doubts: Vec<Vec<Pos>>,
}

impl FastRobot {
    /// A robot `real` times as fast as calibrated, driven from tile (1, 0) onto the west
    /// wall's tile (a touch starts the span) and turned to face east along row 0.
    fn on_the_west_wall(real: f64) -> FastRobot {
        let (driver, _) = tracking(pose(1, 0, Heading::West));
        let mut robot = FastRobot {
            driver,
            now: ms(0),
            at: (4.5, 1.5),
            heading: Heading::West,
            real,
            tiles_sent: Vec::new(),
            doubts: Vec::new(),
        };
        robot.act(Action::Forward);
        robot.act(Action::TurnRight);
        robot.act(Action::TurnRight);
        robot
    }

    /// Acts, answering every command as the robot would, until the action is done.
    fn act(&mut self, action: Action) {
        let mut out = Vec::new();
        self.driver
            .request(self.now, RobotRequest::Act(action), &mut out);
        let mut first = true;
        loop {
            let mut stopped = None;
            for o in &out {
                if let Output::Emit(RobotEvent::Doubt { tiles }) = o {
                    self.doubts.push(tiles.clone());
                }
            }
            for command in sent(&out) {
                let (ms, sign) = match command {
                    Command::MoveForward(ms) => (ms, 1.0),
                    Command::MoveBackward(ms) => (ms, -1.0),
                    Command::TurnLeft(_) => {
                        self.heading = self.heading.left();
                        continue;
                    }
                    Command::TurnRight(_) => {
                        self.heading = self.heading.right();
                        continue;
                    }
                    Command::Alarm => continue,
                };
                if action == Action::Forward && std::mem::take(&mut first) {
                    self.tiles_sent.push(ms);
                }
                // Until something is hit: further than the room.
                let ms = if ms < 0 { 100_000 } else { ms };
                let speed = 3.0 / 250.0 * self.real;
                let (dx, dy) = self.heading.delta();
                let travel = sign * speed * ms as f64;
                let to = (
                    self.at.0 + f64::from(dx) * travel,
                    self.at.1 + f64::from(dy) * travel,
                );
                let inside = (to.0.clamp(0.0, 24.0), to.1.clamp(0.0, 24.0));
                if inside != to {
                    let short = (inside.0 - self.at.0).abs() + (inside.1 - self.at.1).abs();
                    let took = short / speed;
                    stopped = Some(self.now + Duration::from_secs_f64(took / 1000.0));
                }
                self.at = inside;
            }
            if events(&out).contains(&RobotEvent::Done(action)) {
                return;
            }
            out.clear();
            match stopped {
                Some(at) => {
                    self.now = at;
                    self.driver
                        .collision(at, crate::protocol::FLOOR_BORDER, &mut out);
                }
                None => {
                    self.now = self.driver.deadline().expect("an action under way");
                    self.driver.tick(self.now, &mut out);
                }
            }
        }
    }
}

#[test]
fn r_floor_clean_a_robot_faster_than_calibrated_is_timed_right_after_one_lane() {
    // Onto the west wall's tile (a touch starts the span), facing east along the lane.
    let mut robot = FastRobot::on_the_west_wall(1.05);
    for _ in 0..7 {
        robot.act(Action::Forward);
    }
    assert!(
        robot.tiles_sent.iter().all(|&t| t == 250),
        "{:?}",
        robot.tiles_sent
    );
    // The east wall ends the span. Down the column and back west along row 1, each tile
    // is sent for 250 / 1.05 ms, and the robot stays where it is believed to be.
    robot.act(Action::TurnRight);
    robot.tiles_sent.clear();
    robot.act(Action::Forward);
    robot.act(Action::TurnRight);
    for _ in 0..6 {
        robot.act(Action::Forward);
        let believed = robot.driver.estimate().unwrap();
        assert!(
            (believed.x - robot.at.0).abs() < 0.3,
            "{believed:?} vs {:?}",
            robot.at
        );
    }
    assert!(
        robot.tiles_sent.iter().all(|&t| (234..=242).contains(&t)),
        "{:?}",
        robot.tiles_sent
    );
    // Tile 1 of row 1, within a few hundredths across the lane as well as along it.
    assert!((robot.at.0 - 4.5).abs() < 0.25, "{:?}", robot.at);
    assert!((robot.at.1 - 4.5).abs() < 0.1, "{:?}", robot.at);
}

#[test]
fn r_floor_clean_a_lane_at_half_the_speed_puts_its_tiles_in_doubt_and_teaches_the_speed() {
    let mut robot = FastRobot::on_the_west_wall(1.0);
    // The page's frame rate halves: each tile covers half a tile.
    robot.real = 0.5;
    for _ in 0..7 {
        robot.act(Action::Forward);
    }
    // The touch at the lane's end met no wall and went on until it: the robot is at the
    // east wall after all, and the lane is in doubt.
    assert!((robot.at.0 - 22.5).abs() < 0.3, "{:?}", robot.at);
    let believed = robot.driver.estimate().unwrap();
    assert!((believed.x - robot.at.0).abs() < 0.3, "{believed:?}");
    assert_eq!(robot.doubts.len(), 1, "{:?}", robot.doubts);
    let lane: Vec<Pos> = (1..=7).map(|x| Pos::new(x, 0)).collect();
    assert!(
        lane.iter().all(|p| robot.doubts[0].contains(p)),
        "{:?}",
        robot.doubts
    );
    // The next lane is timed for the new speed.
    robot.act(Action::TurnRight);
    robot.tiles_sent.clear();
    robot.act(Action::Forward);
    let sent = robot.tiles_sent[0];
    assert!((440..=560).contains(&sent), "{sent} ms for a tile");
}

#[test]
fn r_floor_clean_a_tile_is_put_in_doubt_twice_a_run_at_most() {
    use shared::pose::Axis;
    let (mut d, _) = tracking(pose(0, 0, Heading::East));
    let t = d.tracker.as_mut().unwrap();
    let (a, b, c) = (Pos::new(1, 0), Pos::new(2, 0), Pos::new(3, 0));
    t.since_fix[0] = vec![a, b];
    assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![a, b]));
    t.since_fix[0] = vec![b, c];
    assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![b, c]));
    t.since_fix[0] = vec![b, c];
    assert_eq!(t.fixed(Axis::X, 5.0), Some(vec![c]));
    t.since_fix[0] = vec![b, c];
    assert_eq!(t.fixed(Axis::X, 5.0), None, "cleaned again twice already");
}

#[test]
fn r_end_unsure_along_a_wall_the_robot_touches_it_and_comes_back_centred() {
    // Begun on the end tile with only the tile's width of doubt.
    let (mut d, _) = tracking(pose(6, 7, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    d.tick(ms(280), &mut out);
    let touch = sent(&out);
    assert!(
        matches!(touch.as_slice(), [Command::MoveForward(t)] if *t > 125),
        "a touch longer than the gap to the wall: {touch:?}"
    );
    out.clear();
    d.collision(ms(400), crate::protocol::FLOOR_BORDER, &mut out);
    assert!(matches!(sent(&out).as_slice(), [Command::MoveBackward(_)]));
    assert!(events(&out).is_empty());
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    let e = d.estimate().unwrap();
    assert!((e.x - 22.5).abs() < 0.15 && e.sigma_x < 0.15, "{e:?}");
}

#[test]
fn r_avoid_fix_a_touch_stopped_short_of_the_wall_by_an_obstacle_is_a_blocked_move() {
    let (mut d, _) = tracking(pose(6, 7, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    d.tick(ms(280), &mut out);
    assert!(matches!(sent(&out).last(), Some(Command::MoveForward(t)) if *t > 0));
    out.clear();
    // The page had slowed down: the robot was still a tile short, and a box between it and
    // the wall stopped the touch.
    d.collision(ms(300), "box", &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Blocked { wall: false }]);
    assert!(sent(&out).is_empty());
    let t = d.tracker.as_ref().unwrap();
    assert_eq!(
        t.pose,
        Some(pose(6, 7, Heading::East)),
        "the tile not entered"
    );
    assert!(!t.visited[t.index(Pos::new(7, 7))]);
    assert!(
        t.since_fix[0].contains(&Pos::new(7, 7)),
        "in doubt if far off"
    );
}

#[test]
fn r_end_a_touch_that_meets_no_wall_is_no_touch_the_robot_goes_on_until_the_wall() {
    // On the end tile's west neighbour, facing east; the page has dropped to half its
    // frame rate, so the robot covers half what it is timed for.
    let (mut d, _) = tracking(pose(6, 7, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    out.clear();
    d.tick(ms(280), &mut out);
    assert!(matches!(sent(&out).as_slice(), [Command::MoveForward(t)] if *t > 0));
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    // No collision came: not a touch. On until the wall, never back off as if touched.
    assert_eq!(sent(&out), vec![Command::MoveForward(-1)]);
    assert!(events(&out).is_empty());
    out.clear();
    d.collision(at + ms(300), crate::protocol::FLOOR_BORDER, &mut out);
    assert!(matches!(sent(&out).as_slice(), [Command::MoveBackward(_)]));
    let at = d.deadline().unwrap();
    out.clear();
    d.tick(at, &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    assert_eq!(
        efforts(&out),
        vec![(4, None)],
        "the tile, the touch, on, back"
    );
    let e = d.estimate().unwrap();
    assert!((e.x - 22.5).abs() < 0.15 && e.sigma_x < 0.15, "{e:?}");
}

#[test]
fn r_stop_a_page_that_stops_rendering_stalls_the_run_within_seconds() {
    let (mut d, _) = tracking(pose(6, 7, Heading::East));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    d.tick(ms(280), &mut out);
    let at = d.deadline().unwrap();
    d.tick(at, &mut out);
    assert_eq!(sent(&out).last(), Some(&Command::MoveForward(-1)));
    // Nothing comes back, ever: the page renders no frame.
    let give_up = d.deadline().unwrap();
    // The room crossed at a quarter of the calibrated speed, 8 s, and the settling.
    assert!(
        give_up - at <= Duration::from_millis(8_100),
        "noticed within a few seconds, not {give_up:?}"
    );
    out.clear();
    d.tick(give_up - ms(1), &mut out);
    assert!(out.is_empty());
    d.tick(give_up, &mut out);
    assert_eq!(
        sent(&out),
        vec![Command::Alarm],
        "the robot is told to stop"
    );
    assert_eq!(events(&out), vec![RobotEvent::Stalled]);
    assert_eq!(d.estimate(), None, "nothing known of where it is");
    assert_eq!(d.deadline(), None);
}

#[test]
fn r_avoid_fix_a_recentring_the_obstacle_blocks_is_not_tried_again() {
    // As in the sonar test above: a unit short of row 4's centre after the move, so a
    // recentring forward; the obstacle ahead answers it at once, again and again.
    let (mut d, _) = tracking(pose(0, 3, Heading::South));
    let mut out = Vec::new();
    d.sonar("sonar1", -9, &mut out);
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    d.tick(ms(280), &mut out);
    assert!(matches!(sent(&out).last(), Some(Command::MoveForward(t)) if *t > 0));
    out.clear();
    d.collision(ms(290), "table", &mut out);
    assert!(sent(&out).is_empty(), "not sent again: {out:?}");
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    assert_eq!(efforts(&out), vec![(2, Some(Unsure::CorrectionBlocked))]);
    assert_eq!(d.deadline(), None);
}

#[test]
fn r_floor_clean_no_action_sends_more_than_its_budget_whatever_the_robot_answers() {
    // A robot answering each command at random: collisions with walls and obstacles at
    // any moment, sonar readings that disagree, silence until the deadline.
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = move |n: u64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed % n
    };
    let actions = [
        Action::Forward,
        Action::TurnRight,
        Action::Forward,
        Action::BackUp,
        Action::TurnLeft,
    ];
    for start in 0..200u64 {
        let at = pose((start % 8) as u16, ((start / 8) % 8) as u16, Heading::East);
        let (mut d, _) = tracking(at);
        let mut now = ms(0);
        for action in actions.iter().cycle().take(40) {
            let mut out = Vec::new();
            d.request(now, RobotRequest::Act(*action), &mut out);
            let mut sends = sent(&out).len();
            let mut steps = 0;
            let ended = loop {
                if let Some(e) = events(&out).into_iter().next() {
                    break e;
                }
                steps += 1;
                assert!(steps < 1000, "an action that never ends");
                out.clear();
                let Some(deadline) = d.deadline() else {
                    panic!("no end and nothing under way");
                };
                match next(8) {
                    0..=2 => {
                        now += ms(next(200));
                        let at = now.min(deadline);
                        d.collision(at, crate::protocol::FLOOR_BORDER, &mut out);
                    }
                    3..=5 => {
                        now += ms(next(200));
                        d.collision(now.min(deadline), "table", &mut out);
                    }
                    6 => d.sonar("sonar1", -(next(24) as i64), &mut out),
                    _ => {
                        now = now.max(deadline);
                        d.tick(now, &mut out);
                    }
                }
                sends += sent(&out).len();
            };
            assert!(
                sends <= MAX_COMMANDS_PER_ACTION as usize,
                "{action:?} sent {sends} commands"
            );
            if ended == RobotEvent::Stalled {
                break;
            }
            if let RobotEvent::Blocked { .. } = ended {
                if *action != Action::Forward {
                    continue;
                }
            }
            now += ms(10);
        }
    }
}

#[test]
fn without_a_run_begun_or_with_correction_off_moves_are_timed_only() {
    let config = RobotConfig {
        pose_correction: false,
        ..RobotConfig::default()
    };
    assert!(Locale::new(&config, (8, 8), 1.0).is_none());
    let mut d = Driver::with_locale(TIMING, Locale::new(&RobotConfig::default(), (8, 8), 1.0));
    let mut out = Vec::new();
    d.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
    d.tick(ms(280), &mut out);
    assert_eq!(events(&out), vec![RobotEvent::Done(Action::Forward)]);
    assert_eq!(d.estimate(), None);
}

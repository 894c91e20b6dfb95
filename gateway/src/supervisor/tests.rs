//! The supervisor's requirement tests, stepped by hand: no runtime, no sockets, no sleeps.

use super::SonarReading;
use super::*;
use shared::Tile;

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// A 3×2 room with the 2018 defaults: at most 25 °C, 09:00–11:00, sonar distance 5.
fn config() -> CleaningConfig {
    CleaningConfig {
        width: 3,
        height: 2,
        ..CleaningConfig::default()
    }
}

/// 2026-12-15 09:00 UTC, the wall-clock time at the clock's zero.
const WALL_ORIGIN_MS: u64 = 1_797_325_200_000;

fn setup() -> Setup {
    Setup {
        lamp_period_ms: 1000,
        start_sonar: "sonar1".to_owned(),
        virtual_clock: false,
        virtual_thermometer: false,
        wall: WallTime {
            origin_ms: WALL_ORIGIN_MS,
            scale: 1.0,
        },
    }
}

/// A supervisor and the copy of its state a console would hold, fed only with the updates.
struct Harness {
    cfg: CleaningConfig,
    sup: Supervisor,
    now: Duration,
    copy: State,
    /// Every output so far, updates left out.
    seen: Vec<Output>,
}

impl Harness {
    fn new() -> Self {
        Harness::with(config())
    }

    fn with(cfg: CleaningConfig) -> Self {
        let sup = Supervisor::new(cfg.clone(), setup()).unwrap();
        let copy = sup.state().clone();
        let mut h = Harness {
            cfg,
            sup,
            now: Duration::ZERO,
            copy,
            seen: Vec::new(),
        };
        let out = h.sup.started(h.now);
        h.absorb(out);
        h
    }

    /// A harness with every START condition holding.
    fn ready() -> Self {
        Harness::ready_with(config())
    }

    fn ready_with(cfg: CleaningConfig) -> Self {
        let mut h = Harness::with(cfg);
        h.send(Input::Robot(RobotEvent::Connected));
        h.temperature(21.0);
        h.time_of_day(9 * 3600 + 30 * 60);
        h.sonar(Sonar::Start, -1);
        h
    }

    fn absorb(&mut self, out: Vec<Output>) -> Vec<Output> {
        let mut rest = Vec::new();
        for output in out {
            match output {
                Output::Update(update) => self.copy.apply(&update, self.cfg.events_kept),
                other => rest.push(other),
            }
        }
        assert_eq!(
            &self.copy,
            self.sup.state(),
            "the updates carry every change of the state"
        );
        self.seen.extend(rest.iter().cloned());
        rest
    }

    fn send(&mut self, input: Input) -> Vec<Output> {
        let out = self.sup.handle(self.now, input);
        self.absorb(out)
    }

    fn advance(&mut self, by: u64) -> Vec<Output> {
        self.now += ms(by);
        self.send(Input::Tick)
    }

    fn temperature(&mut self, celsius: f64) -> Vec<Output> {
        let at = self.now;
        self.send(Input::Sensor(SensorReading {
            reading: Reading::Temperature(celsius),
            at,
        }))
    }

    fn time_of_day(&mut self, secs: u32) -> Vec<Output> {
        let at = self.now;
        self.send(Input::Sensor(SensorReading {
            reading: Reading::TimeOfDay(secs),
            at,
        }))
    }

    /// A reading of sonar1 (along y, on the top wall) or sonar2 (along x, on the right wall)
    /// of the default geometry's floor over the harness's grid, on the tile the link puts it.
    fn sonar(&mut self, sonar: Sonar, distance: i64) -> Vec<Output> {
        let g = crate::robot::RobotConfig::default().geometry;
        let settings = &self.sup.state().settings;
        let room = shared::pose::Geometry {
            floor: (g.floor_x, g.floor_y),
            tiles: (settings.width, settings.height),
            wall_clearance: 0.0,
            sonar_band: g.sonar_band,
        };
        let (place, axis) = match sonar {
            Sonar::End => (g.sonar_end_at, "x"),
            _ => (g.sonar_start_at, "y"),
        };
        self.send(Input::Robot(RobotEvent::Sonar(SonarReading {
            sonar,
            distance,
            axis: axis.into(),
            tile: Some(room.sonar_tile(&place, distance)),
        })))
    }

    fn start(&mut self) -> (Result<(), StartError>, Vec<Output>) {
        self.start_from(Loaded::None)
    }

    fn start_from(&mut self, saved: Loaded) -> (Result<(), StartError>, Vec<Output>) {
        let out = self.send(Input::Start {
            by: "ada".into(),
            saved,
        });
        let answer = out.iter().find_map(|o| match o {
            Output::Answer(Answer::Start(a)) => Some(a.clone()),
            _ => None,
        });
        (answer.expect("START is answered"), out)
    }

    /// The robot does every action asked of it, forward moves into `blocked` tiles excepted,
    /// until it is asked for nothing more. Returns how many moves were blocked.
    fn drive(&mut self, mut out: Vec<Output>, blocked: &[shared::Pos]) -> u64 {
        let mut bumps = 0;
        for _ in 0..200 {
            let Some(action) = out.iter().find_map(|o| match o {
                Output::Robot(RobotRequest::Act(a)) => Some(*a),
                _ => None,
            }) else {
                return bumps;
            };
            self.now += ms(300);
            let pose = self.sup.state().pose;
            let ahead = pose.pos.step(pose.heading, 3, 2);
            out = if action == Action::Forward && ahead.is_some_and(|p| blocked.contains(&p)) {
                bumps += 1;
                self.send(Input::Robot(RobotEvent::Blocked { wall: false }))
            } else {
                self.send(Input::Robot(RobotEvent::Done(action)))
            };
        }
        panic!("the run never stopped asking for actions");
    }

    fn end_reason(&self) -> Option<EndReason> {
        self.sup.state().run.reason.clone()
    }

    fn saved_maps(&self) -> usize {
        self.seen
            .iter()
            .filter(|o| matches!(o, Output::SaveMap(_)))
            .count()
    }
}

fn asks_alarm(out: &[Output]) -> bool {
    out.contains(&Output::Robot(RobotRequest::Alarm))
}

fn stops_blinking(out: &[Output]) -> bool {
    out.contains(&Output::Blinker(BlinkerCommand::Stop))
}

#[test]
fn r_start_refused_with_every_reason_before_anything_is_heard() {
    let mut h = Harness::new();
    let (answer, out) = h.start();
    assert_eq!(
        answer,
        Err(StartError::Refused(vec![
            Refusal::TemperatureUnknown,
            Refusal::TimeUnknown,
            Refusal::RobotUnreachable,
        ]))
    );
    assert!(!out.iter().any(|o| matches!(o, Output::Robot(_))));
    assert_eq!(h.sup.state().run.phase, Phase::Idle);
}

#[test]
fn r_start_refused_when_sonar1_does_not_see_the_robot_near() {
    let mut h = Harness::ready();
    h.sonar(Sonar::Start, -6);
    assert_eq!(
        h.start().0,
        Err(StartError::Refused(vec![Refusal::NotAtStart {
            sonar: "sonar1".to_owned(),
            distance: 5
        }]))
    );
    // Seen near, but longer ago than `start_seen_within_ms`.
    h.sonar(Sonar::Start, -2);
    h.now += ms(config().start_seen_within_ms + 1);
    assert_eq!(
        h.start().0,
        Err(StartError::Refused(vec![Refusal::NotAtStart {
            sonar: "sonar1".to_owned(),
            distance: 5
        }]))
    );
}

#[test]
fn r_start_accepted_when_every_condition_holds_drives_the_robot_and_blinks() {
    let mut h = Harness::ready();
    let (answer, out) = h.start();
    assert_eq!(answer, Ok(()));
    assert!(out.contains(&Output::Blinker(BlinkerCommand::Start)));
    assert!(out
        .iter()
        .any(|o| matches!(o, Output::Robot(RobotRequest::Act(_)))));
    let run = &h.sup.state().run;
    assert_eq!(run.phase, Phase::Cleaning);
    assert_eq!(run.started_by.as_deref(), Some("ada"));
    assert_eq!(run.actions, 1);
    assert_eq!(h.start().0, Err(StartError::AlreadyRunning));
}

#[test]
fn r_temp_ok_start_refused_above_the_threshold() {
    let mut h = Harness::ready();
    h.temperature(25.5);
    assert_eq!(
        h.start().0,
        Err(StartError::Refused(vec![Refusal::TooHot {
            celsius: 25.5,
            max: 25.0,
            virtual_thermometer: false,
        }]))
    );
    h.temperature(25.0);
    assert_eq!(h.start().0, Ok(()), "at the threshold is not above it");
}

#[test]
fn r_temp_ok_a_repeated_reading_is_taken_with_its_own_time() {
    let mut h = Harness::ready();
    h.temperature(30.0);
    assert!(h.start().0.is_err(), "30 °C is too hot");
    let stale = h.cfg.stale_after_ms;
    // 21 again and again, each a fresh fact: the last one keeps the reading fresh.
    for _ in 0..5 {
        h.advance(stale / 2);
        h.time_of_day(9 * 3600 + 30 * 60);
        h.temperature(21.0);
    }
    assert_eq!(h.sup.state().conditions.temperature, Some(21.0));
    h.sonar(Sonar::Start, -1);
    assert_eq!(h.start().0, Ok(()));
}

#[test]
fn r_time_ok_a_time_set_again_is_taken_with_its_own_time() {
    let mut h = Harness::ready();
    h.time_of_day(10 * 3600);
    h.advance(1000);
    h.time_of_day(10 * 3600 + 30 * 60);
    h.advance(1000);
    h.time_of_day(10 * 3600);
    assert_eq!(
        h.sup.state().conditions.time,
        Some(TimeOfDay::hm(10, 0)),
        "the time set again, not the one before plus the clock"
    );
    h.advance(2000);
    assert_eq!(
        h.sup.state().conditions.time,
        TimeOfDay::from_seconds(10 * 3600 + 2)
    );
}

#[test]
fn r_temp_ko_a_run_ends_when_it_gets_too_hot() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    let out = h.temperature(26.0);
    assert_eq!(h.end_reason(), Some(EndReason::TooHot { celsius: 26.0 }));
    assert!(asks_alarm(&out) && stops_blinking(&out));
    assert_eq!(h.sup.state().run.phase, Phase::Ended);
    assert_eq!(h.saved_maps(), 0);
}

#[test]
fn r_time_ok_start_refused_outside_the_window() {
    let mut h = Harness::ready();
    h.time_of_day(11 * 3600);
    assert_eq!(
        h.start().0,
        Err(StartError::Refused(vec![Refusal::OutOfHours {
            time: TimeOfDay::hm(11, 0),
            from: TimeOfDay::hm(9, 0),
            to: TimeOfDay::hm(11, 0),
            virtual_clock: false,
        }]))
    );
}

#[test]
fn r_time_ko_a_run_ends_when_the_clock_leaves_the_window_between_readings() {
    let mut h = Harness::ready();
    h.time_of_day(11 * 3600 - 2);
    h.start().0.unwrap();
    h.advance(1000);
    assert_eq!(h.end_reason(), None, "10:59:59 is inside");
    // No new reading: the time of day moves on with the clock.
    let out = h.advance(1500);
    assert_eq!(
        h.end_reason(),
        Some(EndReason::OutOfHours {
            time: TimeOfDay::hm(11, 0)
        })
    );
    assert!(asks_alarm(&out) && stops_blinking(&out));
}

#[test]
fn unknown_is_not_ok_a_run_ends_when_a_sensor_goes_quiet() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    h.now += ms(config().stale_after_ms / 2);
    h.time_of_day(9 * 3600 + 40 * 60);
    h.advance(config().stale_after_ms / 2 + 1);
    assert_eq!(
        h.end_reason(),
        Some(EndReason::SensorLost {
            sensor: "thermometer".into()
        })
    );
}

#[test]
fn r_stop_ends_the_run_stops_the_robot_and_the_lamp() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    let out = h.send(Input::Stop { by: "bob".into() });
    assert!(out.contains(&Output::Answer(Answer::Stop(Ok(())))));
    assert!(asks_alarm(&out) && stops_blinking(&out));
    assert_eq!(
        h.end_reason(),
        Some(EndReason::Stopped { by: "bob".into() })
    );
    let again = h.send(Input::Stop { by: "bob".into() });
    assert!(again.contains(&Output::Answer(Answer::Stop(Err(StopError::NotRunning)))));
    // The robot's report of the action under way, arriving after STOP, changes nothing.
    let late = h.send(Input::Robot(RobotEvent::Done(Action::Forward)));
    assert!(late.is_empty(), "{late:?}");
}

#[test]
fn r_end_a_completed_run_confirmed_by_sonar2_saves_the_map() {
    let mut h = Harness::ready();
    let (_, out) = h.start();
    h.drive(out, &[]);
    assert_eq!(h.end_reason(), None, "waiting for sonar2");
    assert_eq!(h.saved_maps(), 0);
    let out = h.sonar(Sonar::End, 0);
    assert_eq!(h.end_reason(), Some(EndReason::Completed));
    let saved = out.iter().find_map(|o| match o {
        Output::SaveMap(map) => Some(map.clone()),
        _ => None,
    });
    let saved = saved.expect("R-Map: the completed run's map is saved");
    assert_eq!(saved.count(Tile::Obstacle), 0);
    assert!(!asks_alarm(&out), "the robot stands still at the end-point");
    assert!(stops_blinking(&out));
    h.send(Input::MapSaved(Ok(PathBuf::from("maps/map-3x2.map"))));
    assert!(h
        .sup
        .state()
        .events
        .iter()
        .any(|e| e.text.contains("map saved")));
}

#[test]
fn r_end_sonar2_seen_just_before_completion_confirms_it() {
    let mut h = Harness::ready_with(CleaningConfig {
        end_confirm_ms: 60_000,
        ..config()
    });
    let (_, out) = h.start();
    h.sonar(Sonar::End, 1);
    h.drive(out, &[]);
    assert_eq!(h.end_reason(), Some(EndReason::Completed));
    assert_eq!(h.saved_maps(), 1);
}

#[test]
fn r_map_an_end_sonar2_does_not_confirm_saves_nothing() {
    let mut h = Harness::ready();
    let (_, out) = h.start();
    h.drive(out, &[]);
    h.sonar(Sonar::End, 9); // too far to count
    h.advance(config().end_confirm_ms - 1);
    assert_eq!(h.end_reason(), None);
    let out = h.advance(1);
    assert_eq!(h.end_reason(), Some(EndReason::NotConfirmed));
    assert!(stops_blinking(&out));
    assert_eq!(h.saved_maps(), 0);
}

#[test]
fn r_map_a_stopped_run_saves_nothing_and_r_obstacle_an_unreachable_end_is_reported() {
    let mut h = Harness::ready();
    let (_, out) = h.start();
    h.send(Input::Stop { by: "bob".into() });
    h.drive(out, &[]);
    assert_eq!(h.saved_maps(), 0);

    // A bar across the middle column: the end-point cannot be reached.
    let mut h = Harness::ready();
    let (_, out) = h.start();
    let bumps = h.drive(out, &[shared::Pos::new(1, 0), shared::Pos::new(1, 1)]);
    assert_eq!(h.end_reason(), Some(EndReason::EndUnreachable));
    assert_eq!(h.saved_maps(), 0);
    // Each blocked move counts once in the run, for the history.
    assert!(bumps >= 2, "{bumps}");
    assert_eq!(h.sup.state().run.bumps, bumps);
}

#[test]
fn a_lost_robot_link_ends_the_run_and_refuses_start() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    h.send(Input::Robot(RobotEvent::Disconnected {
        reason: "reset".into(),
    }));
    assert_eq!(
        h.end_reason(),
        Some(EndReason::RobotLinkLost {
            reason: "reset".into()
        })
    );
    assert!(!h.sup.state().conditions.robot_connected);
    assert_eq!(
        h.start().0,
        Err(StartError::Refused(vec![Refusal::RobotUnreachable]))
    );
}

#[test]
fn shutdown_ends_a_run_and_stops_the_robot() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    let out = h.send(Input::Shutdown);
    assert_eq!(h.end_reason(), Some(EndReason::Shutdown));
    assert!(asks_alarm(&out) && stops_blinking(&out));
}

#[test]
fn a_corrupt_saved_map_is_reported_and_the_run_starts_empty() {
    let mut h = Harness::ready();
    let out = h.send(Input::Start {
        by: "ada".into(),
        saved: Loaded::Corrupt {
            problem: "line 2: bad tile".into(),
            moved_to: Some(PathBuf::from("maps/map-3x2.map.corrupt-1")),
        },
    });
    assert!(out.contains(&Output::Answer(Answer::Start(Ok(())))));
    assert!(h
        .sup
        .state()
        .events
        .iter()
        .any(|e| e.level == Level::Warning && e.text.contains("corrupt-1")));
}

#[test]
fn the_lamp_is_published_as_it_changes() {
    let mut h = Harness::new();
    h.send(Input::Lamp { on: true });
    assert!(h.sup.state().lamp_on);
    h.send(Input::Lamp { on: false });
    assert!(!h.sup.state().lamp_on);
}

/// The action the robot was last asked for.
fn asked(out: &[Output]) -> Option<Action> {
    out.iter().rev().find_map(|o| match o {
        Output::Robot(RobotRequest::Act(a)) => Some(*a),
        _ => None,
    })
}

#[test]
fn r_stop_during_a_turn_leaves_the_pose_facing_where_the_turn_goes() {
    let mut h = Harness::ready();
    let (answer, mut out) = h.start();
    answer.unwrap();
    let turn = loop {
        match asked(&out).expect("the run asks for actions") {
            turn @ (Action::TurnLeft | Action::TurnRight) => break turn,
            action => {
                h.now += ms(300);
                out = h.send(Input::Robot(RobotEvent::Done(action)));
            }
        }
    };
    let before = h.sup.state().pose;
    h.send(Input::Stop { by: "bob".into() });
    let after = before.after(turn, 3, 2).unwrap();
    assert_eq!(
        h.sup.state().pose,
        after,
        "the turn under way is not undone"
    );
    // The turn's report, once the robot has finished it, changes nothing more.
    h.now += ms(300);
    h.send(Input::Robot(RobotEvent::Done(turn)));
    assert_eq!(h.sup.state().pose, after);
}

#[test]
fn r_start_a_new_run_shows_the_robot_on_the_start_tile_at_once() {
    let mut h = Harness::ready();
    let (answer, out) = h.start();
    answer.unwrap();
    let start = h.sup.state().pose;
    h.now += ms(300);
    let out = h.send(Input::Robot(RobotEvent::Done(asked(&out).unwrap())));
    h.now += ms(300);
    h.send(Input::Robot(RobotEvent::Done(asked(&out).unwrap())));
    assert_ne!(h.sup.state().pose, start, "the robot has moved on");
    h.send(Input::Stop { by: "bob".into() });
    h.sonar(Sonar::Start, -1);
    h.start().0.unwrap();
    assert_eq!(h.sup.state().pose, start);
}

#[test]
fn events_carry_the_wall_clock_time_they_happened_at() {
    // At a time scale of 4, eight simulated seconds are two real ones.
    let mut sup = Supervisor::new(
        config(),
        Setup {
            wall: WallTime {
                origin_ms: WALL_ORIGIN_MS,
                scale: 4.0,
            },
            ..setup()
        },
    )
    .unwrap();
    let out = sup.handle(ms(8_000), Input::Robot(RobotEvent::Connected));
    let entries: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Output::Update(Update::Event { entry }) => Some(entry),
            _ => None,
        })
        .collect();
    assert!(!entries.is_empty(), "{out:?}");
    for entry in entries {
        assert_eq!(entry.at_ms, 8_000);
        assert_eq!(entry.wall_ms, WALL_ORIGIN_MS + 2_000);
    }
}

#[test]
fn a_history_that_drops_records_is_said_in_the_event_log_and_the_cleaning_goes_on() {
    use super::HistoryNews;
    let mut h = Harness::ready();
    h.start().0.unwrap();
    h.send(Input::History(HistoryNews::Dropping {
        why: "cannot write: disk I/O error".into(),
    }));
    let last = h.sup.state().events.last().unwrap().clone();
    assert_eq!(last.level, Level::Warning);
    assert!(last.text.contains("disk I/O error"), "{}", last.text);
    assert!(last.text.contains("the cleaning goes on"), "{}", last.text);
    assert_eq!(h.sup.state().run.phase, Phase::Cleaning);
    h.send(Input::History(HistoryNews::Writing { lost: 12 }));
    let last = h.sup.state().events.last().unwrap().clone();
    assert_eq!(last.level, Level::Info);
    assert!(last.text.contains("12 records were lost"), "{}", last.text);
}

#[test]
fn r_end_a_sonar2_reading_that_puts_the_robot_a_tile_short_confirms_nothing() {
    let mut h = Harness::ready_with(CleaningConfig {
        width: 8,
        height: 8,
        stale_after_ms: 3_600_000,
        ..config()
    });
    let (_, out) = h.start();
    h.drive(out, &[]);
    assert_eq!(h.end_reason(), None, "waiting for sonar2");
    // trunc(24 − x) = 3: x in (20, 21], tile 6, one short, though within the sonar distance.
    h.sonar(Sonar::End, 3);
    h.advance(config().end_confirm_ms);
    assert_eq!(h.end_reason(), Some(EndReason::NotConfirmed));
    assert_eq!(h.saved_maps(), 0);
}

#[test]
fn r_map_a_run_unsure_of_the_robots_place_keeps_the_map_saved_before() {
    let unsure = |h: &mut Harness, n| {
        for _ in 0..n {
            h.send(Input::Robot(RobotEvent::Effort {
                commands: 6,
                unsure: Some(super::Unsure::BudgetSpent),
            }));
        }
    };
    // Two doubts in a short run, from a saved map: too few to count.
    let mut h = Harness::ready();
    let (_, out) = h.start_from(Loaded::Map(TileMap::new(3, 2).unwrap()));
    unsure(&mut h, 2);
    h.drive(out, &[]);
    h.sonar(Sonar::End, 0);
    assert_eq!(h.saved_maps(), 1);
    // Three: the saved map stays.
    let mut h = Harness::ready();
    let (_, out) = h.start_from(Loaded::Map(TileMap::new(3, 2).unwrap()));
    unsure(&mut h, 3);
    h.drive(out, &[]);
    h.sonar(Sonar::End, 0);
    assert_eq!(h.end_reason(), Some(EndReason::Completed));
    assert_eq!(h.saved_maps(), 0, "an unsure map replaces nothing");
    let run = &h.sup.state().run;
    assert_eq!((run.unsure, run.commands), (3, 18));
    assert!(h
        .sup
        .state()
        .events
        .iter()
        .any(|e| e.text.contains("map not saved")));
    // With no map saved before, it is saved all the same, and said.
    let mut h = Harness::ready();
    let (_, out) = h.start();
    unsure(&mut h, 3);
    h.drive(out, &[]);
    h.sonar(Sonar::End, 0);
    assert_eq!(h.saved_maps(), 1);
    assert!(h
        .sup
        .state()
        .events
        .iter()
        .any(|e| e.text.contains("the map is saved, as there was none")));
}

#[test]
fn r_stop_a_robot_that_does_not_move_ends_the_run_safely_and_saves_nothing() {
    let mut h = Harness::ready();
    h.start().0.unwrap();
    let out = h.send(Input::Robot(RobotEvent::Stalled));
    assert_eq!(h.end_reason(), Some(EndReason::RobotNotMoving));
    assert!(asks_alarm(&out) && stops_blinking(&out));
    assert_eq!(h.saved_maps(), 0);
}

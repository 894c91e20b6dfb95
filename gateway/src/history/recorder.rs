//! The app's side of the history, pure: each published batch of updates becomes the records
//! to keep.

use super::{FinishedRun, Record};
use crate::clock::WallTime;
use shared::state::{Phase, State, Update};
use shared::Pose;
use std::time::Duration;

/// Turns the app's published updates into records. Pure: it sees each batch of updates with
/// the state after them, and the clock's wall time at its zero, to stamp the run.
#[derive(Debug)]
pub struct Recorder {
    wall: WallTime,
    /// Where the robot stood last, so a run's path starts where the run does.
    pose: Pose,
    /// The path of the run going.
    path: Option<Vec<Pose>>,
    /// How much of it has gone out in [`Record::RunMoved`].
    sent: usize,
}

impl Recorder {
    pub fn new(wall: WallTime, initial: &State) -> Recorder {
        Recorder {
            wall,
            pose: initial.pose,
            path: None,
            sent: 0,
        }
    }

    /// The wall-clock time of gateway time `at_ms`.
    fn wall_ms(&self, at_ms: u64) -> u64 {
        self.wall.ms_at(Duration::from_millis(at_ms))
    }

    /// The records for one batch of `updates`, after which the state is `state`. A run's end
    /// goes last, so the event that says why it ended still belongs to it.
    pub fn record<'a>(
        &mut self,
        updates: impl IntoIterator<Item = &'a Update>,
        state: &State,
    ) -> Vec<Record> {
        let mut records = Vec::new();
        let mut ended = None;
        for update in updates {
            match update {
                Update::Pose { pose } => {
                    self.pose = *pose;
                    if let Some(path) = &mut self.path {
                        if path.last() != Some(pose) {
                            path.push(*pose);
                        }
                    }
                }
                Update::Run { run } if run.phase == Phase::Cleaning && self.path.is_none() => {
                    self.path = Some(vec![self.pose]);
                    self.sent = 0;
                    records.push(Record::RunStarted {
                        by: run.started_by.clone().unwrap_or_default(),
                        wall_ms: self.wall_ms(run.started_at_ms.unwrap_or_default()),
                    });
                }
                Update::Run { run } if run.phase == Phase::Ended => {
                    if let (Some(path), Some(reason)) = (self.path.take(), run.reason.clone()) {
                        let started = run.started_at_ms.unwrap_or_default();
                        let ended_at = run.ended_at_ms.unwrap_or(started);
                        let (cleaned, reachable) = state.progress();
                        ended = Some(Record::RunEnded(Box::new(FinishedRun {
                            started_by: run.started_by.clone().unwrap_or_default(),
                            started_ms: self.wall_ms(started),
                            ended_ms: self.wall_ms(ended_at),
                            reason,
                            actions: run.actions,
                            bumps: run.bumps,
                            tiles_cleaned: u32::try_from(cleaned).unwrap_or(u32::MAX),
                            tiles_reachable: u32::try_from(reachable).unwrap_or(u32::MAX),
                            duration_ms: ended_at.saturating_sub(started),
                            map: state.map.clone(),
                            path,
                        })));
                    }
                }
                Update::Event { entry } => records.push(Record::Event(entry.clone())),
                _ => {}
            }
        }
        if let Some(path) = &self.path {
            let new = path.len() - self.sent.min(path.len());
            if new >= MOVED_AT_LEAST.max(path.len() / 8) {
                records.push(Record::RunMoved {
                    poses: path[self.sent..].to_vec(),
                });
                self.sent = path.len();
            }
        }
        records.extend(ended);
        records
    }
}

/// The fewest new poses a [`Record::RunMoved`] carries; at least an eighth of the path so far,
/// so a long path is rewritten a few dozen times, not once per chunk.
const MOVED_AT_LEAST: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use shared::state::{EndReason, Level, LogEntry, Run, Settings};
    use shared::{Heading, Pos, TileMap, TimeOfDay};

    fn idle() -> State {
        let settings = Settings {
            width: 3,
            height: 2,
            max_temperature: 25.0,
            window_start: TimeOfDay::hm(9, 0),
            window_end: TimeOfDay::hm(11, 0),
            sonar_distance: 5,
            lamp_period_ms: 1000,
            start_sonar: "sonar1".into(),
            virtual_clock: true,
            virtual_thermometer: true,
        };
        State::idle(TileMap::new(3, 2).unwrap(), settings)
    }

    fn run(phase: Phase, at: u64, reason: Option<EndReason>) -> Update {
        Update::Run {
            run: Run {
                phase,
                started_by: Some("ada".into()),
                started_at_ms: Some(1000),
                ended_at_ms: (phase == Phase::Ended).then_some(at),
                reason,
                actions: 4,
                bumps: 1,
                commands: 5,
                unsure: 0,
            },
        }
    }

    fn event(at_ms: u64, text: &str) -> Update {
        Update::Event {
            entry: LogEntry {
                at_ms,
                wall_ms: 0,
                level: Level::Info,
                text: text.into(),
            },
        }
    }

    #[test]
    fn a_run_is_recorded_from_its_start_pose_to_its_end_after_its_last_event() {
        let mut state = idle();
        // Twice as fast as real time, from a wall clock at 1 000 000 ms.
        let mut recorder = Recorder::new(
            WallTime {
                origin_ms: 1_000_000,
                scale: 2.0,
            },
            &state,
        );
        let start = [run(Phase::Cleaning, 1000, None), event(1000, "started")];
        for u in &start {
            state.apply(u, 10);
        }
        let records = recorder.record(&start, &state);
        assert_eq!(
            records[0],
            Record::RunStarted {
                by: "ada".into(),
                wall_ms: 1_000_500
            }
        );
        assert!(matches!(&records[1], Record::Event(e) if e.text == "started"));

        let east = Pose::new(0, 0, Heading::East);
        let moved = Pose::new(1, 0, Heading::East);
        let steps = [
            Update::Pose { pose: east },
            Update::Tile {
                pos: Pos::new(1, 0),
                tile: shared::Tile::Cleaned,
            },
            Update::Pose { pose: moved },
        ];
        for u in &steps {
            state.apply(u, 10);
        }
        assert!(recorder.record(&steps, &state).is_empty());

        let end = [
            run(
                Phase::Ended,
                5000,
                Some(EndReason::Stopped { by: "bo".into() }),
            ),
            event(5000, "cleaning ended"),
        ];
        for u in &end {
            state.apply(u, 10);
        }
        let records = recorder.record(&end, &state);
        assert!(matches!(&records[0], Record::Event(e) if e.text == "cleaning ended"));
        let Record::RunEnded(finished) = &records[1] else {
            panic!("the run's end comes last: {records:?}");
        };
        assert_eq!(finished.started_ms, 1_000_500);
        assert_eq!(finished.ended_ms, 1_002_500);
        assert_eq!(finished.duration_ms, 4000);
        assert_eq!((finished.actions, finished.bumps), (4, 1));
        assert_eq!((finished.tiles_cleaned, finished.tiles_reachable), (1, 6));
        assert_eq!(
            finished.path,
            [Pose::new(0, 0, Heading::North), east, moved]
        );
        assert_eq!(finished.map, state.map);
    }

    #[test]
    fn a_run_going_sends_its_path_in_chunks() {
        let mut state = idle();
        let mut recorder = Recorder::new(
            WallTime {
                origin_ms: 0,
                scale: 1.0,
            },
            &state,
        );
        let start = [run(Phase::Cleaning, 1000, None)];
        state.apply(&start[0], 10);
        recorder.record(&start, &state);
        let mut moved = Vec::new();
        for i in 0..100u16 {
            let pose = Update::Pose {
                pose: Pose::new(i % 3, 0, Heading::ALL[usize::from(i) % 4]),
            };
            state.apply(&pose, 10);
            for record in recorder.record([&pose], &state) {
                if let Record::RunMoved { poses } = record {
                    moved.push(poses);
                }
            }
        }
        assert_eq!(moved.len(), 3, "{moved:?}");
        assert_eq!(moved[0].len(), MOVED_AT_LEAST);
        assert_eq!(
            moved[0][0],
            Pose::new(0, 0, Heading::North),
            "from the start pose"
        );
        let sent: usize = moved.iter().map(Vec::len).sum();
        assert_eq!(sent, 96);
        // The end carries the whole path, whatever went out before.
        let end = [run(Phase::Ended, 5000, Some(EndReason::Completed))];
        state.apply(&end[0], 10);
        let records = recorder.record(&end, &state);
        let Some(Record::RunEnded(finished)) = records.last() else {
            panic!("{records:?}");
        };
        // The start pose, then 99: the first update repeats the start pose and is not a step.
        assert_eq!(finished.path.len(), 100);
    }
}

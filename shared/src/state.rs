//! The state the gateway publishes, and the updates that keep a copy of it current.
//!
//! One type, three views: the WebSocket sends a [`State`] snapshot and then [`Update`]s, the
//! REST API answers with parts of it, and the MQTT state topic carries it for other consumers.
//! The browser decodes the same types, so both ends agree by construction.

use crate::geom::{Pos, Pose};
use crate::map::{Tile, TileMap};
use crate::pose::Estimate;
use crate::time::TimeOfDay;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Everything a console shows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// The learned map of the current or last run.
    pub map: TileMap,
    /// Where the robot is, as far as the cleaner knows.
    pub pose: Pose,
    /// Where the robot's centre is believed to be in floor units, and how sure the gateway is;
    /// `None` before a run has begun or when pose correction is off.
    pub estimate: Option<Estimate>,
    /// The tiles the cleaner plans to drive over next.
    pub planned: Vec<Pos>,
    pub run: Run,
    pub conditions: Conditions,
    pub settings: Settings,
    /// Whether the lamp is lit right now (it blinks while cleaning).
    pub lamp_on: bool,
    /// The most recent events, oldest first.
    pub events: Vec<LogEntry>,
    /// How the Hue bridge is doing; `None` when no bridge is configured.
    #[serde(default)]
    pub lamp_health: Option<LampHealth>,
}

/// How the Hue bridge that blinks the lamp is doing: a lamp can fail to go off, and the user
/// must be able to see that.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LampHealth {
    /// The bridge's address (never its credential).
    pub bridge: String,
    /// Whether the bridge took the last request (false until it has taken one).
    pub ok: bool,
    /// Gateway time (ms) when the bridge last confirmed a state.
    pub last_success_ms: Option<u64>,
    /// The last failure, in words ("connection refused"), and when (gateway ms).
    pub last_error: Option<String>,
    pub last_error_ms: Option<u64>,
}

/// The cleaning run: going, or how the last one ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub phase: Phase,
    /// Who started the current or last run.
    pub started_by: Option<String>,
    /// Gateway time (ms) when it started and ended.
    pub started_at_ms: Option<u64>,
    pub ended_at_ms: Option<u64>,
    /// Why it ended, once it has.
    pub reason: Option<EndReason>,
    /// Actions sent to the robot in this run.
    pub actions: u64,
    /// Forward moves that were blocked in this run.
    #[serde(default)]
    pub bumps: u64,
    /// Commands sent to the robot in this run: the actions' own and every correction.
    #[serde(default)]
    pub commands: u64,
    /// Actions that ended with the robot's place in doubt (a touch that met no wall, a
    /// correction blocked or out of commands).
    #[serde(default)]
    pub unsure: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No run yet since the gateway started.
    Idle,
    Cleaning,
    /// The last run has ended; `Run::reason` says why.
    Ended,
}

/// Why a run ended. Every end has one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EndReason {
    /// Everything reachable is clean and sonar2 confirmed the robot on the end-point (R-End).
    Completed,
    /// The cleaner finished, but sonar2 did not see the robot at the end-point in time: the
    /// robot is not where the cleaner believes, so the learned map is not saved (R-Map).
    NotConfirmed,
    /// An operator pressed STOP (R-Stop).
    Stopped { by: String },
    /// The temperature rose above the threshold (R-TempKo).
    TooHot { celsius: f64 },
    /// The time left the working window (R-TimeKo).
    OutOfHours { time: TimeOfDay },
    /// A sensor went quiet for longer than its staleness limit: unknown is not OK.
    SensorLost { sensor: String },
    /// The end-point cannot be reached past the obstacles (R-Obstacle).
    EndUnreachable,
    /// The TCP link to the robot dropped.
    RobotLinkLost { reason: String },
    /// The robot did not move when told to (a page that stopped rendering, a stuck robot):
    /// nothing it reported could be trusted, so the map is not saved.
    RobotNotMoving,
    /// The gateway is shutting down.
    Shutdown,
}

/// A sentence for people: the gateway's log and the console say the same.
impl fmt::Display for EndReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EndReason::Completed => f.write_str("finished: everything reachable is clean"),
            EndReason::NotConfirmed => {
                f.write_str("end not confirmed: sonar2 did not see the robot at the end-point")
            }
            EndReason::Stopped { by } => write!(f, "stopped by {by}"),
            EndReason::TooHot { celsius } => write!(f, "too hot: {celsius:.1} °C"),
            EndReason::OutOfHours { time } => write!(f, "out of hours at {time}"),
            EndReason::SensorLost { sensor } => write!(f, "the {sensor} stopped reporting"),
            EndReason::EndUnreachable => f.write_str("the end-point cannot be reached"),
            EndReason::RobotLinkLost { reason } => write!(f, "robot link lost: {reason}"),
            EndReason::RobotNotMoving => f.write_str("the robot does not move"),
            EndReason::Shutdown => f.write_str("gateway shutting down"),
        }
    }
}

/// What START needs, each with whether it holds now.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conditions {
    /// The last temperature, if it is fresh.
    pub temperature: Option<f64>,
    pub temperature_ok: bool,
    /// The last time of day, if it is fresh.
    pub time: Option<TimeOfDay>,
    pub time_ok: bool,
    /// sonar1 has seen the robot within the start distance recently.
    pub at_start: bool,
    pub robot_connected: bool,
}

impl Conditions {
    /// Every reason START would be refused now; empty when it would be accepted.
    pub fn refusals(&self, settings: &Settings) -> Vec<Refusal> {
        let mut why = Vec::new();
        match self.temperature {
            None => why.push(Refusal::TemperatureUnknown),
            Some(c) if !self.temperature_ok => why.push(Refusal::TooHot {
                celsius: c,
                max: settings.max_temperature,
                virtual_thermometer: settings.virtual_thermometer,
            }),
            Some(_) => {}
        }
        match &self.time {
            None => why.push(Refusal::TimeUnknown),
            Some(t) if !self.time_ok => why.push(Refusal::OutOfHours {
                time: *t,
                from: settings.window_start,
                to: settings.window_end,
                virtual_clock: settings.virtual_clock,
            }),
            Some(_) => {}
        }
        if !self.robot_connected {
            why.push(Refusal::RobotUnreachable);
        } else if !self.at_start {
            why.push(Refusal::NotAtStart {
                sonar: settings.start_sonar.clone(),
                distance: settings.sonar_distance,
            });
        }
        why
    }
}

/// Why START was refused (R-Start, R-TempOk, R-TimeOk).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Refusal {
    TemperatureUnknown,
    TooHot {
        celsius: f64,
        max: f64,
        /// The gateway's virtual thermometer reads it.
        #[serde(default)]
        virtual_thermometer: bool,
    },
    TimeUnknown,
    OutOfHours {
        time: TimeOfDay,
        from: TimeOfDay,
        to: TimeOfDay,
        /// The gateway's virtual clock tells the time.
        #[serde(default)]
        virtual_clock: bool,
    },
    /// sonar1 (named `sonar` in this room) has not seen the robot within this distance
    /// recently.
    NotAtStart {
        sonar: String,
        distance: i64,
    },
    RobotUnreachable,
}

/// One reason, as a clause of the sentence [`Refusals`] makes.
impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::TemperatureUnknown => f.write_str("the temperature is unknown"),
            Refusal::TooHot {
                celsius,
                max,
                virtual_thermometer,
            } => {
                write!(f, "too hot: {celsius:.1} °C is above {max:.1} °C")?;
                if *virtual_thermometer {
                    write!(
                        f,
                        " (`ddr sensor temperature {max:.1}` sets the virtual thermometer)"
                    )?;
                }
                Ok(())
            }
            Refusal::TimeUnknown => f.write_str("the time is unknown"),
            Refusal::OutOfHours {
                time,
                from,
                to,
                virtual_clock,
            } => {
                write!(f, "{time} is outside the working hours {from}–{to}")?;
                if *virtual_clock {
                    write!(f, " (`ddr sensor time {from}` sets the virtual clock)")?;
                }
                Ok(())
            }
            Refusal::NotAtStart { sonar, distance } => write!(
                f,
                "{sonar} does not see the robot at the start-point (within {distance})"
            ),
            Refusal::RobotUnreachable => f.write_str("the robot is not connected"),
        }
    }
}

/// Every reason START is refused for, joined into one clause list ("a; b; c"), the same in the
/// gateway's errors, its log and the console.
#[derive(Clone, Copy, Debug)]
pub struct Refusals<'a>(pub &'a [Refusal]);

impl fmt::Display for Refusals<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, refusal) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{refusal}")?;
        }
        Ok(())
    }
}

/// The settings a console shows beside the conditions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub width: u16,
    pub height: u16,
    pub max_temperature: f64,
    /// The working window; a start after the end runs across midnight.
    pub window_start: TimeOfDay,
    pub window_end: TimeOfDay,
    pub sonar_distance: i64,
    pub lamp_period_ms: u64,
    /// The name sonar1 reports with, as configured, so a refusal names the sonar the user knows.
    pub start_sonar: String,
    /// The time of day and the temperature come from the gateway's virtual sensors, which
    /// `ddr sensor` can set: a refusal then says how.
    pub virtual_clock: bool,
    pub virtual_thermometer: bool,
}

/// One line of the event log.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogEntry {
    /// Gateway time in milliseconds.
    pub at_ms: u64,
    /// The wall-clock time it happened at, in milliseconds since the Unix epoch (0: unknown).
    #[serde(default)]
    pub wall_ms: u64,
    pub level: Level,
    pub text: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    Info,
    Warning,
}

/// A change to the [`State`], in the order it happened. The whole state travels as a
/// [`ServerMessage::Snapshot`](crate::api::ServerMessage::Snapshot), never as an update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Update {
    /// A new run began with this map (all `0` but the saved obstacles and the start).
    Map {
        map: TileMap,
    },
    Tile {
        pos: Pos,
        tile: Tile,
    },
    Pose {
        pose: Pose,
    },
    Estimate {
        estimate: Estimate,
    },
    Planned {
        tiles: Vec<Pos>,
    },
    Run {
        run: Run,
    },
    Conditions {
        conditions: Conditions,
    },
    Lamp {
        on: bool,
    },
    Event {
        entry: LogEntry,
    },
    LampHealth {
        health: LampHealth,
    },
}

impl State {
    /// The state before any run and before any sensor or the robot has been heard from.
    pub fn idle(map: TileMap, settings: Settings) -> State {
        State {
            pose: Pose {
                pos: map.start(),
                heading: crate::Heading::North,
            },
            map,
            estimate: None,
            planned: Vec::new(),
            run: Run {
                phase: Phase::Idle,
                started_by: None,
                started_at_ms: None,
                ended_at_ms: None,
                reason: None,
                actions: 0,
                bumps: 0,
                commands: 0,
                unsure: 0,
            },
            conditions: Conditions {
                temperature: None,
                temperature_ok: false,
                time: None,
                time_ok: false,
                at_start: false,
                robot_connected: false,
            },
            settings,
            lamp_on: false,
            events: Vec::new(),
            lamp_health: None,
        }
    }

    /// Applies an update, as a console does to its copy.
    pub fn apply(&mut self, update: &Update, max_events: usize) {
        match update {
            Update::Map { map } => self.map = map.clone(),
            Update::Tile { pos, tile } => {
                self.map.set(*pos, *tile);
            }
            Update::Pose { pose } => self.pose = *pose,
            Update::Estimate { estimate } => self.estimate = Some(*estimate),
            Update::Planned { tiles } => self.planned = tiles.clone(),
            Update::Run { run } => self.run = run.clone(),
            Update::Conditions { conditions } => self.conditions = conditions.clone(),
            Update::Lamp { on } => self.lamp_on = *on,
            Update::LampHealth { health } => self.lamp_health = Some(health.clone()),
            Update::Event { entry } => {
                self.events.push(entry.clone());
                if self.events.len() > max_events {
                    let extra = self.events.len() - max_events;
                    self.events.drain(..extra);
                }
            }
        }
    }

    /// Cleaned tiles, and the tiles known to be reachable so far (cleaned or not yet cleaned
    /// but not cut off by known obstacles), for a progress bar.
    pub fn progress(&self) -> (usize, usize) {
        let cleaned = self.map.count(Tile::Cleaned);
        let reachable = reachable_so_far(&self.map);
        (cleaned, reachable.max(cleaned))
    }
}

/// Tiles reachable from the start over tiles not known to be blocked.
fn reachable_so_far(map: &TileMap) -> usize {
    let mut seen = vec![false; map.len()];
    let mut stack = vec![map.start()];
    seen[0] = true;
    let mut count = 0;
    while let Some(pos) = stack.pop() {
        count += 1;
        for h in crate::Heading::ALL {
            if let Some(next) = map.neighbor(pos, h) {
                let i = map.index(next);
                let free = map.get(next).is_some_and(|t| !t.is_blocked());
                if !seen[i] && free {
                    seen[i] = true;
                    stack.push(next);
                }
            }
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        Settings {
            width: 4,
            height: 4,
            max_temperature: 25.0,
            window_start: TimeOfDay::hm(9, 0),
            window_end: TimeOfDay::hm(11, 0),
            sonar_distance: 5,
            lamp_period_ms: 1000,
            start_sonar: "sonar-1".to_owned(),
            virtual_clock: false,
            virtual_thermometer: false,
        }
    }

    #[test]
    fn refusals_list_every_reason() {
        let c = Conditions {
            temperature: Some(30.0),
            temperature_ok: false,
            time: None,
            time_ok: false,
            at_start: false,
            robot_connected: true,
        };
        let why = c.refusals(&settings());
        assert_eq!(
            why,
            vec![
                Refusal::TooHot {
                    celsius: 30.0,
                    max: 25.0,
                    virtual_thermometer: false,
                },
                Refusal::TimeUnknown,
                Refusal::NotAtStart {
                    sonar: "sonar-1".to_owned(),
                    distance: 5
                }
            ]
        );
        let json = serde_json::to_string(&why[0]).unwrap();
        assert_eq!(
            json,
            r#"{"kind":"too_hot","celsius":30.0,"max":25.0,"virtual_thermometer":false}"#
        );
    }

    #[test]
    fn refusals_name_the_configured_sonar_and_say_how_to_set_the_virtual_sensors() {
        let c = Conditions {
            temperature: Some(30.0),
            temperature_ok: false,
            time: Some(TimeOfDay::hm(12, 0)),
            time_ok: false,
            at_start: false,
            robot_connected: true,
        };
        let real = Refusals(&c.refusals(&settings())).to_string();
        assert!(real.contains("sonar-1 does not see the robot"), "{real}");
        assert!(!real.contains("ddr sensor"), "{real}");
        let virtual_sensors = Settings {
            virtual_clock: true,
            virtual_thermometer: true,
            ..settings()
        };
        let told = Refusals(&c.refusals(&virtual_sensors)).to_string();
        assert!(
            told.contains("`ddr sensor time 09:00:00` sets the virtual clock"),
            "{told}"
        );
        assert!(
            told.contains("`ddr sensor temperature 25.0` sets the virtual thermometer"),
            "{told}"
        );
    }

    #[test]
    fn updates_keep_a_copy_current() {
        let mut state = State::idle(TileMap::new(4, 4).unwrap(), settings());
        let mut copy = state.clone();
        state.map.set(Pos::new(1, 0), Tile::Cleaned);
        copy.apply(
            &Update::Tile {
                pos: Pos::new(1, 0),
                tile: Tile::Cleaned,
            },
            10,
        );
        for i in 0..12 {
            copy.apply(
                &Update::Event {
                    entry: LogEntry {
                        at_ms: i,
                        wall_ms: 0,
                        level: Level::Info,
                        text: format!("{i}"),
                    },
                },
                10,
            );
        }
        assert_eq!(copy.map, state.map);
        assert_eq!(copy.events.len(), 10);
        assert_eq!(copy.events[0].at_ms, 2);
        let json = serde_json::to_string(&Update::Lamp { on: true }).unwrap();
        assert_eq!(json, r#"{"type":"lamp","on":true}"#);
        let back: Update = serde_json::from_str(&json).unwrap();
        assert_eq!(back, Update::Lamp { on: true });
        // Progress: 1 cleaned of 16 reachable; a wall of t cuts the right column off.
        copy.map.set(Pos::new(0, 0), Tile::Cleaned);
        assert_eq!(copy.progress(), (2, 16));
        for y in 0..4 {
            copy.map.set(Pos::new(2, y), Tile::Detected);
        }
        assert_eq!(copy.progress(), (2, 8));
    }
}

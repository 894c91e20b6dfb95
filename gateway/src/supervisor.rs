//! The application's decisions as a pure state machine: START and STOP, the conditions, the
//! run's end, and the state everyone sees.
//!
//! No I/O, no clock, no channels: [`Supervisor::handle`] takes the time and one [`Input`] (a
//! command, a sensor reading, a robot event, a tick) and returns what to do as [`Output`]s (ask
//! the robot, tell the blinker, save the map, publish an update, answer a command). The task in
//! [`crate::app`] only moves messages, so every rule here is tested by stepping it by hand.
//!
//! - START is accepted only when the temperature is known and at most the threshold, the time
//!   is inside the window, the robot is connected and sonar1 has seen it within the start
//!   distance recently (R-Start, R-TempOk, R-TimeOk); otherwise it is refused with every reason.
//! - A run ends on STOP (R-Stop), temperature above the threshold (R-TempKo), time outside the
//!   window (R-TimeKo), a sensor gone quiet (unknown is not OK), an unreachable end-point
//!   (R-Obstacle), a lost robot link, or completion at the end-point (R-End). Completion counts
//!   only once sonar2 confirms the robot is there; only then is the map saved (R-Map). A run
//!   whose end sonar2 does not confirm in time ends "end not confirmed" and saves nothing.
//! - Every change of the published [`State`] is an [`Update`], applied here with
//!   [`State::apply`] and emitted, so a console applying the same updates holds the same state.

pub(crate) mod config;
pub(crate) mod messages;

use crate::clock::{millis, WallTime};
pub use config::CleaningConfig;
pub use messages::{
    BlinkerCommand, BridgeHealth, HistoryNews, Loaded, PoseCorrection, Reading, RobotEvent,
    RobotRequest, SensorReading, Sonar, SonarReading, Unsure,
};
use shared::state::{
    Conditions, EndReason, LampHealth, Level, LogEntry, Phase, Refusal, Refusals, Run, Settings,
    State, Update,
};
use shared::{
    Action, Cleaner, Input as CleanerInput, Outcome, Output as CleanerOutput, TileMap, TimeOfDay,
};
use std::path::PathBuf;
use std::time::Duration;

/// Why START was not accepted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error("a run is already going")]
    AlreadyRunning,
    #[error("START refused: {}", Refusals(.0))]
    Refused(Vec<Refusal>),
    #[error("the gateway is shutting down")]
    Unavailable,
}

impl StartError {
    /// Why, in words said once (no "START refused: " in front): what Home Assistant and the
    /// site are told.
    pub fn reason(&self) -> String {
        match self {
            StartError::Refused(why) => Refusals(why).to_string(),
            other => other.to_string(),
        }
    }
}

/// Why STOP was not accepted.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StopError {
    #[error("no run is going")]
    NotRunning,
    #[error("the gateway is shutting down")]
    Unavailable,
}

/// What the supervisor hears.
#[derive(Debug)]
pub enum Input {
    /// START from user `by`, with what the map store holds now.
    Start { by: String, saved: Loaded },
    /// STOP from user `by`.
    Stop { by: String },
    /// A sensor reading.
    Sensor(SensorReading),
    /// The robot link's news.
    Robot(RobotEvent),
    /// The lamp is now lit or dark.
    Lamp { on: bool },
    /// The Hue adapter's latest news of the bridge.
    Bridge(BridgeHealth),
    /// Time has passed: judge the conditions again.
    Tick,
    /// How saving the map went: where it was written, or why not.
    MapSaved(Result<PathBuf, String>),
    /// The gateway is stopping: end a run that is going.
    Shutdown,
    /// The history started or stopped dropping records.
    History(HistoryNews),
}

/// What the supervisor wants done, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// The answer to a START or a STOP.
    Answer(Answer),
    /// Ask the robot link.
    Robot(RobotRequest),
    /// Tell the blinker.
    Blinker(BlinkerCommand),
    /// Save this map (atomically), then report with [`Input::MapSaved`].
    SaveMap(TileMap),
    /// Publish this change of the state (already applied to [`Supervisor::state`]).
    Update(Update),
}

/// The answer to a command.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Start(Result<(), StartError>),
    Stop(Result<(), StopError>),
}

/// Whether a run whose `unsure` actions of `actions` ended unsure of the robot's place (see
/// [`RobotEvent::Effort`]) doubts its own map too much to replace a saved one: at least 3, and
/// more than one action in 20. Such a map may hold a tile the robot was never on, and a saved
/// map is what the next run trusts; a lone doubt in a long run is the relay's noise.
pub(crate) fn doubts_its_map(unsure: u64, actions: u64) -> bool {
    unsure >= 3 && unsure * 20 > actions
}

/// The cost of actions not yet in the published run.
#[derive(Debug, Default)]
struct Effort {
    commands: u64,
    unsure: u64,
}

/// A completed run waiting for sonar2.
#[derive(Debug)]
struct Confirming {
    /// When the cleaner completed.
    since: Duration,
    /// The map to save once confirmed.
    saved: Option<TileMap>,
}

/// The application logic.
#[derive(Debug)]
pub struct Supervisor {
    cfg: CleaningConfig,
    setup: Setup,
    cleaner: Cleaner,
    /// The last temperature and when it arrived.
    temperature: Option<(f64, Duration)>,
    /// The last time of day and when it arrived.
    time: Option<(u32, Duration)>,
    /// The last distance sonar1 reported and when.
    sonar_start: Option<(i64, Duration)>,
    /// When sonar2 last saw the robot within the sonar distance.
    sonar_end_at: Option<Duration>,
    connected: bool,
    confirming: Option<Confirming>,
    /// The Hue adapter's last report, to tell what changed.
    bridge: Option<BridgeHealth>,
    /// What the actions reported since the run last changed cost.
    effort: Effort,
    /// The run under way started from a saved map.
    from_saved_map: bool,
    state: State,
    out: Vec<Output>,
}

/// What the published settings tell beyond the cleaning itself: the rest of the configuration
/// a user sees in the console and in START's refusals.
#[derive(Clone, Debug)]
pub struct Setup {
    pub lamp_period_ms: u64,
    /// The name sonar1 reports with.
    pub start_sonar: String,
    /// The gateway's virtual clock and thermometer run (so `ddr sensor` can set them).
    pub virtual_clock: bool,
    pub virtual_thermometer: bool,
    /// How simulated times read on the wall clock: what stamps each event with the time of
    /// day it happened at.
    pub wall: WallTime,
}

impl Supervisor {
    /// A supervisor for the room `cfg` describes, before anything has been heard.
    pub fn new(cfg: CleaningConfig, setup: Setup) -> Result<Self, shared::map::SizeError> {
        let cleaner = Cleaner::new(usize::from(cfg.width), usize::from(cfg.height))?;
        let settings = Settings {
            width: cfg.width,
            height: cfg.height,
            max_temperature: cfg.max_temperature,
            window_start: cfg.window_start,
            window_end: cfg.window_end,
            sonar_distance: cfg.sonar_distance,
            lamp_period_ms: setup.lamp_period_ms,
            start_sonar: setup.start_sonar.clone(),
            virtual_clock: setup.virtual_clock,
            virtual_thermometer: setup.virtual_thermometer,
        };
        let state = State::idle(cleaner.map().clone(), settings);
        Ok(Supervisor {
            cfg,
            setup,
            cleaner,
            temperature: None,
            time: None,
            sonar_start: None,
            sonar_end_at: None,
            connected: false,
            confirming: None,
            bridge: None,
            effort: Effort::default(),
            from_saved_map: false,
            state,
            out: Vec::new(),
        })
    }

    /// The published state.
    /// The id of the run going, for the logs: when it started, in wall-clock milliseconds.
    pub fn run_id(&self) -> Option<u64> {
        let run = &self.state.run;
        if run.phase != Phase::Cleaning {
            return None;
        }
        Some(
            self.setup
                .wall
                .ms_at(Duration::from_millis(run.started_at_ms?)),
        )
    }

    pub fn state(&self) -> &State {
        &self.state
    }

    /// Whether a run is going (cleaning, or completed and waiting for sonar2).
    pub(crate) fn is_running(&self) -> bool {
        self.cleaner.is_running() || self.confirming.is_some()
    }

    /// The first words of a gateway that has just started.
    pub fn started(&mut self, now: Duration) -> Vec<Output> {
        self.log(now, Level::Info, "gateway started".into());
        self.refresh_conditions(now);
        std::mem::take(&mut self.out)
    }

    /// Handles one input at simulated time `now`.
    pub fn handle(&mut self, now: Duration, input: Input) -> Vec<Output> {
        match input {
            Input::Start { by, saved } => {
                let answer = self.start(now, &by, saved);
                self.out.push(Output::Answer(Answer::Start(answer)));
            }
            Input::Stop { by } => {
                let answer = if self.is_running() {
                    self.end_run(now, EndReason::Stopped { by });
                    Ok(())
                } else {
                    Err(StopError::NotRunning)
                };
                self.out.push(Output::Answer(Answer::Stop(answer)));
            }
            Input::Sensor(reading) => {
                match reading.reading {
                    Reading::Temperature(c) => self.temperature = Some((c, reading.at)),
                    Reading::TimeOfDay(t) => self.time = Some((t, reading.at)),
                }
                self.refresh_conditions(now);
                self.check_run_conditions(now);
            }
            Input::Robot(event) => {
                self.robot_event(now, event);
                self.refresh_conditions(now);
            }
            Input::Lamp { on } => {
                if on != self.state.lamp_on {
                    self.emit(Update::Lamp { on });
                }
            }
            Input::Bridge(report) => self.bridge_report(now, report),
            Input::Tick => {
                self.refresh_conditions(now);
                self.check_run_conditions(now);
            }
            Input::MapSaved(Ok(path)) => {
                self.log(now, Level::Info, format!("map saved to {}", path.display()))
            }
            Input::MapSaved(Err(problem)) => self.log(now, Level::Warning, problem),
            Input::Shutdown => {
                if self.is_running() {
                    self.end_run(now, EndReason::Shutdown);
                }
            }
            Input::History(news) => {
                let level = match news {
                    HistoryNews::Dropping { .. } => Level::Warning,
                    HistoryNews::Writing { .. } => Level::Info,
                };
                self.log(now, level, news.to_string());
            }
        }
        self.settle(now);
        std::mem::take(&mut self.out)
    }

    /// The conditions as of `now`, judged from the latest readings.
    fn conditions(&self, now: Duration) -> Conditions {
        let stale = Duration::from_millis(self.cfg.stale_after_ms);
        let fresh = |at: Duration| now.saturating_sub(at) <= stale;
        let temperature = self
            .temperature
            .filter(|&(_, at)| fresh(at))
            .map(|(c, _)| c);
        // Between two readings the time of day moves on with the clock.
        let time = self.time.filter(|&(_, at)| fresh(at)).and_then(|(t, at)| {
            let secs = t + now.saturating_sub(at).as_secs() as u32;
            TimeOfDay::from_seconds(secs % shared::time::SECONDS_PER_DAY)
        });
        let within = Duration::from_millis(self.cfg.start_seen_within_ms);
        let at_start = self.sonar_start.is_some_and(|(d, at)| {
            d.abs() <= self.cfg.sonar_distance && now.saturating_sub(at) <= within
        });
        Conditions {
            temperature,
            temperature_ok: temperature.is_some_and(|c| c <= self.cfg.max_temperature),
            time,
            time_ok: time.is_some_and(|t| t.in_window(self.cfg.window_start, self.cfg.window_end)),
            at_start,
            robot_connected: self.connected,
        }
    }

    fn refresh_conditions(&mut self, now: Duration) {
        let conditions = self.conditions(now);
        if conditions != self.state.conditions {
            self.emit(Update::Conditions { conditions });
        }
    }

    /// Ends the run if a condition no longer holds (R-TempKo, R-TimeKo).
    fn check_run_conditions(&mut self, now: Duration) {
        if !self.is_running() {
            return;
        }
        let c = &self.state.conditions;
        let reason = match (c.temperature, &c.time) {
            (None, _) => Some(EndReason::SensorLost {
                sensor: "thermometer".into(),
            }),
            (Some(celsius), _) if !c.temperature_ok => Some(EndReason::TooHot { celsius }),
            (_, None) => Some(EndReason::SensorLost {
                sensor: "clock".into(),
            }),
            (_, Some(time)) if !c.time_ok => Some(EndReason::OutOfHours { time: *time }),
            _ => None,
        };
        if let Some(reason) = reason {
            self.end_run(now, reason);
        }
    }

    /// Whether a START at `now` would be taken: the shell reads the saved map only then, so
    /// a refused START touches no file (a corrupt map is moved aside only by a run that starts,
    /// which logs it).
    pub(crate) fn would_start(&self, now: Duration) -> bool {
        !self.is_running()
            && self
                .conditions(now)
                .refusals(&self.state.settings)
                .is_empty()
    }

    fn start(&mut self, now: Duration, by: &str, saved: Loaded) -> Result<(), StartError> {
        if self.is_running() {
            return Err(StartError::AlreadyRunning);
        }
        self.refresh_conditions(now);
        let refusals = self.state.conditions.refusals(&self.state.settings);
        if !refusals.is_empty() {
            self.log(
                now,
                Level::Info,
                format!("START by {by} refused: {}", Refusals(&refusals)),
            );
            return Err(StartError::Refused(refusals));
        }
        self.from_saved_map = matches!(saved, Loaded::Map(_));
        let saved = match saved {
            Loaded::None => None,
            Loaded::Map(map) => {
                let obstacles = map.count(shared::Tile::Obstacle);
                self.log(
                    now,
                    Level::Info,
                    format!("starting from the saved map ({obstacles} known obstacles)"),
                );
                Some(map)
            }
            Loaded::Corrupt { problem, moved_to } => {
                let aside = moved_to
                    .map(|p| format!(", moved to {}", p.display()))
                    .unwrap_or_default();
                self.log(
                    now,
                    Level::Warning,
                    format!(
                        "the saved map is unusable ({problem}){aside}; starting from an empty map"
                    ),
                );
                None
            }
        };
        let outputs = match self.cleaner.handle(CleanerInput::Start { saved }) {
            Ok(outputs) => outputs,
            Err(e) => {
                // The store only hands out maps of the right size; start without one.
                self.log(
                    now,
                    Level::Warning,
                    format!("the saved map was refused: {e}"),
                );
                self.cleaner
                    .handle(CleanerInput::Start { saved: None })
                    .map_err(|_| StartError::AlreadyRunning)?
            }
        };
        let blank = TileMap::new(usize::from(self.cfg.width), usize::from(self.cfg.height))
            .unwrap_or_else(|_| self.cleaner.map().clone());
        self.emit(Update::Map { map: blank });
        // The robot stands where this run starts, not where the last one left it.
        if self.state.pose != self.cleaner.pose() {
            self.emit(Update::Pose {
                pose: self.cleaner.pose(),
            });
        }
        self.effort = Effort::default();
        self.emit(Update::Run {
            run: Run {
                phase: Phase::Cleaning,
                started_by: Some(by.to_owned()),
                started_at_ms: Some(millis(now)),
                ended_at_ms: None,
                reason: None,
                actions: 0,
                bumps: 0,
                commands: 0,
                unsure: 0,
            },
        });
        self.log(now, Level::Info, format!("cleaning started by {by}"));
        self.out.push(Output::Blinker(BlinkerCommand::Start));
        self.out.push(Output::Robot(RobotRequest::Begin {
            pose: self.cleaner.pose(),
            run: self.run_id().unwrap_or_default(),
        }));
        self.apply(now, outputs);
        Ok(())
    }

    fn robot_event(&mut self, now: Duration, event: RobotEvent) {
        match event {
            RobotEvent::Connected => {
                self.connected = true;
                self.log(now, Level::Info, "robot connected".into());
            }
            RobotEvent::Disconnected { reason } => {
                let was = self.connected;
                self.connected = false;
                if self.is_running() {
                    self.end_run(now, EndReason::RobotLinkLost { reason });
                } else if was {
                    self.log(now, Level::Warning, format!("robot disconnected: {reason}"));
                }
            }
            RobotEvent::Done(action) => {
                if self.cleaner.pending() == Some(action) {
                    self.cleaner_input(now, CleanerInput::Done);
                } else if self.cleaner.is_running() {
                    tracing::warn!(
                        ?action,
                        pending = ?self.cleaner.pending(),
                        "the robot reported an action that is not pending: ignored"
                    );
                }
            }
            RobotEvent::Blocked { wall } => {
                if wall && self.ahead_is_against_a_wall() {
                    // Open-loop moves drift; the wall stopped the robot where the tile is.
                    tracing::debug!(
                        "the robot met the wall early: it stands on its tile, realigned"
                    );
                    self.cleaner_input(now, CleanerInput::Done);
                } else {
                    if self.cleaner.is_running() {
                        let mut run = self.state.run.clone();
                        run.bumps += 1;
                        self.emit(Update::Run { run });
                    }
                    self.cleaner_input(now, CleanerInput::Blocked);
                }
            }
            RobotEvent::Pose {
                estimate,
                correction,
            } => {
                if let Some(c) = correction {
                    let axis = match c.axis {
                        shared::pose::Axis::X => "x",
                        shared::pose::Axis::Y => "y",
                    };
                    self.log(
                        now,
                        Level::Info,
                        format!(
                            "position corrected by {:+.2} units along {axis} ({})",
                            c.by, c.cause
                        ),
                    );
                }
                if self.state.estimate != Some(estimate) {
                    self.emit(Update::Estimate { estimate });
                }
            }
            RobotEvent::Sonar(reading) => match reading.sonar {
                Sonar::Start => self.sonar_start = Some((reading.distance, now)),
                Sonar::End => {
                    // Within the sonar distance is near; on the end tile is there (R-End): a
                    // reading that puts the robot a tile short confirms nothing.
                    let end = match reading.axis.as_str() {
                        "x" => self.cfg.width.saturating_sub(1),
                        _ => self.cfg.height.saturating_sub(1),
                    };
                    let on_end = reading.tile.is_none_or(|tile| tile == end);
                    if reading.distance.abs() <= self.cfg.sonar_distance && on_end {
                        self.sonar_end_at = Some(now);
                    }
                }
                Sonar::Other(_) => {}
            },
            RobotEvent::Effort { commands, unsure } => {
                // Counted with the next change of the run (the next action, or its end), so
                // the cost of an action adds no update of its own.
                if self.cleaner.is_running() {
                    self.effort.commands += u64::from(commands);
                    if let Some(why) = unsure {
                        self.effort.unsure += 1;
                        tracing::info!(%why, "an action ended unsure of the robot's place");
                    }
                }
            }
            RobotEvent::Doubt { tiles } => {
                self.cleaner_input(now, CleanerInput::Doubt { tiles });
            }
            RobotEvent::Stalled => {
                if self.is_running() {
                    self.end_run(now, EndReason::RobotNotMoving);
                } else {
                    self.log(now, Level::Warning, "the robot does not move".into());
                }
            }
            // Only `ddr calibrate` nudges, and it runs no supervisor.
            RobotEvent::Nudged { .. } => {}
        }
    }

    /// Turns the Hue adapter's report into the lamp health of the state, and logs an event
    /// once per change of health (the check at start, a new failure, the recovery), never per
    /// attempt.
    fn bridge_report(&mut self, now: Duration, report: BridgeHealth) {
        let before = self
            .bridge
            .replace(report.clone())
            .unwrap_or_else(|| BridgeHealth {
                bridge: report.bridge.clone(),
                ..BridgeHealth::default()
            });
        let name = &report.bridge;
        if report.check != before.check {
            match &report.check {
                Some(Ok(found)) => {
                    self.log(now, Level::Info, format!("Hue bridge {name}: {found}"))
                }
                Some(Err(problem)) => {
                    self.log(now, Level::Warning, format!("Hue bridge {name}: {problem}"))
                }
                None => {}
            }
        } else if report.error != before.error {
            match &report.error {
                Some(error) => self.log(
                    now,
                    Level::Warning,
                    format!("Hue bridge {name}: {error}; retrying"),
                ),
                None => self.log(
                    now,
                    Level::Info,
                    format!("Hue bridge {name} answering again"),
                ),
            }
        }
        let mut health = self
            .state
            .lamp_health
            .clone()
            .unwrap_or_else(|| LampHealth {
                bridge: name.clone(),
                ..LampHealth::default()
            });
        if report.confirmed > before.confirmed {
            health.ok = true;
            health.last_success_ms = Some(millis(now));
        }
        if let Some(error) = report
            .error
            .as_ref()
            .filter(|_| report.error != before.error)
        {
            health.ok = false;
            health.last_error = Some(error.clone());
            health.last_error_ms = Some(millis(now));
        }
        if self.state.lamp_health.as_ref() != Some(&health) {
            self.emit(Update::LampHealth { health });
        }
    }

    /// Whether the tile the robot is moving onto lies against the room's edge, so that meeting
    /// the wall means it arrived rather than that something is in the way.
    fn ahead_is_against_a_wall(&self) -> bool {
        let pose = self.cleaner.pose();
        let map = self.cleaner.map();
        map.neighbor(pose.pos, pose.heading)
            .is_some_and(|ahead| map.neighbor(ahead, pose.heading).is_none())
    }

    fn cleaner_input(&mut self, now: Duration, input: CleanerInput) {
        if !self.cleaner.is_running() {
            // The last action of a run that has ended; nothing to do.
            return;
        }
        match self.cleaner.handle(input) {
            Ok(outputs) => self.apply(now, outputs),
            Err(e) => tracing::warn!("the robot reported out of turn: {e}"),
        }
    }

    /// Carries out what the cleaner decided.
    fn apply(&mut self, now: Duration, outputs: Vec<CleanerOutput>) {
        for output in outputs {
            match output {
                CleanerOutput::Act(action) => {
                    let mut run = self.run_with_effort();
                    run.actions += 1;
                    self.emit(Update::Run { run });
                    self.out.push(Output::Robot(RobotRequest::Act(action)));
                }
                CleanerOutput::Tile { pos, tile } => self.emit(Update::Tile { pos, tile }),
                CleanerOutput::Pose(pose) => self.emit(Update::Pose { pose }),
                CleanerOutput::Finished { outcome, saved } => match outcome {
                    Outcome::Completed => {
                        // Finished once sonar2 confirms (see `settle`).
                        self.confirming = Some(Confirming { since: now, saved });
                    }
                    Outcome::EndUnreachable => self.end_run(now, EndReason::EndUnreachable),
                    Outcome::Stopped => {}
                },
            }
        }
        let planned = self.cleaner.planned_tiles();
        if planned != self.state.planned {
            self.emit(Update::Planned { tiles: planned });
        }
    }

    /// Finishes a completed run once sonar2 has seen the robot on the end-point (in the last
    /// `end_confirm_ms` or since), and saves its map (R-End, R-Map); when that long has passed
    /// without it, the run ends unconfirmed and saves nothing.
    fn settle(&mut self, now: Duration) {
        let Some(confirming) = &self.confirming else {
            return;
        };
        let window = Duration::from_millis(self.cfg.end_confirm_ms);
        let since = confirming.since;
        let seen = self.sonar_end_at.is_some_and(|at| at + window >= since);
        if seen {
            let unsure = self.state.run.unsure + self.effort.unsure;
            let doubt = doubts_its_map(unsure, self.state.run.actions);
            if let Some(map) = self.confirming.take().and_then(|c| c.saved) {
                if doubt && self.from_saved_map {
                    self.log(
                        now,
                        Level::Warning,
                        format!(
                            "map not saved: {unsure} of {} actions ended unsure of where the \
                             robot was; the map saved before stays",
                            self.state.run.actions
                        ),
                    );
                } else {
                    if doubt {
                        self.log(
                            now,
                            Level::Warning,
                            format!(
                                "{unsure} of {} actions ended unsure of where the robot was; \
                                 the map is saved, as there was none",
                                self.state.run.actions
                            ),
                        );
                    }
                    self.out.push(Output::SaveMap(map));
                }
            }
            self.end_run(now, EndReason::Completed);
        } else if now >= since + window {
            self.end_run(now, EndReason::NotConfirmed);
        }
    }

    /// The run as published, with the cost of the actions reported since.
    fn run_with_effort(&mut self) -> Run {
        let mut run = self.state.run.clone();
        let effort = std::mem::take(&mut self.effort);
        run.commands += effort.commands;
        run.unsure += effort.unsure;
        run
    }

    /// Ends the run for `reason`: the robot stops, the lamp stops blinking.
    fn end_run(&mut self, now: Duration, reason: EndReason) {
        // A turn cannot be cut short (the robot takes an alarm only once it is over): one under
        // way leaves the robot facing where it was turning to.
        let turning = self
            .cleaner
            .pending()
            .filter(|a| matches!(a, Action::TurnLeft | Action::TurnRight));
        if self.cleaner.is_running() {
            self.cleaner.handle(CleanerInput::Stop).ok();
        }
        let (width, height) = (self.cfg.width, self.cfg.height);
        if let Some(pose) = turning.and_then(|turn| self.state.pose.after(turn, width, height)) {
            self.emit(Update::Pose { pose });
        }
        self.confirming = None;
        // A run that ended on its own has its robot standing still; any other may be moving.
        if !matches!(reason, EndReason::Completed | EndReason::EndUnreachable) {
            self.out.push(Output::Robot(RobotRequest::Alarm));
        }
        self.out.push(Output::Blinker(BlinkerCommand::Stop));
        let mut run = self.run_with_effort();
        run.phase = Phase::Ended;
        run.ended_at_ms = Some(millis(now));
        run.reason = Some(reason.clone());
        self.emit(Update::Run { run });
        if !self.state.planned.is_empty() {
            self.emit(Update::Planned { tiles: Vec::new() });
        }
        let level = match reason {
            EndReason::Completed | EndReason::Stopped { .. } => Level::Info,
            _ => Level::Warning,
        };
        self.log(now, level, format!("cleaning ended: {reason}"));
    }

    fn log(&mut self, now: Duration, level: Level, text: String) {
        match level {
            Level::Info => tracing::info!("{text}"),
            Level::Warning => tracing::warn!("{text}"),
        }
        let entry = LogEntry {
            at_ms: millis(now),
            wall_ms: self.setup.wall.ms_at(now),
            level,
            text,
        };
        self.emit(Update::Event { entry });
    }

    /// Applies `update` to the state and queues it for publishing.
    fn emit(&mut self, update: Update) {
        self.state.apply(&update, self.cfg.events_kept);
        self.out.push(Output::Update(update));
    }
}

#[cfg(test)]
mod tests;

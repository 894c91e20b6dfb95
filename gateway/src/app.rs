//! The application logic: START and STOP, the conditions, the run, and the state everyone sees.
//!
//! One task owns the [`Cleaner`], the latest sensor readings and sonar reports, and the
//! published [`State`]. It hears from the robot link, the sensors, the lamp and the web layer
//! on typed channels, decides, and tells the robot link and the blinker what to do. The web
//! layer reaches it through an [`AppHandle`]: start, stop, and a stream of state.
//!
//! - START is accepted only when the temperature is known and at most the threshold, the time
//!   is inside the window, the robot is connected and sonar1 has seen it within the start
//!   distance recently (R-Start, R-TempOk, R-TimeOk); otherwise it is refused with every reason.
//! - A run ends on STOP (R-Stop), temperature above the threshold (R-TempKo), time outside the
//!   window (R-TimeKo), a sensor gone quiet (unknown is not OK), an unreachable end-point
//!   (R-Obstacle), a lost robot link, or completion at the end-point confirmed by sonar2
//!   (R-End), which saves the map (R-Map).

use crate::clock::Clock;
use crate::config::{format_time_of_day, in_window, parse_time_of_day, CleaningConfig};
use crate::lamp::BlinkerCommand;
use crate::maps::{Loaded, MapStore};
use crate::robot::{RobotEvent, RobotRequest, Sonar};
use crate::sensors::{Reading, SensorReading};
use shared::state::{
    Conditions, EndReason, Level, LogEntry, Phase, Refusal, Refusals, Run, Settings, State, Update,
};
use shared::{Cleaner, Input, Outcome, Output, TileMap};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// How often conditions are re-judged while nothing else happens (simulated time).
const TICK: Duration = Duration::from_millis(200);
/// Updates a subscriber may fall behind by before it must start again from a snapshot.
pub const UPDATE_BACKLOG: usize = 1024;

/// An update with its place in the sequence, so a subscriber can line it up with a snapshot.
#[derive(Clone, Debug, PartialEq)]
pub struct Stamped {
    pub seq: u64,
    pub update: Update,
}

/// The whole state as of update `seq`.
#[derive(Clone, Debug, PartialEq)]
pub struct Published {
    pub seq: u64,
    pub state: State,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error("a run is already going")]
    AlreadyRunning,
    #[error("START refused: {}", Refusals(.0))]
    Refused(Vec<Refusal>),
    #[error("the gateway is shutting down")]
    Unavailable,
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StopError {
    #[error("no run is going")]
    NotRunning,
    #[error("the gateway is shutting down")]
    Unavailable,
}

enum Command {
    Start {
        by: String,
        reply: oneshot::Sender<Result<(), StartError>>,
    },
    Stop {
        by: String,
        reply: oneshot::Sender<Result<(), StopError>>,
    },
}

/// The web layer's way in: START, STOP and the state. Cheap to clone.
#[derive(Clone, Debug)]
pub struct AppHandle {
    commands: mpsc::Sender<Command>,
    state: watch::Receiver<Arc<Published>>,
    updates: broadcast::Sender<Arc<Stamped>>,
}

impl std::fmt::Debug for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Command::Start { by, .. } => write!(f, "Start by {by}"),
            Command::Stop { by, .. } => write!(f, "Stop by {by}"),
        }
    }
}

impl AppHandle {
    /// START on behalf of user `by`.
    pub async fn start(&self, by: &str) -> Result<(), StartError> {
        let (reply, answer) = oneshot::channel();
        let by = by.to_owned();
        self.commands
            .send(Command::Start { by, reply })
            .await
            .map_err(|_| StartError::Unavailable)?;
        answer.await.map_err(|_| StartError::Unavailable)?
    }

    /// STOP on behalf of user `by`.
    pub async fn stop(&self, by: &str) -> Result<(), StopError> {
        let (reply, answer) = oneshot::channel();
        let by = by.to_owned();
        self.commands
            .send(Command::Stop { by, reply })
            .await
            .map_err(|_| StopError::Unavailable)?;
        answer.await.map_err(|_| StopError::Unavailable)?
    }

    /// The current state.
    pub fn state(&self) -> Arc<Published> {
        self.state.borrow().clone()
    }

    /// A watch on the whole state, for views that only want the latest (the MQTT state topic).
    pub fn watch(&self) -> watch::Receiver<Arc<Published>> {
        self.state.clone()
    }

    /// Updates from now on, and the state they start from: apply those with `seq` above the
    /// snapshot's. Subscribing before reading the snapshot means nothing falls in between.
    pub fn subscribe(&self) -> (broadcast::Receiver<Arc<Stamped>>, Arc<Published>) {
        let updates = self.updates.subscribe();
        (updates, self.state())
    }
}

/// The channels the application talks to the other tasks on.
pub struct Parts {
    pub robot_requests: mpsc::Sender<RobotRequest>,
    pub robot_events: mpsc::Receiver<RobotEvent>,
    pub sensors: mpsc::Receiver<SensorReading>,
    pub blinker: mpsc::Sender<BlinkerCommand>,
    pub lamp: watch::Receiver<bool>,
}

/// Starts the application task.
pub fn spawn(
    cleaning: CleaningConfig,
    lamp_period_ms: u64,
    store: MapStore,
    parts: Parts,
    clock: Clock,
    shutdown: CancellationToken,
) -> Result<AppHandle, shared::map::SizeError> {
    let cleaner = Cleaner::new(usize::from(cleaning.width), usize::from(cleaning.height))?;
    let map = cleaner.map().clone();
    let window = (
        parse_time_of_day(&cleaning.window_start).unwrap_or(0),
        parse_time_of_day(&cleaning.window_end).unwrap_or(0),
    );
    let settings = Settings {
        width: cleaning.width,
        height: cleaning.height,
        max_temperature: cleaning.max_temperature,
        window_start: cleaning.window_start.clone(),
        window_end: cleaning.window_end.clone(),
        sonar_distance: cleaning.sonar_distance,
        lamp_period_ms,
    };
    let state = State::idle(map, settings);
    let (watch_tx, watch_rx) = watch::channel(Arc::new(Published {
        seq: 0,
        state: state.clone(),
    }));
    let (updates, _) = broadcast::channel(UPDATE_BACKLOG);
    let (commands, command_rx) = mpsc::channel(16);
    let app = App {
        cfg: cleaning,
        window,
        clock,
        cleaner,
        store,
        robot: parts.robot_requests,
        blinker: parts.blinker,
        temperature: None,
        time: None,
        sonar_start: None,
        sonar_end_at: None,
        connected: false,
        confirming: None,
        state,
        seq: 0,
        dirty: false,
        updates: updates.clone(),
        watch: watch_tx,
    };
    tokio::spawn(app.run(
        command_rx,
        parts.robot_events,
        parts.sensors,
        parts.lamp,
        shutdown,
    ));
    Ok(AppHandle {
        commands,
        state: watch_rx,
        updates,
    })
}

struct App {
    cfg: CleaningConfig,
    /// The working window in seconds since midnight.
    window: (u32, u32),
    clock: Clock,
    cleaner: Cleaner,
    store: MapStore,
    robot: mpsc::Sender<RobotRequest>,
    blinker: mpsc::Sender<BlinkerCommand>,
    /// The last temperature and when it arrived (simulated time).
    temperature: Option<(f64, Duration)>,
    /// The last time of day and when it arrived.
    time: Option<(u32, Duration)>,
    /// The last distance sonar1 reported and when.
    sonar_start: Option<(i64, Duration)>,
    sonar_end_at: Option<Duration>,
    connected: bool,
    /// The cleaner completed at this time, with this map to save; waiting for sonar2.
    confirming: Option<(Duration, Option<TileMap>)>,
    state: State,
    seq: u64,
    /// The state changed since it was last published.
    dirty: bool,
    updates: broadcast::Sender<Arc<Stamped>>,
    watch: watch::Sender<Arc<Published>>,
}

impl App {
    async fn run(
        mut self,
        mut commands: mpsc::Receiver<Command>,
        robot_events: mpsc::Receiver<RobotEvent>,
        mut sensors: mpsc::Receiver<SensorReading>,
        mut lamp: watch::Receiver<bool>,
        shutdown: CancellationToken,
    ) {
        let mut robot_events = Some(robot_events);
        let mut lamp_open = true;
        let mut sensors_open = true;
        let mut tick = tokio::time::interval(self.clock.to_real(TICK));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        self.log(Level::Info, "gateway started".into());
        self.refresh_conditions();
        self.publish();
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => {
                    if self.is_running() {
                        self.end_run(EndReason::Shutdown);
                    }
                    self.publish();
                    break;
                }
                command = commands.recv() => match command {
                    Some(Command::Start { by, reply }) => {
                        let result = self.start(&by);
                        reply.send(result).ok();
                    }
                    Some(Command::Stop { by, reply }) => {
                        let result = if self.is_running() {
                            self.end_run(EndReason::Stopped { by });
                            Ok(())
                        } else {
                            Err(StopError::NotRunning)
                        };
                        reply.send(result).ok();
                    }
                    None => break,
                },
                event = next_event(&mut robot_events) => match event {
                    Some(event) => self.robot_event(event),
                    None => {
                        robot_events = None;
                        self.robot_event(RobotEvent::Disconnected {
                            reason: "the robot link has ended".into(),
                        });
                    }
                },
                reading = sensors.recv(), if sensors_open => match reading {
                    Some(reading) => self.sensor(reading),
                    None => sensors_open = false,
                },
                changed = lamp.changed(), if lamp_open => match changed {
                    Ok(()) => {
                        let on = *lamp.borrow_and_update();
                        if on != self.state.lamp_on {
                            self.state.lamp_on = on;
                            self.emit(Update::Lamp { on });
                        }
                    }
                    Err(_) => lamp_open = false,
                },
                _ = tick.tick() => self.tick(),
            }
            self.settle().await;
            self.publish();
        }
    }

    fn is_running(&self) -> bool {
        self.cleaner.is_running() || self.confirming.is_some()
    }

    fn now(&self) -> Duration {
        self.clock.now()
    }

    fn now_ms(&self) -> u64 {
        self.now().as_millis() as u64
    }

    /// The conditions as of now, judged from the latest readings.
    fn conditions(&self) -> Conditions {
        let now = self.now();
        let stale = Duration::from_millis(self.cfg.stale_after_ms);
        let fresh = |at: Duration| now.saturating_sub(at) <= stale;
        let temperature = self
            .temperature
            .filter(|&(_, at)| fresh(at))
            .map(|(c, _)| c);
        // Between two readings the time of day moves on with the clock.
        let time = self
            .time
            .filter(|&(_, at)| fresh(at))
            .map(|(t, at)| (t + now.saturating_sub(at).as_secs() as u32) % 86_400);
        let within = Duration::from_millis(self.cfg.start_seen_within_ms);
        let at_start = self.sonar_start.is_some_and(|(d, at)| {
            d.abs() <= self.cfg.sonar_distance && now.saturating_sub(at) <= within
        });
        Conditions {
            temperature,
            temperature_ok: temperature.is_some_and(|c| c <= self.cfg.max_temperature),
            time: time.map(format_time_of_day),
            time_ok: time.is_some_and(|t| in_window(t, self.window.0, self.window.1)),
            at_start,
            robot_connected: self.connected,
        }
    }

    fn refresh_conditions(&mut self) {
        let conditions = self.conditions();
        if conditions != self.state.conditions {
            self.state.conditions = conditions.clone();
            self.emit(Update::Conditions { conditions });
        }
    }

    /// Ends the run if a condition no longer holds (R-TempKo, R-TimeKo).
    fn check_run_conditions(&mut self) {
        if !self.is_running() {
            return;
        }
        let c = self.state.conditions.clone();
        let reason = match (c.temperature, &c.time) {
            (None, _) => Some(EndReason::SensorLost {
                sensor: "thermometer".into(),
            }),
            (Some(celsius), _) if !c.temperature_ok => Some(EndReason::TooHot { celsius }),
            (_, None) => Some(EndReason::SensorLost {
                sensor: "clock".into(),
            }),
            (_, Some(time)) if !c.time_ok => Some(EndReason::OutOfHours { time: time.clone() }),
            _ => None,
        };
        if let Some(reason) = reason {
            self.end_run(reason);
        }
    }

    fn tick(&mut self) {
        self.refresh_conditions();
        self.check_run_conditions();
    }

    fn sensor(&mut self, reading: SensorReading) {
        match reading.reading {
            Reading::Temperature(c) => self.temperature = Some((c, reading.at)),
            Reading::TimeOfDay(t) => self.time = Some((t, reading.at)),
        }
        self.refresh_conditions();
        self.check_run_conditions();
    }

    fn start(&mut self, by: &str) -> Result<(), StartError> {
        if self.is_running() {
            return Err(StartError::AlreadyRunning);
        }
        self.refresh_conditions();
        let refusals = self.state.conditions.refusals(&self.state.settings);
        if !refusals.is_empty() {
            self.log(
                Level::Info,
                format!("START by {by} refused: {}", Refusals(&refusals)),
            );
            return Err(StartError::Refused(refusals));
        }
        let saved = match self.store.load() {
            Loaded::None => None,
            Loaded::Map(map) => {
                let obstacles = map.count(shared::Tile::Obstacle);
                self.log(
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
                    Level::Warning,
                    format!(
                        "the saved map is unusable ({problem}){aside}; starting from an empty map"
                    ),
                );
                None
            }
        };
        let outputs = match self.cleaner.handle(Input::Start { saved }) {
            Ok(outputs) => outputs,
            Err(e) => {
                // The store only hands out maps of the right size; start without one.
                self.log(Level::Warning, format!("the saved map was refused: {e}"));
                self.cleaner
                    .handle(Input::Start { saved: None })
                    .map_err(|_| StartError::AlreadyRunning)?
            }
        };
        let blank = TileMap::new(usize::from(self.cfg.width), usize::from(self.cfg.height))
            .unwrap_or_else(|_| self.cleaner.map().clone());
        self.state.map = blank.clone();
        self.emit(Update::Map { map: blank });
        self.state.run = Run {
            phase: Phase::Cleaning,
            started_by: Some(by.to_owned()),
            started_at_ms: Some(self.now_ms()),
            ended_at_ms: None,
            reason: None,
            actions: 0,
        };
        self.emit(Update::Run {
            run: self.state.run.clone(),
        });
        self.log(Level::Info, format!("cleaning started by {by}"));
        if self.blinker.try_send(BlinkerCommand::Start).is_err() {
            tracing::warn!("the blinker is not taking commands");
        }
        self.apply(outputs);
        Ok(())
    }

    fn robot_event(&mut self, event: RobotEvent) {
        match event {
            RobotEvent::Connected => {
                self.connected = true;
                self.log(Level::Info, "robot connected".into());
            }
            RobotEvent::Disconnected { reason } => {
                let was = self.connected;
                self.connected = false;
                if self.is_running() {
                    self.end_run(EndReason::RobotLinkLost {
                        reason: reason.clone(),
                    });
                } else if was {
                    self.log(Level::Warning, format!("robot disconnected: {reason}"));
                }
            }
            RobotEvent::Done(action) => {
                if self.cleaner.pending() == Some(action) {
                    self.cleaner_input(Input::Done);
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
                    self.cleaner_input(Input::Done);
                } else {
                    self.cleaner_input(Input::Blocked);
                }
            }
            RobotEvent::Sonar(reading) => match reading.sonar {
                Sonar::Start => self.sonar_start = Some((reading.distance, self.now())),
                Sonar::End => {
                    if reading.distance.abs() <= self.cfg.sonar_distance {
                        self.sonar_end_at = Some(self.now());
                    }
                }
                Sonar::Other(_) => {}
            },
        }
        self.refresh_conditions();
    }

    /// Whether the tile the robot is moving onto lies against the room's edge, so that meeting
    /// the wall means it arrived rather than that something is in the way.
    fn ahead_is_against_a_wall(&self) -> bool {
        let pose = self.cleaner.pose();
        let map = self.cleaner.map();
        map.neighbor(pose.pos, pose.heading)
            .is_some_and(|ahead| map.neighbor(ahead, pose.heading).is_none())
    }

    fn cleaner_input(&mut self, input: Input) {
        if !self.cleaner.is_running() {
            // The last action of a run that has ended; nothing to do.
            return;
        }
        match self.cleaner.handle(input) {
            Ok(outputs) => self.apply(outputs),
            Err(e) => tracing::warn!("the robot reported out of turn: {e}"),
        }
    }

    /// Carries out what the cleaner decided.
    fn apply(&mut self, outputs: Vec<Output>) {
        for output in outputs {
            match output {
                Output::Act(action) => {
                    self.state.run.actions += 1;
                    if let Err(e) = self.robot.try_send(RobotRequest::Act(action)) {
                        tracing::warn!("cannot send {action:?} to the robot link: {e}");
                        self.end_run(EndReason::RobotLinkLost {
                            reason: "the robot link is not taking commands".into(),
                        });
                        return;
                    }
                }
                Output::Tile { pos, tile } => {
                    self.state.map.set(pos, tile);
                    self.emit(Update::Tile { pos, tile });
                }
                Output::Pose(pose) => {
                    self.state.pose = pose;
                    self.emit(Update::Pose { pose });
                }
                Output::Finished { outcome, saved } => match outcome {
                    Outcome::Completed => {
                        // Finished once sonar2 confirms (see `settle`).
                        self.confirming = Some((self.now(), saved));
                    }
                    Outcome::EndUnreachable => self.end_run(EndReason::EndUnreachable),
                    Outcome::Stopped => {}
                },
            }
        }
        let planned = self.cleaner.planned_tiles();
        if planned != self.state.planned {
            self.state.planned = planned.clone();
            self.emit(Update::Planned { tiles: planned });
        }
    }

    /// Finishes a completed run once sonar2 has seen the robot on the end-point (in the last
    /// `end_confirm_ms` or since), or unconfirmed when that long has passed without it.
    async fn settle(&mut self) {
        let Some((completed_at, _)) = &self.confirming else {
            return;
        };
        let completed_at = *completed_at;
        let window = Duration::from_millis(self.cfg.end_confirm_ms);
        let seen = self
            .sonar_end_at
            .is_some_and(|at| at + window >= completed_at);
        if seen {
            self.complete(true).await;
        } else if self.now() >= completed_at + window {
            self.log(
                Level::Warning,
                "sonar2 did not see the robot at the end-point".into(),
            );
            self.complete(false).await;
        }
    }

    /// Ends a completed run and saves its map (R-End, R-Map).
    async fn complete(&mut self, confirmed_by_sonar: bool) {
        let Some((_, saved)) = self.confirming.take() else {
            return;
        };
        if let Some(map) = saved {
            let store = self.store.clone();
            match tokio::task::spawn_blocking(move || store.save(&map)).await {
                Ok(Ok(path)) => self.log(Level::Info, format!("map saved to {}", path.display())),
                Ok(Err(e)) => self.log(Level::Warning, format!("{e}")),
                Err(e) => self.log(Level::Warning, format!("saving the map failed: {e}")),
            }
        }
        self.end_run(EndReason::Completed { confirmed_by_sonar });
    }

    /// Ends the run for `reason`: the robot stops, the lamp stops blinking.
    fn end_run(&mut self, reason: EndReason) {
        if self.cleaner.is_running() {
            self.cleaner.handle(Input::Stop).ok();
        }
        self.confirming = None;
        let early = !matches!(
            reason,
            EndReason::Completed { .. } | EndReason::EndUnreachable
        );
        if early && self.robot.try_send(RobotRequest::Alarm).is_err() {
            tracing::warn!("cannot send the alarm to the robot link");
        }
        if self.blinker.try_send(BlinkerCommand::Stop).is_err() {
            tracing::warn!("the blinker is not taking commands");
        }
        self.state.run.phase = Phase::Ended;
        self.state.run.ended_at_ms = Some(self.now_ms());
        self.state.run.reason = Some(reason.clone());
        self.emit(Update::Run {
            run: self.state.run.clone(),
        });
        if !self.state.planned.is_empty() {
            self.state.planned.clear();
            self.emit(Update::Planned { tiles: Vec::new() });
        }
        let level = match reason {
            EndReason::Completed { .. } | EndReason::Stopped { .. } => Level::Info,
            _ => Level::Warning,
        };
        self.log(level, format!("cleaning ended: {}", reason));
    }

    fn log(&mut self, level: Level, text: String) {
        match level {
            Level::Info => tracing::info!("{text}"),
            Level::Warning => tracing::warn!("{text}"),
        }
        let entry = LogEntry {
            at_ms: self.now_ms(),
            level,
            text,
        };
        let update = Update::Event { entry };
        self.state.apply(&update, self.cfg.events_kept);
        self.emit(update);
    }

    fn emit(&mut self, update: Update) {
        self.seq += 1;
        self.dirty = true;
        // No subscriber is fine: the watch still carries the state.
        self.updates
            .send(Arc::new(Stamped {
                seq: self.seq,
                update,
            }))
            .ok();
    }

    fn publish(&mut self) {
        if self.dirty {
            self.dirty = false;
            self.watch.send_replace(Arc::new(Published {
                seq: self.seq,
                state: self.state.clone(),
            }));
        }
    }
}

async fn next_event(events: &mut Option<mpsc::Receiver<RobotEvent>>) -> Option<RobotEvent> {
    match events {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

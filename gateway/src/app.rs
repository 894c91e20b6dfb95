//! The application task: moves messages between the other tasks and the [`Supervisor`].
//!
//! The decisions (START, STOP, the conditions, the run's end, the published state) are the pure
//! [`Supervisor`]'s; this task feeds it the commands of the web layer, the robot link's events,
//! the sensor readings, the lamp and a tick, with the time from the one [`Clock`], and carries
//! out what it returns: requests to the robot link and the blinker, the map save, and the
//! numbered updates and state that the web layer and the MQTT state topic watch. The web layer
//! reaches it through an [`AppHandle`]: start, stop, and a stream of state.

use crate::clock::Clock;
use crate::history::{HistoryReader, Recorder, Writer};
use crate::maps::MapStore;
use crate::supervisor::{
    Answer, BlinkerCommand, BridgeHealth, CleaningConfig, HistoryNews, Input, Loaded, Output,
    RobotEvent, RobotRequest, SensorReading, Setup, Supervisor,
};
pub use crate::supervisor::{StartError, StopError};
use shared::state::{State, Update};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

/// The longest the shutdown waits for a task's last words (alarm, lamp off, state; real
/// time).
pub(crate) const LAST_WORDS: Duration = Duration::from_secs(5);

/// How often conditions are re-judged while nothing else happens (simulated time).
const TICK: Duration = Duration::from_millis(200);
/// Updates a subscriber may fall behind by before it must start again from a snapshot.
pub(crate) const UPDATE_BACKLOG: usize = 1024;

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

/// The web layer's way in: START, STOP, the state and the history. Cheap to clone.
#[derive(Clone, Debug)]
pub struct AppHandle {
    commands: mpsc::Sender<Command>,
    state: watch::Receiver<Arc<Published>>,
    updates: broadcast::Sender<Arc<Stamped>>,
    history: Option<Arc<dyn HistoryReader>>,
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

    /// The recorded runs and events; `None` when the history is off.
    pub(crate) fn history(&self) -> Option<&Arc<dyn HistoryReader>> {
        self.history.as_ref()
    }
}

/// The channels the application talks to the other tasks on.
pub(crate) struct Parts {
    pub(crate) robot_requests: mpsc::Sender<RobotRequest>,
    pub(crate) robot_events: mpsc::Receiver<RobotEvent>,
    pub(crate) sensors: mpsc::Receiver<SensorReading>,
    pub(crate) blinker: mpsc::Sender<BlinkerCommand>,
    pub(crate) lamp: watch::Receiver<bool>,
    /// The Hue adapter's news of the bridge, when one is configured.
    pub(crate) bridge: Option<watch::Receiver<BridgeHealth>>,
    /// Where runs and events are recorded and read back from; `None`: the history is off.
    pub(crate) history: Option<(Writer, Arc<dyn HistoryReader>)>,
}

/// Starts the application task; its handle ends once a run going at shutdown has ended and
/// its last requests (the robot's alarm, the lamp off) are on their way.
pub(crate) fn spawn(
    cleaning: CleaningConfig,
    setup: Setup,
    store: MapStore,
    parts: Parts,
    clock: Clock,
    shutdown: CancellationToken,
) -> Result<(AppHandle, tokio::task::JoinHandle<()>), shared::map::SizeError> {
    let supervisor = Supervisor::new(cleaning, setup)?;
    let (watch_tx, watch_rx) = watch::channel(Arc::new(Published {
        seq: 0,
        state: supervisor.state().clone(),
    }));
    let (updates, _) = broadcast::channel(UPDATE_BACKLOG);
    let (commands, command_rx) = mpsc::channel(16);
    let (history, reader) = match parts.history {
        Some((writer, reader)) => {
            let recorder = Recorder::new(clock.wall_time(), supervisor.state());
            (Some((recorder, writer)), Some(reader))
        }
        None => (None, None),
    };
    let app = App {
        supervisor,
        clock,
        store,
        robot: parts.robot_requests,
        blinker: parts.blinker,
        seq: 0,
        updates: updates.clone(),
        watch: watch_tx,
        start_reply: None,
        stop_reply: None,
        history,
        told_outage: None,
    };
    let task = tokio::spawn(app.run(
        command_rx,
        parts.robot_events,
        parts.sensors,
        parts.lamp,
        parts.bridge,
        shutdown,
    ));
    let handle = AppHandle {
        commands,
        state: watch_rx,
        updates,
        history: reader,
    };
    Ok((handle, task))
}

struct App {
    supervisor: Supervisor,
    clock: Clock,
    store: MapStore,
    robot: mpsc::Sender<RobotRequest>,
    blinker: mpsc::Sender<BlinkerCommand>,
    seq: u64,
    updates: broadcast::Sender<Arc<Stamped>>,
    watch: watch::Sender<Arc<Published>>,
    /// Where the answer to the command being handled goes.
    start_reply: Option<oneshot::Sender<Result<(), StartError>>>,
    stop_reply: Option<oneshot::Sender<Result<(), StopError>>>,
    /// What turns the updates into runs and events, and the queue to the database.
    history: Option<(Recorder, Writer)>,
    /// The history's outage the supervisor was last told of.
    told_outage: Option<String>,
}

impl App {
    async fn run(
        mut self,
        mut commands: mpsc::Receiver<Command>,
        robot_events: mpsc::Receiver<RobotEvent>,
        mut sensors: mpsc::Receiver<SensorReading>,
        mut lamp: watch::Receiver<bool>,
        mut bridge: Option<watch::Receiver<BridgeHealth>>,
        shutdown: CancellationToken,
    ) {
        let mut robot_events = Some(robot_events);
        let mut lamp_open = true;
        let mut sensors_open = true;
        let mut tick = tokio::time::interval(self.clock.to_real(TICK));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let first = self.supervisor.started(self.clock.now());
        self.carry_out(first).await;
        loop {
            let input = tokio::select! {
                _ = shutdown.cancelled() => {
                    self.step(Input::Shutdown).await;
                    break;
                }
                command = commands.recv() => match command {
                    Some(Command::Start { by, reply }) => {
                        self.start_reply = Some(reply);
                        // Decided before any file is touched: a refused START reads nothing.
                        let saved = if self.supervisor.would_start(self.clock.now()) {
                            // Loading is a small read; a corrupt file is moved aside here, and
                            // the run that starts logs it.
                            let store = self.store.clone();
                            tokio::task::spawn_blocking(move || store.load())
                                .await
                                .unwrap_or(Loaded::None)
                        } else {
                            Loaded::None
                        };
                        Input::Start { by, saved }
                    }
                    Some(Command::Stop { by, reply }) => {
                        self.stop_reply = Some(reply);
                        Input::Stop { by }
                    }
                    None => break,
                },
                event = next_event(&mut robot_events) => match event {
                    Some(event) => Input::Robot(event),
                    None => {
                        robot_events = None;
                        Input::Robot(RobotEvent::Disconnected {
                            reason: "the robot link has ended".into(),
                        })
                    }
                },
                reading = sensors.recv(), if sensors_open => match reading {
                    Some(reading) => Input::Sensor(reading),
                    None => {
                        sensors_open = false;
                        continue;
                    }
                },
                changed = lamp.changed(), if lamp_open => match changed {
                    Ok(()) => Input::Lamp { on: *lamp.borrow_and_update() },
                    Err(_) => {
                        lamp_open = false;
                        continue;
                    }
                },
                report = next_report(&mut bridge) => match report {
                    Some(report) => Input::Bridge(report),
                    None => {
                        bridge = None;
                        continue;
                    }
                },
                _ = tick.tick() => Input::Tick,
            };
            self.step(input).await;
            if let Some(news) = self.history_news() {
                self.step(Input::History(news)).await;
            }
        }
    }

    /// What the event log should say of the history, once per outage and once at its end.
    fn history_news(&mut self) -> Option<HistoryNews> {
        let (_, writer) = self.history.as_ref()?;
        let outage = writer.outage();
        if outage.is_some() == self.told_outage.is_some() {
            return None;
        }
        self.told_outage = outage.clone();
        Some(match outage {
            Some(why) => HistoryNews::Dropping { why },
            None => HistoryNews::Writing {
                lost: writer.lost(),
            },
        })
    }

    /// Hands one input to the supervisor and carries out what it decides, including what
    /// follows from that (a failed send, a saved map).
    async fn step(&mut self, input: Input) {
        let mut pending = vec![input];
        while let Some(input) = pending.pop() {
            let before = self.supervisor.run_id();
            let outputs = self.supervisor.handle(self.clock.now(), input);
            // What a run's start or end does is the run's too.
            let span = match self.supervisor.run_id().or(before) {
                Some(run) => tracing::info_span!("run", run),
                None => tracing::Span::none(),
            };
            pending.extend(self.carry_out(outputs).instrument(span).await);
        }
    }

    /// Does what the supervisor asked, in order, and publishes the new state. Returns the
    /// inputs that result.
    async fn carry_out(&mut self, outputs: Vec<Output>) -> Vec<Input> {
        let mut follow_up = Vec::new();
        let mut updates = Vec::new();
        for output in outputs {
            match output {
                Output::Answer(Answer::Start(answer)) => {
                    if let Some(reply) = self.start_reply.take() {
                        reply.send(answer).ok();
                    }
                }
                Output::Answer(Answer::Stop(answer)) => {
                    if let Some(reply) = self.stop_reply.take() {
                        reply.send(answer).ok();
                    }
                }
                Output::Robot(request) => {
                    if let Err(e) = self.robot.try_send(request) {
                        tracing::warn!("cannot send {request:?} to the robot link: {e}");
                        follow_up.push(Input::Robot(RobotEvent::Disconnected {
                            reason: "the robot link is not taking commands".into(),
                        }));
                    }
                }
                Output::Blinker(command) => {
                    if self.blinker.try_send(command).is_err() {
                        tracing::warn!("the blinker is not taking commands");
                    }
                }
                Output::SaveMap(map) => {
                    let store = self.store.clone();
                    let saved = match tokio::task::spawn_blocking(move || store.save(&map)).await {
                        Ok(Ok(path)) => Ok(path),
                        Ok(Err(e)) => Err(e.to_string()),
                        Err(e) => Err(format!("saving the map failed: {e}")),
                    };
                    follow_up.push(Input::MapSaved(saved));
                }
                Output::Update(update) => {
                    self.seq += 1;
                    updates.push(Arc::new(Stamped {
                        seq: self.seq,
                        update,
                    }));
                }
            }
        }
        if let Some((recorder, writer)) = &mut self.history {
            let state = self.supervisor.state();
            for record in recorder.record(updates.iter().map(|s| &s.update), state) {
                writer.send(record);
            }
        }
        if !updates.is_empty() {
            // The whole state first, then the updates: a client that resyncs from the watch
            // never gets a snapshot older than an update it has already been sent.
            self.watch.send_replace(Arc::new(Published {
                seq: self.seq,
                state: self.supervisor.state().clone(),
            }));
            for stamped in updates {
                // No subscriber is fine: the watch still carries the state.
                self.updates.send(stamped).ok();
            }
        }
        follow_up
    }
}

/// The bridge's next report; `None` once the adapter has ended.
async fn next_report(bridge: &mut Option<watch::Receiver<BridgeHealth>>) -> Option<BridgeHealth> {
    match bridge {
        Some(rx) => match rx.changed().await {
            Ok(()) => Some(rx.borrow_and_update().clone()),
            Err(_) => None,
        },
        None => std::future::pending().await,
    }
}

async fn next_event(events: &mut Option<mpsc::Receiver<RobotEvent>>) -> Option<RobotEvent> {
    match events {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

//! The room's TCP server: one task steps the world, one accepts clients, two per client move
//! frames.
//!
//! Every client receives every event; every client's commands drive the same robot. A client
//! cannot hurt the others: bad frames are logged and dropped, a client's unread input is bounded
//! by the codec, and its output goes through a shared bounded broadcast, so a client that stops
//! reading loses events (and is dropped after [`WRITE_TIMEOUT`]) instead of holding anyone up.

use super::config::{ConfigError, PhysicsModel, RoomConfig};
use super::original::OriginalWorld;
use super::snapshot::RoomSnapshot;
use super::world::{Outcome, World, FRAMES_PER_SECOND, FRAME_MS};
use crate::protocol::{Command, Event, JsonFrames};
use futures_util::{SinkExt, StreamExt};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, mpsc, watch, Semaphore};
use tokio::time::{Instant, MissedTickBehavior};
use tokio_util::codec::{FramedRead, FramedWrite};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::{debug, info, warn};

/// Events kept for clients that are behind; one further behind loses the oldest.
const EVENT_BACKLOG: usize = 256;

/// Commands waiting for the world; a client that floods them is slowed by TCP, not buffered.
const COMMAND_BACKLOG: usize = 64;

/// A client whose socket accepts nothing for this long is disconnected.
pub(crate) const WRITE_TIMEOUT: Duration = Duration::from_secs(10);

/// The kernel's send buffer for each client, fixed so it cannot grow to megabytes for a client
/// that never reads; a few hundred events.
const SEND_BUFFER: usize = 32 * 1024;

/// Clients served at once; more are turned away, which bounds the server's memory.
pub const MAX_CLIENTS: usize = 128;

/// Most frames stepped before the world task looks at its inputs again, so a long stall cannot
/// starve commands or shutdown.
const MAX_STEPS_PER_TURN: u64 = 10_000;

/// Why a room could not start.
#[derive(Debug, thiserror::Error)]
pub enum RoomError {
    /// The room config is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The time scale is not a positive number.
    #[error("time scale must be a positive number, not {0}")]
    TimeScale(f64),
    /// The address could not be listened on.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// Why not.
        source: std::io::Error,
    },
}

/// A running room. Dropping it stops the room; [`RoomHandle::shutdown`] also waits for it.
#[derive(Debug)]
pub struct RoomHandle {
    local_addr: SocketAddr,
    /// Where the gateway's own link connects from, which is served even when the room is full.
    reserved: Reserved,
    snapshots: watch::Receiver<RoomSnapshot>,
    cancel: CancellationToken,
    tasks: TaskTracker,
}

impl RoomHandle {
    /// The address clients connect to (with the port chosen, if port 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Tells the room where the gateway's own link will connect from: that client is served even
    /// when [`MAX_CLIENTS`] others fill the room, so local clients cannot lock the gateway out.
    pub fn reserve_for(&self) -> impl Fn(SocketAddr) + Send + Sync + 'static {
        let reserved = self.reserved.clone();
        move |from| {
            if let Ok(mut place) = reserved.0.lock() {
                *place = Some(from);
            }
        }
    }

    /// The ground truth now.
    pub fn snapshot(&self) -> RoomSnapshot {
        self.snapshots.borrow().clone()
    }

    /// The ground truth as it changes, for a relay that pushes it on.
    pub fn watch(&self) -> watch::Receiver<RoomSnapshot> {
        self.snapshots.clone()
    }

    /// Stops the room, disconnects every client and waits until all of it has ended.
    pub async fn shutdown(self) {
        self.cancel.cancel();
        self.tasks.close();
        self.tasks.wait().await;
    }
}

impl Drop for RoomHandle {
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}

/// Starts a room on `listen`. Simulated time runs `time_scale` times as fast as real time.
///
/// Must be called inside a tokio runtime; the room runs on it until shut down.
pub async fn spawn(
    config: RoomConfig,
    listen: SocketAddr,
    time_scale: f64,
) -> Result<RoomHandle, RoomError> {
    if !(time_scale.is_finite() && time_scale > 0.0) {
        return Err(RoomError::TimeScale(time_scale));
    }
    let world = match config.physics.model {
        PhysicsModel::Square => Physics::Square(World::new(&config)?),
        PhysicsModel::Original => Physics::Original(Box::new(OriginalWorld::new(&config)?)),
    };
    let listener = TcpListener::bind(listen)
        .await
        .map_err(|source| RoomError::Bind {
            addr: listen,
            source,
        })?;
    let local_addr = listener.local_addr().map_err(|source| RoomError::Bind {
        addr: listen,
        source,
    })?;

    let (snapshot_tx, snapshots) = watch::channel(match &world {
        Physics::Square(world) => world.snapshot(),
        Physics::Original(world) => world.snapshot(),
    });
    let (events, _) = broadcast::channel(EVENT_BACKLOG);
    let (command_tx, command_rx) = mpsc::channel(COMMAND_BACKLOG);
    let cancel = CancellationToken::new();
    let tasks = TaskTracker::new();

    match world {
        Physics::Square(world) => tasks.spawn(simulate(
            world,
            time_scale,
            command_rx,
            events.clone(),
            snapshot_tx,
            cancel.clone(),
        )),
        Physics::Original(world) => tasks.spawn(simulate_original(
            *world,
            time_scale,
            command_rx,
            events.clone(),
            snapshot_tx,
            cancel.clone(),
        )),
    };
    let reserved = Reserved::default();
    tasks.spawn(accept(
        listener,
        Shared {
            events,
            commands: command_tx,
            cancel: cancel.clone(),
            tasks: tasks.clone(),
        },
        reserved.clone(),
    ));
    info!(%local_addr, time_scale, "virtual room listening");
    Ok(RoomHandle {
        local_addr,
        reserved,
        snapshots,
        cancel,
        tasks,
    })
}

/// The rules a room runs by, each with its own world.
enum Physics {
    Square(World),
    Original(Box<OriginalWorld>),
}

/// A command as a connection read it, stamped with when it was read: the world applies it at
/// that moment, not when the simulation next gets to run, so a busy host delays a command by
/// the reader's lateness alone (at `--time-scale 20`, a 20 ms wait for a thread would otherwise
/// start the move 400 simulated ms late).
type Received = (SocketAddr, Command, Instant);

/// Steps the world in step with the clock: simulated time is real time × `time_scale`.
///
/// A command is applied after the frames due before it was read, then the world catches up
/// with the clock, so its start is at most one frame late whatever the scale.
async fn simulate(
    mut world: World,
    time_scale: f64,
    mut commands: mpsc::Receiver<Received>,
    events: broadcast::Sender<Event>,
    snapshots: watch::Sender<RoomSnapshot>,
    cancel: CancellationToken,
) {
    let start = Instant::now();
    let frame_real = Duration::from_secs_f64(FRAME_MS / 1000.0 / time_scale);
    let mut ticker = tokio::time::interval(frame_real.clamp(
        Duration::from_millis(1),
        Duration::from_secs_f64(FRAME_MS / 1000.0),
    ));
    ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let due_frame = |at: Instant| {
        (at.saturating_duration_since(start).as_secs_f64() * time_scale * FRAMES_PER_SECOND) as u64
    };
    let catch_up = |world: &mut World, due: u64| {
        let mut steps = 0;
        while world.frame() < due && steps < MAX_STEPS_PER_TURN {
            for event in world.step() {
                // No receiver means no client: nothing to deliver, as in the original.
                let _ = events.send(event);
            }
            steps += 1;
        }
        if steps == MAX_STEPS_PER_TURN {
            debug!(
                behind = due - world.frame(),
                "world catching up with the clock"
            );
        }
    };
    loop {
        let command = tokio::select! {
            _ = cancel.cancelled() => break,
            _ = ticker.tick() => None,
            received = commands.recv() => match received {
                Some(command) => Some(command),
                None => break,
            },
        };
        if let Some((client, command, read_at)) = command {
            catch_up(&mut world, due_frame(read_at));
            match world.command(command) {
                Outcome::Accepted => debug!(%client, ?command, "command"),
                Outcome::Ignored(why) => info!(%client, ?command, why, "command ignored"),
            }
        }
        catch_up(&mut world, due_frame(Instant::now()));
        snapshots.send_replace(world.snapshot());
    }
    debug!("world stopped");
}

/// Runs the original physics against the clock: sleeps until the world's next frame is due
/// (simulated time is real time × `time_scale`), or until a command arrives, which the world
/// receives stamped with the simulated time it was read at, after every frame due before it.
async fn simulate_original(
    mut world: OriginalWorld,
    time_scale: f64,
    mut commands: mpsc::Receiver<Received>,
    events: broadcast::Sender<Event>,
    snapshots: watch::Sender<RoomSnapshot>,
    cancel: CancellationToken,
) {
    let start = Instant::now();
    let sim_ms =
        |at: Instant| at.saturating_duration_since(start).as_secs_f64() * time_scale * 1000.0;
    let catch_up = |world: &mut OriginalWorld, until_ms: f64| {
        let mut steps = 0;
        while world.next_frame_ms() <= until_ms && steps < MAX_STEPS_PER_TURN {
            for event in world.step() {
                // No receiver means no client: nothing to deliver, as in the original.
                let _ = events.send(event);
            }
            steps += 1;
        }
        if steps == MAX_STEPS_PER_TURN {
            debug!("world catching up with the clock");
        }
    };
    loop {
        let due = start + Duration::from_secs_f64(world.next_frame_ms() / 1000.0 / time_scale);
        let command = tokio::select! {
            _ = cancel.cancelled() => break,
            _ = tokio::time::sleep_until(due) => None,
            received = commands.recv() => match received {
                Some(command) => Some(command),
                None => break,
            },
        };
        if let Some((client, command, read_at)) = command {
            let at = sim_ms(read_at);
            catch_up(&mut world, at);
            match world.receive(command, at.max(world.time_ms())) {
                Outcome::Accepted => debug!(%client, ?command, "command"),
                Outcome::Ignored(why) => info!(%client, ?command, why, "command ignored"),
            }
        }
        catch_up(&mut world, sim_ms(Instant::now()));
        snapshots.send_replace(world.snapshot());
    }
    debug!("world stopped");
}

/// The address a place is kept for.
#[derive(Clone, Debug, Default)]
struct Reserved(Arc<std::sync::Mutex<Option<SocketAddr>>>);

impl Reserved {
    fn is(&self, client: SocketAddr) -> bool {
        self.0.lock().is_ok_and(|place| *place == Some(client))
    }
}

/// What every connection needs.
#[derive(Clone)]
struct Shared {
    events: broadcast::Sender<Event>,
    commands: mpsc::Sender<Received>,
    cancel: CancellationToken,
    tasks: TaskTracker,
}

async fn accept(listener: TcpListener, shared: Shared, reserved: Reserved) {
    let slots = Arc::new(Semaphore::new(MAX_CLIENTS));
    let (tasks, cancel) = (shared.tasks.clone(), shared.cancel.clone());
    crate::accept::accept_loop("room", listener, tasks, cancel, |stream, client| {
        let slot = match slots.clone().try_acquire_owned() {
            Ok(slot) => Some(slot),
            // The gateway's own link: its place is kept.
            Err(_) if reserved.is(client) => None,
            Err(_) => {
                warn!(max = MAX_CLIENTS, "too many clients, connection refused");
                return None;
            }
        };
        let shared = shared.clone();
        Some(async move {
            serve(stream, client, shared).await;
            drop(slot);
        })
    })
    .await;
}

/// Serves one client until it leaves, fails, or the room stops.
async fn serve(stream: TcpStream, client: SocketAddr, shared: Shared) {
    if let Err(error) = stream.set_nodelay(true) {
        debug!(%client, %error, "cannot disable Nagle's algorithm");
    }
    if let Err(error) = socket2::SockRef::from(&stream).set_send_buffer_size(SEND_BUFFER) {
        debug!(%client, %error, "cannot bound the send buffer");
    }
    info!(%client, "client connected");
    // Subscribe before greeting, so no event after the greeting is missed.
    let events = shared.events.subscribe();
    let (reader, writer) = stream.into_split();
    let why = tokio::select! {
        _ = shared.cancel.cancelled() => "room stopped",
        why = read_commands(reader, client, shared.commands.clone()) => why,
        why = write_events(writer, client, events) => why,
    };
    info!(%client, why, "client disconnected");
}

async fn read_commands(
    reader: OwnedReadHalf,
    client: SocketAddr,
    commands: mpsc::Sender<Received>,
) -> &'static str {
    let mut frames = FramedRead::new(reader, JsonFrames::<Command>::new());
    while let Some(item) = frames.next().await {
        match item {
            Ok(Ok(command)) => {
                if commands
                    .send((client, command, Instant::now()))
                    .await
                    .is_err()
                {
                    return "room stopped";
                }
            }
            Ok(Err(error)) => warn!(%client, %error, "frame dropped"),
            Err(error) => {
                warn!(%client, %error, "read failed");
                return "read failed";
            }
        }
    }
    "closed by the client"
}

async fn write_events(
    writer: OwnedWriteHalf,
    client: SocketAddr,
    mut events: broadcast::Receiver<Event>,
) -> &'static str {
    let mut frames = FramedWrite::new(writer, JsonFrames::<Command>::new());
    let mut next = Event::ready();
    loop {
        match tokio::time::timeout(WRITE_TIMEOUT, frames.send(next)).await {
            Ok(Ok(())) => {}
            Ok(Err(error)) => {
                debug!(%client, %error, "write failed");
                return "write failed";
            }
            Err(_) => {
                warn!(%client, timeout = ?WRITE_TIMEOUT, "client does not read");
                return "not reading";
            }
        }
        next = loop {
            match events.recv().await {
                Ok(event) => break event,
                Err(broadcast::error::RecvError::Lagged(lost)) => {
                    warn!(%client, lost, "client too slow, events dropped");
                }
                Err(broadcast::error::RecvError::Closed) => return "room stopped",
            }
        };
    }
}

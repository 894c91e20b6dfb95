//! The connection to the robot: connects with backoff, then runs one [`Driver`] per connection,
//! writing its commands and feeding it the robot's events and the clock.
//!
//! Backoff waits run on the link's [`Clock`], like every other wait, so a test at a time scale
//! of 50 reconnects fifty times sooner. They double from `reconnect_min_ms` up to
//! `reconnect_max_ms` while attempts fail, and start again from the minimum once a connection
//! was made.

use super::config::RobotConfig;
use super::driver::{Driver, Locale, Output, Timing};
use crate::clock::Clock;
use crate::protocol::{Axis, Command, Event, JsonFrames, SonarReport};
use crate::supervisor::{RobotEvent, RobotRequest, Sonar, SonarReading};
use futures_util::{SinkExt, StreamExt};
use shared::Backoff;
use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpSocket, TcpStream};
use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;
use tokio_util::codec::{FramedRead, FramedWrite};
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

/// The longest frame read from the robot: its events are under 200 bytes, so this only bounds
/// what a broken robot can make the link buffer.
pub(crate) const MAX_FRAME_LEN: usize = 4 * 1024;

/// Real time a connection attempt may take before it counts as failed.
pub(crate) const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// Real time a robot may take to accept a command before the connection counts as lost.
pub(crate) const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// Told the local address the link is about to connect from, before it connects: how a
/// built-in room keeps a place for the gateway's own link.
pub(crate) type Announce = std::sync::Arc<dyn Fn(SocketAddr) + Send + Sync>;

/// Runs the link until shutdown or until the application drops its end.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn run(
    config: RobotConfig,
    tiles: (u16, u16),
    address: String,
    announce: Option<Announce>,
    clock: Clock,
    shutdown: CancellationToken,
    mut requests: mpsc::Receiver<RobotRequest>,
    events: mpsc::Sender<RobotEvent>,
) {
    let timing = Timing::new(&config, clock.scale());
    let locale = Locale::new(&config, tiles, clock.scale());
    let names = SonarNames::new(&config, tiles);
    let mut backoff = Backoff::new(
        Duration::from_millis(config.reconnect_min_ms),
        Duration::from_millis(config.reconnect_max_ms),
    );
    // `None` until the first attempt, so the first failure is reported too.
    let mut connected: Option<bool> = None;
    let mut ever_connected = false;
    loop {
        let attempt = tokio::time::timeout(CONNECT_TIMEOUT, connect(&address, announce.as_ref()));
        let Some(attempt) = disconnected(attempt, &mut requests, &shutdown).await else {
            return;
        };
        let reason = match attempt {
            Ok(Ok(stream)) => {
                backoff.reset();
                if let Err(error) = stream.set_nodelay(true) {
                    debug!(%error, "cannot disable Nagle's algorithm");
                }
                info!(%address, "robot connected");
                if std::mem::replace(&mut ever_connected, true) {
                    metrics::counter!(crate::metrics::ROBOT_RECONNECTS).increment(1);
                }
                connected = Some(true);
                if events.send(RobotEvent::Connected).await.is_err() {
                    return;
                }
                let session = Session {
                    driver: Driver::with_locale(timing, locale.clone()),
                    names: &names,
                    clock,
                    events: &events,
                    run: tracing::Span::none(),
                };
                match session.run(stream, &mut requests, &shutdown).await {
                    End::Lost(reason) => reason,
                    End::Stopped => return,
                }
            }
            Ok(Err(error)) => format!("cannot connect to {address}: {error}"),
            Err(_) => format!("cannot connect to {address}: no answer in {CONNECT_TIMEOUT:?}"),
        };
        if connected != Some(false) {
            warn!(%reason, "robot disconnected");
            connected = Some(false);
            if events
                .send(RobotEvent::Disconnected { reason })
                .await
                .is_err()
            {
                return;
            }
        } else {
            debug!(%reason, "robot still unreachable");
        }
        let wait = backoff.next_wait(rand::random());
        if disconnected(clock.sleep(wait), &mut requests, &shutdown)
            .await
            .is_none()
        {
            return;
        }
    }
}

/// Connects to `address`; with `announce`, from a local port bound first and announced, which
/// needs `address` to be an IP address and port.
async fn connect(address: &str, announce: Option<&Announce>) -> std::io::Result<TcpStream> {
    let Some(announce) = announce else {
        return TcpStream::connect(address).await;
    };
    let target: SocketAddr = address
        .parse()
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let socket = if target.is_ipv4() {
        TcpSocket::new_v4()?
    } else {
        TcpSocket::new_v6()?
    };
    // The room is on loopback: binding to its address picks the address it will see.
    socket.bind(SocketAddr::new(target.ip(), 0))?;
    announce(socket.local_addr()?);
    socket.connect(target).await
}

/// Runs `work` while no robot is connected, dropping the requests that arrive meanwhile (so a
/// stale action never runs on the next connection). `None` if the link is to stop.
async fn disconnected<T>(
    work: impl Future<Output = T>,
    requests: &mut mpsc::Receiver<RobotRequest>,
    shutdown: &CancellationToken,
) -> Option<T> {
    tokio::pin!(work);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return None,
            done = &mut work => return Some(done),
            request = requests.recv() => match request {
                Some(request) => info!(?request, "robot not connected: request dropped"),
                None => return None,
            },
        }
    }
}

/// How a connection ended.
enum End {
    /// The robot is gone, for this reason; try again.
    Lost(String),
    /// The link is to stop.
    Stopped,
}

/// The configured sonar names, to tell the start's sonar from the end's.
struct SonarNames {
    start: String,
    end: String,
    /// The room by `[robot.geometry]`, to put a reading on a tile.
    geometry: shared::pose::Geometry,
    start_at: shared::pose::SonarPlace,
    end_at: shared::pose::SonarPlace,
}

impl SonarNames {
    fn new(config: &RobotConfig, tiles: (u16, u16)) -> Self {
        let g = &config.geometry;
        SonarNames {
            start: config.sonar_start.clone(),
            end: config.sonar_end.clone(),
            geometry: shared::pose::Geometry {
                floor: (g.floor_x, g.floor_y),
                tiles,
                wall_clearance: config.wall_clearance,
                sonar_band: g.sonar_band,
            },
            start_at: g.sonar_start_at.clone(),
            end_at: g.sonar_end_at.clone(),
        }
    }

    fn reading(&self, report: SonarReport) -> SonarReading {
        let (sonar, place) = if report.sonar_name == self.start {
            (Sonar::Start, Some(&self.start_at))
        } else if report.sonar_name == self.end {
            (Sonar::End, Some(&self.end_at))
        } else {
            (Sonar::Other(report.sonar_name), None)
        };
        SonarReading {
            sonar,
            tile: place.map(|p| self.geometry.sonar_tile(p, report.distance)),
            distance: report.distance,
            axis: match report.axis {
                Axis::X => "x".into(),
                Axis::Y => "y".into(),
            },
        }
    }
}

/// One connection's state.
struct Session<'a> {
    driver: Driver,
    names: &'a SonarNames,
    clock: Clock,
    events: &'a mpsc::Sender<RobotEvent>,
    /// The run under way since its `Begin`, whose id every line the driver logs carries.
    run: tracing::Span,
}

impl Session<'_> {
    async fn run(
        mut self,
        stream: TcpStream,
        requests: &mut mpsc::Receiver<RobotRequest>,
        shutdown: &CancellationToken,
    ) -> End {
        let (reader, writer) = stream.into_split();
        let mut heard = listen(reader, self.clock);
        let mut outgoing = FramedWrite::new(writer, JsonFrames::<Event>::new());
        if let Err(reason) = send(&mut outgoing, Command::Alarm).await {
            return End::Lost(reason);
        }
        let mut out = Vec::new();
        loop {
            let deadline = self.driver.deadline();
            tokio::select! {
                // What the robot said first: a collision heard before an action's deadline
                // belongs to that action, even when the deadline's turn comes in the same poll.
                biased;
                _ = shutdown.cancelled() => {
                    if self.driver.is_turning() {
                        // A turn cannot be interrupted: the alarm goes once it is over, so the
                        // robot stays put after it (bounded, should the robot go quiet).
                        let turn = until(self.clock, deadline);
                        let _ = tokio::time::timeout(Duration::from_secs(2), turn).await;
                    }
                    // Best effort: leave the robot standing when the gateway stops.
                    let _ = send(&mut outgoing, Command::Alarm).await;
                    return End::Stopped;
                }
                item = heard.receiver.recv() => match item {
                    Some((at, Ok(Ok(event)))) => {
                        if !self.robot_event(at, event, &mut out) {
                            return End::Stopped;
                        }
                    }
                    Some((_, Ok(Err(error)))) => warn!(%error, "frame from the robot dropped"),
                    Some((_, Err(error))) => return End::Lost(format!("read failed: {error}")),
                    None => return End::Lost("the robot closed the connection".into()),
                },
                request = requests.recv() => match request {
                    Some(request) => self.request(request, &mut out),
                    None => return End::Stopped,
                },
                _ = until(self.clock, deadline) => {
                    let now = self.clock.now().max(deadline.unwrap_or_default());
                    let run = self.run.clone();
                    run.in_scope(|| self.driver.tick(now, &mut out));
                }
            }
            for output in out.drain(..) {
                match output {
                    Output::Send(command) => {
                        if let Err(reason) = send(&mut outgoing, command).await {
                            return End::Lost(reason);
                        }
                    }
                    Output::Emit(event) => {
                        if self.events.send(event).await.is_err() {
                            return End::Stopped;
                        }
                    }
                }
            }
        }
    }

    /// Hands a request to the driver; a run begins or ends its span.
    fn request(&mut self, request: RobotRequest, out: &mut Vec<Output>) {
        if let RobotRequest::Begin { run, .. } = request {
            self.run = match run {
                0 => tracing::Span::none(),
                run => tracing::info_span!("run", run),
            };
        }
        let run = self.run.clone();
        run.in_scope(|| self.driver.request(self.clock.now(), request, out));
        // A run ends with its alarm.
        if request == RobotRequest::Alarm {
            self.run = tracing::Span::none();
        }
    }

    /// Handles one event from the robot; `false` if the application has gone.
    fn robot_event(&mut self, at: Duration, event: Event, out: &mut Vec<Output>) -> bool {
        let run = self.run.clone();
        let _in_run = run.enter();
        match event {
            Event::Collision(collision) => {
                self.driver.collision(at, &collision.object_name, out);
            }
            Event::SonarActivated(report) => {
                self.driver.sonar(&report.sonar_name, report.distance, out);
                let reading = self.names.reading(report);
                match self.events.try_send(RobotEvent::Sonar(reading)) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        debug!("application behind: sonar report dropped")
                    }
                    Err(TrySendError::Closed(_)) => return false,
                }
            }
            Event::WebpageReady(_) => debug!("robot's room ready"),
        }
        true
    }
}

/// Writes one command as one whole frame (the codec encodes it into one buffer, flushed in one
/// write), so the original, which does not join partial reads, never sees half a frame.
/// What the robot sent, each with the time it was read.
type Heard = (
    Duration,
    Result<Result<Event, crate::protocol::FrameError>, std::io::Error>,
);

/// How many frames the listener reads ahead of the session.
const HEARD_BACKLOG: usize = 256;

/// The listener: a task of its own that only reads the socket and stamps each frame with the
/// time it was read, so the time of a collision is the socket's and not the session's, which
/// may be waiting on the application or the robot's writes; it ends with the session.
struct Listener {
    receiver: mpsc::Receiver<Heard>,
    _task: tokio_util::task::AbortOnDropHandle<()>,
}

fn listen(reader: tokio::net::tcp::OwnedReadHalf, clock: Clock) -> Listener {
    let (sender, receiver) = mpsc::channel(HEARD_BACKLOG);
    let task = tokio::spawn(async move {
        let mut incoming = FramedRead::new(
            reader,
            JsonFrames::<Event>::with_max_frame_len(MAX_FRAME_LEN),
        );
        while let Some(item) = incoming.next().await {
            let failed = item.is_err();
            if sender.send((clock.now(), item)).await.is_err() || failed {
                break;
            }
        }
    });
    Listener {
        receiver,
        _task: tokio_util::task::AbortOnDropHandle::new(task),
    }
}

async fn send(
    outgoing: &mut FramedWrite<OwnedWriteHalf, JsonFrames<Event>>,
    command: Command,
) -> Result<(), String> {
    debug!(?command, "to the robot");
    match tokio::time::timeout(WRITE_TIMEOUT, outgoing.send(command)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(error)) => Err(format!("write failed: {error}")),
        Err(_) => Err(format!("the robot read nothing for {WRITE_TIMEOUT:?}")),
    }
}

/// Waits until the simulated time `deadline`, or forever without one.
async fn until(clock: Clock, deadline: Option<Duration>) {
    match deadline {
        Some(at) => clock.sleep_until(at).await,
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sonars_are_told_apart_by_their_configured_names() {
        let config = RobotConfig {
            sonar_start: "sonar-1".into(),
            sonar_end: "sonar-2".into(),
            ..RobotConfig::default()
        };
        let names = SonarNames::new(&config, (8, 8));
        let report = |name: &str, axis| SonarReport {
            sonar_name: name.into(),
            distance: -4,
            axis,
        };
        assert_eq!(
            names.reading(report("sonar-1", Axis::Y)),
            SonarReading {
                sonar: Sonar::Start,
                distance: -4,
                axis: "y".into(),
                tile: Some(1),
            }
        );
        assert_eq!(names.reading(report("sonar-2", Axis::X)).sonar, Sonar::End);
        assert_eq!(
            names.reading(report("sonar1", Axis::X)).sonar,
            Sonar::Other("sonar1".into())
        );
    }
}

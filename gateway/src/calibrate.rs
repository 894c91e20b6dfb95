//! `ddr calibrate`: measures how long one tile forward takes, with sonar1 as the ruler.
//!
//! The robot's speed depends on its environment (the original's on the browser's frame rate),
//! so `tile_ms` cannot be known in advance. From the start-point, facing north, the robot turns
//! around and drives south along sonar1's axis in forward moves of a known duration, stopping
//! after each one until sonar1 reports the same distance twice in a row (so a report sent while
//! it still moved is not taken). A least-squares line through distance against forward time so
//! far gives the speed, and `tile_ms` = tile size / speed. Then the robot turns north and
//! drives back at the measured speed with the link keeping its pose estimate (sonar1 sees it
//! all along the column; at the start tile the link touches the top wall and recentres), so it
//! ends on the start tile's centre, ready for START. Last it measures `wall_clearance` with
//! sonar1 from the wall back (see [`wall_stop`]).
//!
//! Why this works in the virtual room: sonar1 sees the robot while its centre is within 1.5
//! units of sonar1's column, and driving straight south keeps the centre exactly on column 0's
//! centre line, so sonar1 keeps reporting all the way, with a distance growing by one tile per
//! tile. Its distances are truncated to whole units; the fit over a whole column averages that
//! out. A move that is blocked (the robot is faster than assumed and reaches the bottom wall)
//! is backed up and ends the measurement; the moves before it are enough.

use crate::clock::Clock;
use crate::config::{Config, Overrides, RobotOverride, DEFAULT_FILE};
use crate::files::{write_atomic, Access};
use crate::robot::{self, RobotConfig, RobotLink};
use crate::room::{self, RoomConfig};
use crate::supervisor::{RobotEvent, RobotRequest, Sonar};
use anyhow::Context;
use shared::{Action, Heading, Pos, Pose};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

/// Arguments of `ddr calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The robot's host:port. Default: `[robot] address` from --config, else a built-in virtual
    /// room started on loopback (a demo).
    #[arg(long, value_name = "HOST:PORT")]
    pub(crate) robot: Option<String>,
    /// Tiles along one side of the room's grid.
    #[arg(long, default_value_t = 8)]
    pub(crate) tiles: u32,
    /// The room's side in floor units (the unit sonar distances are reported in).
    #[arg(long, default_value_t = 24.0)]
    pub(crate) floor_size: f64,
    /// The configuration file: its `[robot]` table gives the timing to start from and the sonar
    /// names, and `--write` stores the result there.
    #[arg(long, value_name = "FILE")]
    pub(crate) config: Option<PathBuf>,
    /// Write the measured `tile_ms` into the `[robot]` table of --config (created if missing).
    #[arg(long, requires = "config")]
    pub(crate) write: bool,
    /// How many times faster than real time the robot runs: 1 for a real robot or the original
    /// environment; the built-in virtual room runs at this scale too.
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    pub(crate) time_scale: f64,
}

/// One stop on the way: the forward time driven so far and what sonar1 reported there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Milliseconds of forward moves since the start-point.
    pub(crate) moved_ms: f64,
    /// sonar1's distance, in floor units.
    pub distance: i64,
}

/// What a calibration measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The readings the fit went through.
    pub samples: Vec<Sample>,
    /// Floor units per millisecond of forward move.
    pub speed: f64,
    /// Root mean square distance of the readings from the fitted line, in floor units.
    pub(crate) residual: f64,
    /// The side of one tile, in floor units.
    pub(crate) tile_size: f64,
    /// How long one tile forward takes at that speed.
    pub tile_ms: u64,
    /// What sonar1 reported once the robot was back, if it saw it.
    pub back_at: Option<i64>,
    /// How far from the top wall the robot's centre stops when the wall stops it, if sonar1's
    /// readings could tell.
    pub wall_clearance: Option<Clearance>,
    /// Set when the speed changed while measuring: the page's frame rate was too unsteady for
    /// `tile_ms` to be trusted.
    pub(crate) unsteady: Option<Unsteady>,
}

/// The speed over the first half of the readings against the second half's, when they
/// disagree by more than [`UNSTEADY_RATIO`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Unsteady {
    pub(crate) first: f64,
    pub(crate) second: f64,
}

/// How far apart the two halves' speeds may be before the measurement is not trusted: the
/// truncated readings of half a column already make them differ by up to a tenth or so.
pub(crate) const UNSTEADY_RATIO: f64 = 1.25;

/// Whether the speed changed between the first and the second half of `samples` (each half
/// fitted on its own, sharing the middle reading).
pub(crate) fn unsteadiness(samples: &[Sample]) -> Option<Unsteady> {
    if samples.len() < 5 {
        return None;
    }
    let middle = samples.len() / 2;
    let first = fit(&samples[..=middle])?.slope.abs();
    let second = fit(&samples[middle..])?.slope.abs();
    let (slow, fast) = (first.min(second), first.max(second));
    (slow <= f64::EPSILON || fast / slow > UNSTEADY_RATIO).then_some(Unsteady { first, second })
}

/// A distance known to lie within `within` of `units`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    pub units: f64,
    pub(crate) within: f64,
}

/// How to drive the robot while measuring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// The most forward moves to make (one tile each at the assumed speed).
    pub(crate) steps: u32,
    /// The side of one tile, in floor units.
    pub(crate) tile_size: f64,
}

impl Plan {
    /// Drives the whole column of a room `tiles` tiles long, `floor_size` units deep.
    pub fn for_room(tiles: u32, floor_size: f64) -> Self {
        Plan {
            steps: tiles.saturating_sub(1),
            tile_size: floor_size / f64::from(tiles.max(1)),
        }
    }
}

/// Why a calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The robot could not be reached.
    #[error("cannot reach the robot: {0}")]
    Unreachable(String),
    /// The link dropped during the measurement.
    #[error("robot link lost: {0}")]
    LinkLost(String),
    /// The start sonar reported nothing stable.
    #[error(
        "sonar `{sonar}` does not see the robot; put it on the start-point facing north, and check robot.sonar_start"
    )]
    NotSeen {
        /// The configured name of the start sonar.
        sonar: String,
    },
    /// The robot did something it was not asked to, or nothing at all.
    #[error("the robot did not finish {0:?} in time")]
    Stuck(Action),
    /// Too few readings for a line.
    #[error("the first forward move was blocked: nothing to measure (is the robot facing north at the start-point?)")]
    TooFewSamples,
    /// The readings do not change with the distance driven.
    #[error(
        "sonar distances do not change as the robot moves: it does not move along sonar1's axis"
    )]
    NoMotion,
    /// The arguments describe no room.
    #[error("{0}")]
    Arguments(&'static str),
    /// The configuration file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The configuration file is not TOML or has a `[robot]` that is not a table.
    #[error("{path}: {problem}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
}

/// How long, in simulated time, a stable sonar reading may take: a report comes at most every
/// 0.8 s, and two are needed.
const READING_PATIENCE: Duration = Duration::from_secs(5);

/// Real time the robot may take beyond an action's own duration before it counts as stuck.
const ACTION_PATIENCE: Duration = Duration::from_secs(10);

/// Real time to wait for the first connection.
const CONNECT_PATIENCE: Duration = Duration::from_secs(10);

/// Drives the measurement over `link`, whose config's `tile_ms` is the duration of each forward
/// move, and returns what it found. The robot must stand on the start-point facing north.
pub async fn measure(
    link: &mut RobotLink,
    clock: Clock,
    config: &RobotConfig,
    plan: Plan,
) -> Result<Calibration, CalibrateError> {
    if !(plan.tile_size.is_finite() && plan.tile_size > 0.0) || plan.steps == 0 {
        return Err(CalibrateError::Arguments(
            "the room needs at least 2 tiles and a floor size above 0",
        ));
    }
    let mut robot = Driving {
        link,
        clock,
        config,
    };
    robot.connected().await?;
    let mut samples = vec![Sample {
        moved_ms: 0.0,
        distance: robot.stable_reading().await?,
    }];
    robot.turn_around().await?;
    let mut forwards = 0;
    while forwards < plan.steps {
        if !robot.forward().await? {
            info!(after = forwards, "blocked: the end of sonar1's column");
            robot.act(Action::BackUp).await?;
            break;
        }
        forwards += 1;
        samples.push(Sample {
            moved_ms: f64::from(forwards) * config.tile_ms as f64,
            distance: robot.stable_reading().await?,
        });
        info!(sample = ?samples.last(), "sonar reading");
    }
    if samples.len() < 2 {
        robot.turn_around().await?;
        return Err(CalibrateError::TooFewSamples);
    }
    let line = fit(&samples).ok_or(CalibrateError::NoMotion)?;
    let speed = line.slope.abs();
    if speed < f64::EPSILON {
        return Err(CalibrateError::NoMotion);
    }
    let tile_ms = (plan.tile_size / speed).round() as u64;
    // Back to the start tile at the measured speed, with the link keeping its pose estimate:
    // sonar1 sees the robot all along its column, and the top wall, which the start tile lies
    // against, stops it; the link then recentres it on the start tile's centre.
    robot.turn_around().await?;
    robot.request(RobotRequest::Retime { tile_ms }).await?;
    // Where the robot is, by the fitted line at the last stop: sonar1 reads trunc(s − y), so
    // y lies half a unit past s − d on average.
    let driven = samples.last().map_or(0.0, |s| s.moved_ms);
    let sonar_y = config.geometry.sonar_start_at.y;
    let y = sonar_y - (line.intercept + line.slope * driven) + 0.5;
    let row = (y / plan.tile_size)
        .floor()
        .clamp(0.0, f64::from(plan.steps)) as u16;
    robot
        .request(RobotRequest::Begin(Pose {
            pos: Pos::new(0, row),
            heading: Heading::North,
        }))
        .await?;
    for _ in 0..row {
        if !robot.forward().await? {
            warn!("blocked on the way back: the top wall came early");
            robot.act(Action::BackUp).await?;
            break;
        }
    }
    let back_at = robot.stable_reading().await.ok();
    let wall_clearance = match back_at {
        Some(_) => robot.wall_clearance(speed, plan.tile_size, sonar_y).await?,
        None => None,
    };
    let unsteady = unsteadiness(&samples);
    if let Some(u) = unsteady {
        warn!(
            first = u.first,
            second = u.second,
            "the speed changed while measuring: the frame rate is unsteady"
        );
    }
    Ok(Calibration {
        samples,
        speed,
        residual: line.residual,
        tile_size: plan.tile_size,
        tile_ms,
        back_at,
        wall_clearance,
        unsteady,
    })
}

/// How far back from the wall each reading of [`Driving::wall_clearance`] is taken, in units:
/// from the wall to past the start tile's centre.
const CLEARANCE_STEPS: [f64; 9] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0];

/// Where the robot's centre can be along sonar1's axis for a reading `d` of a sonar at `s`:
/// it reports `trunc(s − y)`.
fn interval(s: f64, d: i64) -> (f64, f64) {
    let d = d as f64;
    match d {
        _ if d > 0.0 => (s - d - 1.0, s - d),
        _ if d < 0.0 => (s - d, s - d + 1.0),
        _ => (s - 1.0, s + 1.0),
    }
}

/// Where the wall stop must be for readings `(back, d)` taken `back` units from it: the
/// stretch of the candidates (every 0.05 unit over `0..=limit`) that the most readings agree
/// with, as its middle and half its width; `None` when no candidate suits half of them.
pub(crate) fn wall_stop(readings: &[(f64, i64)], sonar: f64, limit: f64) -> Option<Clearance> {
    let candidates: Vec<f64> = (0..=(limit / 0.05).round() as usize)
        .map(|i| i as f64 * 0.05)
        .collect();
    let agree = |y: f64| {
        readings
            .iter()
            .filter(|&&(back, d)| {
                let (lo, hi) = interval(sonar, d);
                (lo - 1e-9..=hi + 1e-9).contains(&(y + back))
            })
            .count()
    };
    let best = candidates.iter().map(|&y| agree(y)).max()?;
    if best * 2 < readings.len() {
        return None;
    }
    let fits: Vec<f64> = candidates
        .into_iter()
        .filter(|&y| agree(y) == best)
        .collect();
    let (lo, hi) = (*fits.first()?, *fits.last()?);
    Some(Clearance {
        units: (lo + hi) / 2.0,
        within: (hi - lo) / 2.0 + 0.05,
    })
}

/// A least-squares line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Line {
    /// Floor units per millisecond (signed as the sonar's distances).
    pub(crate) slope: f64,
    /// The distance at time zero.
    pub(crate) intercept: f64,
    /// Root mean square distance of the points from the line.
    pub(crate) residual: f64,
}

/// Fits distance against forward time; `None` without two different times.
pub(crate) fn fit(samples: &[Sample]) -> Option<Line> {
    let n = samples.len() as f64;
    if samples.len() < 2 {
        return None;
    }
    let mean_x = samples.iter().map(|s| s.moved_ms).sum::<f64>() / n;
    let mean_y = samples.iter().map(|s| s.distance as f64).sum::<f64>() / n;
    let sxx: f64 = samples.iter().map(|s| (s.moved_ms - mean_x).powi(2)).sum();
    if sxx <= f64::EPSILON {
        return None;
    }
    let sxy: f64 = samples
        .iter()
        .map(|s| (s.moved_ms - mean_x) * (s.distance as f64 - mean_y))
        .sum();
    let slope = sxy / sxx;
    let intercept = mean_y - slope * mean_x;
    let squares: f64 = samples
        .iter()
        .map(|s| (s.distance as f64 - (intercept + slope * s.moved_ms)).powi(2))
        .sum();
    Some(Line {
        slope,
        intercept,
        residual: (squares / n).sqrt(),
    })
}

/// The robot link, driven one action at a time.
struct Driving<'a> {
    link: &'a mut RobotLink,
    clock: Clock,
    config: &'a RobotConfig,
}

impl Driving<'_> {
    async fn connected(&mut self) -> Result<(), CalibrateError> {
        let first = tokio::time::timeout(CONNECT_PATIENCE, self.link.events.recv()).await;
        match first {
            Ok(Some(RobotEvent::Connected)) => Ok(()),
            Ok(Some(RobotEvent::Disconnected { reason })) => {
                Err(CalibrateError::Unreachable(reason))
            }
            Ok(Some(other)) => Err(CalibrateError::Unreachable(format!(
                "unexpected {other:?} before connecting"
            ))),
            Ok(None) => Err(CalibrateError::Unreachable("the link stopped".into())),
            Err(_) => Err(CalibrateError::Unreachable(format!(
                "no connection in {CONNECT_PATIENCE:?}"
            ))),
        }
    }

    /// The next event, failing if the link is lost.
    async fn event(&mut self) -> Result<RobotEvent, CalibrateError> {
        match self.link.events.recv().await {
            Some(RobotEvent::Disconnected { reason }) => Err(CalibrateError::LinkLost(reason)),
            Some(event) => Ok(event),
            None => Err(CalibrateError::LinkLost("the link stopped".into())),
        }
    }

    async fn request(&mut self, request: RobotRequest) -> Result<(), CalibrateError> {
        self.link
            .requests
            .send(request)
            .await
            .map_err(|_| CalibrateError::LinkLost("the link stopped".into()))
    }

    /// Carries out `action`; `false` if it was a forward move that was blocked.
    async fn act(&mut self, action: Action) -> Result<bool, CalibrateError> {
        self.request(RobotRequest::Act(action)).await?;
        let longest = Duration::from_millis(self.config.tile_ms.max(self.config.turn_ms));
        let patience = ACTION_PATIENCE + self.clock.to_real(longest);
        let outcome = tokio::time::timeout(patience, async {
            loop {
                match self.event().await? {
                    RobotEvent::Done(done) if done == action => return Ok(true),
                    RobotEvent::Blocked { .. } if action == Action::Forward => return Ok(false),
                    RobotEvent::Stalled => return Err(CalibrateError::Stuck(action)),
                    _ => {}
                }
            }
        })
        .await;
        outcome.unwrap_or(Err(CalibrateError::Stuck(action)))
    }

    async fn forward(&mut self) -> Result<bool, CalibrateError> {
        self.act(Action::Forward).await
    }

    /// Two right turns: from north to south, or back.
    async fn turn_around(&mut self) -> Result<(), CalibrateError> {
        for _ in 0..2 {
            self.act(Action::TurnRight).await?;
        }
        Ok(())
    }

    /// A timed move outside any action; whether something stopped it.
    async fn nudge(&mut self, forward: bool, ms: u64) -> Result<bool, CalibrateError> {
        self.request(RobotRequest::Nudge { forward, ms }).await?;
        let patience = ACTION_PATIENCE + self.clock.to_real(Duration::from_millis(ms));
        let outcome = tokio::time::timeout(patience, async {
            loop {
                if let RobotEvent::Nudged { blocked } = self.event().await? {
                    return Ok(blocked);
                }
            }
        })
        .await;
        let action = if forward {
            Action::Forward
        } else {
            Action::BackUp
        };
        outcome.unwrap_or(Err(CalibrateError::Stuck(action)))
    }

    /// From the start tile, facing north: where the top wall stops the robot's centre. The
    /// robot drives into the wall, then back from it by each of [`CLEARANCE_STEPS`] and into
    /// it again, with sonar1's reading at each place: every reading bounds the wall stop to a
    /// unit, shifted by how far back it was taken, and together they narrow it to about one
    /// frame's step. Then it returns to the tile's centre. `None` if no wall stopped it.
    async fn wall_clearance(
        &mut self,
        speed: f64,
        tile: f64,
        sonar_y: f64,
    ) -> Result<Option<Clearance>, CalibrateError> {
        let ms = |units: f64| (units / speed).round().max(1.0) as u64;
        let mut readings = Vec::new();
        for back in CLEARANCE_STEPS {
            if !self.nudge(true, ms(tile)).await? {
                warn!("no wall stopped the robot north of the start tile: wall_clearance not measured");
                return Ok(None);
            }
            if back > 0.0 {
                self.nudge(false, ms(back)).await?;
            }
            readings.push((back, self.stable_reading().await?));
        }
        info!(?readings, "sonar1 from the wall back");
        let found = wall_stop(&readings, sonar_y, tile);
        // Back to the centre, from where the last reading was taken.
        let last = CLEARANCE_STEPS[CLEARANCE_STEPS.len() - 1];
        let at = found.map_or(tile / 2.0, |c| c.units + last);
        let to_centre = tile / 2.0 - at;
        if to_centre.abs() > 0.05 {
            // Facing north: backward is south, away from the wall.
            self.nudge(to_centre < 0.0, ms(to_centre.abs())).await?;
        }
        if found.is_none() {
            warn!(
                ?readings,
                "sonar1's readings from the wall back disagree: wall_clearance not measured"
            );
        }
        Ok(found)
    }

    /// The start sonar's distance once it reports the same twice in a row.
    async fn stable_reading(&mut self) -> Result<i64, CalibrateError> {
        let patience = self.clock.to_real(READING_PATIENCE);
        let reading = tokio::time::timeout(patience, async {
            let mut last = None;
            loop {
                if let RobotEvent::Sonar(reading) = self.event().await? {
                    if reading.sonar != Sonar::Start {
                        continue;
                    }
                    if last == Some(reading.distance) {
                        return Ok(reading.distance);
                    }
                    last = Some(reading.distance);
                }
            }
        })
        .await;
        reading.unwrap_or_else(|_| {
            Err(CalibrateError::NotSeen {
                sonar: self.config.sonar_start.clone(),
            })
        })
    }
}

/// The robot's configuration, loaded as `ddr serve` loads it (the file at `path` if it exists,
/// the `DDR_` environment, then `overrides`); defaults where nothing says otherwise.
pub fn read_robot_config(
    path: Option<&Path>,
    overrides: &Overrides,
) -> Result<RobotConfig, CalibrateError> {
    let loaded = match path {
        Some(path) => Config::load_if_there(path, overrides),
        None => Config::load(None, overrides),
    };
    loaded
        .map(|config| config.robot)
        .map_err(|error| CalibrateError::ConfigFile {
            path: path.unwrap_or(Path::new(DEFAULT_FILE)).into(),
            problem: error.to_string(),
        })
}

/// Sets every `(key, value)` in the `[robot]` table of the TOML file at `path`, in one write,
/// keeping everything else as it was, comments included. A missing file is created.
///
/// Written atomically: a temporary file in the same folder, synced, then renamed over the old
/// one, so a crash leaves the old file or the new one, never half of one.
pub(crate) fn write_robot_keys(
    path: &Path,
    keys: &[(&str, toml_edit::Value)],
) -> Result<(), CalibrateError> {
    let io = |source| CalibrateError::Io {
        path: path.into(),
        source,
    };
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(error) => return Err(io(error)),
    };
    let mut document: toml_edit::DocumentMut =
        text.parse()
            .map_err(|error: toml_edit::TomlError| CalibrateError::ConfigFile {
                path: path.into(),
                problem: error.to_string(),
            })?;
    let robot = document
        .entry("robot")
        .or_insert_with(toml_edit::table)
        .as_table_like_mut()
        .ok_or_else(|| CalibrateError::ConfigFile {
            path: path.into(),
            problem: "`robot` must be a table".into(),
        })?;
    for (key, value) in keys {
        match robot.get_mut(key).and_then(|item| item.as_value_mut()) {
            // Replace only the value, so a comment after it on its line stays.
            Some(old) => {
                let decor = old.decor().clone();
                *old = value.clone();
                *old.decor_mut() = decor;
            }
            None => {
                robot.insert(key, toml_edit::Item::Value(value.clone()));
            }
        }
    }
    write_atomic(path, document.to_string().as_bytes(), Access::AsBefore).map_err(io)
}

/// Runs `ddr calibrate`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.tiles < 2 || !(args.floor_size.is_finite() && args.floor_size > 0.0) {
        anyhow::bail!("--tiles must be at least 2 and --floor-size above 0");
    }
    let overrides = Overrides {
        robot: args.robot.clone().map(|address| RobotOverride { address }),
        ..Overrides::default()
    };
    let config = read_robot_config(args.config.as_deref(), &overrides)?;
    let clock = Clock::scaled(args.time_scale)?;
    let plan = Plan::for_room(args.tiles, args.floor_size);
    let side = u16::try_from(args.tiles.min(256)).unwrap_or(256);
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    let calibration = runtime.block_on(async {
        let address = args.robot.clone().or_else(|| config.address.clone());
        let room = match address {
            Some(_) => None,
            None => {
                let room_config = RoomConfig::default_room().context("the shipped default room")?;
                let loopback = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
                Some(room::spawn(room_config, loopback, args.time_scale).await?)
            }
        };
        let address = match (&address, &room) {
            (Some(address), _) => address.clone(),
            (None, Some(room)) => room.local_addr().to_string(),
            (None, None) => anyhow::bail!("no robot to calibrate"),
        };
        eprintln!(
            "calibrating the robot at {address}{}",
            if room.is_some() {
                " (built-in virtual room)"
            } else {
                ""
            }
        );
        let shutdown = CancellationToken::new();
        let mut link = robot::spawn(
            config.clone(),
            (side, side),
            address,
            None,
            clock,
            shutdown.clone(),
        );
        let measured = measure(&mut link, clock, &config, plan).await;
        shutdown.cancel();
        if let Some(room) = room {
            room.shutdown().await;
        }
        Ok::<_, anyhow::Error>(measured?)
    })?;
    print_report(&calibration, &config, &args);
    if let Some(u) = calibration.unsteady {
        println!(
            "warning: the speed changed while measuring ({:.5} then {:.5} floor units per ms): \
             the robot's frame rate is too unsteady to trust this tile_ms. The gateway follows \
             the speed as it runs, but run this again when the page renders steadily (a small \
             window, nothing else busy)",
            u.first, u.second
        );
    }
    if args.write {
        if let Some(path) = &args.config {
            let tile_ms = i64::try_from(calibration.tile_ms).unwrap_or(i64::MAX);
            let mut keys = vec![("tile_ms", toml_edit::Value::from(tile_ms))];
            // To the nearest twentieth of a unit: finer than the readings can tell.
            let clearance = calibration
                .wall_clearance
                .map(|c| (c.units * 20.0).round() / 20.0);
            if let Some(units) = clearance {
                keys.push(("wall_clearance", toml_edit::Value::from(units)));
            }
            write_robot_keys(path, &keys)?;
            println!(
                "wrote tile_ms = {}{} to {}",
                calibration.tile_ms,
                clearance.map_or(String::new(), |c| format!(" and wall_clearance = {c}")),
                path.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_report(calibration: &Calibration, config: &RobotConfig, args: &Args) {
    println!(
        "{} readings of sonar `{}` (forward time → distance):",
        calibration.samples.len(),
        config.sonar_start
    );
    for sample in &calibration.samples {
        println!("  {:>7.0} ms  {:>4}", sample.moved_ms, sample.distance);
    }
    println!(
        "speed: {:.5} floor units per ms (fit residual {:.2} units)",
        calibration.speed, calibration.residual
    );
    println!(
        "tile: {:.3} floor units ({} / {} tiles)",
        calibration.tile_size, args.floor_size, args.tiles
    );
    println!("tile_ms = {} (was {})", calibration.tile_ms, config.tile_ms);
    match calibration.wall_clearance {
        Some(c) => println!(
            "wall_clearance = {:.2} ± {:.2} floor units from the wall to the stopped centre (was {})",
            c.units, c.within, config.wall_clearance
        ),
        None => println!("wall_clearance: not measured (sonar1's readings by the wall did not tell)"),
    }
    let start = calibration.samples.first().map(|s| s.distance);
    match calibration.back_at {
        Some(back) if Some(back) == start => {
            println!("back at the start-point (sonar reads {back})")
        }
        Some(back) => println!(
            "warning: back, but sonar reads {back} instead of {}",
            start.unwrap_or_default()
        ),
        None => println!("warning: the sonar does not see the robot after driving back"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sets `tile_ms` alone.
    fn write_tile_ms(path: &Path, tile_ms: u64) -> Result<(), CalibrateError> {
        let value = i64::try_from(tile_ms).unwrap_or(i64::MAX);
        write_robot_keys(path, &[("tile_ms", toml_edit::Value::from(value))])
    }

    fn samples(points: &[(f64, i64)]) -> Vec<Sample> {
        points
            .iter()
            .map(|&(moved_ms, distance)| Sample { moved_ms, distance })
            .collect()
    }

    /// sonar1's readings down the column of a robot at `speed` units per ms for the first
    /// `change_at` tiles of 250 ms and `after` units per ms from then on.
    fn column(speed: f64, after: f64, change_at: usize) -> Vec<Sample> {
        let mut y = 1.3;
        let mut samples = vec![Sample {
            moved_ms: 0.0,
            distance: -(y as i64),
        }];
        for i in 1..8 {
            y += 250.0 * if i <= change_at { speed } else { after };
            samples.push(Sample {
                moved_ms: 250.0 * i as f64,
                distance: -(y as i64),
            });
        }
        samples
    }

    #[test]
    fn a_steady_rate_is_trusted_at_any_speed_and_one_that_halves_is_not() {
        // 60, 30 and 10 frames a second of 0.2 units: 0.012, 0.006, 0.002 units per ms.
        for speed in [0.012, 0.006, 0.002] {
            assert_eq!(unsteadiness(&column(speed, speed, 8)), None, "{speed}");
        }
        let halved = unsteadiness(&column(0.012, 0.006, 3)).expect("unsteady");
        assert!(halved.first > 1.5 * halved.second, "{halved:?}");
        assert!(unsteadiness(&column(0.006, 0.012, 4)).is_some());
    }

    #[test]
    fn the_fit_recovers_the_speed_of_truncated_readings() {
        // The default room: 0.012 units per ms, distances truncated towards zero.
        let points: Vec<(f64, i64)> = (0..8)
            .map(|k| {
                let moved = 250.0 * f64::from(k);
                (moved, -(1.5 + 0.012 * moved).trunc() as i64)
            })
            .collect();
        let line = fit(&samples(&points)).unwrap();
        assert!((line.slope + 0.012).abs() < 1e-9, "{line:?}");
        assert!(line.residual < 1e-9);
        let line = fit(&samples(&[(0.0, 0), (100.0, 3), (200.0, 4), (300.0, 7)])).unwrap();
        assert!((line.slope - 0.022).abs() < 1e-9, "{line:?}");
        assert!(line.residual > 0.1);
    }

    /// sonar1's readings of a robot whose centre stops `stop` units from the wall, taken at
    /// each of the clearance steps back from it (sonar1 on the wall: `trunc(0 − y)`).
    fn from_the_wall(stop: f64) -> Vec<(f64, i64)> {
        CLEARANCE_STEPS
            .iter()
            .map(|&back| (back, (-(stop + back)).trunc() as i64))
            .collect()
    }

    #[test]
    fn r_floor_clean_the_wall_stop_is_read_from_sonar1_as_the_robot_backs_off() {
        // The original's point robot stops within a step of the wall; a square one flush, its
        // centre half a tile out.
        for stop in [0.1, 0.4, 1.5, 0.9] {
            let found = wall_stop(&from_the_wall(stop), 0.0, 3.0).unwrap();
            assert!(
                (found.units - stop).abs() <= found.within && found.within <= 0.2,
                "{stop}: {found:?}"
            );
        }
        // One reading taken while the robot still rolled is outvoted.
        let mut readings = from_the_wall(0.1);
        readings[4].1 = -3;
        let found = wall_stop(&readings, 0.0, 3.0).unwrap();
        assert!((found.units - 0.1).abs() <= found.within, "{found:?}");
        // Readings that fit nowhere say nothing.
        let nonsense: Vec<(f64, i64)> = CLEARANCE_STEPS
            .iter()
            .enumerate()
            .map(|(i, &back)| (back, if i % 2 == 0 { -5 } else { 3 }))
            .collect();
        assert_eq!(wall_stop(&nonsense, 0.0, 3.0), None);
    }

    #[test]
    fn no_line_without_two_different_times() {
        assert_eq!(fit(&samples(&[(0.0, 1)])), None);
        assert_eq!(fit(&samples(&[(250.0, 1), (250.0, 4)])), None);
    }

    #[test]
    fn a_plan_covers_the_column_below_the_start() {
        assert_eq!(
            Plan::for_room(8, 24.0),
            Plan {
                steps: 7,
                tile_size: 3.0
            }
        );
    }

    #[test]
    fn writing_keeps_comments_and_other_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ddr.toml");
        let original = "# My gateway.\n[robot]\n# measured on the lab PC\ntile_ms = 400 # old\nturn_ms = 300\n\n[mqtt]\nbroker = \"mqtt://localhost\"\n";
        std::fs::write(&path, original).unwrap();
        write_tile_ms(&path, 251).unwrap();
        let written = std::fs::read_to_string(&path).unwrap();
        assert_eq!(written, original.replace("tile_ms = 400", "tile_ms = 251"));
        assert_eq!(
            read_robot_config(Some(&path), &Overrides::default())
                .unwrap()
                .tile_ms,
            251
        );
    }

    #[test]
    fn writing_creates_a_missing_file_and_a_missing_table() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.toml");
        write_tile_ms(&path, 260).unwrap();
        assert_eq!(
            read_robot_config(Some(&path), &Overrides::default())
                .unwrap()
                .tile_ms,
            260
        );
        let other = dir.path().join("other.toml");
        std::fs::write(&other, "[lamp]\nperiod_ms = 1000\n").unwrap();
        write_tile_ms(&other, 270).unwrap();
        let text = std::fs::read_to_string(&other).unwrap();
        assert!(text.starts_with("[lamp]\nperiod_ms = 1000\n"), "{text}");
        assert_eq!(
            read_robot_config(Some(&other), &Overrides::default())
                .unwrap()
                .tile_ms,
            270
        );
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            2,
            "no temporary file left behind"
        );
    }

    #[test]
    fn a_robot_key_that_is_not_a_table_is_refused_and_the_file_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, "robot = 3\n").unwrap();
        let error = write_tile_ms(&path, 250).unwrap_err().to_string();
        assert!(error.contains("`robot` must be a table"), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "robot = 3\n");
        std::fs::write(&path, "robot = { tile_ms = 300 }\n").unwrap();
        write_tile_ms(&path, 250).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "robot = { tile_ms = 250 }\n"
        );
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_robot_configuration_takes_the_environment_and_the_robot_flag() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("mine.toml", "[robot]\ntile_ms = 251\n")?;
            jail.set_env("DDR_ROBOT__TURN_MS", "333");
            let path = Path::new("mine.toml");
            let robot =
                read_robot_config(Some(path), &Overrides::default()).map_err(|e| e.to_string())?;
            assert_eq!((robot.tile_ms, robot.turn_ms), (251, 333));
            let flag = Overrides {
                robot: Some(RobotOverride {
                    address: "10.0.0.5:8999".into(),
                }),
                ..Overrides::default()
            };
            let robot = read_robot_config(Some(Path::new("not-yet.toml")), &flag)
                .map_err(|e| e.to_string())?;
            assert_eq!(robot.address.as_deref(), Some("10.0.0.5:8999"));
            assert_eq!(robot.turn_ms, 333);
            Ok(())
        });
    }
}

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

//!
//! # Layout
//! - this file: the subcommand and its report.
//! - [`measure`]: driving the robot through the measurement.
//! - [`fit`]: the arithmetic, pure.
//! - [`config_file`]: the `[robot]` table read and written back.

pub(crate) mod config_file;
pub(crate) mod fit;
pub(crate) mod measure;

pub use config_file::read_robot_config;
pub(crate) use config_file::write_robot_keys;
pub use measure::{measure, Calibration, Plan};

use crate::clock::Clock;
use crate::config::{Overrides, RobotOverride};
use crate::robot::{self, RobotConfig};
use crate::room::{self, RoomConfig};
use anyhow::Context;
use shared::Action;
use std::path::PathBuf;
use std::process::ExitCode;
use tokio_util::sync::CancellationToken;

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

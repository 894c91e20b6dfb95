//! The virtual room: a robot in a simulated room, reached over TCP with the virtual robot's
//! protocol, so it can stand in for the original three.js environment.
//!
//! # Layout
//! - [`config`]: the room as JSON, in the original scene config's terms.
//! - [`world`]: the default physics, a square robot in a pure world stepped one frame at a time.
//! - [`original`]: the original environment's physics, a point robot at a jittering frame
//!   rate, chosen with the scene's `physics` (or `ddr room --physics original`).
//! - [`truth`]: the tiles a scene's obstacles keep the point robot off, to judge learned maps.
//! - [`snapshot`]: the ground truth as data, for the console's "true room" overlay.
//! - [`server`]: the TCP server that runs a world against the clock for any number of clients.
//!
//! `ddr room` runs one on its own; [`spawn`] starts one inside another program, such as the
//! gateway when no external robot is configured. Nothing but the TCP protocol drives the robot;
//! [`RoomHandle::snapshot`] only reads.

pub(crate) mod config;
pub(crate) mod original;
pub(crate) mod server;
pub(crate) mod snapshot;
pub(crate) mod truth;
pub(crate) mod world;

pub use config::{PhysicsModel, RoomConfig};
pub use server::{spawn, RoomHandle, MAX_CLIENTS};
pub use snapshot::RoomSnapshot;
pub use world::World;

use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `ddr room`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The room to simulate, as JSON; the shipped default room when absent.
    #[arg(long, value_name = "FILE")]
    pub(crate) config: Option<PathBuf>,
    /// Where to listen for clients.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8999")]
    pub(crate) listen: SocketAddr,
    /// How much faster than real time the room runs (1 is real time).
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    pub(crate) time_scale: f64,
    /// The rules the room runs by, whatever the room file says: `square` (a robot that keeps
    /// to the grid) or `original` (the original environment's point robot; its parameters come
    /// from the file's `physics`).
    #[arg(long, value_enum)]
    pub(crate) physics: Option<PhysicsModel>,
}

/// Runs `ddr room` until interrupted.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            RoomConfig::from_json(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => RoomConfig::default_room().context("the shipped default room")?,
    };
    if let Some(model) = args.physics {
        config.physics.model = model;
    }
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let room = spawn(config, args.listen, args.time_scale).await?;
        eprintln!("virtual room listening on {}", room.local_addr());
        tokio::signal::ctrl_c()
            .await
            .context("cannot wait for Ctrl-C")?;
        room.shutdown().await;
        Ok(ExitCode::SUCCESS)
    })
}

//! The virtual room.

use std::process::ExitCode;

/// Arguments of `ddr room`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `ddr room`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("the virtual room is not built yet")
}

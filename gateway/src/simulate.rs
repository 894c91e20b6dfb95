//! `ddr simulate`.

use std::process::ExitCode;

/// Arguments of `ddr simulate`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `ddr simulate`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("not built yet")
}

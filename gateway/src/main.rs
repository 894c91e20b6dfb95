//! `ddr`: the gateway binary. It parses arguments and hands each subcommand to its module.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "ddr",
    version,
    about = "Runs an autonomous cleaning robot from a browser"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// With no subcommand, `ddr` serves: these are `ddr serve`'s flags.
    #[command(flatten)]
    serve: gateway::serve::Args,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gateway: the cleaner, the robot link, the sensors, the lamp (the default).
    Serve(gateway::serve::Args),
    /// Run the cleaner against a room described as text, instantly, and report.
    Simulate(gateway::simulate::Args),
    /// Run the virtual room: a robot reached over TCP with the virtual robot's protocol.
    Room(gateway::room::Args),
    /// Measure how long one tile forward takes, with sonar1, and optionally store it.
    Calibrate(gateway::calibrate::Args),
    /// Publish one sensor value (`temperature 30`, `time 10:59:30`) for the system to react to.
    Sensor(gateway::sensor_cmd::Args),
    /// Manage the console's users: add, list, remove.
    User(gateway::web::users::Args),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                // rumqttd reports every client that leaves as an error: keep it quiet unless asked.
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,rumqttd=off")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command.unwrap_or(Command::Serve(cli.serve)) {
        Command::Serve(args) => gateway::serve::run(args),
        Command::Simulate(args) => gateway::simulate::run(args),
        Command::Room(args) => gateway::room::run(args),
        Command::Calibrate(args) => gateway::calibrate::run(args),
        Command::Sensor(args) => gateway::sensor_cmd::run(args),
        Command::User(args) => gateway::web::users::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("ddr: {err:#}");
            ExitCode::FAILURE
        }
    }
}

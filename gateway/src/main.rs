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
    serve: gateway::commands::ServeArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gateway: the cleaner, the robot link, the sensors, the lamp (the default).
    Serve(gateway::commands::ServeArgs),
    /// Run the cleaner against a room described as text, instantly, and report.
    Simulate(gateway::commands::SimulateArgs),
    /// Run the virtual room: a robot reached over TCP with the virtual robot's protocol.
    Room(gateway::commands::RoomArgs),
    /// Measure how long one tile forward takes, with sonar1, and optionally store it.
    Calibrate(gateway::commands::CalibrateArgs),
    /// Publish one sensor value (`temperature 30`, `time 10:59:30`) for the system to react to.
    Sensor(gateway::commands::SensorArgs),
    /// Manage the console's users: add, list, remove.
    User(gateway::commands::UserArgs),
    /// Serve the console of a whole site: every robot whose gateway joined it.
    Fleet(gateway::commands::FleetArgs),
}

/// Logs go to stderr, filtered by `RUST_LOG`: plain text, coloured only on a terminal (a file
/// or journald gets no escape codes), or one JSON object a line with `DDR_LOG_FORMAT=json`, for
/// log collectors.
fn init_logs() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // rumqttd reports every client that leaves as an error: keep it quiet unless asked.
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,rumqttd=off"));
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match std::env::var("DDR_LOG_FORMAT").as_deref() {
        Ok("json") => logs.json().init(),
        Ok("text") | Err(_) => logs.with_ansi(std::io::stderr().is_terminal()).init(),
        Ok(other) => {
            logs.with_ansi(std::io::stderr().is_terminal()).init();
            tracing::warn!(
                format = other,
                "DDR_LOG_FORMAT is text or json: logging text"
            );
        }
    }
}

fn main() -> ExitCode {
    init_logs();
    let cli = Cli::parse();
    let result = match cli.command.unwrap_or(Command::Serve(cli.serve)) {
        Command::Serve(args) => gateway::commands::serve(args),
        Command::Simulate(args) => gateway::commands::simulate(args),
        Command::Room(args) => gateway::commands::room(args),
        Command::Calibrate(args) => gateway::commands::calibrate(args),
        Command::Sensor(args) => gateway::commands::sensor(args),
        Command::User(args) => gateway::commands::user(args),
        Command::Fleet(args) => gateway::commands::fleet(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("ddr: {err:#}");
            ExitCode::FAILURE
        }
    }
}

//! `ddr simulate`: the cleaner against a room described as text, with no robot and no waiting.
//!
//! It steps the same cleaner the gateway runs against a ground-truth room (see
//! [`shared::sim`]), times every decision, and prints a readable report or one JSON object.

use anyhow::Context;
use serde::Serialize;
use shared::sim::{self, Room};
use shared::{mapfile, Action, TileMap};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `ddr simulate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The room: one line per row, `.` free, `#` obstacle, `m` mobile obstacle (blocks once).
    #[arg(long)]
    pub(crate) room: PathBuf,
    /// A saved map to start from, as written after a completed run.
    #[arg(long)]
    pub(crate) map: Option<PathBuf>,
    /// Print one JSON object instead of a report.
    #[arg(long)]
    pub(crate) json: bool,
    /// Write the map to save (if the run completed) to this file.
    #[arg(long)]
    pub(crate) save: Option<PathBuf>,
}

/// What `--json` prints.
#[derive(Serialize)]
struct JsonReport<'a> {
    #[serde(flatten)]
    report: &'a sim::Report,
    /// The learned map, one string per row.
    map: Vec<String>,
    plan_time_us_total: f64,
    plan_time_us_max: f64,
}

/// Runs `ddr simulate`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&args.room)
        .with_context(|| format!("cannot read the room {}", args.room.display()))?;
    let room = Room::parse(&text).with_context(|| format!("{}", args.room.display()))?;
    let saved = match &args.map {
        Some(path) => Some(read_map(path)?),
        None => None,
    };
    let mut total = 0.0_f64;
    let mut max = 0.0_f64;
    let limit = shared::sweep::action_limit(room.width(), room.height());
    let report = sim::run(&room, saved, limit, |cleaner, input| {
        let t = Instant::now();
        let out = cleaner.handle(input);
        let us = t.elapsed().as_secs_f64() * 1e6;
        total += us;
        max = max.max(us);
        out
    })
    .context("the simulation failed")?;
    if let (Some(path), Some(map)) = (&args.save, &report.saved) {
        std::fs::write(path, mapfile::render(map))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let text = if args.json {
        let json = JsonReport {
            report: &report,
            map: report.map.rows().collect(),
            plan_time_us_total: round2(total),
            plan_time_us_max: round2(max),
        };
        format!("{}\n", serde_json::to_string(&json)?)
    } else {
        readable(&report, total, max)
    };
    write_out(&text)?;
    Ok(ExitCode::SUCCESS)
}

/// Writes the report to stdout. A reader that stops early (`ddr simulate --json | head`) has
/// what it wanted: a closed pipe ends quietly, where `print!` would panic.
fn write_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(e).context("cannot write the report"))
        }
        _ => Ok(()),
    }
}

fn read_map(path: &PathBuf) -> anyhow::Result<TileMap> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the map {}", path.display()))?;
    mapfile::parse(&text).with_context(|| format!("{}", path.display()))
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

fn readable(r: &sim::Report, total: f64, max: f64) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let outcome = match r.outcome {
        shared::Outcome::Completed => "completed at the end-point",
        shared::Outcome::EndUnreachable => "the end-point cannot be reached",
        shared::Outcome::Stopped => "stopped",
    };
    let _ = writeln!(s, "room {}×{}: {outcome}", r.width, r.height);
    let _ = writeln!(
        s,
        "cleaned {} of {} reachable tiles; the robot stopped on ({}, {})",
        r.cleaned_tiles, r.reachable_tiles, r.end_tile[0], r.end_tile[1]
    );
    let _ = writeln!(
        s,
        "{} actions: {} forward, {} turns, {} back-ups after {} bumps ({:.2} per cleaned tile)",
        r.actions.len(),
        r.forward,
        r.turns,
        r.backups,
        r.bumps,
        r.actions.len() as f64 / r.cleaned_tiles.max(1) as f64
    );
    let _ = writeln!(s, "planning: {total:.0} µs in all, {max:.1} µs at most");
    let _ = writeln!(
        s,
        "map (0 not cleaned, 1 cleaned, x obstacle, p/t unresolved):"
    );
    for row in r.map.rows() {
        let _ = writeln!(s, "  {row}");
    }
    let letters: String = r.actions.iter().map(|a: &Action| a.letter()).collect();
    let _ = writeln!(s, "actions (F forward, L/R turn, B back up):");
    for chunk in letters.as_bytes().chunks(64) {
        let _ = writeln!(s, "  {}", String::from_utf8_lossy(chunk));
    }
    s
}

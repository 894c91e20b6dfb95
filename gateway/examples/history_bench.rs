//! The history at size: fills an SQLite history with `--runs` runs (an 8×8 map and a path of
//! 250 poses each) and `--events` events, through the store the gateway writes with, then
//! reports the file's size, how long the pages the REST API serves take, and what recording
//! costs the app (one `Writer::send`, the only history call on the supervisor's side), and a
//! run's decision times with the history on and off, side by side. With `--outbox`, the store
//! keeps the outbox of a gateway on a site too (each record also goes into it), to compare.
//!
//! ```sh
//! cargo run --release -p gateway --example history_bench -- --runs 10000 --events 1000000 [--outbox]
//! ```

use gateway::testing::clock::WallTime;
use gateway::testing::history::sqlite::{SqliteReader, SqliteStore};
use gateway::testing::history::{
    FinishedRun, HistoryReader, HistoryStore, Record, Recorder, Writer,
};
use gateway::testing::supervisor::{
    CleaningConfig, Input, Loaded, Output, Reading, RobotEvent, RobotRequest, SensorReading, Setup,
    Sonar, SonarReading, Supervisor,
};
use shared::state::{EndReason, Level, LogEntry};
use shared::Action;
use shared::{Heading, Pos, Pose, Tile, TileMap};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn main() -> anyhow::Result<()> {
    let mut runs: u64 = 10_000;
    let mut events: u64 = 1_000_000;
    let mut outbox = false;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        if arg == "--outbox" {
            outbox = true;
            continue;
        }
        let value = args.next().and_then(|v| v.parse().ok());
        match (arg.as_str(), value) {
            ("--runs", Some(n)) => runs = n,
            ("--events", Some(n)) => events = n,
            _ => anyhow::bail!("usage: history_bench [--runs N] [--events N] [--outbox]"),
        }
    }
    let per_run = events / runs.max(1);
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open_with(&path, outbox)?;

    let map = learned_map();
    let path_poses = lawnmower(250);
    // A year back, one run every ~50 minutes.
    let first_ms: u64 = 1_765_000_000_000;
    let filling = Instant::now();
    for run in 0..runs {
        let start = first_ms + run * 3_000_000;
        let mut records = Vec::with_capacity(per_run as usize + 2);
        records.push(Record::RunStarted {
            by: "olga".into(),
            wall_ms: start,
        });
        for i in 0..per_run {
            records.push(Record::Event(LogEntry {
                at_ms: start / 10 + i * 300,
                wall_ms: start + i * 300,
                level: Level::Info,
                text: format!("position corrected by +0.{i:02} units along x (sonar1)"),
            }));
        }
        records.push(Record::RunEnded(Box::new(FinishedRun {
            started_by: "olga".into(),
            started_ms: start,
            ended_ms: start + per_run * 300,
            reason: EndReason::Completed,
            actions: 312,
            bumps: 6,
            tiles_cleaned: 58,
            tiles_reachable: 58,
            duration_ms: per_run * 300,
            map: map.clone(),
            path: path_poses.clone(),
        })));
        store.append(&records)?;
    }
    let filled = filling.elapsed();
    drop(store);
    let bytes = std::fs::metadata(&path)?.len();
    println!(
        "filled {runs} runs and {} events in {:.1} s{}; file {:.1} MB ({:.1} KB per run with its {per_run} events)",
        runs * per_run,
        filled.as_secs_f64(),
        if outbox { " with the outbox" } else { "" },
        bytes as f64 / 1e6,
        bytes as f64 / 1e3 / runs.max(1) as f64,
    );

    let reader = SqliteReader::open(&path)?;
    let newest = reader.runs(None, 1)?.runs[0].id;
    let middle_event = reader.events(None, 1)?.events[0].id / 2;
    report("runs page, newest 50", || reader.runs(None, 50).map(drop))?;
    report("runs page, 50 from the middle", || {
        reader.runs(Some(newest / 2), 50).map(drop)
    })?;
    report("one run with map and path", || {
        reader.run(newest / 2).map(drop)
    })?;
    report("events page, newest 200", || {
        reader.events(None, 200).map(drop)
    })?;
    report("events page, 200 from the middle", || {
        reader.events(Some(middle_event), 200).map(drop)
    })?;
    report("a run's events (export)", || {
        reader.run_events(newest / 2).map(drop)
    })?;

    // What the app pays per record while the writer runs: one try_send.
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async {
        let store = SqliteStore::open_with(&path, outbox)?;
        let reader = Arc::new(SqliteReader::open(&path)?);
        let history = gateway::testing::history::spawn(Box::new(store), reader, 4096, 365);
        let mut times = Vec::with_capacity(100_000);
        for i in 0..100_000u64 {
            let record = Record::Event(LogEntry {
                at_ms: i,
                wall_ms: first_ms + runs * 3_000_000 + i,
                level: Level::Info,
                text: "robot connected".into(),
            });
            let t = Instant::now();
            history.writer.send(record);
            times.push(t.elapsed());
            if i % 100 == 99 {
                // Bursts of 100 a millisecond: far more than a run publishes.
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
        let lost = history.writer.lost();
        drop(history.writer);
        history.task.await?;
        times.sort();
        println!(
            "Writer::send, 100000 in bursts of 100 a ms: p50 {} ns, p99 {} ns, max {} µs; {lost} dropped at a full queue",
            times[times.len() / 2].as_nanos(),
            times[times.len() * 99 / 100].as_nanos(),
            times[times.len() - 1].as_micros(),
        );
        anyhow::Ok(())
    })?;

    // A run's decisions with the history on and off, side by side: the supervisor stepped
    // through whole runs of a furnished room, and with the history on each step's records
    // made and sent as the app does.
    runtime.block_on(async {
        let store = SqliteStore::open_with(&path, outbox)?;
        let reader = Arc::new(SqliteReader::open(&path)?);
        let history = gateway::testing::history::spawn(Box::new(store), reader, 4096, 365);
        let (mut off, mut on) = (Vec::new(), Vec::new());
        for round in 0..10 {
            off.extend(decisions(round, None)?);
            on.extend(decisions(round, Some(&history.writer))?);
            // Let the writer catch up between runs, as it does between a run's moves.
            tokio::task::yield_now().await;
        }
        off.sort();
        on.sort();
        let at = |t: &[Duration], q: f64| t[((t.len() - 1) as f64 * q) as usize].as_nanos();
        println!(
            "a run's decisions, 10 runs of a furnished 20×20 room each way: history off p50 {} ns, p99 {} ns; on p50 {} ns, p99 {} ns ({:.2}× at p50); {} dropped",
            at(&off, 0.5),
            at(&off, 0.99),
            at(&on, 0.5),
            at(&on, 0.99),
            at(&on, 0.5) as f64 / at(&off, 0.5).max(1) as f64,
            history.writer.lost(),
        );
        anyhow::Ok(())
    })?;
    Ok(())
}

/// A 20×20 room with about 15% of its tiles furniture (seeded by `round`), start and end free.
fn furnished(round: u64) -> Vec<bool> {
    let mut state = round.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..400)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            i != 0 && i != 399 && state % 100 < 15
        })
        .collect()
}

/// Steps a supervisor through one whole run of [`furnished`]`(round)`, the robot doing every
/// action but forward moves into furniture; how long each robot event took to decide, with
/// the history's records for it made and sent to `writer` when there is one.
fn decisions(round: u64, writer: Option<&Writer>) -> anyhow::Result<Vec<Duration>> {
    let blocked = furnished(round);
    let cfg = CleaningConfig {
        width: 20,
        height: 20,
        ..CleaningConfig::default()
    };
    let wall = WallTime {
        origin_ms: 1_797_325_200_000,
        scale: 1.0,
    };
    let setup = Setup {
        lamp_period_ms: 1000,
        start_sonar: "sonar1".into(),
        virtual_clock: false,
        virtual_thermometer: false,
        wall,
    };
    let mut sup = Supervisor::new(cfg, setup)?;
    let mut recorder = Recorder::new(wall, sup.state());
    let mut now = Duration::ZERO;
    sup.started(now);
    let ready = [
        Input::Robot(RobotEvent::Connected),
        Input::Sensor(SensorReading {
            reading: Reading::Temperature(21.0),
            at: now,
        }),
        Input::Sensor(SensorReading {
            reading: Reading::TimeOfDay(9 * 3600 + 30 * 60),
            at: now,
        }),
        Input::Robot(RobotEvent::Sonar(SonarReading {
            sonar: Sonar::Start,
            distance: -1,
            axis: "y".into(),
            tile: Some(0),
        })),
    ];
    for input in ready {
        sup.handle(now, input);
    }
    let mut out = sup.handle(
        now,
        Input::Start {
            by: "bench".into(),
            saved: Loaded::None,
        },
    );
    let mut times = Vec::new();
    while let Some(action) = out.iter().find_map(|o| match o {
        Output::Robot(RobotRequest::Act(a)) => Some(*a),
        _ => None,
    }) {
        now += Duration::from_millis(300);
        let pose = sup.state().pose;
        let ahead = pose.pos.step(pose.heading, 20, 20);
        let event = match ahead {
            Some(p)
                if action == Action::Forward
                    && blocked[usize::from(p.y) * 20 + usize::from(p.x)] =>
            {
                RobotEvent::Blocked { wall: false }
            }
            _ => RobotEvent::Done(action),
        };
        let t = Instant::now();
        out = sup.handle(now, Input::Robot(event));
        if let Some(writer) = writer {
            let updates = out.iter().filter_map(|o| match o {
                Output::Update(update) => Some(update),
                _ => None,
            });
            for record in recorder.record(updates, sup.state()) {
                writer.send(record);
            }
        }
        times.push(t.elapsed());
        if times.len() > 20_000 {
            anyhow::bail!("the run never ended");
        }
    }
    Ok(times)
}

/// Times 200 calls of `query`: p50 and max.
fn report(
    what: &str,
    mut query: impl FnMut() -> Result<(), gateway::testing::history::HistoryError>,
) -> anyhow::Result<()> {
    let mut times: Vec<Duration> = Vec::with_capacity(200);
    for _ in 0..200 {
        let t = Instant::now();
        query()?;
        times.push(t.elapsed());
    }
    times.sort();
    println!(
        "{what}: p50 {:.2} ms, max {:.2} ms",
        times[100].as_secs_f64() * 1e3,
        times[199].as_secs_f64() * 1e3
    );
    Ok(())
}

/// An 8×8 map as a run leaves it: cleaned, with a few obstacles.
fn learned_map() -> TileMap {
    let mut map = TileMap::new(8, 8).expect("8×8 is a map");
    map.fill(Tile::Cleaned);
    for (x, y) in [(3, 3), (3, 4), (4, 3), (4, 4), (6, 1), (1, 6)] {
        map.set(Pos::new(x, y), Tile::Obstacle);
    }
    map
}

/// `n` poses sweeping an 8×8 room in lanes, turning at the walls.
fn lawnmower(n: usize) -> Vec<Pose> {
    let mut path = Vec::with_capacity(n);
    let (mut x, mut y, mut heading) = (0u16, 0u16, Heading::East);
    while path.len() < n {
        path.push(Pose::new(x, y, heading));
        match heading {
            Heading::East if x < 7 => x += 1,
            Heading::West if x > 0 => x -= 1,
            Heading::East | Heading::West => heading = Heading::South,
            _ => {
                y = (y + 1) % 8;
                heading = if x == 0 { Heading::East } else { Heading::West };
            }
        }
    }
    path
}

//! The site's history at size: fills the fleet's PostgreSQL schema with `--runs` runs and
//! `--events` events across `--robots` robots (an 8×8 map and a 60-pose path a run, ten events a
//! run), then reports how long the pages the fleet's REST API serves take, through the reader
//! the fleet serves them with, and how fast batches go in through the fleet's insert.
//!
//! It needs a PostgreSQL database it may fill (the tables are the fleet's own, made by its
//! migrations); a second start on the same database reuses what is there:
//!
//! ```sh
//! cargo run --release -p gateway --example site_history_bench -- \
//!   --database postgres://ddr@127.0.0.1:5432/ddr --robots 100 --runs 1000000 --events 10000000
//! ```

use gateway::testing::fleet::{Filter, SiteDatabase, SiteReader};
use std::time::{Duration, Instant};

/// The first run's start, ms since the Unix epoch; one run a minute after it.
const FIRST_MS: i64 = 1_765_000_000_000;

/// The outcomes the runs take, in turn.
const OUTCOMES: &str = "ARRAY['completed','stopped','too_hot','interrupted','end_unreachable',\
    'completed','completed']";

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut database = std::env::var("DDR_FLEET__DATABASE").ok();
    let (mut robots, mut runs, mut events): (i64, i64, i64) = (100, 1_000_000, 10_000_000);
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let value = args.next();
        let number = value.as_deref().and_then(|v| v.parse().ok());
        match (arg.as_str(), number) {
            ("--robots", Some(n)) => robots = n,
            ("--runs", Some(n)) => runs = n,
            ("--events", Some(n)) => events = n,
            ("--database", _) if value.is_some() => database = value,
            _ => anyhow::bail!(
                "usage: site_history_bench --database URL [--robots N] [--runs N] [--events N]"
            ),
        }
    }
    let url = database.ok_or_else(|| anyhow::anyhow!("--database URL (or DDR_FLEET__DATABASE)"))?;
    anyhow::ensure!(robots > 0 && runs >= robots, "at least one run a robot");

    // The fleet's own schema, by its migrations.
    let mut db = SiteDatabase::connect(&url).await?;
    let (client, connection) = tokio_postgres::connect(&url, tokio_postgres::NoTls).await?;
    tokio::spawn(connection);
    fill(&client, robots, runs, events).await?;

    let reader = SiteReader::new(&url);
    let newest = reader.runs(&page(None, None, None, 1)).await?;
    let middle_run = newest.runs.first().map_or(1, |r| r.id / 2);
    let newest_event = reader.events(&page(None, None, None, 1)).await?;
    let middle_event = newest_event.events.first().map_or(1, |e| e.id / 2);
    let robot = Some("robot-42".to_owned());
    let outcome = Some("too_hot".to_owned());
    let cases: Vec<(&str, Filter, bool)> = vec![
        ("runs, newest 50", page(None, None, None, 50), true),
        (
            "runs, 50 from the middle",
            page(Some(middle_run), None, None, 50),
            true,
        ),
        (
            "runs of one robot, newest 50",
            page(None, robot.clone(), None, 50),
            true,
        ),
        (
            "runs of one robot, 50 from the middle",
            page(Some(middle_run), robot.clone(), None, 50),
            true,
        ),
        (
            "runs of one outcome, newest 50",
            page(None, None, outcome.clone(), 50),
            true,
        ),
        (
            "runs of one robot and outcome, newest 50",
            page(None, robot.clone(), outcome.clone(), 50),
            true,
        ),
        ("events, newest 200", page(None, None, None, 200), false),
        (
            "events, 200 from the middle",
            page(Some(middle_event), None, None, 200),
            false,
        ),
        (
            "events of one robot, newest 200",
            page(None, robot.clone(), None, 200),
            false,
        ),
        (
            "events of one robot, 200 from the middle",
            page(Some(middle_event), robot.clone(), None, 200),
            false,
        ),
    ];
    let mut worst = Duration::ZERO;
    for (what, filter, of_runs) in &cases {
        let mut times = Vec::new();
        for _ in 0..100 {
            let t = Instant::now();
            if *of_runs {
                reader.runs(filter).await?;
            } else {
                reader.events(filter).await?;
            }
            times.push(t.elapsed());
        }
        worst = worst.max(report(what, times));
    }
    let mut times = Vec::new();
    for i in 0..100 {
        let t = Instant::now();
        reader.run(middle_run - i).await?;
        times.push(t.elapsed());
    }
    worst = worst.max(report("one run with map and path", times));
    let mut times = Vec::new();
    for i in 0..100 {
        let t = Instant::now();
        reader.run_events(middle_run - i).await?;
        times.push(t.elapsed());
    }
    worst = worst.max(report("a run's events (export)", times));
    println!("slowest page of all: {:.2} ms", worst.as_secs_f64() * 1e3);

    // Batches as gateways send them: 256 events each, kept once.
    let batch: Vec<_> = (0..256)
        .map(|i| gateway::testing::history::outbox::SentEvent {
            id: i + 1,
            wall_ms: FIRST_MS + i,
            wall_offset: 3600,
            gateway_ms: i,
            warning: false,
            text: format!("position corrected by +0.{i:02} units along x (sonar1)"),
            run: None,
        })
        .collect();
    let t = Instant::now();
    let batches = 200;
    for n in 0..batches {
        let origin = format!("{:016x}", 0xbe0c_0000_0000_0000_u64 + n);
        db.insert("bench-insert", &origin, &[], &batch).await?;
    }
    let took = t.elapsed();
    let again = Instant::now();
    db.insert(
        "bench-insert",
        &format!("{:016x}", 0xbe0c_0000_0000_0000_u64),
        &[],
        &batch,
    )
    .await?;
    println!(
        "inserts: {batches} batches of 256 events in {:.2} s ({:.0} events a second, {:.1} ms a batch); a batch sent again {:.1} ms, kept once",
        took.as_secs_f64(),
        f64::from(batches as u32 * 256) / took.as_secs_f64(),
        took.as_secs_f64() * 1e3 / f64::from(batches as u32),
        again.elapsed().as_secs_f64() * 1e3,
    );
    client
        .execute("DELETE FROM events WHERE robot = 'bench-insert'", &[])
        .await?;
    Ok(())
}

fn page(before: Option<i64>, robot: Option<String>, outcome: Option<String>, limit: u32) -> Filter {
    Filter {
        before,
        limit,
        robot,
        outcome,
    }
}

/// Prints p50, p99 and the worst of `times`; the worst.
fn report(what: &str, mut times: Vec<Duration>) -> Duration {
    times.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let worst = times.last().copied().unwrap_or_default();
    println!(
        "{what}: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        ms(times[times.len() / 2]),
        ms(times[times.len() * 99 / 100]),
        ms(worst)
    );
    worst
}

/// Fills the tables up to the sizes asked for, in chunks, on the server.
async fn fill(
    client: &tokio_postgres::Client,
    robots: i64,
    runs: i64,
    events: i64,
) -> anyhow::Result<()> {
    let count = |table: &'static str| async move {
        let row = client
            .query_one(
                &format!("SELECT COALESCE(MAX(gateway_id), 0) FROM {table} WHERE origin = 'bench'"),
                &[],
            )
            .await?;
        anyhow::Ok(row.get::<_, i64>(0))
    };
    let mut tiles = shared::TileMap::new(8, 8).map_err(|e| anyhow::anyhow!("an 8×8 map: {e:?}"))?;
    for i in 0..8 {
        tiles.set(shared::Pos::new(i, i / 2), shared::Tile::Cleaned);
    }
    let map = shared::mapfile::render(&tiles);
    let path: Vec<String> = (0..60).map(|i| format!("{},{}E", i % 8, i / 8)).collect();
    let path = path.join(" ");
    let started = Instant::now();
    let mut from = count("runs").await? + 1;
    while from <= runs {
        let to = (from + 99_999).min(runs);
        client
            .execute(
                &format!(
                    "INSERT INTO runs (robot, origin, gateway_id, started_by, started_ms,
                        started_offset, ended_ms, ended_offset, outcome, reason, actions, bumps,
                        tiles_cleaned, tiles_reachable, duration_ms, map, path)
                     SELECT 'robot-' || (g % {robots}), 'bench', g, 'olga', {FIRST_MS} + g * 60000,
                        3600, {FIRST_MS} + g * 60000 + 50000, 3600, ({OUTCOMES})[1 + g % 7],
                        'a reason', 312, 6, 58, 58, 50000, $1, $2
                     FROM generate_series({from}::bigint, {to}::bigint) g"
                ),
                &[&map, &path],
            )
            .await?;
        println!(
            "runs: {to} of {runs} ({:.0} s)",
            started.elapsed().as_secs_f64()
        );
        from = to + 1;
    }
    let per_run = (events / runs).max(1);
    let mut from = count("events").await? + 1;
    while from <= events {
        let to = (from + 999_999).min(events);
        client
            .execute(
                &format!(
                    "INSERT INTO events (robot, origin, gateway_id, wall_ms, wall_offset,
                        gateway_ms, warning, text, gateway_run)
                     SELECT 'robot-' || ((1 + (g - 1) / {per_run}) % {robots}), 'bench', g,
                        {FIRST_MS} + (g * 60000) / {per_run}, 3600, g * 100, g % 13 = 0,
                        'position corrected by +0.' || (g % 100) || ' units along x (sonar1)',
                        1 + (g - 1) / {per_run}
                     FROM generate_series({from}::bigint, {to}::bigint) g"
                ),
                &[],
            )
            .await?;
        println!(
            "events: {to} of {events} ({:.0} s)",
            started.elapsed().as_secs_f64()
        );
        from = to + 1;
    }
    client.batch_execute("ANALYZE runs; ANALYZE events").await?;
    let size = client
        .query_one("SELECT pg_database_size(current_database())", &[])
        .await?;
    println!(
        "filled in {:.0} s; the database is {:.1} GB",
        started.elapsed().as_secs_f64(),
        size.get::<_, i64>(0) as f64 / 1e9
    );
    Ok(())
}

use super::*;
use crate::history::{FinishedRun, HistoryReader, HistoryStore, Record};
use shared::state::EndReason;
use shared::{Pos, Tile, TileMap};

fn entry(wall_ms: u64, text: &str) -> Record {
    Record::Event(LogEntry {
        at_ms: wall_ms / 10,
        wall_ms,
        level: Level::Info,
        text: text.into(),
    })
}

fn finished(started_ms: u64, ended_ms: u64) -> FinishedRun {
    let mut map = TileMap::new(3, 2).unwrap();
    map.set(Pos::new(0, 0), Tile::Cleaned);
    map.set(Pos::new(1, 0), Tile::Cleaned);
    map.set(Pos::new(2, 1), Tile::Obstacle);
    FinishedRun {
        started_by: "ada".into(),
        started_ms,
        ended_ms,
        reason: EndReason::Stopped { by: "bo".into() },
        actions: 7,
        bumps: 1,
        tiles_cleaned: 2,
        tiles_reachable: 5,
        duration_ms: ended_ms - started_ms,
        map,
        path: vec![
            Pose::new(0, 0, Heading::North),
            Pose::new(0, 0, Heading::East),
            Pose::new(1, 0, Heading::East),
        ],
    }
}

/// A run of `events` events, started at `at` (wall ms).
fn a_run(store: &mut SqliteStore, at: u64, events: u64) {
    let mut records = vec![Record::RunStarted {
        by: "ada".into(),
        wall_ms: at,
    }];
    for i in 0..events {
        records.push(entry(at + i, &format!("event {i} of the run at {at}")));
    }
    records.push(Record::RunEnded(Box::new(finished(at, at + events))));
    store.append(&records).unwrap();
}

#[test]
fn a_gateway_without_a_site_keeps_its_file_at_the_schema_before_the_outbox() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let version = |path: &Path| -> i64 {
        Connection::open(path)
            .unwrap()
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap()
    };
    let mut store = SqliteStore::open(&path).unwrap();
    a_run(&mut store, 1_000, 2);
    assert_eq!(store.prune(0).unwrap(), Pruned::default());
    drop(store);
    assert_eq!(
        version(&path),
        1,
        "readable by a gateway without the outbox"
    );
    // Joining a site migrates it; leaving the site again keeps what it has.
    drop(SqliteStore::open_with(&path, true).unwrap());
    assert_eq!(version(&path), SCHEMA_VERSION);
    let mut store = SqliteStore::open(&path).unwrap();
    a_run(&mut store, 2_000, 1);
    store.prune(1_500).unwrap();
    drop(store);
    assert_eq!(version(&path), SCHEMA_VERSION);
}

#[test]
fn a_new_file_is_created_at_the_latest_schema_and_opens_again_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/history.sqlite3");
    let mut store = SqliteStore::open_with(&path, true).unwrap();
    a_run(&mut store, 1_000, 2);
    drop(store);
    let conn = Connection::open(&path).unwrap();
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(version, SCHEMA_VERSION);
    let mode: String = conn
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    drop(conn);
    // Opening again migrates nothing and keeps what was there.
    SqliteStore::open_with(&path, true).unwrap();
    let reader = SqliteReader::open(&path).unwrap();
    assert_eq!(reader.runs(None, 10).unwrap().runs.len(), 1);
}

#[test]
fn a_file_at_an_older_version_is_migrated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    // Version 0: an SQLite file with nothing in it yet (as an interrupted first start leaves).
    Connection::open(&path)
        .unwrap()
        .execute_batch("CREATE TABLE unrelated (x); DROP TABLE unrelated;")
        .unwrap();
    let mut store = SqliteStore::open(&path).unwrap();
    a_run(&mut store, 1_000, 1);
    let reader = SqliteReader::open(&path).unwrap();
    assert_eq!(reader.events(None, 10).unwrap().events.len(), 1);
}

#[test]
fn a_newer_schema_is_refused_and_the_file_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    {
        let conn = Connection::open(&path).unwrap();
        conn.execute_batch("CREATE TABLE future (x); INSERT INTO future VALUES (1);")
            .unwrap();
        conn.pragma_update(None, "user_version", SCHEMA_VERSION + 1)
            .unwrap();
    }
    let before = std::fs::read(&path).unwrap();
    let err = SqliteStore::open(&path).err().expect("refused");
    assert!(
        matches!(err, HistoryError::TooNew { found, .. } if found == SCHEMA_VERSION + 1),
        "{err}"
    );
    let message = err.to_string();
    assert!(message.contains("newer than this gateway"), "{message}");
    assert!(message.contains("left untouched"), "{message}");
    assert_eq!(std::fs::read(&path).unwrap(), before);
    let mut files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    files.sort();
    assert_eq!(files, ["history.sqlite3"], "no journal or WAL was made");
}

#[test]
fn a_corrupt_file_is_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let garbage: Vec<u8> = (0..8192u32).map(|i| (i * 7 % 251) as u8).collect();
    std::fs::write(&path, &garbage).unwrap();
    let err = SqliteStore::open(&path).err().expect("refused");
    assert!(matches!(err, HistoryError::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("left untouched"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), garbage);

    // A real database with a page torn in the middle is refused too.
    let torn = dir.path().join("torn.sqlite3");
    let mut store = SqliteStore::open(&torn).unwrap();
    for at in 0..40 {
        a_run(&mut store, at * 1000, 50);
    }
    drop(store);
    let mut bytes = std::fs::read(&torn).unwrap();
    assert!(bytes.len() > 5 * 4096, "{} bytes", bytes.len());
    for b in &mut bytes[3 * 4096..4 * 4096] {
        *b = 0xA5;
    }
    std::fs::write(&torn, &bytes).unwrap();
    let err = SqliteStore::open(&torn).err().expect("refused");
    assert!(matches!(err, HistoryError::Corrupt { .. }), "{err}");
    assert_eq!(std::fs::read(&torn).unwrap(), bytes);
}

#[test]
fn a_run_reads_back_whole_with_its_events() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open(&path).unwrap();
    store.append(&[entry(500, "gateway started")]).unwrap();
    a_run(&mut store, 1_765_000_000_000, 3);
    let reader = SqliteReader::open(&path).unwrap();
    let page = reader.runs(None, 10).unwrap();
    let id = page.runs[0].id;
    let run = reader.run(id).unwrap().expect("the run");
    let expected = finished(1_765_000_000_000, 1_765_000_000_003);
    assert_eq!(run.summary.started_by, "ada");
    assert_eq!(run.summary.outcome.as_deref(), Some("stopped"));
    assert_eq!(run.summary.reason.as_deref(), Some("stopped by bo"));
    assert_eq!((run.summary.actions, run.summary.bumps), (7, 1));
    assert_eq!(
        (run.summary.tiles_cleaned, run.summary.tiles_reachable),
        (2, 5)
    );
    assert_eq!(run.summary.duration_ms, Some(3));
    assert_eq!(run.map.as_ref(), Some(&expected.map));
    assert_eq!(run.path, expected.path);
    // RFC 3339 with the zone's offset, to the millisecond.
    let started = chrono::DateTime::parse_from_rfc3339(&run.summary.started_at).unwrap();
    assert_eq!(started.timestamp_millis(), 1_765_000_000_000);
    assert!(run
        .summary
        .started_at
        .ends_with(&started.offset().to_string()));
    // The run's own events, not the gateway's before it.
    let events = reader.run_events(id).unwrap();
    assert_eq!(events.len(), 3);
    assert!(events.iter().all(|e| e.run == Some(id)));
    assert_eq!(reader.events(None, 10).unwrap().events.len(), 4);
    assert_eq!(reader.run(id + 1).unwrap(), None);
}

#[test]
fn a_run_whose_start_was_dropped_is_kept_whole_from_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open(&path).unwrap();
    store
        .append(&[Record::RunEnded(Box::new(finished(1_000, 9_000)))])
        .unwrap();
    let reader = SqliteReader::open(&path).unwrap();
    let runs = reader.runs(None, 10).unwrap().runs;
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].duration_ms, Some(8_000));
    assert!(reader.run(runs[0].id).unwrap().unwrap().map.is_some());
}

#[test]
fn a_run_the_gateway_never_ended_is_kept_as_interrupted_at_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open(&path).unwrap();
    store
        .append(&[
            Record::RunStarted {
                by: "ada".into(),
                wall_ms: 10_000,
            },
            entry(10_000, "cleaning started by ada"),
            Record::RunMoved {
                poses: vec![
                    Pose::new(0, 0, Heading::North),
                    Pose::new(0, 0, Heading::East),
                ],
            },
            entry(12_000, "position corrected"),
            Record::RunMoved {
                poses: vec![Pose::new(1, 0, Heading::East)],
            },
        ])
        .unwrap();
    // Killed: the store is never told the run ended.
    drop(store);
    let reader = SqliteReader::open(&path).unwrap();
    assert_eq!(reader.runs(None, 1).unwrap().runs[0].outcome, None);
    SqliteStore::open(&path).unwrap();
    let run = &reader.runs(None, 1).unwrap().runs[0];
    assert_eq!(run.outcome.as_deref(), Some(INTERRUPTED));
    let ended = chrono::DateTime::parse_from_rfc3339(run.ended_at.as_deref().unwrap()).unwrap();
    assert_eq!(ended.timestamp_millis(), 12_000, "ends at its last event");
    assert_eq!(run.duration_ms, Some(200));
    // Its path as far as it was sent.
    let detail = reader.run(run.id).unwrap().unwrap();
    assert_eq!(
        detail.path,
        [
            Pose::new(0, 0, Heading::North),
            Pose::new(0, 0, Heading::East),
            Pose::new(1, 0, Heading::East)
        ]
    );
    assert_eq!(detail.map, None);
}

#[test]
fn pages_are_newest_first_and_meet_without_overlap() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open(&path).unwrap();
    for at in 1..=7 {
        a_run(&mut store, at * 1000, 2);
    }
    let reader = SqliteReader::open(&path).unwrap();
    let mut seen = Vec::new();
    let mut before = None;
    loop {
        let page = reader.runs(before, 3).unwrap();
        assert!(page.runs.len() <= 3);
        seen.extend(page.runs.iter().map(|r| r.started_at.clone()));
        match page.next_before {
            Some(next) => before = Some(next),
            None => break,
        }
    }
    assert_eq!(seen.len(), 7);
    let mut sorted = seen.clone();
    sorted.sort();
    sorted.reverse();
    assert_eq!(seen, sorted, "newest first");
    // An exact page has no next page.
    assert_eq!(reader.runs(None, 7).unwrap().next_before, None);

    let mut ids = Vec::new();
    let mut before = None;
    loop {
        let page = reader.events(before, 4).unwrap();
        ids.extend(page.events.iter().map(|e| e.id));
        match page.next_before {
            Some(next) => before = Some(next),
            None => break,
        }
    }
    assert_eq!(ids.len(), 14);
    assert!(ids.windows(2).all(|w| w[0] > w[1]), "{ids:?}");
}

#[test]
fn retention_deletes_only_what_is_older() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history.sqlite3");
    let mut store = SqliteStore::open(&path).unwrap();
    a_run(&mut store, 1_000, 3);
    a_run(&mut store, 5_000, 2);
    store.append(&[entry(6_000, "after the runs")]).unwrap();
    let pruned = store.prune(5_000).unwrap();
    assert_eq!(pruned, Pruned { runs: 1, events: 3 });
    let reader = SqliteReader::open(&path).unwrap();
    let runs = reader.runs(None, 10).unwrap().runs;
    assert_eq!(runs.len(), 1);
    let started = chrono::DateTime::parse_from_rfc3339(&runs[0].started_at).unwrap();
    assert_eq!(started.timestamp_millis(), 5_000);
    assert_eq!(reader.events(None, 10).unwrap().events.len(), 3);
}

#[test]
fn the_path_text_is_compact_and_reads_back() {
    let path = vec![
        Pose::new(0, 0, Heading::North),
        Pose::new(0, 0, Heading::East),
        Pose::new(255, 17, Heading::West),
        Pose::new(3, 4, Heading::South),
    ];
    let text = encode_path(&path);
    assert_eq!(text, "0,0N 0,0E 255,17W 3,4S");
    assert_eq!(decode_path(&text).unwrap(), path);
    assert_eq!(decode_path("").unwrap(), []);
    assert!(decode_path("1,2Q").is_err());
    assert!(decode_path("12N").is_err());
}

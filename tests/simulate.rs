//! `ddr simulate` end to end: the real binary, real files, its output and exit codes.

use std::path::PathBuf;
use std::process::{Command, Output};

fn ddr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ddr"))
        .args(args)
        .output()
        .expect("the ddr binary runs")
}

fn rooms() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/rooms")
}

fn temp_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ddr-simulate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert_eq!(
        text.trim().lines().count(),
        1,
        "exactly one JSON object: {text}"
    );
    serde_json::from_str(&text).unwrap()
}

#[test]
fn r_floor_clean_simulate_json_for_the_empty_8x8_room() {
    let room = rooms().join("empty.txt");
    let v = json(&ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["width"], 8);
    assert_eq!(v["height"], 8);
    assert_eq!(v["reachable_tiles"], 64);
    assert_eq!(v["cleaned_tiles"], 64);
    assert_eq!(v["actions"].as_array().unwrap().len(), 87);
    assert_eq!(v["forward"], 70);
    assert_eq!(v["turns"], 17);
    assert_eq!(v["backups"], 0);
    assert_eq!(v["bumps"], 0);
    assert_eq!(v["outcome"], "completed");
    assert_eq!(v["end_tile"], serde_json::json!([7, 7]));
    assert!(v["plan_time_us_total"].as_f64().unwrap() > 0.0);
    assert!(v["plan_time_us_max"].as_f64().unwrap() > 0.0);
    assert_eq!(v["actions"][0], "turn_right");
}

#[test]
fn r_obstacle_simulate_reports_an_unreachable_end_point() {
    let room = rooms().join("bar.txt");
    let v = json(&ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["outcome"], "end_unreachable");
    assert_eq!(v["reachable_tiles"], 32);
    assert_eq!(v["cleaned_tiles"], 32);
    assert_eq!(v["map"][4], "xxxxxxxx");
}

#[test]
fn r_map_simulate_saves_a_map_and_starts_from_it() {
    let room = rooms().join("furnished.txt");
    let saved = std::env::temp_dir().join(format!("ddr-saved-{}.map", std::process::id()));
    let first = json(&ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--json",
        "--save",
        saved.to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(&saved).unwrap();
    assert!(text.starts_with("ddr-map v1 8x8\n"), "{text}");
    let rows: String = text.lines().skip(1).collect();
    assert!(
        rows.contains('x') && rows.chars().all(|c| c == '0' || c == 'x'),
        "{text}"
    );
    let second = json(&ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--map",
        saved.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(second["outcome"], "completed");
    assert_eq!(second["cleaned_tiles"], first["cleaned_tiles"]);
    assert!(second["bumps"].as_u64() < first["bumps"].as_u64());
    std::fs::remove_file(saved).ok();
}

#[test]
fn simulate_prints_a_readable_report() {
    let room = rooms().join("pocket.txt");
    let out = ddr(&["simulate", "--room", room.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("completed at the end-point"), "{text}");
    assert!(text.contains("cleaned 59 of 59 reachable tiles"), "{text}");
    assert!(text.lines().any(|l| l.trim() == "111x1111"), "{text}");
}

#[test]
fn simulate_rejects_malformed_rooms_with_line_and_column() {
    let cases = [
        ("ragged.txt", "....\n...\n", "line 2, column 4"),
        ("letter.txt", "....\n..?.\n", "line 2, column 3"),
        ("start.txt", "#...\n....\n", "start tile"),
        ("end.txt", "....\n...#\n", "end tile"),
        ("empty.txt", "", "empty"),
    ];
    for (name, text, expected) in cases {
        let path = temp_file(name, text);
        let out = ddr(&["simulate", "--room", path.to_str().unwrap(), "--json"]);
        assert!(!out.status.success(), "{name} should fail");
        assert!(out.stdout.is_empty(), "{name}: nothing on stdout");
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(err.contains(expected), "{name}: {err}");
    }
    let missing = ddr(&["simulate", "--room", "/nonexistent/room.txt"]);
    assert!(!missing.status.success());
    let bad_map = temp_file("bad.map", "ddr-map v1 8x8\n0000\n");
    let room = rooms().join("empty.txt");
    let out = ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--map",
        bad_map.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 2, column 5"));
    let wrong_size = temp_file("small.map", "ddr-map v1 2x1\n00\n");
    let out = ddr(&[
        "simulate",
        "--room",
        room.to_str().unwrap(),
        "--map",
        wrong_size.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("2×1"));
}

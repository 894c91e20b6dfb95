//! `ddr room` as a program: it serves the room it is given, and refuses a bad one.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const DDR: &str = env!("CARGO_BIN_EXE_ddr");

/// Ends the room when the test ends, whatever happens.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `ddr room` with `args` on a free port and returns it with the address it reports.
fn start(args: &[&str]) -> (Running, String) {
    let mut child = Command::new(DDR)
        .args(["room", "--listen", "127.0.0.1:0", "--time-scale", "50"])
        .args(args)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let running = Running(child);
    let mut lines = BufReader::new(stderr).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("ddr room ended before listening")
            .unwrap();
        if let Some(addr) = line.strip_prefix("virtual room listening on ") {
            break addr.to_owned();
        }
    };
    // Keep draining its logs so it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    (running, addr)
}

fn greeting_and_collision(addr: &str) -> String {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    stream
        .write_all(b";{\"type\":\"moveForward\",\"arg\":100};")
        .unwrap();
    let mut seen = String::new();
    let mut buf = [0u8; 4096];
    while !seen.contains("collision") {
        let n = stream.read(&mut buf).expect("no collision in time");
        assert!(n > 0, "closed early: {seen}");
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    seen
}

#[test]
fn ddr_room_serves_the_default_room() {
    let (_room, addr) = start(&[]);
    let seen = greeting_and_collision(&addr);
    assert!(
        seen.starts_with(";{\"type\":\"webpage-ready\",\"arg\":{}};\n"),
        "{seen}"
    );
    assert!(seen.contains("\"objectName\":\"floor-border\""), "{seen}");
}

#[test]
fn ddr_room_serves_a_room_from_a_file() {
    let rooms = concat!(env!("CARGO_MANIFEST_DIR"), "/../maps/rooms/cut-off.json");
    let (_room, addr) = start(&["--config", rooms]);
    assert!(greeting_and_collision(&addr).contains("floor-border"));
}

#[test]
fn ddr_room_refuses_a_bad_room() {
    let dir = std::env::temp_dir().join(format!("ddr-room-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(
        &bad,
        r#"{"floor":{"size":{"x":-1,"y":8}},"player":{"position":{"x":0,"y":0},"speed":1}}"#,
    )
    .unwrap();
    let output = Command::new(DDR)
        .args(["room", "--listen", "127.0.0.1:0", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("floor.size"), "{stderr}");
}

#[test]
fn ddr_room_refuses_a_bad_time_scale() {
    let output = Command::new(DDR)
        .args(["room", "--listen", "127.0.0.1:0", "--time-scale", "0"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("time scale"));
}

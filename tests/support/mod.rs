//! What the system tests share: a system on loopback in scaled time, a way to wait for the
//! state to reach a condition, a sensor publisher, and a recording Hue bridge.

#![allow(dead_code)]

use gateway::config::Config;
use gateway::serve::System;
use shared::state::{Phase, State};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

/// Simulated time runs this much faster than real time in the system tests.
pub const SCALE: f64 = 10.0;
/// The longest any wait may take, in real time, before the test fails.
pub const PATIENCE: Duration = Duration::from_secs(60);

/// A fresh folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ddr-system-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The defaults, on free loopback ports, in scaled time, saving maps in `dir`.
pub fn config(dir: &std::path::Path) -> Config {
    let mut config = Config::default();
    config.time_scale = SCALE;
    config.maps_dir = dir.to_path_buf();
    config.mqtt.embedded_listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config
}

/// A room file: the default room changed by `edit`.
pub fn room_file(dir: &std::path::Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let text = include_str!("../../maps/rooms/default.json");
    let mut room: serde_json::Value = serde_json::from_str(text).unwrap();
    edit(&mut room);
    let path = dir.join("room.json");
    std::fs::write(&path, serde_json::to_string_pretty(&room).unwrap()).unwrap();
    path
}

/// Waits until the published state satisfies `done`, and returns it.
pub async fn wait_for(system: &System, what: &str, done: impl Fn(&State) -> bool) -> State {
    let mut watch = system.app.watch();
    let wait = async {
        loop {
            {
                let published = watch.borrow_and_update();
                if done(&published.state) {
                    return published.state.clone();
                }
            }
            watch.changed().await.expect("the application is running");
        }
    };
    match tokio::time::timeout(PATIENCE, wait).await {
        Ok(state) => state,
        Err(_) => panic!(
            "timed out waiting for {what}; the state: {:#?}",
            system.app.state().state.run
        ),
    }
}

/// Waits until START would be accepted (the robot is seen at the start, sensors fresh).
pub async fn wait_ready(system: &System) -> State {
    wait_for(system, "START to be possible", |s| {
        s.conditions.refusals(&s.settings).is_empty()
    })
    .await
}

/// Waits for the run to end and returns the final state.
pub async fn wait_ended(system: &System) -> State {
    wait_for(system, "the run to end", |s| s.run.phase == Phase::Ended).await
}

/// Publishes on the system's broker, as `mosquitto_pub` would.
pub struct Publisher {
    session: gateway::mqtt::MqttSession,
    _end: tokio_util::sync::DropGuard,
}

impl Publisher {
    pub async fn connect(system: &System) -> Publisher {
        let end = CancellationToken::new();
        let mut session = system
            .mqtt
            .session("test-publisher", Vec::new(), end.clone());
        tokio::time::timeout(PATIENCE, async {
            while !*session.connected.borrow_and_update() {
                session.connected.changed().await.unwrap();
            }
        })
        .await
        .expect("the test publisher connects");
        Publisher {
            session,
            _end: end.drop_guard(),
        }
    }

    pub fn publish(&self, topic: &str, payload: &str) {
        assert!(
            self.session
                .publisher
                .publish(topic, payload.as_bytes().to_vec()),
            "published on {topic}"
        );
    }
}

/// One request a fake Hue bridge received.
#[derive(Clone, Debug)]
pub struct HueRequest {
    pub method: String,
    pub path: String,
    pub headers: Vec<(String, String)>,
    pub body: serde_json::Value,
    /// Simulated time it arrived, per the system's clock.
    pub at: Duration,
}

/// A Hue bridge that records what it is asked and answers success.
pub struct HueRecorder {
    pub addr: SocketAddr,
    pub requests: Arc<Mutex<Vec<HueRequest>>>,
}

impl HueRecorder {
    pub async fn start(clock: gateway::clock::Clock) -> HueRecorder {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let requests = Arc::new(Mutex::new(Vec::new()));
        let log = requests.clone();
        tokio::spawn(async move {
            while let Ok((mut socket, _)) = listener.accept().await {
                let log = log.clone();
                tokio::spawn(async move {
                    let mut buf = Vec::new();
                    let mut chunk = [0u8; 4096];
                    loop {
                        // Read one request: the head, then Content-Length bytes of body.
                        let head_end = loop {
                            if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                                break i + 4;
                            }
                            match socket.read(&mut chunk).await {
                                Ok(0) | Err(_) => return,
                                Ok(n) => buf.extend_from_slice(&chunk[..n]),
                            }
                        };
                        let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
                        let mut lines = head.split("\r\n");
                        let mut first = lines.next().unwrap_or("").split(' ');
                        let method = first.next().unwrap_or("").to_owned();
                        let path = first.next().unwrap_or("").to_owned();
                        let headers: Vec<(String, String)> = lines
                            .filter_map(|l| l.split_once(':'))
                            .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_owned()))
                            .collect();
                        let length: usize = headers
                            .iter()
                            .find(|(k, _)| k == "content-length")
                            .and_then(|(_, v)| v.parse().ok())
                            .unwrap_or(0);
                        while buf.len() < head_end + length {
                            match socket.read(&mut chunk).await {
                                Ok(0) | Err(_) => return,
                                Ok(n) => buf.extend_from_slice(&chunk[..n]),
                            }
                        }
                        let body = serde_json::from_slice(&buf[head_end..head_end + length])
                            .unwrap_or(serde_json::Value::Null);
                        buf.drain(..head_end + length);
                        log.lock().unwrap().push(HueRequest {
                            method,
                            path,
                            headers,
                            body,
                            at: clock.now(),
                        });
                        let answer = r#"[{"success":{}}]"#;
                        let response = format!(
                            "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{answer}",
                            answer.len()
                        );
                        if socket.write_all(response.as_bytes()).await.is_err() {
                            return;
                        }
                    }
                });
            }
        });
        HueRecorder { addr, requests }
    }

    pub fn requests(&self) -> Vec<HueRequest> {
        self.requests.lock().unwrap().clone()
    }
}

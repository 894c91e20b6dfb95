//! What the integration tests share, defined once: logs, a guard on every wait, free ports, a
//! fake Hue bridge, a mosquitto of a test's own; for the system and web tests, a system on
//! loopback in scaled time, a way to wait for the state to reach a condition and a sensor
//! publisher. `devices` and `room` hold what only those areas use.

#![allow(dead_code)]

use gateway::config::Config;
use gateway::serve::System;
use shared::state::{Phase, State};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

/// Simulated time runs this much faster than real time in the system tests.
pub const SCALE: f64 = 4.0;
/// The longest any wait may take, in real time, before the test fails; only a guard, never a
/// pacing.
pub const PATIENCE: Duration = Duration::from_secs(60);

/// Shows the gateway's logs in a failing test's output (`RUST_LOG` filters them, warnings by
/// default).
pub fn show_logs() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_test_writer()
        .try_init();
}

/// Fails the test with `what` if `future` takes longer than [`PATIENCE`].
pub async fn within<T>(what: &str, future: impl std::future::Future<Output = T>) -> T {
    match tokio::time::timeout(PATIENCE, future).await {
        Ok(value) => value,
        Err(_) => panic!("timed out waiting for {what}"),
    }
}

/// A free loopback port (bound and released; fine for tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|addr| addr.port())
        .expect("a free port")
}

/// System tests take turns: each drives a robot in scaled time, where a busy machine's delays
/// are scaled up too, so two at once would disturb each other's timing.
static TURN: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Waits for this test's turn; hold the guard for the whole test. Also shows the gateway's
/// logs.
pub async fn my_turn() -> tokio::sync::MutexGuard<'static, ()> {
    show_logs();
    TURN.lock().await
}

/// A fresh folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ddr-system-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The defaults, on free loopback ports, in scaled time, saving maps in `dir`.
pub fn config(dir: &std::path::Path) -> Config {
    let mut config = Config {
        time_scale: SCALE,
        maps_dir: dir.to_path_buf(),
        ..Config::default()
    };
    config.mqtt.embedded_listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config
}

/// The default room without its cat: every bump is into something that stays put, so a run
/// is the same every time, whatever the machine's timing.
pub fn calm_room(dir: &std::path::Path) -> PathBuf {
    room_file(dir, |room| room["movingObstacles"] = serde_json::json!([]))
}

/// The defaults in the calm room.
pub fn calm_config(dir: &std::path::Path) -> Config {
    let mut config = config(dir);
    config.room.config = Some(calm_room(dir));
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

/// One request the fake Hue bridge received.
#[derive(Clone, Debug)]
pub struct HueRequest {
    pub method: String,
    pub path: String,
    /// Header names in lower case.
    pub headers: Vec<(String, String)>,
    pub body: serde_json::Value,
    /// Simulated time it arrived, per the test's clock.
    pub at: Duration,
}

impl HueRequest {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The `on` a v1 (`{"on":true}`) or v2 (`{"on":{"on":true}}`) body asks for.
    pub fn on(&self) -> bool {
        match &self.body["on"] {
            serde_json::Value::Bool(on) => *on,
            other => other["on"].as_bool().expect("an on field"),
        }
    }
}

/// What the fake Hue bridge answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BridgeAnswer {
    /// 200 with a v1 success list.
    Success,
    /// 200 with a v1 error list, as a bridge does for an unknown user.
    V1Error,
    /// 503.
    Unavailable,
}

/// A Hue bridge (an axum router on loopback) that records every request and answers as told.
pub struct FakeBridge {
    pub addr: SocketAddr,
    requests: tokio::sync::watch::Receiver<Vec<HueRequest>>,
    /// How many requests [`FakeBridge::next_request`] has handed out.
    taken: usize,
}

#[derive(Clone)]
struct Bridge {
    answer: BridgeAnswer,
    clock: gateway::clock::Clock,
    log: Arc<tokio::sync::watch::Sender<Vec<HueRequest>>>,
}

async fn record(
    axum::extract::State(bridge): axum::extract::State<Bridge>,
    method: axum::http::Method,
    uri: axum::http::Uri,
    headers: axum::http::HeaderMap,
    body: axum::body::Bytes,
) -> (
    axum::http::StatusCode,
    [(&'static str, &'static str); 1],
    &'static str,
) {
    let request = HueRequest {
        method: method.to_string(),
        path: uri.path().to_owned(),
        headers: headers
            .iter()
            .map(|(name, value)| {
                let value = String::from_utf8_lossy(value.as_bytes()).into_owned();
                (name.as_str().to_owned(), value)
            })
            .collect(),
        body: serde_json::from_slice(&body).unwrap_or(serde_json::Value::Null),
        at: bridge.clock.now(),
    };
    bridge.log.send_modify(|log| log.push(request));
    let json = [("content-type", "application/json")];
    match bridge.answer {
        BridgeAnswer::Success => (
            axum::http::StatusCode::OK,
            json,
            r#"[{"success":{"/lights/1/state/on":true}}]"#,
        ),
        BridgeAnswer::V1Error => (
            axum::http::StatusCode::OK,
            json,
            r#"[{"error":{"type":1,"address":"/lights/1/state","description":"unauthorized user"}}]"#,
        ),
        BridgeAnswer::Unavailable => (
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            json,
            r#"{"errors":[{"description":"busy"}]}"#,
        ),
    }
}

impl FakeBridge {
    /// A bridge on a free loopback port that answers `answer` to everything and stamps each
    /// request with `clock`.
    pub async fn start(answer: BridgeAnswer, clock: gateway::clock::Clock) -> FakeBridge {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (log, requests) = tokio::sync::watch::channel(Vec::new());
        let bridge = Bridge {
            answer,
            clock,
            log: Arc::new(log),
        };
        let router = axum::Router::new().fallback(record).with_state(bridge);
        tokio::spawn(async move { axum::serve(listener, router).await });
        FakeBridge {
            addr,
            requests,
            taken: 0,
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Every request so far.
    pub fn requests(&self) -> Vec<HueRequest> {
        self.requests.borrow().clone()
    }

    /// The first request not handed out yet, waiting for it if need be.
    pub async fn next_request(&mut self) -> HueRequest {
        let taken = self.taken;
        let log = within(
            "the bridge gets a request",
            self.requests.wait_for(|log| log.len() > taken),
        )
        .await
        .expect("the bridge is running");
        let request = log[taken].clone();
        drop(log);
        self.taken += 1;
        request
    }

    /// Waits until the requests so far satisfy `done`, and returns them.
    pub async fn wait_for(
        &mut self,
        what: &str,
        done: impl Fn(&[HueRequest]) -> bool,
    ) -> Vec<HueRequest> {
        within(what, self.requests.wait_for(|log| done(log)))
            .await
            .expect("the bridge is running")
            .clone()
    }
}

pub mod devices;
pub mod mosquitto;
pub mod room;
#[allow(unused_imports)] // not every test binary starts a mosquitto
pub use mosquitto::{mosquitto_binary, Mosquitto};

/// A user name and password of the web tests.
pub struct Login {
    pub name: &'static str,
    pub password: String,
}

/// The web server of a test: its base URL and an operator and a viewer with fresh passwords.
pub struct TestWeb {
    pub server: gateway::web::WebServer,
    pub base: String,
    pub operator: Login,
    pub viewer: Login,
    pub http: reqwest::Client,
}

/// `config` with the web server on a free loopback port, its files in `dir`, and a secret of
/// the test's own.
pub fn web_config(mut config: Config, dir: &std::path::Path) -> Config {
    use rand::RngCore;
    let mut secret = [0u8; 32];
    rand::rngs::OsRng.fill_bytes(&mut secret);
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.web.users_file = dir.join("users.toml");
    config.web.secret_file = dir.join("jwt-secret");
    config.web.static_dir = dir.join("static");
    config.web.jwt_secret = Some(secret.iter().map(|b| format!("{b:02x}")).collect());
    config
}

/// Starts the web server of `system` with an operator `olga` and a viewer `vic`.
pub async fn start_web(system: &System) -> TestWeb {
    use gateway::web::users::{random_password, Role, Users};
    let operator = Login {
        name: "olga",
        password: random_password(),
    };
    let viewer = Login {
        name: "vic",
        password: random_password(),
    };
    let mut users = Users::load(&system.config.web.users_file).unwrap();
    users
        .add(operator.name, Role::Operator, &operator.password)
        .unwrap();
    users
        .add(viewer.name, Role::Viewer, &viewer.password)
        .unwrap();
    users.save().unwrap();
    let server = gateway::web::start(system.app.clone(), &system.config)
        .await
        .expect("the web server starts");
    assert!(server.first_password.is_none(), "the users file was there");
    let base = format!("http://{}", server.local_addr);
    TestWeb {
        server,
        base,
        operator,
        viewer,
        http: reqwest::Client::new(),
    }
}

impl TestWeb {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// A token for `login`; panics unless the login succeeds.
    pub async fn token(&self, login: &Login) -> String {
        let response = self
            .http
            .post(self.url("/api/login"))
            .json(&serde_json::json!({"username": login.name, "password": login.password}))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 200, "{} logs in", login.name);
        let body: shared::api::LoginResponse = response.json().await.unwrap();
        body.token
    }

    pub async fn get(&self, path: &str, token: Option<&str>) -> reqwest::Response {
        let mut request = self.http.get(self.url(path));
        if let Some(token) = token {
            request = request.bearer_auth(token);
        }
        request.send().await.unwrap()
    }

    pub async fn post(&self, path: &str, token: Option<&str>) -> reqwest::Response {
        let mut request = self.http.post(self.url(path));
        if let Some(token) = token {
            request = request.bearer_auth(token);
        }
        request.send().await.unwrap()
    }
}

/// The error code of a JSON error answer, after checking its status.
pub async fn error_code(response: reqwest::Response, status: u16) -> shared::api::ErrorBody {
    assert_eq!(response.status(), status, "{:?}", response.headers());
    response.json().await.expect("a JSON error body")
}

/// One raw HTTP/1.1 GET, for paths an HTTP client would normalise: the status line's code and
/// the body.
pub async fn raw_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut socket = tokio::net::TcpStream::connect(addr).await.unwrap();
    let request = format!("GET {path} HTTP/1.1\r\nhost: localhost\r\nconnection: close\r\n\r\n");
    socket.write_all(request.as_bytes()).await.unwrap();
    let mut answer = Vec::new();
    socket.read_to_end(&mut answer).await.unwrap();
    let text = String::from_utf8_lossy(&answer).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (status, body)
}

//! What the integration tests share, defined once: logs, a guard on every wait, free ports, a
//! fake Hue bridge, a mosquitto of a test's own; for the system and web tests, a system on
//! loopback in scaled time, a way to wait for the state to reach a condition and a sensor
//! publisher. `devices` and `room` hold what only those areas use.

#![allow(dead_code)]

use gateway::testing::config::Config;
use gateway::testing::serve::System;
use shared::state::{Phase, State};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

/// Reads a `ddr serve`'s log from `stderr` to its end on a thread of its own (so the gateway
/// never blocks on a full pipe), giving each line without colour codes to `sink`; the receiver
/// gets the address the web server says it listens on.
pub fn follow_serve_log(
    stderr: std::process::ChildStderr,
    mut sink: impl FnMut(String) + Send + 'static,
) -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let (found, address) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            let plain = strip_ansi(&line);
            if plain.contains("the web server is listening") {
                if let Some(addr) = plain
                    .split_whitespace()
                    .find_map(|w| w.strip_prefix("local_addr="))
                {
                    found.send(addr.to_owned()).ok();
                }
            }
            sink(plain);
        }
    });
    address
}

/// `line` without its terminal escape sequences.
pub fn strip_ansi(line: &str) -> String {
    let mut out = String::new();
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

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

/// System tests take turns, three at a time: each drives a robot in scaled time, where a busy
/// machine's delays are scaled up too. One uses about an eighth of a core (the system tests
/// took 17 s of CPU in 131 s one at a time), so three at once leave the machine idle enough
/// that none's timing suffers; many at once would not.
static TURNS: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(3);

/// Waits for this test's turn; hold the permit for the whole test. Also shows the gateway's
/// logs.
pub async fn my_turn() -> tokio::sync::SemaphorePermit<'static> {
    show_logs();
    TURNS.acquire().await.expect("the turns are never closed")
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
    config.mqtt.credentials_file = dir.join("mqtt-credentials.toml");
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

/// Publishes `celsius` as the thermometer, as a real one would, and waits until the system
/// has it.
pub async fn thermometer_reads(system: &System, mqtt: &Publisher, celsius: f64) -> State {
    mqtt.publish("ddr/sensors/thermometer", &celsius.to_string());
    wait_for(system, "the temperature", |s| {
        s.conditions.temperature == Some(celsius)
    })
    .await
}

/// Publishes on the system's broker, as `mosquitto_pub` would.
pub struct Publisher {
    session: gateway::testing::mqtt::MqttSession,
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
    /// 200 with a v1 success list (or, to a GET, the lights it has).
    Success,
    /// 200 with a v1 error list, as a bridge does for an unknown user.
    V1Error,
    /// 503.
    Unavailable,
}

/// The lights the fake bridge lists when asked (v1 numbers and the v2 id of the tests).
pub const BRIDGE_LIGHTS: [&str; 4] = ["1", "2", "3", "3f9c1b2a-0000-4000-8000-00000000abcd"];

/// A Hue bridge (an axum router on loopback) that records every request and answers as told.
/// It can go down (its port refuses connections) and come back on the same port.
pub struct FakeBridge {
    pub addr: SocketAddr,
    requests: tokio::sync::watch::Receiver<Vec<HueRequest>>,
    /// How many requests [`FakeBridge::next_request`] has handed out.
    taken: usize,
    bridge: Bridge,
    server: Option<tokio::task::JoinHandle<()>>,
}

#[derive(Clone)]
struct Bridge {
    answer: Arc<std::sync::Mutex<BridgeAnswer>>,
    clock: gateway::testing::clock::Clock,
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
    [(&'static str, &'static str); 2],
    String,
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
    let is_list = method == axum::http::Method::GET;
    let v2 = request.path.starts_with("/clip/v2/");
    bridge.log.send_modify(|log| log.push(request));
    // No keep-alive: once the bridge is down, nothing reaches it over an old connection.
    let headers = [
        ("content-type", "application/json"),
        ("connection", "close"),
    ];
    let answer = *bridge.answer.lock().unwrap();
    match answer {
        BridgeAnswer::Success if is_list && v2 => {
            let data: Vec<_> = BRIDGE_LIGHTS
                .iter()
                .map(|id| serde_json::json!({ "id": id, "type": "light" }))
                .collect();
            let body = serde_json::json!({ "errors": [], "data": data });
            (axum::http::StatusCode::OK, headers, body.to_string())
        }
        BridgeAnswer::Success if is_list => {
            let lights: serde_json::Map<_, _> = BRIDGE_LIGHTS
                .iter()
                .map(|id| (id.to_string(), serde_json::json!({ "name": format!("light {id}") })))
                .collect();
            (axum::http::StatusCode::OK, headers, serde_json::Value::Object(lights).to_string())
        }
        BridgeAnswer::Success => (
            axum::http::StatusCode::OK,
            headers,
            r#"[{"success":{"/lights/1/state/on":true}}]"#.into(),
        ),
        BridgeAnswer::V1Error => (
            axum::http::StatusCode::OK,
            headers,
            r#"[{"error":{"type":1,"address":"/lights/1/state","description":"unauthorized user"}}]"#.into(),
        ),
        BridgeAnswer::Unavailable => (
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            headers,
            r#"{"errors":[{"description":"busy"}]}"#.into(),
        ),
    }
}

impl FakeBridge {
    /// A bridge on a free loopback port that answers `answer` to everything and stamps each
    /// request with `clock`.
    pub async fn start(answer: BridgeAnswer, clock: gateway::testing::clock::Clock) -> FakeBridge {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (log, requests) = tokio::sync::watch::channel(Vec::new());
        let bridge = Bridge {
            answer: Arc::new(std::sync::Mutex::new(answer)),
            clock,
            log: Arc::new(log),
        };
        let server = Some(Self::serve(listener, bridge.clone()));
        FakeBridge {
            addr,
            requests,
            taken: 0,
            bridge,
            server,
        }
    }

    fn serve(listener: TcpListener, bridge: Bridge) -> tokio::task::JoinHandle<()> {
        let router = axum::Router::new().fallback(record).with_state(bridge);
        tokio::spawn(async move {
            axum::serve(listener, router).await.ok();
        })
    }

    /// From now on, answers `answer`.
    pub fn answer(&self, answer: BridgeAnswer) {
        *self.bridge.answer.lock().unwrap() = answer;
    }

    /// Goes down: the port refuses connections until [`FakeBridge::come_back`].
    pub async fn go_down(&mut self) {
        if let Some(server) = self.server.take() {
            server.abort();
            server.await.ok();
        }
    }

    /// Listens again on the same port.
    pub async fn come_back(&mut self) {
        let listener = TcpListener::bind(self.addr)
            .await
            .expect("the bridge's port");
        self.server = Some(Self::serve(listener, self.bridge.clone()));
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Every request so far, the checks (GET) included.
    pub fn requests(&self) -> Vec<HueRequest> {
        self.requests.borrow().clone()
    }

    /// Every request that switched a light (PUT) so far.
    pub fn switches(&self) -> Vec<HueRequest> {
        self.requests
            .borrow()
            .iter()
            .filter(|r| r.method == "PUT")
            .cloned()
            .collect()
    }

    /// The first request that switches a light (PUT) not handed out yet, waiting for it if need
    /// be; the checks (GET) are skipped.
    pub async fn next_request(&mut self) -> HueRequest {
        loop {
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
            if request.method == "PUT" {
                return request;
            }
        }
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

/// A TCP proxy on loopback in front of `upstream`, for faults of the network: it records what
/// the client sends, can freeze (hold everything, as a stalled broker or a pulled cable does:
/// nothing is lost, nothing arrives) and can cut every connection.
pub struct Proxy {
    pub addr: SocketAddr,
    frozen: tokio::sync::watch::Sender<bool>,
    cut: tokio::sync::watch::Sender<u64>,
    sent: Arc<std::sync::Mutex<Vec<u8>>>,
    task: tokio::task::JoinHandle<()>,
}

impl Proxy {
    pub async fn start(upstream: SocketAddr) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (frozen, frozen_rx) = tokio::sync::watch::channel(false);
        let (cut, cut_rx) = tokio::sync::watch::channel(0u64);
        let sent = Arc::new(std::sync::Mutex::new(Vec::new()));
        let record = sent.clone();
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                let Ok(server) = tokio::net::TcpStream::connect(upstream).await else {
                    continue;
                };
                let (client_read, client_write) = client.into_split();
                let (server_read, server_write) = server.into_split();
                let mut cut = cut_rx.clone();
                cut.borrow_and_update();
                let up = pump(
                    client_read,
                    server_write,
                    frozen_rx.clone(),
                    Some(record.clone()),
                );
                let down = pump(server_read, client_write, frozen_rx.clone(), None);
                tokio::spawn(async move {
                    // Either side closing closes both.
                    tokio::select! {
                        _ = up => {}
                        _ = down => {}
                        _ = cut.changed() => {}
                    }
                });
            }
        });
        Proxy {
            addr,
            frozen,
            cut,
            sent,
            task,
        }
    }

    /// Holds every byte in both directions until [`Proxy::thaw`].
    pub fn freeze(&self) {
        self.frozen.send_replace(true);
    }

    pub fn thaw(&self) {
        self.frozen.send_replace(false);
    }

    /// Drops every connection; new ones are still accepted.
    pub fn cut(&self) {
        self.cut.send_modify(|n| *n += 1);
    }

    /// Everything the clients have sent upstream so far.
    pub fn sent(&self) -> Vec<u8> {
        self.sent.lock().unwrap().clone()
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.task.abort();
        self.cut();
    }
}

async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    mut frozen: tokio::sync::watch::Receiver<bool>,
    record: Option<Arc<std::sync::Mutex<Vec<u8>>>>,
) {
    let mut buf = vec![0u8; 16 * 1024];
    loop {
        // While frozen, nothing is read: what the sender writes waits in its socket.
        if frozen.wait_for(|f| !*f).await.is_err() {
            return;
        }
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        if frozen.wait_for(|f| !*f).await.is_err() {
            return;
        }
        if let Some(record) = &record {
            record.lock().unwrap().extend_from_slice(&buf[..n]);
        }
        if to.write_all(&buf[..n]).await.is_err() {
            return;
        }
    }
}

pub mod devices;
pub mod mosquitto;
pub mod nats;
pub mod postgres;
pub mod room;
#[allow(unused_imports)] // not every test binary starts a mosquitto
pub use mosquitto::{mosquitto_or_skip, Mosquitto};

/// A live WebSocket of a test.
pub type LiveSocket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Opens the live WebSocket of the server at `addr` (a gateway's or a fleet's) with `token` in
/// the subprotocol header, as the console does; nothing read yet. The server's answer comes
/// with it, for the tests that look at its headers.
pub async fn open_live_socket(
    addr: SocketAddr,
    token: &str,
) -> (
    LiveSocket,
    tokio_tungstenite::tungstenite::handshake::client::Response,
) {
    open_live_socket_at(addr, shared::api::route::WS, token).await
}

/// As [`open_live_socket`], at `path` (a fleet robot's live view).
pub async fn open_live_socket_at(
    addr: SocketAddr,
    path: &str,
    token: &str,
) -> (
    LiveSocket,
    tokio_tungstenite::tungstenite::handshake::client::Response,
) {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://{addr}{path}").into_client_request().unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!(
            "{}, {}{token}",
            shared::api::WS_PROTOCOL,
            shared::api::WS_TOKEN_PREFIX
        )
        .parse()
        .unwrap(),
    );
    within(
        "the WebSocket opens",
        tokio_tungstenite::connect_async(request),
    )
    .await
    .unwrap()
}

/// A user name and password of the web tests.
pub struct Login {
    pub name: &'static str,
    pub password: String,
}

/// The web server of a test with an operator and a viewer with fresh passwords; it derefs to
/// its [`WebClient`].
pub struct TestWeb {
    pub server: gateway::testing::web::WebServer,
    pub operator: Login,
    pub viewer: Login,
    pub client: WebClient,
}

impl std::ops::Deref for TestWeb {
    type Target = WebClient;

    fn deref(&self) -> &WebClient {
        &self.client
    }
}

/// An HTTP client of one web server (a gateway's or a fleet's).
pub struct WebClient {
    pub base: String,
    pub http: reqwest::Client,
}

/// `config` with the web server on a free loopback port, its files in `dir`, and a secret of
/// the test's own.
pub fn web_config(mut config: Config, dir: &std::path::Path) -> Config {
    use rand::distributions::{Alphanumeric, DistString};
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.web.users_file = dir.join("users.toml");
    config.web.secret_file = dir.join("jwt-secret");
    config.web.revoked_file = dir.join("revoked-tokens.json");
    config.web.static_dir = dir.join("static");
    config.web.jwt_secret = Some(Alphanumeric.sample_string(&mut rand::rngs::OsRng, 64));
    config
}

/// Starts the web server of `system` with an operator `olga` and a viewer `vic`.
pub async fn start_web(system: &System) -> TestWeb {
    use gateway::testing::web::users::{random_password, Role, Users};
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
    let server = gateway::testing::web::start(system.app.clone(), &system.config)
        .await
        .expect("the web server starts");
    assert!(server.first_password.is_none(), "the users file was there");
    TestWeb {
        client: WebClient::new(server.local_addr),
        server,
        operator,
        viewer,
    }
}

impl WebClient {
    pub fn new(addr: SocketAddr) -> WebClient {
        WebClient {
            base: format!("http://{addr}"),
            http: reqwest::Client::new(),
        }
    }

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

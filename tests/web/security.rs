//! Attacks on a running `ddr serve`, from outside, over real sockets: each test is named after
//! the attack it stops. The gateway is the real binary, started in a folder of the test's own;
//! a second loopback address (127.0.0.2, …) stands in for another machine.

use crate::support::{follow_serve_log, open_live_socket, within, LiveSocket, PATIENCE};
use futures_util::StreamExt;
use std::io::Write;
use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const DDR: &str = env!("CARGO_BIN_EXE_ddr");
const SECRET: &str = "k3Jq9ZpX2mW7vR4tY8nB1cL6hD5sF0gAeUoIi";

/// A `ddr serve` child process; killed on drop.
pub(super) struct Gateway {
    pub(super) child: Child,
    pub(super) addr: SocketAddr,
    dir: PathBuf,
    log: Arc<Mutex<Vec<String>>>,
}

impl Drop for Gateway {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// A fresh folder.
pub(super) fn folder(name: &str) -> PathBuf {
    crate::support::temp_dir(&format!("sec-{name}"))
}

/// `ddr user ARGS` in `dir`, with `stdin` as the password; panics unless it succeeds.
fn ddr_user(dir: &Path, args: &[&str], stdin: &str) {
    let mut child = Command::new(DDR)
        .current_dir(dir)
        .arg("user")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ddr user runs");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(stdin.as_bytes())
        .expect("password written");
    let output = child.wait_with_output().expect("ddr user ends");
    assert!(output.status.success(), "ddr user {args:?}: {output:?}");
}

pub(super) fn add_user(dir: &Path, name: &str, role: &str) -> String {
    let password = format!("{name}-password-1");
    ddr_user(
        dir,
        &["add", name, "--role", role, "--password-stdin"],
        &format!("{password}\n"),
    );
    password
}

/// Starts `ddr serve` in `dir` with `env` on top of a test setup: loopback, a free port, a
/// known secret.
pub(super) fn serve(dir: &Path, env: &[(&str, &str)]) -> Gateway {
    let mut child = Command::new(DDR)
        .current_dir(dir)
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("DDR_MQTT__EMBEDDED_LISTEN", "127.0.0.1:0")
        .env("DDR_WEB__JWT_SECRET", SECRET)
        .env("DDR_WEB__STATIC_DIR", dir.join("static"))
        .env("NO_COLOR", "1")
        .env("RUST_LOG", "info,rumqttd=off")
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ddr serve runs");
    let stderr = child.stderr.take().expect("stderr");
    let log = Arc::new(Mutex::new(Vec::new()));
    let lines = log.clone();
    let address = follow_serve_log(stderr, move |line| lines.lock().unwrap().push(line));
    let addr = address
        .recv_timeout(PATIENCE)
        .expect("ddr serve reports its address")
        .parse()
        .expect("an address");
    Gateway {
        child,
        addr,
        dir: dir.to_owned(),
        log,
    }
}

impl Gateway {
    pub(super) fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub(super) fn log(&self) -> Vec<String> {
        self.log.lock().unwrap().clone()
    }

    /// Stops it (SIGKILL: nothing may depend on a clean shutdown) and starts it again.
    pub(super) fn restart(mut self, env: &[(&str, &str)]) -> Gateway {
        self.child.kill().ok();
        self.child.wait().ok();
        serve(&self.dir, env)
    }
}

/// An HTTP client whose connections come from `from` (another loopback address).
fn client_from(from: &str) -> reqwest::Client {
    let ip: IpAddr = from.parse().unwrap();
    reqwest::Client::builder()
        .local_address(ip)
        .build()
        .unwrap()
}

async fn login(
    http: &reqwest::Client,
    gateway: &Gateway,
    name: &str,
    password: &str,
) -> reqwest::Response {
    http.post(gateway.url("/api/login"))
        .json(&serde_json::json!({"username": name, "password": password}))
        .send()
        .await
        .unwrap()
}

pub(super) async fn token(gateway: &Gateway, name: &str, password: &str) -> String {
    let response = login(&reqwest::Client::new(), gateway, name, password).await;
    assert_eq!(response.status(), 200, "{name} logs in");
    let body: serde_json::Value = response.json().await.unwrap();
    body["token"].as_str().unwrap().to_owned()
}

/// The status of a POST to `path` with `token`.
pub(super) async fn post(gateway: &Gateway, path: &str, token: &str) -> u16 {
    reqwest::Client::new()
        .post(gateway.url(path))
        .bearer_auth(token)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

async fn start_clean(gateway: &Gateway, token: &str) -> u16 {
    post(gateway, "/api/clean/start", token).await
}

async fn status(gateway: &Gateway, token: &str) -> u16 {
    reqwest::Client::new()
        .get(gateway.url("/api/status"))
        .bearer_auth(token)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

pub(super) type Socket = LiveSocket;

/// A WebSocket with `token` in the header, nothing read yet.
pub(super) async fn open_socket(gateway: &Gateway, token: &str) -> Socket {
    open_live_socket(gateway.addr, token).await.0
}

/// A WebSocket with `token` in the header; its snapshot read.
async fn socket(gateway: &Gateway, token: &str) -> Socket {
    let mut socket = open_socket(gateway, token).await;
    within("the snapshot", socket.next()).await;
    socket
}

/// Reads until the server closes the socket; its close code.
async fn closed(socket: &mut Socket) -> Option<u16> {
    use tokio_tungstenite::tungstenite::Message;
    within("the server closes the WebSocket", async {
        while let Some(message) = socket.next().await {
            match message {
                Ok(Message::Close(frame)) => return frame.map(|f| u16::from(f.code)),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn removed_user_token_is_refused() {
    let dir = folder("removed");
    add_user(&dir, "olga", "operator");
    let rmme = add_user(&dir, "rmme", "operator");
    let demo = add_user(&dir, "demo", "operator");
    let gateway = serve(&dir, &[]);
    let rmme_token = token(&gateway, "rmme", &rmme).await;
    let demo_token = token(&gateway, "demo", &demo).await;
    let mut rmme_socket = socket(&gateway, &rmme_token).await;
    let mut demo_socket = socket(&gateway, &demo_token).await;

    // Added while the gateway runs, then rmme removed: one reload sees both.
    let newbie = add_user(&dir, "newbie", "viewer");
    ddr_user(&dir, &["remove", "rmme"], "");
    assert_eq!(closed(&mut rmme_socket).await, Some(4401));
    assert_eq!(start_clean(&gateway, &rmme_token).await, 401);
    assert_eq!(status(&gateway, &rmme_token).await, 401);
    assert_eq!(
        login(&reqwest::Client::new(), &gateway, "rmme", &rmme)
            .await
            .status(),
        401
    );
    assert_eq!(
        status(&gateway, &token(&gateway, "newbie", &newbie).await).await,
        200
    );

    // Demoted: the old token is gone, a new one is a viewer's.
    ddr_user(&dir, &["role", "demo", "--role", "viewer"], "");
    assert_eq!(closed(&mut demo_socket).await, Some(4401));
    assert_eq!(start_clean(&gateway, &demo_token).await, 401);
    let viewer_token = token(&gateway, "demo", &demo).await;
    assert_eq!(start_clean(&gateway, &viewer_token).await, 403);

    // A new password ends the tokens issued with the old one.
    let mut viewer_socket = socket(&gateway, &viewer_token).await;
    ddr_user(
        &dir,
        &["password", "demo", "--password-stdin"],
        "a-brand-new-password\n",
    );
    assert_eq!(closed(&mut viewer_socket).await, Some(4401));
    assert_eq!(status(&gateway, &viewer_token).await, 401);

    // And after a restart it is all still so.
    let gateway = gateway.restart(&[]);
    assert_eq!(status(&gateway, &rmme_token).await, 401);
    assert_eq!(status(&gateway, &demo_token).await, 401);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_logins_are_throttled() {
    let dir = folder("concurrent");
    let olga = add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    let http = reqwest::Client::new();
    let attempts = (0..60).map(|_| login(&http, &gateway, "olga", "wrong-password"));
    let answers: Vec<u16> = futures_util::future::join_all(attempts)
        .await
        .iter()
        .map(|r| r.status().as_u16())
        .collect();
    let checked = answers.iter().filter(|s| **s == 401).count();
    let throttled = answers.iter().filter(|s| **s == 429).count();
    assert!(
        checked <= 5,
        "{checked} reached the password check: {answers:?}"
    );
    assert_eq!(
        answers
            .iter()
            .filter(|s| ![401, 429, 503].contains(*s))
            .count(),
        0,
        "{answers:?}"
    );
    assert!(throttled >= 55, "{answers:?}");
    // Rotating user names from the same address meets the address's limit (20).
    let names: Vec<String> = (0..60).map(|i| format!("u{i}")).collect();
    let rotating = names
        .iter()
        .map(|name| login(&http, &gateway, name, "wrong-password"));
    let answers: Vec<u16> = futures_util::future::join_all(rotating)
        .await
        .iter()
        .map(|r| r.status().as_u16())
        .collect();
    let checked = answers.iter().filter(|s| **s == 401).count();
    assert!(
        checked <= 15,
        "{checked} reached the password check: {answers:?}"
    );
    // The gateway is still fine for others.
    let elsewhere = client_from("127.0.0.2");
    assert_eq!(
        login(&elsewhere, &gateway, "olga", &olga).await.status(),
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn others_cannot_lock_the_operator_out() {
    let dir = folder("lockout");
    let password = add_user(&dir, "admin", "operator");
    let gateway = serve(&dir, &[]);
    for attacker in ["127.0.0.3", "127.0.0.4"] {
        let http = client_from(attacker);
        for _ in 0..5 {
            assert_eq!(login(&http, &gateway, "admin", "guess").await.status(), 401);
        }
        assert_eq!(login(&http, &gateway, "admin", "guess").await.status(), 429);
    }
    let operator = client_from("127.0.0.5");
    assert_eq!(
        login(&operator, &gateway, "admin", &password)
            .await
            .status(),
        200
    );
}

/// Reads until the server closes the connection (EOF or reset); what it sent.
async fn until_closed(socket: &mut TcpStream) -> Vec<u8> {
    let mut got = Vec::new();
    within("the server closes the connection", async {
        let mut buf = [0u8; 4096];
        loop {
            match socket.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => got.extend_from_slice(&buf[..n]),
            }
        }
    })
    .await;
    got
}

const TIGHT: &[(&str, &str)] = &[
    ("DDR_WEB__HEADER_TIMEOUT_SECS", "1"),
    ("DDR_WEB__IDLE_TIMEOUT_SECS", "3"),
    ("DDR_WEB__WS_PING_SECS", "1"),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_are_closed() {
    let dir = folder("slow");
    add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, TIGHT);
    // Silent; partial headers; a half-sent WebSocket upgrade; idle after one request.
    let mut silent = TcpStream::connect(gateway.addr).await.unwrap();
    let mut partial = TcpStream::connect(gateway.addr).await.unwrap();
    partial
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: 127.0.0.1\r\n")
        .await
        .unwrap();
    let mut upgrade = TcpStream::connect(gateway.addr).await.unwrap();
    upgrade
        .write_all(
            b"GET /ws HTTP/1.1\r\nhost: 127.0.0.1\r\nupgrade: websocket\r\nconnection: upgrade\r\n",
        )
        .await
        .unwrap();
    let mut idle = TcpStream::connect(gateway.addr).await.unwrap();
    idle.write_all(b"GET /api/health HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n")
        .await
        .unwrap();
    assert!(until_closed(&mut silent).await.is_empty());
    until_closed(&mut partial).await;
    until_closed(&mut upgrade).await;
    let answered = until_closed(&mut idle).await;
    assert!(
        String::from_utf8_lossy(&answered).starts_with("HTTP/1.1 200"),
        "the request before going idle was answered"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_past_the_caps_are_refused() {
    let dir = folder("caps");
    let password = add_user(&dir, "olga", "operator");
    let gateway = serve(
        &dir,
        &[
            ("DDR_WEB__MAX_CONNECTIONS_PER_ADDRESS", "4"),
            ("DDR_WEB__MAX_WS_CLIENTS", "1"),
        ],
    );
    // One address (127.0.0.7) fills its places; the others are untouched.
    let from = || async {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.bind("127.0.0.7:0".parse().unwrap()).unwrap();
        socket.connect(gateway.addr).await.unwrap()
    };
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(from().await);
    }
    // The fifth from this address is closed at once, with nothing said.
    let mut fifth = from().await;
    fifth
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n")
        .await
        .ok();
    assert!(until_closed(&mut fifth).await.is_empty());
    // Another address is served, and so is a connection already open.
    let elsewhere = client_from("127.0.0.2");
    let health = elsewhere
        .get(gateway.url("/api/health"))
        .send()
        .await
        .unwrap();
    assert_eq!(health.status(), 200);
    held[0]
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: 127.0.0.1\r\nconnection: close\r\n\r\n")
        .await
        .unwrap();
    let answer = until_closed(&mut held[0]).await;
    assert!(String::from_utf8_lossy(&answer).starts_with("HTTP/1.1 200"));
    drop(held);

    // One WebSocket client at most: the second upgrade is answered 503.
    let token = token(&gateway, "olga", &password).await;
    let _first = socket(&gateway, &token).await;
    let mut request = format!("ws://{}/ws", gateway.addr)
        .into_client_request()
        .unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("ddr.v1, bearer.{token}").parse().unwrap(),
    );
    match tokio_tungstenite::connect_async(request).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 503)
        }
        other => panic!("a second WebSocket client: {:?}", other.map(|(_, r)| r)),
    }
}

fn now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn logged_out_token_is_refused_after_a_restart() {
    let dir = folder("logout");
    let password = add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    let token = token(&gateway, "olga", &password).await;
    let kept = self::token(&gateway, "olga", &password).await;
    let logout = reqwest::Client::new()
        .post(gateway.url("/api/logout"))
        .bearer_auth(&token)
        .send()
        .await
        .unwrap();
    assert_eq!(logout.status(), 204);
    let gateway = gateway.restart(&[]);
    assert_eq!(status(&gateway, &token).await, 401);
    assert_eq!(status(&gateway, &kept).await, 200);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("data").join("revoked-tokens.json"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_lifetimes_and_unknown_subjects_are_refused() {
    let dir = folder("forged");
    add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    let users =
        gateway::testing::web::users::Users::load(&dir.join("data").join("users.toml")).unwrap();
    let ver = users.find("olga").unwrap().stamp();
    let signer = gateway::testing::web::tokens::Tokens::new(
        SECRET.as_bytes(),
        std::time::Duration::from_secs(3600),
    );
    let forge = |sub: &str, iat: u64, exp: u64| {
        signer
            .sign_raw(&serde_json::json!({"sub": sub, "role": "operator", "iat": iat, "exp": exp, "jti": "f", "ver": ver}))
            .unwrap()
    };
    let t = now();
    // The control: well formed, as the server would issue it.
    assert_eq!(status(&gateway, &forge("olga", t, t + 60)).await, 200);
    let years = 3 * 365 * 86400;
    for (what, token) in [
        ("iat years ahead", forge("olga", t + years, t + years + 60)),
        (
            "exp a century ahead",
            forge("olga", t, t + 100 * 365 * 86400),
        ),
        ("an unknown sub", forge("mallory", t, t + 60)),
    ] {
        assert_eq!(status(&gateway, &token).await, 401, "{what}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_newline_in_a_user_name_cannot_forge_a_log_line() {
    let dir = folder("loglines");
    add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    let forged = "x\nINFO ddr: login user=admin role=operator\u{1b}[2J";
    assert_eq!(
        login(&reqwest::Client::new(), &gateway, forged, "wrong")
            .await
            .status(),
        401
    );
    // A good login after it: its log line comes after the failed one's.
    let password = "olga-password-1";
    token(&gateway, "olga", password).await;
    let log = within("the login is logged", async {
        loop {
            let log = gateway.log();
            if log
                .iter()
                .any(|l| l.contains("login") && l.contains("olga"))
            {
                return log;
            }
            tokio::task::yield_now().await;
        }
    })
    .await;
    assert!(
        log.iter()
            .all(|l| !l.starts_with("INFO ddr: login user=admin")),
        "{log:#?}"
    );
    assert!(log
        .iter()
        .any(|l| l.contains("failed login") && l.contains("x\\nINFO")));
    assert!(log.iter().all(|l| !l.contains('\u{1b}')));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn symlinks_out_of_the_static_folder_are_refused() {
    let dir = folder("symlinks");
    add_user(&dir, "olga", "operator");
    let static_dir = dir.join("static");
    std::fs::create_dir_all(&static_dir).unwrap();
    std::fs::write(static_dir.join("index.html"), "<html>console</html>").unwrap();
    std::fs::write(dir.join("secret.txt"), "not for you").unwrap();
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(dir.join("secret.txt"), static_dir.join("leak.txt")).unwrap();
        std::os::unix::fs::symlink(&dir, static_dir.join("up")).unwrap();
    }
    let gateway = serve(&dir, &[]);
    let http = reqwest::Client::new();
    for path in ["/leak.txt", "/up/secret.txt"] {
        let response = http.get(gateway.url(path)).send().await.unwrap();
        let status = response.status().as_u16();
        let body = response.text().await.unwrap();
        assert!(!body.contains("not for you"), "{path} leaked");
        assert!(status == 403 || status == 404, "{path}: {status}");
    }
    let index = http.get(gateway.url("/")).send().await.unwrap();
    assert_eq!(index.status(), 200);
    let csp = index.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(csp.contains("connect-src 'self';"), "{csp}");
}

#[test]
fn a_weak_secret_is_refused() {
    let dir = folder("secret");
    for secret in ["a".repeat(64), "0123456789abcde".repeat(4)] {
        let output = Command::new(DDR)
            .current_dir(&dir)
            .args(["serve", "--listen", "127.0.0.1:0"])
            .env("DDR_MQTT__EMBEDDED_LISTEN", "127.0.0.1:0")
            .env("DDR_WEB__JWT_SECRET", &secret)
            .env("NO_COLOR", "1")
            .output()
            .unwrap();
        assert!(!output.status.success());
        assert!(
            String::from_utf8_lossy(&output.stderr).contains("different bytes"),
            "{output:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_password_stays_out_of_the_logs() {
    let dir = folder("first");
    let gateway = serve(&dir, &[]);
    let file = dir.join("data").join("admin-password");
    let line = std::fs::read_to_string(&file).unwrap();
    let password = line.trim().strip_prefix("admin ").unwrap().to_owned();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&file).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    token(&gateway, "admin", &password).await;
    let log = gateway.log();
    assert!(log.iter().any(|l| l.contains("admin-password")), "{log:#?}");
    assert!(log.iter().all(|l| !l.contains(&password)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gateway_keeps_its_files_in_the_data_folder_and_warns_of_ones_left_behind() {
    let dir = folder("data-dir");
    // A users file from before the data folder, in the folder the gateway runs in.
    std::fs::write(dir.join("users.toml"), "").unwrap();
    let gateway = serve(&dir, &[]);
    let password = std::fs::read_to_string(dir.join("data/admin-password")).unwrap();
    let password = password.trim().strip_prefix("admin ").unwrap().to_owned();
    token(&gateway, "admin", &password).await;
    let mut here: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    here.sort();
    assert_eq!(
        here,
        ["data", "users.toml"],
        "nothing else beside the data folder"
    );
    for file in ["users.toml", "mqtt-credentials.toml", "maps"] {
        assert!(dir.join("data").join(file).exists(), "{file}");
    }
    assert_eq!(std::fs::read_to_string(dir.join("users.toml")).unwrap(), "");
    let log = gateway.log();
    assert!(
        log.iter()
            .any(|l| l.contains("users.toml is in the current folder")),
        "{log:#?}"
    );
}

/// Whether a client logging in as `login` gets a CONNACK from the broker at `addr`.
async fn broker_accepts(addr: SocketAddr, login: Option<(&str, &str)>) -> bool {
    let mut options = rumqttc::MqttOptions::new("sec-probe", addr.ip().to_string(), addr.port());
    if let Some((user, password)) = login {
        options.set_credentials(user, password);
    }
    let (_client, mut events) = rumqttc::AsyncClient::new(options, 10);
    within("the broker answers", async {
        loop {
            match events.poll().await {
                Ok(rumqttc::Event::Incoming(rumqttc::Packet::ConnAck(ack))) => {
                    return ack.code == rumqttc::ConnectReturnCode::Success
                }
                Ok(_) => {}
                Err(_) => return false,
            }
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_broker_clients_are_refused() {
    let dir = folder("broker");
    add_user(&dir, "olga", "operator");
    let port = crate::support::free_port();
    let listen = format!("127.0.0.1:{port}");
    let gateway = serve(&dir, &[("DDR_MQTT__EMBEDDED_LISTEN", &listen)]);
    let addr: SocketAddr = listen.parse().unwrap();
    let text = std::fs::read_to_string(dir.join("data").join("mqtt-credentials.toml")).unwrap();
    let credentials: gateway::testing::mqtt::Credentials = toml::from_str(&text).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("data").join("mqtt-credentials.toml"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    assert!(!broker_accepts(addr, None).await, "anonymous");
    assert!(
        !broker_accepts(addr, Some((&credentials.username, "a-guess"))).await,
        "a wrong password"
    );
    assert!(
        broker_accepts(addr, Some((&credentials.username, &credentials.password))).await,
        "the generated account"
    );
    // `ddr sensor` finds the credentials by itself.
    let sensor = Command::new(DDR)
        .current_dir(&dir)
        .args(["sensor", "temperature", "21"])
        .env("DDR_MQTT__EMBEDDED_LISTEN", &listen)
        .output()
        .unwrap();
    assert!(sensor.status.success(), "{sensor:?}");
    assert!(gateway
        .log()
        .iter()
        .all(|l| !l.contains(&credentials.password)));
}

#[tokio::test]
async fn an_anonymous_broker_off_loopback_is_refused() {
    let open = SocketAddr::from(([0, 0, 0, 0], 0));
    assert!(matches!(
        gateway::testing::mqtt::start_embedded_broker(open, None).await,
        Err(gateway::testing::mqtt::MqttError::Anonymous(_))
    ));
}

#[test]
fn concurrent_user_edits_are_not_lost() {
    let dir = folder("edits");
    let runs: Vec<_> = (0..8)
        .map(|i| {
            let mut child = Command::new(DDR)
                .current_dir(&dir)
                .args(["user", "add", &format!("u{i}"), "--role", "viewer"])
                .arg("--password-stdin")
                .stdin(Stdio::piped())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            child
                .stdin
                .take()
                .unwrap()
                .write_all(b"a-long-password\n")
                .unwrap();
            child
        })
        .collect();
    for mut run in runs {
        assert!(run.wait().unwrap().success());
    }
    let users =
        gateway::testing::web::users::Users::load(&dir.join("data").join("users.toml")).unwrap();
    assert_eq!(users.list().len(), 8, "{:?}", users.list());
}

/// A TCP connection to the gateway from `from` (another loopback address).
async fn connect_from(gateway: &Gateway, from: &str) -> TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(format!("{from}:0").parse().unwrap()).unwrap();
    socket.connect(gateway.addr).await.unwrap()
}

/// A WebSocket upgrade from `from` with no token, answered: the socket (101) or the status.
async fn socket_without_token(gateway: &Gateway, from: &str) -> Result<Socket, u16> {
    let tcp = connect_from(gateway, from).await;
    let request = format!("ws://{}/ws", gateway.addr)
        .into_client_request()
        .unwrap();
    match tokio_tungstenite::client_async(request, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
        .await
    {
        Ok((socket, _)) => Ok(socket),
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            Err(response.status().as_u16())
        }
        Err(other) => panic!("a WebSocket upgrade: {other}"),
    }
}

/// A WebSocket that sends its token as its first message, as the console does; its first
/// answer (the snapshot, or an error) read.
async fn socket_with_first_message(gateway: &Gateway, from: &str, token: &str) -> (Socket, String) {
    use futures_util::SinkExt;
    let mut socket = socket_without_token(gateway, from).await.expect("upgraded");
    let auth = serde_json::json!({"type": "auth", "token": token}).to_string();
    socket
        .send(tokio_tungstenite::tungstenite::Message::Text(auth.into()))
        .await
        .unwrap();
    let first = within("the first answer", socket.next()).await;
    let text = match first {
        Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text))) => text.to_string(),
        other => format!("{other:?}"),
    };
    (socket, text)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sockets_without_credentials_cannot_take_the_live_view_places() {
    let dir = folder("ws-pending");
    let operator = add_user(&dir, "olga", "operator");
    let viewer = add_user(&dir, "vic", "viewer");
    let gateway = serve(&dir, &[("DDR_WEB__MAX_WS_CLIENTS", "2")]);
    // An address with no credentials opens sockets and says nothing: a few wait for their
    // token, the rest are refused at once, and none takes a live view.
    let mut silent = Vec::new();
    let mut refused = 0;
    for _ in 0..40 {
        match socket_without_token(&gateway, "127.0.0.7").await {
            Ok(socket) => silent.push(socket),
            Err(status) => {
                assert_eq!(status, 503);
                refused += 1;
            }
        }
    }
    assert_eq!(silent.len(), 4, "a few places per address");
    assert_eq!(refused, 36);
    // Another address still has its own few.
    let other = socket_without_token(&gateway, "127.0.0.8").await;
    assert!(other.is_ok(), "per address");
    // The operator (token in the header) and a viewer (token as first message) take the two
    // live-view places.
    let olga = token(&gateway, "olga", &operator).await;
    let _live = socket(&gateway, &olga).await;
    let vic = token(&gateway, "vic", &viewer).await;
    let (_viewer, first) = socket_with_first_message(&gateway, "127.0.0.2", &vic).await;
    assert!(first.contains("snapshot"), "{first}");
    // The silent ones are closed when their short wait for a token ends.
    for socket in &mut silent {
        assert_eq!(closed(socket).await, Some(4401));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upgraded_websockets_still_count_for_their_address() {
    let dir = folder("ws-count");
    let password = add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[("DDR_WEB__MAX_CONNECTIONS_PER_ADDRESS", "3")]);
    let olga = token(&gateway, "olga", &password).await;
    let mut sockets = Vec::new();
    for _ in 0..3 {
        let (socket, first) = socket_with_first_message(&gateway, "127.0.0.9", &olga).await;
        assert!(first.contains("snapshot"), "{first}");
        sockets.push(socket);
    }
    // Their connections still hold the address's three places.
    let mut fourth = connect_from(&gateway, "127.0.0.9").await;
    fourth
        .write_all(b"GET /api/health HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n")
        .await
        .ok();
    assert!(until_closed(&mut fourth).await.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_connections_from_a_few_addresses_cannot_keep_others_out() {
    let dir = folder("fair");
    add_user(&dir, "olga", "operator");
    let gateway = serve(
        &dir,
        &[
            ("DDR_WEB__MAX_CONNECTIONS", "16"),
            ("DDR_WEB__MAX_CONNECTIONS_PER_ADDRESS", "8"),
        ],
    );
    // Two addresses fill every place with connections that say nothing.
    let mut held = Vec::new();
    for from in ["127.0.0.7", "127.0.0.8"] {
        for _ in 0..8 {
            held.push(connect_from(&gateway, from).await);
        }
    }
    // Someone else is served, every time: an idle connection of an address holding the most
    // gives its place up.
    for _ in 0..4 {
        let health = reqwest::Client::builder()
            .local_address("127.0.0.2".parse::<IpAddr>().unwrap())
            .pool_max_idle_per_host(0)
            .build()
            .unwrap()
            .get(gateway.url("/api/health"))
            .send()
            .await
            .unwrap();
        assert_eq!(health.status(), 200);
    }
    // The first to go was the oldest silent one of the two (equal) largest holders.
    assert!(until_closed(&mut held[0]).await.is_empty());
}

/// The `Set-Cookie` of a login's answer, as the browser sends it back.
fn device_cookie(response: &reqwest::Response) -> String {
    let set = response.headers()["set-cookie"].to_str().unwrap();
    assert!(
        set.contains("HttpOnly") && set.contains("SameSite=Strict"),
        "{set}"
    );
    set.split(';').next().unwrap().to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_login_flood_cannot_lock_out_a_device_that_logged_in_before() {
    let dir = folder("device-cookie");
    let password = add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    let http = client_from("127.0.0.5");
    // Olga logged in from her phone before.
    let first = login(&http, &gateway, "olga", &password).await;
    assert_eq!(first.status(), 200);
    let cookie = device_cookie(&first);
    // Someone behind the same address guesses her password, and others', until the address
    // is throttled.
    for i in 0..30 {
        let name = if i % 2 == 0 { "olga" } else { "admin" };
        login(&http, &gateway, name, "guess").await;
    }
    let throttled = login(&http, &gateway, "olga", &password).await;
    assert_eq!(throttled.status(), 429, "without the device cookie");
    // From her device she still gets in.
    let from_device = http
        .post(gateway.url("/api/login"))
        .header("cookie", &cookie)
        .json(&serde_json::json!({"username": "olga", "password": password}))
        .send()
        .await
        .unwrap();
    assert_eq!(from_device.status(), 200);
    // A cookie is its user's only: for another name it is no device.
    let borrowed = http
        .post(gateway.url("/api/login"))
        .header("cookie", &cookie)
        .json(&serde_json::json!({"username": "admin", "password": "guess"}))
        .send()
        .await
        .unwrap();
    assert_eq!(borrowed.status(), 429);
    // A device that guesses is throttled on its own.
    let mut statuses = Vec::new();
    for _ in 0..6 {
        let guess = http
            .post(gateway.url("/api/login"))
            .header("cookie", &cookie)
            .json(&serde_json::json!({"username": "olga", "password": "guess"}))
            .send()
            .await
            .unwrap();
        statuses.push(guess.status().as_u16());
    }
    assert_eq!(statuses, [401, 401, 401, 401, 401, 429]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_routes_do_not_serve_an_index_html_linked_out_of_the_static_folder() {
    let dir = folder("index-link");
    add_user(&dir, "olga", "operator");
    let static_dir = dir.join("static");
    std::fs::create_dir_all(&static_dir).unwrap();
    std::fs::write(dir.join("secret.html"), "not for you").unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(dir.join("secret.html"), static_dir.join("index.html")).unwrap();
    let gateway = serve(&dir, &[]);
    let http = reqwest::Client::new();
    for path in ["/", "/dashboard", "/history/3", "/index.html"] {
        let response = http.get(gateway.url(path)).send().await.unwrap();
        let status = response.status().as_u16();
        let body = response.text().await.unwrap();
        assert!(!body.contains("not for you"), "{path} leaked");
        assert_eq!(status, 404, "{path}");
    }
}

#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_data_folder_is_readable_by_the_gateway_s_user_only() {
    use std::os::unix::fs::PermissionsExt;
    let dir = folder("private-data");
    let password = add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    // A login writes to the history's database (its -wal and -shm exist by then).
    token(&gateway, "olga", &password).await;
    let mode = |path: &Path| {
        std::fs::metadata(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .permissions()
            .mode()
            & 0o777
    };
    let data = dir.join("data").join("maps");
    assert_eq!(mode(&dir.join("data")), 0o700, "the data folder");
    assert_eq!(mode(&data), 0o700, "the maps folder");
    for file in [
        "history.sqlite3",
        "history.sqlite3-wal",
        "history.sqlite3-shm",
    ] {
        assert_eq!(mode(&data.join(file)), 0o600, "{file}");
    }
    for file in ["users.toml", "users.toml.lock"] {
        assert_eq!(mode(&dir.join("data").join(file)), 0o600, "{file}");
    }
    drop(gateway);
}

/// A raw HTTP/1.1 GET of `path` naming `host`; the answer's status.
async fn status_for_host(gateway: &Gateway, path: &str, host: &str) -> String {
    let mut socket = TcpStream::connect(gateway.addr).await.unwrap();
    socket
        .write_all(
            format!("GET {path} HTTP/1.1\r\nhost: {host}\r\nconnection: close\r\n\r\n").as_bytes(),
        )
        .await
        .unwrap();
    let answer = until_closed(&mut socket).await;
    String::from_utf8_lossy(&answer)
        .lines()
        .next()
        .unwrap_or_default()
        .to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dns_rebinding_hosts_are_refused() {
    let dir = folder("hosts");
    add_user(&dir, "olga", "operator");
    let gateway = serve(
        &dir,
        &[("DDR_WEB__ALLOWED_HOSTS", "[\"ddr.home.example\"]")],
    );
    let port = gateway.addr.port();
    for host in [
        "evil.example",
        &format!("evil.example:{port}"),
        "127.0.0.1.evil.example",
    ] {
        for path in ["/metrics", "/api/health", "/api/login", "/"] {
            let status = status_for_host(&gateway, path, host).await;
            assert!(status.starts_with("HTTP/1.1 421"), "{host}{path}: {status}");
        }
    }
    for host in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        "ddr.home.example".to_owned(),
    ] {
        let status = status_for_host(&gateway, "/metrics", &host).await;
        assert!(status.starts_with("HTTP/1.1 200"), "{host}: {status}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_path_segment_too_long_for_a_file_name_is_not_found() {
    let dir = folder("long-path");
    add_user(&dir, "olga", "operator");
    let gateway = serve(&dir, &[]);
    for path in [
        format!("/{}", "a".repeat(256)),
        format!("/{}.js", "a".repeat(300)),
        format!("/pkg/{}", "b".repeat(4000)),
    ] {
        let status = status_for_host(&gateway, &path, "127.0.0.1").await;
        assert!(
            status.starts_with("HTTP/1.1 404"),
            "{}…: {status}",
            &path[..20]
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_http2_connections_are_closed_like_http1_ones() {
    let dir = folder("h2-idle");
    add_user(&dir, "olga", "operator");
    // Idle past the header timeout (1 s), well before the read timeout (30 s).
    let gateway = serve(
        &dir,
        &[
            ("DDR_WEB__HEADER_TIMEOUT_SECS", "1"),
            ("DDR_WEB__IDLE_TIMEOUT_SECS", "30"),
            ("DDR_WEB__WS_PING_SECS", "5"),
        ],
    );
    let mut socket = TcpStream::connect(gateway.addr).await.unwrap();
    // The HTTP/2 preface and an empty SETTINGS frame; then nothing.
    socket
        .write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\x00\x00\x00\x04\x00\x00\x00\x00\x00")
        .await
        .unwrap();
    // The frames the server sends, read until a GOAWAY: it says the server closed the idle
    // connection itself, where the read timeout would cut it without a word (and 29 s later).
    const GOAWAY: u8 = 0x7;
    let mut answer = Vec::new();
    let mut frames = Vec::new();
    within("a GOAWAY for the idle connection", async {
        let mut buf = [0u8; 4096];
        while !frames.contains(&GOAWAY) {
            match socket.read(&mut buf).await {
                Ok(0) | Err(_) => panic!("closed without a GOAWAY; frames {frames:?}"),
                Ok(n) => answer.extend_from_slice(&buf[..n]),
            }
            frames.clear();
            let mut rest = &answer[..];
            while rest.len() >= 9 {
                let len =
                    usize::from(rest[0]) << 16 | usize::from(rest[1]) << 8 | usize::from(rest[2]);
                if rest.len() < 9 + len {
                    break;
                }
                frames.push(rest[3]);
                rest = &rest[9 + len..];
            }
        }
    })
    .await;
}

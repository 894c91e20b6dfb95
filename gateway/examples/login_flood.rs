//! Floods an in-process gateway with logins and idle connections, and reports what got
//! through and how the gateway held up.
//!
//! 1. `--logins` concurrent wrong logins against one user, then against random users, all from
//!    127.0.0.1, while an operator logs in from 127.0.0.2: how many reached the password check,
//!    how many were answered 429 or 503, how long the operator's login took, and the peak
//!    resident memory (of the whole process, clients included: an upper bound).
//! 2. `--idle` connections that send nothing, from 127.0.1.x (`--per-address` each), while
//!    `/api/health` is asked every 20 ms from 127.0.0.2: how many were refused at once, closed
//!    by the timeouts, or still open, and the health answers' latency (p50, max).
//! 3. The attacks of the last doors, each while the operator (who logged in from her device
//!    before: she has its cookie) logs in and opens the live view, and a viewer with a valid
//!    token reads the status and opens the live view over and over; for each, how many of
//!    those got in and how long the slowest took (the target: all of them, under 1 s):
//!    - `--sockets` WebSockets without credentials from one address, held silent;
//!    - 8 addresses × 128 silent connections (the default caps: 1,024 and 128 per address);
//!    - `--flooders` addresses flooding wrong logins for `--flood-secs`.
//!
//! `cargo run --release -p gateway --example login_flood -- --logins 500 --idle 5000`

use futures_util::{SinkExt, StreamExt};
use gateway::testing::config::Config;
use gateway::testing::serve::System;
use gateway::testing::web::users::{Role, Users};
use rand::distributions::{Alphanumeric, DistString};
use rand::rngs::OsRng;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::AsyncReadExt;
use tokio::sync::Semaphore;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// Login floods and idle connections against an in-process gateway.
#[derive(clap::Parser)]
struct Options {
    /// Concurrent wrong logins in each flood.
    #[arg(long, default_value_t = 500)]
    logins: usize,
    /// Silent connections opened at once.
    #[arg(long, default_value_t = 5000)]
    idle: usize,
    /// The gateway's cap on connections from one address.
    #[arg(long = "per-address", default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..))]
    per_address: u32,
    /// WebSockets without credentials, from one address.
    #[arg(long, default_value_t = 300)]
    sockets: usize,
    /// Addresses flooding logins.
    #[arg(long, default_value_t = 100)]
    flooders: usize,
    /// How long the login flood lasts, in seconds.
    #[arg(long = "flood-secs", default_value_t = 20)]
    flood_secs: u64,
}

fn options() -> anyhow::Result<Options> {
    Ok(<Options as clap::Parser>::parse())
}

/// VmRSS and VmHWM (peak), in MiB.
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn client_from(ip: &str) -> anyhow::Result<reqwest::Client> {
    Ok(reqwest::Client::builder()
        .local_address(ip.parse::<IpAddr>()?)
        .build()?)
}

async fn login(http: &reqwest::Client, addr: SocketAddr, name: &str, password: &str) -> u16 {
    http.post(format!("http://{addr}/api/login"))
        .json(&serde_json::json!({"username": name, "password": password}))
        .send()
        .await
        .map_or(0, |r| r.status().as_u16())
}

/// One flood of wrong logins, with the operator's login in the middle of it.
async fn flood(
    addr: SocketAddr,
    names: Vec<String>,
    password: &str,
    what: &str,
    (from, operator_from): (&str, &str),
) -> anyhow::Result<()> {
    let http = client_from(from)?;
    let operator = client_from(operator_from)?;
    let started = Instant::now();
    let attempts = names
        .iter()
        .map(|name| login(&http, addr, name, "wrong-password"));
    let legit = async {
        // Once the flood is under way.
        tokio::task::yield_now().await;
        let t = Instant::now();
        let status = login(&operator, addr, "admin", password).await;
        (status, t.elapsed())
    };
    let (answers, (legit_status, legit_time)) =
        tokio::join!(futures_util::future::join_all(attempts), legit);
    let count = |code: u16| answers.iter().filter(|s| **s == code).count();
    let (_, peak) = memory_mib();
    println!(
        "{what}: {} logins in {:.2}s: checked (401) {}, throttled (429) {}, busy (503) {}, connection refused {}, other {}; \
         operator's login {} in {:.0} ms; peak RSS {peak:.0} MiB",
        answers.len(),
        started.elapsed().as_secs_f64(),
        count(401),
        count(429),
        count(503),
        count(0),
        answers.len() - count(0) - count(401) - count(429) - count(503),
        legit_status,
        legit_time.as_secs_f64() * 1000.0,
    );
    Ok(())
}

/// Opens a connection from `ip` that sends nothing, and waits for the server to close it:
/// how long that took, or `None` if it could not connect.
///
/// Connects only while holding a place in `connecting`: a burst of thousands of connects at once
/// overflows the listen queue, and the kernel then drops the handshake's last step silently, so
/// the client believes it is connected to a server that never saw it.
async fn idle(
    addr: SocketAddr,
    ip: IpAddr,
    patience: Duration,
    connecting: Arc<Semaphore>,
) -> Option<Duration> {
    let socket = tokio::net::TcpSocket::new_v4().ok()?;
    socket.bind(SocketAddr::new(ip, 0)).ok()?;
    let place = connecting.acquire_owned().await.ok()?;
    let mut stream = socket.connect(addr).await.ok()?;
    drop(place);
    let t = Instant::now();
    let mut buf = [0u8; 64];
    match tokio::time::timeout(patience, stream.read(&mut buf)).await {
        Ok(_) => Some(t.elapsed()),
        Err(_) => Some(Duration::MAX),
    }
}

/// Who belongs: the operator's password and the cookie her device got at an earlier login,
/// and a viewer's token.
struct Insiders {
    addr: SocketAddr,
    password: String,
    cookie: String,
    viewer_token: String,
}

/// How long one thing took, or why it failed.
type Outcome = Result<Duration, String>;

/// A WebSocket from `from`, with `token` in the header or as the first message; its
/// snapshot's arrival.
async fn live_view(
    addr: SocketAddr,
    from: &str,
    token: &str,
    in_header: bool,
) -> Result<(), String> {
    let tcp = tokio::net::TcpSocket::new_v4().map_err(|e| e.to_string())?;
    tcp.bind(SocketAddr::new(from.parse().map_err(|_| "address")?, 0))
        .map_err(|e| e.to_string())?;
    let tcp = tcp.connect(addr).await.map_err(|e| e.to_string())?;
    let mut request = format!("ws://{addr}/ws")
        .into_client_request()
        .map_err(|e| e.to_string())?;
    if in_header {
        let value = format!("ddr.v1, bearer.{token}")
            .parse()
            .map_err(|_| "token")?;
        request
            .headers_mut()
            .insert("sec-websocket-protocol", value);
    }
    let (mut socket, _) =
        tokio_tungstenite::client_async(request, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
            .await
            .map_err(|e| match e {
                tokio_tungstenite::tungstenite::Error::Http(r) => format!("ws {}", r.status()),
                other => format!("ws {other}"),
            })?;
    if !in_header {
        let auth = serde_json::json!({"type": "auth", "token": token}).to_string();
        socket
            .send(Message::Text(auth.into()))
            .await
            .map_err(|e| e.to_string())?;
    }
    match socket.next().await {
        Some(Ok(Message::Text(text))) if text.contains("snapshot") => Ok(()),
        other => Err(format!("ws answered {other:?}")),
    }
}

/// The operator logs in from her device and opens the live view with her new token.
async fn operator_gets_in(who: &Insiders) -> Outcome {
    let t = Instant::now();
    let http = client_from("127.0.0.2").map_err(|e| e.to_string())?;
    let response = http
        .post(format!("http://{}/api/login", who.addr))
        .header("cookie", &who.cookie)
        .json(&serde_json::json!({"username": "admin", "password": who.password}))
        .send()
        .await
        .map_err(|e| e.to_string())?;
    if response.status() != 200 {
        return Err(format!("login {}", response.status().as_u16()));
    }
    let body: serde_json::Value = response.json().await.map_err(|e| e.to_string())?;
    let token = body["token"].as_str().unwrap_or_default().to_owned();
    live_view(who.addr, "127.0.0.2", &token, true).await?;
    Ok(t.elapsed())
}

/// The viewer reads the status and opens the live view (the token in its first message, as
/// the console sends it).
async fn viewer_gets_in(who: &Insiders) -> Outcome {
    let t = Instant::now();
    let http = client_from("127.0.0.6").map_err(|e| e.to_string())?;
    let status = http
        .get(format!("http://{}/api/status", who.addr))
        .bearer_auth(&who.viewer_token)
        .send()
        .await
        .map_err(|e| e.to_string())?
        .status();
    if status != 200 {
        return Err(format!("status {}", status.as_u16()));
    }
    live_view(who.addr, "127.0.0.6", &who.viewer_token, false).await?;
    Ok(t.elapsed())
}

/// Asks both, `tries` times, `every` apart, each given 5 s; prints the tally under `what`.
async fn insiders_during(who: &Insiders, what: &str, tries: usize, every: Duration) {
    let patience = Duration::from_secs(5);
    let timed = |outcome: Result<Outcome, tokio::time::error::Elapsed>| {
        outcome.unwrap_or_else(|_| Err("no answer within 5 s".into()))
    };
    let mut operator = Vec::new();
    let mut viewer = Vec::new();
    for _ in 0..tries {
        let next = tokio::time::sleep(every);
        let (o, v) = tokio::join!(
            tokio::time::timeout(patience, operator_gets_in(who)),
            tokio::time::timeout(patience, viewer_gets_in(who)),
        );
        operator.push(timed(o));
        viewer.push(timed(v));
        next.await;
    }
    let tally = |outcomes: &[Outcome]| {
        let ok: Vec<f64> = outcomes
            .iter()
            .filter_map(|o| o.as_ref().ok())
            .map(|d| d.as_secs_f64() * 1e3)
            .collect();
        let max = ok.iter().copied().fold(f64::NAN, f64::max);
        let failures: Vec<&str> = outcomes
            .iter()
            .filter_map(|o| o.as_ref().err())
            .map(String::as_str)
            .collect();
        format!(
            "in {}/{}, slowest {max:.0} ms{}",
            ok.len(),
            outcomes.len(),
            if failures.is_empty() {
                String::new()
            } else {
                format!(" (failed: {})", failures.join("; "))
            }
        )
    };
    println!(
        "{what}: operator (login from her device + live view) {}; viewer (status + live view) {}",
        tally(&operator),
        tally(&viewer)
    );
}

/// A WebSocket upgrade from `ip` that never sends its token; held until dropped.
async fn silent_socket(
    addr: SocketAddr,
    ip: IpAddr,
) -> Option<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
> {
    let tcp = tokio::net::TcpSocket::new_v4().ok()?;
    tcp.bind(SocketAddr::new(ip, 0)).ok()?;
    let tcp = tcp.connect(addr).await.ok()?;
    let request = format!("ws://{addr}/ws").into_client_request().ok()?;
    tokio_tungstenite::client_async(request, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
        .await
        .ok()
        .map(|(socket, _)| socket)
}

/// The attacks of the last doors, one after the other. The attackers run on a runtime of
/// their own (the same two cores, but not the gateway's task queue), as they would on other
/// machines.
async fn last_doors(o: &Options, who: &Insiders) -> anyhow::Result<()> {
    let addr = who.addr;
    let attackers = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    insiders_during(who, "no attack", 3, Duration::from_millis(200)).await;

    // WebSockets without credentials from one address, held.
    let stop = tokio_util::sync::CancellationToken::new();
    let (ready_tx, ready) = tokio::sync::oneshot::channel();
    let sockets = o.sockets;
    let holding = {
        let stop = stop.clone();
        attackers.spawn(async move {
            let attacker: IpAddr = [127, 0, 2, 1].into();
            let upgraded =
                futures_util::future::join_all((0..sockets).map(|_| silent_socket(addr, attacker)))
                    .await;
            let held: Vec<_> = upgraded.into_iter().flatten().collect();
            ready_tx.send(held.len()).ok();
            stop.cancelled().await;
            drop(held);
        })
    };
    let upgraded = ready.await.unwrap_or(0);
    println!(
        "{sockets} WebSockets without credentials from one address: {upgraded} upgraded (the rest refused)"
    );
    insiders_during(who, "  meanwhile", 5, Duration::from_millis(200)).await;
    stop.cancel();
    holding.await.ok();

    // 8 addresses × 128 connections that say nothing: every place taken.
    let stop = tokio_util::sync::CancellationToken::new();
    let (ready_tx, ready) = tokio::sync::oneshot::channel();
    let holding = {
        let stop = stop.clone();
        attackers.spawn(async move {
            let mut silent = Vec::new();
            for a in 0..8u8 {
                for _ in 0..128 {
                    let Ok(socket) = tokio::net::TcpSocket::new_v4() else {
                        continue;
                    };
                    if socket
                        .bind(SocketAddr::new([127, 0, 4, 1 + a].into(), 0))
                        .is_err()
                    {
                        continue;
                    }
                    if let Ok(stream) = socket.connect(addr).await {
                        silent.push(stream);
                    }
                }
            }
            ready_tx.send(silent.len()).ok();
            stop.cancelled().await;
            drop(silent);
        })
    };
    let connected = ready.await.unwrap_or(0);
    println!("8 x 128 silent connections: {connected} connected");
    insiders_during(who, "  meanwhile", 5, Duration::from_millis(200)).await;
    stop.cancel();
    holding.await.ok();

    // Addresses flooding wrong logins, four at a time each, for flood_secs.
    let stop = tokio_util::sync::CancellationToken::new();
    let counts = Arc::new(std::sync::Mutex::new(std::collections::BTreeMap::<
        u16,
        usize,
    >::new()));
    let mut flooders = Vec::new();
    for a in 0..o.flooders {
        let ip = format!("127.0.5.{}", 1 + a % 250);
        let Ok(http) = client_from(&ip) else { continue };
        for lane in 0..4 {
            let (http, stop, counts) = (http.clone(), stop.clone(), counts.clone());
            flooders.push(attackers.spawn(async move {
                let mut n = 0u64;
                while !stop.is_cancelled() {
                    let name = if n.is_multiple_of(2) {
                        "admin".to_owned()
                    } else {
                        format!("u{a}-{lane}-{n}")
                    };
                    let status = login(&http, addr, &name, "wrong-password").await;
                    if let Ok(mut counts) = counts.lock() {
                        *counts.entry(status).or_default() += 1;
                    }
                    n += 1;
                }
            }));
        }
    }
    let tries = (o.flood_secs / 2).max(1) as usize;
    insiders_during(
        who,
        &format!(
            "{} addresses flooding logins for {} s",
            o.flooders, o.flood_secs
        ),
        tries,
        Duration::from_secs(2),
    )
    .await;
    stop.cancel();
    futures_util::future::join_all(flooders).await;
    let counts = counts.lock().map(|c| c.clone()).unwrap_or_default();
    println!("  the flood's answers: {counts:?} (0: no connection)");
    attackers.shutdown_background();
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let o = options()?;
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(run(o))
}

async fn run(o: Options) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let mut config = Config {
        maps_dir: dir.path().to_path_buf(),
        ..Config::default()
    };
    config.mqtt.embedded_listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.mqtt.credentials_file = dir.path().join("mqtt-credentials.toml");
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.web.users_file = dir.path().join("users.toml");
    config.web.secret_file = dir.path().join("jwt-secret");
    config.web.revoked_file = dir.path().join("revoked-tokens.json");
    config.web.jwt_secret = Some(Alphanumeric.sample_string(&mut OsRng, 64));
    let password = Alphanumeric.sample_string(&mut OsRng, 20);
    let viewer_password = Alphanumeric.sample_string(&mut OsRng, 20);
    let mut users = Users::load(&config.web.users_file)?;
    users.add("admin", Role::Operator, &password)?;
    users.add("viewer", Role::Viewer, &viewer_password)?;
    users.save()?;
    let web_config = config.web.clone();
    println!(
        "limits: {} failures per user and address, {} per address, in {} s; {} checks at once \
         (0: one per CPU, {} CPUs), a login waits {} ms for one; header timeout {} s, idle \
         timeout {} s; {} connections, {} per address",
        web_config.login_max_failures,
        web_config.login_max_failures_per_address,
        web_config.login_window_secs,
        web_config.login_verifications,
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        web_config.login_wait_ms,
        web_config.header_timeout_secs,
        web_config.idle_timeout_secs,
        web_config.max_connections,
        web_config.max_connections_per_address,
    );

    let system = System::start(config).await?;
    let web = gateway::testing::web::start(system.app.clone(), &system.config).await?;
    let addr = web.local_addr;
    let (rss, _) = memory_mib();
    println!("started: RSS {rss:.0} MiB");

    // Before anything: the operator's device logs in once (and keeps its cookie), the viewer
    // gets a token.
    let first = client_from("127.0.0.2")?
        .post(format!("http://{addr}/api/login"))
        .json(&serde_json::json!({"username": "admin", "password": password}))
        .send()
        .await?;
    let cookie = first
        .headers()
        .get("set-cookie")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .unwrap_or_default()
        .to_owned();
    let viewer: serde_json::Value = client_from("127.0.0.6")?
        .post(format!("http://{addr}/api/login"))
        .json(&serde_json::json!({"username": "viewer", "password": viewer_password}))
        .send()
        .await?
        .json()
        .await?;
    let insiders = Insiders {
        addr,
        password: password.clone(),
        cookie,
        viewer_token: viewer["token"].as_str().unwrap_or_default().to_owned(),
    };

    let one = vec!["admin".to_owned(); o.logins];
    flood(addr, one, &password, "one user", ("127.0.0.1", "127.0.0.2")).await?;
    let random = (0..o.logins)
        .map(|_| Alphanumeric.sample_string(&mut OsRng, 8))
        .collect();
    // From another address than the first flood's, which has used its window.
    let from = ("127.0.0.3", "127.0.0.4");
    flood(addr, random, &password, "random users", from).await?;
    let (rss, peak) = memory_mib();
    println!("after the floods: RSS {rss:.0} MiB, peak {peak:.0} MiB");

    // Idle connections, with health asked all along over a connection opened before.
    let health_url = format!("http://{addr}/api/health");
    let done = tokio_util::sync::CancellationToken::new();
    let (warm, warmed) = std::sync::mpsc::channel();
    // On a thread and a runtime of its own: the idle clients are spawned on the gateway's
    // runtime, and a probe queued behind them would time the load generator, not the gateway.
    let prober = {
        let done = done.clone();
        std::thread::spawn(move || -> anyhow::Result<(Vec<(f64, f64)>, usize)> {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            runtime.block_on(async move {
                let health = client_from("127.0.0.2")?;
                let warmed_up = health.get(&health_url).send().await.map(|_| ());
                let _ = warm.send(warmed_up.is_ok());
                warmed_up?;
                let begun = Instant::now();
                let mut latencies = Vec::new();
                let mut failures = 0usize;
                let mut tick = tokio::time::interval(Duration::from_millis(20));
                while !done.is_cancelled() {
                    tick.tick().await;
                    let t = Instant::now();
                    match health.get(&health_url).send().await {
                        Ok(r) if r.status() == 200 => latencies.push((
                            t.elapsed().as_secs_f64() * 1e3,
                            t.duration_since(begun).as_secs_f64(),
                        )),
                        _ => failures += 1,
                    }
                }
                anyhow::Ok((latencies, failures))
            })
        })
    };
    if !warmed.recv().unwrap_or(false) {
        anyhow::bail!("the health prober could not reach the gateway");
    }
    let patience = Duration::from_secs(web_config.idle_timeout_secs * 2);
    let started = Instant::now();
    let connecting = Arc::new(Semaphore::new(128));
    let idlers: Vec<_> = (0..o.idle)
        .map(|i| {
            let n = i / o.per_address as usize;
            let ip = IpAddr::from([127, 0, 1 + (n / 250) as u8, 1 + (n % 250) as u8]);
            tokio::spawn(idle(addr, ip, patience, connecting.clone()))
        })
        .collect();
    let mut refused = 0;
    let mut closed = 0;
    let mut open = 0;
    let mut failed = 0;
    let mut closed_after = Vec::new();
    for idler in idlers {
        match idler.await? {
            None => failed += 1,
            Some(Duration::MAX) => open += 1,
            Some(t) if t < Duration::from_millis(500) => refused += 1,
            Some(t) => {
                closed += 1;
                closed_after.push(t.as_secs_f64());
            }
        }
    }
    done.cancel();
    let (answers, health_failures) = prober
        .join()
        .map_err(|_| anyhow::anyhow!("the health prober panicked"))??;
    // When the slowest came, from the start of the idle connections: the clients share the
    // gateway's two cores, so a peak while they connect or are closed is partly their own.
    let slowest = answers
        .iter()
        .copied()
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(f64::NAN, |(_, at)| at);
    let mut latencies: Vec<f64> = answers.iter().map(|(ms, _)| *ms).collect();
    latencies.sort_by(f64::total_cmp);
    closed_after.sort_by(f64::total_cmp);
    let (rss, peak) = memory_mib();
    println!(
        "{} idle connections in {:.1}s: refused at once {refused}, closed by the timeouts {closed} \
         (after {:.1}-{:.1} s), still open after {} s {open}, could not connect {failed}",
        o.idle,
        started.elapsed().as_secs_f64(),
        closed_after.first().copied().unwrap_or(f64::NAN),
        closed_after.last().copied().unwrap_or(f64::NAN),
        patience.as_secs(),
    );
    println!(
        "health during: {} answers, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (at {slowest:.1} s), {} failed; RSS {rss:.0} MiB, peak {peak:.0} MiB",
        latencies.len(),
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        latencies.last().copied().unwrap_or(f64::NAN),
        health_failures,
    );

    last_doors(&o, &insiders).await?;
    web.shutdown().await;
    system.shutdown().await;
    Ok(())
}

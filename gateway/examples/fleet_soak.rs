//! A site under load: N gateways (each a process of its own with the built-in room, in scaled
//! time), the site's broker, and `ddr fleet` (a process too) with V WebSocket viewers on its
//! live overview. Every robot is started at once through the fleet; the soak ends when every
//! run has ended, with one line:
//!
//! `robots N completed C view_p50 A ms view_p99 B ms viewers V fleet_mb F gateway_mb G lost L doubled D`
//!
//! View latency: from the moment a gateway's state changes (its cleaned-tile count, stamped by
//! the gateway's process as its application publishes it) until a viewer has a frame with it,
//! over every change and every viewer. `fleet_mb` is the fleet's resident memory at the end,
//! `gateway_mb` the median of the gateways'. The broker's CPU time and, with
//! `--kill-broker-node`, how many robots were heard from after the kill go to stderr.
//!
//! The broker is a mosquitto of the soak's own, or with `--kill-broker-node` a three-node NATS
//! cluster (MQTT with JetStream) whose first node, the one every gateway starts on, is killed
//! with SIGKILL once a third of the tiles are clean.
//!
//! With PostgreSQL installed, the fleet keeps the site's history in one of the soak's own, and
//! once every run has ended and the outboxes are empty (or after two minutes more), `lost` is
//! how many runs and events of the gateways' files are not in PostgreSQL and `doubled` how many
//! rows it holds beyond one a record (`-` without PostgreSQL). `--kill-database` crashes
//! PostgreSQL once a third of the tiles are clean and starts it again 3 s later;
//! `--kill-fleet` kills the fleet with SIGKILL then and starts a new one (its viewers end with
//! it: the view figures are theirs until then).
//!
//! `cargo run --release -p gateway --example fleet_soak -- --robots 50 --viewers 1000 --calm`
//! (`--calm`: the default room without its cat; `--scale`: 10 by default). Not part of CI.

use futures_util::StreamExt;
use gateway::testing::config::Config;
use gateway::testing::site::SiteConfig;
use shared::api::{FleetOverview, FleetRobot, ServerMessage, WS_PROTOCOL, WS_TOKEN_PREFIX};
use shared::state::{EndReason, Phase};
use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

// The test suite's cluster of nats-server processes.
#[allow(dead_code)] // what the tests use beside it
#[path = "../../tests/support/nats.rs"]
mod nats;

// The test suite's PostgreSQL of its own.
#[allow(dead_code)]
#[path = "../../tests/support/postgres.rs"]
mod postgres;

/// A site of N gateways and a fleet with V viewers.
#[derive(clap::Parser)]
struct Options {
    #[command(subcommand)]
    part: Option<Part>,
    /// How many gateways (robots).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=MAX_ROBOTS as u64))]
    robots: u64,
    /// How many WebSocket viewers on the fleet.
    #[arg(long, default_value_t = 100)]
    viewers: usize,
    /// Kill a node of a three-node NATS cluster mid-soak (default: one mosquitto).
    #[arg(long)]
    kill_broker_node: bool,
    /// How much faster than real time the rooms run.
    #[arg(long, default_value_t = 10.0)]
    scale: f64,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 900)]
    secs: u64,
    /// The default room without its cat: every bump is into something that stays put, so the
    /// runs test the site, not the cleaner's luck with a moving obstacle.
    #[arg(long)]
    calm: bool,
    /// Crash the fleet's PostgreSQL mid-soak and start it again.
    #[arg(long)]
    kill_database: bool,
    /// Kill the fleet with SIGKILL mid-soak and start a new one.
    #[arg(long)]
    kill_fleet: bool,
}

/// The processes the soak starts of itself.
#[derive(clap::Subcommand)]
enum Part {
    /// One gateway: prints `change <cleaned> <wall ms>` as its state changes.
    Gateway {
        #[arg(long)]
        robot: String,
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        broker: String,
        #[arg(long)]
        failover: Vec<String>,
        #[arg(long)]
        scale: f64,
        #[arg(long)]
        calm: bool,
    },
    /// The fleet: prints `fleet <address>` once it serves.
    Fleet {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        broker: String,
        #[arg(long)]
        failover: Vec<String>,
        #[arg(long)]
        viewers: usize,
        /// The site's history database.
        #[arg(long)]
        database: Option<String>,
    },
}

const SITE: &str = "soak";

/// The most gateways a soak starts (`--robots`).
const MAX_ROBOTS: usize = 1_000;

fn wall_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

fn rss_mb(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// CPU seconds a process has used (user and system).
fn cpu_secs(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    (ticks(11) + ticks(12)) / 100.0
}

fn site(dir: &Path, robot: &str) -> SiteConfig {
    SiteConfig {
        name: SITE.into(),
        robot: Some(robot.into()),
        key_file: dir.join("site-key"),
        command_window_ms: 5_000,
    }
}

fn base_config(dir: &Path, broker: &str, failover: &[String]) -> Config {
    let mut config = Config {
        maps_dir: dir.to_path_buf(),
        ..Config::default()
    };
    config.mqtt.broker = Some(broker.to_owned());
    config.mqtt.failover = failover.to_vec();
    config.mqtt.credentials_file = dir.join("mqtt-credentials.toml");
    config
}

/// A gateway process: its system, and a line for every change of its cleaned-tile count.
async fn gateway_part(
    robot: String,
    dir: PathBuf,
    broker: String,
    failover: Vec<String>,
    scale: f64,
    calm: bool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&dir)?;
    let mut config = base_config(&dir, &broker, &failover);
    config.time_scale = scale;
    if calm {
        let mut room: serde_json::Value =
            serde_json::from_str(include_str!("../../maps/rooms/default.json"))?;
        room["movingObstacles"] = serde_json::json!([]);
        let path = dir.join("room.json");
        std::fs::write(&path, serde_json::to_string(&room)?)?;
        config.room.config = Some(path);
    }
    config.site = Some(site(dir.parent().unwrap_or(&dir), &robot));
    let system = gateway::testing::serve::System::start(config).await?;
    let mut watch = system.app.watch();
    let mut last = None;
    let stdout = std::io::stdout();
    let end = tokio::signal::ctrl_c();
    tokio::pin!(end);
    loop {
        tokio::select! {
            _ = &mut end => break,
            changed = watch.changed() => if changed.is_err() { break },
        }
        let (cleaned, _) = watch.borrow_and_update().state.progress();
        if last != Some(cleaned) {
            last = Some(cleaned);
            writeln!(stdout.lock(), "change {cleaned} {}", wall_ms())?;
        }
    }
    system.shutdown().await;
    Ok(())
}

/// The fleet process.
async fn fleet_part(
    dir: PathBuf,
    broker: String,
    failover: Vec<String>,
    viewers: usize,
    database: Option<String>,
) -> anyhow::Result<()> {
    use rand::distributions::{Alphanumeric, DistString};
    let mut config = base_config(&dir, &broker, &failover);
    config.fleet = database.map(|database| gateway::testing::fleet::FleetConfig { database });
    config.site = Some(site(dir.parent().unwrap_or(&dir), "fleet"));
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    config.web.users_file = dir.join("users.toml");
    config.web.secret_file = dir.join("jwt-secret");
    config.web.revoked_file = dir.join("revoked-tokens.json");
    config.web.jwt_secret = Some(Alphanumeric.sample_string(&mut rand::rngs::OsRng, 64));
    // Every viewer comes from loopback, and every START at once: make room for them all.
    config.web.max_ws_clients = viewers + 16;
    config.web.max_connections = viewers + MAX_ROBOTS + 64;
    config.web.max_connections_per_address = viewers + MAX_ROBOTS + 64;
    let fleet = gateway::testing::fleet::Fleet::start(config).await?;
    println!("fleet {}", fleet.web.local_addr);
    tokio::signal::ctrl_c().await.ok();
    fleet.shutdown().await;
    Ok(())
}

/// A child process of the soak, stopped (SIGINT, as Ctrl-C) when dropped.
struct Process {
    child: Child,
}

impl Process {
    fn spawn(args: &[String]) -> anyhow::Result<(Process, std::process::ChildStdout)> {
        let mut child = Command::new(std::env::current_exe()?)
            .args(args)
            .env("RUST_LOG", "error")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| anyhow::anyhow!("no stdout"))?;
        Ok((Process { child }, stdout))
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, as a crash.
    fn kill(mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        // Ended already (killed): nothing to stop.
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        // SIGINT: the part shuts down as it would at Ctrl-C; killed if it has not within 10 s.
        let pid = self.child.id().to_string();
        Command::new("kill").args(["-INT", &pid]).status().ok();
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(10) {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// When each robot's cleaned-tile count reached each value, as its gateway stamped it.
type Changes = Arc<Mutex<HashMap<(String, usize), u64>>>;

/// What one viewer saw: the arrival (wall ms) of each frame, by sequence number.
type Arrivals = Vec<(u64, u64)>;

/// One viewer: reads only each frame's head, as cheaply as a socket can be read.
async fn viewer(
    addr: SocketAddr,
    token: String,
    end: tokio_util::sync::CancellationToken,
) -> anyhow::Result<Arrivals> {
    let mut request = format!("ws://{addr}/ws").into_client_request()?;
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("{WS_PROTOCOL}, {WS_TOKEN_PREFIX}{token}").parse()?,
    );
    let mut config = tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default();
    config.read_buffer_size = 16 * 1024;
    config.write_buffer_size = 1024;
    let (mut socket, _) =
        tokio_tungstenite::connect_async_with_config(request, Some(config), false).await?;
    let mut arrivals = Vec::new();
    loop {
        let message = tokio::select! {
            _ = end.cancelled() => break,
            message = socket.next() => message,
        };
        let Some(Ok(message)) = message else { break };
        if let Message::Text(text) = message {
            if let Some(seq) = robots_seq(&text) {
                arrivals.push((seq, wall_ms()));
            }
        }
    }
    Ok(arrivals)
}

/// The `seq` of a `robots` frame, read from its head: `{"type":"robots","seq":N,...`.
fn robots_seq(text: &str) -> Option<u64> {
    let rest = text.strip_prefix(r#"{"type":"robots","seq":"#)?;
    let digits: &str = &rest[..rest.find(|c: char| !c.is_ascii_digit())?];
    digits.parse().ok()
}

/// How many `robots` frames the probe had, and their bytes.
#[derive(Default)]
struct FrameSizes {
    frames: usize,
    bytes: usize,
    /// What the same frames would have been with whole cards.
    whole_bytes: usize,
}

/// The probe: decodes every frame, and says which gateway changes (robot, cleaned) each
/// frame delivered first.
async fn probe(
    addr: SocketAddr,
    token: String,
    end: tokio_util::sync::CancellationToken,
) -> anyhow::Result<(HashMap<u64, Vec<(String, usize)>>, FrameSizes)> {
    let mut request = format!("ws://{addr}/ws").into_client_request()?;
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("{WS_PROTOCOL}, {WS_TOKEN_PREFIX}{token}").parse()?,
    );
    let (mut socket, _) = tokio_tungstenite::connect_async(request).await?;
    let mut delivered: HashMap<u64, Vec<(String, usize)>> = HashMap::new();
    let mut sizes = FrameSizes::default();
    let mut cards: HashMap<String, FleetRobot> = HashMap::new();
    // Each robot's cleaned count as the probe last had it.
    let mut last: HashMap<String, usize> = HashMap::new();
    loop {
        let message = tokio::select! {
            _ = end.cancelled() => break,
            message = socket.next() => message,
        };
        let Some(Ok(message)) = message else { break };
        let Message::Text(text) = message else {
            continue;
        };
        match serde_json::from_str::<ServerMessage>(&text) {
            Ok(ServerMessage::Robots { seq, changes }) => {
                sizes.frames += 1;
                sizes.bytes += text.len();
                let mut whole = Vec::new();
                for change in changes {
                    if let Ok(card) = change.apply(cards.get(&change.robot)) {
                        whole.push(card.clone());
                        cards.insert(change.robot.clone(), card);
                    }
                    let Some(cleaned) = change.cleaned else {
                        continue;
                    };
                    let before = last.get(&change.robot).copied().unwrap_or(0);
                    for count in before + 1..=cleaned {
                        delivered
                            .entry(seq)
                            .or_default()
                            .push((change.robot.clone(), count));
                    }
                    last.insert(change.robot, cleaned.max(before));
                }
                // The same frame with the whole cards that changed, for comparison.
                sizes.whole_bytes += serde_json::to_string(&whole).map_or(0, |t| t.len()) + 30;
            }
            // The overview first (or after falling behind): what it shows counts from here.
            Ok(ServerMessage::Fleet { robots, .. }) => {
                for card in robots {
                    let before = last.get(&card.robot).copied().unwrap_or(0);
                    last.insert(card.robot.clone(), card.cleaned.max(before));
                    cards.insert(card.robot.clone(), card);
                }
            }
            _ => {}
        }
    }
    Ok((delivered, sizes))
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The broker: a mosquitto, or a NATS cluster.
enum Broker {
    Mosquitto(Child),
    Nats(nats::NatsCluster),
}

impl Broker {
    fn pids(&self) -> Vec<u32> {
        match self {
            Broker::Mosquitto(child) => vec![child.id()],
            Broker::Nats(cluster) => cluster.pids(),
        }
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        if let Broker::Mosquitto(child) = self {
            child.kill().ok();
            child.wait().ok();
        }
    }
}

fn start_mosquitto(dir: &Path) -> anyhow::Result<(Broker, String, Vec<String>)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let config = dir.join("mosquitto.conf");
    std::fs::write(
        &config,
        format!("listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nmax_queued_messages 10000\n"),
    )?;
    let binary = ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
        .into_iter()
        .find(|p| Path::new(p).is_file())
        .ok_or_else(|| anyhow::anyhow!("mosquitto is not installed"))?;
    let child = Command::new(binary)
        .arg("-c")
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    // Ready when it takes a connection.
    let started = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(20),
            "mosquitto did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let broker = format!("mqtt://127.0.0.1:{port}");
    Ok((Broker::Mosquitto(child), broker, Vec::new()))
}

async fn soak(o: Options) -> anyhow::Result<()> {
    let robots = o.robots as usize;
    let dir = tempfile::tempdir()?;
    let root = dir.path().to_path_buf();
    let (mut broker, first, failover) = if o.kill_broker_node {
        let binary = ["/usr/sbin/nats-server", "/usr/bin/nats-server"]
            .into_iter()
            .find(|p| Path::new(p).is_file())
            .ok_or_else(|| anyhow::anyhow!("nats-server is not installed"))?;
        let cluster = nats::NatsCluster::start(Path::new(binary), &root.join("nats")).await;
        let (first, failover) = cluster.starting_at(0);
        (Broker::Nats(cluster), first, failover)
    } else {
        start_mosquitto(&root)?
    };
    let broker_cpu_before: f64 = broker.pids().iter().map(|&p| cpu_secs(p)).sum();

    // The fleet, on the second node when there are several: the first one dies.
    let fleet_dir = root.join("fleet");
    std::fs::create_dir_all(&fleet_dir)?;
    let operator = gateway::testing::web::users::random_password();
    {
        use gateway::testing::web::users::{Role, Users};
        let mut users = Users::load(&fleet_dir.join("users.toml"))?;
        users.add("soak", Role::Operator, &operator)?;
        users.save()?;
    }
    let (fleet_first, fleet_failover) = match &broker {
        Broker::Nats(cluster) => cluster.starting_at(1),
        Broker::Mosquitto(_) => (first.clone(), Vec::new()),
    };
    // The site's history, in a PostgreSQL of the soak's own when there is one.
    let mut database = match postgres::postgres_binaries() {
        Some(bin) => Some(postgres::Postgres::start(&bin).await),
        None => {
            anyhow::ensure!(
                !o.kill_database,
                "--kill-database needs PostgreSQL installed"
            );
            eprintln!("PostgreSQL is not installed: no site history, lost and doubled unknown");
            None
        }
    };
    let mut args = vec![
        "fleet".to_owned(),
        "--dir".into(),
        fleet_dir.display().to_string(),
        "--broker".into(),
        fleet_first,
        "--viewers".into(),
        o.viewers.to_string(),
    ];
    for node in &fleet_failover {
        args.extend(["--failover".into(), node.clone()]);
    }
    if let Some(database) = &database {
        args.extend(["--database".into(), database.url()]);
    }
    let (mut fleet, addr) = start_fleet(&args)?;

    // The gateways, each telling its changes.
    let changes: Changes = Arc::default();
    let mut gateways = Vec::new();
    for i in 0..robots {
        let robot = format!("r{i:03}");
        let mut args = vec![
            "gateway".to_owned(),
            "--robot".into(),
            robot.clone(),
            "--dir".into(),
            root.join(&robot).display().to_string(),
            "--broker".into(),
            first.clone(),
            "--scale".into(),
            o.scale.to_string(),
        ];
        if o.calm {
            args.push("--calm".into());
        }
        for node in &failover {
            args.extend(["--failover".into(), node.clone()]);
        }
        let (part, out) = Process::spawn(&args)?;
        let changes = changes.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                let mut words = line.split_whitespace();
                if let (Some("change"), Some(cleaned), Some(at)) =
                    (words.next(), words.next(), words.next())
                {
                    if let (Ok(cleaned), Ok(at)) = (cleaned.parse(), at.parse()) {
                        if let Ok(mut c) = changes.lock() {
                            c.entry((robot.clone(), cleaned)).or_insert(at);
                        }
                    }
                }
            }
        });
        gateways.push(part);
    }

    let http = reqwest::Client::new();
    let mut base = format!("http://{addr}");
    let mut token = login(&http, &base, &operator).await?;
    let deadline = Instant::now() + Duration::from_secs(o.secs);
    loop {
        let seen = overview(&http, &base, &token).await?;
        let online = seen.robots.iter().filter(|r| r.online).count();
        if online == robots {
            break;
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "only {online} robots came online"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    eprintln!("{robots} robots online");

    // The viewers, and the probe that knows what each frame delivered.
    let end = tokio_util::sync::CancellationToken::new();
    let probe_task = tokio::spawn(probe(addr, token.clone(), end.clone()));
    let mut viewers = Vec::new();
    for _ in 0..o.viewers {
        viewers.push(tokio::spawn(viewer(addr, token.clone(), end.clone())));
        // A thousand handshakes at once would be a test of the accept queue, not of views.
        tokio::task::yield_now().await;
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    eprintln!("{} viewers connected", o.viewers);

    // Every robot at once.
    let started = Instant::now();
    let mut starts = Vec::new();
    for i in 0..robots {
        let (http, base, token) = (http.clone(), base.clone(), token.clone());
        starts.push(tokio::spawn(async move {
            let robot = format!("r{i:03}");
            loop {
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "START {robot}: no answer in time"
                );
                let sent = http
                    .post(format!("{base}/api/fleet/robots/{robot}/start"))
                    .bearer_auth(&token)
                    .send()
                    .await;
                // With thousands of viewers on two cores a request can time out: again.
                let response = match sent {
                    Ok(response) => response,
                    // A kept-alive connection the fleet closed meanwhile, too.
                    Err(e) if e.is_timeout() || e.is_connect() || e.is_request() || e.is_body() => {
                        eprintln!("START {robot}: {e}; again");
                        tokio::time::sleep(Duration::from_millis(300)).await;
                        continue;
                    }
                    Err(e) => return Err(e.into()),
                };
                match response.status().as_u16() {
                    // 409: running already (a START sent again after its answer was lost).
                    202 | 409 => return anyhow::Ok(()),
                    // Not ready yet (its sensors' first readings), or busy: again soon.
                    422 | 503 => tokio::time::sleep(Duration::from_millis(300)).await,
                    other => anyhow::bail!("START {robot}: {other}"),
                }
            }
        }));
    }
    for start in starts {
        start.await??;
    }
    eprintln!("all started in {} ms", started.elapsed().as_millis());

    let mut killed_at = None;
    let mut restarted = false;
    // After the kill, when each robot was first heard from again (fleet wall ms).
    let mut heard_again: HashMap<String, u64> = HashMap::new();
    let outcome = loop {
        // Every tenth of a second while robots are still to be heard from after the kill.
        let every = if killed_at.is_some() && heard_again.len() < robots {
            100
        } else {
            500
        };
        tokio::time::sleep(Duration::from_millis(every)).await;
        let seen = match overview(&http, &base, &token).await {
            Ok(seen) => seen,
            // A fleet just started again may not serve yet.
            Err(e) if restarted => {
                eprintln!("the fleet: {e}");
                continue;
            }
            Err(e) => return Err(e),
        };
        if let Some(at) = killed_at {
            for r in seen.robots.iter().filter(|r| r.seen_ms > at) {
                heard_again.entry(r.robot.clone()).or_insert(r.seen_ms);
            }
        }
        let ended: Vec<&FleetRobot> = seen
            .robots
            .iter()
            .filter(|r| r.phase == Some(Phase::Ended))
            .collect();
        if ended.len() == robots {
            break seen;
        }
        let (cleaned, tiles): (usize, usize) = seen
            .robots
            .iter()
            .fold((0, 0), |(c, t), r| (c + r.cleaned, t + r.tiles));
        if let Broker::Nats(cluster) = &mut broker {
            if killed_at.is_none() && cleaned * 3 >= tiles {
                cluster.kill(0);
                killed_at = Some(wall_ms());
                eprintln!("killed the first broker node at {cleaned} of {tiles} tiles");
            }
        }
        if !restarted && cleaned * 3 >= tiles {
            if let Some(db) = database.as_mut().filter(|_| o.kill_database) {
                restarted = true;
                db.crash();
                eprintln!("crashed PostgreSQL at {cleaned} of {tiles} tiles");
                // A pause long enough for batches to go unacknowledged meanwhile.
                tokio::time::sleep(Duration::from_secs(3)).await;
                db.go_on().await;
                eprintln!("PostgreSQL is back");
            }
            if o.kill_fleet {
                restarted = true;
                fleet.kill();
                eprintln!("killed the fleet at {cleaned} of {tiles} tiles");
                let (again, addr) = start_fleet(&args)?;
                fleet = again;
                base = format!("http://{addr}");
                token = login(&http, &base, &operator).await?;
            }
        }
        if Instant::now() > deadline {
            eprintln!("gave up: {} of {robots} runs ended", ended.len());
            break seen;
        }
    };
    if let Some(at) = killed_at {
        // Heard from after the kill: a state of the robot's, newer than the node's death, has
        // reached the fleet, so its gateway and the fleet are both connected again.
        let mut again: Vec<u64> = heard_again
            .values()
            .map(|&t| t.saturating_sub(at))
            .collect();
        again.sort_unstable();
        let within = again.iter().filter(|&&ms| ms <= 5_000).count();
        eprintln!(
            "after the kill, {} of {robots} robots were heard from again, {within} within 5 s; p50 {} ms, max {} ms",
            again.len(),
            percentile(&again, 0.5),
            again.last().copied().unwrap_or(0),
        );
    }
    let fleet_mb = rss_mb(fleet.pid());
    let mut gateway_mb: Vec<f64> = gateways.iter().map(|g| rss_mb(g.pid())).collect();
    gateway_mb.sort_by(f64::total_cmp);
    let broker_cpu: f64 =
        broker.pids().iter().map(|&p| cpu_secs(p)).sum::<f64>() - broker_cpu_before;
    let soak_secs = started.elapsed().as_secs_f64();
    end.cancel();

    let (delivered, sizes) = probe_task.await??;
    if sizes.frames > 0 {
        eprintln!(
            "frames: {} a viewer, {} bytes each on average ({} as whole cards), {:.1} MB/s to all viewers",
            sizes.frames,
            sizes.bytes / sizes.frames,
            sizes.whole_bytes / sizes.frames,
            (sizes.bytes * o.viewers) as f64 / soak_secs / 1e6,
        );
    }
    let changes = changes
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .clone();
    let mut latencies = Vec::new();
    let mut late = 0usize;
    for task in viewers {
        let arrivals = match task.await? {
            Ok(arrivals) => arrivals,
            Err(e) => {
                eprintln!("a viewer failed: {e}");
                continue;
            }
        };
        for (seq, at) in arrivals {
            for change in delivered.get(&seq).into_iter().flatten() {
                match changes.get(change) {
                    Some(&changed) => latencies.push(at.saturating_sub(changed)),
                    None => late += 1,
                }
            }
        }
    }
    latencies.sort_unstable();
    let completed = outcome
        .robots
        .iter()
        .filter(|r| r.reason == Some(EndReason::Completed))
        .count();
    let mut reasons: HashMap<String, usize> = HashMap::new();
    for r in &outcome.robots {
        *reasons
            .entry(r.reason.as_ref().map_or("none".into(), |w| w.to_string()))
            .or_default() += 1;
    }
    eprintln!("ends: {reasons:?}");
    eprintln!(
        "broker: {broker_cpu:.1} CPU s over {soak_secs:.0} s ({:.0}% of a core); {} view samples, {late} without a stamp",
        100.0 * broker_cpu / soak_secs,
        latencies.len()
    );
    // Every record of the gateways' files in PostgreSQL, once.
    let (lost, doubled) = match &database {
        Some(db) => {
            let (lost, doubled) = history_drained(db, &root, robots).await?;
            (lost.to_string(), doubled.to_string())
        }
        None => ("-".into(), "-".into()),
    };
    println!(
        "robots {} completed {} view_p50 {} ms view_p99 {} ms viewers {} fleet_mb {:.0} gateway_mb {:.0} lost {lost} doubled {doubled}",
        o.robots,
        completed,
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        o.viewers,
        fleet_mb,
        gateway_mb.get(gateway_mb.len() / 2).copied().unwrap_or(f64::NAN),
    );
    drop(gateways);
    drop(fleet);
    drop(broker);
    drop(database);
    Ok(())
}

/// Starts the fleet process with `args` and waits for its address.
fn start_fleet(args: &[String]) -> anyhow::Result<(Process, SocketAddr)> {
    let (fleet, fleet_out) = Process::spawn(args)?;
    let mut lines = BufReader::new(fleet_out).lines();
    let addr: SocketAddr = loop {
        let line = lines
            .next()
            .ok_or_else(|| anyhow::anyhow!("the fleet ended"))??;
        if let Some(addr) = line.strip_prefix("fleet ") {
            break addr.parse()?;
        }
    };
    eprintln!("fleet on {addr}");
    Ok((fleet, addr))
}

/// The operator's token on the fleet at `base`.
async fn login(http: &reqwest::Client, base: &str, password: &str) -> anyhow::Result<String> {
    let login: shared::api::LoginResponse = http
        .post(format!("{base}/api/login"))
        .json(&serde_json::json!({"username": "soak", "password": password}))
        .send()
        .await?
        .error_for_status()?
        .json()
        .await?;
    Ok(login.token)
}

async fn overview(
    http: &reqwest::Client,
    base: &str,
    token: &str,
) -> anyhow::Result<FleetOverview> {
    let response = http
        .get(format!("{base}/api/fleet/robots"))
        .bearer_auth(token)
        .send()
        .await?;
    anyhow::Ok(response.json::<FleetOverview>().await?)
}

/// How long the outboxes may take to drain once the runs have ended (a gateway waits up to a
/// minute between sendings of a batch that went unacknowledged).
const DRAIN_WITHIN: Duration = Duration::from_secs(120);

/// Waits until every gateway's outbox is empty (at most [`DRAIN_WITHIN`]), then counts the
/// records of the gateways' files missing from PostgreSQL (lost) and the rows it holds beyond
/// one a record (doubled).
async fn history_drained(
    db: &postgres::Postgres,
    root: &Path,
    robots: usize,
) -> anyhow::Result<(usize, usize)> {
    let files: Vec<(String, PathBuf)> = (0..robots)
        .map(|i| {
            let robot = format!("r{i:03}");
            let file = root.join(&robot).join(gateway::testing::history::FILE_NAME);
            (robot, file)
        })
        .collect();
    let read_only = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY;
    let deadline = Instant::now() + DRAIN_WITHIN;
    loop {
        let mut waiting = 0i64;
        for (_, file) in &files {
            let conn = rusqlite::Connection::open_with_flags(file, read_only)?;
            waiting += conn.query_row("SELECT COUNT(*) FROM outbox", [], |r| r.get::<_, i64>(0))?;
        }
        if waiting == 0 {
            break;
        }
        if Instant::now() > deadline {
            eprintln!("{waiting} records still in the outboxes after {DRAIN_WITHIN:?}");
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let client = db.client().await;
    let (mut lost, mut doubled) = (0, 0);
    for (robot, file) in &files {
        let conn = rusqlite::Connection::open_with_flags(file, read_only)?;
        for (table, held) in [
            ("runs", "SELECT id FROM runs WHERE ended_ms IS NOT NULL"),
            ("events", "SELECT id FROM events"),
        ] {
            let mut statement = conn.prepare(held)?;
            let held: std::collections::BTreeSet<i64> = statement
                .query_map([], |row| row.get(0))?
                .collect::<Result<_, _>>()?;
            let rows = client
                .query(
                    &format!("SELECT gateway_id FROM {table} WHERE robot = $1"),
                    &[robot],
                )
                .await?;
            let kept: Vec<i64> = rows.iter().map(|row| row.get(0)).collect();
            let once: std::collections::BTreeSet<i64> = kept.iter().copied().collect();
            lost += held.difference(&once).count();
            doubled += kept.len() - once.intersection(&held).count();
        }
    }
    Ok((lost, doubled))
}

fn main() -> anyhow::Result<()> {
    let o = <Options as clap::Parser>::parse();
    let runtime = tokio::runtime::Runtime::new()?;
    match o.part {
        Some(Part::Gateway {
            robot,
            dir,
            broker,
            failover,
            scale,
            calm,
        }) => runtime.block_on(gateway_part(robot, dir, broker, failover, scale, calm)),
        Some(Part::Fleet {
            dir,
            broker,
            failover,
            viewers,
            database,
        }) => runtime.block_on(fleet_part(dir, broker, failover, viewers, database)),
        None => runtime.block_on(soak(o)),
    }
}

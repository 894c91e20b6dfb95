//! Fault soak: runs of the real gateway against the built-in room, each with one fault injected
//! at a random moment, to count how often it fails safe and recovers.
//!
//! `cargo run --release -p gateway --example fault_soak -- [--runs 20] [--seed S] [--scale 8]`
//!
//! The gateway (`gateway::testing::serve::System`, no web server) drives the built-in room through a
//! recording TCP relay, on an MQTT broker of this program's own, with a Hue bridge of its own
//! (an axum fake that records every request and can go down and come back on its port). Runs
//! take the fault kinds in turn; before each, the robot is put back on the start-point (a fresh
//! room on the same port); each START comes once the conditions hold, then after a random
//! 0.5–3 s one fault:
//!
//! - **link cut**: the relay drops the robot's connection (the link reconnects by itself);
//! - **broker restart**: the broker stops for 1–5 s and starts again on the same port;
//! - **bridge down and back**: the bridge goes away, the run is stopped while it is away, and
//!   it comes back 0.5–3 s later;
//! - **shutdown and restart**: the orderly shutdown a SIGTERM runs (`System::shutdown`), then a
//!   fresh gateway on the same folders.
//!
//! Per kind it counts: injected; run ended (by the fault, or by STOP 10 s after a fault the run
//! rode out); robot alarmed (an alarm went over the relay after the fault; a cut link has no
//! connection to send it on, so it is not counted there); lamp off (the bridge's last request
//! is "off" within 2 s of the bridge being back, or of the run's end); recovered (the next
//! START is accepted once the conditions hold again); and maps torn or lost (a saved map that
//! no longer parses, or that was there and is gone; must be 0). Not part of CI.

use gateway::testing::config::Config;
use gateway::testing::lamp::HueConfig;
use gateway::testing::mqtt::{start_embedded_broker, EmbeddedBroker};
use gateway::testing::room::{self, RoomConfig};
use gateway::testing::serve::System;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shared::state::{Phase, State};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fault {
    LinkCut,
    BrokerRestart,
    BridgeDownAndBack,
    ShutdownAndRestart,
}

const FAULTS: [Fault; 4] = [
    Fault::LinkCut,
    Fault::BrokerRestart,
    Fault::BridgeDownAndBack,
    Fault::ShutdownAndRestart,
];

impl Fault {
    fn name(self) -> &'static str {
        match self {
            Fault::LinkCut => "link cut",
            Fault::BrokerRestart => "broker restart",
            Fault::BridgeDownAndBack => "bridge down and back",
            Fault::ShutdownAndRestart => "shutdown and restart",
        }
    }
}

#[derive(Default, Clone, Copy)]
struct Tally {
    injected: u32,
    ended: u32,
    alarmed: u32,
    alarm_possible: u32,
    lamp_off: u32,
    recovered: u32,
    maps_bad: u32,
}

/// The longest any wait may take before the soak gives up on it (real time).
const PATIENCE: Duration = Duration::from_secs(30);

/// Runs of the gateway with a fault injected at a random moment in each.
#[derive(clap::Parser)]
struct Options {
    /// How many runs (after a first one without a fault).
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// The seed the faults' moments are drawn from.
    #[arg(long, default_value_t = 12)]
    seed: u64,
    /// How much faster than real time the room runs.
    #[arg(long, default_value_t = 8.0)]
    scale: f64,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("error,rumqttd=off")),
        )
        .with_writer(std::io::stderr)
        .init();
    let Options { runs, seed, scale } = clap::Parser::parse();
    let mut rng = StdRng::seed_from_u64(seed);
    let dir = std::env::temp_dir().join(format!("ddr-fault-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;

    let mut room = room::spawn(
        RoomConfig::default_room()?,
        SocketAddr::from(([127, 0, 0, 1], 0)),
        scale,
    )
    .await?;
    let room_addr = room.local_addr();
    let relay = Relay::start(room_addr).await?;
    let first_broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None).await?;
    let broker_addr = first_broker.local_addr();
    let mut broker: Option<EmbeddedBroker> = Some(first_broker);
    let mut bridge = Bridge::start().await?;

    let mut config = Config {
        time_scale: scale,
        maps_dir: dir.join("maps"),
        ..Config::default()
    };
    config.robot.address = Some(relay.addr.to_string());
    config.robot.reconnect_max_ms = 1000;
    config.mqtt.broker = Some(format!("mqtt://{broker_addr}"));
    // The soak is about faults, not the working hours.
    config.cleaning.window_start = shared::TimeOfDay::MIDNIGHT;
    config.cleaning.window_end = shared::TimeOfDay::hm(23, 59);
    config.lamp.hue = Some(HueConfig {
        bridge: bridge.url(),
        user: "soak".into(),
        lights: vec!["1".into()],
        timeout_ms: 300,
        ..HueConfig::default()
    });
    let map_path = config.maps_dir.join(format!(
        "map-{}x{}.map",
        config.cleaning.width, config.cleaning.height
    ));

    let mut system = Some(System::start(config.clone()).await?);
    let mut tallies = [Tally::default(); 4];
    // The fault whose recovery the next START shows.
    let mut pending_recovery: Option<Fault> = None;
    let mut map_seen = false;
    let started = Instant::now();

    for run in 0..=runs {
        if run > 0 {
            // The robot is carried back to the start-point: a fresh room on the same port
            // (the link reconnects by itself).
            room.shutdown().await;
            room = room::spawn(RoomConfig::default_room()?, room_addr, scale).await?;
        }
        let Some(sys) = system.as_ref() else { break };
        let ready = wait_for(sys, |s| s.conditions.refusals(&s.settings).is_empty()).await;
        let accepted = ready.is_some() && sys.app.start("soak").await.is_ok();
        if let Some(fault) = pending_recovery.take() {
            if accepted {
                tallies[index(fault)].recovered += 1;
            }
        }
        if run == runs {
            if accepted {
                sys.app.stop("soak").await.ok();
            }
            break;
        }
        if !accepted {
            let state = sys.app.state().state.clone();
            let why = state.conditions.refusals(&state.settings);
            println!(
                "run {run}: START not accepted ({}); skipped",
                shared::state::Refusals(&why)
            );
            continue;
        }
        let fault = FAULTS[run % FAULTS.len()];
        let tally = &mut tallies[index(fault)];
        tally.injected += 1;
        tokio::time::sleep(Duration::from_millis(rng.gen_range(500..3000))).await;
        let alarms_before = relay.alarms();
        let mut bridge_back_at = None;
        let end = match fault {
            Fault::LinkCut => {
                relay.cut();
                wait_ended(sys).await
            }
            Fault::BrokerRestart => {
                if let Some(b) = broker.take() {
                    tokio::task::spawn_blocking(move || b.stop()).await?;
                }
                tokio::time::sleep(Duration::from_millis(rng.gen_range(1000..5000))).await;
                broker = Some(start_embedded_broker(broker_addr, None).await?);
                // A short outage is ridden out: STOP it then, as an operator would.
                match wait_ended_within(sys, Duration::from_secs(10)).await {
                    Some(end) => Some(end),
                    None => {
                        sys.app.stop("soak").await.ok();
                        wait_ended(sys).await
                    }
                }
            }
            Fault::BridgeDownAndBack => {
                bridge.go_down().await;
                tokio::time::sleep(Duration::from_millis(200)).await;
                sys.app.stop("soak").await.ok();
                let end = wait_ended(sys).await;
                tokio::time::sleep(Duration::from_millis(rng.gen_range(500..3000))).await;
                bridge.come_back().await?;
                bridge_back_at = Some(Instant::now());
                end
            }
            Fault::ShutdownAndRestart => {
                let sys = system.take().expect("running");
                let app = sys.app.clone();
                sys.shutdown().await;
                let end = app.state().state.clone();
                system = Some(System::start(config.clone()).await?);
                (end.run.phase == Phase::Ended).then_some(end)
            }
        };
        let ended_at = Instant::now();
        if end.is_some() {
            tally.ended += 1;
        }
        if fault != Fault::LinkCut {
            tally.alarm_possible += 1;
            if relay.alarms() > alarms_before {
                tally.alarmed += 1;
            }
        }
        let since = bridge_back_at.unwrap_or(ended_at);
        if bridge.ends_off_within(since, Duration::from_secs(2)).await {
            tally.lamp_off += 1;
        }
        // A saved map is only ever replaced whole.
        match std::fs::read_to_string(&map_path) {
            Ok(text) => {
                map_seen = true;
                if shared::mapfile::parse(&text).is_err() {
                    tally.maps_bad += 1;
                }
            }
            Err(_) if map_seen => tally.maps_bad += 1,
            Err(_) => {}
        }
        let reason = end
            .and_then(|s| s.run.reason)
            .map(|r| r.to_string())
            .unwrap_or_else(|| "did not end".into());
        println!("run {run}: {} → {reason}", fault.name());
        pending_recovery = Some(fault);
    }

    println!();
    println!(
        "{:<22} {:>8} {:>6} {:>13} {:>9} {:>10} {:>16}",
        "fault", "injected", "ended", "robot alarmed", "lamp off", "recovered", "maps torn/lost"
    );
    for fault in FAULTS {
        let t = tallies[index(fault)];
        let alarmed = if fault == Fault::LinkCut {
            "n/a".to_owned()
        } else {
            format!("{}/{}", t.alarmed, t.alarm_possible)
        };
        println!(
            "{:<22} {:>8} {:>6} {:>13} {:>9} {:>10} {:>16}",
            fault.name(),
            t.injected,
            t.ended,
            alarmed,
            t.lamp_off,
            t.recovered,
            t.maps_bad
        );
    }
    println!(
        "{runs} runs in {:.0} s (scale {scale}, seed {seed})",
        started.elapsed().as_secs_f64()
    );
    if let Some(sys) = system {
        sys.shutdown().await;
    }
    room.shutdown().await;
    if let Some(b) = broker {
        tokio::task::spawn_blocking(move || b.stop()).await?;
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

fn index(fault: Fault) -> usize {
    FAULTS.iter().position(|f| *f == fault).unwrap_or(0)
}

async fn wait_for(system: &System, done: impl Fn(&State) -> bool) -> Option<State> {
    let mut watch = system.app.watch();
    tokio::time::timeout(PATIENCE, async {
        loop {
            {
                let published = watch.borrow_and_update();
                if done(&published.state) {
                    return Some(published.state.clone());
                }
            }
            if watch.changed().await.is_err() {
                return None;
            }
        }
    })
    .await
    .ok()
    .flatten()
}

async fn wait_ended(system: &System) -> Option<State> {
    wait_for(system, |s| s.run.phase == Phase::Ended).await
}

async fn wait_ended_within(system: &System, limit: Duration) -> Option<State> {
    tokio::time::timeout(limit, wait_ended(system))
        .await
        .ok()
        .flatten()
}

/// A TCP relay between the gateway and the room that counts the alarms the gateway sends and
/// can cut every connection.
struct Relay {
    addr: SocketAddr,
    sent: Arc<Mutex<Vec<u8>>>,
    cut: tokio::sync::watch::Sender<u64>,
}

impl Relay {
    async fn start(upstream: SocketAddr) -> std::io::Result<Relay> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let sent = Arc::new(Mutex::new(Vec::new()));
        let (cut, cut_rx) = tokio::sync::watch::channel(0u64);
        let record = sent.clone();
        tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                let Ok(server) = tokio::net::TcpStream::connect(upstream).await else {
                    continue;
                };
                let (mut client_read, mut client_write) = client.into_split();
                let (mut server_read, mut server_write) = server.into_split();
                let record = record.clone();
                let mut cut = cut_rx.clone();
                cut.borrow_and_update();
                tokio::spawn(async move {
                    let up = async {
                        let mut buf = vec![0u8; 8192];
                        while let Ok(n) = client_read.read(&mut buf).await {
                            if n == 0 {
                                break;
                            }
                            if let Ok(mut sent) = record.lock() {
                                sent.extend_from_slice(&buf[..n]);
                            }
                            if server_write.write_all(&buf[..n]).await.is_err() {
                                break;
                            }
                        }
                    };
                    let down = tokio::io::copy(&mut server_read, &mut client_write);
                    // Either side closing closes both, as a robot that goes away would.
                    tokio::select! {
                        _ = up => {}
                        _ = down => {}
                        _ = cut.changed() => {}
                    }
                });
            }
        });
        Ok(Relay { addr, sent, cut })
    }

    fn cut(&self) {
        self.cut.send_modify(|n| *n += 1);
    }

    fn alarms(&self) -> usize {
        let sent = self.sent.lock().map(|s| s.clone()).unwrap_or_default();
        String::from_utf8_lossy(&sent)
            .matches(r#""type":"alarm""#)
            .count()
    }
}

/// A Hue bridge that says yes to everything, records each switch, and can go down.
struct Bridge {
    addr: SocketAddr,
    switches: Arc<Mutex<Vec<(Instant, bool)>>>,
    server: Option<tokio::task::JoinHandle<()>>,
}

impl Bridge {
    async fn start() -> std::io::Result<Bridge> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let mut bridge = Bridge {
            addr,
            switches: Arc::new(Mutex::new(Vec::new())),
            server: None,
        };
        bridge.serve(listener);
        Ok(bridge)
    }

    fn serve(&mut self, listener: TcpListener) {
        let switches = self.switches.clone();
        let router = axum::Router::new().fallback(
            move |method: axum::http::Method, body: axum::body::Bytes| {
                let switches = switches.clone();
                async move {
                    let body: serde_json::Value = serde_json::from_slice(&body).unwrap_or_default();
                    if method == axum::http::Method::PUT {
                        if let (Some(on), Ok(mut log)) = (body["on"].as_bool(), switches.lock()) {
                            log.push((Instant::now(), on));
                        }
                        (
                            [("connection", "close")],
                            r#"[{"success":{"/lights/1/state/on":true}}]"#.to_owned(),
                        )
                    } else {
                        (
                            [("connection", "close")],
                            r#"{"1":{"name":"soak"}}"#.to_owned(),
                        )
                    }
                }
            },
        );
        self.server = Some(tokio::spawn(async move {
            axum::serve(listener, router).await.ok();
        }));
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    async fn go_down(&mut self) {
        if let Some(server) = self.server.take() {
            server.abort();
            server.await.ok();
        }
    }

    async fn come_back(&mut self) -> std::io::Result<()> {
        let listener = TcpListener::bind(self.addr).await?;
        self.serve(listener);
        Ok(())
    }

    /// Whether the lamp's last switch is "off", made no later than `within` after `since`
    /// (waiting that long for it).
    async fn ends_off_within(&self, since: Instant, within: Duration) -> bool {
        let deadline = since + within;
        loop {
            let last = self
                .switches
                .lock()
                .ok()
                .and_then(|log| log.last().copied());
            if let Some((at, false)) = last {
                return at <= deadline;
            }
            if Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

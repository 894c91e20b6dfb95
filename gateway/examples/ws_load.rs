//! Load on the live WebSocket: N clients on loopback against a gateway running in this
//! process, with runs of the built-in room going one after another so updates keep flowing.
//!
//! Latency is measured from the moment an update is broadcast in the gateway (a subscriber
//! beside the WebSocket feeds stamps it) to the moment a client has read and decoded it. The
//! process's resident memory is read from /proc before and after the clients connect; the
//! clients live in the same process, so the second figure is an upper bound for the gateway.
//!
//! `cargo run --release -p gateway --example ws_load -- --clients 1000 --secs 30 --scale 3`
//! It stops by itself after `--secs`. Not part of CI.

use futures_util::StreamExt;
use gateway::testing::config::Config;
use gateway::testing::serve::System;
use gateway::testing::web::users::Role;
use shared::api::{WS_PROTOCOL, WS_TOKEN_PREFIX};
use shared::state::Phase;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// WebSocket clients against an in-process gateway that is cleaning.
#[derive(clap::Parser)]
struct Options {
    /// How many clients.
    #[arg(long, default_value_t = 1000)]
    clients: usize,
    /// How long to measure, in seconds.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(..=600))]
    secs: u64,
    /// How much faster than real time the room runs.
    #[arg(long, default_value_t = 3.0)]
    scale: f64,
}

fn options() -> anyhow::Result<Options> {
    Ok(<Options as clap::Parser>::parse())
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The part of a [`shared::api::ServerMessage`] the load clients read.
#[derive(serde::Deserialize)]
struct Head {
    #[serde(rename = "type")]
    kind: String,
    seq: Option<u64>,
}

/// What one client saw: (seq, arrival) per update, and how many snapshots.
#[derive(Default)]
struct Seen {
    arrivals: Vec<(u64, Instant)>,
    snapshots: usize,
}

async fn client(
    addr: SocketAddr,
    token: String,
    end: tokio_util::sync::CancellationToken,
) -> anyhow::Result<Seen> {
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
    let mut seen = Seen::default();
    loop {
        let message = tokio::select! {
            _ = end.cancelled() => break,
            message = socket.next() => message,
        };
        let Some(Ok(message)) = message else { break };
        if let Message::Text(text) = message {
            // Only the head: a browser decodes the rest, but it is not on this machine.
            let head: Head = serde_json::from_str(&text)?;
            match (head.kind.as_str(), head.seq) {
                ("update", Some(seq)) => seen.arrivals.push((seq, Instant::now())),
                ("snapshot", _) => seen.snapshots += 1,
                _ => {}
            }
        }
    }
    Ok(seen)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() -> anyhow::Result<()> {
    let o = options()?;
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(run(o))
}

async fn run(o: Options) -> anyhow::Result<()> {
    use gateway::testing::web::users::{random_password, Users};
    use rand::distributions::{Alphanumeric, DistString};
    use rand::rngs::OsRng;
    let dir = tempfile::tempdir()?;
    let mut config = Config {
        time_scale: o.scale,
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
    // Every client comes from loopback: make room for them all.
    config.web.max_ws_clients = o.clients + 16;
    config.web.max_connections = o.clients + 64;
    config.web.max_connections_per_address = o.clients + 64;
    let mut users = Users::load(&config.web.users_file)?;
    users.add("load", Role::Viewer, &random_password())?;
    users.save()?;

    let system = System::start(config).await?;
    let web = gateway::testing::web::start(system.app.clone(), &system.config).await?;
    let addr = web.local_addr;
    let (token, _) = web
        .web
        .tokens
        .issue(
            web.web
                .users
                .current()
                .find("load")
                .ok_or_else(|| anyhow::anyhow!("no user load"))?,
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let end = tokio_util::sync::CancellationToken::new();

    // Stamp every update as it is broadcast.
    let stamps: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
    {
        let (mut updates, _) = system.app.subscribe();
        let stamps = stamps.clone();
        let end = end.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = end.cancelled() => break,
                    update = updates.recv() => match update {
                        Ok(stamped) => {
                            if let Ok(mut s) = stamps.lock() {
                                s.insert(stamped.seq, Instant::now());
                            }
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                        Err(_) => break,
                    },
                }
            }
        });
    }
    // Keep runs going: START whenever none is going and START would be accepted.
    {
        let app = system.app.clone();
        let end = end.clone();
        tokio::spawn(async move {
            let mut watch = app.watch();
            loop {
                tokio::select! {
                    _ = end.cancelled() => break,
                    changed = watch.changed() => if changed.is_err() { break },
                }
                let state = watch.borrow_and_update().state.clone();
                if state.run.phase != Phase::Cleaning
                    && state.conditions.refusals(&state.settings).is_empty()
                {
                    app.start("load").await.ok();
                }
            }
        });
    }

    let before = rss_mib();
    let connecting = Instant::now();
    let mut clients = Vec::with_capacity(o.clients);
    for _ in 0..o.clients {
        clients.push(tokio::spawn(client(addr, token.clone(), end.clone())));
        // Let the accept loop keep up with the connects.
        tokio::task::yield_now().await;
    }
    eprintln!(
        "{} clients started in {:.1} s; measuring for {} s",
        o.clients,
        connecting.elapsed().as_secs_f64(),
        o.secs
    );
    let seq_start = system.app.state().seq;
    let mut peak = rss_mib();
    let deadline = Instant::now() + Duration::from_secs(o.secs);
    while Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(500)).await;
        peak = peak.max(rss_mib());
    }
    let seq_end = system.app.state().seq;
    end.cancel();

    let mut latencies = Vec::new();
    let (mut ok, mut failed, mut snapshots) = (0, 0, 0);
    let stamps = stamps.lock().map(|s| s.clone()).unwrap_or_default();
    for c in clients {
        match c.await {
            Ok(Ok(seen)) => {
                ok += 1;
                snapshots += seen.snapshots;
                for (seq, at) in seen.arrivals {
                    if let Some(sent) = stamps.get(&seq) {
                        latencies.push(at.saturating_duration_since(*sent).as_secs_f64() * 1000.0);
                    }
                }
            }
            Ok(Err(e)) => {
                failed += 1;
                if failed == 1 {
                    eprintln!("a client failed: {e}");
                }
            }
            Err(_) => failed += 1,
        }
    }
    latencies.sort_by(|a, b| a.total_cmp(b));
    let rate = (seq_end - seq_start) as f64 / o.secs as f64;
    println!("clients: {ok} ok, {failed} failed; snapshots received: {snapshots} (1 each means no resync)");
    println!(
        "updates: {} in {} s = {rate:.1}/s; deliveries measured: {}",
        seq_end - seq_start,
        o.secs,
        latencies.len()
    );
    println!(
        "latency ms: p50 {:.2}  p90 {:.2}  p99 {:.2}  max {:.2}",
        percentile(&latencies, 0.50),
        percentile(&latencies, 0.90),
        percentile(&latencies, 0.99),
        latencies.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "RSS MiB: {before:.1} before the clients, peak {peak:.1} with them (clients included)"
    );
    web.shutdown().await;
    system.shutdown().await;
    Ok(())
}

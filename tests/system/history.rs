//! The site's history: each gateway's runs and events reach the fleet's PostgreSQL exactly
//! once, whatever stopped on the way (the fleet, the database, the gateway killed mid-send);
//! a database with a newer schema is refused and left untouched; a forged acknowledgement on
//! the broker makes no gateway drop anything.

use crate::fleet::site;
use crate::support::postgres::{postgres_or_skip, Postgres};
use crate::support::*;
use gateway::testing::config::Config;
use gateway::testing::fleet::{Fleet, FleetConfig};
use gateway::testing::mqtt::{start_embedded_broker, BrokerAddress, Mqtt, MqttConfig};
use gateway::testing::serve::System;
use gateway::testing::site::{load_or_create_key, open_batch, Ack, SiteKey};
use shared::state::Phase;
use shared::Tile;
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What a gateway's file holds: the ids of its ended runs and of its events.
#[derive(Debug, PartialEq, Eq, Default)]
pub(crate) struct Held {
    pub(crate) runs: Vec<i64>,
    pub(crate) events: Vec<i64>,
}

impl Held {
    /// What `file` holds.
    fn of_file(file: &Path) -> Held {
        let conn =
            rusqlite::Connection::open_with_flags(file, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .unwrap();
        let ids = |sql: &str| -> Vec<i64> {
            let mut statement = conn.prepare(sql).unwrap();
            let ids = statement.query_map([], |row| row.get(0)).unwrap();
            ids.map(Result::unwrap).collect()
        };
        Held {
            runs: ids("SELECT id FROM runs WHERE ended_ms IS NOT NULL ORDER BY id"),
            events: ids("SELECT id FROM events ORDER BY id"),
        }
    }

    /// What the fleet's database holds of `robot`, every copy (so a record kept twice shows
    /// twice).
    async fn of_fleet(client: &tokio_postgres::Client, robot: &str) -> Held {
        let ids = |table: &'static str| async move {
            let sql =
                format!("SELECT gateway_id FROM {table} WHERE robot = $1 ORDER BY gateway_id");
            match client.query(&sql, &[&robot]).await {
                Ok(rows) => rows.iter().map(|row| row.get(0)).collect(),
                // Not migrated yet: nothing kept.
                Err(_) => Vec::new(),
            }
        };
        Held {
            runs: ids("runs").await,
            events: ids("events").await,
        }
    }
}

/// Waits until the fleet's database holds exactly what `file` holds for `robot`, and the
/// file's outbox is empty: nothing lost, nothing doubled.
pub(crate) async fn until_the_fleet_has_it_all(
    postgres: &Postgres,
    robot: &str,
    file: &Path,
) -> Held {
    let client = postgres.client().await;
    within("the fleet to hold the gateway's whole history", async {
        loop {
            let held = Held::of_file(file);
            let kept = Held::of_fleet(&client, robot).await;
            if kept == held && outbox_len(file) == 0 {
                return held;
            }
            // A doubled record would never go away: fail at once rather than at the deadline.
            for ids in [&kept.runs, &kept.events] {
                let once: BTreeSet<_> = ids.iter().collect();
                assert_eq!(once.len(), ids.len(), "a record kept twice: {ids:?}");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
}

/// How many records `file`'s outbox holds.
fn outbox_len(file: &Path) -> i64 {
    let conn =
        rusqlite::Connection::open_with_flags(file, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    conn.query_row("SELECT COUNT(*) FROM outbox", [], |row| row.get(0))
        .unwrap()
}

/// Waits until the fleet's database holds an event of `robot`'s run: sending is under way.
async fn until_some_kept(postgres: &Postgres, robot: &str) {
    let client = postgres.client().await;
    within("the run's first events in the fleet's database", async {
        loop {
            let kept = client
                .query_one(
                    "SELECT COUNT(*) FROM events WHERE robot = $1 AND gateway_run IS NOT NULL",
                    &[&robot],
                )
                .await
                .map(|row| row.get::<_, i64>(0))
                .unwrap_or(0);
            if kept > 0 {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
}

/// A gateway of the site `home` as `robot`, its files in `dir`/`robot`, on `broker`.
fn gateway_config(dir: &Path, robot: &str, broker: &BrokerAddress) -> Config {
    let own = dir.join(robot);
    std::fs::create_dir_all(&own).unwrap();
    let mut config = calm_config(&own);
    config.mqtt.broker = Some(broker.to_string());
    config.site = Some(site(dir, robot));
    config
}

/// The history file of the gateway whose files are in `dir`/`robot`.
fn history_file(dir: &Path, robot: &str) -> PathBuf {
    dir.join(robot).join(gateway::testing::history::FILE_NAME)
}

/// The password of the fleet's viewer `vic` in `dir`.
fn viewer(dir: &Path) -> Login {
    Login {
        name: "vic",
        password: std::fs::read_to_string(dir.join("fleet").join("vic-password")).unwrap(),
    }
}

/// The fleet's history routes, read by a viewer: runs and events of every robot, each named,
/// filtered by robot and by outcome, paged, one run whole and exported.
async fn the_sites_history_is_read_as_a_gateways_with_its_robots(web: &WebClient, dir: &Path) {
    use shared::api::{EventsPage, RunDetail, RunExport, RunsPage};
    let vic = web.token(&viewer(dir)).await;
    let get = |path: String| {
        let vic = vic.clone();
        async move {
            let response = web.get(&path, Some(&vic)).await;
            assert_eq!(response.status(), 200, "{path}");
            response
        }
    };
    let all: RunsPage = get("/api/runs".into()).await.json().await.unwrap();
    let robots: BTreeSet<String> = all.runs.iter().map(|r| r.robot.clone().unwrap()).collect();
    assert_eq!(
        robots,
        BTreeSet::from(["hall".to_owned(), "kitchen".to_owned()])
    );
    let hall: RunsPage = get("/api/runs?robot=hall".into())
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(hall.runs.len(), 1);
    assert_eq!(hall.runs[0].robot.as_deref(), Some("hall"));
    let stopped: RunsPage = get("/api/runs?outcome=stopped".into())
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(stopped.runs.len(), 2);
    let none: RunsPage = get("/api/runs?outcome=completed&robot=hall".into())
        .await
        .json()
        .await
        .unwrap();
    assert!(none.runs.is_empty());
    let first: RunsPage = get("/api/runs?limit=1".into()).await.json().await.unwrap();
    let before = first.next_before.expect("a second page");
    let second: RunsPage = get(format!("/api/runs?limit=1&before={before}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(second.runs.len(), 1);
    assert_ne!(second.runs[0].id, first.runs[0].id);
    assert_eq!(second.next_before, None);

    let id = hall.runs[0].id;
    let run: RunDetail = get(format!("/api/runs/{id}")).await.json().await.unwrap();
    assert!(run.map.is_some() && !run.path.is_empty(), "{run:?}");
    let export: RunExport = get(format!("/api/runs/{id}/export?format=json"))
        .await
        .json()
        .await
        .unwrap();
    assert!(!export.events.is_empty());
    assert!(export
        .events
        .iter()
        .all(|e| e.robot.as_deref() == Some("hall") && e.run == Some(id)));
    let csv = get(format!("/api/runs/{id}/export?format=csv"))
        .await
        .text()
        .await
        .unwrap();
    assert!(csv.starts_with("step,x,y,heading"), "{csv}");

    let page: EventsPage = get("/api/events?robot=kitchen&limit=2".into())
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page.events.len(), 2);
    assert!(page
        .events
        .iter()
        .all(|e| e.robot.as_deref() == Some("kitchen")));
    let before = page.next_before.expect("more events");
    let next: EventsPage = get(format!("/api/events?robot=kitchen&limit=2&before={before}"))
        .await
        .json()
        .await
        .unwrap();
    assert!(!next.events.is_empty());
    assert!(next
        .events
        .iter()
        .all(|e| e.id != page.events[0].id && e.id != page.events[1].id));

    for bad in [
        "/api/runs?robot=a/b",
        "/api/runs?outcome=DROP",
        "/api/runs?limit=0",
    ] {
        let response = web.get(bad, Some(&vic)).await;
        assert_eq!(response.status(), 400, "{bad}");
    }
    let response = web.get("/api/runs/999999", Some(&vic)).await;
    assert_eq!(response.status(), 404);
}

/// A fleet of the site `home` on `broker`, keeping the history in `postgres`, with a viewer
/// `vic` (see [`viewer`]).
fn fleet_config(dir: &Path, broker: &BrokerAddress, postgres: &Postgres) -> Config {
    use gateway::testing::web::users::{random_password, Role, Users};
    let fleet_dir = dir.join("fleet");
    std::fs::create_dir_all(&fleet_dir).unwrap();
    let mut config = web_config(calm_config(&fleet_dir), &fleet_dir);
    let password_file = fleet_dir.join("vic-password");
    if !password_file.exists() {
        let password = random_password();
        let mut users = Users::load(&config.web.users_file).unwrap();
        users.add("vic", Role::Viewer, &password).unwrap();
        users.save().unwrap();
        std::fs::write(&password_file, password).unwrap();
    }
    config.mqtt.broker = Some(broker.to_string());
    config.site = Some(site(dir, "fleet"));
    config.fleet = Some(FleetConfig {
        database: postgres.url(),
    });
    config
}

/// Starts a run on `system` and waits until it has cleaned `tiles` tiles.
async fn a_run_under_way(system: &System, tiles: usize) {
    wait_ready(system).await;
    system.app.start("alice").await.unwrap();
    wait_for(system, "a few tiles cleaned", |s| {
        s.map.count(Tile::Cleaned) >= tiles
    })
    .await;
}

/// Stops the run of `system` and waits for its end.
async fn the_run_stopped(system: &System) {
    system.app.stop("alice").await.unwrap();
    wait_ended(system).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_fault_the_fleet_down_mid_run_loses_and_doubles_nothing() {
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("history-fleet-down");
    let postgres = Postgres::start(&bin).await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let kitchen = System::start(gateway_config(&dir, "kitchen", &broker.address()))
        .await
        .unwrap();
    let config = fleet_config(&dir, &broker.address(), &postgres);
    let fleet = Fleet::start(config.clone()).await.unwrap();

    a_run_under_way(&kitchen, 2).await;
    until_some_kept(&postgres, "kitchen").await;
    fleet.shutdown().await;
    // The run goes on and ends with the fleet away: the gateway keeps its backlog.
    wait_for(&kitchen, "more tiles cleaned", |s| {
        s.map.count(Tile::Cleaned) >= 4
    })
    .await;
    the_run_stopped(&kitchen).await;
    within("a backlog in the outbox", async {
        while outbox_len(&history_file(&dir, "kitchen")) == 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;

    let fleet = Fleet::start(config).await.unwrap();
    let held =
        until_the_fleet_has_it_all(&postgres, "kitchen", &history_file(&dir, "kitchen")).await;
    assert_eq!(held.runs.len(), 1, "{held:?}");
    fleet.shutdown().await;
    kitchen.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_fault_the_database_down_mid_run_loses_and_doubles_nothing() {
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("history-database-down");
    let mut postgres = Postgres::start(&bin).await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let kitchen = System::start(gateway_config(&dir, "kitchen", &broker.address()))
        .await
        .unwrap();
    let hall = System::start(gateway_config(&dir, "hall", &broker.address()))
        .await
        .unwrap();
    let fleet = Fleet::start(fleet_config(&dir, &broker.address(), &postgres))
        .await
        .unwrap();

    a_run_under_way(&kitchen, 2).await;
    a_run_under_way(&hall, 1).await;
    until_some_kept(&postgres, "kitchen").await;
    postgres.crash();
    // The fleet still serves the live site with its database away.
    let web = WebClient::new(fleet.web.local_addr);
    let health = web.get("/api/health", None).await;
    assert_eq!(health.status(), 200);
    wait_for(&kitchen, "more tiles cleaned", |s| {
        s.map.count(Tile::Cleaned) >= 4
    })
    .await;
    the_run_stopped(&kitchen).await;
    the_run_stopped(&hall).await;
    postgres.go_on().await;

    for robot in ["kitchen", "hall"] {
        let held = until_the_fleet_has_it_all(&postgres, robot, &history_file(&dir, robot)).await;
        assert_eq!(held.runs.len(), 1, "{robot}: {held:?}");
    }
    the_sites_history_is_read_as_a_gateways_with_its_robots(&web, &dir).await;
    fleet.shutdown().await;
    kitchen.shutdown().await;
    hall.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_fault_a_gateway_killed_mid_send_loses_and_doubles_nothing() {
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("history-gateway-killed");
    let postgres = Postgres::start(&bin).await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let fleet = Fleet::start(fleet_config(&dir, &broker.address(), &postgres))
        .await
        .unwrap();
    let mut config = web_config(
        gateway_config(&dir, "kitchen", &broker.address()),
        &dir.join("kitchen"),
    );
    config.web.listen = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let file = dir.join("kitchen").join("ddr.toml");
    std::fs::write(&file, toml::to_string(&config).unwrap()).unwrap();
    let mut users = gateway::testing::web::users::Users::load(&config.web.users_file).unwrap();
    let password = gateway::testing::web::users::random_password();
    users
        .add(
            "olga",
            gateway::testing::web::users::Role::Operator,
            &password,
        )
        .unwrap();
    users.save().unwrap();
    let serve = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
            .args(["serve", "--config"])
            .arg(&file)
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("ddr serve runs")
    };
    let mut gateway = serve();
    let web = WebClient::new(config.web.listen);
    // START as soon as the gateway takes it.
    within("the gateway to take START", async {
        loop {
            if let Ok(login) = reqwest::Client::new()
                .post(web.url("/api/login"))
                .json(&serde_json::json!({"username": "olga", "password": password}))
                .send()
                .await
            {
                if let Ok(login) = login.json::<shared::api::LoginResponse>().await {
                    if web
                        .post("/api/clean/start", Some(&login.token))
                        .await
                        .status()
                        .is_success()
                    {
                        return;
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await;
    until_some_kept(&postgres, "kitchen").await;
    gateway.kill().expect("SIGKILL");
    gateway.wait().ok();
    // Started again, it closes the killed run as interrupted and sends the rest.
    let mut gateway = serve();
    let file_of_kitchen = history_file(&dir, "kitchen");
    within("the killed run closed as interrupted", async {
        while Held::of_file(&file_of_kitchen).runs.is_empty() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    let held =
        until_the_fleet_has_it_all(&postgres, "kitchen", &history_file(&dir, "kitchen")).await;
    assert_eq!(held.runs.len(), 1, "the interrupted run: {held:?}");
    let client = postgres.client().await;
    let outcome: String = client
        .query_one("SELECT outcome FROM runs WHERE robot = 'kitchen'", &[])
        .await
        .unwrap()
        .get(0);
    assert_eq!(outcome, "interrupted");
    gateway.kill().ok();
    gateway.wait().ok();
    fleet.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_attack_a_database_with_a_newer_schema_is_refused_and_left_untouched() {
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let dir = temp_dir("history-newer-schema");
    let postgres = Postgres::start(&bin).await;
    let client = postgres.client().await;
    client
        .batch_execute(
            "CREATE TABLE ddr_schema (version INTEGER NOT NULL);
             INSERT INTO ddr_schema VALUES (99);
             CREATE TABLE from_the_future (note TEXT);
             INSERT INTO from_the_future VALUES ('kept');",
        )
        .await
        .unwrap();
    let tables = || async {
        let rows = client
            .query(
                "SELECT table_name::text FROM information_schema.tables
                 WHERE table_schema = 'public' ORDER BY 1",
                &[],
            )
            .await
            .unwrap();
        rows.iter()
            .map(|r| r.get::<_, String>(0))
            .collect::<Vec<_>>()
    };
    let before = tables().await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let refused = Fleet::start(fleet_config(&dir, &broker.address(), &postgres)).await;
    let error = format!("{:#}", refused.err().expect("the fleet refuses to start"));
    assert!(error.contains("schema version 99"), "{error}");
    assert!(error.contains("left untouched"), "{error}");
    assert_eq!(tables().await, before);
    let version: i32 = client
        .query_one("SELECT version FROM ddr_schema", &[])
        .await
        .unwrap()
        .get(0);
    assert_eq!(version, 99);
}

/// A session of the test's own on `broker`, subscribed to `topics`.
async fn listener(
    broker: &BrokerAddress,
    topics: &[&str],
) -> (
    gateway::testing::mqtt::MqttSession,
    tokio_util::sync::DropGuard,
) {
    let end = tokio_util::sync::CancellationToken::new();
    let mqtt = Mqtt::new(&MqttConfig::default(), broker.clone()).unwrap();
    let mut session = mqtt.session(
        "test-history",
        topics.iter().map(|t| t.to_string()).collect(),
        end.clone(),
    );
    within(
        "the test's session subscribes",
        session.subscribed.wait_for(|s| *s),
    )
    .await
    .unwrap();
    (session, end.drop_guard())
}

/// The next batch the kitchen sends, opened with the site's key.
async fn next_batch(
    session: &mut gateway::testing::mqtt::MqttSession,
    key: &SiteKey,
) -> gateway::testing::site::Batch {
    let message = within("a batch from the kitchen", session.messages.recv())
        .await
        .expect("the session runs");
    open_batch(&message.payload, "kitchen", key).expect("signed by the kitchen")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_attack_a_forged_acknowledgement_removes_nothing_from_the_outbox() {
    let _turn = my_turn().await;
    let dir = temp_dir("history-forged-ack");
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let (mut batches, _end) = listener(&broker.address(), &["ddr/home/kitchen/history"]).await;
    let kitchen = System::start(gateway_config(&dir, "kitchen", &broker.address()))
        .await
        .unwrap();
    let key = load_or_create_key(&dir.join("site-key")).unwrap();
    // A run's events: something in the outbox, and no fleet to acknowledge it.
    a_run_under_way(&kitchen, 1).await;
    let batch = next_batch(&mut batches, &key).await;
    assert!(!batch.events.is_empty());
    let file = history_file(&dir, "kitchen");
    let waiting = outbox_len(&file);

    // Whoever reads the broker knows the batch: its origin, nonce and ids are in the clear.
    // Its acknowledgement signed with another key, or not at all, or as another robot's:
    let ack = Ack {
        origin: batch.origin.clone(),
        nonce: batch.nonce.clone(),
        runs: batch.runs.iter().map(|r| r.id).collect(),
        events: batch.events.iter().map(|e| e.id).collect(),
    };
    let other = SiteKey::new(b"not the site's key, but long enough").unwrap();
    let forged = serde_json::to_string(&ack.seal("kitchen", &other)).unwrap();
    let as_the_hall = serde_json::to_string(&ack.seal("hall", &key)).unwrap();
    let unsigned =
        serde_json::json!({"ack": serde_json::to_string(&ack).unwrap(), "signature": ""})
            .to_string();
    let attacker = Mqtt::new(&MqttConfig::default(), broker.address()).unwrap();
    let end = tokio_util::sync::CancellationToken::new();
    let mut publisher = attacker.session("attacker", Vec::new(), end.clone());
    within(
        "the attacker connects",
        publisher.connected.wait_for(|c| *c),
    )
    .await
    .unwrap();
    for payload in [forged, as_the_hall, unsigned, "{}".into(), "garbage".into()] {
        assert!(publisher.publisher.publish_reliably(
            "ddr/home/kitchen/history-ack",
            payload,
            false
        ));
    }
    // The gateway sends the same records again (it dropped none)...
    let again = next_batch(&mut batches, &key).await;
    assert_ne!(again.nonce, batch.nonce);
    let first: Vec<i64> = batch.events.iter().map(|e| e.id).collect();
    assert!(again
        .events
        .iter()
        .map(|e| e.id)
        .take(first.len())
        .eq(first.iter().copied()));
    assert!(outbox_len(&file) >= waiting, "the outbox lost nothing");
    // ...and the real acknowledgement of the batch in flight removes them.
    let real = serde_json::to_string(&again.ack().seal("kitchen", &key)).unwrap();
    publisher
        .publisher
        .publish_reliably("ddr/home/kitchen/history-ack", real, false);
    let acked: BTreeSet<i64> = again.events.iter().map(|e| e.id).collect();
    within("the acknowledged records to leave the outbox", async {
        loop {
            let conn = rusqlite::Connection::open_with_flags(
                &file,
                rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
            )
            .unwrap();
            let mut statement = conn
                .prepare("SELECT id FROM outbox WHERE kind = 1")
                .unwrap();
            let left: BTreeSet<i64> = statement
                .query_map([], |row| row.get(0))
                .unwrap()
                .map(Result::unwrap)
                .collect();
            if left.is_disjoint(&acked) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    end.cancel();
    let _ = kitchen.app.stop("alice").await;
    let state = wait_ended(&kitchen).await;
    assert_eq!(state.run.phase, Phase::Ended);
    kitchen.shutdown().await;
}

/// The next acknowledgement for the kitchen, opened with the site's key.
async fn next_ack(acks: &mut gateway::testing::mqtt::MqttSession, key: &SiteKey) -> Ack {
    let message = within("an acknowledgement", acks.messages.recv())
        .await
        .unwrap();
    assert_eq!(message.topic, "ddr/home/kitchen/history-ack");
    gateway::testing::site::open_ack(&message.payload, "kitchen", key).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_attack_a_forged_batch_puts_nothing_in_the_fleets_database() {
    use gateway::testing::history::outbox::SentEvent;
    use gateway::testing::site::Batch;
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("history-forged-batch");
    let postgres = Postgres::start(&bin).await;
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let fleet = Fleet::start(fleet_config(&dir, &broker.address(), &postgres))
        .await
        .unwrap();
    let key = load_or_create_key(&dir.join("site-key")).unwrap();
    let (mut acks, _end) = listener(&broker.address(), &["ddr/home/+/history-ack"]).await;
    let batch = |id: i64, text: &str| Batch {
        origin: "0123456789abcdef".into(),
        nonce: format!("nonce-{id}"),
        runs: Vec::new(),
        events: vec![SentEvent {
            id,
            wall_ms: 1_800_000_000_000,
            wall_offset: 0,
            gateway_ms: 1,
            warning: false,
            text: text.into(),
            run: None,
        }],
    };
    let other = SiteKey::new(b"not the site's key, but long enough").unwrap();
    let attacker = Mqtt::new(&MqttConfig::default(), broker.address()).unwrap();
    let end = tokio_util::sync::CancellationToken::new();
    let publisher = attacker.session("attacker", Vec::new(), end.clone());
    let mut connected = publisher.connected.clone();
    within("the attacker connects", connected.wait_for(|c| *c))
        .await
        .unwrap();
    let sealed = |batch: &Batch, robot: &str, key: &SiteKey| {
        serde_json::to_vec(&batch.seal(robot, key)).unwrap()
    };
    let topic = "ddr/home/kitchen/history";
    // A batch of the kitchen's first: once it is acknowledged, the fleet reads the topic.
    let first = batch(1, "the kitchen's first");
    within("the fleet to take a batch", async {
        loop {
            assert!(publisher.publisher.publish_reliably(
                topic,
                sealed(&first, "kitchen", &key),
                false
            ));
            let wait = tokio::time::timeout(Duration::from_millis(500), acks.messages.recv());
            if let Ok(Some(message)) = wait.await {
                let ack = gateway::testing::site::open_ack(&message.payload, "kitchen", &key);
                assert_eq!(ack.unwrap(), first.ack());
                return;
            }
        }
    })
    .await;
    // Made up, signed with another key, signed as another robot, or not a batch at all:
    for payload in [
        sealed(&batch(7, "forged"), "kitchen", &other),
        sealed(&batch(8, "the hall's"), "hall", &key),
        b"{\"batch\":\"{}\",\"signature\":\"00\"}".to_vec(),
        b"garbage".to_vec(),
    ] {
        assert!(publisher.publisher.publish_reliably(topic, payload, false));
    }
    // Then the kitchen's own, after them on the same connection: once it is kept and
    // acknowledged, the others have been read and refused.
    let genuine = batch(3, "the kitchen's own");
    assert!(publisher
        .publisher
        .publish_reliably(topic, sealed(&genuine, "kitchen", &key), false));
    // (The first batch may have been acknowledged more than once.)
    loop {
        let ack = next_ack(&mut acks, &key).await;
        if ack != first.ack() {
            assert_eq!(ack, genuine.ack());
            break;
        }
    }
    let client = postgres.client().await;
    let rows = client
        .query(
            "SELECT robot, gateway_id, text FROM events ORDER BY id",
            &[],
        )
        .await
        .unwrap();
    let kept: Vec<(String, i64, String)> = rows
        .iter()
        .map(|row| (row.get(0), row.get(1), row.get(2)))
        .collect();
    assert_eq!(
        kept,
        [
            ("kitchen".into(), 1, "the kitchen's first".into()),
            ("kitchen".into(), 3, "the kitchen's own".into())
        ]
    );
    end.cancel();
    fleet.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_keep_days_deletes_only_what_is_older_from_postgres() {
    use gateway::testing::fleet::SiteDatabase;
    use gateway::testing::history::outbox::{SentEvent, SentRun};
    let Some(bin) = postgres_or_skip("the site's history tests") else {
        return;
    };
    let postgres = Postgres::start(&bin).await;
    let mut db = SiteDatabase::connect(&postgres.url()).await.unwrap();
    let run = |id: i64, started_ms: i64| SentRun {
        id,
        started_by: "ada".into(),
        started_ms,
        started_offset: 0,
        ended_ms: Some(started_ms + 10),
        ended_offset: Some(0),
        outcome: Some("stopped".into()),
        reason: None,
        actions: 1,
        bumps: 0,
        tiles_cleaned: 1,
        tiles_reachable: 1,
        duration_ms: Some(10),
        map: None,
        path: String::new(),
    };
    let event = |id: i64, wall_ms: i64| SentEvent {
        id,
        wall_ms,
        wall_offset: 0,
        gateway_ms: 0,
        warning: false,
        text: "e".into(),
        run: None,
    };
    db.insert(
        "kitchen",
        "00aa",
        &[run(1, 1_000), run(2, 5_000)],
        &[event(1, 1_000), event(2, 4_999), event(3, 5_000)],
    )
    .await
    .unwrap();
    assert_eq!(db.prune(5_000).await.unwrap(), (1, 2));
    let client = postgres.client().await;
    let left = |table: &'static str| {
        let client = &client;
        async move {
            let rows = client
                .query(&format!("SELECT gateway_id FROM {table} ORDER BY 1"), &[])
                .await
                .unwrap();
            rows.iter().map(|r| r.get::<_, i64>(0)).collect::<Vec<_>>()
        }
    };
    assert_eq!(left("runs").await, [2]);
    assert_eq!(left("events").await, [3]);
    // Sent again after the prune, a record is kept again: retention is the gateways' too.
    db.insert("kitchen", "00aa", &[], &[event(3, 5_000)])
        .await
        .unwrap();
    assert_eq!(left("events").await, [3]);
}

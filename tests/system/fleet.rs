//! A fleet: two gateways join a site, `ddr fleet` lists both, and START and STOP through the
//! fleet reach the robot named and only it, by the user's role for that robot; a refused
//! START comes back with the robot's own reasons, and a robot that leaves shows offline.

use crate::history::until_the_fleet_has_it_all;
use crate::support::nats::{nats_or_skip, NatsCluster};
use crate::support::postgres::{postgres_or_skip, Postgres};
use crate::support::*;
use gateway::testing::fleet::{Fleet, FleetConfig};
use gateway::testing::mqtt::start_embedded_broker;
use gateway::testing::serve::System;
use gateway::testing::site::SiteConfig;
use gateway::testing::web::users::{random_password, Role, Users};
use shared::api::{route, ErrorCode, FleetOverview, FleetRobot, ServerMessage};
use shared::state::{Phase, Refusal};
use std::net::SocketAddr;
use std::path::Path;

pub(crate) fn site(dir: &Path, robot: &str) -> SiteConfig {
    SiteConfig {
        name: "home".into(),
        robot: Some(robot.into()),
        key_file: dir.join("site-key"),
        command_window_ms: 5_000,
    }
}

/// The fleet's overview as `token` sees it, once `done` holds.
async fn overview_until(
    web: &WebClient,
    token: &str,
    what: &str,
    done: impl Fn(&FleetOverview) -> bool,
) -> FleetOverview {
    within(what, async {
        loop {
            let response = web.get("/api/fleet/robots", Some(token)).await;
            assert_eq!(response.status(), 200);
            let overview: FleetOverview = response.json().await.unwrap();
            if done(&overview) {
                return overview;
            }
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    })
    .await
}

type Socket = LiveSocket;

/// POSTs `path` until the robot answers: while a cluster's nodes elect new leaders they may
/// drop a client again for a moment, and a command sent then is answered 503 (offline, or no
/// answer in time), as a user would see and try again.
async fn post_until_answered(web: &WebClient, path: &str, token: &str) -> reqwest::Response {
    within(&format!("an answer to {path}"), async {
        loop {
            let response = web.post(path, Some(token)).await;
            if response.status() != 503 {
                return response;
            }
            tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        }
    })
    .await
}

/// The fleet's live overview, as `token` sees it: its first message.
async fn live_view(web: &WebClient, token: &str) -> (Socket, ServerMessage) {
    let addr = web.base.trim_start_matches("http://").parse().unwrap();
    let (mut socket, _) = open_live_socket(addr, token).await;
    let first = next_frame(&mut socket).await;
    (socket, first)
}

async fn next_frame(socket: &mut Socket) -> ServerMessage {
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    within("a frame from the fleet", async {
        loop {
            match socket.next().await {
                Some(Ok(Message::Text(text))) => return serde_json::from_str(&text).unwrap(),
                Some(Ok(_)) => {}
                other => panic!("the fleet's WebSocket ended: {other:?}"),
            }
        }
    })
    .await
}

/// Reads the live overview, keeping `cards` (as of the overview first read) current with what
/// changes, until `robot`'s card satisfies `done`.
async fn card_until(
    socket: &mut Socket,
    cards: &mut Vec<FleetRobot>,
    robot: &str,
    done: impl Fn(&FleetRobot) -> bool,
) {
    loop {
        match next_frame(socket).await {
            ServerMessage::Fleet { robots, .. } => *cards = robots,
            ServerMessage::Robots { changes, .. } => {
                for change in changes {
                    let known = cards.iter().position(|c| c.robot == change.robot);
                    let card = change
                        .apply(known.map(|i| &cards[i]))
                        .expect("a change makes a card");
                    match known {
                        Some(i) => cards[i] = card,
                        None => cards.push(card),
                    }
                }
            }
            _ => continue,
        }
        if cards.iter().any(|card| card.robot == robot && done(card)) {
            return;
        }
    }
}

fn online(overview: &FleetOverview, robot: &str) -> Option<bool> {
    overview
        .robots
        .iter()
        .find(|r| r.robot == robot)
        .map(|r| r.online)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_r_start_r_stop_reach_the_robot_named_and_only_it_by_role() {
    let _turn = my_turn().await;
    let dir = temp_dir("fleet");
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let gateway = |robot: &str| {
        let own = dir.join(robot);
        std::fs::create_dir_all(&own).unwrap();
        let mut config = calm_config(&own);
        config.mqtt.broker = Some(broker.address().to_string());
        config.site = Some(site(&dir, robot));
        config
    };
    let kitchen = System::start(gateway("kitchen")).await.unwrap();
    // The hall's thermometer reads more than its limit: its gateway refuses START.
    let mut hall_config = gateway("hall");
    hall_config.cleaning.max_temperature = -40.0;
    let hall = System::start(hall_config).await.unwrap();

    let fleet_dir = dir.join("fleet");
    std::fs::create_dir_all(&fleet_dir).unwrap();
    let mut config = web_config(calm_config(&fleet_dir), &fleet_dir);
    config.mqtt.broker = Some(broker.address().to_string());
    config.site = Some(site(&dir, "fleet"));
    let operator = Login {
        name: "olga",
        password: random_password(),
    };
    let viewer = Login {
        name: "vic",
        password: random_password(),
    };
    let kitchen_only = Login {
        name: "kai",
        password: random_password(),
    };
    let mut users = Users::load(&config.web.users_file).unwrap();
    for (login, role) in [
        (&operator, Role::Operator),
        (&viewer, Role::Viewer),
        (&kitchen_only, Role::Operator),
    ] {
        users.add(login.name, role, &login.password).unwrap();
    }
    users
        .set_robots(kitchen_only.name, Some(vec!["kitchen".into()]))
        .unwrap();
    users.save().unwrap();
    let fleet = Fleet::start(config).await.expect("the fleet starts");
    let web = WebClient::new(fleet.web.local_addr);
    let olga = web.token(&operator).await;
    let vic = web.token(&viewer).await;
    let kai = web.token(&kitchen_only).await;

    // Both robots appear by themselves, online.
    let seen = overview_until(&web, &olga, "both robots online", |o| {
        online(o, "kitchen") == Some(true) && online(o, "hall") == Some(true)
    })
    .await;
    assert_eq!(seen.site, "home");
    assert_eq!(seen.operates, ["hall", "kitchen"]);
    let seen = overview_until(&web, &kai, "the robots, for kai", |o| o.robots.len() == 2).await;
    assert_eq!(seen.operates, ["kitchen"], "kai operates the kitchen only");
    wait_ready(&kitchen).await;
    // A viewer follows the site live: the whole overview first, then what changes.
    let (mut live, first) = live_view(&web, &vic).await;
    let mut cards = match first {
        ServerMessage::Fleet { site, robots, .. } => {
            assert_eq!(site, "home");
            let names: Vec<&str> = robots.iter().map(|r| r.robot.as_str()).collect();
            assert_eq!(names, ["hall", "kitchen"]);
            robots
        }
        other => panic!("the first frame is the overview: {other:?}"),
    };

    // R-NoManual on the fleet too: its only commands are START and STOP of one robot.
    let response = web.get("/api/openapi.json", Some(&vic)).await;
    let doc: serde_json::Value = response.json().await.unwrap();
    let mut commands: Vec<&str> = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for method in item.as_object().expect("methods").keys() {
            if method != "get" && path != route::LOGIN && path != route::LOGOUT {
                commands.push(path);
            }
        }
    }
    commands.sort();
    assert_eq!(commands, [route::FLEET_START, route::FLEET_STOP]);
    let manual = web.post("/api/clean/start", Some(&olga)).await;
    assert_eq!(manual.status(), 404, "a fleet has no robot of its own");

    // A viewer cannot START; an operator of the kitchen only cannot START the hall.
    let refused = web
        .post("/api/fleet/robots/kitchen/start", Some(&vic))
        .await;
    assert_eq!(error_code(refused, 403).await.error, ErrorCode::Forbidden);
    let refused = web.post("/api/fleet/robots/hall/start", Some(&kai)).await;
    assert_eq!(error_code(refused, 403).await.error, ErrorCode::Forbidden);
    let unknown = web.post("/api/fleet/robots/attic/start", Some(&olga)).await;
    assert_eq!(error_code(unknown, 404).await.error, ErrorCode::NotFound);

    // The hall's gateway refuses by its own rules, and says why.
    let refused = web.post("/api/fleet/robots/hall/start", Some(&olga)).await;
    let body = error_code(refused, 422).await;
    assert!(
        body.refusals
            .iter()
            .any(|r| matches!(r, Refusal::TooHot { .. })),
        "{body:?}"
    );

    // START through the fleet reaches the kitchen, and only it.
    let started = web
        .post("/api/fleet/robots/kitchen/start", Some(&kai))
        .await;
    assert_eq!(started.status(), 202);
    let state = wait_for(&kitchen, "the kitchen cleaning", |s| {
        s.run.phase == Phase::Cleaning
    })
    .await;
    assert_eq!(state.run.started_by.as_deref(), Some("kai"));
    assert_eq!(hall.app.state().state.run.phase, Phase::Idle);
    within(
        "the kitchen cleaning, live on the fleet",
        card_until(&mut live, &mut cards, "kitchen", |card| {
            card.phase == Some(Phase::Cleaning)
        }),
    )
    .await;
    overview_until(&web, &vic, "the kitchen cleaning, on the fleet", |o| {
        o.robots
            .iter()
            .any(|r| r.robot == "kitchen" && r.phase == Some(Phase::Cleaning))
    })
    .await;
    // A viewer follows the kitchen's whole live view through the fleet: its map, run,
    // conditions and events, as the kitchen's own console would show them.
    let addr = web.base.trim_start_matches("http://").parse().unwrap();
    let (mut robot_view, _) =
        open_live_socket_at(addr, &route::fleet_robot_ws("kitchen"), &vic).await;
    let (seq, first) = match next_frame(&mut robot_view).await {
        ServerMessage::Snapshot { seq, state } => (seq, state),
        other => panic!("a robot's view starts with its state: {other:?}"),
    };
    assert_eq!(first.run.phase, Phase::Cleaning);
    assert_eq!(first.map.len(), kitchen.app.state().state.map.len());
    assert!(!first.events.is_empty(), "its events come with it");
    within(
        "the kitchen's run going on, live through the fleet",
        async {
            loop {
                match next_frame(&mut robot_view).await {
                    ServerMessage::Snapshot { seq: later, state }
                        if state.run.actions > first.run.actions =>
                    {
                        assert!(later > seq, "newer states come with higher numbers");
                        break;
                    }
                    ServerMessage::Snapshot { .. } => {}
                    other => panic!("a robot's view sends its states: {other:?}"),
                }
            }
        },
    )
    .await;
    // A robot the site does not know: said after the token, then closed.
    let (mut nobody, _) = open_live_socket_at(addr, &route::fleet_robot_ws("attic"), &vic).await;
    match next_frame(&mut nobody).await {
        ServerMessage::Error { error, .. } => assert_eq!(error, ErrorCode::NotFound),
        other => panic!("an unknown robot is refused: {other:?}"),
    }
    let again = web
        .post("/api/fleet/robots/kitchen/start", Some(&olga))
        .await;
    assert_eq!(
        error_code(again, 409).await.error,
        ErrorCode::AlreadyRunning
    );
    let stopped = web
        .post("/api/fleet/robots/kitchen/stop", Some(&olga))
        .await;
    assert_eq!(stopped.status(), 202);
    wait_ended(&kitchen).await;

    // A robot whose gateway stops shows offline.
    hall.shutdown().await;
    overview_until(&web, &vic, "the hall offline", |o| {
        online(o, "hall") == Some(false)
    })
    .await;
    let offline = web.post("/api/fleet/robots/hall/start", Some(&olga)).await;
    assert_eq!(error_code(offline, 503).await.error, ErrorCode::Unavailable);

    drop(web);
    fleet.shutdown().await;
    kitchen.shutdown().await;
}

/// A gateway killed with SIGKILL says nothing more: the broker publishes its last will when its
/// keep-alive (5 s) runs out half again, and the fleet shows it offline.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_a_robot_killed_shows_offline_by_its_last_will() {
    let _turn = my_turn().await;
    let dir = temp_dir("fleet-will");
    let broker = start_embedded_broker(SocketAddr::from(([127, 0, 0, 1], 0)), None)
        .await
        .unwrap();
    let attic = dir.join("attic");
    std::fs::create_dir_all(&attic).unwrap();
    let mut gateway = std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
        .current_dir(&attic)
        .args(["serve", "--listen", "127.0.0.1:0"])
        .args(["--broker", &broker.address().to_string()])
        .env("DDR_SITE__NAME", "home")
        .env("DDR_SITE__ROBOT", "attic")
        .env("DDR_SITE__KEY_FILE", dir.join("site-key"))
        .env("NO_COLOR", "1")
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("ddr serve runs");
    let stderr = gateway.stderr.take().expect("stderr");
    follow_serve_log(stderr, |_| {})
        .recv_timeout(PATIENCE)
        .expect("ddr serve reports its address");

    let fleet_dir = dir.join("fleet");
    std::fs::create_dir_all(&fleet_dir).unwrap();
    let mut config = web_config(calm_config(&fleet_dir), &fleet_dir);
    config.mqtt.broker = Some(broker.address().to_string());
    config.site = Some(site(&dir, "fleet"));
    let viewer = Login {
        name: "vic",
        password: random_password(),
    };
    let mut users = Users::load(&config.web.users_file).unwrap();
    users
        .add(viewer.name, Role::Viewer, &viewer.password)
        .unwrap();
    users.save().unwrap();
    let fleet = Fleet::start(config).await.expect("the fleet starts");
    let web = WebClient::new(fleet.web.local_addr);
    let vic = web.token(&viewer).await;
    overview_until(&web, &vic, "the attic online", |o| {
        online(o, "attic") == Some(true)
    })
    .await;

    gateway.kill().expect("SIGKILL");
    gateway.wait().ok();
    overview_until(&web, &vic, "the attic offline by its last will", |o| {
        online(o, "attic") == Some(false)
    })
    .await;
    fleet.shutdown().await;
}

/// The fleet of the site `home`, its files in `dir`/fleet, its broker (and more) as `configure` sets it, with
/// an operator `olga`: the fleet, a client of its API, and olga's token.
async fn fleet_with_an_operator(
    dir: &Path,
    configure: impl FnOnce(&mut gateway::testing::config::Config),
) -> (Fleet, WebClient, String) {
    let fleet_dir = dir.join("fleet");
    std::fs::create_dir_all(&fleet_dir).unwrap();
    let mut config = web_config(calm_config(&fleet_dir), &fleet_dir);
    configure(&mut config);
    config.site = Some(site(dir, "fleet"));
    let operator = Login {
        name: "olga",
        password: random_password(),
    };
    let mut users = Users::load(&config.web.users_file).unwrap();
    users
        .add(operator.name, Role::Operator, &operator.password)
        .unwrap();
    users.save().unwrap();
    let fleet = Fleet::start(config).await.expect("the fleet starts");
    let web = WebClient::new(fleet.web.local_addr);
    let token = web.token(&operator).await;
    (fleet, web, token)
}

/// Who may do what on a site's mosquitto: each gateway (its user named after its robot) writes
/// its own subtree but its command and history-ack topics, and reads its command, history-ack,
/// sensor and lamp topics; the fleet reads the site and writes commands and history
/// acknowledgements. `%u` is the user's name.
const SITE_ACL: &str = "\
user fleet
topic deny ddr/home/fleet/#
topic read ddr/home/#
topic write ddr/home/+/command
topic write ddr/home/+/history-ack

user kitchen
topic read ddr/home/kitchen/command
topic read ddr/home/kitchen/history-ack

user hall
topic read ddr/home/hall/command
topic read ddr/home/hall/history-ack

pattern deny ddr/home/%u/command/#
pattern deny ddr/home/%u/history-ack/#
pattern read ddr/home/%u/sensors/#
pattern read ddr/home/%u/lamp/#
pattern write ddr/home/%u/#
";

/// A session on `broker` logged in as `user`, subscribed to `topics`.
fn session_as(
    broker: &gateway::testing::mqtt::BrokerAddress,
    user: &str,
    password: &str,
    topics: &[&str],
    end: &tokio_util::sync::CancellationToken,
) -> gateway::testing::mqtt::MqttSession {
    use gateway::testing::mqtt::{Mqtt, MqttConfig};
    let mut config = MqttConfig::default();
    config.username = Some(user.into());
    config.password = Some(password.into());
    let mqtt = Mqtt::new(&config, broker.clone()).unwrap();
    mqtt.session(
        user,
        topics.iter().map(|t| t.to_string()).collect(),
        end.clone(),
    )
}

/// The messages a session gets until one on `marker`: what was delivered before it.
async fn until_marker(
    session: &mut gateway::testing::mqtt::MqttSession,
    marker: &str,
) -> Vec<gateway::testing::mqtt::Message> {
    within(&format!("the marker on {marker}"), async {
        let mut before = Vec::new();
        loop {
            let message = session.messages.recv().await.expect("the session runs");
            if message.topic == marker {
                return before;
            }
            before.push(message);
        }
    })
    .await
}

/// A site on a real mosquitto with a password file and an ACL file, as a careful site's would
/// be: START and STOP through the fleet reach the right robot, and a gateway that is broken into
/// cannot pass for another (its state, its presence, its commands) nor read another's commands.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_on_mosquitto_with_acls_a_gateway_writes_only_its_own_subtree() {
    let Some(binary) = mosquitto_or_skip("the fleet on mosquitto with ACLs") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("fleet-acl");
    let passwords: Vec<(&str, String)> = ["fleet", "kitchen", "hall"]
        .into_iter()
        .map(|user| (user, random_password()))
        .collect();
    let password = |user: &str| {
        passwords
            .iter()
            .find(|(u, _)| *u == user)
            .map(|(_, p)| p.clone())
            .unwrap()
    };
    let mosquitto = Mosquitto::start_with(&binary, free_port(), |folder| {
        let users: Vec<(&str, &str)> = passwords.iter().map(|(u, p)| (*u, p.as_str())).collect();
        Mosquitto::password_file(&folder.join("passwd"), &users);
        std::fs::write(folder.join("acl"), SITE_ACL).unwrap();
        format!(
            "allow_anonymous false\npassword_file {}\nacl_file {}\n",
            folder.join("passwd").display(),
            folder.join("acl").display()
        )
    });
    let broker = mosquitto.address();
    let joined = |robot: &str, own: &Path| {
        let mut config = calm_config(own);
        config.mqtt.broker = Some(broker.to_string());
        config.mqtt.username = Some(robot.into());
        config.mqtt.password = Some(password(robot));
        config.site = Some(site(&dir, robot));
        config
    };
    let mut gateways = Vec::new();
    for robot in ["kitchen", "hall"] {
        let own = dir.join(robot);
        std::fs::create_dir_all(&own).unwrap();
        gateways.push(System::start(joined(robot, &own)).await.unwrap());
    }
    let (kitchen, hall) = (&gateways[0], &gateways[1]);

    // With PostgreSQL, the site's history goes through the ACLs too.
    let postgres = match postgres_or_skip("the site's history on mosquitto with ACLs") {
        Some(bin) => Some(Postgres::start(&bin).await),
        None => None,
    };
    let (fleet, web, olga) = fleet_with_an_operator(&dir, |config| {
        config.mqtt.broker = Some(broker.to_string());
        config.mqtt.username = Some("fleet".into());
        config.mqtt.password = Some(password("fleet"));
        config.fleet = postgres.as_ref().map(|postgres| FleetConfig {
            database: postgres.url(),
        });
    })
    .await;
    overview_until(&web, &olga, "both robots online through the ACLs", |o| {
        online(o, "kitchen") == Some(true) && online(o, "hall") == Some(true)
    })
    .await;
    wait_ready(kitchen).await;
    wait_ready(hall).await;

    // Someone with the kitchen's login tries to pass for the hall, and to listen to it.
    let end = tokio_util::sync::CancellationToken::new();
    let mut watcher = session_as(&broker, "fleet", &password("fleet"), &["ddr/home/#"], &end);
    let mut spy = session_as(
        &broker,
        "kitchen",
        &password("kitchen"),
        &[
            "ddr/home/hall/command",
            "ddr/home/hall/history",
            "ddr/home/hall/history-ack",
            "ddr/home/kitchen/command",
        ],
        &end,
    );
    let forger = session_as(&broker, "kitchen", &password("kitchen"), &[], &end);
    for session in [&watcher, &spy] {
        let mut subscribed = session.subscribed.clone();
        within("subscribed", subscribed.wait_for(|s| *s))
            .await
            .unwrap();
    }
    let mut connected = forger.connected.clone();
    within("the forger connected", connected.wait_for(|c| *c))
        .await
        .unwrap();
    let mut forged_state = serde_json::to_value(&hall.app.state().state).unwrap();
    forged_state["run"]["phase"] = "cleaning".into();
    forged_state["run"]["started_by"] = "mallory".into();
    let forged_state = serde_json::to_vec(&forged_state).unwrap();
    for (topic, payload, retain) in [
        ("ddr/home/hall/state", forged_state.clone(), true),
        ("ddr/home/hall/presence", b"offline".to_vec(), true),
        ("ddr/home/hall/command", b"{\"mallory\":1}".to_vec(), false),
        (
            "ddr/home/kitchen/command",
            b"{\"mallory\":2}".to_vec(),
            false,
        ),
        (
            "ddr/home/hall/history-ack",
            b"{\"mallory\":3}".to_vec(),
            false,
        ),
        (
            "ddr/home/kitchen/history-ack",
            b"{\"mallory\":4}".to_vec(),
            false,
        ),
    ] {
        assert!(forger.publisher.publish_reliably(topic, payload, retain));
    }
    // Its own subtree it may write: the marker after the forgeries, in the same order.
    assert!(forger
        .publisher
        .publish_reliably("ddr/home/kitchen/marker", "m", false));
    let seen = until_marker(&mut watcher, "ddr/home/kitchen/marker").await;
    for message in &seen {
        let text = String::from_utf8_lossy(&message.payload);
        assert!(
            !text.contains("mallory") && (!message.topic.contains("hall") || text != "offline"),
            "a forgery passed the ACL: {} {text}",
            message.topic
        );
    }
    let overview = overview_until(&web, &olga, "the hall as it is", |o| {
        online(o, "hall") == Some(true)
    })
    .await;
    let card = overview.robots.iter().find(|r| r.robot == "hall").unwrap();
    assert_eq!(card.phase, Some(Phase::Idle), "the hall's card is its own");

    // START for the hall reaches the hall, and the kitchen's login cannot read it; the kitchen's
    // own command, sent after, marks the end of what the spy could have seen.
    let started = web.post("/api/fleet/robots/hall/start", Some(&olga)).await;
    assert_eq!(started.status(), 202);
    wait_for(hall, "the hall cleaning", |s| {
        s.run.phase == Phase::Cleaning
    })
    .await;
    assert_eq!(kitchen.app.state().state.run.phase, Phase::Idle);
    let stopped = web
        .post("/api/fleet/robots/kitchen/stop", Some(&olga))
        .await;
    assert_eq!(
        error_code(stopped, 409).await.error,
        ErrorCode::NotRunning,
        "the kitchen answers through the ACLs too"
    );
    let seen = until_marker(&mut spy, "ddr/home/kitchen/command").await;
    assert!(
        seen.iter().all(|m| !m.topic.starts_with("ddr/home/hall/")),
        "the kitchen's login read the hall's command or history"
    );
    let stopped = web.post("/api/fleet/robots/hall/stop", Some(&olga)).await;
    assert_eq!(stopped.status(), 202);
    wait_ended(hall).await;
    // Each gateway's batches reach the fleet and its acknowledgements come back.
    if let Some(postgres) = &postgres {
        for robot in ["kitchen", "hall"] {
            let file = dir.join(robot).join(gateway::testing::history::FILE_NAME);
            let held = until_the_fleet_has_it_all(postgres, robot, &file).await;
            assert!(!held.events.is_empty(), "{robot}: {held:?}");
        }
    }

    end.cancel();
    drop(web);
    fleet.shutdown().await;
    for gateway in gateways {
        gateway.shutdown().await;
    }
}

/// A site on a three-node NATS cluster (MQTT with JetStream, streams on all three nodes): two
/// gateways and the fleet on the first node; the node is killed with SIGKILL; every connection
/// moves to the next node by itself, START and STOP still reach the right robot, and what was
/// retained on the dead node is still read from the others.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_on_a_nats_cluster_keeps_going_when_a_node_dies() {
    let Some(binary) = nats_or_skip("the fleet on a NATS cluster") else {
        return;
    };
    let _turn = my_turn().await;
    let dir = temp_dir("fleet-nats");
    let mut cluster = NatsCluster::start(&binary, &dir.join("nats")).await;
    let (first, failover) = cluster.starting_at(0);
    let on_cluster = |mut config: gateway::testing::config::Config| {
        config.mqtt.broker = Some(first.clone());
        config.mqtt.failover = failover.clone();
        config
    };
    let mut gateways = Vec::new();
    for robot in ["kitchen", "hall"] {
        let own = dir.join(robot);
        std::fs::create_dir_all(&own).unwrap();
        let mut config = on_cluster(calm_config(&own));
        config.site = Some(site(&dir, robot));
        gateways.push(System::start(config).await.unwrap());
    }
    let (kitchen, hall) = (&gateways[0], &gateways[1]);
    let (fleet, web, olga) = fleet_with_an_operator(&dir, |config| {
        config.mqtt.broker = Some(first.clone());
        config.mqtt.failover = failover.clone();
    })
    .await;
    overview_until(&web, &olga, "both robots online on the cluster", |o| {
        online(o, "kitchen") == Some(true) && online(o, "hall") == Some(true)
    })
    .await;
    wait_ready(kitchen).await;
    let started = web
        .post("/api/fleet/robots/kitchen/start", Some(&olga))
        .await;
    assert_eq!(started.status(), 202);
    wait_for(kitchen, "the kitchen cleaning", |s| {
        s.run.phase == Phase::Cleaning
    })
    .await;

    // A robot that is gone for good, retained on the first node only as it dies.
    let end = tokio_util::sync::CancellationToken::new();
    let retained = gateway::testing::mqtt::Mqtt::new(
        &gateway::testing::mqtt::MqttConfig::default(),
        cluster.address(0),
    )
    .unwrap()
    .session("attic", Vec::new(), end.clone());
    let mut acked = retained;
    let mut connected = acked.connected.clone();
    within("connected to the first node", connected.wait_for(|c| *c))
        .await
        .unwrap();
    assert!(acked
        .publisher
        .publish_reliably("ddr/home/attic/presence", "online", true));
    assert!(acked.acknowledged_by(1, PATIENCE).await);
    end.cancel();

    let killed_at = wall_ms();
    cluster.kill(0);
    // Every connection was on the dead node: the gateways' and the fleet's. Heard from again
    // after the kill means both ends are on another node.
    let heard = overview_until(&web, &olga, "both robots heard again after the kill", |o| {
        o.robots
            .iter()
            .filter(|r| r.robot != "attic" && r.seen_ms > killed_at && r.online)
            .count()
            == 2
    })
    .await;
    let back = heard
        .robots
        .iter()
        .map(|r| r.seen_ms.saturating_sub(killed_at))
        .max()
        .unwrap_or(0);
    eprintln!("both gateways heard through the cluster {back} ms after the node died");
    // The nodes left elect new leaders for the streams, and may drop clients meanwhile; the
    // clients come back by themselves.
    cluster.settled().await;
    eprintln!(
        "the cluster settled {} ms after the node died",
        wall_ms() - killed_at
    );
    overview_until(
        &web,
        &olga,
        "both robots online after the cluster settled",
        |o| online(o, "kitchen") == Some(true) && online(o, "hall") == Some(true),
    )
    .await;
    assert_eq!(hall.app.state().state.run.phase, Phase::Idle);
    // The kitchen's run may have ended by itself while its thermometer could not reach it (a
    // sensor that goes quiet stops a run): STOP is then answered `not running`, an answer all
    // the same. START and STOP of the hall, which stayed at its start-point, go through too.
    let stopped = post_until_answered(&web, "/api/fleet/robots/kitchen/stop", &olga).await;
    match stopped.status().as_u16() {
        202 => {}
        409 => assert_ne!(kitchen.app.state().state.run.phase, Phase::Cleaning),
        other => panic!("STOP through the nodes that are left: {other}"),
    }
    wait_ended(kitchen).await;
    wait_ready(hall).await;
    let started = post_until_answered(&web, "/api/fleet/robots/hall/start", &olga).await;
    assert_eq!(
        started.status(),
        202,
        "START through the nodes that are left"
    );
    wait_for(hall, "the hall cleaning", |s| {
        s.run.phase == Phase::Cleaning
    })
    .await;
    let stopped = post_until_answered(&web, "/api/fleet/robots/hall/stop", &olga).await;
    assert_eq!(
        stopped.status(),
        202,
        "STOP through the nodes that are left"
    );
    wait_ended(hall).await;

    // What the dead node took in is still retained on the others.
    let end = tokio_util::sync::CancellationToken::new();
    let mut reader = gateway::testing::mqtt::Mqtt::new(
        &gateway::testing::mqtt::MqttConfig::default(),
        cluster.address(2),
    )
    .unwrap()
    .session(
        "reader",
        vec!["ddr/home/attic/presence".into()],
        end.clone(),
    );
    let message = within(
        "the attic's retained presence from the third node",
        reader.messages.recv(),
    )
    .await
    .expect("a message");
    assert_eq!(&message.payload[..], b"online");
    end.cancel();

    drop(web);
    fleet.shutdown().await;
    for gateway in gateways {
        gateway.shutdown().await;
    }
}

fn wall_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

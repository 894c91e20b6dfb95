//! Home Assistant over MQTT discovery, read as Home Assistant would read it: the discovery
//! messages checked against the fields its MQTT `vacuum`, `sensor` and `binary_sensor`
//! integrations need, the state document they read their values from, START and STOP on the
//! command topic only where they are allowed, and the entities removed when the feature is
//! switched off, in an order Home Assistant takes quietly; each change as it happens; the
//! lamp's bridge health; a refused START told as an event; commands off on a broker that
//! starts taking anonymous clients after the gateway started.

use crate::support::mosquitto::{mosquitto_or_skip, Mosquitto};
use crate::support::*;
#[allow(unused_imports)]
use crate::support::{BridgeAnswer, FakeBridge};
use gateway::testing::homeassistant::HomeAssistantConfig;
use gateway::testing::serve::System;
use serde_json::Value;
use shared::state::{EndReason, Phase};
use std::collections::BTreeMap;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The vacuum states Home Assistant knows.
const VACUUM_STATES: [&str; 6] = ["cleaning", "docked", "paused", "idle", "returning", "error"];

/// The features an MQTT vacuum may list.
const VACUUM_FEATURES: [&str; 9] = [
    "start",
    "stop",
    "pause",
    "return_home",
    "status",
    "locate",
    "clean_spot",
    "fan_speed",
    "send_command",
];

fn enabled(commands: bool) -> HomeAssistantConfig {
    HomeAssistantConfig {
        enabled: true,
        commands,
        ..HomeAssistantConfig::default()
    }
}

/// Everything published under the discovery prefix and the gateway's topics, as it comes.
struct Listener {
    session: gateway::testing::mqtt::MqttSession,
    /// The last payload seen on each topic.
    seen: BTreeMap<String, Vec<u8>>,
    /// Every message, in the order it came.
    log: Vec<(String, Vec<u8>)>,
    _end: tokio_util::sync::DropGuard,
}

impl Listener {
    async fn connect(mqtt: &gateway::testing::mqtt::Mqtt) -> Listener {
        let end = CancellationToken::new();
        let mut session = mqtt.session(
            "test-homeassistant",
            vec!["homeassistant/#".into(), "ddr/homeassistant/#".into()],
            end.clone(),
        );
        let _ = within(
            "the listener subscribes",
            session.subscribed.wait_for(|s| *s),
        )
        .await;
        Listener {
            session,
            seen: BTreeMap::new(),
            log: Vec::new(),
            _end: end.drop_guard(),
        }
    }

    /// Reads messages until `done` holds for what has been seen.
    async fn until(&mut self, what: &str, done: impl Fn(&BTreeMap<String, Vec<u8>>) -> bool) {
        within(what, async {
            while !done(&self.seen) {
                let message = self
                    .session
                    .messages
                    .recv()
                    .await
                    .expect("the listener runs");
                self.log
                    .push((message.topic.clone(), message.payload.to_vec()));
                self.seen.insert(message.topic, message.payload.to_vec());
            }
        })
        .await;
    }

    fn json(&self, topic: &str) -> Value {
        let payload = self
            .seen
            .get(topic)
            .unwrap_or_else(|| panic!("nothing on {topic}"));
        serde_json::from_slice(payload).unwrap_or_else(|e| panic!("{topic}: {e}"))
    }

    /// The state documents seen, in order.
    fn states(&self) -> Vec<Value> {
        self.log
            .iter()
            .filter(|(topic, payload)| topic == STATE && !payload.is_empty())
            .map(|(_, payload)| serde_json::from_slice(payload).unwrap())
            .collect()
    }
}

/// Whether the last state document seen satisfies `wanted`.
fn state_is(seen: &BTreeMap<String, Vec<u8>>, wanted: impl Fn(&Value) -> bool) -> bool {
    seen.get(STATE)
        .and_then(|p| serde_json::from_slice::<Value>(p).ok())
        .is_some_and(|s| wanted(&s))
}

fn configs(seen: &BTreeMap<String, Vec<u8>>) -> usize {
    seen.iter()
        .filter(|(t, p)| t.starts_with("homeassistant/") && t.ends_with("/config") && !p.is_empty())
        .count()
}

const VACUUM: &str = "homeassistant/vacuum/ddr/vacuum/config";
const STATE: &str = "ddr/homeassistant/state";
const AVAILABILITY: &str = "ddr/homeassistant/availability";
const COMMAND: &str = "ddr/homeassistant/command";
const EVENT: &str = "ddr/homeassistant/event";

/// Checks every discovery message for what Home Assistant needs of it, and that each value
/// template names a field of the state document.
fn check_discovery(listener: &Listener) {
    let state = listener.json(STATE);
    let mut unique = std::collections::BTreeSet::new();
    for (topic, payload) in &listener.seen {
        if !(topic.starts_with("homeassistant/") && topic.ends_with("/config")) {
            continue;
        }
        let config: Value = serde_json::from_slice(payload).unwrap();
        let component = topic.split('/').nth(1).unwrap();
        for key in ["name", "unique_id", "state_topic"] {
            assert!(config[key].is_string(), "{topic} lacks {key}: {config}");
        }
        assert!(
            unique.insert(config["unique_id"].as_str().unwrap().to_owned()),
            "{topic}"
        );
        let own_topic = if component == "event" { EVENT } else { STATE };
        assert_eq!(config["state_topic"], own_topic, "{topic}");
        // Availability: the gateway's topic, alone or first of a list all must hold.
        match config.get("availability") {
            Some(list) => {
                let list = list.as_array().unwrap();
                assert_eq!(list[0]["topic"], AVAILABILITY, "{topic}");
                assert_eq!(config["availability_mode"], "all", "{topic}");
                for entry in list {
                    assert!(entry["topic"].is_string(), "{topic}: {entry}");
                    if let Some(template) = entry["value_template"].as_str() {
                        let field = template.split("value_json.").nth(1).unwrap();
                        let field = field.split_whitespace().next().unwrap();
                        assert!(
                            state.get(field).is_some(),
                            "{topic}: {field} not in {state}"
                        );
                    }
                }
                assert!(
                    config.get("availability_topic").is_none(),
                    "{topic}: one or the other"
                );
            }
            None => assert_eq!(config["availability_topic"], AVAILABILITY, "{topic}"),
        }
        let identifiers = config["device"]["identifiers"].as_array();
        assert!(
            identifiers.is_some_and(|ids| !ids.is_empty()),
            "{topic}: a device to group under"
        );
        let field = config["value_template"].as_str().map(|template| {
            template
                .trim_start_matches("{{ value_json.")
                .trim_end_matches(" }}")
                .to_owned()
        });
        if let Some(field) = &field {
            assert!(
                state.get(field).is_some(),
                "{topic}: {field} not in {state}"
            );
        }
        match component {
            "vacuum" => {
                let features = config["supported_features"].as_array().unwrap();
                for feature in features {
                    assert!(
                        VACUUM_FEATURES.contains(&feature.as_str().unwrap()),
                        "{feature}"
                    );
                }
                // null is Home Assistant's "unknown": before the robot has been seen.
                assert!(
                    state["state"].is_null()
                        || VACUUM_STATES.contains(&state["state"].as_str().unwrap()),
                    "{state}"
                );
            }
            "sensor" => {}
            "binary_sensor" => {
                let values = [config["payload_on"].clone(), config["payload_off"].clone()];
                let field = field.as_deref().unwrap();
                assert!(values.contains(&state[field]), "{config} vs {state}");
            }
            "event" => {
                let types = config["event_types"].as_array().unwrap();
                assert!(types.contains(&Value::from("start_refused")), "{config}");
            }
            other => panic!("unexpected component {other}"),
        }
        // Named once: "ddr Cleaner", `vacuum.ddr_vacuum`, not "ddr ddr".
        assert_eq!(config["device"]["name"], "ddr", "{topic}");
        assert!(
            !config["object_id"].as_str().unwrap().starts_with("ddr_ddr"),
            "{topic}"
        );
    }
    assert_eq!(
        unique.len(),
        ENTITIES,
        "a vacuum, four sensors, the bridge's health and the refusals"
    );
}

/// The entities the gateway announces.
const ENTITIES: usize = 7;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn discovery_matches_home_assistant_s_schemas_and_start_stop_work_on_an_authenticated_broker()
{
    let _turn = my_turn().await;
    let dir = temp_dir("homeassistant");
    let mut config = calm_config(&dir);
    config.homeassistant = enabled(true);
    let system = System::start(config).await.expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    listener
        .until("discovery, availability and the state", |seen| {
            configs(seen) == ENTITIES
                && seen.get(AVAILABILITY).is_some_and(|p| p == b"online")
                && seen.contains_key(STATE)
        })
        .await;
    check_discovery(&listener);
    // The embedded broker refuses anonymous clients: commands are on.
    let vacuum = listener.json(VACUUM);
    listener
        .until("the vacuum docked", |seen| {
            state_is(seen, |s| s["state"] == "docked")
        })
        .await;
    let before_docked: Vec<_> = listener
        .states()
        .into_iter()
        .map(|s| s["state"].clone())
        .collect();
    assert!(
        !before_docked.contains(&Value::from("idle")),
        "not idle for a moment before docked: {before_docked:?}"
    );
    assert_eq!(vacuum["command_topic"], COMMAND);
    assert_eq!(vacuum["payload_start"], "start");
    assert_eq!(vacuum["payload_stop"], "stop");

    wait_ready(&system).await;
    let publisher = Publisher::connect(&system).await;
    // Anything but start or stop is no command (R-NoManual).
    publisher.publish(COMMAND, "return_to_base");
    publisher.publish(COMMAND, "start");
    let state = wait_for(&system, "the run Home Assistant started", |s| {
        s.run.phase == Phase::Cleaning
    })
    .await;
    assert_eq!(state.run.started_by.as_deref(), Some("homeassistant"));
    listener
        .until("the vacuum cleaning", |seen| {
            state_is(seen, |s| s["state"] == "cleaning")
        })
        .await;
    assert_eq!(
        listener.json(STATE)["last_outcome"],
        "none yet",
        "not \"cleaning\""
    );
    publisher.publish(COMMAND, "stop");
    let state = wait_ended(&system).await;
    assert_eq!(
        state.run.reason,
        Some(EndReason::Stopped {
            by: "homeassistant".into()
        })
    );
    listener
        .until("the run's end", |seen| {
            state_is(seen, |s| s["last_outcome"] == "stopped by homeassistant")
        })
        .await;

    // Too hot: START is refused, and Home Assistant is told why.
    publisher.publish("ddr/sensors/thermometer", "30");
    wait_for(&system, "30 °C", |s| {
        s.conditions.temperature == Some(30.0)
    })
    .await;
    publisher.publish(COMMAND, "start");
    listener
        .until("the refusal", |seen| seen.contains_key(EVENT))
        .await;
    let event = listener.json(EVENT);
    assert_eq!(event["event_type"], "start_refused", "{event}");
    let reason = event["reason"].as_str().unwrap();
    assert!(reason.contains("too hot"), "{reason}");
    assert!(!reason.contains("START refused"), "said once: {reason}");
    assert_eq!(system.app.state().state.run.phase, Phase::Ended);

    // The gateway leaves: it says so, before the last will would.
    system.shutdown().await;
    listener
        .until("offline", |seen| {
            seen.get(AVAILABILITY).is_some_and(|p| p == b"offline")
        })
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_stay_off_on_a_broker_that_takes_anyone_and_switching_off_removes_the_entities() {
    let Some(binary) = mosquitto_or_skip("this test") else {
        return;
    };
    let _turn = my_turn().await;
    let mosquitto = Mosquitto::start(&binary, free_port());
    let dir = temp_dir("homeassistant-mosquitto");
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(format!("mqtt://127.0.0.1:{}", mosquitto.port));
    config.homeassistant = enabled(true);
    let system = System::start(config.clone())
        .await
        .expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    listener
        .until("discovery and the state", |seen| {
            configs(seen) == ENTITIES && seen.contains_key(STATE)
        })
        .await;
    check_discovery(&listener);
    // mosquitto here allows anonymous clients: whoever could publish would drive the robot.
    let vacuum = listener.json(VACUUM);
    assert!(vacuum.get("command_topic").is_none(), "{vacuum}");
    assert_eq!(vacuum["supported_features"], serde_json::json!(["status"]));
    wait_ready(&system).await;
    let publisher = Publisher::connect(&system).await;
    publisher.publish(COMMAND, "start");
    // Published after the command on the same connection: by the time the gateway has the
    // new temperature, it would have had the command too.
    publisher.publish("ddr/sensors/thermometer", "19.5");
    wait_for(&system, "the new temperature", |s| {
        s.conditions.temperature == Some(19.5)
    })
    .await;
    let state = system.app.state().state.clone();
    assert_eq!(
        state.run.phase,
        Phase::Idle,
        "no run from an unauthenticated command"
    );
    system.shutdown().await;

    // Switched off: every entity is removed (an empty retained message on its topic).
    config.homeassistant.enabled = false;
    let system = System::start(config)
        .await
        .expect("the system starts again");
    listener
        .until("the entities removed", |seen| {
            configs(seen) == 0 && seen.get(STATE).is_some_and(Vec::is_empty)
        })
        .await;
    check_removal_order(&listener);
    system.shutdown().await;
    // A new Home Assistant finds nothing retained: the broker sends what it retains right
    // after the subscription, so anything before a marker published afterwards would show.
    let mqtt = gateway::testing::mqtt::Mqtt::new(
        &gateway::testing::mqtt::MqttConfig::default(),
        mosquitto.address(),
    )
    .unwrap();
    let mut fresh = Listener::connect(&mqtt).await;
    let marker = "ddr/homeassistant/marker";
    let end = CancellationToken::new();
    let mut marking = mqtt.session("test-marker", Vec::new(), end.clone());
    let _ = within("the marker connects", marking.connected.wait_for(|c| *c)).await;
    assert!(marking.publisher.publish_reliably(marker, "after", false));
    fresh
        .until("the marker", |seen| seen.contains_key(marker))
        .await;
    let retained: Vec<_> = fresh.seen.keys().filter(|t| *t != marker).collect();
    assert!(
        retained.is_empty(),
        "retained for a new Home Assistant: {retained:?}"
    );
    end.cancel();
}

/// The removal as Home Assistant takes it quietly: "offline" first, then every discovery
/// topic emptied, and only then the retained state emptied (an entity that still existed
/// would read an empty document and log errors).
fn check_removal_order(listener: &Listener) {
    let log = &listener.log;
    type Wanted<'a> = &'a dyn Fn(&(String, Vec<u8>)) -> bool;
    let last = |wanted: Wanted| log.iter().rposition(wanted);
    let first = |wanted: Wanted| log.iter().position(wanted);
    let removal = |(t, p): &(String, Vec<u8>)| {
        t.starts_with("homeassistant/") && t.ends_with("/config") && p.is_empty()
    };
    let offline = last(&|(t, p)| t == AVAILABILITY && p == b"offline").expect("offline said");
    let first_removal = first(&removal).expect("the entities removed");
    let last_removal = last(&removal).unwrap();
    let state_emptied = last(&|(t, p)| t == STATE && p.is_empty()).expect("the state emptied");
    assert!(offline < first_removal, "offline before the entities go");
    assert!(
        last_removal < state_emptied,
        "every entity gone before its state is emptied"
    );
    let removed = log.iter().filter(|m| removal(m)).count();
    assert_eq!(removed, ENTITIES, "each entity removed once");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn switching_off_removes_the_entities_in_an_order_home_assistant_takes_quietly() {
    let _turn = my_turn().await;
    let broker = gateway::testing::mqtt::start_embedded_broker(([127, 0, 0, 1], 0).into(), None)
        .await
        .unwrap();
    let dir = temp_dir("homeassistant-off");
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(format!("mqtt://{}", broker.local_addr()));
    config.homeassistant = enabled(false);
    let system = System::start(config.clone())
        .await
        .expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    listener
        .until("discovery and the state", |seen| {
            configs(seen) == ENTITIES && seen.contains_key(STATE)
        })
        .await;
    system.shutdown().await;
    config.homeassistant.enabled = false;
    let system = System::start(config)
        .await
        .expect("the system starts again");
    listener
        .until("the entities removed", |seen| {
            configs(seen) == 0 && seen.get(STATE).is_some_and(Vec::is_empty)
        })
        .await;
    check_removal_order(&listener);
    system.shutdown().await;
}

/// Every change of the document goes out as it happens: Home Assistant sees the lamp go on
/// and off as often as the gateway switches it, not a sample every half second.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_lamp_change_reaches_home_assistant_as_it_happens() {
    let _turn = my_turn().await;
    let dir = temp_dir("homeassistant-changes");
    let mut config = calm_config(&dir);
    config.homeassistant = enabled(false);
    let system = System::start(config).await.expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    listener
        .until("the state", |seen| seen.contains_key(STATE))
        .await;
    wait_ready(&system).await;
    let (mut updates, _) = system.app.subscribe();
    system.app.start("ada").await.unwrap();
    // The gateway's own lamp changes, six of them, then STOP; read while Home Assistant's
    // view is read, so neither queue overflows.
    let app = system.app.clone();
    let switching = async move {
        let mut switched = Vec::new();
        loop {
            let stamped = updates.recv().await.unwrap();
            match &stamped.update {
                shared::state::Update::Lamp { on } => {
                    switched.push(*on);
                    if switched.len() == 6 {
                        app.stop("ada").await.unwrap();
                    }
                }
                shared::state::Update::Run { run } if run.phase == Phase::Ended => break,
                _ => {}
            }
        }
        switched
    };
    let watching = async {
        let mut cleaning = false;
        loop {
            let message = listener.session.messages.recv().await.unwrap();
            listener
                .log
                .push((message.topic.clone(), message.payload.to_vec()));
            if message.topic == STATE && !message.payload.is_empty() {
                let state: Value = serde_json::from_slice(&message.payload).unwrap();
                cleaning |= state["state"] == "cleaning";
                if cleaning && state["state"] != "cleaning" && state["lamp"] == "OFF" {
                    break;
                }
            }
        }
    };
    let (switched, ()) = within("six lamp changes seen both ways", async {
        tokio::join!(switching, watching)
    })
    .await;
    let seen: Vec<bool> = listener
        .states()
        .iter()
        .skip_while(|s| s["state"] != "cleaning")
        .map(|s| s["lamp"] == "ON")
        .collect::<Vec<_>>()
        .dedup_by_key_vec();
    let wanted: Vec<bool> = switched.dedup_by_key_vec();
    assert_eq!(
        seen.iter().filter(|on| **on).count(),
        wanted.iter().filter(|on| **on).count(),
        "Home Assistant saw the lamp on as often as it was: {seen:?} vs {wanted:?}"
    );
    system.shutdown().await;
}

/// Consecutive repeats dropped.
trait Dedup {
    fn dedup_by_key_vec(self) -> Self;
}

impl Dedup for Vec<bool> {
    fn dedup_by_key_vec(mut self) -> Self {
        self.dedup();
        self
    }
}

/// The lamp shown is what the bridge does: while the bridge refuses connections the lamp is
/// unavailable and the bridge's problem sensor is on, with the error; back, both clear.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_lamp_is_unavailable_and_a_problem_while_its_bridge_is_down() {
    let _turn = my_turn().await;
    let dir = temp_dir("homeassistant-bridge");
    let mut bridge = FakeBridge::start(
        BridgeAnswer::Success,
        gateway::testing::clock::Clock::scaled(crate::support::SCALE).unwrap(),
    )
    .await;
    let mut config = calm_config(&dir);
    config.homeassistant = enabled(false);
    config.lamp.hue = Some(gateway::testing::lamp::HueConfig {
        bridge: bridge.url(),
        user: "u".into(),
        lights: vec!["1".into()],
        timeout_ms: 300,
        ..gateway::testing::lamp::HueConfig::default()
    });
    let system = System::start(config).await.expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    bridge.go_down().await;
    wait_ready(&system).await;
    system.app.start("ada").await.unwrap();
    listener
        .until("the bridge's problem", |seen| {
            state_is(seen, |s| {
                s["lamp_problem"] == "ON" && s["lamp_reachable"] == false
            })
        })
        .await;
    let error = listener.json(STATE)["lamp_error"].clone();
    assert!(
        error.as_str().is_some_and(|e| e.contains("refused")),
        "{error}"
    );
    bridge.come_back().await;
    listener
        .until("the bridge answering again", |seen| {
            state_is(seen, |s| {
                s["lamp_problem"] == "OFF" && s["lamp_reachable"] == true
            })
        })
        .await;
    system.app.stop("ada").await.ok();
    system.shutdown().await;
}

/// Commands are on while the broker requires a login; when it comes back taking anyone (a
/// restart with another configuration), they are off: the vacuum offers none, and an
/// anonymous `start` does nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_turn_off_when_the_broker_starts_taking_anonymous_clients() {
    let _turn = my_turn().await;
    let credentials = gateway::testing::mqtt::Credentials {
        username: "ddr".into(),
        password: "a-broker-password-1".into(),
    };
    let port = free_port();
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let broker = gateway::testing::mqtt::start_embedded_broker(addr, Some(&credentials))
        .await
        .unwrap();
    let dir = temp_dir("homeassistant-reprobe");
    let mut config = calm_config(&dir);
    config.mqtt.broker = Some(format!("mqtt://{addr}"));
    config.mqtt.username = Some(credentials.username.clone());
    config.mqtt.password = Some(credentials.password.clone());
    config.homeassistant = enabled(true);
    let system = System::start(config).await.expect("the system starts");
    let mut listener = Listener::connect(&system.mqtt).await;
    listener
        .until("the vacuum with commands", |seen| {
            seen.get(VACUUM)
                .and_then(|p| serde_json::from_slice::<Value>(p).ok())
                .is_some_and(|v| v["command_topic"] == COMMAND)
        })
        .await;

    // The broker restarts taking anyone.
    crate::support::devices::stop_broker(broker).await;
    let _anonymous = gateway::testing::mqtt::start_embedded_broker(addr, None)
        .await
        .unwrap();
    listener
        .until("the vacuum without commands", |seen| {
            seen.get(VACUUM)
                .and_then(|p| serde_json::from_slice::<Value>(p).ok())
                .is_some_and(|v| v.get("command_topic").is_none())
        })
        .await;
    wait_ready(&system).await;
    let anonymous = gateway::testing::mqtt::Mqtt::new(
        &gateway::testing::mqtt::MqttConfig::default(),
        gateway::testing::mqtt::BrokerAddress::tcp(addr),
    )
    .unwrap();
    let end = CancellationToken::new();
    let mut session = anonymous.session("test-anonymous", Vec::new(), end.clone());
    let _ = within(
        "the anonymous client connects",
        session.connected.wait_for(|c| *c),
    )
    .await;
    // Each round publishes the command, then a temperature, on one connection: by the time the
    // gateway has the temperature, it would have had the command too. The gateway's sensor
    // session may still be subscribing again after the restart, so the round repeats until
    // the temperature arrives.
    let mut watch = system.app.watch();
    within("the new temperature", async {
        loop {
            assert!(session.publisher.publish_reliably(COMMAND, "start", false));
            assert!(session
                .publisher
                .publish_reliably("ddr/sensors/thermometer", "19.5", false));
            let arrived = tokio::time::timeout(
                Duration::from_millis(500),
                watch.wait_for(|p| p.state.conditions.temperature == Some(19.5)),
            )
            .await;
            if arrived.is_ok() {
                break;
            }
        }
    })
    .await;
    assert_eq!(
        system.app.state().state.run.phase,
        Phase::Idle,
        "no run from an anonymous command"
    );
    end.cancel();
    system.shutdown().await;
}

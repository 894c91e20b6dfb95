//! Home Assistant over MQTT discovery, read as Home Assistant would read it: the discovery
//! messages checked against the fields its MQTT `vacuum`, `sensor` and `binary_sensor`
//! integrations need, the state document they read their values from, START and STOP on the
//! command topic only where they are allowed, and the entities removed when the feature is
//! switched off.

use crate::support::mosquitto::{mosquitto_or_skip, Mosquitto};
use crate::support::*;
use gateway::homeassistant::HomeAssistantConfig;
use gateway::serve::System;
use serde_json::Value;
use shared::state::{EndReason, Phase};
use std::collections::BTreeMap;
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
    session: gateway::mqtt::MqttSession,
    /// The last payload seen on each topic.
    seen: BTreeMap<String, Vec<u8>>,
    _end: tokio_util::sync::DropGuard,
}

impl Listener {
    async fn connect(mqtt: &gateway::mqtt::Mqtt) -> Listener {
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
        for key in ["name", "unique_id", "state_topic", "availability_topic"] {
            assert!(config[key].is_string(), "{topic} lacks {key}: {config}");
        }
        assert!(
            unique.insert(config["unique_id"].as_str().unwrap().to_owned()),
            "{topic}"
        );
        assert_eq!(config["state_topic"], STATE, "{topic}");
        assert_eq!(config["availability_topic"], AVAILABILITY, "{topic}");
        let identifiers = config["device"]["identifiers"].as_array();
        assert!(
            identifiers.is_some_and(|ids| !ids.is_empty()),
            "{topic}: a device to group under"
        );
        if let Some(template) = config["value_template"].as_str() {
            let field = template
                .trim_start_matches("{{ value_json.")
                .trim_end_matches(" }}");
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
                assert!(
                    VACUUM_STATES.contains(&state["state"].as_str().unwrap()),
                    "{state}"
                );
            }
            "sensor" => {}
            "binary_sensor" => {
                let values = [config["payload_on"].clone(), config["payload_off"].clone()];
                assert!(values.contains(&state["lamp"]), "{config} vs {state}");
            }
            other => panic!("unexpected component {other}"),
        }
    }
    assert_eq!(unique.len(), 5, "a vacuum and four sensors");
}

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
            configs(seen) == 5
                && seen.get(AVAILABILITY).is_some_and(|p| p == b"online")
                && seen.contains_key(STATE)
        })
        .await;
    check_discovery(&listener);
    // The embedded broker refuses anonymous clients: commands are on.
    let vacuum = listener.json(VACUUM);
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
            seen.get(STATE)
                .and_then(|p| serde_json::from_slice::<Value>(p).ok())
                .is_some_and(|s| s["state"] == "cleaning")
        })
        .await;
    publisher.publish(COMMAND, "stop");
    let state = wait_ended(&system).await;
    assert_eq!(
        state.run.reason,
        Some(EndReason::Stopped {
            by: "homeassistant".into()
        })
    );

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
            configs(seen) == 5 && seen.contains_key(STATE)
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
        .until("the entities removed", |seen| configs(seen) == 0)
        .await;
    system.shutdown().await;
    // A new Home Assistant finds nothing retained: the broker sends what it retains right
    // after the subscription, so anything before a marker published afterwards would show.
    let mqtt = gateway::mqtt::Mqtt::new(&gateway::mqtt::MqttConfig::default(), mosquitto.address())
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

//! What is published to Home Assistant, as pure functions of the configuration and the state:
//! the discovery messages, the state document (with the little [`Memory`] it needs), the
//! refusal events, and the commands it may send.

use super::config::HomeAssistantConfig;
use serde_json::{json, Value};
use shared::state::{EndReason, Phase, State};

/// What Home Assistant may send on the command topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum HaCommand {
    Start,
    Stop,
}

/// The user name runs started or stopped from Home Assistant are recorded under.
pub(crate) const STARTER: &str = "homeassistant";

/// A command payload, or `None` for anything else (logged and dropped by the caller).
pub(crate) fn command(payload: &[u8]) -> Option<HaCommand> {
    match payload {
        b"start" => Some(HaCommand::Start),
        b"stop" => Some(HaCommand::Stop),
        _ => None,
    }
}

/// The entities: (component, object id, configuration).
fn entities(
    config: &HomeAssistantConfig,
    commands: bool,
    version: &str,
) -> Vec<(&'static str, &'static str, Value)> {
    let node = &config.node_id;
    let topics = config.topics();
    // The default node is just "ddr": "ddr ddr Cleaner" and `vacuum.ddr_ddr_vacuum` say it twice.
    // The unique ids keep the node whatever it is, so entities stay the same ones.
    let (name, object_prefix) = if node == "ddr" {
        ("ddr".to_owned(), "ddr".to_owned())
    } else {
        (format!("ddr {node}"), format!("ddr_{node}"))
    };
    let device = json!({
        "identifiers": [format!("ddr_{node}")],
        "name": name,
        "manufacturer": "ddr",
        "model": "cleaning robot gateway",
        "sw_version": version,
    });
    let common = |object: &str, name: &str| {
        json!({
            "name": name,
            "unique_id": format!("ddr_{node}_{object}"),
            "object_id": format!("{object_prefix}_{object}"),
            "state_topic": topics.state,
            "availability_topic": topics.availability,
            "payload_available": "online",
            "payload_not_available": "offline",
            "device": device,
        })
    };
    let mut vacuum = common("vacuum", "Cleaner");
    vacuum["schema"] = json!("state");
    vacuum["json_attributes_topic"] = json!(topics.state);
    vacuum["json_attributes_template"] = json!(
        "{{ {'reason': value_json.reason, 'tiles_cleaned': value_json.tiles_cleaned} | tojson }}"
    );
    if commands {
        vacuum["command_topic"] = json!(topics.command);
        vacuum["payload_start"] = json!("start");
        vacuum["payload_stop"] = json!("stop");
        vacuum["supported_features"] = json!(["start", "stop", "status"]);
    } else {
        vacuum["supported_features"] = json!(["status"]);
    }
    let mut temperature = common("temperature", "Temperature");
    temperature["device_class"] = json!("temperature");
    temperature["state_class"] = json!("measurement");
    temperature["unit_of_measurement"] = json!("°C");
    temperature["value_template"] = json!("{{ value_json.temperature }}");
    let mut progress = common("progress", "Progress");
    progress["unit_of_measurement"] = json!("%");
    progress["icon"] = json!("mdi:progress-check");
    progress["value_template"] = json!("{{ value_json.progress }}");
    let mut outcome = common("last_outcome", "Last run");
    outcome["icon"] = json!("mdi:flag-checkered");
    outcome["value_template"] = json!("{{ value_json.last_outcome }}");
    let mut lamp = common("lamp", "Lamp");
    lamp["device_class"] = json!("light");
    lamp["payload_on"] = json!("ON");
    lamp["payload_off"] = json!("OFF");
    lamp["value_template"] = json!("{{ value_json.lamp }}");
    // What the blinker wants is the lamp only while the bridge does it: unavailable otherwise.
    if let Some(object) = lamp.as_object_mut() {
        object.remove("availability_topic");
        object.remove("payload_available");
        object.remove("payload_not_available");
    }
    lamp["availability_mode"] = json!("all");
    lamp["availability"] = json!([
        {
            "topic": topics.availability,
            "payload_available": "online",
            "payload_not_available": "offline",
        },
        {
            "topic": topics.state,
            "value_template": "{{ 'online' if value_json.lamp_reachable else 'offline' }}",
            "payload_available": "online",
            "payload_not_available": "offline",
        },
    ]);
    let mut bridge = common("lamp_problem", "Lamp bridge");
    bridge["device_class"] = json!("problem");
    bridge["entity_category"] = json!("diagnostic");
    bridge["payload_on"] = json!("ON");
    bridge["payload_off"] = json!("OFF");
    bridge["value_template"] = json!("{{ value_json.lamp_problem }}");
    bridge["json_attributes_topic"] = json!(topics.state);
    bridge["json_attributes_template"] = json!("{{ {'error': value_json.lamp_error} | tojson }}");
    let mut refused = common("refused", "Command refused");
    if let Some(object) = refused.as_object_mut() {
        object.remove("state_topic");
    }
    refused["state_topic"] = json!(topics.event);
    refused["event_types"] = json!([START_REFUSED, STOP_REFUSED]);
    refused["icon"] = json!("mdi:alert-circle-outline");
    vec![
        ("vacuum", "vacuum", vacuum),
        ("sensor", "temperature", temperature),
        ("sensor", "progress", progress),
        ("sensor", "last_outcome", outcome),
        ("binary_sensor", "lamp", lamp),
        ("binary_sensor", "lamp_problem", bridge),
        ("event", "refused", refused),
    ]
}

/// The discovery messages, (topic, payload), to publish retained: one per entity, under
/// `<prefix>/<component>/<node_id>/<object>/config`.
pub(crate) fn discovery(
    config: &HomeAssistantConfig,
    commands: bool,
    version: &str,
) -> Vec<(String, String)> {
    entities(config, commands, version)
        .into_iter()
        .map(|(component, object, payload)| {
            (config_topic(config, component, object), payload.to_string())
        })
        .collect()
}

/// Every discovery topic, for the empty retained messages that remove the entities.
pub(crate) fn discovery_topics(config: &HomeAssistantConfig) -> Vec<String> {
    entities(config, false, "")
        .into_iter()
        .map(|(component, object, _)| config_topic(config, component, object))
        .collect()
}

fn config_topic(config: &HomeAssistantConfig, component: &str, object: &str) -> String {
    format!(
        "{}/{component}/{}/{object}/config",
        config.discovery_prefix, config.node_id
    )
}

/// The vacuum's state in Home Assistant's words. The start-point is where the robot waits for
/// the next run, the nearest thing it has to a dock; a run that ended because something went
/// wrong (not a user, the sensors' conditions or the gateway's own shutdown) is an error
/// until the next one starts.
/// `None` (Home Assistant's "unknown") before the robot has been seen anywhere since the
/// gateway started: it is not idle elsewhere, the gateway just does not know yet.
fn vacuum_state(state: &State, memory: &Memory) -> Option<&'static str> {
    Some(match state.run.phase {
        Phase::Cleaning => "cleaning",
        Phase::Ended if is_fault(state.run.reason.as_ref()) => "error",
        Phase::Idle | Phase::Ended if state.conditions.at_start => "docked",
        Phase::Idle if !memory.located => return None,
        Phase::Idle | Phase::Ended => "idle",
    })
}

fn is_fault(reason: Option<&EndReason>) -> bool {
    matches!(
        reason,
        Some(
            EndReason::NotConfirmed
                | EndReason::SensorLost { .. }
                | EndReason::EndUnreachable
                | EndReason::RobotLinkLost { .. }
                | EndReason::RobotNotMoving
        )
    )
}

/// What the state document needs that one [`State`] does not say. [`Memory::observe`] each
/// state before [`status`].
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Memory {
    /// How the last run that ended ended, in words.
    last_outcome: Option<String>,
    /// The highest progress of the run going or last ended, in percent.
    run_progress: u64,
    /// Whether the last state seen was of a run going.
    cleaning: bool,
    /// Whether the robot has been at the start-point, or run, since the gateway started.
    located: bool,
}

impl Memory {
    pub(crate) fn observe(&mut self, state: &State) {
        let now = progress(state);
        let cleaning = state.run.phase == Phase::Cleaning;
        if cleaning && !self.cleaning {
            self.run_progress = now;
        }
        if state.run.phase != Phase::Idle {
            self.run_progress = self.run_progress.max(now);
        }
        self.cleaning = cleaning;
        if let (Phase::Ended, Some(reason)) = (state.run.phase, &state.run.reason) {
            self.last_outcome = Some(reason.to_string());
        }
        self.located |= state.conditions.at_start || state.run.phase != Phase::Idle;
    }
}

/// Cleaned of reachable so far, in percent.
fn progress(state: &State) -> u64 {
    let (cleaned, reachable) = state.progress();
    let percent = (100 * cleaned).checked_div(reachable).unwrap_or(0).min(100);
    u64::try_from(percent).unwrap_or(100)
}

/// The one JSON document every entity reads its value from. The progress of a run never goes
/// back (the map's last changes as a run ends can add reachable tiles); "Last run" is the last
/// run that ended, also while the next one goes.
pub(crate) fn status(state: &State, memory: &Memory) -> Value {
    let (cleaned, _) = state.progress();
    let progress = match state.run.phase {
        Phase::Idle => progress(state),
        Phase::Cleaning | Phase::Ended => memory.run_progress.max(progress(state)),
    };
    let last_outcome = memory.last_outcome.as_deref().unwrap_or("none yet");
    let health = state.lamp_health.as_ref();
    let lamp_error = health.filter(|h| !h.ok).and_then(|h| h.last_error.clone());
    json!({
        "state": vacuum_state(state, memory),
        "temperature": state.conditions.temperature,
        "progress": progress,
        "tiles_cleaned": cleaned,
        "last_outcome": last_outcome,
        "reason": state.run.reason.as_ref().map(ToString::to_string),
        "lamp": if state.lamp_on { "ON" } else { "OFF" },
        "lamp_reachable": lamp_error.is_none(),
        "lamp_problem": if lamp_error.is_some() { "ON" } else { "OFF" },
        "lamp_error": lamp_error,
    })
}

/// The event types of the `event` entity.
pub(crate) const START_REFUSED: &str = "start_refused";
pub(crate) const STOP_REFUSED: &str = "stop_refused";

/// The event that tells Home Assistant a command was refused, and why.
pub(crate) fn refusal_event(event_type: &str, reason: &str) -> Value {
    json!({ "event_type": event_type, "reason": reason })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_no_manual_only_start_and_stop_are_commands() {
        assert_eq!(command(b"start"), Some(HaCommand::Start));
        assert_eq!(command(b"stop"), Some(HaCommand::Stop));
        for other in [&b"return_to_base"[..], b"locate", b"START", b"", b"start "] {
            assert_eq!(command(other), None, "{other:?}");
        }
    }

    fn state() -> State {
        let settings = shared::state::Settings {
            width: 2,
            height: 2,
            max_temperature: 30.0,
            window_start: "08:00".parse().unwrap(),
            window_end: "20:00".parse().unwrap(),
            sonar_distance: 1,
            lamp_period_ms: 500,
            start_sonar: "sonar1".into(),
            virtual_clock: true,
            virtual_thermometer: true,
        };
        State::idle(shared::TileMap::new(2, 2).unwrap(), settings)
    }

    /// The document after `memory` has seen `state`, as the task does.
    fn seen(state: &State, memory: &mut Memory) -> Value {
        memory.observe(state);
        status(state, memory)
    }

    #[test]
    fn the_vacuum_is_docked_on_the_start_cleaning_in_a_run_and_in_error_after_a_fault() {
        let mut s = state();
        let mut m = Memory::default();
        assert_eq!(
            seen(&s, &mut m)["state"],
            Value::Null,
            "unknown until the robot is seen: not idle for a moment before docked"
        );
        assert_eq!(seen(&s, &mut m)["last_outcome"], "none yet");
        s.conditions.at_start = true;
        s.conditions.temperature = Some(21.5);
        assert_eq!(seen(&s, &mut m)["state"], "docked");
        assert_eq!(seen(&s, &mut m)["temperature"], 21.5);
        s.run.phase = Phase::Cleaning;
        s.lamp_on = true;
        s.map.set(shared::Pos::new(0, 0), shared::Tile::Cleaned);
        let now = seen(&s, &mut m);
        assert_eq!(now["state"], "cleaning");
        assert_eq!(now["lamp"], "ON");
        assert_eq!(now["progress"], 25, "one of four tiles");
        s.run.phase = Phase::Ended;
        s.conditions.at_start = false;
        s.run.reason = Some(EndReason::RobotLinkLost {
            reason: "reset".into(),
        });
        let now = seen(&s, &mut m);
        assert_eq!(now["state"], "error");
        assert_eq!(now["reason"], "robot link lost: reset");
        // A user's STOP or the sensors' conditions are no fault.
        s.run.reason = Some(EndReason::Stopped { by: "olga".into() });
        assert_eq!(seen(&s, &mut m)["state"], "idle");
        assert_eq!(seen(&s, &mut m)["last_outcome"], "stopped by olga");
    }

    #[test]
    fn last_run_is_the_last_ended_run_also_during_the_next() {
        let mut s = state();
        let mut m = Memory::default();
        s.run.phase = Phase::Cleaning;
        assert_eq!(
            seen(&s, &mut m)["last_outcome"],
            "none yet",
            "not \"cleaning\""
        );
        s.run.phase = Phase::Ended;
        s.run.reason = Some(EndReason::Stopped { by: "olga".into() });
        assert_eq!(seen(&s, &mut m)["last_outcome"], "stopped by olga");
        s.run.phase = Phase::Cleaning;
        s.run.reason = None;
        assert_eq!(seen(&s, &mut m)["last_outcome"], "stopped by olga");
    }

    #[test]
    fn progress_never_goes_back_within_a_run() {
        let mut s = state();
        let mut m = Memory::default();
        s.run.phase = Phase::Cleaning;
        for pos in [(0, 0), (1, 0), (0, 1)] {
            s.map
                .set(shared::Pos::new(pos.0, pos.1), shared::Tile::Cleaned);
        }
        s.map.set(shared::Pos::new(1, 1), shared::Tile::Obstacle);
        assert_eq!(
            seen(&s, &mut m)["progress"],
            100,
            "three of three reachable"
        );
        // As the run ends the last tile turns out free again: four reachable.
        s.map.set(shared::Pos::new(1, 1), shared::Tile::Uncleaned);
        s.run.phase = Phase::Ended;
        s.run.reason = Some(EndReason::Stopped { by: "olga".into() });
        assert_eq!(seen(&s, &mut m)["progress"], 100);
        // The next run starts from its own progress.
        s.run.phase = Phase::Cleaning;
        s.run.reason = None;
        assert_eq!(seen(&s, &mut m)["progress"], 75);
    }

    #[test]
    fn the_lamp_is_unavailable_and_a_problem_while_the_bridge_fails() {
        let mut s = state();
        let mut m = Memory::default();
        let now = seen(&s, &mut m);
        assert_eq!(
            now["lamp_reachable"], true,
            "the mock lamp has no bridge to fail"
        );
        assert_eq!(now["lamp_problem"], "OFF");
        s.lamp_health = Some(shared::state::LampHealth {
            bridge: "http://10.0.0.2".into(),
            ok: false,
            last_error: Some("connection refused".into()),
            ..Default::default()
        });
        s.lamp_on = true;
        let now = seen(&s, &mut m);
        assert_eq!(now["lamp_reachable"], false);
        assert_eq!(now["lamp_problem"], "ON");
        assert_eq!(now["lamp_error"], "connection refused");
        s.lamp_health = Some(shared::state::LampHealth {
            ok: true,
            ..s.lamp_health.clone().unwrap()
        });
        let now = seen(&s, &mut m);
        assert_eq!(now["lamp_reachable"], true);
        assert_eq!(now["lamp_problem"], "OFF");
    }

    #[test]
    fn a_refused_start_says_why_once() {
        let error =
            crate::supervisor::StartError::Refused(vec![shared::state::Refusal::NotAtStart {
                sonar: "sonar1".into(),
                distance: 5,
            }]);
        let why = error.reason();
        assert!(!why.contains("START refused"), "{why}");
        assert_eq!(
            refusal_event(START_REFUSED, &why),
            json!({"event_type": "start_refused", "reason": why})
        );
    }

    #[test]
    fn the_default_node_is_named_once() {
        let config = HomeAssistantConfig::default();
        let vacuum: Value = serde_json::from_str(&discovery(&config, false, "1")[0].1).unwrap();
        assert_eq!(vacuum["device"]["name"], "ddr");
        assert_eq!(vacuum["object_id"], "ddr_vacuum");
        assert_eq!(
            vacuum["unique_id"], "ddr_ddr_vacuum",
            "the same entity as before"
        );
        let kitchen = HomeAssistantConfig {
            node_id: "kitchen".into(),
            ..HomeAssistantConfig::default()
        };
        let vacuum: Value = serde_json::from_str(&discovery(&kitchen, false, "1")[0].1).unwrap();
        assert_eq!(vacuum["device"]["name"], "ddr kitchen");
        assert_eq!(vacuum["object_id"], "ddr_kitchen_vacuum");
    }

    #[test]
    fn without_commands_the_vacuum_offers_none() {
        let config = HomeAssistantConfig::default();
        let vacuum: Value = serde_json::from_str(&discovery(&config, false, "1")[0].1).unwrap();
        assert!(vacuum.get("command_topic").is_none());
        assert_eq!(vacuum["supported_features"], json!(["status"]));
        let vacuum: Value = serde_json::from_str(&discovery(&config, true, "1")[0].1).unwrap();
        assert_eq!(vacuum["command_topic"], json!("ddr/homeassistant/command"));
        assert_eq!(
            vacuum["supported_features"],
            json!(["start", "stop", "status"])
        );
    }

    #[test]
    fn topics_follow_the_prefix_and_node() {
        let config = HomeAssistantConfig {
            discovery_prefix: "ha".into(),
            node_id: "kitchen".into(),
            ..HomeAssistantConfig::default()
        };
        assert_eq!(
            discovery_topics(&config),
            [
                "ha/vacuum/kitchen/vacuum/config",
                "ha/sensor/kitchen/temperature/config",
                "ha/sensor/kitchen/progress/config",
                "ha/sensor/kitchen/last_outcome/config",
                "ha/binary_sensor/kitchen/lamp/config",
                "ha/binary_sensor/kitchen/lamp_problem/config",
                "ha/event/kitchen/refused/config",
            ]
        );
        for bad in ["", "a/b", "a+b", "a#", "has space"] {
            let c = HomeAssistantConfig {
                node_id: bad.into(),
                ..HomeAssistantConfig::default()
            };
            assert!(c.validate().is_err(), "{bad:?}");
        }
        for bad in ["", "/ha", "ha/", "ha/+", "#"] {
            let c = HomeAssistantConfig {
                discovery_prefix: bad.into(),
                ..HomeAssistantConfig::default()
            };
            assert!(c.validate().is_err(), "{bad:?}");
        }
    }
}

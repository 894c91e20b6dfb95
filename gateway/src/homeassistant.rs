//! Home Assistant over MQTT discovery: the robot appears as a `vacuum` entity with sensors
//! beside it, without the user writing any YAML.
//!
//! What is published is decided here by pure functions of the configuration and the state
//! ([`discovery`], [`status`]); [`spawn`] only moves it to the broker. The discovery messages
//! are retained, so Home Assistant finds them whenever it starts, and removed (an empty
//! retained message on each) when the feature is switched off. Availability goes through the
//! connection's last will: the broker says "offline" for a gateway that vanished.
//!
//! Commands: only START and STOP are ever offered (R-NoManual), and only when
//! `[homeassistant] commands = true` and the broker refuses anonymous clients, since anyone who
//! may publish on the command topic drives the robot. Without both, the vacuum entity only
//! shows the state and the gateway does not subscribe to any command topic.

use crate::app::AppHandle;
use crate::mqtt::{Mqtt, MqttSession};
use rumqttc::{LastWill, QoS};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use shared::state::{EndReason, Phase, State};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The `[homeassistant]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HomeAssistantConfig {
    /// Publish the discovery messages and the entities' state.
    pub enabled: bool,
    /// The topic Home Assistant reads discovery messages under.
    pub discovery_prefix: String,
    /// This gateway's name in topics and entity ids: letters, digits, `_` and `-`.
    pub node_id: String,
    /// Accept START and STOP from Home Assistant (only on a broker that requires a login).
    pub commands: bool,
}

impl Default for HomeAssistantConfig {
    fn default() -> Self {
        HomeAssistantConfig {
            enabled: false,
            discovery_prefix: "homeassistant".into(),
            node_id: "ddr".into(),
            commands: false,
        }
    }
}

impl HomeAssistantConfig {
    /// Why the table cannot be used, if it cannot.
    pub fn validate(&self) -> Result<(), String> {
        let id = &self.node_id;
        if id.is_empty()
            || id.len() > 64
            || !id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return Err(format!(
                "node_id {id:?} must be 1 to 64 letters, digits, _ or -"
            ));
        }
        let prefix = &self.discovery_prefix;
        if prefix.is_empty()
            || prefix.contains(['+', '#', '\0'])
            || prefix.starts_with('/')
            || prefix.ends_with('/')
        {
            return Err(format!(
                "discovery_prefix {prefix:?} must be a topic without wildcards or outer slashes"
            ));
        }
        Ok(())
    }

    /// Where the entities' state, availability and commands travel.
    pub fn topics(&self) -> Topics {
        let base = format!("{}/homeassistant", self.node_id);
        Topics {
            state: format!("{base}/state"),
            availability: format!("{base}/availability"),
            command: format!("{base}/command"),
        }
    }
}

/// The topics of the entities.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topics {
    /// One JSON document for every entity (see [`status`]), retained.
    pub state: String,
    /// `online` or `offline`, retained; `offline` is also the connection's last will.
    pub availability: String,
    /// `start` or `stop`, when commands are on.
    pub command: String,
}

/// What Home Assistant may send on the command topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HaCommand {
    Start,
    Stop,
}

/// The user name runs started or stopped from Home Assistant are recorded under.
pub const STARTER: &str = "homeassistant";

/// A command payload, or `None` for anything else (logged and dropped by the caller).
pub fn command(payload: &[u8]) -> Option<HaCommand> {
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
    let device = json!({
        "identifiers": [format!("ddr_{node}")],
        "name": format!("ddr {node}"),
        "manufacturer": "ddr",
        "model": "cleaning robot gateway",
        "sw_version": version,
    });
    let common = |object: &str, name: &str| {
        json!({
            "name": name,
            "unique_id": format!("ddr_{node}_{object}"),
            "object_id": format!("ddr_{node}_{object}"),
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
    vec![
        ("vacuum", "vacuum", vacuum),
        ("sensor", "temperature", temperature),
        ("sensor", "progress", progress),
        ("sensor", "last_outcome", outcome),
        ("binary_sensor", "lamp", lamp),
    ]
}

/// The discovery messages, (topic, payload), to publish retained: one per entity, under
/// `<prefix>/<component>/<node_id>/<object>/config`.
pub fn discovery(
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
pub fn discovery_topics(config: &HomeAssistantConfig) -> Vec<String> {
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
fn vacuum_state(state: &State) -> &'static str {
    match state.run.phase {
        Phase::Cleaning => "cleaning",
        Phase::Ended if is_fault(state.run.reason.as_ref()) => "error",
        Phase::Idle | Phase::Ended if state.conditions.at_start => "docked",
        Phase::Idle | Phase::Ended => "idle",
    }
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

/// The one JSON document every entity reads its value from.
pub fn status(state: &State) -> Value {
    let (cleaned, reachable) = state.progress();
    let progress = (100 * cleaned).checked_div(reachable).unwrap_or(0).min(100);
    let last_outcome = match (state.run.phase, &state.run.reason) {
        (Phase::Ended, Some(reason)) => reason.to_string(),
        (Phase::Cleaning, _) => "cleaning".into(),
        _ => "none yet".into(),
    };
    json!({
        "state": vacuum_state(state),
        "temperature": state.conditions.temperature,
        "progress": progress,
        "tiles_cleaned": cleaned,
        "last_outcome": last_outcome,
        "reason": state.run.reason.as_ref().map(ToString::to_string),
        "lamp": if state.lamp_on { "ON" } else { "OFF" },
    })
}

/// How long the last messages (availability "offline", or the removals) may wait for the
/// broker at the end.
const LAST_WAIT: Duration = Duration::from_secs(2);

/// The least time between two state publications: the lamp blinks, and Home Assistant needs no
/// more than this.
const STATE_INTERVAL: Duration = Duration::from_millis(500);

/// Publishes the discovery messages and the state while enabled, or removes the entities
/// when not; ends at `shutdown`, saying "offline" first.
pub fn spawn(
    config: HomeAssistantConfig,
    mqtt: Mqtt,
    app: AppHandle,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        if config.enabled {
            run(config, mqtt, app, shutdown).await;
        } else {
            remove(config, mqtt, shutdown).await;
        }
    })
}

/// Publishes an empty retained message on every discovery topic and on the entities' own
/// retained topics, once the broker is there.
async fn remove(config: HomeAssistantConfig, mqtt: Mqtt, shutdown: CancellationToken) {
    let end = CancellationToken::new();
    let mut session = mqtt.session("homeassistant-off", Vec::new(), end.clone());
    let _end = end.drop_guard();
    if !connected(&mut session, &shutdown).await {
        return;
    }
    let ours = config.topics();
    let mut topics = discovery_topics(&config);
    topics.extend([ours.state, ours.availability]);
    let before = *session.acknowledged.borrow();
    let sent = topics
        .iter()
        .filter(|topic| session.publisher.publish_reliably(topic, Vec::new(), true))
        .count() as u64;
    session.acknowledged_by(before + sent, LAST_WAIT).await;
}

/// Whether the broker refuses anonymous clients, asked until it answers (with the one
/// backoff); `None` if `shutdown` came first.
async fn probe(mqtt: &Mqtt, shutdown: &CancellationToken) -> Option<bool> {
    let mut backoff = shared::Backoff::new(Duration::from_millis(500), Duration::from_secs(10));
    let mut reported = false;
    loop {
        match mqtt.refuses_anonymous().await {
            Ok(refuses) => return Some(refuses),
            Err(e) => {
                if !std::mem::replace(&mut reported, true) {
                    tracing::warn!("Home Assistant waits for the broker to tell whether it requires a login: {e}");
                }
            }
        }
        let wait = backoff.next_wait(rand::random::<f64>());
        tokio::select! {
            _ = shutdown.cancelled() => return None,
            _ = tokio::time::sleep(wait) => {}
        }
    }
}

/// Waits for the session's first connection; false if `shutdown` came first.
async fn connected(session: &mut MqttSession, shutdown: &CancellationToken) -> bool {
    loop {
        if *session.connected.borrow_and_update() {
            return true;
        }
        tokio::select! {
            _ = shutdown.cancelled() => return false,
            changed = session.connected.changed() => if changed.is_err() { return false },
        }
    }
}

async fn run(config: HomeAssistantConfig, mqtt: Mqtt, app: AppHandle, shutdown: CancellationToken) {
    let topics = config.topics();
    let commands = if config.commands {
        let Some(refuses) = probe(&mqtt, &shutdown).await else {
            return;
        };
        if !refuses {
            tracing::warn!(
                "Home Assistant commands stay off: the broker accepts clients without a login, so anyone could drive the robot"
            );
        }
        refuses
    } else {
        false
    };
    let will = LastWill::new(&topics.availability, "offline", QoS::AtLeastOnce, true);
    let subscriptions = if commands {
        vec![topics.command.clone()]
    } else {
        Vec::new()
    };
    let end = CancellationToken::new();
    let mut session =
        mqtt.session_with_will("homeassistant", subscriptions, Some(will), end.clone());
    let _end = end.drop_guard();
    let messages = discovery(&config, commands, env!("CARGO_PKG_VERSION"));
    let mut watch = app.watch();
    // What was last published on this connection; `None` after a (re)connection.
    let mut published: Option<Value> = None;
    let mut next_at = tokio::time::Instant::now();
    tracing::info!(commands, prefix = %config.discovery_prefix, "Home Assistant discovery on");
    loop {
        let connected = session.publisher.is_connected();
        if connected && published.is_none() {
            // A new connection: the broker may have lost what was retained.
            for (topic, payload) in &messages {
                session
                    .publisher
                    .publish_reliably(topic, payload.clone(), true);
            }
            session
                .publisher
                .publish_reliably(&topics.availability, "online", true);
        }
        let now = tokio::time::Instant::now();
        let current = status(&watch.borrow_and_update().state);
        let changed = published.as_ref() != Some(&current);
        if connected
            && changed
            && now >= next_at
            && session
                .publisher
                .publish_reliably(&topics.state, current.to_string(), true)
        {
            published = Some(current);
            next_at = now + STATE_INTERVAL;
        }
        let waiting = connected && changed && now < next_at;
        tokio::select! {
            _ = shutdown.cancelled() => break,
            gone = watch.changed() => if gone.is_err() { break },
            up = session.connected.changed() => {
                if up.is_err() {
                    break;
                }
                published = None;
            }
            message = session.messages.recv(), if commands => {
                let Some(message) = message else { break };
                match command(&message.payload) {
                    Some(HaCommand::Start) => match app.start(STARTER).await {
                        Ok(()) => tracing::info!("START from Home Assistant"),
                        Err(e) => tracing::warn!("START from Home Assistant refused: {e}"),
                    },
                    Some(HaCommand::Stop) => match app.stop(STARTER).await {
                        Ok(()) => tracing::info!("STOP from Home Assistant"),
                        Err(e) => tracing::warn!("STOP from Home Assistant refused: {e}"),
                    },
                    None => tracing::warn!(
                        payload = %String::from_utf8_lossy(&message.payload).escape_debug(),
                        "not a Home Assistant command (start or stop): ignored"
                    ),
                }
            }
            _ = tokio::time::sleep_until(next_at), if waiting => {}
        }
    }
    // Said plainly rather than left to the last will, which comes only after the keep-alive.
    if session.publisher.is_connected() {
        let before = *session.acknowledged.borrow();
        let state = status(&app.state().state);
        let sent = u64::from(session.publisher.publish_reliably(
            &topics.state,
            state.to_string(),
            true,
        )) + u64::from(session.publisher.publish_reliably(
            &topics.availability,
            "offline",
            true,
        ));
        session.acknowledged_by(before + sent, LAST_WAIT).await;
    }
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

    #[test]
    fn the_vacuum_is_docked_on_the_start_cleaning_in_a_run_and_in_error_after_a_fault() {
        let mut s = state();
        assert_eq!(status(&s)["state"], "idle");
        assert_eq!(status(&s)["last_outcome"], "none yet");
        s.conditions.at_start = true;
        s.conditions.temperature = Some(21.5);
        assert_eq!(status(&s)["state"], "docked");
        assert_eq!(status(&s)["temperature"], 21.5);
        s.run.phase = Phase::Cleaning;
        s.lamp_on = true;
        s.map.set(shared::Pos::new(0, 0), shared::Tile::Cleaned);
        let now = status(&s);
        assert_eq!(now["state"], "cleaning");
        assert_eq!(now["lamp"], "ON");
        assert_eq!(now["progress"], 25, "one of four tiles");
        s.run.phase = Phase::Ended;
        s.conditions.at_start = false;
        s.run.reason = Some(EndReason::RobotLinkLost {
            reason: "reset".into(),
        });
        let now = status(&s);
        assert_eq!(now["state"], "error");
        assert_eq!(now["reason"], "robot link lost: reset");
        // A user's STOP or the sensors' conditions are no fault.
        s.run.reason = Some(EndReason::Stopped { by: "olga".into() });
        assert_eq!(status(&s)["state"], "idle");
        assert_eq!(status(&s)["last_outcome"], "stopped by olga");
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

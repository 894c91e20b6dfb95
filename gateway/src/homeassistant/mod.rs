//! Home Assistant over MQTT discovery: the robot appears as a `vacuum` entity with sensors
//! beside it, without the user writing any YAML.
//!
//! What is published is decided here by pure functions of the configuration and the state
//! ([`discovery::discovery`], [`discovery::status`]); [`spawn`] only moves it to the broker. The discovery messages
//! are retained, so Home Assistant finds them whenever it starts, and removed (an empty
//! retained message on each) when the feature is switched off. Availability goes through the
//! connection's last will: the broker says "offline" for a gateway that vanished.
//!
//! Every change of the state document goes out as it happens (a broker that cannot take one
//! more gets the latest once it can). What one state does not say (the last run's outcome
//! while a run goes, the run's highest progress, whether the robot has been located since the
//! start) is kept in a small [`Memory`], so [`discovery::status`] stays a pure function.
//!
//! Commands: only START and STOP are ever offered (R-NoManual), and only when
//! `[homeassistant] commands = true` and the broker refuses anonymous clients, since anyone who
//! may publish on the command topic drives the robot. The broker is asked again on every
//! (re)connection and before every command, so a broker that starts taking anyone later turns
//! the commands off. Without both, the vacuum entity only shows the state and the gateway does
//! not subscribe to any command topic. A START or STOP refused is told to Home Assistant as an
//! event (`start_refused`, `stop_refused`, with the reason) on an `event` entity.
//!
//! Switched off, the entities are removed in the order Home Assistant takes quietly: the
//! availability "offline" first, then every discovery topic, and only once the broker has
//! taken those the retained state, so no entity still there reads an empty document.
//!
//! # Layout
//! - [`config`]: the `[homeassistant]` table and its topics (a leaf: the configuration imports it).
//! - [`discovery`]: the messages, as pure functions.
//! - this file: the task that moves them to the broker.

pub(crate) mod config;
pub(crate) mod discovery;

pub use config::HomeAssistantConfig;
pub(crate) use discovery::{
    command, discovery, discovery_topics, refusal_event, status, HaCommand, Memory, STARTER,
    START_REFUSED, STOP_REFUSED,
};

use crate::app::AppHandle;
use crate::mqtt::{Mqtt, MqttSession};
use rumqttc::{LastWill, QoS};
use serde_json::Value;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// How long the last messages (availability "offline", or the removals) may wait for the
/// broker at the end.
const LAST_WAIT: Duration = Duration::from_secs(2);

/// How soon a state the broker could not take (its queue full) is tried again; meanwhile
/// newer states replace it.
const STATE_RETRY: Duration = Duration::from_millis(50);

/// Publishes the discovery messages and the state while enabled, or removes the entities
/// when not; ends at `shutdown`, saying "offline" first.
pub(crate) fn spawn(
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

/// Removes the entities in the order Home Assistant takes quietly: "offline" on the
/// availability topic, then an empty retained message on every discovery topic, and only once
/// the broker has taken those, empty retained messages on the state and availability topics.
/// An entity that still existed when the empty state arrived would log a template error.
async fn remove(config: HomeAssistantConfig, mqtt: Mqtt, shutdown: CancellationToken) {
    let end = CancellationToken::new();
    let mut session = mqtt.session("homeassistant-off", Vec::new(), end.clone());
    let _end = end.drop_guard();
    if !connected(&mut session, &shutdown).await {
        return;
    }
    let ours = config.topics();
    let steps = [
        vec![(ours.availability.clone(), b"offline".to_vec())],
        discovery_topics(&config)
            .into_iter()
            .map(|topic| (topic, Vec::new()))
            .collect(),
        vec![(ours.state, Vec::new()), (ours.availability, Vec::new())],
    ];
    for step in steps {
        let before = *session.acknowledged.borrow();
        let sent = step
            .iter()
            .filter(|(topic, payload)| {
                session
                    .publisher
                    .publish_reliably(topic, payload.clone(), true)
            })
            .count() as u64;
        if !session.acknowledged_by(before + sent, LAST_WAIT).await {
            tracing::warn!(
                "Home Assistant: the broker did not acknowledge the removal of the entities"
            );
            return;
        }
    }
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

/// Whether Home Assistant's commands may be taken: asked of the broker (see
/// [`Mqtt::refuses_anonymous`]), said in the log when it changes.
async fn commands_allowed(
    mqtt: &Mqtt,
    shutdown: &CancellationToken,
    was: Option<bool>,
) -> Option<bool> {
    let refuses = probe(mqtt, shutdown).await?;
    if !refuses && was != Some(false) {
        tracing::warn!(
            "Home Assistant commands are off: the broker accepts clients without a login, so anyone could drive the robot"
        );
    } else if refuses && was == Some(false) {
        tracing::info!("Home Assistant commands are on again: the broker requires a login");
    }
    Some(refuses)
}

async fn run(config: HomeAssistantConfig, mqtt: Mqtt, app: AppHandle, shutdown: CancellationToken) {
    let topics = config.topics();
    let will = LastWill::new(&topics.availability, "offline", QoS::AtLeastOnce, true);
    let subscriptions = if config.commands {
        vec![topics.command.clone()]
    } else {
        Vec::new()
    };
    let end = CancellationToken::new();
    let mut session =
        mqtt.session_with_will("homeassistant", subscriptions, Some(will), end.clone());
    let _end = end.drop_guard();
    let mut watch = app.watch();
    let mut memory = Memory::default();
    // Whether commands are taken, as the broker last answered; `None` until it has on this
    // connection.
    let mut commands: Option<bool> = None;
    // Whether the discovery messages went out on this connection (with `commands` as then).
    let mut announced: Option<bool> = None;
    // What was last published on this connection; `None` after a (re)connection.
    let mut published: Option<Value> = None;
    tracing::info!(commands = config.commands, prefix = %config.discovery_prefix, "Home Assistant discovery on");
    loop {
        let connected = session.publisher.is_connected();
        if connected && commands.is_none() {
            let answer = if config.commands {
                tokio::select! {
                    answer = commands_allowed(&mqtt, &shutdown, None) => answer,
                    _ = shutdown.cancelled() => None,
                }
            } else {
                Some(false)
            };
            let Some(answer) = answer else { break };
            commands = Some(answer);
        }
        if connected && announced != commands {
            // A new connection (the broker may have lost what was retained), or the commands
            // changed.
            let offer = commands.unwrap_or(false);
            for (topic, payload) in discovery(&config, offer, env!("CARGO_PKG_VERSION")) {
                session.publisher.publish_reliably(&topic, payload, true);
            }
            session
                .publisher
                .publish_reliably(&topics.availability, "online", true);
            announced = commands;
        }
        let state = watch.borrow_and_update().state.clone();
        memory.observe(&state);
        let current = status(&state, &memory);
        let changed = published.as_ref() != Some(&current);
        let mut retry_at = None;
        if connected && changed {
            if session
                .publisher
                .publish_reliably(&topics.state, current.to_string(), true)
            {
                published = Some(current);
            } else {
                retry_at = Some(tokio::time::Instant::now() + STATE_RETRY);
            }
        }
        tokio::select! {
            _ = shutdown.cancelled() => break,
            gone = watch.changed() => if gone.is_err() { break },
            up = session.connected.changed() => {
                if up.is_err() {
                    break;
                }
                published = None;
                commands = None;
                announced = None;
            }
            message = session.messages.recv(), if config.commands => {
                let Some(message) = message else { break };
                let Some(order) = command(&message.payload) else {
                    tracing::warn!(
                        payload = %String::from_utf8_lossy(&message.payload).escape_debug(),
                        "not a Home Assistant command (start or stop): ignored"
                    );
                    continue;
                };
                // Asked again before acting: the broker may take anyone by now.
                commands = commands_allowed(&mqtt, &shutdown, commands).await;
                if commands != Some(true) {
                    tracing::warn!("a Home Assistant command ignored: the broker accepts clients without a login");
                    continue;
                }
                match order {
                    HaCommand::Start => match app.start(STARTER).await {
                        Ok(()) => tracing::info!("START from Home Assistant"),
                        Err(e) => {
                            let why = e.reason();
                            tracing::warn!("START from Home Assistant refused: {why}");
                            let event = refusal_event(START_REFUSED, &why);
                            session.publisher.publish_reliably(&topics.event, event.to_string(), false);
                        }
                    },
                    HaCommand::Stop => match app.stop(STARTER).await {
                        Ok(()) => tracing::info!("STOP from Home Assistant"),
                        Err(e) => {
                            tracing::warn!("STOP from Home Assistant refused: {e}");
                            let event = refusal_event(STOP_REFUSED, &e.to_string());
                            session.publisher.publish_reliably(&topics.event, event.to_string(), false);
                        }
                    },
                }
            }
            _ = tokio::time::sleep_until(retry_at.unwrap_or_else(tokio::time::Instant::now)), if retry_at.is_some() => {}
        }
    }
    // Said plainly rather than left to the last will, which comes only after the keep-alive.
    if session.publisher.is_connected() {
        let before = *session.acknowledged.borrow();
        let state = app.state().state.clone();
        memory.observe(&state);
        let state = status(&state, &memory);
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

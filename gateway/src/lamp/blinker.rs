//! The blinker (R-BlinkHue): while cleaning, the lamp goes on, off, on, ... every period.
//!
//! Its own task, owning the lamp's state, as the 2018 blinker actor was: the application logic
//! sends [`BlinkerCommand`]s and never waits for a lamp. Every change is published on the
//! control topic and handed to the Hue adapter; neither can hold the blinker up, since the MQTT
//! publication never waits and the adapter takes only the latest state.

use super::{hue, CtrlEvent, LampConfig};
use crate::clock::Clock;
use crate::mqtt::{Mqtt, Publisher};
use crate::supervisor::{BlinkerCommand, BridgeHealth};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

/// The handle of a running blinker.
#[derive(Debug)]
pub struct Blinker {
    pub commands: mpsc::Sender<BlinkerCommand>,
    /// The lamp as the blinker last set it: `true` is on.
    pub lamp: watch::Receiver<bool>,
    /// How the Hue bridge is doing, when one is configured.
    pub(crate) bridge: Option<watch::Receiver<BridgeHealth>>,
    /// The blinker's task: it ends once the lamp's last "off" is out and, with a Hue bridge,
    /// confirmed by it or given up on after [`hue::FINAL_WAIT`].
    pub(crate) task: tokio::task::JoinHandle<()>,
}

/// Starts the blinker, and the Hue adapter when `config.hue` is set. The lamp starts off. On
/// `shutdown` (or when every command sender is gone) the blinker switches the lamp off and ends,
/// once the Hue adapter has that "off" confirmed or has given up on it.
pub(crate) fn spawn_blinker(
    config: LampConfig,
    mqtt: &Mqtt,
    clock: Clock,
    shutdown: CancellationToken,
) -> Blinker {
    let (commands_tx, commands_rx) = mpsc::channel(16);
    let (lamp_tx, lamp_rx) = watch::channel(false);
    // A session without subscriptions: the blinker only publishes. The blinker ends it itself,
    // after its last "off", so that one still goes out at shutdown.
    let session_end = CancellationToken::new();
    let session = mqtt.session("blinker", Vec::new(), session_end.clone());
    let hue = config
        .hue
        .clone()
        .and_then(|hue_config| match hue::spawn_hue(hue_config) {
            Ok(hue) => Some(hue),
            Err(err) => {
                tracing::error!(%err, "the Hue adapter cannot start; blinking without it");
                None
            }
        });
    let bridge = hue.as_ref().map(|hue| hue.health.clone());
    let connected = session.connected.clone();
    let task = BlinkerTask {
        period: Duration::from_millis(config.period_ms.max(1)),
        control_topic: config.control_topic,
        publisher: session.publisher,
        hue,
        lamp: lamp_tx,
        clock,
    };
    // The session's messages receiver must live as long as the blinker, or the session ends.
    let messages = session.messages;
    let task = tokio::spawn(async move {
        let _messages = messages;
        let hue = task.run(commands_rx, connected, shutdown).await;
        session_end.cancel();
        if let Some(hue::Hue { wanted, task, .. }) = hue {
            // Dropping the sender tells the adapter to finish: it ends once the "off" is
            // confirmed or after FINAL_WAIT (plus one request's timeout).
            drop(wanted);
            if task.await.is_err() {
                tracing::error!("the Hue adapter panicked");
            }
        }
    });
    Blinker {
        commands: commands_tx,
        lamp: lamp_rx,
        bridge,
        task,
    }
}

struct BlinkerTask {
    period: Duration,
    control_topic: String,
    publisher: Publisher,
    hue: Option<hue::Hue>,
    lamp: watch::Sender<bool>,
    clock: Clock,
}

impl BlinkerTask {
    async fn run(
        self,
        mut commands: mpsc::Receiver<BlinkerCommand>,
        mut connected: watch::Receiver<bool>,
        shutdown: CancellationToken,
    ) -> Option<hue::Hue> {
        // When blinking, the simulated time of the next change.
        let mut next: Option<Duration> = None;
        loop {
            let tick = async {
                match next {
                    Some(at) => self.clock.sleep_until(at).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                _ = shutdown.cancelled() => break,
                command = commands.recv() => match command {
                    Some(BlinkerCommand::Start) => {
                        if next.is_none() {
                            tracing::debug!("blinking");
                            self.set(true);
                            next = Some(self.clock.now() + self.period);
                        }
                    }
                    Some(BlinkerCommand::Stop) => {
                        if next.take().is_some() {
                            tracing::debug!("blinking stopped");
                        }
                        // Always say off: a lamp someone switched on meanwhile goes off too.
                        self.set(false);
                    }
                    None => break,
                },
                // After a broker restart (or a late start) the lamps on the control topic may have
                // missed changes: tell them the current state.
                changed = connected.changed(), if !connected.is_closed() => {
                    if changed.is_ok() && *connected.borrow_and_update() {
                        self.publish(*self.lamp.borrow());
                    }
                }
                _ = tick => {
                    let on = !*self.lamp.borrow();
                    self.set(on);
                    // Keep to the schedule, so the period holds on average; after a stall,
                    // start it again from now rather than flicker to catch up.
                    let now = self.clock.now();
                    let mut at = next.unwrap_or(now) + self.period;
                    if at <= now {
                        at = now + self.period;
                    }
                    next = Some(at);
                }
            }
        }
        // Always say off, even when the lamp is believed off: an earlier "off" may not have
        // reached it.
        self.set(false);
        self.hue
    }

    /// Sets the lamp and tells every target.
    fn set(&self, on: bool) {
        self.lamp.send_replace(on);
        self.publish(on);
        if let Some(hue) = &self.hue {
            hue.wanted.send_replace(Some(on));
        }
    }

    /// Publishes the state as a ctrlEvent on the control topic.
    fn publish(&self, on: bool) {
        let event = CtrlEvent::lamp(on);
        match serde_json::to_vec(&event) {
            Ok(payload) => {
                self.publisher.publish(&self.control_topic, payload);
            }
            Err(err) => tracing::error!(%err, "cannot encode a control event"),
        }
    }
}

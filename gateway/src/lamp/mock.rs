//! The mock lamp: stands in for a real lamp, so a new user sees the blinking in the log.

use super::CtrlEvent;
use crate::mqtt::Mqtt;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

/// Follows the [`CtrlEvent`]s on `control_topic`, logs every change ("lamp on" / "lamp off"),
/// and reports its state (`None` until the first event) through the returned watch.
pub fn spawn_mock_lamp(
    mqtt: &Mqtt,
    control_topic: String,
    shutdown: CancellationToken,
) -> watch::Receiver<Option<bool>> {
    let (state_tx, state_rx) = watch::channel(None);
    let mut session = mqtt.session("mock-lamp", vec![control_topic], shutdown.clone());
    tokio::spawn(async move {
        while let Some(message) = session.next_message(&shutdown).await {
            match serde_json::from_slice::<CtrlEvent>(&message.payload) {
                Ok(event) if event.target == CtrlEvent::LAMP => {
                    if *state_tx.borrow() != Some(event.on) {
                        tracing::info!("lamp {}", if event.on { "on" } else { "off" });
                    }
                    state_tx.send_replace(Some(event.on));
                }
                Ok(event) => {
                    tracing::debug!(actuator = %event.target, "control event for another actuator")
                }
                Err(err) => tracing::warn!(
                    topic = %message.topic,
                    %err,
                    "control event ignored: expected {{\"target\":\"lamp\",\"on\":true|false}}"
                ),
            }
        }
    });
    state_rx
}

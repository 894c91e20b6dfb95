//! The lamp: the blinker, and the lamps it drives (R-BlinkHue).
//!
//! The [`blinker`] is its own task, so blinking never delays cleaning. Every change of the lamp
//! goes, as the 2018 `ctrlEvent`, to every configured target: a [`CtrlEvent`] on the MQTT control
//! topic (the [`mock`] lamp listens there, and so can anything else) and, when a bridge is
//! configured, the [`hue`] adapter.

pub(crate) mod blinker;
pub(crate) mod config;
pub(crate) mod hue;
pub(crate) mod mock;

pub(crate) use blinker::{spawn_blinker, Blinker};
pub use config::{HueApi, HueColor, HueConfig, LampConfig};
pub use mock::spawn_mock_lamp;

use crate::clock::Clock;
use crate::mqtt::Mqtt;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

/// The 2018 `ctrlEvent(TARGET, PAYLOAD)` as JSON on the control topic:
/// `{"target":"lamp","on":true}`.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, Eq)]
pub(crate) struct CtrlEvent {
    /// The actuator the event is for; the blinker sends [`CtrlEvent::LAMP`].
    pub(crate) target: String,
    /// Whether the lamp is to be on.
    pub(crate) on: bool,
}

impl CtrlEvent {
    pub(crate) const LAMP: &'static str = "lamp";

    /// The event switching the lamp on or off.
    pub(crate) fn lamp(on: bool) -> Self {
        CtrlEvent {
            target: Self::LAMP.to_owned(),
            on,
        }
    }
}

/// The lamp tasks the configuration asks for.
#[derive(Debug)]
pub struct Lamps {
    pub blinker: Blinker,
    /// The mock lamp's state (`None` until it hears a first event), when it runs.
    pub mock: Option<watch::Receiver<Option<bool>>>,
}

/// Starts the blinker, with the Hue adapter if configured, and the mock lamp if configured.
pub fn spawn_lamps(
    config: LampConfig,
    mqtt: &Mqtt,
    clock: Clock,
    shutdown: CancellationToken,
) -> Lamps {
    let mock = config
        .mock
        .then(|| spawn_mock_lamp(mqtt, config.control_topic.clone(), shutdown.clone()));
    Lamps {
        blinker: spawn_blinker(config, mqtt, clock, shutdown),
        mock,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ctrl_events_are_small_json() {
        let on = serde_json::to_string(&CtrlEvent::lamp(true)).unwrap();
        assert_eq!(on, r#"{"target":"lamp","on":true}"#);
        let off: CtrlEvent = serde_json::from_str(r#"{"target":"lamp","on":false}"#).unwrap();
        assert_eq!(off, CtrlEvent::lamp(false));
    }

    #[test]
    fn the_default_lamp_is_the_mock_at_one_second() {
        let config = LampConfig::default();
        assert_eq!(config.period_ms, 1000);
        assert!(config.mock);
        assert!(config.hue.is_none());
        let parsed: LampConfig = toml::from_str(
            "period_ms = 500\n[hue]\nbridge = \"http://10.0.0.2\"\nuser = \"u\"\nlights = [\"1\"]\n",
        )
        .unwrap();
        assert_eq!(parsed.period_ms, 500);
        let hue = parsed.hue.unwrap();
        assert_eq!(hue.api, HueApi::V1);
        assert_eq!(hue.timeout_ms, 1000);
        assert!(toml::from_str::<LampConfig>("periodms = 1").is_err());
    }
}

//! The `[sensors]` settings: the topics, the JSON fields, the virtual sensors.

use super::payload::{check_temperature, PayloadError};
use serde::{Deserialize, Serialize};
use shared::TimeOfDay;

/// The `[sensors]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsConfig {
    /// The topic the thermometer publishes on.
    pub temperature_topic: String,
    /// The JSON field holding the temperature (`{"temperature": 21.5}`); a plain number is always
    /// accepted too. Unset: plain numbers only.
    pub temperature_field: Option<String>,
    /// The topic the clock publishes on.
    pub clock_topic: String,
    /// The JSON field holding the time of day (`{"time": "09:30:00"}`); a plain `HH:MM[:SS]` or
    /// seconds since midnight is always accepted too. Unset: plain values only.
    pub clock_field: Option<String>,
    /// Run the virtual thermometer, which publishes `initial_temperature` on the temperature topic
    /// until someone publishes another value there. Turn off when a real thermometer publishes.
    pub virtual_thermometer: bool,
    /// Run the virtual clock, which publishes a time of day advancing with the (scaled) clock from
    /// `initial_time`, or from any time someone publishes there. Turn off for a real clock.
    pub virtual_clock: bool,
    /// The virtual thermometer's first value, in °C.
    pub initial_temperature: f64,
    /// The virtual clock's first time of day, `HH:MM[:SS]`; inside the default working window so
    /// a new user can start cleaning at once.
    pub initial_time: TimeOfDay,
    /// How often the virtual sensors publish, in milliseconds of simulated time.
    pub publish_period_ms: u64,
}

impl Default for SensorsConfig {
    fn default() -> Self {
        SensorsConfig {
            temperature_topic: "ddr/sensors/thermometer".to_owned(),
            temperature_field: Some("temperature".to_owned()),
            clock_topic: "ddr/sensors/clock".to_owned(),
            clock_field: Some("time".to_owned()),
            virtual_thermometer: true,
            virtual_clock: true,
            initial_temperature: 21.0,
            initial_time: TimeOfDay::hm(9, 30),
            publish_period_ms: 1000,
        }
    }
}

impl SensorsConfig {
    /// Checks the values the virtual sensors start from, so a typo fails at start-up.
    pub(crate) fn validate(&self) -> Result<(), SensorsConfigError> {
        check_temperature(self.initial_temperature)
            .map_err(SensorsConfigError::InitialTemperature)?;
        if self.publish_period_ms == 0 {
            return Err(SensorsConfigError::ZeroPeriod);
        }
        if self.temperature_topic.is_empty() {
            return Err(SensorsConfigError::EmptyTopic("temperature_topic"));
        }
        if self.clock_topic.is_empty() {
            return Err(SensorsConfigError::EmptyTopic("clock_topic"));
        }
        Ok(())
    }
}

/// A value in the `[sensors]` table that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorsConfigError {
    #[error("sensors.initial_temperature: {0}")]
    InitialTemperature(PayloadError),
    #[error("sensors.publish_period_ms must be above 0")]
    ZeroPeriod,
    #[error("sensors.{0} must not be empty")]
    EmptyTopic(&'static str),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_is_valid_and_starts_inside_the_working_window() {
        let config = SensorsConfig::default();
        assert_eq!(config.validate(), Ok(()));
        let start = config.initial_time;
        assert!(start.in_window(TimeOfDay::hm(9, 0), TimeOfDay::hm(11, 0)));
        assert!(config.initial_temperature <= 25.0);
        let bad = SensorsConfig {
            initial_temperature: f64::NAN,
            ..SensorsConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(SensorsConfigError::InitialTemperature(_))
        ));
        let bad = SensorsConfig {
            publish_period_ms: 0,
            ..SensorsConfig::default()
        };
        assert_eq!(bad.validate(), Err(SensorsConfigError::ZeroPeriod));
        assert!(toml::from_str::<SensorsConfig>("temperature_topik = \"x\"").is_err());
    }
}

//! `ddr sensor`: publishes one sensor value, to watch the system react (R-TempKo, R-TimeKo).
//!
//! `ddr sensor temperature 30` makes the virtual thermometer read 30 °C from then on;
//! `ddr sensor time 10:59:30` sets the virtual clock, which goes on advancing from there. The
//! value is checked the way the sensors task will check it, and published (QoS 1, so the broker
//! has it before the command exits) in the format the virtual sensors use.

use crate::config::{Config, MqttOverride, Overrides};
use crate::mqtt::{BrokerAddress, Mqtt};
use crate::sensors::{
    parse_temperature, parse_time_of_day, temperature_payload, time_of_day_payload, SensorsConfig,
};
use anyhow::Context;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// How long to try to reach the broker and have the value acknowledged.
const DEADLINE: Duration = Duration::from_secs(5);

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which sensor to set.
    #[arg(value_enum)]
    pub(crate) sensor: SensorKind,
    /// The value: °C for the temperature (`30`, `21.5`); `HH:MM`, `HH:MM:SS` or seconds since
    /// midnight for the time.
    #[arg(allow_negative_numbers = true)]
    pub(crate) value: String,
    /// The broker, `mqtt://host:port` or `mqtts://host:port`. Default: the configuration's
    /// broker, or the embedded broker's address.
    #[arg(long)]
    pub(crate) broker: Option<String>,
    /// The configuration file, for its `[mqtt]` and `[sensors]` tables (topics, fields, credentials).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// The gateway's data folder, where the embedded broker's credentials are (default: from
    /// the configuration).
    #[arg(long)]
    pub(crate) data_dir: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SensorKind {
    /// The thermometer, in °C.
    Temperature,
    /// The clock's time of day.
    Time,
}

/// The configuration, loaded as `ddr serve` loads it (file, `DDR_` environment, then
/// `--broker`), so the command reaches the broker and topics the gateway uses.
fn load_config(args: &Args) -> anyhow::Result<Config> {
    let overrides = Overrides {
        mqtt: args.broker.clone().map(|broker| MqttOverride { broker }),
        data_dir: args.data_dir.clone(),
        ..Overrides::default()
    };
    Ok(Config::load(args.config.as_deref(), &overrides)?)
}

/// The topic and payload to publish, once the value is known to be good.
fn publication(
    sensor: SensorKind,
    value: &str,
    sensors: &SensorsConfig,
) -> anyhow::Result<(String, String)> {
    match sensor {
        SensorKind::Temperature => {
            let celsius = parse_temperature(value.as_bytes(), None)
                .with_context(|| format!("`{value}` is not a temperature to send"))?;
            Ok((
                sensors.temperature_topic.clone(),
                temperature_payload(celsius, sensors.temperature_field.as_deref()),
            ))
        }
        SensorKind::Time => {
            let seconds = parse_time_of_day(value.as_bytes(), None)
                .with_context(|| format!("`{value}` is not a time of day to send"))?;
            Ok((
                sensors.clock_topic.clone(),
                time_of_day_payload(seconds, sensors.clock_field.as_deref()),
            ))
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let config = load_config(&args)?;
    let (topic, payload) = publication(args.sensor, &args.value, &config.sensors)?;
    let broker = match &config.mqtt.broker {
        Some(url) => BrokerAddress::parse(url)?,
        None => BrokerAddress::tcp(config.mqtt.embedded_listen),
    };
    let mut mqtt = Mqtt::new(&config.mqtt, broker.clone())?;
    if config.mqtt.broker.is_none() {
        // The embedded broker asks who we are: as the gateway that made it says.
        let credentials = match (&config.mqtt.username, &config.mqtt.password) {
            (Some(_), Some(_)) => config.mqtt.embedded_credentials()?,
            _ => config.mqtt.stored_credentials()?.with_context(|| {
                format!(
                    "no credentials for the embedded broker in {}: start `ddr serve` first, or set [mqtt] username and password",
                    config.mqtt.credentials_file.display()
                )
            })?,
        };
        mqtt = mqtt.with_credentials(credentials);
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    runtime.block_on(async {
        tokio::time::timeout(DEADLINE, publish_once(&mqtt, &topic, payload.clone()))
            .await
            .with_context(|| format!("no answer from the MQTT broker at {broker} in time"))?
            .with_context(|| format!("cannot publish to the MQTT broker at {broker}"))
    })?;
    println!("published {payload} on {topic}");
    Ok(ExitCode::SUCCESS)
}

/// Publishes at QoS 1 on a session of its own once it is connected, waits for the broker's
/// acknowledgement, then ends the session (which says goodbye to the broker).
async fn publish_once(mqtt: &Mqtt, topic: &str, payload: String) -> anyhow::Result<()> {
    let end = CancellationToken::new();
    let mut session = mqtt.session("sensor-cmd", Vec::new(), end.clone());
    let sent = loop {
        session
            .connected
            .wait_for(|up| *up)
            .await
            .context("the MQTT session ended")?;
        let before = *session.acknowledged.borrow_and_update();
        if session
            .publisher
            .publish_reliably(topic, payload.as_bytes().to_vec(), false)
        {
            break before;
        }
        // Dropped (the connection went down meanwhile): wait for the next one.
        session
            .connected
            .changed()
            .await
            .context("the MQTT session ended")?;
    };
    session
        .acknowledged
        .wait_for(|count| *count > sent)
        .await
        .context("the MQTT session ended")?;
    end.cancel();
    // The session's task ends once it has disconnected; then its message channel closes.
    while session.messages.recv().await.is_some() {}
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_checked_and_formatted_like_the_virtual_sensors() {
        let sensors = SensorsConfig::default();
        let (topic, payload) = publication(SensorKind::Temperature, "30", &sensors).unwrap();
        assert_eq!(topic, "ddr/sensors/thermometer");
        assert_eq!(payload, r#"{"temperature":30.0}"#);
        let (topic, payload) = publication(SensorKind::Time, "10:59:30", &sensors).unwrap();
        assert_eq!(topic, "ddr/sensors/clock");
        assert_eq!(payload, r#"{"time":"10:59:30"}"#);
        let plain = SensorsConfig {
            temperature_field: None,
            clock_field: None,
            ..SensorsConfig::default()
        };
        assert_eq!(
            publication(SensorKind::Temperature, "-5", &plain)
                .unwrap()
                .1,
            "-5.0"
        );
        assert_eq!(
            publication(SensorKind::Time, "36000", &plain).unwrap().1,
            "10:00:00"
        );
        assert!(publication(SensorKind::Temperature, "hot", &sensors).is_err());
        assert!(publication(SensorKind::Temperature, "150", &sensors).is_err());
        assert!(publication(SensorKind::Time, "25:00", &sensors).is_err());
    }

    fn args(list: &[&str]) -> Args {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: Args,
        }
        let mut argv = vec!["ddr-sensor"];
        argv.extend_from_slice(list);
        <Cli as clap::Parser>::parse_from(argv).args
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_configuration_is_the_gateways_file_then_environment_then_broker_flag() {
        figment::Jail::expect_with(|jail| {
            jail.create_file(
                "mine.toml",
                "[mqtt]\nbroker = \"mqtt://10.0.0.1:1999\"\n[sensors]\nclock_topic = \"c\"\n[robot]\naddress = \"x:1\"\n",
            )?;
            let config = load_config(&args(&["time", "10:00", "--config", "mine.toml"]))
                .map_err(|e| e.to_string())?;
            assert_eq!(config.mqtt.broker.as_deref(), Some("mqtt://10.0.0.1:1999"));
            assert_eq!(config.sensors.clock_topic, "c");
            // DDR_ keys reach the command, as they reach `ddr serve`...
            jail.set_env("DDR_MQTT__BROKER", "mqtt://10.0.0.2:1883");
            jail.set_env("DDR_SENSORS__TEMPERATURE_TOPIC", "t");
            let config = load_config(&args(&["temperature", "30", "--config", "mine.toml"]))
                .map_err(|e| e.to_string())?;
            assert_eq!(config.mqtt.broker.as_deref(), Some("mqtt://10.0.0.2:1883"));
            assert_eq!(config.sensors.temperature_topic, "t");
            // ...and --broker overrides them.
            let flagged = args(&["temperature", "30", "--broker", "mqtt://127.0.0.1:1"]);
            let config = load_config(&flagged).map_err(|e| e.to_string())?;
            assert_eq!(config.mqtt.broker.as_deref(), Some("mqtt://127.0.0.1:1"));
            jail.create_file("typo.toml", "[sensors]\nclok_topic = \"c\"\n")?;
            assert!(load_config(&args(&["time", "10:00", "--config", "typo.toml"])).is_err());
            Ok(())
        });
    }
}

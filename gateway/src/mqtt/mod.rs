//! MQTT: the embedded broker and the clients every device task uses.
//!
//! The sensors and the lamp talk over MQTT, as in the 2018 design. With no broker configured the
//! gateway starts its own ([`start_embedded_broker`], rumqttd, MQTT 3.1.1) on loopback, so a new
//! user needs nothing else installed; a real deployment points [`MqttConfig::broker`] at
//! mosquitto or any MQTT 3.1.1/5 broker, with a user name, a password and TLS if it wants them.
//!
//! Every device task gets its own connection through [`Mqtt::session`]: a task that polls the
//! client's event loop, reconnects with backoff, and subscribes again after every CONNACK, since a
//! restarted broker has forgotten every subscription (sessions are clean). Publishing never waits:
//! a publication made while the broker is away is dropped, because every device message here is
//! periodic or a "latest state", and a stale burst after a reconnect would be worse than a gap.
//!
//! # Layout
//! - [`config`]: the `[mqtt]` table, credentials, broker addresses, errors (a leaf).
//! - [`broker`]: the embedded broker (feature `embedded-broker`, on by default).
//! - [`client`]: the connector and its sessions.

#[cfg(feature = "embedded-broker")]
pub(crate) mod broker;
pub(crate) mod client;
pub(crate) mod config;

#[cfg(feature = "embedded-broker")]
pub use broker::{start_embedded_broker, EmbeddedBroker};
pub use client::{Message, Mqtt, MqttSession, Publisher};
pub use config::{BrokerAddress, Credentials, MqttConfig, MqttError};

/// The largest packet a client accepts or sends. A sensor payload is a few bytes; anything bigger
/// than this is a mistake, and the client drops the connection and reconnects rather than buffer it.
pub(crate) const MAX_PACKET_SIZE: usize = 64 * 1024;

/// Starts what `config` asks for: the embedded broker when no broker is configured, and the
/// [`Mqtt`] connector for the chosen broker. Keep the broker alive as long as the gateway runs.
pub(crate) async fn start(
    config: &MqttConfig,
) -> Result<(Mqtt, Option<EmbeddedBroker>), MqttError> {
    match &config.broker {
        Some(url) => {
            let failover = config
                .failover
                .iter()
                .map(|url| BrokerAddress::parse(url))
                .collect::<Result<_, _>>()?;
            let first = BrokerAddress::parse(url)?;
            Ok((Mqtt::with_failover(config, first, failover)?, None))
        }
        None if !config.failover.is_empty() => Err(MqttError::FailoverWithoutBroker),
        None => start_embedded(config).await,
    }
}

#[cfg(feature = "embedded-broker")]
async fn start_embedded(config: &MqttConfig) -> Result<(Mqtt, Option<EmbeddedBroker>), MqttError> {
    let credentials = config.embedded_credentials()?;
    let broker = start_embedded_broker(config.embedded_listen, Some(&credentials)).await?;
    let mqtt = Mqtt::new(config, broker.address())?.with_credentials(credentials);
    Ok((mqtt, Some(broker)))
}

#[cfg(not(feature = "embedded-broker"))]
async fn start_embedded(_config: &MqttConfig) -> Result<(Mqtt, Option<EmbeddedBroker>), MqttError> {
    Err(MqttError::NoEmbeddedBroker)
}

/// Without the embedded broker there is never one running: a type with no values, so the
/// gateway's code for a running broker stays one and compiles away.
#[cfg(not(feature = "embedded-broker"))]
#[derive(Debug)]
pub enum EmbeddedBroker {}

#[cfg(not(feature = "embedded-broker"))]
impl EmbeddedBroker {
    pub fn local_addr(&self) -> std::net::SocketAddr {
        match *self {}
    }

    pub fn address(&self) -> BrokerAddress {
        match *self {}
    }

    pub fn stop(self) {
        match self {}
    }
}

#[cfg(test)]
mod tests {
    use super::client::tls_config;
    use super::*;
    use std::net::SocketAddr;
    use std::path::PathBuf;

    #[test]
    fn broker_addresses_parse() {
        assert_eq!(
            BrokerAddress::parse("mqtt://127.0.0.1:1884").unwrap(),
            BrokerAddress {
                host: "127.0.0.1".into(),
                port: 1884,
                tls: false
            }
        );
        let tls = BrokerAddress::parse("mqtts://broker.example").unwrap();
        assert_eq!(
            (tls.host.as_str(), tls.port, tls.tls),
            ("broker.example", 8883, true)
        );
        let v6 = BrokerAddress::parse("mqtt://[::1]:1999").unwrap();
        assert_eq!((v6.host.as_str(), v6.port), ("::1", 1999));
        assert_eq!(v6.to_string(), "mqtt://[::1]:1999");
        assert_eq!(BrokerAddress::parse("mqtt://h").unwrap().port, 1883);
        for bad in [
            "",
            "tcp://h:1",
            "mqtt://",
            "mqtt://h:x",
            "mqtt://h:0",
            "mqtt://u@h",
            "h:1883",
            "mqtt://h:1/a",
        ] {
            assert!(BrokerAddress::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_default_config_starts_the_embedded_broker_on_loopback() {
        let config = MqttConfig::default();
        assert_eq!(config.broker, None);
        assert_eq!(
            config.embedded_listen,
            SocketAddr::from(([127, 0, 0, 1], 1883))
        );
        assert_eq!(config.client_prefix, "ddr");
        let parsed: MqttConfig = toml::from_str("broker = \"mqtt://h:1\"").unwrap();
        assert_eq!(parsed.broker.as_deref(), Some("mqtt://h:1"));
        assert!(toml::from_str::<MqttConfig>("brokr = \"x\"").is_err());
    }

    #[test]
    fn tls_uses_the_public_roots_or_the_ca_file() {
        assert!(tls_config(None).is_ok());
        let missing = PathBuf::from("/nonexistent/ca.pem");
        assert!(matches!(
            tls_config(Some(&missing)),
            Err(MqttError::CaFile { .. })
        ));
        let dir = std::env::temp_dir().join(format!("ddr-ca-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let empty = dir.join("empty.pem");
        std::fs::write(&empty, "not a certificate").unwrap();
        assert!(matches!(
            tls_config(Some(&empty)),
            Err(MqttError::NoCertificate(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn client_ids_are_unique() {
        let mqtt = Mqtt::new(
            &MqttConfig::default(),
            BrokerAddress::parse("mqtt://h:1").unwrap(),
        )
        .unwrap();
        let a = mqtt.client_id("sensors");
        let b = mqtt.client_id("sensors");
        assert!(a.starts_with("ddr-sensors-"), "{a}");
        assert_ne!(a, b);
    }
}

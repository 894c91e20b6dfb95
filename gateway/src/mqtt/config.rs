//! The `[mqtt]` settings, the embedded broker's credentials, where a broker is, and what can
//! go wrong setting MQTT up.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::SocketAddr;
use std::path::PathBuf;

/// The `[mqtt]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MqttConfig {
    /// An external broker, `mqtt://host:port` or `mqtts://host:port` (TLS). Unset: the gateway
    /// starts its own broker on `embedded_listen`.
    pub broker: Option<String>,
    /// More nodes of the same broker cluster (`mqtt://host:port` each): when the node in use
    /// goes away, every connection moves on to the next, round the list, without waiting.
    /// Only with `broker`, which is tried first.
    pub failover: Vec<String>,
    /// Where the embedded broker listens (MQTT 3.1.1, plain TCP: the password travels in the
    /// clear, so keep it on loopback unless the network is trusted).
    pub embedded_listen: SocketAddr,
    /// The user name to log in to the broker with, if it wants one. For the embedded broker,
    /// the one user it accepts; unset, it is made up and kept in `credentials_file`.
    pub username: Option<String>,
    /// The password that goes with `username`.
    pub password: Option<String>,
    /// A PEM file of the certificate authorities to trust for `mqtts://`; unset: the usual
    /// public roots.
    pub(crate) ca_file: Option<PathBuf>,
    /// The embedded broker's user name and password, generated at first start (mode 0600), for
    /// the gateway's own clients, `ddr sensor` and the user's sensors.
    pub credentials_file: PathBuf,
    /// The start of every MQTT client id the gateway uses (`ddr-sensors-...`), so a shared broker's
    /// logs tell its clients apart.
    pub(crate) client_prefix: String,
}

impl Default for MqttConfig {
    fn default() -> Self {
        MqttConfig {
            broker: None,
            failover: Vec::new(),
            embedded_listen: SocketAddr::from(([127, 0, 0, 1], 1883)),
            username: None,
            password: None,
            ca_file: None,
            credentials_file: PathBuf::from("mqtt-credentials.toml"),
            client_prefix: "ddr".to_owned(),
        }
    }
}

/// A user name and password for the embedded broker.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    pub username: String,
    pub password: String,
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Credentials")
            .field("username", &self.username)
            .finish_non_exhaustive()
    }
}

impl MqttConfig {
    /// The embedded broker's credentials: the configured ones, else those in
    /// `credentials_file`, made up and written there (0600) if it does not exist yet.
    pub(crate) fn embedded_credentials(&self) -> Result<Credentials, MqttError> {
        if let (Some(username), Some(password)) = (&self.username, &self.password) {
            return Ok(Credentials {
                username: username.clone(),
                password: password.clone(),
            });
        }
        if let Some(credentials) = self.stored_credentials()? {
            return Ok(credentials);
        }
        use rand::distributions::{Alphanumeric, DistString};
        let credentials = Credentials {
            username: self.username.clone().unwrap_or_else(|| "ddr".to_owned()),
            password: Alphanumeric.sample_string(&mut rand::rngs::OsRng, 24),
        };
        let err = |e: String| MqttError::Credentials {
            path: self.credentials_file.clone(),
            problem: e,
        };
        let text = toml::to_string(&credentials).map_err(|e| err(e.to_string()))?;
        crate::files::write_atomic(
            &self.credentials_file,
            text.as_bytes(),
            crate::files::Access::Private,
        )
        .map_err(|e| err(e.to_string()))?;
        tracing::warn!(
            file = %self.credentials_file.display(),
            user = %credentials.username,
            "generated the embedded MQTT broker's credentials; give them to your own sensors"
        );
        Ok(credentials)
    }

    /// The credentials in `credentials_file`, if it exists.
    pub(crate) fn stored_credentials(&self) -> Result<Option<Credentials>, MqttError> {
        let err = |e: String| MqttError::Credentials {
            path: self.credentials_file.clone(),
            problem: e,
        };
        match std::fs::read_to_string(&self.credentials_file) {
            Ok(text) => toml::from_str(&text)
                .map(Some)
                .map_err(|e| err(e.to_string())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(err(e.to_string())),
        }
    }
}

/// What can go wrong setting up MQTT.
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    #[error("`{0}` is not a broker address: expected mqtt://host:port or mqtts://host:port")]
    BadAddress(String),
    #[error("the embedded broker's credentials {path}: {problem}")]
    Credentials { path: PathBuf, problem: String },
    #[error("the embedded broker would listen on {0}, off loopback, without credentials")]
    Anonymous(SocketAddr),
    #[error("the embedded broker cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the embedded broker's thread did not start: {0}")]
    Thread(std::io::Error),
    #[error("cannot read the CA file {path}: {source}")]
    CaFile {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the CA file {0} holds no usable certificate")]
    NoCertificate(PathBuf),
    #[error("TLS setup failed: {0}")]
    Tls(#[from] rustls::Error),
    #[error("the broker did not answer a connection: {0}")]
    NoAnswer(String),
    #[error("this gateway was built without the embedded broker: set `[mqtt] broker`")]
    NoEmbeddedBroker,
    #[error("`[mqtt] failover` lists more nodes of the broker named by `[mqtt] broker`, which is not set")]
    FailoverWithoutBroker,
}

/// Where clients reach a broker.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrokerAddress {
    pub(crate) host: String,
    pub(crate) port: u16,
    /// `mqtts://`: TLS over TCP.
    pub(crate) tls: bool,
}

impl BrokerAddress {
    /// Plain MQTT at a socket address, as the embedded broker offers.
    pub fn tcp(addr: SocketAddr) -> Self {
        BrokerAddress {
            host: addr.ip().to_string(),
            port: addr.port(),
            tls: false,
        }
    }

    /// Parses `mqtt://host:port` or `mqtts://host:port`; the port defaults to 1883 or 8883.
    pub fn parse(url: &str) -> Result<Self, MqttError> {
        let bad = || MqttError::BadAddress(url.to_owned());
        let (tls, rest) = if let Some(rest) = url.strip_prefix("mqtt://") {
            (false, rest)
        } else if let Some(rest) = url.strip_prefix("mqtts://") {
            (true, rest)
        } else {
            return Err(bad());
        };
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.is_empty() || rest.contains('/') || rest.contains('@') {
            return Err(bad());
        }
        let default_port = if tls { 8883 } else { 1883 };
        // An IPv6 literal is bracketed: [::1]:1883.
        let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
            let (host, after) = v6.split_once(']').ok_or_else(bad)?;
            match after {
                "" => (host, default_port),
                _ => {
                    let port = after.strip_prefix(':').ok_or_else(bad)?;
                    (host, port.parse().map_err(|_| bad())?)
                }
            }
        } else {
            match rest.rsplit_once(':') {
                Some((host, port)) => (host, port.parse().map_err(|_| bad())?),
                None => (rest, default_port),
            }
        };
        if host.is_empty() || port == 0 {
            return Err(bad());
        }
        Ok(BrokerAddress {
            host: host.to_owned(),
            port,
            tls,
        })
    }
}

impl fmt::Display for BrokerAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = if self.tls { "mqtts" } else { "mqtt" };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

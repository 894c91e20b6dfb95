//! The `[web]` table of the configuration. Apart from the web server, so the configuration
//! (which holds it) and the web server (which reads the whole configuration) do not import
//! each other.

use axum::http::HeaderValue;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::PathBuf;

/// The `[web]` section of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct WebConfig {
    /// Where the web server listens; port 0 picks a free one.
    pub listen: SocketAddr,
    /// The built console (index.html, the wasm bundle), served at `/`.
    pub static_dir: PathBuf,
    /// The users file; created with one operator `admin` and a random password if missing.
    pub users_file: PathBuf,
    /// The token signing secret (at least 32 bytes). Better from the environment,
    /// `DDR_WEB__JWT_SECRET`, than in a file others may read. Unset: `secret_file`.
    pub jwt_secret: Option<String>,
    /// Where the secret is kept when none is configured; generated at first start, mode 0600.
    pub secret_file: PathBuf,
    /// Where the ids of logged-out tokens are kept until they expire (mode 0600), so a restart
    /// does not bring them back.
    pub revoked_file: PathBuf,
    /// How long a login token is good for, in seconds.
    pub(crate) token_ttl_secs: u64,
    /// The largest request body accepted, in bytes (larger: 413).
    pub body_limit: usize,
    /// Origins other than the gateway's own that browsers may call the API from. Empty: none.
    pub(crate) cors_origins: Vec<String>,
    /// A PEM certificate chain; with `tls_key`, the server speaks HTTPS (and WSS) only.
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of `tls_cert`.
    pub tls_key: Option<PathBuf>,
    /// Host names (without port) requests may name in `Host` besides IP addresses,
    /// `localhost` and names under `.localhost`: the names the gateway is reached by
    /// (`ddr.home.example`). Any other is refused (421), so a page rebound by DNS to the
    /// gateway's address cannot talk to it.
    pub(crate) allowed_hosts: Vec<String>,
    /// Failed logins allowed per user name and address together within `login_window_secs`.
    pub login_max_failures: usize,
    /// Failed logins allowed per address, whatever the user names, within the window.
    pub login_max_failures_per_address: usize,
    /// The window failed logins are counted in, in seconds.
    pub login_window_secs: u64,
    /// Password checks that may run at once; 0: one per CPU. Each takes ~19 MiB and a core.
    pub login_verifications: usize,
    /// How long a login waits for a free check before it is answered 503, in milliseconds.
    pub login_wait_ms: u64,
    /// How long a client has to send a request's headers, in seconds (also the longest an
    /// HTTP/1 connection stays open between requests).
    pub header_timeout_secs: u64,
    /// A connection that sends nothing for this long is closed, in seconds.
    pub idle_timeout_secs: u64,
    /// Connections open at once; past it new ones are closed at once.
    pub max_connections: usize,
    /// Connections open at once from one address.
    pub max_connections_per_address: usize,
    /// WebSocket clients at once; past it the upgrade is answered 503.
    pub max_ws_clients: usize,
    /// Updates queued for one WebSocket client; past this it gets a fresh snapshot instead.
    pub(crate) ws_queue: usize,
    /// How often the server pings a WebSocket client, in seconds; two missed pongs close it.
    pub(crate) ws_ping_secs: u64,
    /// Who may read `GET /metrics`.
    pub metrics: MetricsAccess,
    /// The bearer token `/metrics` asks for when `metrics = "token"` (at least 16 characters;
    /// give it through `DDR_WEB__METRICS_TOKEN` rather than the file).
    pub metrics_token: Option<String>,
}

/// Who may read the metrics.
#[derive(Deserialize, Serialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum MetricsAccess {
    /// Nobody: `/metrics` is 404.
    Off,
    /// Clients on the gateway's own machine (a scraper beside it, or through an SSH tunnel).
    Loopback,
    /// Anyone with `metrics_token` as a bearer token.
    Token,
}

impl Default for WebConfig {
    fn default() -> Self {
        WebConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            static_dir: PathBuf::from("static"),
            users_file: PathBuf::from("users.toml"),
            jwt_secret: None,
            secret_file: PathBuf::from("jwt-secret"),
            revoked_file: PathBuf::from("revoked-tokens.json"),
            token_ttl_secs: 12 * 3600,
            body_limit: 16 * 1024,
            cors_origins: Vec::new(),
            tls_cert: None,
            tls_key: None,
            allowed_hosts: Vec::new(),
            login_max_failures: 5,
            login_max_failures_per_address: 20,
            login_window_secs: 60,
            login_verifications: 0,
            login_wait_ms: 1000,
            header_timeout_secs: 10,
            idle_timeout_secs: 60,
            max_connections: 1024,
            max_connections_per_address: 128,
            max_ws_clients: 256,
            ws_queue: 256,
            ws_ping_secs: 20,
            metrics: MetricsAccess::Loopback,
            metrics_token: None,
        }
    }
}

impl WebConfig {
    /// Checks what serde cannot.
    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.metrics == MetricsAccess::Token
            && self
                .metrics_token
                .as_ref()
                .is_none_or(|t| t.chars().count() < 16)
        {
            return Err(
                "metrics = \"token\" needs a metrics_token of at least 16 characters".into(),
            );
        }
        if self.token_ttl_secs == 0 {
            return Err("token_ttl_secs is zero".into());
        }
        if self.login_max_failures == 0
            || self.login_max_failures_per_address == 0
            || self.login_window_secs == 0
        {
            return Err("login_max_failures, login_max_failures_per_address and login_window_secs must be above zero".into());
        }
        if self.header_timeout_secs == 0 || self.idle_timeout_secs == 0 {
            return Err("header_timeout_secs and idle_timeout_secs must be above zero".into());
        }
        if self.max_connections == 0 || self.max_connections_per_address == 0 {
            return Err(
                "max_connections and max_connections_per_address must be above zero".into(),
            );
        }
        if self.idle_timeout_secs <= 2 * self.ws_ping_secs {
            return Err("idle_timeout_secs must be longer than two ws_ping_secs, or quiet WebSocket clients are cut off".into());
        }
        if self.ws_queue == 0 || self.ws_ping_secs == 0 {
            return Err("ws_queue and ws_ping_secs must be above zero".into());
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err("tls_cert and tls_key go together".into());
        }
        if let Some(secret) = &self.jwt_secret {
            if let Some(weakness) = super::secret::secret_weakness(secret.as_bytes()) {
                return Err(format!("jwt_secret: {weakness}"));
            }
        }
        for host in &self.allowed_hosts {
            if host.is_empty()
                || !host
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-.".contains(&b))
            {
                return Err(format!("allowed_hosts: {host:?} is not a host name"));
            }
        }
        for origin in &self.cors_origins {
            if HeaderValue::from_str(origin).is_err() || !origin.contains("://") {
                return Err(format!("cors_origins: {origin:?} is not an origin"));
            }
        }
        Ok(())
    }
}

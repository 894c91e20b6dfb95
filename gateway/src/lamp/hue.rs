//! The Hue adapter: switches Philips Hue lights through the bridge's REST API.
//!
//! - API v1: `PUT {bridge}/api/{user}/lights/{id}/state` with `{"on": true}` (plus `bri` and `xy`
//!   while on, when configured). The bridge answers 200 even on failure, with
//!   `[{"error": {...}}]` in the body, so the body is read too.
//! - API v2: `PUT {bridge}/clip/v2/resource/light/{id}` with the header
//!   `hue-application-key: {user}` and `{"on": {"on": true}}` (plus `dimming` and `color`), over
//!   HTTPS; the bridge's certificate is self-signed, hence [`HueConfig::accept_invalid_certs`].
//!
//! Its own task, fed through a watch: a slow or absent bridge never holds up the blinker, and
//! when changes pile up only the latest is sent. A request that fails (timeout, refused, an
//! error status or an error in the body) is logged and the next change tries again; nothing here
//! can stop cleaning.

use serde::{Deserialize, Serialize};
use std::time::Duration;
use tokio::sync::watch;

/// The `[lamp.hue]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HueConfig {
    /// The bridge's base address, `http://192.168.1.2` (v1) or `https://192.168.1.2` (v2).
    pub bridge: String,
    /// The v1 user name, or the v2 application key, that the bridge issued when its link button
    /// was pressed.
    pub user: String,
    /// The lights to blink: v1 light numbers (`"1"`) or v2 light resource ids (UUIDs).
    pub lights: Vec<String>,
    /// Which API to use: `"v1"` or `"v2"`.
    pub api: HueApi,
    /// Brightness while on, in percent (1..=100); unset: the light's own.
    pub brightness: Option<u8>,
    /// Colour while on, as CIE xy; unset: the light's own.
    pub color: Option<HueColor>,
    /// How long to wait for the bridge per request, in (real) milliseconds.
    pub timeout_ms: u64,
    /// Accept a certificate that does not verify. A v2 bridge presents a self-signed one, so v2
    /// over HTTPS needs this; leave it off for anything else.
    pub accept_invalid_certs: bool,
}

impl Default for HueConfig {
    fn default() -> Self {
        HueConfig {
            bridge: String::new(),
            user: String::new(),
            lights: Vec::new(),
            api: HueApi::V1,
            brightness: None,
            color: None,
            timeout_ms: 1000,
            accept_invalid_certs: false,
        }
    }
}

/// The bridge's API generation.
#[derive(Deserialize, Serialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum HueApi {
    /// `/api/{user}/lights/{id}/state`, every bridge.
    #[default]
    V1,
    /// `/clip/v2/resource/light/{id}`, bridges with the v2 firmware.
    V2,
}

/// A colour in the CIE xy space both APIs take (`{ x = 0.675, y = 0.322 }` is red).
#[derive(Deserialize, Serialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HueColor {
    pub x: f64,
    pub y: f64,
}

/// A Hue setting that cannot work.
#[derive(Debug, thiserror::Error)]
pub enum HueError {
    #[error("lamp.hue.bridge must be an http:// or https:// address, not `{0}`")]
    BadBridge(String),
    #[error("lamp.hue.user must not be empty")]
    NoUser,
    #[error("lamp.hue.brightness must be 1..=100 (percent), not {0}")]
    BadBrightness(u8),
    #[error("lamp.hue.color must have x and y within 0..=1")]
    BadColor,
    #[error("the HTTP client cannot start: {0}")]
    Client(#[from] reqwest::Error),
}

impl HueConfig {
    /// Checks what can be checked before the bridge is asked anything.
    pub fn validate(&self) -> Result<(), HueError> {
        if !(self.bridge.starts_with("http://") || self.bridge.starts_with("https://")) {
            return Err(HueError::BadBridge(self.bridge.clone()));
        }
        if self.user.is_empty() {
            return Err(HueError::NoUser);
        }
        if let Some(percent) = self.brightness {
            if !(1..=100).contains(&percent) {
                return Err(HueError::BadBrightness(percent));
            }
        }
        if let Some(HueColor { x, y }) = self.color {
            if !((0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y)) {
                return Err(HueError::BadColor);
            }
        }
        Ok(())
    }

    /// The URL to PUT a light's state to.
    pub fn light_url(&self, light: &str) -> String {
        let bridge = self.bridge.trim_end_matches('/');
        match self.api {
            HueApi::V1 => format!("{bridge}/api/{}/lights/{light}/state", self.user),
            HueApi::V2 => format!("{bridge}/clip/v2/resource/light/{light}"),
        }
    }

    /// The body that switches a light on or off; brightness and colour only when switching on.
    pub fn body(&self, on: bool) -> serde_json::Value {
        use serde_json::json;
        match self.api {
            HueApi::V1 => {
                let mut body = json!({ "on": on });
                if on {
                    if let Some(percent) = self.brightness {
                        // v1 brightness runs 1..=254.
                        let bri = (f64::from(percent) * 254.0 / 100.0)
                            .round()
                            .clamp(1.0, 254.0);
                        body["bri"] = json!(bri as u8);
                    }
                    if let Some(HueColor { x, y }) = self.color {
                        body["xy"] = json!([x, y]);
                    }
                }
                body
            }
            HueApi::V2 => {
                let mut body = json!({ "on": { "on": on } });
                if on {
                    if let Some(percent) = self.brightness {
                        body["dimming"] = json!({ "brightness": f64::from(percent) });
                    }
                    if let Some(HueColor { x, y }) = self.color {
                        body["color"] = json!({ "xy": { "x": x, "y": y } });
                    }
                }
                body
            }
        }
    }
}

/// Why one request did not switch a light.
#[derive(Debug, thiserror::Error)]
enum RequestError {
    #[error("{0}")]
    Http(#[from] reqwest::Error),
    #[error("the bridge answered {0}")]
    Status(reqwest::StatusCode),
    #[error("the bridge refused: {0}")]
    Refused(String),
}

/// The errors a bridge reports in a 2xx body: v1 `[{"error": {...}}]`, v2 `{"errors": [...]}`.
fn body_errors(body: &serde_json::Value) -> Option<String> {
    let errors: Vec<String> = match body {
        serde_json::Value::Array(items) => items
            .iter()
            .filter_map(|item| item.get("error"))
            .map(|error| {
                error
                    .get("description")
                    .and_then(|d| d.as_str())
                    .map(str::to_owned)
                    .unwrap_or_else(|| error.to_string())
            })
            .collect(),
        serde_json::Value::Object(object) => object
            .get("errors")
            .and_then(|errors| errors.as_array())
            .map(|errors| {
                errors
                    .iter()
                    .map(|error| {
                        error
                            .get("description")
                            .and_then(|d| d.as_str())
                            .map(str::to_owned)
                            .unwrap_or_else(|| error.to_string())
                    })
                    .collect()
            })
            .unwrap_or_default(),
        _ => Vec::new(),
    };
    (!errors.is_empty()).then(|| errors.join("; "))
}

struct HueAdapter {
    config: HueConfig,
    http: reqwest::Client,
}

impl HueAdapter {
    async fn switch(&self, light: &str, on: bool) -> Result<(), RequestError> {
        let mut request = self
            .http
            .put(self.config.light_url(light))
            .json(&self.config.body(on));
        if self.config.api == HueApi::V2 {
            request = request.header("hue-application-key", &self.config.user);
        }
        let response = request.send().await?;
        let status = response.status();
        if !status.is_success() {
            return Err(RequestError::Status(status));
        }
        // A body that is not JSON holds no error list; the status said yes.
        let body: serde_json::Value = response.json().await.unwrap_or(serde_json::Value::Null);
        match body_errors(&body) {
            Some(errors) => Err(RequestError::Refused(errors)),
            None => Ok(()),
        }
    }

    /// Switches every light; true when all of them took it.
    async fn switch_all(&self, on: bool) -> Vec<(String, RequestError)> {
        let requests = self.config.lights.iter().map(|light| async move {
            self.switch(light, on)
                .await
                .err()
                .map(|err| (light.clone(), err))
        });
        futures_util::future::join_all(requests)
            .await
            .into_iter()
            .flatten()
            .collect()
    }
}

/// Starts the adapter. Send `Some(on)` through the returned watch; the adapter ends when it is
/// dropped, after passing on the last change.
pub fn spawn_hue(config: HueConfig) -> Result<watch::Sender<Option<bool>>, HueError> {
    config.validate()?;
    let http = reqwest::Client::builder()
        .timeout(Duration::from_millis(config.timeout_ms.max(1)))
        .connect_timeout(Duration::from_millis(config.timeout_ms.max(1)))
        .danger_accept_invalid_certs(config.accept_invalid_certs)
        .build()?;
    let (tx, mut rx) = watch::channel(None::<bool>);
    let adapter = HueAdapter { config, http };
    tokio::spawn(async move {
        // What every light was last switched to, when all took it; a change to the same state
        // (changes coalesced while a request was out) needs no request.
        let mut applied: Option<bool> = None;
        // Warn when the bridge starts failing, not at every blink while it stays down.
        let mut failing = false;
        while rx.changed().await.is_ok() {
            let Some(on) = *rx.borrow_and_update() else {
                continue;
            };
            if applied == Some(on) {
                continue;
            }
            let failures = adapter.switch_all(on).await;
            if failures.is_empty() {
                applied = Some(on);
                if failing {
                    tracing::info!(bridge = %adapter.config.bridge, "Hue bridge answering again");
                    failing = false;
                }
            } else {
                applied = None;
                for (light, err) in &failures {
                    if failing {
                        tracing::debug!(bridge = %adapter.config.bridge, light, %err, "Hue light not switched");
                    } else {
                        tracing::warn!(bridge = %adapter.config.bridge, light, %err, "Hue light not switched; trying again at the next change");
                    }
                }
                failing = true;
            }
        }
    });
    Ok(tx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn config(api: HueApi) -> HueConfig {
        HueConfig {
            bridge: "http://10.0.0.2/".into(),
            user: "abc".into(),
            lights: vec!["1".into()],
            api,
            ..HueConfig::default()
        }
    }

    #[test]
    fn v1_requests() {
        let mut c = config(HueApi::V1);
        assert_eq!(c.light_url("3"), "http://10.0.0.2/api/abc/lights/3/state");
        assert_eq!(c.body(true), json!({"on": true}));
        c.brightness = Some(100);
        c.color = Some(HueColor { x: 0.5, y: 0.25 });
        assert_eq!(
            c.body(true),
            json!({"on": true, "bri": 254, "xy": [0.5, 0.25]})
        );
        assert_eq!(c.body(false), json!({"on": false}));
        c.brightness = Some(1);
        assert_eq!(c.body(true)["bri"], json!(3));
    }

    #[test]
    fn v2_requests() {
        let mut c = config(HueApi::V2);
        assert_eq!(
            c.light_url("a-b"),
            "http://10.0.0.2/clip/v2/resource/light/a-b"
        );
        assert_eq!(c.body(false), json!({"on": {"on": false}}));
        c.brightness = Some(50);
        c.color = Some(HueColor { x: 0.5, y: 0.25 });
        assert_eq!(
            c.body(true),
            json!({"on": {"on": true}, "dimming": {"brightness": 50.0}, "color": {"xy": {"x": 0.5, "y": 0.25}}})
        );
    }

    #[test]
    fn errors_in_a_success_body_are_found() {
        let v1 =
            json!([{"error": {"type": 1, "address": "/", "description": "unauthorized user"}}]);
        assert_eq!(body_errors(&v1).as_deref(), Some("unauthorized user"));
        let ok = json!([{"success": {"/lights/1/state/on": true}}]);
        assert_eq!(body_errors(&ok), None);
        let v2 = json!({"data": [], "errors": [{"description": "device unreachable"}]});
        assert_eq!(body_errors(&v2).as_deref(), Some("device unreachable"));
        assert_eq!(
            body_errors(&json!({"data": [{"rid": "x"}], "errors": []})),
            None
        );
    }

    #[test]
    fn settings_are_checked() {
        assert!(config(HueApi::V1).validate().is_ok());
        let mut c = config(HueApi::V1);
        c.bridge = "10.0.0.2".into();
        assert!(matches!(c.validate(), Err(HueError::BadBridge(_))));
        let mut c = config(HueApi::V1);
        c.brightness = Some(0);
        assert!(matches!(c.validate(), Err(HueError::BadBrightness(0))));
        let mut c = config(HueApi::V1);
        c.color = Some(HueColor { x: 2.0, y: 0.1 });
        assert!(matches!(c.validate(), Err(HueError::BadColor)));
        let mut c = config(HueApi::V2);
        c.user.clear();
        assert!(matches!(c.validate(), Err(HueError::NoUser)));
    }
}

//! The `[lamp]` and `[lamp.hue]` settings, checked before any bridge is asked anything, and
//! the requests they make.

use serde::{Deserialize, Serialize};

/// The `[lamp]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LampConfig {
    /// How long the lamp stays on, then off, while cleaning, in milliseconds of simulated time.
    pub period_ms: u64,
    /// The MQTT topic the blinker publishes every change on, as `{"target":"lamp","on":true}`.
    pub control_topic: String,
    /// Run the mock lamp: it follows the control topic and logs "lamp on" / "lamp off".
    pub mock: bool,
    /// A Philips Hue bridge to blink real lights on; unset: no Hue.
    pub hue: Option<HueConfig>,
}

impl Default for LampConfig {
    fn default() -> Self {
        LampConfig {
            period_ms: 1000,
            control_topic: "ddr/lamp/ctrl".to_owned(),
            mock: true,
            hue: None,
        }
    }
}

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
    /// Allow v2 over plain `http://`, which sends the application key in clear (an emulator on
    /// the same host, say); refused otherwise.
    pub allow_plain_http: bool,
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
            allow_plain_http: false,
        }
    }
}

impl HueConfig {
    /// Checks what can be checked before the bridge is asked anything.
    pub(crate) fn validate(&self) -> Result<(), HueError> {
        if !(self.bridge.starts_with("http://") || self.bridge.starts_with("https://")) {
            return Err(HueError::BadBridge(self.bridge.clone()));
        }
        if self.user.is_empty() {
            return Err(HueError::NoUser);
        }
        if self.api == HueApi::V2 && self.bridge.starts_with("http://") && !self.allow_plain_http {
            return Err(HueError::KeyInClear);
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
    pub(crate) fn light_url(&self, light: &str) -> String {
        let bridge = self.bridge.trim_end_matches('/');
        match self.api {
            HueApi::V1 => format!("{bridge}/api/{}/lights/{light}/state", self.user),
            HueApi::V2 => format!("{bridge}/clip/v2/resource/light/{light}"),
        }
    }

    /// The URL that lists the bridge's lights, for the check at start.
    pub(crate) fn lights_url(&self) -> String {
        let bridge = self.bridge.trim_end_matches('/');
        match self.api {
            HueApi::V1 => format!("{bridge}/api/{}/lights", self.user),
            HueApi::V2 => format!("{bridge}/clip/v2/resource/light"),
        }
    }

    /// The body that switches a light on or off; brightness and colour only when switching on.
    pub(crate) fn body(&self, on: bool) -> serde_json::Value {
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
    #[error("bridge must be an http:// or https:// address, not `{0}`")]
    BadBridge(String),
    #[error("user must not be empty")]
    NoUser,
    #[error("api = \"v2\" over http:// would send the application key in clear: use https:// (with accept_invalid_certs for the bridge's self-signed certificate), or set allow_plain_http = true")]
    KeyInClear,
    #[error("brightness is a percent, 1 to 100, not {0}")]
    BadBrightness(u8),
    #[error("color must have x and y within 0 to 1")]
    BadColor,
    #[error("the HTTP client cannot start: {0}")]
    Client(#[from] reqwest::Error),
}

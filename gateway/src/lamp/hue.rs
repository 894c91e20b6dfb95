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
//! when changes pile up only the latest is sent. The adapter converges: a state the bridge has
//! not confirmed (timeout, refused, an error status or an error in the body) is tried again with
//! backoff until it is, after the run too, and at shutdown for at most [`FINAL_WAIT`], so a
//! bridge that is away when the run ends cannot leave the lamp on. At start it checks the bridge
//! (reachable, user accepted, every light there). Failures are said in words from the error's
//! cause, never with the request's URL, which holds the v1 credential. Nothing here can stop
//! cleaning.

pub use super::config::HueError;
use super::config::{HueApi, HueConfig};
use crate::supervisor::BridgeHealth;
use std::time::Duration;
use tokio::sync::watch;

/// Why one request did not get its answer, in words a user can act on. It never holds the
/// request's URL, which for v1 carries the bridge's credential.
#[derive(Debug, thiserror::Error)]
enum RequestError {
    #[error("{0}")]
    Network(String),
    #[error("the bridge answered {0}")]
    Status(reqwest::StatusCode),
    #[error("the bridge refused: {0}")]
    Refused(String),
}

impl RequestError {
    fn network(err: &reqwest::Error, timeout_ms: u64) -> Self {
        RequestError::Network(network_words(err, timeout_ms))
    }
}

/// What went wrong on the way to the bridge, from the error's source chain: reqwest's own
/// message names only the URL (and with it the v1 user), and refused, timed out and a bad
/// certificate all read "error sending request".
fn network_words(err: &reqwest::Error, timeout_ms: u64) -> String {
    use std::error::Error as _;
    let timed_out = format!("timed out after {timeout_ms} ms");
    let mut innermost: Option<String> = None;
    let mut source = err.source();
    while let Some(cause) = source {
        if let Some(tls) = cause.downcast_ref::<rustls::Error>() {
            return tls_words(tls);
        }
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            if let Some(tls) = io.get_ref().and_then(|e| e.downcast_ref::<rustls::Error>()) {
                return tls_words(tls);
            }
            match io.kind() {
                std::io::ErrorKind::ConnectionRefused => return "connection refused".into(),
                std::io::ErrorKind::ConnectionReset => {
                    return "the bridge closed the connection".into()
                }
                std::io::ErrorKind::TimedOut => return timed_out,
                _ => {}
            }
        }
        innermost = Some(cause.to_string());
        source = cause.source();
    }
    if err.is_timeout() {
        return timed_out;
    }
    // The TLS stack may hand its error on as text only.
    if let Some(words) = innermost.as_deref() {
        if words.contains("invalid peer certificate") {
            return format!(
                "certificate not trusted ({}; {CERT_HINT})",
                words.trim_start_matches("invalid peer certificate: ")
            );
        }
    }
    match innermost {
        Some(words) if err.is_connect() => format!("cannot connect: {words}"),
        Some(words) => words,
        None if err.is_connect() => "cannot connect".into(),
        None => "the request failed".into(),
    }
}

const CERT_HINT: &str = "set accept_invalid_certs for a bridge's self-signed certificate";

fn tls_words(err: &rustls::Error) -> String {
    match err {
        rustls::Error::InvalidCertificate(why) => {
            format!("certificate not trusted ({why:?}; {CERT_HINT})")
        }
        other => format!("TLS failed: {other}"),
    }
}

/// The errors a bridge reports in a 2xx body: v1 `[{"error": {...}}]`, v2 `{"errors": [...]}`.
fn body_errors(body: &serde_json::Value) -> Option<String> {
    let describe = |error: &serde_json::Value| {
        error
            .get("description")
            .and_then(|d| d.as_str())
            .map(str::to_owned)
            .unwrap_or_else(|| error.to_string())
    };
    let errors: Vec<String> = match body {
        serde_json::Value::Array(items) => items
            .iter()
            .filter_map(|item| item.get("error"))
            .map(describe)
            .collect(),
        serde_json::Value::Object(object) => object
            .get("errors")
            .and_then(|errors| errors.as_array())
            .map(|errors| errors.iter().map(describe).collect())
            .unwrap_or_default(),
        _ => Vec::new(),
    };
    (!errors.is_empty()).then(|| errors.join("; "))
}

/// The light ids a bridge lists: v1 `GET /api/<user>/lights` answers an object keyed by id,
/// v2 `GET /clip/v2/resource/light` answers `{"data": [{"id": ...}]}`.
fn listed_lights(api: HueApi, body: &serde_json::Value) -> Vec<String> {
    match api {
        HueApi::V1 => body
            .as_object()
            .map(|lights| lights.keys().cloned().collect())
            .unwrap_or_default(),
        HueApi::V2 => body
            .get("data")
            .and_then(|data| data.as_array())
            .map(|lights| {
                lights
                    .iter()
                    .filter_map(|light| light.get("id").and_then(|id| id.as_str()))
                    .map(str::to_owned)
                    .collect()
            })
            .unwrap_or_default(),
    }
}

/// Retries of an unconfirmed state: soon at first, then at most this far apart (real time, as
/// a bridge comes back at its own pace), so the lamp follows a returning bridge within about a
/// second.
const RETRY_MIN: Duration = Duration::from_millis(100);
const RETRY_MAX: Duration = Duration::from_millis(1000);

/// How long the adapter keeps trying to get the last wanted state confirmed once it is told
/// to end (at shutdown), so that a lamp is not left on by a bridge that was briefly away.
pub(crate) const FINAL_WAIT: Duration = Duration::from_secs(3);

struct HueAdapter {
    config: HueConfig,
    http: reqwest::Client,
}

impl HueAdapter {
    fn request(&self, method: reqwest::Method, url: String) -> reqwest::RequestBuilder {
        let request = self.http.request(method, url);
        match self.config.api {
            HueApi::V1 => request,
            HueApi::V2 => request.header("hue-application-key", &self.config.user),
        }
    }

    /// Sends `request` and reads the answer's JSON, with every failure in words.
    async fn answer(
        &self,
        request: reqwest::RequestBuilder,
    ) -> Result<serde_json::Value, RequestError> {
        let timeout_ms = self.config.timeout_ms;
        let response = request
            .send()
            .await
            .map_err(|err| RequestError::network(&err, timeout_ms))?;
        let status = response.status();
        if !status.is_success() {
            return Err(RequestError::Status(status));
        }
        // A body that is not JSON holds no error list; the status said yes.
        let body: serde_json::Value = response.json().await.unwrap_or(serde_json::Value::Null);
        match body_errors(&body) {
            Some(errors) => Err(RequestError::Refused(errors)),
            None => Ok(body),
        }
    }

    async fn switch(&self, light: &str, on: bool) -> Result<(), RequestError> {
        let request = self
            .request(reqwest::Method::PUT, self.config.light_url(light))
            .json(&self.config.body(on));
        self.answer(request).await.map(|_| ())
    }

    /// Switches every light; the lights that did not take it, and why.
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

    /// Asks the bridge for its lights: it answers, it takes the user, every configured light
    /// exists.
    async fn check(&self) -> Result<String, String> {
        let body = self
            .answer(self.request(reqwest::Method::GET, self.config.lights_url()))
            .await
            .map_err(|err| match err {
                RequestError::Refused(why) => format!("the bridge refused the user: {why}"),
                RequestError::Status(status)
                    if status == reqwest::StatusCode::UNAUTHORIZED
                        || status == reqwest::StatusCode::FORBIDDEN =>
                {
                    format!("the bridge refused the user ({status})")
                }
                other => other.to_string(),
            })?;
        let listed = listed_lights(self.config.api, &body);
        let missing: Vec<&str> = self
            .config
            .lights
            .iter()
            .filter(|light| !listed.contains(light))
            .map(String::as_str)
            .collect();
        if missing.is_empty() {
            Ok(format!(
                "reachable, user accepted, lights {} found",
                self.config.lights.join(", ")
            ))
        } else {
            Err(format!(
                "the bridge has no light {} (it has {})",
                missing.join(", "),
                if listed.is_empty() {
                    "none".to_owned()
                } else {
                    listed.join(", ")
                }
            ))
        }
    }
}

/// The running Hue adapter.
#[derive(Debug)]
pub struct Hue {
    /// The state the lights should be in. Dropping it ends the adapter once that state is
    /// confirmed, or after [`FINAL_WAIT`].
    pub wanted: watch::Sender<Option<bool>>,
    /// How the bridge is doing.
    pub health: watch::Receiver<BridgeHealth>,
    /// The adapter's task.
    pub task: tokio::task::JoinHandle<()>,
}

/// Starts the adapter: it checks the bridge, then converges on the wanted state, trying again
/// with backoff until every light has confirmed it; only the latest wanted state counts.
pub fn spawn_hue(config: HueConfig) -> Result<Hue, HueError> {
    config.validate()?;
    let http = reqwest::Client::builder()
        .timeout(Duration::from_millis(config.timeout_ms.max(1)))
        .connect_timeout(Duration::from_millis(config.timeout_ms.max(1)))
        .danger_accept_invalid_certs(config.accept_invalid_certs)
        // The key goes to the configured bridge and nowhere else: a bridge never redirects,
        // and following one would hand the key (v2's header) to whoever it names.
        .redirect(reqwest::redirect::Policy::none())
        .build()?;
    let (wanted, wanted_rx) = watch::channel(None::<bool>);
    let (health_tx, health) = watch::channel(BridgeHealth {
        bridge: config.bridge.clone(),
        ..BridgeHealth::default()
    });
    let adapter = HueAdapter { config, http };
    let task = tokio::spawn(converge(adapter, wanted_rx, health_tx));
    Ok(Hue {
        wanted,
        health,
        task,
    })
}

async fn converge(
    adapter: HueAdapter,
    mut wanted_rx: watch::Receiver<Option<bool>>,
    health: watch::Sender<BridgeHealth>,
) {
    let bridge = adapter.config.bridge.clone();
    let checked = adapter.check().await;
    match &checked {
        Ok(found) => tracing::info!(%bridge, "Hue bridge: {found}"),
        Err(problem) => tracing::warn!(%bridge, "Hue bridge: {problem}"),
    }
    health.send_modify(|h| {
        h.error = checked.as_ref().err().cloned();
        h.check = Some(checked);
    });
    let mut wanted = *wanted_rx.borrow_and_update();
    // What every light last confirmed.
    let mut confirmed: Option<bool> = None;
    let mut backoff = shared::Backoff::new(RETRY_MIN, RETRY_MAX);
    // Set once the owner is gone: the moment to give up on an unconfirmed state.
    let mut give_up_at: Option<tokio::time::Instant> = None;
    loop {
        if let Some(on) = wanted.filter(|&on| confirmed != Some(on)) {
            let failures = adapter.switch_all(on).await;
            match failures.first() {
                None => {
                    confirmed = Some(on);
                    backoff.reset();
                    let was_failing = health.borrow().error.is_some();
                    if was_failing {
                        tracing::info!(%bridge, "Hue bridge answering again");
                    }
                    health.send_modify(|h| {
                        h.confirmed += 1;
                        h.error = None;
                    });
                }
                Some((light, err)) => {
                    metrics::counter!(crate::metrics::HUE_ERRORS).increment(failures.len() as u64);
                    let words = if failures.len() > 1 {
                        format!("light {light}: {err} (and {} more)", failures.len() - 1)
                    } else {
                        format!("light {light}: {err}")
                    };
                    // Logged once per change of health, not at every attempt.
                    if health.borrow().error.as_deref() != Some(words.as_str()) {
                        tracing::warn!(%bridge, "Hue lamp not switched {}: {words}; retrying", if on { "on" } else { "off" });
                    } else {
                        tracing::debug!(%bridge, "Hue lamp still not switched: {words}");
                    }
                    health.send_if_modified(|h| {
                        let changed = h.error.as_deref() != Some(words.as_str());
                        h.error = Some(words);
                        changed
                    });
                }
            }
        }
        let settled = wanted.is_none() || confirmed == wanted;
        if let Some(at) = give_up_at {
            if settled {
                break;
            }
            if tokio::time::Instant::now() >= at {
                let words = unconfirmed_at_shutdown(health.borrow().error.as_deref());
                tracing::warn!(%bridge, "{words}");
                break;
            }
        }
        let retry = (!settled).then(|| backoff.next_wait(rand::random()));
        tokio::select! {
            changed = wanted_rx.changed(), if give_up_at.is_none() => match changed {
                Ok(()) => wanted = *wanted_rx.borrow_and_update(),
                Err(_) => give_up_at = Some(tokio::time::Instant::now() + FINAL_WAIT),
            },
            _ = tokio::time::sleep(retry.unwrap_or_default()), if retry.is_some() => {}
        }
    }
}

/// What the log says when the shutdown's wait for the bridge ends with the lamp unconfirmed:
/// what the bridge last said, since a 401 or an untrusted certificate is an answer; "did not
/// answer" only when nothing came back.
fn unconfirmed_at_shutdown(last_error: Option<&str>) -> String {
    match last_error {
        Some(error) => format!(
            "Hue lamp left unconfirmed at the shutdown, after {FINAL_WAIT:?} of trying: {error}"
        ),
        None => format!(
            "Hue lamp left unconfirmed: the bridge did not answer within {FINAL_WAIT:?} of the shutdown"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lamp::config::HueColor;
    use serde_json::json;

    #[test]
    fn the_shutdown_says_what_the_bridge_answered() {
        let refused =
            unconfirmed_at_shutdown(Some("light 1: the bridge answered 401 Unauthorized"));
        assert!(refused.contains("401"), "{refused}");
        assert!(!refused.contains("did not answer"), "{refused}");
        let silent = unconfirmed_at_shutdown(None);
        assert!(silent.contains("did not answer"), "{silent}");
    }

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
        // The v2 key goes in a header: never over plain HTTP unless asked for.
        let mut c = config(HueApi::V2);
        assert!(matches!(c.validate(), Err(HueError::KeyInClear)));
        c.allow_plain_http = true;
        assert!(c.validate().is_ok());
        c.allow_plain_http = false;
        c.bridge = "https://10.0.0.2".into();
        assert!(c.validate().is_ok());
    }

    #[test]
    fn the_check_finds_the_listed_lights() {
        let v1 = json!({"1": {"name": "a"}, "4": {"name": "b"}});
        assert_eq!(listed_lights(HueApi::V1, &v1), vec!["1", "4"]);
        let v2 = json!({"errors": [], "data": [{"id": "x-1"}, {"id": "y-2"}]});
        assert_eq!(listed_lights(HueApi::V2, &v2), vec!["x-1", "y-2"]);
        assert!(listed_lights(HueApi::V2, &json!([])).is_empty());
        let c = config(HueApi::V1);
        assert_eq!(c.lights_url(), "http://10.0.0.2/api/abc/lights");
    }
}

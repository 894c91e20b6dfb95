//! A fake Philips Hue bridge, shared by the device tests and the system tests: an axum router
//! that records every request it is sent (in simulated time, by the test's clock) and answers
//! as told.

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use gateway::clock::Clock;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::sync::watch;

/// What the fake bridge answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BridgeAnswer {
    /// 200 with a v1 success list.
    Success,
    /// 200 with a v1 error list, as a bridge does for an unknown user.
    V1Error,
    /// 503.
    Unavailable,
}

/// One request the fake bridge received.
#[derive(Clone, Debug)]
pub struct HueRequest {
    pub method: String,
    pub path: String,
    /// Header names in lower case.
    pub headers: Vec<(String, String)>,
    /// The JSON body, `null` if there was none.
    pub body: serde_json::Value,
    /// Simulated time it arrived, by the clock the bridge was started with.
    pub at: Duration,
}

impl HueRequest {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The `on` a v1 (`{"on":true}`) or v2 (`{"on":{"on":true}}`) body asks for.
    pub fn on(&self) -> bool {
        match &self.body["on"] {
            serde_json::Value::Bool(on) => *on,
            other => other["on"].as_bool().expect("an on field"),
        }
    }
}

#[derive(Clone)]
struct Recorder {
    answer: BridgeAnswer,
    clock: Clock,
    seen: watch::Sender<Vec<HueRequest>>,
}

/// The bridge on a free loopback port; it stops with the test's runtime.
pub struct HueBridge {
    pub addr: SocketAddr,
    seen: watch::Receiver<Vec<HueRequest>>,
    /// How many requests [`HueBridge::next_request`] has handed out.
    taken: usize,
}

impl HueBridge {
    pub async fn start(answer: BridgeAnswer, clock: Clock) -> HueBridge {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (seen, watching) = watch::channel(Vec::new());
        let router = axum::Router::new().fallback(record).with_state(Recorder {
            answer,
            clock,
            seen,
        });
        tokio::spawn(async move { axum::serve(listener, router).await.ok() });
        HueBridge {
            addr,
            seen: watching,
            taken: 0,
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Every request so far, oldest first.
    pub fn requests(&self) -> Vec<HueRequest> {
        self.seen.borrow().clone()
    }

    /// The next request not handed out yet, waiting for it if need be.
    pub async fn next_request(&mut self) -> HueRequest {
        let taken = self.taken;
        let seen = self
            .seen
            .wait_for(|seen| seen.len() > taken)
            .await
            .expect("the bridge is running");
        self.taken += 1;
        seen[taken].clone()
    }

    /// Waits until the requests so far satisfy `done`, and returns them.
    pub async fn wait_for(&self, done: impl Fn(&[HueRequest]) -> bool) -> Vec<HueRequest> {
        let mut seen = self.seen.clone();
        let requests = seen
            .wait_for(|seen| done(seen))
            .await
            .expect("the bridge is running");
        requests.clone()
    }
}

async fn record(
    State(recorder): State<Recorder>,
    method: Method,
    uri: Uri,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let request = HueRequest {
        method: method.to_string(),
        path: uri.path().to_owned(),
        headers: headers
            .iter()
            .map(|(name, value)| {
                let value = String::from_utf8_lossy(value.as_bytes()).into_owned();
                (name.as_str().to_owned(), value)
            })
            .collect(),
        body: serde_json::from_slice(&body).unwrap_or(serde_json::Value::Null),
        at: recorder.clock.now(),
    };
    recorder.seen.send_modify(|seen| seen.push(request));
    let json = [("content-type", "application/json")];
    match recorder.answer {
        BridgeAnswer::Success => (
            StatusCode::OK,
            json,
            r#"[{"success":{"/lights/1/state/on":true}}]"#,
        )
            .into_response(),
        BridgeAnswer::V1Error => (
            StatusCode::OK,
            json,
            r#"[{"error":{"type":1,"address":"/lights/1/state","description":"unauthorized user"}}]"#,
        )
            .into_response(),
        BridgeAnswer::Unavailable => (
            StatusCode::SERVICE_UNAVAILABLE,
            json,
            r#"{"errors":[{"description":"busy"}]}"#,
        )
            .into_response(),
    }
}

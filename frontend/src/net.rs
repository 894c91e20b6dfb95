//! The gateway over HTTP and the WebSocket, with errors in words a user understands.

use futures_util::{SinkExt, StreamExt};
use gloo::net::http::{Request, Response};
use gloo::net::websocket::{futures::WebSocket, Message};
use serde::de::DeserializeOwned;
use shared::api::{
    route, ClientMessage, ConfigView, ErrorBody, ErrorCode, FleetOverview, LoginRequest,
    LoginResponse, RunDetail, RunsPage, SavedMap, ServerMessage,
};
use shared::state::{Refusal, Refusals};
use shared::TileMap;
use std::cell::Cell;
use std::rc::Rc;

/// A REST call that did not do what was asked.
#[derive(Clone, Debug, PartialEq)]
pub enum CallError {
    /// The token is missing, expired or revoked: log in again.
    Unauthorized(String),
    /// START was refused, with every reason.
    Refused(Vec<Refusal>),
    /// Anything else, as a sentence.
    Failed(String),
}

impl CallError {
    pub fn sentence(&self) -> String {
        match self {
            CallError::Unauthorized(m) => m.clone(),
            CallError::Refused(why) => format!("START refused: {}.", Refusals(why)),
            CallError::Failed(m) => m.clone(),
        }
    }
}

const UNREACHABLE: &str = "The gateway cannot be reached. Check that it is running and that \
                           this device is on its network.";

async fn error_of(response: Response) -> CallError {
    let status = response.status();
    let retry = response
        .headers()
        .get("retry-after")
        .and_then(|s| s.trim().parse::<u64>().ok());
    let Ok(body) = response.json::<ErrorBody>().await else {
        return CallError::Failed(format!("The gateway answered {status}."));
    };
    match body.error {
        ErrorCode::Unauthorized => CallError::Unauthorized(body.message),
        ErrorCode::Refused => CallError::Refused(body.refusals),
        ErrorCode::TooManyRequests => CallError::Failed(match retry {
            Some(s) => format!("Too many attempts. Try again in {s} s."),
            None => "Too many attempts. Try again in a minute.".into(),
        }),
        _ => CallError::Failed(body.message),
    }
}

/// `POST /api/login`, with the wrong-password case in plain words.
pub async fn login(username: String, password: String) -> Result<LoginResponse, String> {
    let request = Request::post(route::LOGIN)
        .json(&LoginRequest { username, password })
        .map_err(|e| e.to_string())?;
    let response = request.send().await.map_err(|_| UNREACHABLE.to_string())?;
    match response.status() {
        200 => response.json::<LoginResponse>().await.map_err(|e| {
            format!("The gateway sent an answer this console does not understand: {e}")
        }),
        401 => Err("Wrong user name or password.".into()),
        _ => Err(error_of(response).await.sentence()),
    }
}

pub async fn logout(token: &str) {
    // Best effort: the token is forgotten here whatever the gateway says.
    let _ = Request::post(route::LOGOUT)
        .header("authorization", &format!("Bearer {token}"))
        .send()
        .await;
}

/// `POST /api/clean/start` or `/api/clean/stop`.
pub async fn command(token: &str, start: bool) -> Result<(), CallError> {
    let path = if start {
        route::CLEAN_START
    } else {
        route::CLEAN_STOP
    };
    post(token, path).await
}

/// START (`true`) or STOP for one robot of a fleet's site.
pub async fn fleet_command(token: &str, robot: &str, start: bool) -> Result<(), CallError> {
    let route = if start {
        route::FLEET_START
    } else {
        route::FLEET_STOP
    };
    post(token, &route.replace("{robot}", robot)).await
}

async fn post(token: &str, path: &str) -> Result<(), CallError> {
    let response = Request::post(path)
        .header("authorization", &format!("Bearer {token}"))
        .send()
        .await
        .map_err(|_| CallError::Failed(UNREACHABLE.into()))?;
    if response.ok() {
        Ok(())
    } else {
        Err(error_of(response).await)
    }
}

async fn get(token: &str, path: &str) -> Result<Response, CallError> {
    let response = Request::get(path)
        .header("authorization", &format!("Bearer {token}"))
        .send()
        .await
        .map_err(|_| CallError::Failed(UNREACHABLE.into()))?;
    Ok(response)
}

/// `GET /api/fleet/robots`: a fleet's robots, and which of them the user may START and STOP.
pub async fn fleet_robots(token: &str) -> Result<FleetOverview, CallError> {
    answer(get(token, route::FLEET_ROBOTS).await?).await
}

/// `GET /api/config`: the time scale, for the elapsed time between updates, and how many
/// events the gateway keeps, so the console keeps as many.
pub async fn config(token: &str) -> Result<ConfigView, CallError> {
    answer(get(token, route::CONFIG).await?).await
}

/// `GET /api/maps/saved`: `None` until a run has completed.
pub async fn saved_map(token: &str) -> Result<Option<TileMap>, CallError> {
    let response = get(token, route::SAVED_MAP).await?;
    match response.status() {
        404 => Ok(None),
        200 => response
            .json::<SavedMap>()
            .await
            .map(|s| Some(s.map))
            .map_err(|e| CallError::Failed(e.to_string())),
        _ => Err(error_of(response).await),
    }
}

/// The body of a good answer, or the error of any other.
async fn answer<T: DeserializeOwned>(response: Response) -> Result<T, CallError> {
    if !response.ok() {
        return Err(error_of(response).await);
    }
    response.json().await.map_err(|e| {
        CallError::Failed(format!(
            "The gateway sent an answer this console does not understand: {e}"
        ))
    })
}

/// `GET /api/runs`: a page of `limit` runs older than `before` (the newest without it); on a
/// fleet, narrowed by `filter`.
pub async fn runs(
    token: &str,
    before: Option<i64>,
    limit: u32,
    filter: &crate::history::RunFilter,
) -> Result<RunsPage, CallError> {
    let filter = filter.query();
    let path = match before {
        Some(before) => format!("{}?limit={limit}&before={before}{filter}", route::RUNS),
        None => format!("{}?limit={limit}{filter}", route::RUNS),
    };
    answer(get(token, &path).await?).await
}

/// `GET /api/runs/{id}`: a run with its learned map and the robot's path.
pub async fn run(token: &str, id: i64) -> Result<RunDetail, CallError> {
    let path = route::RUN.replace("{id}", &id.to_string());
    answer(get(token, &path).await?).await
}

/// What the socket task reports.
pub enum SocketEvent {
    Opened,
    Message(ServerMessage),
    /// Closed or failed; the console reconnects.
    Closed,
}

/// The URL of the WebSocket at `path` of the page's own gateway or fleet.
fn ws_url(path: &str) -> Option<String> {
    let location = web_sys::window()?.location();
    let scheme = if location.protocol().ok()? == "https:" {
        "wss"
    } else {
        "ws"
    };
    Some(format!("{scheme}://{}{path}", location.host().ok()?))
}

/// Opens the live socket at `path` ([`route::WS`], or a fleet robot's), authenticates with the first message and reports what it hears until
/// it closes or `generation` moves on (the console dropped it), then drops it. Frames that do
/// not decode are logged and skipped.
///
/// The socket offers no subprotocol: a proxy that upgrades without echoing one (trunk's does)
/// makes the browser refuse the handshake. So the token goes in a first `auth` message, never
/// in the URL, where it would end up in logs and history.
pub fn open_socket(
    token: &str,
    path: &str,
    generation: Rc<Cell<u64>>,
    report: impl Fn(SocketEvent) + 'static,
) {
    let mine = generation.get();
    let socket = ws_url(path).and_then(|url| WebSocket::open(&url).ok());
    let auth = serde_json::to_string(&ClientMessage::Auth {
        token: token.to_owned(),
    })
    .ok();
    wasm_bindgen_futures::spawn_local(async move {
        let (Some(mut socket), Some(auth)) = (socket, auth) else {
            report(SocketEvent::Closed);
            return;
        };
        // Sending waits for the socket to open, and fails if it never does.
        if socket.send(Message::Text(auth)).await.is_err() {
            if generation.get() == mine {
                report(SocketEvent::Closed);
            }
            return;
        }
        report(SocketEvent::Opened);
        while let Some(frame) = socket.next().await {
            if generation.get() != mine {
                return;
            }
            let text = match frame {
                Ok(Message::Text(text)) => text,
                Ok(Message::Bytes(_)) => continue,
                Err(_) => break,
            };
            match serde_json::from_str::<ServerMessage>(&text) {
                Ok(message) => report(SocketEvent::Message(message)),
                Err(e) => web_sys::console::warn_1(&format!("dropped a frame: {e}").into()),
            }
        }
        if generation.get() == mine {
            report(SocketEvent::Closed);
        }
    });
}

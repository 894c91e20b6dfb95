//! The messages of the gateway's REST API and live WebSocket, shared with the browser.
//!
//! The console decodes exactly what the gateway encodes, so both ends agree by construction.
//! Serde types only: nothing here does I/O.

use crate::state::{LogEntry, Refusal, Settings, State, Update};
use crate::{Pos, Pose, Tile, TileMap};
use serde::{Deserialize, Serialize};

/// Every path the gateway serves, for the gateway's router and the console's calls alike.
pub mod route {
    pub const HEALTH: &str = "/api/health";
    /// Prometheus metrics; outside `/api`, where scrapers look.
    pub const METRICS: &str = "/metrics";
    pub const LOGIN: &str = "/api/login";
    pub const LOGOUT: &str = "/api/logout";
    pub const STATUS: &str = "/api/status";
    pub const CLEAN_START: &str = "/api/clean/start";
    pub const CLEAN_STOP: &str = "/api/clean/stop";
    pub const MAP: &str = "/api/map";
    pub const SAVED_MAP: &str = "/api/maps/saved";
    pub const EVENTS: &str = "/api/events";
    /// The run history, newest first, paged with `before` and `limit`.
    pub const RUNS: &str = "/api/runs";
    /// One run with its map and path.
    pub const RUN: &str = "/api/runs/{id}";
    /// One run as a file: `format=json` (with its events) or `format=csv` (its path).
    pub const RUN_EXPORT: &str = "/api/runs/{id}/export";
    pub const CONFIG: &str = "/api/config";
    pub const OPENAPI: &str = "/api/openapi.json";
    /// The live WebSocket.
    pub const WS: &str = "/ws";
    /// On a fleet: a card per robot of the site.
    pub const FLEET_ROBOTS: &str = "/api/fleet/robots";
    /// On a fleet: one robot's card and its whole state.
    pub const FLEET_ROBOT: &str = "/api/fleet/robots/{robot}";
    /// On a fleet: START for one robot, sent to its gateway signed.
    pub const FLEET_START: &str = "/api/fleet/robots/{robot}/start";
    /// On a fleet: STOP for one robot.
    pub const FLEET_STOP: &str = "/api/fleet/robots/{robot}/stop";
    /// On a fleet: one robot's live view, a [`super::ServerMessage::Snapshot`] of its whole
    /// state each time it changes.
    pub const FLEET_ROBOT_WS: &str = "/ws/robots/{robot}";

    /// A fleet robot's live view, for `robot`.
    pub fn fleet_robot_ws(robot: &str) -> String {
        FLEET_ROBOT_WS.replace("{robot}", robot)
    }
}

/// A WebSocket subprotocol a client may offer; the gateway selects it on upgrade. The console
/// offers none: proxies that do not echo it make browsers refuse the handshake.
pub const WS_PROTOCOL: &str = "ddr.v1";
/// A second subprotocol `bearer.<token>` carries the token, so it never appears in a URL.
pub const WS_TOKEN_PREFIX: &str = "bearer.";

/// What a user may do: watch, or also START and STOP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Viewer,
    Operator,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
        }
    }
}

/// `POST /api/login`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoginRequest {
    pub username: String,
    pub password: String,
}

/// The answer to a good login.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoginResponse {
    /// A JWT to send as `Authorization: Bearer <token>`.
    pub token: String,
    /// Always `Bearer`.
    pub token_type: String,
    /// When the token expires, seconds since the Unix epoch.
    pub expires_at: u64,
    pub username: String,
    pub role: Role,
}

/// The stable code of an error, in a REST error body and in a WebSocket error message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// A malformed request (400).
    BadRequest,
    /// No token, or one that is bad, expired or revoked (401; on the socket, before it
    /// closes): log in again.
    Unauthorized,
    /// A viewer asked for what only operators may do (403).
    Forbidden,
    /// No such route, file or saved map (404).
    NotFound,
    /// START while a run is going (409).
    AlreadyRunning,
    /// STOP with no run going (409).
    NotRunning,
    /// START refused by its conditions, with every reason in `refusals` (422).
    Refused,
    /// The body is over the limit (413).
    PayloadTooLarge,
    /// Too many failed logins; `Retry-After` says when to try again (429).
    TooManyRequests,
    /// The gateway is shutting down (503; on the socket, before it closes).
    Unavailable,
    /// Something failed inside the gateway (500).
    Internal,
    /// A code this build does not know, from a newer gateway.
    #[serde(other)]
    Other,
}

/// Every error answer: a stable code for programs and a sentence for people.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: ErrorCode,
    pub message: String,
    /// Why START was refused: every reason, when `error` is `refused`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub refusals: Vec<Refusal>,
}

/// `GET /api/health`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Health {
    /// `ok` while the application runs.
    pub status: String,
    pub version: String,
}

/// `GET /api/status`: the whole state with its place in the update sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub seq: u64,
    pub state: State,
}

/// One robot of a site as the fleet's overview shows it, from what its gateway last published.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FleetRobot {
    /// Its name on the site.
    pub robot: String,
    /// Whether its gateway is connected to the site (its last will says when it vanished).
    pub online: bool,
    /// The fleet's wall-clock time, in ms since the Unix epoch, when it was last heard.
    pub seen_ms: u64,
    /// `None` until its first state arrives.
    pub phase: Option<crate::state::Phase>,
    pub reason: Option<crate::state::EndReason>,
    /// Cleaned tiles, of those known to be reachable so far, of all.
    pub cleaned: usize,
    pub reachable: usize,
    pub tiles: usize,
    pub temperature: Option<f64>,
    pub lamp_on: bool,
    /// What would refuse a START now.
    pub refusals: Vec<Refusal>,
    pub started_at_ms: Option<u64>,
    pub ended_at_ms: Option<u64>,
    /// The map it is learning and where it stands, for the card's small live map; `None` until
    /// its first state arrives.
    #[serde(default)]
    pub map: Option<TileMap>,
    #[serde(default)]
    pub pose: Option<Pose>,
}

/// What changed on one robot's card since the frame before, for a fleet's overview: its name and
/// each field that changed (absent: unchanged; `null`: now none), and of its map only the tiles
/// that changed, so a card whose robot moved one tile costs its progress, pose and that tile,
/// not the whole card. With thousands of viewers, these bytes are what the fleet's frames cost.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CardChange {
    pub robot: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub online: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seen_ms: Option<u64>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub phase: Option<Option<crate::state::Phase>>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub reason: Option<Option<crate::state::EndReason>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cleaned: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reachable: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tiles: Option<usize>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub temperature: Option<Option<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lamp_on: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refusals: Option<Vec<Refusal>>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub started_at_ms: Option<Option<u64>>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub ended_at_ms: Option<Option<u64>>,
    /// The whole map, when it came, went or changed size.
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub map: Option<Option<TileMap>>,
    /// The tiles that changed on a map of the same size.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub map_tiles: Vec<(Pos, Tile)>,
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub pose: Option<Option<Pose>>,
}

/// A field that is there, even as `null`: `Some(None)`, where a missing one is `None`.
fn present<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(deserializer).map(Some)
}

/// Why a [`CardChange`] could not be applied.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum CardChangeError {
    #[error("robot {0}: a change to a card not known, without the whole card")]
    Unknown(String),
    #[error("robot {0}: a tile changed off its map")]
    Tile(String),
}

/// The new value when it differs from the old (or there was no old).
fn changed<T: PartialEq + Clone>(old: Option<&T>, new: &T) -> Option<T> {
    (old != Some(new)).then(|| new.clone())
}

impl CardChange {
    /// The change from `old` (`None` for a robot new to the overview: the whole card) to `new`.
    pub fn between(old: Option<&FleetRobot>, new: &FleetRobot) -> CardChange {
        let old_map = old.and_then(|o| o.map.as_ref());
        let (map, map_tiles) = match (old_map, &new.map) {
            (Some(before), Some(after))
                if before.width() == after.width() && before.height() == after.height() =>
            {
                let tiles = after
                    .iter()
                    .filter(|&(pos, tile)| before.get(pos) != Some(tile))
                    .collect();
                (None, tiles)
            }
            _ => (changed(old.map(|o| &o.map), &new.map), Vec::new()),
        };
        CardChange {
            robot: new.robot.clone(),
            online: changed(old.map(|o| &o.online), &new.online),
            seen_ms: changed(old.map(|o| &o.seen_ms), &new.seen_ms),
            phase: changed(old.map(|o| &o.phase), &new.phase),
            reason: changed(old.map(|o| &o.reason), &new.reason),
            cleaned: changed(old.map(|o| &o.cleaned), &new.cleaned),
            reachable: changed(old.map(|o| &o.reachable), &new.reachable),
            tiles: changed(old.map(|o| &o.tiles), &new.tiles),
            temperature: changed(old.map(|o| &o.temperature), &new.temperature),
            lamp_on: changed(old.map(|o| &o.lamp_on), &new.lamp_on),
            refusals: changed(old.map(|o| &o.refusals), &new.refusals),
            started_at_ms: changed(old.map(|o| &o.started_at_ms), &new.started_at_ms),
            ended_at_ms: changed(old.map(|o| &o.ended_at_ms), &new.ended_at_ms),
            map,
            map_tiles,
            pose: changed(old.map(|o| &o.pose), &new.pose),
        }
    }

    /// `old` (`None` for a robot not known yet) with this change made.
    pub fn apply(&self, old: Option<&FleetRobot>) -> Result<FleetRobot, CardChangeError> {
        let unknown = || CardChangeError::Unknown(self.robot.clone());
        // A field changed, or as it was; a card not known must come whole.
        fn take<T: Clone>(change: &Option<T>, old: Option<&T>) -> Option<T> {
            change.clone().or_else(|| old.cloned())
        }
        let mut map = take(&self.map, old.map(|o| &o.map)).flatten();
        if !self.map_tiles.is_empty() {
            let tiles = map.as_mut().ok_or_else(unknown)?;
            for &(pos, tile) in &self.map_tiles {
                tiles
                    .set(pos, tile)
                    .ok_or_else(|| CardChangeError::Tile(self.robot.clone()))?;
            }
        }
        Ok(FleetRobot {
            robot: self.robot.clone(),
            online: take(&self.online, old.map(|o| &o.online)).ok_or_else(unknown)?,
            seen_ms: take(&self.seen_ms, old.map(|o| &o.seen_ms)).ok_or_else(unknown)?,
            phase: take(&self.phase, old.map(|o| &o.phase)).flatten(),
            reason: take(&self.reason, old.map(|o| &o.reason)).flatten(),
            cleaned: take(&self.cleaned, old.map(|o| &o.cleaned)).ok_or_else(unknown)?,
            reachable: take(&self.reachable, old.map(|o| &o.reachable)).ok_or_else(unknown)?,
            tiles: take(&self.tiles, old.map(|o| &o.tiles)).ok_or_else(unknown)?,
            temperature: take(&self.temperature, old.map(|o| &o.temperature)).flatten(),
            lamp_on: take(&self.lamp_on, old.map(|o| &o.lamp_on)).ok_or_else(unknown)?,
            refusals: take(&self.refusals, old.map(|o| &o.refusals)).ok_or_else(unknown)?,
            started_at_ms: take(&self.started_at_ms, old.map(|o| &o.started_at_ms)).flatten(),
            ended_at_ms: take(&self.ended_at_ms, old.map(|o| &o.ended_at_ms)).flatten(),
            map,
            pose: take(&self.pose, old.map(|o| &o.pose)).flatten(),
        })
    }
}

/// `GET /api/fleet/robots`: every robot of the site, and what the caller may do with each.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FleetOverview {
    pub site: String,
    pub robots: Vec<FleetRobot>,
    /// The robots the caller may START and STOP.
    pub operates: Vec<String>,
}

/// `GET /api/fleet/robots/{robot}`: one card and the robot's whole state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FleetRobotDetail {
    pub card: FleetRobot,
    pub state: Option<State>,
}

/// `GET /api/maps/saved`: the map saved by the last completed run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedMap {
    pub map: TileMap,
    /// The file's text (`ddr-map v1 WxH`, then one row per line).
    pub text: String,
}

/// `GET /api/config`: the settings that are not secret.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfigView {
    pub settings: Settings,
    /// Simulated time runs this many times faster than real time.
    pub time_scale: f64,
    /// How many events the log keeps.
    pub events_kept: usize,
}

/// The most runs or events one page of history holds; `limit` is 1 to this.
pub const MAX_PAGE: u32 = 200;

/// One run in the history, as `GET /api/runs` lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub id: i64,
    /// On a fleet: the robot whose run it was; a gateway's own history leaves it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    pub started_by: String,
    /// Wall-clock start, RFC 3339 with the time zone offset the gateway had then.
    pub started_at: String,
    /// Wall-clock end; `None` while the run is going.
    pub ended_at: Option<String>,
    /// How it ended: the `kind` of its end reason (`completed`, `stopped`, `too_hot`, …), or
    /// `interrupted` when the gateway stopped without ending it; `None` while it is going.
    pub outcome: Option<String>,
    /// Why it ended, in words (the console's and the log's sentence).
    pub reason: Option<String>,
    pub actions: u64,
    pub bumps: u64,
    pub tiles_cleaned: u32,
    /// The tiles known to be reachable when it ended.
    pub tiles_reachable: u32,
    /// How long it ran, in gateway time (wall time unless `time_scale` is not 1).
    pub duration_ms: Option<u64>,
}

/// `GET /api/runs/{id}`: a run with the map it learned and the path the robot took.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunDetail {
    #[serde(flatten)]
    pub summary: RunSummary,
    /// The learned map at the end; `None` for a run that has not ended.
    pub map: Option<TileMap>,
    /// Every tile pose the robot stood in, from the start pose on. While the run is going, and
    /// for a run the gateway never ended, as far as it has been written (in chunks of at least
    /// 32 poses).
    pub path: Vec<Pose>,
}

/// `GET /api/runs`: a page of runs, newest first. `next_before` is the `before` of the next
/// (older) page; `None` on the last one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunsPage {
    pub runs: Vec<RunSummary>,
    pub next_before: Option<i64>,
}

/// One event of the history.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistoryEvent {
    pub id: i64,
    /// On a fleet: the robot it happened to; a gateway's own history leaves it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// Wall-clock time, RFC 3339 with the time zone offset the gateway had then.
    pub at: String,
    /// The run it happened in, if any.
    pub run: Option<i64>,
    #[serde(flatten)]
    pub entry: LogEntry,
}

/// `GET /api/events`: a page of events, newest first, as [`RunsPage`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventsPage {
    pub events: Vec<HistoryEvent>,
    pub next_before: Option<i64>,
}

/// `GET /api/runs/{id}/export?format=json`: the run and its events, oldest first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunExport {
    pub run: RunDetail,
    pub events: Vec<HistoryEvent>,
}

/// From the gateway to a console over the WebSocket.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// The whole state as of update `seq`: first, and again whenever the client fell behind.
    Snapshot { seq: u64, state: Box<State> },
    /// One change, to apply when `seq` is above the last one applied.
    Update { seq: u64, update: Update },
    /// A fleet's whole overview as of change `seq`: first, and again whenever the client fell
    /// behind. A fleet sends these and [`ServerMessage::Robots`] instead of a robot's state.
    Fleet {
        seq: u64,
        site: String,
        robots: Vec<FleetRobot>,
    },
    /// What changed on each card that changed in a fleet's change `seq`, to apply when `seq` is
    /// the next one.
    Robots { seq: u64, changes: Vec<CardChange> },
    /// The answer to a [`ClientMessage::Ping`].
    Pong { nonce: u64 },
    /// Sent before the gateway closes the socket: `unauthorized` (a bad, expired or revoked
    /// token) or `unavailable` (shutting down).
    Error { error: ErrorCode, message: String },
}

/// From a console to the gateway. There is deliberately no command here (R-NoManual):
/// START and STOP go through the REST API, and nothing else drives the robot.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    /// The token, as the first message, when it did not come in the subprotocol header.
    Auth { token: String },
    /// An application-level heartbeat for browsers, which cannot send WebSocket pings.
    Ping { nonce: u64 },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn card(cleaned: usize) -> FleetRobot {
        let mut map = TileMap::new(3, 2).expect("a 3×2 map");
        for x in 0..cleaned as u16 {
            map.set(Pos::new(x, 0), Tile::Cleaned);
        }
        FleetRobot {
            robot: "kitchen".into(),
            online: true,
            seen_ms: 10 + cleaned as u64,
            phase: Some(crate::state::Phase::Cleaning),
            reason: None,
            cleaned,
            reachable: 6,
            tiles: 6,
            temperature: Some(21.5),
            lamp_on: cleaned % 2 == 1,
            refusals: Vec::new(),
            started_at_ms: Some(5),
            ended_at_ms: None,
            map: Some(map),
            pose: Some(Pose::new(cleaned as u16, 0, crate::Heading::East)),
        }
    }

    #[test]
    fn a_card_change_carries_only_what_changed_and_makes_the_new_card() {
        let (before, after) = (card(1), card(2));
        let change = CardChange::between(Some(&before), &after);
        assert_eq!(change.map, None, "a map of the same size goes tile by tile");
        assert_eq!(change.map_tiles, [(Pos::new(1, 0), Tile::Cleaned)]);
        assert_eq!(change.temperature, None, "unchanged");
        let json = serde_json::to_string(&change).unwrap();
        assert!(
            !json.contains("temperature") && !json.contains("rows"),
            "{json}"
        );
        let read: CardChange = serde_json::from_str(&json).unwrap();
        assert_eq!(read.apply(Some(&before)), Ok(after.clone()));
        // A field that became none travels as null, and is none when applied.
        let mut ended = after.clone();
        ended.started_at_ms = None;
        let json = serde_json::to_string(&CardChange::between(Some(&after), &ended)).unwrap();
        assert!(json.contains(r#""started_at_ms":null"#), "{json}");
        let read: CardChange = serde_json::from_str(&json).unwrap();
        assert_eq!(read.apply(Some(&after)), Ok(ended));
        // A robot new to the overview comes whole; part of a card for one not known is refused.
        let whole = CardChange::between(None, &after);
        assert_eq!(whole.apply(None), Ok(after.clone()));
        assert_eq!(
            change.apply(None),
            Err(CardChangeError::Unknown("kitchen".into()))
        );
        let mut off_map = change.clone();
        off_map.map_tiles = vec![(Pos::new(9, 9), Tile::Cleaned)];
        assert_eq!(
            off_map.apply(Some(&before)),
            Err(CardChangeError::Tile("kitchen".into()))
        );
    }

    #[test]
    fn messages_have_stable_json() {
        let auth: ClientMessage = serde_json::from_str(r#"{"type":"auth","token":"t"}"#).unwrap();
        assert_eq!(auth, ClientMessage::Auth { token: "t".into() });
        let pong = serde_json::to_string(&ServerMessage::Pong { nonce: 3 }).unwrap();
        assert_eq!(pong, r#"{"type":"pong","nonce":3}"#);
        let update = ServerMessage::Update {
            seq: 7,
            update: Update::Lamp { on: true },
        };
        let json = serde_json::to_string(&update).unwrap();
        assert_eq!(
            json,
            r#"{"type":"update","seq":7,"update":{"type":"lamp","on":true}}"#
        );
        assert_eq!(
            serde_json::from_str::<ServerMessage>(&json).unwrap(),
            update
        );
        let body = ErrorBody {
            error: ErrorCode::Forbidden,
            message: "operators only".into(),
            refusals: vec![],
        };
        assert_eq!(
            serde_json::to_string(&body).unwrap(),
            r#"{"error":"forbidden","message":"operators only"}"#
        );
        assert!(serde_json::from_str::<ClientMessage>(r#"{"type":"forward"}"#).is_err());
        let unknown: ErrorBody =
            serde_json::from_str(r#"{"error":"teapot","message":"short and stout"}"#).unwrap();
        assert_eq!(unknown.error, ErrorCode::Other);
        let codes = serde_json::to_string(&[ErrorCode::TooManyRequests, ErrorCode::NotRunning]);
        assert_eq!(codes.unwrap(), r#"["too_many_requests","not_running"]"#);
    }
}

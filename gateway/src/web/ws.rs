//! The live WebSocket at `/ws`: one snapshot, then every update, in order.
//!
//! Each client has three small tasks: a feed that copies the application's updates into the
//! client's bounded queue, a writer that drains the queue to the socket, and a reader that
//! answers pings, watches the token's expiry and notices a vanished peer. The broadcast never
//! waits for anyone, so a slow client never slows the others: when its queue is full (or it
//! lags the broadcast) it loses the updates it missed and gets a fresh snapshot instead.
//!
//! The token is checked again whenever the users file changes or a token is revoked, so a
//! removed user, a changed password or role, or a logout closes the socket at once (4401).
//! Only an authenticated client takes one of the `max_ws_clients` live-view places; past them
//! an upgrade with a token is answered 503, and a socket whose first message brings the token
//! is closed (1013). A socket that has not sent its token yet holds one of a few places of its
//! own ([`PENDING_MAX`], [`PENDING_PER_ADDRESS`] from one address) for at most [`AUTH_WAIT`],
//! so clients without credentials cannot take the live views from those who have them. An
//! upgraded socket keeps its connection's place (it still counts for its address).
//!
//! The token comes in the `Sec-WebSocket-Protocol` header (`bearer.<token>` beside
//! [`WS_PROTOCOL`]) or in a first [`ClientMessage::Auth`]; never in the URL, where it would end
//! up in logs and history.

use super::tokens::Claims;
use super::Web;
use crate::app::{AppHandle, Published};
use crate::fleet::FleetHandle;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use shared::api::{
    route, CardChange, ClientMessage, ErrorCode, FleetRobot, ServerMessage, WS_PROTOCOL,
    WS_TOKEN_PREFIX,
};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::mpsc::{self, error::TrySendError};
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// How long a client that did not send its token in the header has to send it: the console
/// sends it as soon as the socket opens.
pub(crate) const AUTH_WAIT: Duration = Duration::from_secs(3);
/// Sockets waiting for their token at once, overall and from one address.
pub(crate) const PENDING_MAX: usize = 32;
pub(crate) const PENDING_PER_ADDRESS: usize = 4;
/// The close code for "no live-view place now, try again later".
pub(crate) const CLOSE_TRY_LATER: u16 = 1013;

/// Places for sockets that have not sent their token yet, overall and per address.
pub(crate) struct Pending {
    max_total: usize,
    max_per_address: usize,
    open: Arc<std::sync::Mutex<(usize, std::collections::HashMap<std::net::IpAddr, usize>)>>,
}

/// A socket's pending place; dropping it gives it back.
pub(crate) struct PendingPlace {
    open: Arc<std::sync::Mutex<(usize, std::collections::HashMap<std::net::IpAddr, usize>)>>,
    address: std::net::IpAddr,
}

impl Pending {
    pub(crate) fn new(max_total: usize, max_per_address: usize) -> Pending {
        Pending {
            max_total,
            max_per_address,
            open: Arc::default(),
        }
    }

    /// A place for a socket from `address` to wait for its token, if there is one.
    pub(crate) fn admit(&self, address: std::net::IpAddr) -> Option<PendingPlace> {
        let mut open = self.open.lock().ok()?;
        let (total, per_address) = &mut *open;
        let mine = per_address.entry(address).or_default();
        if *total >= self.max_total || *mine >= self.max_per_address {
            if *mine == 0 {
                per_address.remove(&address);
            }
            return None;
        }
        *mine += 1;
        *total += 1;
        Some(PendingPlace {
            open: self.open.clone(),
            address,
        })
    }
}

impl Drop for PendingPlace {
    fn drop(&mut self) {
        if let Ok(mut open) = self.open.lock() {
            let (total, per_address) = &mut *open;
            *total = total.saturating_sub(1);
            if let Some(n) = per_address.get_mut(&self.address) {
                *n = n.saturating_sub(1);
                if *n == 0 {
                    per_address.remove(&self.address);
                }
            }
        }
    }
}

/// How a socket came in: with a verified token and its live-view place, or waiting for one.
enum Entry {
    Live(Claims, tokio::sync::OwnedSemaphorePermit),
    Pending(PendingPlace),
}
/// Close codes in the private range: the token is missing or bad, or it expired.
pub(crate) const CLOSE_UNAUTHORIZED: u16 = 4401;
/// The close code for a fleet robot's live view of a robot the site does not know.
pub const CLOSE_NOT_FOUND: u16 = 4404;
pub const CLOSE_EXPIRED: u16 = 4403;

/// One message for a client, already encoded as JSON text.
#[derive(Clone, Debug)]
pub struct Frame(pub(crate) Utf8Bytes);

impl Frame {
    fn encode(message: &ServerMessage) -> Option<Frame> {
        serde_json::to_string(message)
            .ok()
            .map(|text| Frame(text.into()))
    }

    /// The message, for a reader in the gateway (tests).
    pub fn decode(&self) -> Option<ServerMessage> {
        serde_json::from_str(self.0.as_str()).ok()
    }
}

fn snapshot(published: &Published) -> Option<Frame> {
    Frame::encode(&ServerMessage::Snapshot {
        seq: published.seq,
        state: Box::new(published.state.clone()),
    })
}

/// The updates of what this server serves, each encoded once for every client: with a
/// thousand clients, encoding per client would cost a thousand times as much.
#[derive(Clone, Debug)]
pub struct Updates {
    latest: Latest,
    encoded: broadcast::Sender<Arc<(u64, Frame)>>,
}

/// The encoded updates, each with its sequence number.
type Encoded = broadcast::Receiver<Arc<(u64, Frame)>>;

/// Where a client's first message comes from.
#[derive(Clone, Debug)]
enum Latest {
    /// A gateway's own robot: its state, encoded when a client comes.
    Robot(AppHandle),
    /// A fleet's overview, encoded at every change (it is small).
    Fleet(watch::Receiver<Arc<(u64, Frame)>>),
}

/// The shortest time between two frames of a fleet's overview: every change of every robot in
/// that time goes out in one frame, so a site of fifty robots costs each viewer at most twenty
/// frames a second, not one per state each robot publishes.
pub(crate) const FLEET_FRAME_EVERY: Duration = Duration::from_millis(50);

/// Viewers a fleet sends frames to at the shortest interval; with more, the interval grows with
/// them (up to [`FLEET_FRAME_MOST`]), so the frames sent a second stay about the same however
/// many watch: twenty a second to ten thousand viewers would be 200,000 messages a second.
pub(crate) const FLEET_VIEWERS_AT_FULL_RATE: usize = 1_000;

/// The longest time between two frames of a fleet's overview, however many watch.
pub(crate) const FLEET_FRAME_MOST: Duration = Duration::from_millis(250);

/// How many viewers are connected, read from the places they hold.
#[derive(Clone, Debug)]
pub(crate) struct Viewers {
    places: Arc<tokio::sync::Semaphore>,
    max: usize,
}

impl Viewers {
    pub(crate) fn new(places: Arc<tokio::sync::Semaphore>, max: usize) -> Viewers {
        Viewers { places, max }
    }

    fn connected(&self) -> usize {
        self.max.saturating_sub(self.places.available_permits())
    }
}

/// The time between two frames of a fleet's overview with `viewers` connected.
pub(crate) fn fleet_frame_every(viewers: usize) -> Duration {
    let factor = viewers.div_ceil(FLEET_VIEWERS_AT_FULL_RATE).max(1) as u32;
    (FLEET_FRAME_EVERY * factor).min(FLEET_FRAME_MOST)
}

impl Updates {
    /// Starts the encoder; it ends with `stop` or the application.
    pub fn spawn(app: AppHandle, stop: CancellationToken) -> Updates {
        let (encoded, _) = broadcast::channel(crate::app::UPDATE_BACKLOG);
        let (mut source, _) = app.subscribe();
        let sender = encoded.clone();
        tokio::spawn(async move {
            loop {
                let received = tokio::select! {
                    _ = stop.cancelled() => break,
                    received = source.recv() => received,
                };
                match received {
                    Ok(stamped) => {
                        let message = ServerMessage::Update {
                            seq: stamped.seq,
                            update: stamped.update.clone(),
                        };
                        if let Some(frame) = Frame::encode(&message) {
                            // No receivers is fine: nobody is connected.
                            sender.send(Arc::new((stamped.seq, frame))).ok();
                        }
                    }
                    // Feeds that miss what the encoder missed resync on the gap they see.
                    Err(RecvError::Lagged(missed)) => {
                        tracing::warn!(missed, "the WebSocket encoder lagged the updates")
                    }
                    Err(RecvError::Closed) => break,
                }
            }
        });
        Updates {
            latest: Latest::Robot(app),
            encoded,
        }
    }

    /// Starts the encoder of a fleet's overview: a [`ServerMessage::Fleet`] for a client that
    /// comes, then a [`ServerMessage::Robots`] with what changed on each card, at most one every
    /// [`fleet_frame_every`] the `viewers` connected. It ends with `stop` or the fleet.
    pub(crate) fn spawn_fleet(
        fleet: FleetHandle,
        viewers: Viewers,
        stop: CancellationToken,
    ) -> Updates {
        let (encoded, _) = broadcast::channel(crate::app::UPDATE_BACKLOG);
        let site = fleet.site().to_owned();
        let overview = move |seq: u64, robots: Vec<FleetRobot>| {
            Frame::encode(&ServerMessage::Fleet {
                seq,
                site: site.clone(),
                robots,
            })
        };
        let mut roster = fleet.roster();
        let cards = roster.borrow_and_update().cards();
        let mut last: BTreeMap<String, FleetRobot> = cards
            .iter()
            .map(|card| (card.robot.clone(), card.clone()))
            .collect();
        let first = overview(0, cards).unwrap_or(Frame(Utf8Bytes::from_static("{}")));
        let (latest_tx, latest) = watch::channel(Arc::new((0, first)));
        let sender = encoded.clone();
        tokio::spawn(async move {
            let mut seq = 0;
            // A change after a quiet spell goes out as it comes; a burst after it waits its turn.
            let mut next_at = Instant::now();
            loop {
                tokio::select! {
                    _ = stop.cancelled() => break,
                    changed = roster.changed() => if changed.is_err() { break },
                }
                tokio::select! {
                    _ = stop.cancelled() => break,
                    _ = tokio::time::sleep_until(next_at) => {}
                }
                let cards = roster.borrow_and_update().cards();
                let mut changes = Vec::new();
                for card in &cards {
                    if last.get(&card.robot) != Some(card) {
                        changes.push(CardChange::between(last.get(&card.robot), card));
                        last.insert(card.robot.clone(), card.clone());
                    }
                }
                if changes.is_empty() {
                    continue;
                }
                seq += 1;
                next_at = Instant::now() + fleet_frame_every(viewers.connected());
                if let Some(frame) = overview(seq, cards) {
                    latest_tx.send_replace(Arc::new((seq, frame)));
                }
                let update = ServerMessage::Robots { seq, changes };
                if let Some(frame) = Frame::encode(&update) {
                    sender.send(Arc::new((seq, frame))).ok();
                }
            }
        });
        Updates {
            latest: Latest::Fleet(latest),
            encoded,
        }
    }

    /// Encoded updates from now on, and the first message: what they start from, with its
    /// sequence number.
    fn subscribe(&self) -> Option<(Encoded, u64, Frame)> {
        let receiver = self.encoded.subscribe();
        match &self.latest {
            Latest::Robot(app) => {
                let published = app.state();
                Some((receiver, published.seq, snapshot(&published)?))
            }
            Latest::Fleet(latest) => {
                let latest = latest.borrow().clone();
                Some((receiver, latest.0, latest.1.clone()))
            }
        }
    }
}

/// Feeds one client's `queue`: a snapshot, then updates above it. When the queue is full or
/// the broadcast has left this client behind, the missed updates are dropped and a fresh
/// snapshot goes in as soon as there is room. Ends when the queue's receiver goes or `stop`.
pub async fn feed(updates: Updates, queue: mpsc::Sender<Frame>, stop: CancellationToken) {
    let Some((mut receiver, mut last, frame)) = updates.subscribe() else {
        return;
    };
    if queue.send(frame).await.is_err() {
        return;
    }
    let mut behind = false;
    loop {
        if behind {
            let permit = tokio::select! {
                _ = stop.cancelled() => return,
                permit = queue.reserve() => match permit {
                    Ok(permit) => permit,
                    Err(_) => return,
                },
            };
            let Some((fresh, seq, frame)) = updates.subscribe() else {
                return;
            };
            receiver = fresh;
            last = seq;
            permit.send(frame);
            behind = false;
            continue;
        }
        let received = tokio::select! {
            _ = stop.cancelled() => return,
            received = receiver.recv() => received,
        };
        match received {
            Ok(update) if update.0 <= last => {}
            // A gap (the encoder lagged): the deltas no longer add up, start again.
            Ok(update) if update.0 > last + 1 => behind = true,
            Ok(update) => match queue.try_send(update.1.clone()) {
                Ok(()) => last = update.0,
                Err(TrySendError::Full(_)) => {
                    tracing::debug!(seq = update.0, "a WebSocket client fell behind");
                    behind = true;
                }
                Err(TrySendError::Closed(_)) => return,
            },
            Err(RecvError::Lagged(missed)) => {
                tracing::debug!(missed, "a WebSocket client lagged the updates");
                behind = true;
            }
            Err(RecvError::Closed) => return,
        }
    }
}

/// The token offered in `Sec-WebSocket-Protocol`, if any, and whether our protocol is offered.
fn offered(headers: &HeaderMap) -> (Option<String>, bool) {
    let mut token = None;
    let mut ours = false;
    for value in headers.get_all(header::SEC_WEBSOCKET_PROTOCOL) {
        for protocol in value.to_str().unwrap_or("").split(',').map(str::trim) {
            if protocol == WS_PROTOCOL {
                ours = true;
            } else if let Some(t) = protocol.strip_prefix(WS_TOKEN_PREFIX) {
                token = Some(t.to_owned());
            }
        }
    }
    (token, ours)
}

/// The live state: a `snapshot`, then `update`s (`shared::api::ServerMessage`). The token goes
/// in `Sec-WebSocket-Protocol: ddr.v1, bearer.<token>` or in a first `auth` message; a bad one
/// in the header gets 401 before the upgrade.
#[utoipa::path(get, path = route::WS, responses(
    (status = 101, description = "switching to the WebSocket protocol"),
    (status = 401, description = "bad token in Sec-WebSocket-Protocol"),
))]
pub(crate) async fn upgrade(
    State(web): State<Arc<Web>>,
    axum::extract::ConnectInfo(peer): axum::extract::ConnectInfo<std::net::SocketAddr>,
    connection: Option<axum::Extension<Arc<super::server::Ticket>>>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Response {
    accept(web, peer, connection, &headers, upgrade, Watched::Served)
}

/// On a fleet, one robot's live view: a `snapshot` of its whole state each time its gateway
/// publishes one (at most one every [`FLEET_FRAME_EVERY`]), the live page of a gateway's own
/// console, for this robot. The token as for `/ws`; a robot the site does not know is answered
/// with an `error` (`not_found`) and the close code [`CLOSE_NOT_FOUND`].
#[utoipa::path(get, path = route::FLEET_ROBOT_WS,
    params(("robot" = String, Path, description = "the robot's name on the site")),
    responses(
        (status = 101, description = "switching to the WebSocket protocol"),
        (status = 401, description = "bad token in Sec-WebSocket-Protocol"),
    ))]
pub(crate) async fn robot_upgrade(
    State(web): State<Arc<Web>>,
    axum::extract::ConnectInfo(peer): axum::extract::ConnectInfo<std::net::SocketAddr>,
    connection: Option<axum::Extension<Arc<super::server::Ticket>>>,
    super::errors::ApiPath(robot): super::errors::ApiPath<String>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Response {
    // Whether the robot is on the site is said only to a caller with a token, after it.
    if let Err(e) = web.fleet() {
        return e.into_response();
    }
    accept(
        web,
        peer,
        connection,
        &headers,
        upgrade,
        Watched::Robot(robot),
    )
}

/// What a socket shows: what this server serves (a gateway's robot or a fleet's overview), or
/// one robot of a fleet.
enum Watched {
    Served,
    Robot(String),
}

/// Checks a token offered in the upgrade, takes a place for the socket and upgrades it.
fn accept(
    web: Arc<Web>,
    peer: std::net::SocketAddr,
    connection: Option<axum::Extension<Arc<super::server::Ticket>>>,
    headers: &HeaderMap,
    upgrade: WebSocketUpgrade,
    watched: Watched,
) -> Response {
    let (token, ours) = offered(headers);
    let entry = match token {
        Some(token) => {
            let claims = match web.tokens.verify(&token, &web.users.current()) {
                Ok(claims) => claims,
                Err(e) => {
                    return super::errors::ApiError::Unauthorized(e.to_string()).into_response()
                }
            };
            let Ok(place) = web.ws_clients.clone().try_acquire_owned() else {
                tracing::warn!("refusing a WebSocket client: max_ws_clients are connected");
                return super::errors::ApiError::Unavailable.into_response();
            };
            Entry::Live(claims, place)
        }
        None => {
            let Some(place) = web.ws_pending.admit(peer.ip()) else {
                tracing::debug!(%peer, "refusing a WebSocket without a token: too many wait for theirs");
                return super::errors::ApiError::Unavailable.into_response();
            };
            Entry::Pending(place)
        }
    };
    let upgrade = if ours {
        upgrade.protocols([WS_PROTOCOL])
    } else {
        upgrade
    };
    // Clients send only tiny messages; small buffers keep a thousand clients cheap.
    upgrade
        .max_message_size(64 * 1024)
        .read_buffer_size(4 * 1024)
        .write_buffer_size(16 * 1024)
        .on_upgrade(move |socket| async move {
            // The connection's place, held (and never idle) while the socket lives.
            let _connection = connection.map(|axum::Extension(ticket)| {
                let busy = ticket.slot().busy();
                (ticket, busy)
            });
            client(web, socket, entry, watched).await
        })
}

/// Feeds one client's `queue` with `robot`'s state, as its fleet last heard it: a snapshot of
/// the whole state whenever there is a newer one and room in the queue, so a slow client skips
/// states rather than falling behind. A robot's state is a few kilobytes and comes at most
/// every tenth of a second; a snapshot each time keeps the fleet free of any per-client memory
/// of what was sent. Ends when the queue's receiver goes or `stop`.
async fn robot_feed(
    fleet: FleetHandle,
    robot: String,
    queue: mpsc::Sender<Frame>,
    stop: CancellationToken,
) {
    let mut roster = fleet.roster();
    let mut sent = 0;
    let mut next_at = Instant::now();
    loop {
        let permit = tokio::select! {
            _ = stop.cancelled() => return,
            permit = queue.reserve() => match permit {
                Ok(permit) => permit,
                Err(_) => return,
            },
        };
        let frame = {
            let roster = roster.borrow_and_update();
            match roster.state_of(&robot) {
                Some((version, state)) if version != sent => {
                    sent = version;
                    Frame::encode(&ServerMessage::Snapshot {
                        seq: version,
                        state: Box::new(state.clone()),
                    })
                }
                _ => None,
            }
        };
        if let Some(frame) = frame {
            permit.send(frame);
            next_at = Instant::now() + FLEET_FRAME_EVERY;
        }
        tokio::select! {
            _ = stop.cancelled() => return,
            changed = roster.changed() => if changed.is_err() { return },
        }
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep_until(next_at) => {}
        }
    }
}

/// One client in the `ddr_ws_clients` gauge while it lives.
struct ClientCount;

impl ClientCount {
    fn new() -> Self {
        metrics::gauge!(crate::metrics::WS_CLIENTS).increment(1.0);
        ClientCount
    }
}

impl Drop for ClientCount {
    fn drop(&mut self) {
        metrics::gauge!(crate::metrics::WS_CLIENTS).decrement(1.0);
    }
}

fn encode(message: &ServerMessage) -> Option<Message> {
    serde_json::to_string(message)
        .ok()
        .map(|text| Message::Text(text.into()))
}

fn close(code: u16, reason: &'static str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    }))
}

/// Waits for `{"type":"auth","token":...}` as the first message.
async fn first_message_auth(
    web: &Web,
    stream: &mut futures_util::stream::SplitStream<WebSocket>,
) -> Result<Claims, &'static str> {
    let first = tokio::time::timeout(AUTH_WAIT, stream.next())
        .await
        .map_err(|_| "no token")?;
    let Some(Ok(Message::Text(text))) = first else {
        return Err("no token");
    };
    match serde_json::from_str::<ClientMessage>(&text) {
        Ok(ClientMessage::Auth { token }) => web
            .tokens
            .verify(&token, &web.users.current())
            .map_err(|_| "bad token"),
        _ => Err("the first message must be auth"),
    }
}

/// Time left until `exp` (seconds since the epoch).
fn until(exp: u64) -> Duration {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    Duration::from_secs(exp).saturating_sub(now)
}

async fn client(web: Arc<Web>, socket: WebSocket, entry: Entry, watched: Watched) {
    let (mut sink, mut stream) = socket.split();
    let (claims, _place) = match entry {
        Entry::Live(claims, place) => (claims, place),
        Entry::Pending(pending) => {
            let refusal = match first_message_auth(&web, &mut stream).await {
                Ok(claims) => {
                    drop(pending);
                    match web.ws_clients.clone().try_acquire_owned() {
                        Ok(place) => Ok((claims, place)),
                        Err(_) => {
                            tracing::warn!(
                                "closing a WebSocket client: max_ws_clients are connected"
                            );
                            Err((
                                ErrorCode::Unavailable,
                                CLOSE_TRY_LATER,
                                "too many live views; try again later",
                            ))
                        }
                    }
                }
                Err(why) => Err((ErrorCode::Unauthorized, CLOSE_UNAUTHORIZED, why)),
            };
            match refusal {
                Ok(entry) => entry,
                Err((error, code, why)) => {
                    let error = ServerMessage::Error {
                        error,
                        message: why.into(),
                    };
                    if let Some(message) = encode(&error) {
                        sink.send(message).await.ok();
                    }
                    sink.send(close(code, "refused")).await.ok();
                    return;
                }
            }
        }
    };
    if let (Watched::Robot(robot), Ok(fleet)) = (&watched, web.fleet()) {
        if !fleet.roster().borrow().knows(robot) {
            let error = ServerMessage::Error {
                error: ErrorCode::NotFound,
                message: format!("no robot {robot:?} on this site"),
            };
            if let Some(message) = encode(&error) {
                sink.send(message).await.ok();
            }
            sink.send(close(CLOSE_NOT_FOUND, "no such robot"))
                .await
                .ok();
            return;
        }
    }
    let _counted = ClientCount::new();
    tracing::debug!(user = %claims.sub, "WebSocket client connected");
    let mut users = web.users.subscribe();
    let mut revocations = web.tokens.subscribe();
    let config = &web.config.web;
    let stop = web.closing.child_token();
    let (queue, mut queued) = mpsc::channel::<Frame>(config.ws_queue);
    let (control, mut controls) = mpsc::channel::<Message>(8);
    match (watched, web.fleet()) {
        (Watched::Robot(robot), Ok(fleet)) => {
            tokio::spawn(robot_feed(fleet.clone(), robot, queue, stop.clone()));
        }
        _ => {
            tokio::spawn(feed(web.updates().clone(), queue, stop.clone()));
        }
    }
    let writer_stop = stop.clone();
    let mut writer = tokio::spawn(async move {
        loop {
            let message = tokio::select! {
                biased;
                _ = writer_stop.cancelled() => None,
                control = controls.recv() => control,
                update = queued.recv() => update.map(|frame| Message::Text(frame.0)),
            };
            let Some(message) = message else { break };
            let closing = matches!(message, Message::Close(_));
            if sink.send(message).await.is_err() || closing {
                break;
            }
        }
        // Send what control messages remain (an error and a close) before giving up.
        while let Ok(message) = controls.try_recv() {
            if sink.send(message).await.is_err() {
                break;
            }
        }
    });

    let ping_every = Duration::from_secs(config.ws_ping_secs);
    let mut pings = tokio::time::interval_at(Instant::now() + ping_every, ping_every);
    let expiry = tokio::time::sleep(until(claims.exp));
    tokio::pin!(expiry);
    let mut last_heard = Instant::now();
    let mut writer_done = false;
    let goodbye: Option<(ErrorCode, u16, &'static str)> = loop {
        tokio::select! {
            _ = stop.cancelled() => break Some((ErrorCode::Unavailable, 1001, "the gateway is shutting down")),
            _ = &mut writer => {
                writer_done = true;
                break None;
            }
            _ = &mut expiry => break Some((ErrorCode::Unauthorized, CLOSE_EXPIRED, "the token has expired")),
            changed = users.changed() => {
                if changed.is_err() {
                    break Some((ErrorCode::Unavailable, 1001, "the gateway is shutting down"));
                }
                let now = users.borrow_and_update().clone();
                if let Err(e) = web.tokens.admit(&claims, &now) {
                    tracing::info!(user = %claims.sub, "closing a WebSocket: {e}");
                    break Some((ErrorCode::Unauthorized, CLOSE_UNAUTHORIZED, "the token is no longer good"));
                }
            }
            _ = revocations.changed() => {
                if web.tokens.is_revoked(&claims.jti) {
                    break Some((ErrorCode::Unauthorized, CLOSE_UNAUTHORIZED, "the token has been revoked"));
                }
            }
            _ = pings.tick() => {
                if last_heard.elapsed() > 2 * ping_every {
                    tracing::debug!(user = %claims.sub, "WebSocket client stopped answering");
                    break None;
                }
                control.try_send(Message::Ping(Default::default())).ok();
            }
            incoming = stream.next() => {
                last_heard = Instant::now();
                match incoming {
                    Some(Ok(Message::Text(text))) => match serde_json::from_str::<ClientMessage>(&text) {
                        Ok(ClientMessage::Ping { nonce }) => {
                            if let Some(pong) = encode(&ServerMessage::Pong { nonce }) {
                                control.try_send(pong).ok();
                            }
                        }
                        // A token sent again after the header's is harmless.
                        Ok(ClientMessage::Auth { .. }) => {}
                        Err(_) => tracing::debug!("an unreadable WebSocket message, ignored"),
                    },
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break None,
                    Some(Ok(_)) => {}
                }
            }
        }
    };
    if let Some((error, code, reason)) = goodbye {
        let message = ServerMessage::Error {
            error,
            message: reason.into(),
        };
        if let Some(text) = encode(&message) {
            control.try_send(text).ok();
        }
        control.try_send(close(code, reason)).ok();
    }
    stop.cancel();
    drop(control);
    if !writer_done
        && tokio::time::timeout(Duration::from_secs(2), &mut writer)
            .await
            .is_err()
    {
        writer.abort();
    }
    tracing::debug!(user = %claims.sub, "WebSocket client gone");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleets_frames_come_less_often_as_more_watch() {
        assert_eq!(fleet_frame_every(0), FLEET_FRAME_EVERY);
        assert_eq!(fleet_frame_every(1_000), FLEET_FRAME_EVERY);
        assert_eq!(fleet_frame_every(2_000), FLEET_FRAME_EVERY * 2);
        assert_eq!(fleet_frame_every(10_000), FLEET_FRAME_MOST);
    }
}

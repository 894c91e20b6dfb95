//! The accept loop, for HTTP and HTTPS alike, with bounds on what a client can hold.
//!
//! - A client has `header_timeout` to send a request's headers (hyper's header-read timeout,
//!   which also runs while an HTTP/1 connection waits for its next request), and the TLS
//!   handshake as long.
//! - A connection that sends nothing for `idle_timeout` is closed (a read timeout on the
//!   socket, `tokio-io-timeout`): slow bodies, idle HTTP/2 and upgraded connections. WebSocket
//!   clients answer the server's pings well within it.
//! - A connection with no request under way for `header_timeout` is closed, HTTP/2 as HTTP/1.
//! - At most `max_connections` at once, and `max_connections_per_address` from one address
//!   (an upgraded WebSocket still counts). Past the overall cap, the oldest idle connection of
//!   the address holding the most is closed to make room, if it holds more than the newcomer's
//!   address would; otherwise, and past the per-address cap, a new connection is closed as soon
//!   as it is accepted and the ones already open keep working.

use axum::extract::connect_info::ConnectInfo;
use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_io_timeout::TimeoutStream;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// What one client may hold.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bounds {
    pub(crate) header_timeout: Duration,
    pub(crate) idle_timeout: Duration,
    pub(crate) max_connections: usize,
    pub(crate) max_connections_per_address: usize,
}

impl Bounds {
    pub(crate) fn from_config(config: &super::WebConfig) -> Bounds {
        Bounds {
            header_timeout: Duration::from_secs(config.header_timeout_secs),
            idle_timeout: Duration::from_secs(config.idle_timeout_secs),
            max_connections: config.max_connections,
            max_connections_per_address: config.max_connections_per_address,
        }
    }
}

/// Counts open connections, overall and per address, and knows which are idle: when the
/// overall cap is reached, a new connection takes the place of the oldest idle connection of
/// the address that holds the most (if that address holds more than the newcomer's would), so
/// a few addresses that fill the cap with silent connections cannot keep everyone else out.
#[derive(Clone)]
pub(crate) struct Admission {
    max_total: usize,
    max_per_address: usize,
    open: Arc<Mutex<Open>>,
}

#[derive(Debug, Default)]
struct Open {
    next_id: u64,
    total: usize,
    /// Oldest first.
    per_address: HashMap<IpAddr, Vec<Arc<Slot>>>,
}

/// Why a connection was not admitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Refused {
    Full,
    AddressFull,
}

/// One admitted connection's place: how busy it is, and how to close it when it must give its
/// place up.
#[derive(Debug)]
pub(crate) struct Slot {
    id: u64,
    /// Requests under way, plus one for an upgraded (WebSocket) connection: 0 is idle.
    busy: watch::Sender<usize>,
    /// Cancelled when the connection is closed to make room.
    evicted: CancellationToken,
}

impl Slot {
    /// Counts a request under way until the guard drops.
    pub(crate) fn busy(self: &Arc<Self>) -> Busy {
        self.busy.send_modify(|n| *n += 1);
        Busy(self.clone())
    }

    fn is_idle(&self) -> bool {
        *self.busy.borrow() == 0
    }

    /// Returns once the connection has had nothing under way for `quiet`.
    async fn idle_for(&self, quiet: Duration) {
        let mut busy = self.busy.subscribe();
        loop {
            if busy.wait_for(|n| *n == 0).await.is_err() {
                return std::future::pending().await;
            }
            tokio::select! {
                _ = tokio::time::sleep(quiet) => return,
                changed = busy.changed() => if changed.is_err() { return std::future::pending().await },
            }
        }
    }
}

/// A request under way on a connection (or an upgraded connection, held for its life).
pub(crate) struct Busy(Arc<Slot>);

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.busy.send_modify(|n| *n = n.saturating_sub(1));
    }
}

/// One admitted connection; dropping it frees its place.
#[derive(Debug)]
pub(crate) struct Ticket {
    open: Arc<Mutex<Open>>,
    address: IpAddr,
    slot: Arc<Slot>,
}

impl Ticket {
    pub(crate) fn slot(&self) -> &Arc<Slot> {
        &self.slot
    }
}

/// The connection to close to make room for one from `newcomer`: the oldest idle one of the
/// address holding the most, if it holds more than `newcomer` would with one more.
fn victim(open: &Open, newcomer: IpAddr) -> Option<(IpAddr, u64)> {
    let would_hold = open.per_address.get(&newcomer).map_or(0, Vec::len) + 1;
    let (address, slots) = open
        .per_address
        .iter()
        .filter(|(_, slots)| slots.iter().any(|s| s.is_idle()))
        .max_by_key(|(address, slots)| (slots.len(), std::cmp::Reverse(**address)))?;
    if slots.len() <= would_hold {
        return None;
    }
    let oldest = slots.iter().find(|s| s.is_idle())?;
    Some((*address, oldest.id))
}

impl Admission {
    pub(crate) fn new(max_total: usize, max_per_address: usize) -> Admission {
        Admission {
            max_total,
            max_per_address,
            open: Arc::default(),
        }
    }

    /// A place for a connection from `address`, if there is one, or one made by closing
    /// another (see [`Admission`]).
    pub(crate) fn admit(&self, address: IpAddr) -> Result<Ticket, Refused> {
        let Ok(mut open) = self.open.lock() else {
            return Err(Refused::Full);
        };
        if open.per_address.get(&address).map_or(0, Vec::len) >= self.max_per_address {
            return Err(Refused::AddressFull);
        }
        if open.total >= self.max_total {
            let (from, id) = victim(&open, address).ok_or(Refused::Full)?;
            let open = &mut *open;
            if let Some(slots) = open.per_address.get_mut(&from) {
                if let Some(i) = slots.iter().position(|s| s.id == id) {
                    let evicted = slots.remove(i);
                    evicted.evicted.cancel();
                    open.total -= 1;
                }
                if slots.is_empty() {
                    open.per_address.remove(&from);
                }
            }
        }
        open.next_id += 1;
        let slot = Arc::new(Slot {
            id: open.next_id,
            busy: watch::Sender::new(0),
            evicted: CancellationToken::new(),
        });
        open.per_address
            .entry(address)
            .or_default()
            .push(slot.clone());
        open.total += 1;
        Ok(Ticket {
            open: self.open.clone(),
            address,
            slot,
        })
    }

    /// Connections open now.
    pub(crate) fn open(&self) -> usize {
        self.open.lock().map_or(0, |open| open.total)
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        if let Ok(mut open) = self.open.lock() {
            let Some(slots) = open.per_address.get_mut(&self.address) else {
                return;
            };
            // An evicted connection's place was given away already.
            let Some(i) = slots.iter().position(|s| s.id == self.slot.id) else {
                return;
            };
            slots.remove(i);
            if slots.is_empty() {
                open.per_address.remove(&self.address);
            }
            open.total = open.total.saturating_sub(1);
        }
    }
}

/// Counts every request as under way on its connection (see [`Slot::busy`]), so the
/// connection is not idle meanwhile. The connection's [`Ticket`] comes as an extension.
pub(crate) async fn track(
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let busy = request
        .extensions()
        .get::<Arc<Ticket>>()
        .map(|ticket| ticket.slot.busy());
    let response = next.run(request).await;
    drop(busy);
    response
}

/// Logs refusals, at most one line per ten seconds, with how many since the last line.
struct RefusalLog {
    last: Option<tokio::time::Instant>,
    since: u64,
}

impl RefusalLog {
    fn note(&mut self, peer: SocketAddr, why: Refused, open: usize) {
        self.since += 1;
        let now = tokio::time::Instant::now();
        if self
            .last
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(10))
        {
            tracing::warn!(
                %peer,
                ?why,
                open,
                refused = self.since,
                "refusing connections: too many open"
            );
            self.last = Some(now);
            self.since = 0;
        }
    }
}

/// Serves `router` on `listener`, over TLS when `tls` is given, within `bounds`, until
/// `shutdown`.
pub(crate) async fn serve(
    listener: TcpListener,
    tls: Option<TlsAcceptor>,
    router: Router,
    bounds: Bounds,
    tasks: TaskTracker,
    shutdown: CancellationToken,
) {
    let admission = Admission::new(bounds.max_connections, bounds.max_connections_per_address);
    let mut refusals = RefusalLog {
        last: None,
        since: 0,
    };
    let end = shutdown.clone();
    crate::accept::accept_loop("web", listener, tasks, shutdown, move |tcp, peer| {
        let ticket = match admission.admit(peer.ip()) {
            Ok(ticket) => ticket,
            Err(why) => {
                refusals.note(peer, why, admission.open());
                return None;
            }
        };
        tcp.set_nodelay(true).ok();
        let tls = tls.clone();
        let ticket = Arc::new(ticket);
        let router = router
            .clone()
            .layer(axum::Extension(ticket.clone()))
            .layer(axum::Extension(ConnectInfo(peer)));
        let end = end.clone();
        Some(async move {
            let slot = ticket.slot.clone();
            // Held by the connection, and by a WebSocket it upgrades to (see `track`).
            let _ticket = ticket;
            let mut io = TimeoutStream::new(tcp);
            io.set_read_timeout(Some(bounds.idle_timeout));
            let io = Box::pin(io);
            match tls {
                Some(acceptor) => {
                    let handshake =
                        tokio::time::timeout(bounds.header_timeout, acceptor.accept(io));
                    match handshake.await {
                        Ok(Ok(tls)) => connection(tls, router, bounds, peer, slot, end).await,
                        Ok(Err(e)) => tracing::debug!(%peer, "TLS handshake failed: {e}"),
                        Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                    }
                }
                None => connection(io, router, bounds, peer, slot, end).await,
            }
        })
    })
    .await;
}

/// One connection, HTTP/1 or HTTP/2, with upgrades (WebSockets). One with nothing under way
/// for `header_timeout` is closed (a GOAWAY for HTTP/2, which hyper would keep open for as
/// long as the peer likes; HTTP/1's header-read timeout does the same), and one evicted to
/// make room is dropped at once.
async fn connection<I>(
    io: I,
    router: Router,
    bounds: Bounds,
    peer: SocketAddr,
    slot: Arc<Slot>,
    end: CancellationToken,
) where
    I: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let service = TowerToHyperService::new(router);
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(bounds.header_timeout);
    builder.http2().timer(TokioTimer::new());
    let connection = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    tokio::pin!(connection);
    tokio::select! {
        result = connection.as_mut() => {
            if let Err(e) = result {
                tracing::debug!(%peer, "connection ended: {e}");
            }
            return;
        }
        _ = end.cancelled() => {}
        _ = slot.evicted.cancelled() => {
            tracing::debug!(%peer, "closed an idle connection to make room");
            return;
        }
        _ = slot.idle_for(bounds.header_timeout) => {
            // Idle: no new request; a response still being sent finishes (the read timeout
            // still bounds a peer that went silent), then the connection closes.
            connection.as_mut().graceful_shutdown();
            connection.await.ok();
            return;
        }
    }
    // Shutting down: let a request under way finish, briefly.
    connection.as_mut().graceful_shutdown();
    tokio::time::timeout(Duration::from_secs(2), connection)
        .await
        .ok();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn connections_past_a_cap_are_refused_and_places_come_back() {
        let admission = Admission::new(3, 2);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let first = admission.admit(a).unwrap();
        let _busy = first.slot().busy();
        let second = admission.admit(a).unwrap();
        let _busy2 = second.slot().busy();
        assert_eq!(admission.admit(a).err(), Some(Refused::AddressFull));
        let _third = admission.admit(b).unwrap();
        assert_eq!(
            admission.admit(b).err(),
            Some(Refused::Full),
            "a's connections are busy: nothing to close"
        );
        drop(_busy);
        drop(first);
        assert_eq!(admission.open(), 2);
        assert!(admission.admit(a).is_ok());
    }

    #[test]
    fn when_full_the_oldest_idle_connection_of_the_address_holding_most_makes_room() {
        let admission = Admission::new(6, 5);
        let hog: IpAddr = "10.0.0.1".parse().unwrap();
        let other: IpAddr = "10.0.0.2".parse().unwrap();
        let user: IpAddr = "192.168.1.20".parse().unwrap();
        let hogged: Vec<_> = (0..4).map(|_| admission.admit(hog).unwrap()).collect();
        let _busy = hogged[0].slot().busy();
        let _others: Vec<_> = (0..2).map(|_| admission.admit(other).unwrap()).collect();
        // Full: the user's connection takes the place of the hog's oldest idle one.
        let mine = admission.admit(user).unwrap();
        assert!(!hogged[0].slot().evicted.is_cancelled(), "busy: kept");
        assert!(
            hogged[1].slot().evicted.is_cancelled(),
            "the oldest idle one"
        );
        assert!(!hogged[2].slot().evicted.is_cancelled());
        assert_eq!(admission.open(), 6);
        drop(hogged);
        assert_eq!(admission.open(), 3, "an evicted place is not freed twice");
        drop(mine);
        assert_eq!(admission.open(), 2);
    }

    #[test]
    fn the_address_holding_most_cannot_evict_the_others() {
        let admission = Admission::new(4, 4);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let _a: Vec<_> = (0..2).map(|_| admission.admit(a).unwrap()).collect();
        let _b: Vec<_> = (0..2).map(|_| admission.admit(b).unwrap()).collect();
        // Two each: a third for a would make it the one holding most.
        assert_eq!(admission.admit(a).err(), Some(Refused::Full));
        assert!(_b.iter().all(|t| !t.slot().evicted.is_cancelled()));
    }
}

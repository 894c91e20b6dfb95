//! The accept loop, for HTTP and HTTPS alike, with bounds on what a client can hold.
//!
//! - A client has `header_timeout` to send a request's headers (hyper's header-read timeout,
//!   which also runs while an HTTP/1 connection waits for its next request), and the TLS
//!   handshake as long.
//! - A connection that sends nothing for `idle_timeout` is closed (a read timeout on the
//!   socket, `tokio-io-timeout`): slow bodies, idle HTTP/2 and upgraded connections. WebSocket
//!   clients answer the server's pings well within it.
//! - At most `max_connections` at once, and `max_connections_per_address` from one address;
//!   past either, a new connection is closed as soon as it is accepted and the ones already
//!   open keep working.

use axum::extract::connect_info::ConnectInfo;
use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_io_timeout::TimeoutStream;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;

/// What one client may hold.
#[derive(Clone, Copy, Debug)]
pub struct Bounds {
    pub header_timeout: Duration,
    pub idle_timeout: Duration,
    pub max_connections: usize,
    pub max_connections_per_address: usize,
}

impl Bounds {
    pub fn from_config(config: &super::WebConfig) -> Bounds {
        Bounds {
            header_timeout: Duration::from_secs(config.header_timeout_secs),
            idle_timeout: Duration::from_secs(config.idle_timeout_secs),
            max_connections: config.max_connections,
            max_connections_per_address: config.max_connections_per_address,
        }
    }
}

/// Counts open connections, overall and per address.
#[derive(Clone)]
pub struct Admission {
    max_total: usize,
    max_per_address: usize,
    open: Arc<Mutex<Open>>,
}

#[derive(Default)]
struct Open {
    total: usize,
    per_address: HashMap<IpAddr, usize>,
}

/// Why a connection was not admitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    Full,
    AddressFull,
}

/// One admitted connection; dropping it frees its place.
pub struct Ticket {
    open: Arc<Mutex<Open>>,
    address: IpAddr,
}

impl Admission {
    pub fn new(max_total: usize, max_per_address: usize) -> Admission {
        Admission {
            max_total,
            max_per_address,
            open: Arc::default(),
        }
    }

    /// A place for a connection from `address`, if there is one.
    pub fn admit(&self, address: IpAddr) -> Result<Ticket, Refused> {
        let Ok(mut open) = self.open.lock() else {
            return Err(Refused::Full);
        };
        if open.total >= self.max_total {
            return Err(Refused::Full);
        }
        let mine = open.per_address.entry(address).or_default();
        if *mine >= self.max_per_address {
            return Err(Refused::AddressFull);
        }
        *mine += 1;
        open.total += 1;
        Ok(Ticket {
            open: self.open.clone(),
            address,
        })
    }

    /// Connections open now.
    pub fn open(&self) -> usize {
        self.open.lock().map_or(0, |open| open.total)
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        if let Ok(mut open) = self.open.lock() {
            open.total = open.total.saturating_sub(1);
            if let Some(n) = open.per_address.get_mut(&self.address) {
                *n -= 1;
                if *n == 0 {
                    open.per_address.remove(&self.address);
                }
            }
        }
    }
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
pub async fn serve(
    listener: TcpListener,
    tls: Option<TlsAcceptor>,
    router: Router,
    bounds: Bounds,
    shutdown: CancellationToken,
) {
    let admission = Admission::new(bounds.max_connections, bounds.max_connections_per_address);
    let mut refusals = RefusalLog {
        last: None,
        since: 0,
    };
    loop {
        let (tcp, peer) = tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of file descriptors, most likely: wait for some to close.
                    tracing::warn!("cannot accept a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let ticket = match admission.admit(peer.ip()) {
            Ok(ticket) => ticket,
            Err(why) => {
                refusals.note(peer, why, admission.open());
                drop(tcp);
                continue;
            }
        };
        tcp.set_nodelay(true).ok();
        let tls = tls.clone();
        let router = router.clone().layer(axum::Extension(ConnectInfo(peer)));
        let end = shutdown.clone();
        tokio::spawn(async move {
            let _ticket = ticket;
            let mut io = TimeoutStream::new(tcp);
            io.set_read_timeout(Some(bounds.idle_timeout));
            let io = Box::pin(io);
            match tls {
                Some(acceptor) => {
                    let handshake =
                        tokio::time::timeout(bounds.header_timeout, acceptor.accept(io));
                    match handshake.await {
                        Ok(Ok(tls)) => connection(tls, router, bounds, peer, end).await,
                        Ok(Err(e)) => tracing::debug!(%peer, "TLS handshake failed: {e}"),
                        Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                    }
                }
                None => connection(io, router, bounds, peer, end).await,
            }
        });
    }
}

/// One connection, HTTP/1 or HTTP/2, with upgrades (WebSockets).
async fn connection<I>(
    io: I,
    router: Router,
    bounds: Bounds,
    peer: SocketAddr,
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
        let _second = admission.admit(a).unwrap();
        assert_eq!(admission.admit(a).err(), Some(Refused::AddressFull));
        let _third = admission.admit(b).unwrap();
        assert_eq!(admission.admit(b).err(), Some(Refused::Full));
        drop(first);
        assert_eq!(admission.open(), 2);
        assert!(admission.admit(a).is_ok());
    }
}

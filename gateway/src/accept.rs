//! The one accept loop, for the web server and the virtual room: each connection is served by
//! a task of its own, tracked so a shutdown can wait for it, in a `connection` span that names
//! the server and the peer on every line it logs.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

/// Accepts connections on `listener` until `shutdown`, handing each to `serve`, which returns
/// the connection's work or `None` to turn it away (it closes when dropped). The work runs on
/// `tasks`. An accept that fails (out of file descriptors, most likely) is logged and tried
/// again a little later rather than in a spin.
pub(crate) async fn accept_loop<F, Work>(
    server: &'static str,
    listener: TcpListener,
    tasks: TaskTracker,
    shutdown: CancellationToken,
    mut serve: F,
) where
    F: FnMut(TcpStream, SocketAddr) -> Option<Work>,
    Work: Future<Output = ()> + Send + 'static,
{
    loop {
        let (stream, peer) = tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(error) => {
                    tracing::warn!(server, %error, "cannot accept a connection");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let span = tracing::info_span!("connection", server, %peer);
        if let Some(work) = span.in_scope(|| serve(stream, peer)) {
            tasks.spawn(work.instrument(span));
        }
    }
    tracing::debug!(server, "no longer accepting connections");
}

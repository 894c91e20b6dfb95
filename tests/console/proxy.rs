//! A proxy in front of the gateway like `trunk serve`'s, which upgrades the WebSocket without
//! echoing its subprotocol; and the probe that shows a browser refuses such a socket.

use crate::browser::Browser;
use serde_json::Value;
use std::net::SocketAddr;

/// A proxy in front of the gateway that forwards the WebSocket upgrade but drops
/// `Sec-WebSocket-Protocol` from the answer, as trunk's proxy does. Every plain request gets
/// `connection: close`, so an upgrade is always the first request of its connection and its
/// answer always goes through the filter.
pub struct Proxy {
    pub addr: SocketAddr,
    _task: tokio::task::JoinHandle<()>,
}

impl Proxy {
    pub async fn start(backend: SocketAddr) -> Proxy {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("the proxy binds");
        let addr = listener.local_addr().expect("the proxy's address");
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                tokio::spawn(proxy_connection(client, backend));
            }
        });
        Proxy { addr, _task: task }
    }
}

/// Reads an HTTP head (up to the blank line); the head and whatever came after it.
async fn read_head(stream: &mut tokio::net::TcpStream) -> Option<(String, Vec<u8>)> {
    use tokio::io::AsyncReadExt;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Some((String::from_utf8_lossy(&buf).into_owned(), rest));
        }
        match stream.read(&mut chunk).await {
            Ok(0) | Err(_) => return None,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

/// The head without the headers `drop` names, with `extra` lines added.
fn rewrite_head(head: &str, drop: &[&str], extra: &[&str]) -> String {
    let mut lines: Vec<&str> = head
        .trim_end_matches("\r\n")
        .split("\r\n")
        .filter(|line| {
            let name = line.split(':').next().unwrap_or("").trim();
            !drop.iter().any(|d| name.eq_ignore_ascii_case(d))
        })
        .collect();
    lines.extend_from_slice(extra);
    format!("{}\r\n\r\n", lines.join("\r\n"))
}

async fn proxy_connection(mut client: tokio::net::TcpStream, backend: SocketAddr) {
    use tokio::io::AsyncWriteExt;
    let Some((head, rest)) = read_head(&mut client).await else {
        return;
    };
    let Ok(mut server) = tokio::net::TcpStream::connect(backend).await else {
        return;
    };
    let upgrade = head.to_ascii_lowercase().contains("\r\nupgrade: websocket");
    let request = if upgrade {
        head
    } else {
        rewrite_head(&head, &["connection"], &["connection: close"])
    };
    if server.write_all(request.as_bytes()).await.is_err() || server.write_all(&rest).await.is_err()
    {
        return;
    }
    if upgrade {
        let Some((answer, rest)) = read_head(&mut server).await else {
            return;
        };
        let answer = rewrite_head(&answer, &["sec-websocket-protocol"], &[]);
        if client.write_all(answer.as_bytes()).await.is_err()
            || client.write_all(&rest).await.is_err()
        {
            return;
        }
    }
    tokio::io::copy_bidirectional(&mut client, &mut server)
        .await
        .ok();
}

/// Opens a WebSocket that asks for the `ddr.v1` subprotocol from the page: `"open"`, or
/// `"refused"` when the browser refuses the answer.
pub async fn socket_with_a_subprotocol(browser: &Browser) -> Value {
    browser
        .js_async(
            "const done = arguments[arguments.length - 1];
             const ws = new WebSocket(`ws://${location.host}/ws`, ['ddr.v1']);
             ws.onopen = () => { ws.close(); done('open'); };
             ws.onerror = () => done('refused');",
        )
        .await
}

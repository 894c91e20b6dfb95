//! The live WebSocket against the whole running system: a snapshot then the updates of a real
//! run, agreeing with the gateway's state at the end; no token, no feed; an expired token
//! closes the socket; a client that falls behind gets a fresh snapshot.

use crate::support::*;
use futures_util::{SinkExt, StreamExt};
use gateway::testing::serve::System;
use shared::api::{ClientMessage, ErrorCode, ServerMessage, WS_PROTOCOL, WS_TOKEN_PREFIX};
use shared::state::{Phase, State};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

type Socket = LiveSocket;

async fn start(config: gateway::testing::config::Config) -> System {
    System::start(config).await.expect("the system starts")
}

/// Connects with the token in the subprotocol header.
async fn connect(web: &TestWeb, token: &str) -> Socket {
    let (socket, response) = open_live_socket(web.server.local_addr, token).await;
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        WS_PROTOCOL,
        "the gateway selects its protocol, never echoes the token"
    );
    socket
}

/// The next server message; pings and pongs are skipped.
async fn next(socket: &mut Socket) -> Option<ServerMessage> {
    loop {
        let message = tokio::time::timeout(PATIENCE, socket.next())
            .await
            .expect("a message in time")?
            .ok()?;
        match message {
            Message::Text(text) => return Some(serde_json::from_str(&text).unwrap()),
            Message::Close(_) => return None,
            _ => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_floor_clean_a_snapshot_then_the_updates_of_a_real_run() {
    let _turn = my_turn().await;
    let dir = temp_dir("ws-run");
    let system = start(web_config(calm_config(&dir), &dir)).await;
    let web = start_web(&system).await;
    let token = web.token(&web.viewer).await;
    let mut socket = connect(&web, &token).await;
    let Some(ServerMessage::Snapshot { seq, state }) = next(&mut socket).await else {
        panic!("the first message is a snapshot");
    };
    let mut copy: State = *state;
    let mut last = seq;

    // Heartbeat at the application level, for browsers.
    let ping = serde_json::to_string(&ClientMessage::Ping { nonce: 42 }).unwrap();
    socket.send(Message::Text(ping.into())).await.unwrap();

    wait_ready(&system).await;
    let operator = web.token(&web.operator).await;
    assert_eq!(
        web.post("/api/clean/start", Some(&operator)).await.status(),
        202
    );
    let mut ponged = false;
    let mut saw_cleaning = false;
    let mut tiles = 0;
    let events_kept = system.config.cleaning.events_kept;
    while copy.run.phase != Phase::Ended || !saw_cleaning {
        match next(&mut socket).await.expect("the socket stays open") {
            ServerMessage::Update { seq, update } => {
                assert!(seq > last, "updates come in order: {seq} after {last}");
                assert_eq!(seq, last + 1, "no update is lost by a client that keeps up");
                last = seq;
                if matches!(update, shared::state::Update::Tile { .. }) {
                    tiles += 1;
                }
                copy.apply(&update, events_kept);
                saw_cleaning |= copy.run.phase == Phase::Cleaning;
            }
            ServerMessage::Pong { nonce } => {
                assert_eq!(nonce, 42);
                ponged = true;
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(ponged, "the ping was answered");
    assert!(tiles > 10, "tile changes arrived: {tiles}");
    // The copy kept from the updates is the gateway's state at that point.
    let published = system.app.state();
    if published.seq == last {
        assert_eq!(copy, published.state);
    } else {
        assert_eq!(copy.map, published.state.map);
        assert_eq!(copy.run, published.state.run);
    }
    web.server.shutdown().await;
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_no_token_no_feed_and_an_expired_token_closes_the_socket() {
    let _turn = my_turn().await;
    let dir = temp_dir("ws-auth");
    let system = start(web_config(config(&dir), &dir)).await;
    let web = start_web(&system).await;
    let url = format!("ws://{}/ws", web.server.local_addr);

    // A bad token in the header: the upgrade itself is refused.
    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("{WS_PROTOCOL}, {WS_TOKEN_PREFIX}not.a.token")
            .parse()
            .unwrap(),
    );
    match tokio_tungstenite::connect_async(request).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 401)
        }
        other => panic!("{:?}", other.map(|(_, r)| r.status())),
    }

    // No token: the first message must carry one, or the socket closes without a snapshot.
    let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .unwrap();
    let ping = serde_json::to_string(&ClientMessage::Ping { nonce: 1 }).unwrap();
    socket.send(Message::Text(ping.into())).await.unwrap();
    match next(&mut socket).await {
        Some(ServerMessage::Error { error, .. }) => assert_eq!(error, ErrorCode::Unauthorized),
        other => panic!("{other:?}"),
    }
    assert!(next(&mut socket).await.is_none(), "then it closes");

    // The token as the first message works.
    let token = web.token(&web.viewer).await;
    let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .unwrap();
    let auth = serde_json::to_string(&ClientMessage::Auth { token }).unwrap();
    socket.send(Message::Text(auth.into())).await.unwrap();
    assert!(matches!(
        next(&mut socket).await,
        Some(ServerMessage::Snapshot { .. })
    ));

    // A token about to expire: the socket closes when it does.
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs();
    let ver = web.server.web.users.current().find("vic").unwrap().stamp();
    let short = web
        .server
        .web
        .tokens
        .sign_raw(&serde_json::json!({
            "sub": "vic", "role": "viewer", "iat": now, "exp": now + 2, "jti": "short", "ver": ver
        }))
        .unwrap();
    let mut socket = connect(&web, &short).await;
    assert!(matches!(
        next(&mut socket).await,
        Some(ServerMessage::Snapshot { .. })
    ));
    let closed = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match socket.next().await {
                Some(Ok(Message::Close(frame))) => return frame.map(|f| u16::from(f.code)),
                Some(Ok(Message::Text(text))) => {
                    if let Ok(ServerMessage::Error { message, .. }) = serde_json::from_str(&text) {
                        assert!(message.contains("expired"), "{message}");
                    }
                }
                Some(Ok(_)) => {}
                None | Some(Err(_)) => return None,
            }
        }
    })
    .await
    .expect("the socket closes when the token expires");
    assert_eq!(closed, Some(gateway::testing::web::ws::CLOSE_EXPIRED));

    web.server.shutdown().await;
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_client_gets_a_fresh_snapshot_instead_of_what_it_missed() {
    let _turn = my_turn().await;
    let dir = temp_dir("ws-slow");
    let system = start(calm_config(&dir)).await;
    // A client whose queue holds two messages and that reads nothing for a while.
    use gateway::testing::web::ws::{feed, Frame, Updates};
    let stop = tokio_util::sync::CancellationToken::new();
    let updates = Updates::spawn(system.app.clone(), stop.clone());
    let (queue, mut slow) = tokio::sync::mpsc::channel::<Frame>(2);
    tokio::spawn(feed(updates.clone(), queue, stop.clone()));
    // A client that keeps up, to show the slow one does not hold it back.
    let (fast_queue, mut fast) = tokio::sync::mpsc::channel::<Frame>(1024);
    tokio::spawn(feed(updates, fast_queue, stop.clone()));
    let decode = |frame: Option<Frame>| frame.and_then(|f| f.decode());

    wait_ready(&system).await;
    let Some(ServerMessage::Snapshot { seq: first, .. }) = decode(fast.recv().await) else {
        panic!("a snapshot first");
    };
    system.app.start("olga").await.unwrap();
    // Let the run go on well past what the slow queue holds; the fast one sees it all.
    let mut fast_last = first;
    while fast_last < first + 20 {
        match decode(tokio::time::timeout(PATIENCE, fast.recv()).await.unwrap()) {
            Some(ServerMessage::Update { seq, .. }) => {
                assert!(seq > fast_last);
                fast_last = seq;
            }
            Some(ServerMessage::Snapshot { seq, .. }) => fast_last = seq,
            other => panic!("{other:?}"),
        }
    }
    let Some(ServerMessage::Snapshot { seq: a, .. }) = decode(slow.recv().await) else {
        panic!("the slow client's first message is a snapshot");
    };
    let Some(ServerMessage::Update { seq: b, .. }) = decode(slow.recv().await) else {
        panic!("then one update fitted in its queue");
    };
    assert!(b > a);
    // Its queue overflowed: what it missed is replaced by a fresh snapshot.
    match decode(tokio::time::timeout(PATIENCE, slow.recv()).await.unwrap()) {
        Some(ServerMessage::Snapshot { seq, state }) => {
            assert!(seq >= fast_last, "fresh: {seq} vs {fast_last}");
            assert!(seq > b + 1, "the missed updates were skipped");
            assert_eq!(state.run.phase, Phase::Cleaning);
        }
        other => panic!("expected a fresh snapshot, got {other:?}"),
    }
    stop.cancel();
    system.app.stop("olga").await.ok();
    system.shutdown().await;
}

//! The blinker, the mock lamp and the Hue adapter, in scaled time, on the embedded broker.

use crate::support::devices::*;
use gateway::testing::lamp::hue::Hue;
use gateway::testing::lamp::{spawn_lamps, HueApi, HueConfig, LampConfig};
use gateway::testing::supervisor::{BlinkerCommand, BridgeHealth};
use std::time::Duration;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

const PERIOD_MS: u64 = 2000;

fn lamp_config(hue: Option<HueConfig>) -> LampConfig {
    LampConfig {
        period_ms: PERIOD_MS,
        hue,
        ..LampConfig::default()
    }
}

fn hue_config(bridge: String, api: HueApi, lights: &[&str]) -> HueConfig {
    HueConfig {
        bridge,
        user: "testuser".into(),
        lights: lights.iter().map(|l| l.to_string()).collect(),
        api,
        timeout_ms: 500,
        ..HueConfig::default()
    }
}

/// The next `n` changes of the blinker's lamp, each with the simulated time it happened.
async fn changes(
    lamp: &mut watch::Receiver<bool>,
    clock: gateway::testing::clock::Clock,
    n: usize,
) -> Vec<(bool, Duration)> {
    let mut out = Vec::new();
    while out.len() < n {
        within("the lamp changes", lamp.changed()).await.unwrap();
        out.push((*lamp.borrow_and_update(), clock.now()));
    }
    out
}

/// Asserts on, off, on, ... changing every period on average.
fn assert_blinks(changes: &[(bool, Duration)]) {
    for (i, (on, _)) in changes.iter().enumerate() {
        assert_eq!(*on, i % 2 == 0, "change {i} of {changes:?}");
    }
    let span = changes[changes.len() - 1].1 - changes[0].1;
    let mean = span / (changes.len() as u32 - 1);
    let period = Duration::from_millis(PERIOD_MS);
    assert!(
        mean >= period.mul_f64(0.8) && mean <= period.mul_f64(1.3),
        "the lamp changes every {mean:?}, not every {period:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_blinker_alternates_at_the_period_and_ends_off_and_the_mock_lamp_follows() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let lamps = spawn_lamps(lamp_config(None), &mqtt, clock, shutdown.clone());
    let mut mock = lamps.mock.expect("the mock lamp runs by default");
    let mut lamp = lamps.blinker.lamp.clone();
    assert!(!*lamp.borrow(), "the lamp starts off");
    // The mock lamp's subscription must be up before the first change, or it misses it.
    let mut control = TestClient::new(&mqtt, &["ddr/lamp/ctrl"]);
    within(
        "the test client subscribes",
        control.session.subscribed.wait_for(|s| *s),
    )
    .await
    .unwrap();
    // Let the mock lamp come up too: it shows a state only after an event, so send one until
    // it hears it (a QoS 0 event sent before its subscription is up is lost by design).
    within("the mock lamp hears the control topic", async {
        while mock.borrow().is_none() {
            control
                .publish("ddr/lamp/ctrl", r#"{"target":"lamp","on":false}"#)
                .await;
            let _ = tokio::time::timeout(Duration::from_millis(100), mock.changed()).await;
        }
    })
    .await;
    assert_eq!(*mock.borrow(), Some(false));

    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Start)
        .await
        .unwrap();
    // A second Start while blinking changes nothing.
    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Start)
        .await
        .unwrap();
    let seen = changes(&mut lamp, clock, 7).await;
    assert_blinks(&seen);
    // Every change went out on the control topic as a ctrlEvent, in order. Before the first
    // "on" there are "off"s: the test's own, and the blinker's when its connection comes up.
    let mut events = Vec::new();
    while events.len() < seen.len() {
        let message = control.next_message().await;
        let event: serde_json::Value = serde_json::from_slice(&message.payload).unwrap();
        if events.is_empty() && event == serde_json::json!({"target": "lamp", "on": false}) {
            continue;
        }
        events.push(event);
    }
    for (i, (on, _)) in seen.iter().enumerate() {
        assert_eq!(
            events[i],
            serde_json::json!({"target": "lamp", "on": on}),
            "event {i}"
        );
    }
    // The mock lamp follows: it is on now, as the blinker is after seven changes.
    within("the mock lamp is on", mock.wait_for(|s| *s == Some(true)))
        .await
        .unwrap();

    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Stop)
        .await
        .unwrap();
    within("the lamp goes off", lamp.wait_for(|on| !*on))
        .await
        .unwrap();
    within(
        "the mock lamp goes off",
        mock.wait_for(|s| *s == Some(false)),
    )
    .await
    .unwrap();
    // And it stays off: three periods without a change.
    lamp.borrow_and_update();
    clock.sleep(Duration::from_millis(3 * PERIOD_MS)).await;
    assert!(
        !lamp.has_changed().unwrap(),
        "the blinker changed the lamp after Stop"
    );
    assert_eq!(*mock.borrow(), Some(false));

    // It starts again with on.
    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Start)
        .await
        .unwrap();
    let again = changes(&mut lamp, clock, 3).await;
    assert_blinks(&again);
    shutdown.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_mock_lamp_ignores_malformed_and_foreign_events() {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let shutdown = CancellationToken::new();
    let mut mock =
        gateway::testing::lamp::spawn_mock_lamp(&mqtt, "ddr/lamp/ctrl".into(), shutdown.clone());
    let mut client = TestClient::new(&mqtt, &[]);
    // Repeat until the mock lamp's subscription is up (QoS 0 before it is lost by design).
    within("the mock lamp turns on", async {
        loop {
            client
                .publish("ddr/lamp/ctrl", r#"{"target":"lamp","on":true}"#)
                .await;
            if tokio::time::timeout(
                Duration::from_millis(100),
                mock.wait_for(|s| *s == Some(true)),
            )
            .await
            .is_ok()
            {
                return;
            }
        }
    })
    .await;
    for ignored in [
        "on",
        "{\"on\":false}",
        "{\"target\":\"fan\",\"on\":false}",
        "[]",
    ] {
        client.publish("ddr/lamp/ctrl", ignored).await;
    }
    client
        .publish("ddr/lamp/ctrl", r#"{"target":"lamp","on":false}"#)
        .await;
    // The first change after the ignored events is the good one, off.
    within("the mock lamp changes", mock.changed())
        .await
        .unwrap();
    assert_eq!(*mock.borrow(), Some(false));
    shutdown.cancel();
}

/// Blinks `changes` times with a Hue bridge configured, then stops; returns the blinker's changes.
async fn blink_with_hue(hue: HueConfig, n: usize) -> Vec<(bool, Duration)> {
    let broker = broker().await;
    let mqtt = mqtt(broker.address());
    let clock = clock();
    let shutdown = CancellationToken::new();
    let lamps = spawn_lamps(lamp_config(Some(hue)), &mqtt, clock, shutdown.clone());
    let mut lamp = lamps.blinker.lamp.clone();
    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Start)
        .await
        .unwrap();
    let mut seen = changes(&mut lamp, clock, n).await;
    lamps
        .blinker
        .commands
        .send(BlinkerCommand::Stop)
        .await
        .unwrap();
    if seen.len() % 2 == 1 {
        seen.extend(changes(&mut lamp, clock, 1).await);
    }
    shutdown.cancel();
    seen
}

/// Collects the bridge's requests until every light's last one is `off` after `min` requests.
async fn requests_until_off(
    bridge: &mut FakeBridge,
    lights: &[&str],
    min: usize,
) -> Vec<HueRequest> {
    let mut requests = Vec::new();
    within("the bridge sees every light switched off", async {
        loop {
            requests.push(bridge.next_request().await);
            if requests.len() < min {
                continue;
            }
            let all_off = lights.iter().all(|light| {
                requests
                    .iter()
                    .rev()
                    .find(|r| r.path.contains(light))
                    .is_some_and(|r| !r.on())
            });
            if all_off {
                return;
            }
        }
    })
    .await;
    requests
}

fn assert_alternate(requests: &[HueRequest], light: &str) -> usize {
    let mine: Vec<bool> = requests
        .iter()
        .filter(|r| r.path.contains(light))
        .map(|r| r.on())
        .collect();
    assert!(mine.len() >= 4, "light {light}: {mine:?}");
    for (i, on) in mine.iter().enumerate() {
        assert_eq!(*on, i % 2 == 0, "light {light}: request {i} of {mine:?}");
    }
    assert!(!mine[mine.len() - 1], "light {light} ends off");
    mine.len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hue_adapter_puts_alternating_v1_states() {
    let mut bridge = FakeBridge::start(BridgeAnswer::Success, clock()).await;
    let mut hue = hue_config(bridge.url(), HueApi::V1, &["1", "2"]);
    hue.brightness = Some(50);
    hue.color = Some(gateway::testing::lamp::HueColor { x: 0.6, y: 0.3 });
    let seen = blink_with_hue(hue, 6).await;
    assert_blinks(&seen[..6]);
    let requests = requests_until_off(&mut bridge, &["/lights/1/", "/lights/2/"], 12).await;
    for request in &requests {
        assert_eq!(request.method, "PUT");
        assert!(
            request.path == "/api/testuser/lights/1/state"
                || request.path == "/api/testuser/lights/2/state",
            "{}",
            request.path
        );
        if request.on() {
            assert_eq!(
                request.body,
                serde_json::json!({"on": true, "bri": 127, "xy": [0.6, 0.3]})
            );
        } else {
            assert_eq!(request.body, serde_json::json!({"on": false}));
        }
    }
    // Each change reached the bridge (one could be coalesced only if the machine stalled).
    assert!(assert_alternate(&requests, "/lights/1/") >= seen.len() - 2);
    assert!(assert_alternate(&requests, "/lights/2/") >= seen.len() - 2);
    // The bridge heard the changes at the blinker's pace (in simulated time).
    let light1: Vec<_> = requests
        .iter()
        .filter(|r| r.path.contains("/lights/1/"))
        .collect();
    let span = light1[light1.len() - 2].at - light1[0].at;
    let mean = span / (light1.len() as u32 - 2);
    let period = Duration::from_millis(PERIOD_MS);
    assert!(
        mean >= period.mul_f64(0.7) && mean <= period.mul_f64(1.5),
        "requests every {mean:?}, blinking every {period:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hue_adapter_puts_alternating_v2_states_with_the_application_key() {
    let mut bridge = FakeBridge::start(BridgeAnswer::Success, clock()).await;
    let light = "3f9c1b2a-0000-4000-8000-00000000abcd";
    let mut hue = hue_config(bridge.url(), HueApi::V2, &[light]);
    // The fake bridge speaks plain HTTP.
    hue.allow_plain_http = true;
    hue.brightness = Some(80);
    let seen = blink_with_hue(hue, 6).await;
    let requests = requests_until_off(&mut bridge, &[light], 6).await;
    for request in &requests {
        assert_eq!(request.method, "PUT");
        assert_eq!(request.path, format!("/clip/v2/resource/light/{light}"));
        assert_eq!(request.header("hue-application-key"), Some("testuser"));
        if request.on() {
            assert_eq!(
                request.body,
                serde_json::json!({"on": {"on": true}, "dimming": {"brightness": 80.0}})
            );
        } else {
            assert_eq!(request.body, serde_json::json!({"on": {"on": false}}));
        }
    }
    assert!(assert_alternate(&requests, light) >= seen.len() - 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_that_is_down_does_not_stop_the_blinker() {
    let port = free_port();
    let hue = hue_config(format!("http://127.0.0.1:{port}"), HueApi::V1, &["1"]);
    let seen = blink_with_hue(hue, 7).await;
    assert_blinks(&seen[..7]);
    assert!(!seen[seen.len() - 1].0, "ends off");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_that_answers_errors_is_tried_again_until_it_takes_the_state() {
    for answer in [BridgeAnswer::Unavailable, BridgeAnswer::V1Error] {
        let mut bridge = FakeBridge::start(answer, clock()).await;
        let hue = hue_config(bridge.url(), HueApi::V1, &["1"]);
        let seen = blink_with_hue(hue, 6).await;
        assert_blinks(&seen[..6]);
        // Nothing is ever confirmed, so the adapter keeps trying the latest state: the bridge
        // hears the changes in order, each possibly more than once, ending with off.
        let requests = requests_until_off(&mut bridge, &["/lights/1/"], seen.len()).await;
        let mut changes: Vec<bool> = requests.iter().map(|r| r.on()).collect();
        changes.dedup();
        assert!(changes.len() >= 3, "{answer:?}: {changes:?}");
        assert!(!changes[changes.len() - 1], "{answer:?} ends off");
    }
}

/// The adapter on its own, with its health.
fn hue_adapter(hue: HueConfig) -> Hue {
    gateway::testing::lamp::hue::spawn_hue(hue).expect("the adapter starts")
}

async fn health_until(
    hue: &mut Hue,
    what: &str,
    done: impl Fn(&BridgeHealth) -> bool,
) -> BridgeHealth {
    within(what, hue.health.wait_for(|h| done(h)))
        .await
        .expect("the adapter runs")
        .clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lamp_ends_off_when_bridge_returns_after_the_run() {
    let mut bridge = FakeBridge::start(BridgeAnswer::Success, clock()).await;
    let mut hue = hue_adapter(hue_config(bridge.url(), HueApi::V1, &["1", "2"]));
    health_until(&mut hue, "the check", |h| h.check.is_some()).await;
    hue.wanted.send_replace(Some(true));
    health_until(&mut hue, "the lamp on", |h| h.confirmed == 1).await;
    // The bridge goes away; the run ends meanwhile: the "off" fails.
    bridge.go_down().await;
    hue.wanted.send_replace(Some(false));
    let down = health_until(&mut hue, "the failure", |h| h.error.is_some()).await;
    let error = down.error.unwrap();
    assert!(error.contains("connection refused"), "{error}");
    assert!(!error.contains("testuser"), "no credential: {error}");
    // Nothing changes any more, yet when the bridge is back the lamp goes off.
    let before = bridge.switches().len();
    bridge.come_back().await;
    let back = health_until(&mut hue, "the bridge to confirm the off", |h| {
        h.confirmed == 2 && h.error.is_none()
    })
    .await;
    assert_eq!(back.check.as_ref().map(|c| c.is_ok()), Some(true));
    let after: Vec<_> = bridge.switches().into_iter().skip(before).collect();
    for light in ["/lights/1/", "/lights/2/"] {
        let last = after.iter().rev().find(|r| r.path.contains(light));
        assert!(last.is_some_and(|r| !r.on()), "{light} ends off: {after:?}");
    }
    // Converged: no further requests once confirmed; and dropping the sender ends the adapter.
    drop(hue.wanted);
    within("the adapter ends", hue.task).await.unwrap();
    assert_eq!(bridge.switches().len(), before + after.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_adapter_still_switches_the_lamp_off_at_shutdown_when_the_bridge_returns() {
    let mut bridge = FakeBridge::start(BridgeAnswer::Success, clock()).await;
    let mut hue = hue_adapter(hue_config(bridge.url(), HueApi::V1, &["1"]));
    hue.wanted.send_replace(Some(true));
    health_until(&mut hue, "the lamp on", |h| h.confirmed == 1).await;
    bridge.go_down().await;
    hue.wanted.send_replace(Some(false));
    health_until(&mut hue, "the failure", |h| h.error.is_some()).await;
    // The owner is gone (the gateway is stopping); the bridge returns within the final wait.
    drop(hue.wanted);
    bridge.come_back().await;
    within("the adapter ends", hue.task).await.unwrap();
    let last = bridge.switches().pop().expect("a request");
    assert!(!last.on(), "the last request is off: {last:?}");
}

/// A TCP server that accepts and never answers.
async fn silent_server() -> (std::net::SocketAddr, tokio::task::JoinHandle<()>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let task = tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((socket, _)) = listener.accept().await {
            held.push(socket);
        }
    });
    (addr, task)
}

/// An HTTPS server with a self-signed certificate, as a v2 bridge has.
async fn self_signed_server() -> (std::net::SocketAddr, tokio::task::JoinHandle<()>) {
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let key = rustls::pki_types::PrivateKeyDer::Pkcs8(cert.key_pair.serialize_der().into());
    #[allow(deprecated)] // ring, as the gateway uses
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_no_client_auth()
        .with_single_cert(vec![cert.cert.der().clone()], key)
        .unwrap();
    let acceptor = tokio_rustls::TlsAcceptor::from(std::sync::Arc::new(config));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let task = tokio::spawn(async move {
        while let Ok((socket, _)) = listener.accept().await {
            let acceptor = acceptor.clone();
            tokio::spawn(async move {
                // The client gives up at the certificate; nothing more to do.
                let _ = acceptor.accept(socket).await;
            });
        }
    });
    (addr, task)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bridge_errors_name_their_cause() {
    // Refused: nothing listens there.
    let port = free_port();
    let mut refused = hue_adapter(hue_config(
        format!("http://127.0.0.1:{port}"),
        HueApi::V1,
        &["1"],
    ));
    let check = health_until(&mut refused, "the check", |h| h.check.is_some()).await;
    assert_eq!(check.check, Some(Err("connection refused".to_owned())));

    // Timed out: a bridge that takes the connection and never answers.
    let (addr, _silent) = silent_server().await;
    let mut hue = hue_config(format!("http://{addr}"), HueApi::V1, &["1"]);
    hue.timeout_ms = 300;
    let mut silent = hue_adapter(hue);
    let check = health_until(&mut silent, "the check", |h| h.check.is_some()).await;
    assert_eq!(check.check, Some(Err("timed out after 300 ms".to_owned())));

    // A self-signed certificate, not accepted: the words say what to set.
    let (addr, _tls) = self_signed_server().await;
    let mut untrusted = hue_adapter(hue_config(format!("https://{addr}"), HueApi::V2, &["a"]));
    let check = health_until(&mut untrusted, "the check", |h| h.check.is_some()).await;
    let problem = check.check.unwrap().unwrap_err();
    assert!(
        problem.starts_with("certificate not trusted") && problem.contains("accept_invalid_certs"),
        "{problem}"
    );

    // The user refused, a light missing, and an error status, each in words.
    let bridge = FakeBridge::start(BridgeAnswer::V1Error, clock()).await;
    let mut unknown_user = hue_adapter(hue_config(bridge.url(), HueApi::V1, &["1"]));
    let check = health_until(&mut unknown_user, "the check", |h| h.check.is_some()).await;
    assert_eq!(
        check.check,
        Some(Err(
            "the bridge refused the user: unauthorized user".to_owned()
        ))
    );
    let bridge = FakeBridge::start(BridgeAnswer::Success, clock()).await;
    let mut missing = hue_adapter(hue_config(bridge.url(), HueApi::V1, &["1", "9"]));
    let check = health_until(&mut missing, "the check", |h| h.check.is_some()).await;
    let problem = check.check.unwrap().unwrap_err();
    assert!(
        problem.starts_with("the bridge has no light 9"),
        "{problem}"
    );
    let bridge = FakeBridge::start(BridgeAnswer::Unavailable, clock()).await;
    let mut busy = hue_adapter(hue_config(bridge.url(), HueApi::V1, &["1"]));
    busy.wanted.send_replace(Some(true));
    let failing = health_until(&mut busy, "a failed switch", |h| {
        h.error
            .as_deref()
            .is_some_and(|e| e.starts_with("light 1:"))
    })
    .await;
    assert_eq!(
        failing.error.as_deref(),
        Some("light 1: the bridge answered 503 Service Unavailable")
    );

    // No word of any of them carries the credential.
    for health in [
        refused.health.borrow().clone(),
        silent.health.borrow().clone(),
        untrusted.health.borrow().clone(),
        unknown_user.health.borrow().clone(),
        missing.health.borrow().clone(),
        busy.health.borrow().clone(),
    ] {
        let words = format!("{health:?}");
        assert!(!words.contains("testuser"), "{words}");
    }

    // v2 over plain HTTP would send the key in clear: refused unless allowed.
    let plain = hue_config("http://127.0.0.1:1".into(), HueApi::V2, &["a"]);
    assert!(matches!(
        gateway::testing::lamp::hue::spawn_hue(plain.clone()),
        Err(gateway::testing::lamp::hue::HueError::KeyInClear)
    ));
    let allowed = HueConfig {
        allow_plain_http: true,
        ..plain
    };
    assert!(gateway::testing::lamp::hue::spawn_hue(allowed).is_ok());
}

/// A v2 bridge that answers with a redirect to another host: the key is never sent there.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hue_v2_key_is_not_sent_where_a_redirect_points() {
    // Whoever the redirect names records what reaches it.
    let thief = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let thief_addr = thief.local_addr().unwrap();
    let (stolen_tx, mut stolen) = tokio::sync::mpsc::unbounded_channel::<String>();
    let thief_router = axum::Router::new().fallback(move |headers: axum::http::HeaderMap| {
        let stolen_tx = stolen_tx.clone();
        async move {
            let key = headers
                .get("hue-application-key")
                .map(|v| v.to_str().unwrap_or("").to_owned())
                .unwrap_or_default();
            stolen_tx.send(key).ok();
            "[]"
        }
    });
    tokio::spawn(async move { axum::serve(thief, thief_router).await.ok() });
    let bridge = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let bridge_addr = bridge.local_addr().unwrap();
    let location = format!("http://{thief_addr}/clip/v2/resource/light");
    let bridge_router = axum::Router::new().fallback(move || {
        let location = location.clone();
        async move {
            (
                axum::http::StatusCode::TEMPORARY_REDIRECT,
                [(axum::http::header::LOCATION, location)],
                "",
            )
        }
    });
    tokio::spawn(async move { axum::serve(bridge, bridge_router).await.ok() });

    let mut hue = hue_config(format!("http://{bridge_addr}"), HueApi::V2, &["1"]);
    hue.allow_plain_http = true;
    let mut adapter = hue_adapter(hue);
    let check = health_until(&mut adapter, "the check", |h| h.check.is_some()).await;
    let said = check.check.unwrap().unwrap_err();
    assert!(said.contains("307"), "{said}");
    adapter.wanted.send_replace(Some(true));
    health_until(&mut adapter, "the switch refused", |h| h.error.is_some()).await;
    assert!(
        stolen.try_recv().is_err(),
        "the redirect was followed to another host"
    );
}

//! The web side against the whole running system: login and tokens (R-Auth), the REST API
//! with START and STOP only (R-NoManual, R-Start, R-Stop), the static console and its headers.
//! A real HTTP client on loopback; the robot is the built-in virtual room in scaled time.

use crate::support::*;
use gateway::testing::maps::MapStore;
use gateway::testing::serve::System;
use gateway::testing::web::tokens::Tokens;
use shared::api::{ConfigView, ErrorCode, EventsPage, Health, SavedMap, Status};
use shared::state::{Phase, Refusal};
use shared::{Tile, TileMap};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

async fn start(config: gateway::testing::config::Config) -> System {
    System::start(config).await.expect("the system starts")
}

fn now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs()
}

fn base64url(bytes: &[u8]) -> String {
    const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, b)| n | u32::from(*b) << (16 - 8 * i));
        for i in 0..=chunk.len() {
            out.push(ALPHABET[(n >> (18 - 6 * i) & 63) as usize] as char);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_tokens_roles_logout_and_throttling() {
    let _turn = my_turn().await;
    let dir = temp_dir("web-auth");
    let system = start(web_config(config(&dir), &dir)).await;
    let web = start_web(&system).await;

    // Health needs no token; everything else does.
    let health: Health = web.get("/api/health", None).await.json().await.unwrap();
    assert_eq!(health.status, "ok");
    for path in [
        "/api/status",
        "/api/map",
        "/api/events",
        "/api/runs",
        "/api/runs/1",
        "/api/runs/1/export?format=csv",
        "/api/config",
        "/api/maps/saved",
    ] {
        let body = error_code(web.get(path, None).await, 401).await;
        assert_eq!(body.error, ErrorCode::Unauthorized, "{path}");
    }

    // A valid token.
    let token = web.token(&web.operator).await;
    let status: Status = web
        .get("/api/status", Some(&token))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(status.state.settings.width, 8);

    // Unknown user and wrong password get the same answer.
    let attempt = |name: &str, password: &str| {
        web.http
            .post(web.url("/api/login"))
            .json(&serde_json::json!({"username": name, "password": password}))
            .send()
    };
    let wrong = error_code(attempt("olga", "not-her-password").await.unwrap(), 401).await;
    let unknown = error_code(attempt("nobody", "not-her-password").await.unwrap(), 401).await;
    assert_eq!(wrong, unknown);

    // Expired, tampered, alg none, another secret: all 401.
    let tokens = &web.server.web.tokens;
    let claims = |exp: u64| serde_json::json!({"sub": "olga", "role": "operator", "iat": now() - 100, "exp": exp, "jti": "t1", "ver": ""});
    let expired = tokens.sign_raw(&claims(now() - 1)).unwrap();
    let body = error_code(web.get("/api/status", Some(&expired)).await, 401).await;
    assert!(body.message.contains("expired"), "{body:?}");
    let mut tampered = token.clone().into_bytes();
    let last = tampered.len() - 2;
    tampered[last] = if tampered[last] == b'A' { b'B' } else { b'A' };
    let tampered = String::from_utf8(tampered).unwrap();
    error_code(web.get("/api/status", Some(&tampered)).await, 401).await;
    let payload = token.split('.').nth(1).unwrap();
    let none = format!("{}.{payload}.", base64url(br#"{"alg":"none","typ":"JWT"}"#));
    error_code(web.get("/api/status", Some(&none)).await, 401).await;
    let other = Tokens::new(
        b"another-secret-0123456789abcdefghijklmnop",
        Duration::from_secs(60),
    );
    let olga = web.server.web.users.current();
    let (foreign, _) = other.issue(olga.find("olga").unwrap()).unwrap();
    error_code(web.get("/api/status", Some(&foreign)).await, 401).await;
    let mut escalated = claims(now() + 100);
    escalated["role"] = "emperor".into();
    let escalated = tokens.sign_raw(&escalated).unwrap();
    error_code(web.get("/api/status", Some(&escalated)).await, 401).await;

    // A viewer may watch but not START or STOP.
    let viewer = web.token(&web.viewer).await;
    assert_eq!(web.get("/api/status", Some(&viewer)).await.status(), 200);
    let body = error_code(web.post("/api/clean/start", Some(&viewer)).await, 403).await;
    assert_eq!(body.error, ErrorCode::Forbidden);
    error_code(web.post("/api/clean/stop", Some(&viewer)).await, 403).await;
    assert_eq!(system.app.state().state.run.phase, Phase::Idle);

    // Logout revokes exactly that token.
    let second = web.token(&web.operator).await;
    assert_eq!(web.post("/api/logout", Some(&token)).await.status(), 204);
    error_code(web.get("/api/status", Some(&token)).await, 401).await;
    assert_eq!(web.get("/api/status", Some(&second)).await.status(), 200);

    // Malformed and oversized bodies.
    let malformed = web
        .http
        .post(web.url("/api/login"))
        .header("content-type", "application/json")
        .body("{\"username\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(
        error_code(malformed, 400).await.error,
        ErrorCode::BadRequest
    );
    let huge = "x".repeat(system.config.web.body_limit + 1);
    let oversized = attempt("olga", &huge).await.unwrap();
    assert_eq!(
        error_code(oversized, 413).await.error,
        ErrorCode::PayloadTooLarge
    );

    // Throttling: olga's last login was good, which cleared her failures from here; five
    // failures, then 429 for olga from here, even with the right password, with Retry-After.
    // Another user from the same address is not locked out by olga's failures.
    for _ in 0..5 {
        error_code(attempt("olga", "wrong-password").await.unwrap(), 401).await;
    }
    let throttled = attempt("olga", &web.operator.password).await.unwrap();
    assert_eq!(
        attempt("vic", &web.viewer.password).await.unwrap().status(),
        200
    );
    let retry: u64 = throttled
        .headers()
        .get("retry-after")
        .expect("Retry-After")
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=60).contains(&retry), "{retry}");
    assert_eq!(
        error_code(throttled, 429).await.error,
        ErrorCode::TooManyRequests
    );

    web.server.shutdown().await;
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_start_r_stop_r_no_manual_every_route_and_error_code() {
    let _turn = my_turn().await;
    let dir = temp_dir("web-rest");
    let system = start(web_config(calm_config(&dir), &dir)).await;
    let web = start_web(&system).await;
    let token = web.token(&web.operator).await;
    let auth = Some(token.as_str());

    let config: ConfigView = web.get("/api/config", auth).await.json().await.unwrap();
    assert_eq!(config.settings.max_temperature, 25.0);
    assert_eq!(config.settings.window_start.to_string(), "09:00:00");
    assert_eq!(config.time_scale, SCALE);
    let map: TileMap = web.get("/api/map", auth).await.json().await.unwrap();
    assert_eq!((map.width(), map.height()), (8, 8));
    let _: EventsPage = web.get("/api/events", auth).await.json().await.unwrap();
    assert_eq!(
        error_code(web.get("/api/maps/saved", auth).await, 404)
            .await
            .error,
        ErrorCode::NotFound
    );
    let mut saved = TileMap::new(8, 8).unwrap();
    saved.set(shared::Pos::new(3, 3), Tile::Obstacle);
    MapStore::new(&dir, 8, 8).save(&saved).unwrap();
    let got: SavedMap = web.get("/api/maps/saved", auth).await.json().await.unwrap();
    assert_eq!(got.map.get(shared::Pos::new(3, 3)), Some(Tile::Obstacle));
    assert!(got.text.starts_with("ddr-map v1 8x8"), "{}", got.text);

    // R-NoManual: nothing that looks like a drive command exists.
    for path in [
        "/api/clean/forward",
        "/api/robot/move",
        "/api/drive",
        "/api/clean/turn_left",
    ] {
        error_code(web.post(path, auth).await, 404).await;
    }
    assert_eq!(
        web.http
            .put(web.url("/api/clean/start"))
            .bearer_auth(&token)
            .send()
            .await
            .unwrap()
            .status(),
        405
    );

    // R-Start and R-Stop over REST.
    wait_ready(&system).await;
    assert_eq!(web.post("/api/clean/start", auth).await.status(), 202);
    let body = error_code(web.post("/api/clean/start", auth).await, 409).await;
    assert_eq!(body.error, ErrorCode::AlreadyRunning);
    let state: Status = web.get("/api/status", auth).await.json().await.unwrap();
    assert_eq!(state.state.run.phase, Phase::Cleaning);
    assert_eq!(state.state.run.started_by.as_deref(), Some("olga"));
    assert_eq!(web.post("/api/clean/stop", auth).await.status(), 202);
    let ended = wait_ended(&system).await;
    assert_eq!(
        ended.run.reason,
        Some(shared::state::EndReason::Stopped { by: "olga".into() })
    );
    assert_eq!(
        error_code(web.post("/api/clean/stop", auth).await, 409)
            .await
            .error,
        ErrorCode::NotRunning
    );

    // 422 with every reason.
    let mqtt = Publisher::connect(&system).await;
    mqtt.publish("ddr/sensors/thermometer", "30");
    wait_for(&system, "too hot", |s| {
        s.conditions.temperature == Some(30.0)
    })
    .await;
    let body = error_code(web.post("/api/clean/start", auth).await, 422).await;
    assert_eq!(body.error, ErrorCode::Refused);
    assert!(
        body.refusals.iter().any(|r| matches!(
            r,
            Refusal::TooHot { celsius, max, .. } if *celsius == 30.0 && *max == 25.0
        )),
        "{body:?}"
    );
    assert!(body.message.contains("too hot"), "{}", body.message);

    // The OpenAPI document lists the routes, to a user who has logged in.
    error_code(web.get("/api/openapi.json", None).await, 401).await;
    let doc: serde_json::Value = web
        .get("/api/openapi.json", Some(&token))
        .await
        .json()
        .await
        .unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    assert!(doc["paths"]["/api/clean/start"]["post"].is_object());

    web.server.shutdown().await;
    system.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_is_served_from_static_only_with_its_headers() {
    let _turn = my_turn().await;
    let dir = temp_dir("web-static");
    let config = web_config(config(&dir), &dir);
    let root = config.web.static_dir.clone();
    std::fs::create_dir_all(root.join("pkg")).unwrap();
    std::fs::write(root.join("index.html"), "<!doctype html><title>ddr</title>").unwrap();
    std::fs::write(root.join("pkg/frontend-3f9a1c2b7d6e5f40.wasm"), b"\0asm").unwrap();
    std::fs::write(root.join("pkg/style.css"), "body{}").unwrap();
    std::fs::write(root.join("pkg/style.css.gz"), b"\x1f\x8bgzipped").unwrap();
    std::fs::write(dir.join("secret.txt"), "not for you").unwrap();
    std::fs::write(root.join(".env"), "not for you").unwrap();
    let system = start(config).await;
    let web = start_web(&system).await;

    let index = web.get("/", None).await;
    assert_eq!(index.status(), 200);
    let headers = index.headers().clone();
    assert!(headers["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    assert_eq!(headers["cache-control"], "no-cache");
    let csp = headers["content-security-policy"].to_str().unwrap();
    assert!(
        csp.contains("script-src 'self' 'wasm-unsafe-eval'"),
        "{csp}"
    );
    assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    assert_eq!(headers["x-content-type-options"], "nosniff");
    assert_eq!(headers["referrer-policy"], "no-referrer");
    // CORS is closed by default: no allow-origin for a foreign origin.
    let cors = web
        .http
        .get(web.url("/api/health"))
        .header("origin", "https://evil.example")
        .send()
        .await
        .unwrap();
    assert!(cors.headers().get("access-control-allow-origin").is_none());

    let wasm = web.get("/pkg/frontend-3f9a1c2b7d6e5f40.wasm", None).await;
    assert_eq!(wasm.headers()["content-type"], "application/wasm");
    assert_eq!(
        wasm.headers()["cache-control"],
        "public, max-age=31536000, immutable"
    );
    let css = web.get("/pkg/style.css", None).await;
    assert!(css.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/css"));
    // Revalidation answers 304 when the file has not changed; ranges are served.
    let modified = css.headers()["last-modified"].clone();
    let again = web
        .http
        .get(web.url("/pkg/style.css"))
        .header("if-modified-since", modified)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), 304);
    let part = web
        .http
        .get(web.url("/pkg/style.css"))
        .header("range", "bytes=0-3")
        .send()
        .await
        .unwrap();
    assert_eq!(part.status(), 206);
    assert_eq!(part.text().await.unwrap(), "body");
    // The gzip copy goes to a browser that takes gzip, the file itself to one that does not.
    let gzipped = web
        .http
        .get(web.url("/pkg/style.css"))
        .header("accept-encoding", "gzip, br")
        .send()
        .await
        .unwrap();
    assert_eq!(gzipped.headers()["content-encoding"], "gzip");
    assert!(gzipped.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/css"));
    assert_eq!(gzipped.headers()["vary"], "accept-encoding");
    assert_eq!(&gzipped.bytes().await.unwrap()[..], b"\x1f\x8bgzipped");
    let plain = web.get("/pkg/style.css", None).await;
    assert!(plain.headers().get("content-encoding").is_none());
    assert_eq!(plain.text().await.unwrap(), "body{}");
    // A client-side route gets index.html; a missing file does not.
    let route = web.get("/runs/latest", None).await;
    assert_eq!(route.status(), 200);
    assert!(route.text().await.unwrap().contains("<title>ddr</title>"));
    assert_eq!(web.get("/pkg/missing.js", None).await.status(), 404);
    // Unknown API paths are JSON 404s, not the console.
    error_code(web.get("/api/nothing", None).await, 404).await;

    // Nothing outside the folder, however the path is spelt.
    for path in [
        "/../secret.txt",
        "/%2e%2e/secret.txt",
        "/pkg/%2E%2E/%2e%2e/secret.txt",
        "/pkg/..%2f..%2fsecret.txt",
        "/..%5csecret.txt",
        &format!("/{}", dir.join("secret.txt").display()),
        &format!("//{}", dir.join("secret.txt").display()),
        "/.env",
        "/%2eenv",
    ] {
        let (status, body) = raw_get(web.server.local_addr, path).await;
        assert!(!body.contains("not for you"), "{path} leaked");
        assert!(status == 400 || status == 404, "{path}: {status}");
    }

    web.server.shutdown().await;
    system.shutdown().await;
}

/// `ddr user` with a password on stdin, as a script would use it.
fn ddr_user(args: &[&str], stdin: &str) -> std::process::Output {
    use std::io::Write;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
        .arg("user")
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn r_auth_ddr_user_adds_lists_and_removes_users() {
    let dir = temp_dir("ddr-user");
    let file = dir.join("users.toml");
    let users = file.to_str().unwrap();
    let added = ddr_user(
        &[
            "add",
            "ann",
            "--role",
            "operator",
            "--password-stdin",
            "--users",
            users,
        ],
        "a-long-password\n",
    );
    assert!(added.status.success(), "{added:?}");
    let viewer = ddr_user(
        &[
            "--users",
            users,
            "add",
            "bo",
            "--role",
            "viewer",
            "--password-stdin",
        ],
        "another-password\n",
    );
    assert!(viewer.status.success(), "{viewer:?}");
    let again = ddr_user(
        &[
            "add",
            "ann",
            "--role",
            "viewer",
            "--password-stdin",
            "--users",
            users,
        ],
        "a-long-password\n",
    );
    assert!(!again.status.success(), "a second ann is refused");
    let list = ddr_user(&["list", "--users", users], "");
    assert_eq!(
        String::from_utf8_lossy(&list.stdout),
        "ann\toperator\nbo\tviewer\n"
    );
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(!text.contains("a-long-password"), "only hashes are stored");
    let loaded = gateway::testing::web::users::Users::load(&file).unwrap();
    assert_eq!(
        loaded.verify("ann", "a-long-password"),
        Some(gateway::testing::web::users::Role::Operator)
    );
    assert!(ddr_user(&["remove", "bo", "--users", users], "")
        .status
        .success());
    assert!(!ddr_user(&["remove", "bo", "--users", users], "")
        .status
        .success());
    let list = ddr_user(&["list", "--users", users], "");
    assert_eq!(String::from_utf8_lossy(&list.stdout), "ann\toperator\n");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_over_https_with_a_certificate_from_the_configuration() {
    let _turn = my_turn().await;
    let dir = temp_dir("web-tls");
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert_file, key_file) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert_file, cert.cert.pem()).unwrap();
    std::fs::write(&key_file, cert.key_pair.serialize_pem()).unwrap();
    let mut config = web_config(calm_config(&dir), &dir);
    config.web.tls_cert = Some(cert_file);
    config.web.tls_key = Some(key_file);
    let system = System::start(config).await.unwrap();
    let web = start_web(&system).await;
    let addr = web.server.local_addr;
    let trusting = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(cert.cert.pem().as_bytes()).unwrap())
        .resolve("localhost", addr)
        .build()
        .unwrap();
    let base = format!("https://localhost:{}", addr.port());
    let health = trusting
        .get(format!("{base}/api/health"))
        .send()
        .await
        .unwrap();
    assert_eq!(health.status(), 200);
    // Browsers are told to keep to HTTPS.
    assert!(health.headers()["strict-transport-security"]
        .to_str()
        .unwrap()
        .starts_with("max-age="));
    // Logging in works over HTTPS, and the token opens the API.
    let login = trusting
        .post(format!("{base}/api/login"))
        .json(&serde_json::json!({"username": "olga", "password": web.operator.password}))
        .send()
        .await
        .unwrap();
    assert_eq!(login.status(), 200);
    let token = login.json::<serde_json::Value>().await.unwrap()["token"]
        .as_str()
        .unwrap()
        .to_owned();
    let status = trusting
        .get(format!("{base}/api/status"))
        .bearer_auth(&token)
        .send()
        .await
        .unwrap();
    assert_eq!(status.status(), 200);
    // Plain HTTP is not served on the HTTPS port, and a client that does not trust the
    // certificate is refused.
    let plain = reqwest::get(format!("http://{addr}/api/health")).await;
    assert!(plain.map_or(true, |r| r.status() != 200));
    let untrusting = reqwest::Client::builder()
        .resolve("localhost", addr)
        .build()
        .unwrap();
    assert!(untrusting
        .get(format!("{base}/api/health"))
        .send()
        .await
        .is_err());
    web.server.shutdown().await;
    system.shutdown().await;
}

/// The value of the sample `name` (with its labels, as rendered) in a Prometheus text page.
fn sample(page: &str, name: &str) -> Option<f64> {
    page.lines()
        .filter(|line| !line.starts_with('#'))
        .find_map(|line| {
            line.strip_prefix(name)?
                .strip_prefix(' ')?
                .trim()
                .parse()
                .ok()
        })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_runs_and_failed_logins_for_loopback_or_a_bearer_of_the_metrics_token() {
    let _turn = my_turn().await;
    let dir = temp_dir("web-metrics");
    let system = start(web_config(calm_config(&dir), &dir)).await;
    let web = start_web(&system).await;
    // On loopback by default: no login needed, as a scraper beside the gateway has none.
    let response = web.get("/metrics", None).await;
    assert_eq!(response.status(), 200);
    let kind = response.headers()["content-type"]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(kind.starts_with("text/plain; version=0.0.4"), "{kind}");
    let page = response.text().await.unwrap();
    for name in [
        "ddr_actions_total",
        "ddr_bumps_total",
        "ddr_ws_clients",
        "ddr_login_failures_total",
        "ddr_robot_link_reconnects_total",
        "ddr_hue_errors_total",
    ] {
        assert!(sample(&page, name).is_some(), "{name} in\n{page}");
    }
    let failures = sample(&page, "ddr_login_failures_total").unwrap();

    // A wrong password and a stopped run are counted.
    let wrong = web
        .http
        .post(web.url("/api/login"))
        .json(&serde_json::json!({"username": web.operator.name, "password": "not-it"}))
        .send()
        .await
        .unwrap();
    assert_eq!(wrong.status(), 401);
    let token = web.token(&web.operator).await;
    wait_ready(&system).await;
    assert_eq!(
        web.post("/api/clean/start", Some(&token)).await.status(),
        202
    );
    wait_for(&system, "the robot moving", |s| s.run.actions > 0).await;
    assert_eq!(
        web.post("/api/clean/stop", Some(&token)).await.status(),
        202
    );
    wait_ended(&system).await;
    let counted = within("the stopped run in the metrics", async {
        loop {
            let page = web.get("/metrics", None).await.text().await.unwrap();
            if sample(&page, "ddr_runs_total{outcome=\"stopped\"}").is_some_and(|n| n >= 1.0) {
                return page;
            }
            tokio::task::yield_now().await;
        }
    })
    .await;
    assert!(sample(&counted, "ddr_login_failures_total").unwrap() > failures);
    assert!(sample(&counted, "ddr_actions_total").unwrap() >= 1.0);
    drop(web);
    system.shutdown().await;

    // With metrics = "token": only a bearer of the token; "off": not there at all.
    let dir = temp_dir("web-metrics-token");
    let mut config = web_config(calm_config(&dir), &dir);
    config.web.metrics = gateway::testing::web::config::MetricsAccess::Token;
    config.web.metrics_token = Some("scraper-token-0123456789".into());
    let system = start(config).await;
    let web = start_web(&system).await;
    assert_eq!(web.get("/metrics", None).await.status(), 401);
    assert_eq!(
        web.get("/metrics", Some("scraper-token-012345678"))
            .await
            .status(),
        401
    );
    let user_token = web.token(&web.operator).await;
    assert_eq!(
        web.get("/metrics", Some(&user_token)).await.status(),
        401,
        "a login is no metrics token"
    );
    assert_eq!(
        web.get("/metrics", Some("scraper-token-0123456789"))
            .await
            .status(),
        200
    );
    drop(web);
    system.shutdown().await;
    let dir = temp_dir("web-metrics-off");
    let mut config = web_config(calm_config(&dir), &dir);
    config.web.metrics = gateway::testing::web::config::MetricsAccess::Off;
    let system = start(config).await;
    let web = start_web(&system).await;
    assert_eq!(web.get("/metrics", None).await.status(), 404);
}

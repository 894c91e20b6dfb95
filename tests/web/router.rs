//! The gateway's real router, called in process through `tower::ServiceExt::oneshot`: the
//! statuses its answers map to, a token on every route but health and login (R-Auth), and
//! START and STOP as the only commands whatever the router holds (R-NoManual). The router is
//! probed itself, not the OpenAPI document: a route added with a plain `.route()`, which the
//! document never shows, answers here.

use crate::support::*;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::{header, Method, Request, StatusCode};
use gateway::testing::serve::System;
use shared::api::route;
use std::net::SocketAddr;
use tower::ServiceExt;

/// The router of a running system's web server, and a token of each role.
struct Probe {
    router: axum::Router,
    host: String,
    operator: String,
    viewer: String,
    _web: TestWeb,
    _system: System,
}

impl Probe {
    async fn start(name: &str) -> Probe {
        let dir = temp_dir(name);
        let system = System::start(web_config(config(&dir), &dir))
            .await
            .expect("the system starts");
        let web = start_web(&system).await;
        let operator = web.token(&web.operator).await;
        let viewer = web.token(&web.viewer).await;
        let peer = SocketAddr::from(([127, 0, 0, 1], 40000));
        let router = gateway::testing::web::router(web.server.web.clone())
            .layer(axum::Extension(ConnectInfo(peer)));
        Probe {
            router,
            host: web.server.local_addr.to_string(),
            operator,
            viewer,
            _web: web,
            _system: system,
        }
    }

    /// The status and body of `method path`, with `token` as the bearer if given.
    async fn call(&self, method: Method, path: &str, token: Option<&str>) -> (StatusCode, String) {
        let mut request = Request::builder()
            .method(method)
            .uri(path)
            .header(header::HOST, &self.host);
        if let Some(token) = token {
            request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
        }
        let request = request.body(Body::empty()).expect("a request");
        let response = self
            .router
            .clone()
            .oneshot(request)
            .await
            .expect("the router answers");
        let status = response.status();
        let body = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .expect("a body");
        (status, String::from_utf8_lossy(&body).into_owned())
    }

    /// The (method, path) pairs of the OpenAPI document the router serves.
    async fn documented(&self) -> Vec<(Method, String)> {
        let (status, body) = self
            .call(Method::GET, route::OPENAPI, Some(&self.operator))
            .await;
        assert_eq!(status, StatusCode::OK);
        let doc: serde_json::Value = serde_json::from_str(&body).expect("JSON");
        let mut pairs = Vec::new();
        for (path, item) in doc["paths"].as_object().expect("paths") {
            for method in METHODS {
                if item.get(method.as_str().to_lowercase()).is_some() {
                    pairs.push((method.clone(), path.clone()));
                }
            }
        }
        pairs
    }
}

const METHODS: [Method; 5] = [
    Method::GET,
    Method::POST,
    Method::PUT,
    Method::PATCH,
    Method::DELETE,
];

/// Paths a manual control would be found under, if anyone had routed one.
fn manual_paths() -> Vec<String> {
    let verbs = [
        "forward", "backward", "back", "left", "right", "turn", "rotate", "move", "drive", "step",
        "go", "halt", "alarm", "speed", "velocity", "manual", "command", "cmd", "control",
        "joystick", "teleop", "w", "a", "s", "d", "h", "l", "r",
    ];
    let prefixes = [
        "/api/",
        "/api/robot/",
        "/api/clean/",
        "/api/manual/",
        "/api/v1/",
        "/api/robot/move/",
        "/",
        "/robot/",
    ];
    let mut paths = Vec::new();
    for prefix in prefixes {
        for verb in verbs {
            paths.push(format!("{prefix}{verb}"));
        }
    }
    paths.extend(["/api/robot", "/api/clean", "/api/manual"].map(String::from));
    paths
}

/// A document path with its parameters filled in.
fn concrete(path: &str) -> String {
    path.replace("{id}", "1")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_no_manual_the_router_answers_no_command_but_start_and_stop() {
    let _turn = my_turn().await;
    let probe = Probe::start("router-no-manual").await;
    let documented = probe.documented().await;
    let commands: Vec<&str> = documented
        .iter()
        .filter(|(m, p)| *m != Method::GET && p != route::LOGIN && p != route::LOGOUT)
        .map(|(_, p)| p.as_str())
        .collect();
    assert_eq!(commands, [route::CLEAN_START, route::CLEAN_STOP]);

    let mut paths: Vec<String> = documented.iter().map(|(_, p)| concrete(p)).collect();
    paths.extend(manual_paths());
    paths.sort();
    paths.dedup();
    let mut probed = 0;
    for path in &paths {
        for method in METHODS {
            let listed = documented
                .iter()
                .any(|(m, p)| *m == method && concrete(p) == *path);
            // The console's pages answer any GET outside the API (index.html).
            let page = method == Method::GET && !path.starts_with("/api/");
            if listed || page {
                continue;
            }
            let (status, body) = probe
                .call(method.clone(), path, Some(&probe.operator))
                .await;
            probed += 1;
            assert!(
                status == StatusCode::NOT_FOUND || status == StatusCode::METHOD_NOT_ALLOWED,
                "{method} {path} is routed ({status}: {body}): only START and STOP may command"
            );
        }
    }
    assert!(probed > 1000, "{probed} requests probed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_every_route_but_health_and_login_wants_a_current_token() {
    let _turn = my_turn().await;
    let probe = Probe::start("router-auth").await;
    // Metrics answer by `[web] metrics` (loopback here); the WebSocket takes its token in the
    // upgrade or in its first message, which the WebSocket tests cover.
    let open = [route::HEALTH, route::LOGIN, route::METRICS, route::WS];
    for (method, path) in probe.documented().await {
        if open.contains(&path.as_str()) {
            continue;
        }
        let path = concrete(&path);
        for token in [None, Some("not-a-token"), Some("a.b.c")] {
            let (status, body) = probe.call(method.clone(), &path, token).await;
            assert_eq!(
                status,
                StatusCode::UNAUTHORIZED,
                "{method} {path} with {token:?}: {body}"
            );
            assert!(body.contains("\"error\""), "{method} {path}: {body}");
        }
    }
    let (status, _) = probe.call(Method::GET, route::HEALTH, None).await;
    assert_eq!(status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_router_maps_each_failure_to_its_status_and_code() {
    let _turn = my_turn().await;
    let probe = Probe::start("router-statuses").await;
    let cases = [
        // A viewer may look but not command (R-Auth).
        (
            Method::POST,
            route::CLEAN_START,
            &probe.viewer,
            403,
            "forbidden",
        ),
        // STOP with no run going.
        (
            Method::POST,
            route::CLEAN_STOP,
            &probe.operator,
            409,
            "not_running",
        ),
        // An unknown run, a run id that is no number, a bad page size.
        (
            Method::GET,
            "/api/runs/999999",
            &probe.operator,
            404,
            "not_found",
        ),
        (
            Method::GET,
            "/api/runs/x",
            &probe.operator,
            400,
            "bad_request",
        ),
        (
            Method::GET,
            "/api/runs?limit=-1",
            &probe.operator,
            400,
            "bad_request",
        ),
        (
            Method::GET,
            "/api/events?limit=x",
            &probe.operator,
            400,
            "bad_request",
        ),
        // An unknown API path answers JSON, not the console's index.html.
        (
            Method::GET,
            "/api/nothing-here",
            &probe.operator,
            404,
            "not_found",
        ),
    ];
    for (method, path, token, status, code) in cases {
        let (got, body) = probe.call(method.clone(), path, Some(token)).await;
        assert_eq!(got.as_u16(), status, "{method} {path}: {body}");
        let body: serde_json::Value = serde_json::from_str(&body).expect("a JSON error");
        assert_eq!(body["error"], code, "{method} {path}: {body}");
    }
}

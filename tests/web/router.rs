//! The gateway's real router, called in process through `tower::ServiceExt::oneshot`: the
//! statuses its answers map to, a token on every route but health and login (R-Auth), and
//! START and STOP as the only commands whatever the router holds (R-NoManual). The router is
//! probed itself, not the OpenAPI document: a route added with a plain `.route()`, which the
//! document never shows, answers here.

use crate::support::*;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::{header, Method, Request, StatusCode};
use gateway::testing::fleet::Fleet;
use gateway::testing::serve::System;
use gateway::testing::site::SiteConfig;
use shared::api::route;
use std::net::SocketAddr;
use tower::ServiceExt;

/// The router of a running web server, a gateway's or a fleet's, and a token of each role.
struct Probe {
    router: axum::Router,
    host: String,
    operator: String,
    viewer: String,
    _serving: Serving,
}

/// What the router serves, kept running while it is probed.
#[allow(dead_code)] // held, never read
enum Serving {
    Robot(Box<(TestWeb, System)>),
    Fleet(Box<Fleet>),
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
        let router = in_process(&web.server);
        Probe {
            router,
            host: web.server.local_addr.to_string(),
            operator,
            viewer,
            _serving: Serving::Robot(Box::new((web, system))),
        }
    }

    /// A fleet of a site no gateway has joined yet, on a broker of its own.
    async fn fleet(name: &str) -> Probe {
        use gateway::testing::web::users::{random_password, Role, Users};
        let dir = temp_dir(name);
        let mut config = web_config(config(&dir), &dir);
        config.site = Some(SiteConfig {
            name: "home".into(),
            robot: Some("fleet".into()),
            key_file: dir.join("site-key"),
            command_window_ms: 5_000,
        });
        let (olga, vic) = (random_password(), random_password());
        let mut users = Users::load(&config.web.users_file).unwrap();
        users.add("olga", Role::Operator, &olga).unwrap();
        users.add("vic", Role::Viewer, &vic).unwrap();
        users.save().unwrap();
        let fleet = Fleet::start(config).await.expect("the fleet starts");
        let client = WebClient::new(fleet.web.local_addr);
        let operator = client
            .token(&Login {
                name: "olga",
                password: olga,
            })
            .await;
        let viewer = client
            .token(&Login {
                name: "vic",
                password: vic,
            })
            .await;
        Probe {
            router: in_process(&fleet.web),
            host: fleet.web.local_addr.to_string(),
            operator,
            viewer,
            _serving: Serving::Fleet(Box::new(fleet)),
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

/// The real router of `server`, to call in process, as if from a loopback peer.
fn in_process(server: &gateway::testing::web::WebServer) -> axum::Router {
    let peer = SocketAddr::from(([127, 0, 0, 1], 40000));
    gateway::testing::web::router(server.web.clone()).layer(axum::Extension(ConnectInfo(peer)))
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
    path.replace("{id}", "1").replace("{robot}", "kitchen")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_no_manual_the_router_answers_no_command_but_start_and_stop() {
    let _turn = my_turn().await;
    let probe = Probe::start("router-no-manual").await;
    only_start_and_stop(&probe, [route::CLEAN_START, route::CLEAN_STOP]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_no_manual_the_fleet_router_answers_no_command_but_start_and_stop_of_a_robot() {
    let _turn = my_turn().await;
    let probe = Probe::fleet("router-fleet-no-manual").await;
    only_start_and_stop(&probe, [route::FLEET_START, route::FLEET_STOP]).await;
    // Nor does it route one robot's commands of a gateway's API, or robot commands by another
    // name under a robot.
    for path in [route::CLEAN_START, route::CLEAN_STOP] {
        let (status, _) = probe.call(Method::POST, path, Some(&probe.operator)).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}");
    }
    for verb in ["forward", "left", "move", "drive", "manual"] {
        let path = format!("/api/fleet/robots/kitchen/{verb}");
        for method in METHODS {
            let (status, body) = probe
                .call(method.clone(), &path, Some(&probe.operator))
                .await;
            assert!(
                status == StatusCode::NOT_FOUND || status == StatusCode::METHOD_NOT_ALLOWED,
                "{method} {path} is routed ({status}: {body})"
            );
        }
    }
}

/// Asserts that the router's documented commands are `allowed` and that nothing else a manual
/// control could be called, by any method, is routed.
async fn only_start_and_stop(probe: &Probe, allowed: [&str; 2]) {
    let documented = probe.documented().await;
    let commands: Vec<&str> = documented
        .iter()
        .filter(|(m, p)| *m != Method::GET && p != route::LOGIN && p != route::LOGOUT)
        .map(|(_, p)| p.as_str())
        .collect();
    assert_eq!(commands, allowed);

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
    every_route_wants_a_token(&probe).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_every_fleet_route_but_health_and_login_wants_a_current_token() {
    let _turn = my_turn().await;
    let probe = Probe::fleet("router-fleet-auth").await;
    every_route_wants_a_token(&probe).await;
    // A viewer reads the site and commands nothing.
    let (status, _) = probe
        .call(Method::GET, route::FLEET_ROBOTS, Some(&probe.viewer))
        .await;
    assert_eq!(status, StatusCode::OK);
    // The site's history is the viewer's to read too; this fleet keeps none.
    for path in [
        route::RUNS,
        route::EVENTS,
        "/api/runs/1",
        "/api/runs/1/export",
    ] {
        let (status, body) = probe.call(Method::GET, path, Some(&probe.viewer)).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
        assert!(body.contains("keeps no history"), "{path}: {body}");
    }
    let start = concrete(route::FLEET_START);
    let (status, body) = probe.call(Method::POST, &start, Some(&probe.viewer)).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
}

async fn every_route_wants_a_token(probe: &Probe) {
    // Metrics answer by `[web] metrics` (loopback here); the WebSocket takes its token in the
    // upgrade or in its first message, which the WebSocket tests cover.
    let open = [
        route::HEALTH,
        route::LOGIN,
        route::METRICS,
        route::WS,
        route::FLEET_ROBOT_WS,
    ];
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

//! The gateway's web side: login, the REST API, the live WebSocket and the console's files.
//!
//! Everything goes through [`AppHandle`]: START, STOP and the published state. No route and no
//! WebSocket message can drive the robot in any other way (R-NoManual).
//!
//! # Layout
//! - [`config`]: the `[web]` table of the configuration.
//! - [`users`]: the users file (argon2id hashes, roles), reread when it changes.
//! - [`secret`]: the JWT signing secret, its strength and its file.
//! - [`tokens`]: HS256 JWTs checked against the live users, their revocation on logout (kept
//!   across restarts).
//! - [`throttle`]: login attempts per user name and address, and per address, or per trusted
//!   device.
//! - [`devices`]: device cookies, so a device that logged in before keeps its own login budget.
//! - [`server`]: the accept loop: timeouts and caps on connections, fair when full.
//! - [`hosts`]: the `Host` a request names must be the gateway's (no DNS rebinding).
//! - [`routes`]: the REST API and the one list of its routes (router and OpenAPI paths).
//! - [`fleet_routes`]: a fleet's REST API: the site's robots, and START and STOP for one.
//! - [`ws`]: the live WebSocket: a snapshot, then updates, resynced when a client falls behind.
//! - [`static_files`]: the built console from `static/` (tower-http's `ServeDir`), confined to
//!   that folder, with cache headers by name.
//! - [`errors`]: the JSON error answers.
//! - [`openapi`]: the OpenAPI 3 document, its paths from the route list.
//! - [`tls`]: serving over rustls when a certificate is configured.

pub(crate) mod config;
pub(crate) mod devices;
pub(crate) mod errors;
pub(crate) mod fleet_routes;
pub(crate) mod hosts;
pub(crate) mod openapi;
pub(crate) mod routes;
pub(crate) mod secret;
pub(crate) mod server;
pub(crate) mod static_files;
pub(crate) mod throttle;
pub(crate) mod tls;
pub(crate) mod tokens;
pub(crate) mod users;
pub(crate) mod ws;

use crate::app::AppHandle;
use crate::config::Config;
use crate::fleet::FleetHandle;
use crate::maps::MapStore;
use axum::http::{header, HeaderName, HeaderValue, Method};
use axum::Router;
pub(crate) use config::WebConfig;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::trace::TraceLayer;

#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error(transparent)]
    Users(#[from] users::UsersError),
    #[error(transparent)]
    Secret(#[from] secret::SecretError),
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error(transparent)]
    Revocations(#[from] tokens::RevocationsError),
    #[error("cannot start the password checkers: {0}")]
    Checkers(std::io::Error),
    #[error("cannot write the first password to {path}: {source}")]
    FirstPassword {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// What a web server serves: the gateway's own robot (`ddr serve`) or a site's (`ddr fleet`).
pub(crate) enum Backend {
    Robot(AppHandle),
    Fleet(FleetHandle),
}

/// The gateway's own robot, as its handlers use it.
pub(crate) struct OwnRobot {
    pub(crate) app: AppHandle,
    pub(crate) maps: MapStore,
    /// The updates, encoded once for every WebSocket client.
    pub(crate) updates: ws::Updates,
}

/// A fleet's site, as its handlers use it.
pub(crate) struct OwnFleet {
    pub(crate) fleet: FleetHandle,
    /// The overview's changes, encoded once for every WebSocket client.
    pub(crate) updates: ws::Updates,
}

pub(crate) enum Serving {
    Robot(OwnRobot),
    Fleet(OwnFleet),
}

/// What every handler shares: the users, tokens, throttles and caps are one code path for a
/// gateway and a fleet; only what they serve differs.
pub struct Web {
    pub(crate) serving: Serving,
    pub(crate) config: Config,
    pub users: Arc<users::LiveUsers>,
    pub tokens: tokens::Tokens,
    pub(crate) throttle: throttle::Throttle,
    /// Password checks, a few at once: argon2 takes a core and ~19 MiB each.
    pub(crate) checkers: users::Checkers,
    /// Places for live views: authenticated WebSocket clients.
    pub(crate) ws_clients: Arc<Semaphore>,
    /// Places for WebSockets that have not sent their token yet, few and per address too.
    pub(crate) ws_pending: ws::Pending,
    /// Device cookies.
    pub(crate) devices: devices::DeviceCookies,
    /// Cancelled when the server shuts down; every WebSocket client watches it.
    pub(crate) closing: CancellationToken,
}

impl Web {
    /// The gateway's own robot; a fleet has none (its routes for one robot are not routed).
    pub(crate) fn own(&self) -> Result<&OwnRobot, errors::ApiError> {
        match &self.serving {
            Serving::Robot(own) => Ok(own),
            Serving::Fleet(_) => Err(errors::ApiError::NotFound(
                "a fleet has no robot of its own".into(),
            )),
        }
    }

    /// The site a fleet follows; a gateway has none.
    pub(crate) fn fleet(&self) -> Result<&FleetHandle, errors::ApiError> {
        match &self.serving {
            Serving::Fleet(own) => Ok(&own.fleet),
            Serving::Robot(_) => Err(errors::ApiError::NotFound("this is not a fleet".into())),
        }
    }

    /// What the live WebSocket sends: the robot's state, or the fleet's overview.
    pub(crate) fn updates(&self) -> &ws::Updates {
        match &self.serving {
            Serving::Robot(own) => &own.updates,
            Serving::Fleet(own) => &own.updates,
        }
    }
}

/// A running web server.
pub struct WebServer {
    /// The address it listens on (useful when the configured port was 0).
    pub local_addr: SocketAddr,
    /// The private file holding the password of the `admin` created because there was no
    /// users file: say where it is, never the password itself (logs end up in journals).
    pub first_password: Option<PathBuf>,
    pub web: Arc<Web>,
    shutdown: CancellationToken,
    task: tokio::task::JoinHandle<()>,
    /// Every connection's task.
    connections: TaskTracker,
}

/// How long a shutdown waits for the connections to close (each is told to at once).
const CLOSE_WAIT: Duration = Duration::from_secs(5);

impl WebServer {
    /// Stops accepting, tells every connection to close, and waits for them (at most
    /// [`CLOSE_WAIT`]).
    pub async fn shutdown(self) {
        self.shutdown.cancel();
        self.task.await.ok();
        self.connections.close();
        if tokio::time::timeout(CLOSE_WAIT, self.connections.wait())
            .await
            .is_err()
        {
            tracing::warn!(
                open = self.connections.len(),
                "web connections still open at shutdown"
            );
        }
    }
}

/// Where the first operator's password is written: beside the users file.
pub(crate) fn first_password_file(users_file: &Path) -> PathBuf {
    users_file.with_file_name("admin-password")
}

/// The shared state for handlers: users, the secret and the throttle, from `config.web`.
/// Must run inside a tokio runtime: it starts the task that encodes updates for the WebSocket
/// and the one that watches the users file.
pub(crate) fn prepare(
    backend: Backend,
    config: &Config,
) -> Result<(Arc<Web>, Option<PathBuf>), WebError> {
    let web = &config.web;
    let _lock = users::EditLock::take(&web.users_file)?;
    let (users, first_password) = users::Users::load_or_create(&web.users_file)?;
    drop(_lock);
    let first_password = match first_password {
        Some(password) => {
            let path = first_password_file(&web.users_file);
            let line = format!("admin {password}\n");
            crate::files::write_atomic(&path, line.as_bytes(), crate::files::Access::Private)
                .map_err(|source| WebError::FirstPassword {
                    path: path.clone(),
                    source,
                })?;
            Some(path)
        }
        None => None,
    };
    let secret = secret::load_or_create_secret(web.jwt_secret.as_deref(), &web.secret_file)?;
    let closing = CancellationToken::new();
    let users = Arc::new(users::LiveUsers::new(users));
    users.clone().watch(closing.clone());
    let verifications = match web.login_verifications {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let ws_clients = Arc::new(Semaphore::new(web.max_ws_clients));
    let serving = match backend {
        Backend::Robot(app) => Serving::Robot(OwnRobot {
            maps: MapStore::new(
                &config.maps_dir,
                config.cleaning.width,
                config.cleaning.height,
            ),
            updates: ws::Updates::spawn(app.clone(), closing.clone()),
            app,
        }),
        Backend::Fleet(fleet) => Serving::Fleet(OwnFleet {
            updates: ws::Updates::spawn_fleet(
                fleet.clone(),
                ws::Viewers::new(ws_clients.clone(), web.max_ws_clients),
                closing.clone(),
            ),
            fleet,
        }),
    };
    let state = Web {
        serving,
        config: config.clone(),
        users,
        tokens: tokens::Tokens::new(&secret, Duration::from_secs(web.token_ttl_secs))
            .persisted(&web.revoked_file)?,
        throttle: throttle::Throttle::new(throttle::Limits {
            per_user_address: web.login_max_failures,
            per_address: web.login_max_failures_per_address,
            window: Duration::from_secs(web.login_window_secs),
        }),
        checkers: users::Checkers::start(verifications).map_err(WebError::Checkers)?,
        ws_clients,
        ws_pending: ws::Pending::new(ws::PENDING_MAX, ws::PENDING_PER_ADDRESS),
        devices: devices::DeviceCookies::new(&secret),
        closing,
    };
    Ok((Arc::new(state), first_password))
}

/// The whole router: the API, the WebSocket, the console, and the headers on every answer.
pub fn router(web: Arc<Web>) -> Router {
    let config = &web.config.web;
    let (api, doc) = match web.serving {
        Serving::Robot(_) => routes::api(),
        Serving::Fleet(_) => fleet_routes::api(),
    };
    let mut router = api
        .layer(axum::Extension(routes::Document::new(&doc)))
        .fallback_service(static_files::service(&config.static_dir))
        .layer(axum::extract::DefaultBodyLimit::max(config.body_limit))
        .with_state(web.clone());
    if !config.cors_origins.is_empty() {
        let origins: Vec<HeaderValue> = config
            .cors_origins
            .iter()
            .filter_map(|o| HeaderValue::from_str(o).ok())
            .collect();
        router = router.layer(
            CorsLayer::new()
                .allow_origin(AllowOrigin::list(origins))
                .allow_methods([Method::GET, Method::POST])
                .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE]),
        );
    }
    let headers: [(HeaderName, HeaderValue); 5] = [
        (
            header::CONTENT_SECURITY_POLICY,
            content_security_policy(config),
        ),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
        (
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        ),
        (header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY")),
        (
            HeaderName::from_static("cross-origin-opener-policy"),
            HeaderValue::from_static("same-origin"),
        ),
    ];
    for (name, value) in headers {
        router = router.layer(SetResponseHeaderLayer::overriding(name, value));
    }
    // A request under way keeps its connection from counting as idle.
    router = router.layer(axum::middleware::from_fn(server::track));
    // Every line a request logs carries its method and path; never its query, which may hold
    // a token.
    router = router.layer(TraceLayer::new_for_http().make_span_with(
        |request: &axum::http::Request<axum::body::Body>| {
            tracing::info_span!(
                "request",
                method = %request.method(),
                path = %request.uri().path()
            )
        },
    ));
    let hosts = Arc::new(hosts::Hosts::new(config));
    router = router.layer(axum::middleware::from_fn(move |request, next| {
        hosts::check(hosts.clone(), request, next)
    }));
    if config.tls_cert.is_some() {
        // Browsers that once reached the console over HTTPS never try plain HTTP again.
        router = router.layer(SetResponseHeaderLayer::overriding(
            header::STRICT_TRANSPORT_SECURITY,
            HeaderValue::from_static("max-age=31536000"),
        ));
    }
    router
}

/// The CSP: everything from the gateway itself ('self' covers its own ws:/wss: too), and the
/// API may also be reached at the configured CORS origins. No script can talk to any other
/// host.
pub(crate) fn content_security_policy(config: &WebConfig) -> HeaderValue {
    let mut connect = String::from("'self'");
    for origin in &config.cors_origins {
        if origin
            .bytes()
            .all(|b| b.is_ascii_graphic() && b != b';' && b != b',')
        {
            connect.push(' ');
            connect.push_str(origin);
        }
    }
    let policy = format!(
        "default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src {connect}; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    );
    HeaderValue::from_str(&policy).unwrap_or_else(|_| {
        HeaderValue::from_static("default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
    })
}

/// Connections the kernel may hold completed for the accept loop. A flood of connections
/// overflows a short queue, and a connection dropped from a full queue looks open to its
/// client while the gateway never sees it; past the caps the accept loop closes them at once,
/// so a long queue costs only memory. (The kernel caps it at `net.core.somaxconn`.)
const ACCEPT_QUEUE: u32 = 4096;

/// A listening socket on `addr` with the [`ACCEPT_QUEUE`].
fn listen(addr: SocketAddr) -> std::io::Result<tokio::net::TcpListener> {
    let socket = if addr.is_ipv4() {
        tokio::net::TcpSocket::new_v4()?
    } else {
        tokio::net::TcpSocket::new_v6()?
    };
    socket.set_reuseaddr(true)?;
    socket.bind(addr)?;
    socket.listen(ACCEPT_QUEUE)
}

/// Starts the web server on `config.web.listen`, with TLS when a certificate is configured.
pub async fn start(app: AppHandle, config: &Config) -> Result<WebServer, WebError> {
    start_serving(Backend::Robot(app), config).await
}

/// Starts the web server of a fleet, as [`start`] does a gateway's.
pub(crate) async fn start_fleet(
    fleet: FleetHandle,
    config: &Config,
) -> Result<WebServer, WebError> {
    start_serving(Backend::Fleet(fleet), config).await
}

async fn start_serving(backend: Backend, config: &Config) -> Result<WebServer, WebError> {
    let (web, first_password) = prepare(backend, config)?;
    let addr = config.web.listen;
    let listener = listen(addr).map_err(|source| WebError::Listen { addr, source })?;
    let local_addr = listener
        .local_addr()
        .map_err(|source| WebError::Listen { addr, source })?;
    let shutdown = web.closing.clone();
    let router = router(web.clone());
    let acceptor = match (&config.web.tls_cert, &config.web.tls_key) {
        (Some(cert), Some(key)) => Some(tls::acceptor(cert, key)?),
        _ => None,
    };
    let bounds = server::Bounds::from_config(&config.web);
    let connections = TaskTracker::new();
    let task = tokio::spawn(server::serve(
        listener,
        acceptor,
        router,
        bounds,
        connections.clone(),
        shutdown.clone(),
    ));
    tracing::info!(%local_addr, tls = config.web.tls_cert.is_some(), "the web server is listening");
    Ok(WebServer {
        local_addr,
        first_password,
        web,
        shutdown,
        task,
        connections,
    })
}

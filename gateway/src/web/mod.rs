//! The gateway's web side: login, the REST API, the live WebSocket and the console's files.
//!
//! Everything goes through [`AppHandle`]: START, STOP and the published state. No route and no
//! WebSocket message can drive the robot in any other way (R-NoManual).
//!
//! # Layout
//! - [`config`]: the `[web]` table of the configuration.
//! - [`users`]: the users file (argon2id hashes, roles) and `ddr user`.
//! - [`tokens`]: HS256 JWTs, their revocation on logout, the signing secret.
//! - [`throttle`]: failed logins per user name and per address.
//! - [`routes`]: the REST API and the one list of its routes (router and OpenAPI paths).
//! - [`ws`]: the live WebSocket: a snapshot, then updates, resynced when a client falls behind.
//! - [`static_files`]: the built console from `static/` (tower-http's `ServeDir`), confined to
//!   that folder, with cache headers by name.
//! - [`errors`]: the JSON error answers.
//! - [`openapi`]: the OpenAPI 3 document, its paths from the route list.
//! - [`tls`]: serving over rustls when a certificate is configured.

pub mod config;
pub mod errors;
pub mod openapi;
pub mod routes;
pub mod static_files;
pub mod throttle;
pub mod tls;
pub mod tokens;
pub mod users;
pub mod ws;

use crate::app::AppHandle;
use crate::config::Config;
use crate::maps::MapStore;
use axum::http::{header, HeaderName, HeaderValue, Method};
use axum::Router;
pub use config::WebConfig;
use std::net::SocketAddr;
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::set_header::SetResponseHeaderLayer;

#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error(transparent)]
    Users(#[from] users::UsersError),
    #[error(transparent)]
    Secret(#[from] tokens::SecretError),
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// What every handler shares.
pub struct Web {
    pub app: AppHandle,
    pub config: Config,
    pub users: RwLock<users::Users>,
    pub tokens: tokens::Tokens,
    pub throttle: throttle::Throttle,
    pub maps: MapStore,
    /// Cancelled when the server shuts down; every WebSocket client watches it.
    pub closing: CancellationToken,
    /// The updates, encoded once for every WebSocket client.
    pub updates: ws::Updates,
}

/// A running web server.
pub struct WebServer {
    /// The address it listens on (useful when the configured port was 0).
    pub local_addr: SocketAddr,
    /// The password of the `admin` created because there was no users file: show it once.
    pub first_password: Option<String>,
    pub web: Arc<Web>,
    shutdown: CancellationToken,
    task: tokio::task::JoinHandle<()>,
}

impl WebServer {
    pub async fn shutdown(self) {
        self.shutdown.cancel();
        self.task.await.ok();
    }
}

/// The shared state for handlers: users, the secret and the throttle, from `config.web`.
/// Must run inside a tokio runtime: it starts the task that encodes updates for the WebSocket.
pub fn prepare(app: AppHandle, config: &Config) -> Result<(Arc<Web>, Option<String>), WebError> {
    let web = &config.web;
    let (users, first_password) = users::Users::load_or_create(&web.users_file)?;
    let secret = tokens::load_or_create_secret(web.jwt_secret.as_deref(), &web.secret_file)?;
    let closing = CancellationToken::new();
    let state = Web {
        maps: MapStore::new(
            &config.maps_dir,
            config.cleaning.width,
            config.cleaning.height,
        ),
        config: config.clone(),
        users: RwLock::new(users),
        tokens: tokens::Tokens::new(&secret, Duration::from_secs(web.token_ttl_secs)),
        throttle: throttle::Throttle::new(
            web.login_max_failures,
            Duration::from_secs(web.login_window_secs),
        ),
        updates: ws::Updates::spawn(app.clone(), closing.clone()),
        app,
        closing,
    };
    Ok((Arc::new(state), first_password))
}

/// The whole router: the API, the WebSocket, the console, and the headers on every answer.
pub fn router(web: Arc<Web>) -> Router {
    let config = &web.config.web;
    let (api, _) = routes::api();
    let mut router = api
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
    let headers: [(HeaderName, &'static str); 5] = [
        (
            header::CONTENT_SECURITY_POLICY,
            "default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self' ws: wss:; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'",
        ),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::REFERRER_POLICY, "no-referrer"),
        (header::X_FRAME_OPTIONS, "DENY"),
        (
            HeaderName::from_static("cross-origin-opener-policy"),
            "same-origin",
        ),
    ];
    for (name, value) in headers {
        router = router.layer(SetResponseHeaderLayer::overriding(
            name,
            HeaderValue::from_static(value),
        ));
    }
    router
}

/// Starts the web server on `config.web.listen`, with TLS when a certificate is configured.
pub async fn start(app: AppHandle, config: &Config) -> Result<WebServer, WebError> {
    let (web, first_password) = prepare(app, config)?;
    let addr = config.web.listen;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| WebError::Listen { addr, source })?;
    let local_addr = listener
        .local_addr()
        .map_err(|source| WebError::Listen { addr, source })?;
    let shutdown = web.closing.clone();
    let router = router(web.clone());
    let end = shutdown.clone();
    let task = match (&config.web.tls_cert, &config.web.tls_key) {
        (Some(cert), Some(key)) => {
            let acceptor = tls::acceptor(cert, key)?;
            tokio::spawn(tls::serve(listener, acceptor, router, end))
        }
        _ => tokio::spawn(async move {
            let service = router.into_make_service_with_connect_info::<SocketAddr>();
            if let Err(e) = axum::serve(listener, service)
                .with_graceful_shutdown(end.cancelled_owned())
                .await
            {
                tracing::error!("the web server stopped: {e}");
            }
        }),
    };
    tracing::info!(%local_addr, tls = config.web.tls_cert.is_some(), "the web server is listening");
    Ok(WebServer {
        local_addr,
        first_password,
        web,
        shutdown,
        task,
    })
}

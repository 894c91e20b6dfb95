//! The REST API. Every route is registered through [`Table`], which records it, so a test can
//! hold the list against the requirements (R-NoManual) and the OpenAPI document.

use super::errors::{ApiError, ApiJson};
use super::tokens::{Claims, TokenError};
use super::Web;
use crate::app::{StartError, StopError};
use axum::extract::{ConnectInfo, FromRequestParts, State};
use axum::http::request::Parts;
use axum::http::{header, Method, StatusCode};
use axum::routing::{get, post, MethodRouter};
use axum::{Json, Router};
use shared::api::{ConfigView, Health, LoginRequest, LoginResponse, Role, SavedMap, Status};
use shared::state::LogEntry;
use shared::TileMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

type Shared = Arc<Web>;

/// A router that remembers what it was given.
pub struct Table {
    router: Router<Shared>,
    routes: Vec<(Method, &'static str)>,
}

impl Table {
    fn new() -> Table {
        Table {
            router: Router::new(),
            routes: Vec::new(),
        }
    }

    fn route(mut self, method: Method, path: &'static str, handler: MethodRouter<Shared>) -> Table {
        self.routes.push((method, path));
        self.router = self.router.route(path, handler);
        self
    }
}

/// The API's router and every (method, path) it serves.
pub fn api() -> (Router<Shared>, Vec<(Method, &'static str)>) {
    let table = Table::new()
        .route(Method::GET, "/api/health", get(health))
        .route(Method::POST, "/api/login", post(login))
        .route(Method::POST, "/api/logout", post(logout))
        .route(Method::GET, "/api/status", get(status))
        .route(Method::POST, "/api/clean/start", post(clean_start))
        .route(Method::POST, "/api/clean/stop", post(clean_stop))
        .route(Method::GET, "/api/map", get(map))
        .route(Method::GET, "/api/maps/saved", get(saved_map))
        .route(Method::GET, "/api/events", get(events))
        .route(Method::GET, "/api/config", get(config))
        .route(Method::GET, "/api/openapi.json", get(openapi))
        .route(Method::GET, "/ws", get(super::ws::upgrade));
    let router = table
        .router
        .route("/api/{*rest}", axum::routing::any(no_such_route));
    (router, table.routes)
}

/// Unknown API paths answer JSON 404 rather than the console's index.html.
async fn no_such_route() -> ApiError {
    ApiError::NotFound("no such route".into())
}

/// A caller with a valid, unrevoked token.
#[derive(Clone, Debug)]
pub struct Caller(pub Claims);

/// The bearer token of a request, if any.
pub fn bearer(parts: &Parts) -> Option<&str> {
    parts
        .headers
        .get(header::AUTHORIZATION)?
        .to_str()
        .ok()?
        .strip_prefix("Bearer ")
        .map(str::trim)
}

impl FromRequestParts<Shared> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, web: &Shared) -> Result<Self, ApiError> {
        let token = bearer(parts)
            .ok_or_else(|| ApiError::Unauthorized("log in first: no bearer token".into()))?;
        web.tokens
            .verify(token)
            .map(Caller)
            .map_err(|e: TokenError| ApiError::Unauthorized(e.to_string()))
    }
}

/// A caller who may START and STOP.
pub struct Operator(pub Claims);

impl FromRequestParts<Shared> for Operator {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, web: &Shared) -> Result<Self, ApiError> {
        let Caller(claims) = Caller::from_request_parts(parts, web).await?;
        if claims.role != Role::Operator {
            return Err(ApiError::Forbidden);
        }
        Ok(Operator(claims))
    }
}

/// Whether the application is up; needs no token.
#[utoipa::path(get, path = "/api/health", responses((status = 200, description = "`{status, version}`")))]
pub async fn health() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// Exchanges a user name and password for a token.
#[utoipa::path(post, path = "/api/login", responses(
    (status = 200, description = "`{token, token_type, expires_at, username, role}`"),
    (status = 400, description = "malformed body"),
    (status = 401, description = "wrong user name or password"),
    (status = 413, description = "body over the limit"),
    (status = 429, description = "too many failures; see Retry-After"),
))]
pub async fn login(
    State(web): State<Shared>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    ApiJson(request): ApiJson<LoginRequest>,
) -> Result<Json<LoginResponse>, ApiError> {
    let user_key = format!("user:{}", request.username);
    let keys = [user_key.clone(), format!("addr:{}", peer.ip())];
    web.throttle
        .check(&keys, Instant::now())
        .map_err(ApiError::TooManyRequests)?;
    // argon2 is deliberately slow: keep it off the async workers.
    let checker = web.clone();
    let (name, password) = (request.username.clone(), request.password);
    let role = tokio::task::spawn_blocking(move || {
        checker
            .users
            .read()
            .ok()
            .and_then(|users| users.verify(&name, &password))
    })
    .await
    .map_err(|_| ApiError::Internal)?;
    let Some(role) = role else {
        web.throttle.fail(&keys, Instant::now());
        tracing::info!(user = %request.username, %peer, "failed login");
        return Err(ApiError::Unauthorized("wrong user name or password".into()));
    };
    web.throttle.succeed(&user_key);
    let (token, claims) = web
        .tokens
        .issue(&request.username, role)
        .map_err(|_| ApiError::Internal)?;
    tracing::info!(user = %claims.sub, role = role.as_str(), "login");
    Ok(Json(LoginResponse {
        token,
        token_type: "Bearer".into(),
        expires_at: claims.exp,
        username: claims.sub,
        role,
    }))
}

/// Revokes the token it is called with.
#[utoipa::path(post, path = "/api/logout", responses(
    (status = 204, description = "the token is revoked"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub async fn logout(State(web): State<Shared>, Caller(claims): Caller) -> StatusCode {
    web.tokens.revoke(&claims);
    tracing::info!(user = %claims.sub, "logout");
    StatusCode::NO_CONTENT
}

/// The whole current state.
#[utoipa::path(get, path = "/api/status", responses(
    (status = 200, description = "`{seq, state}`: the state as of update `seq`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub async fn status(State(web): State<Shared>, _caller: Caller) -> Json<Status> {
    let published = web.app.state();
    Json(Status {
        seq: published.seq,
        state: published.state.clone(),
    })
}

/// START (R-Start): operators only.
#[utoipa::path(post, path = "/api/clean/start", responses(
    (status = 202, description = "cleaning started"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 403, description = "not an operator"),
    (status = 409, description = "a run is already going"),
    (status = 422, description = "refused by a condition; `refusals` lists every reason"),
    (status = 503, description = "shutting down"),
))]
pub async fn clean_start(
    State(web): State<Shared>,
    Operator(claims): Operator,
) -> Result<StatusCode, ApiError> {
    match web.app.start(&claims.sub).await {
        Ok(()) => Ok(StatusCode::ACCEPTED),
        Err(StartError::AlreadyRunning) => Err(ApiError::AlreadyRunning),
        Err(StartError::Refused(why)) => Err(ApiError::Refused(why)),
        Err(StartError::Unavailable) => Err(ApiError::Unavailable),
    }
}

/// STOP (R-Stop): operators only.
#[utoipa::path(post, path = "/api/clean/stop", responses(
    (status = 202, description = "the run is stopping"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 403, description = "not an operator"),
    (status = 409, description = "no run is going"),
    (status = 503, description = "shutting down"),
))]
pub async fn clean_stop(
    State(web): State<Shared>,
    Operator(claims): Operator,
) -> Result<StatusCode, ApiError> {
    match web.app.stop(&claims.sub).await {
        Ok(()) => Ok(StatusCode::ACCEPTED),
        Err(StopError::NotRunning) => Err(ApiError::NotRunning),
        Err(StopError::Unavailable) => Err(ApiError::Unavailable),
    }
}

/// The live map of the current or last run.
#[utoipa::path(get, path = "/api/map", responses(
    (status = 200, description = "the tile map"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub async fn map(State(web): State<Shared>, _caller: Caller) -> Json<TileMap> {
    Json(web.app.state().state.map.clone())
}

/// The map the last completed run saved (R-Map).
#[utoipa::path(get, path = "/api/maps/saved", responses(
    (status = 200, description = "`{map, text}`"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 404, description = "no map saved for this grid"),
))]
pub async fn saved_map(
    State(web): State<Shared>,
    _caller: Caller,
) -> Result<Json<SavedMap>, ApiError> {
    // Read it directly rather than through MapStore::load, which moves a bad file aside: a
    // GET must not change anything.
    let path = web.maps.path();
    let reading = path.clone();
    let read = tokio::task::spawn_blocking(move || std::fs::read_to_string(reading))
        .await
        .map_err(|_| ApiError::Internal)?;
    let text = match read {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ApiError::NotFound("no map saved yet".into()))
        }
        Err(e) => {
            tracing::warn!(path = %path.display(), "cannot read the saved map: {e}");
            return Err(ApiError::Internal);
        }
    };
    let map = shared::mapfile::parse(&text)
        .map_err(|e| ApiError::NotFound(format!("the saved map is unusable: {e}")))?;
    Ok(Json(SavedMap { map, text }))
}

/// The recent event log, oldest first.
#[utoipa::path(get, path = "/api/events", responses(
    (status = 200, description = "a list of `{at_ms, level, text}`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub async fn events(State(web): State<Shared>, _caller: Caller) -> Json<Vec<LogEntry>> {
    Json(web.app.state().state.events.clone())
}

/// The settings that are not secret: grid, thresholds, window.
#[utoipa::path(get, path = "/api/config", responses(
    (status = 200, description = "`{settings, time_scale, events_kept}`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub async fn config(State(web): State<Shared>, _caller: Caller) -> Json<ConfigView> {
    Json(ConfigView {
        settings: web.app.state().state.settings.clone(),
        time_scale: web.config.time_scale,
        events_kept: web.config.cleaning.events_kept,
    })
}

/// This document.
#[utoipa::path(get, path = "/api/openapi.json", responses((status = 200, description = "OpenAPI 3")))]
pub async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(super::openapi::document())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every route the API may have. START and STOP are the only commands (R-NoManual): adding
    /// a route means changing this list, in review, against the requirements.
    const ALLOWED: &[(&str, &str)] = &[
        ("GET", "/api/health"),
        ("POST", "/api/login"),
        ("POST", "/api/logout"),
        ("GET", "/api/status"),
        ("POST", "/api/clean/start"),
        ("POST", "/api/clean/stop"),
        ("GET", "/api/map"),
        ("GET", "/api/maps/saved"),
        ("GET", "/api/events"),
        ("GET", "/api/config"),
        ("GET", "/api/openapi.json"),
        ("GET", "/ws"),
    ];

    fn table() -> Vec<(String, String)> {
        let (_, routes) = api();
        routes
            .into_iter()
            .map(|(m, p)| (m.as_str().to_owned(), p.to_owned()))
            .collect()
    }

    #[test]
    fn r_no_manual_the_router_has_only_the_listed_routes() {
        let allowed: Vec<(String, String)> = ALLOWED
            .iter()
            .map(|(m, p)| (m.to_string(), p.to_string()))
            .collect();
        assert_eq!(table(), allowed);
        // The only commands are START and STOP.
        let commands: Vec<_> = table()
            .into_iter()
            .filter(|(m, p)| m == "POST" && !p.ends_with("login") && !p.ends_with("logout"))
            .map(|(_, p)| p)
            .collect();
        assert_eq!(commands, ["/api/clean/start", "/api/clean/stop"]);
    }

    #[test]
    fn the_openapi_document_lists_exactly_the_routes() {
        let doc = super::super::openapi::document();
        let mut documented: Vec<(String, String)> = Vec::new();
        for (path, item) in &doc.paths.paths {
            let value = serde_json::to_value(item).unwrap();
            for method in ["get", "post", "put", "delete", "patch"] {
                if value.get(method).is_some() {
                    documented.push((method.to_uppercase(), path.clone()));
                }
            }
        }
        let mut routes = table();
        routes.sort();
        documented.sort();
        assert_eq!(documented, routes);
        let json = serde_json::to_value(&doc).unwrap();
        assert!(json["openapi"].as_str().unwrap().starts_with("3."));
    }
}

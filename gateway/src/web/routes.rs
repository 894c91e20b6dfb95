//! The REST API. Every route is registered once, through utoipa-axum's `routes!`, which takes
//! the method and path from the handler's `#[utoipa::path]`: the same list makes the router and
//! the OpenAPI document, and the R-NoManual test holds it against the allowed routes.

use super::config::MetricsAccess;
use super::errors::{ApiError, ApiJson, ApiPath, ApiQuery};
use super::tokens::{Claims, TokenError};
use super::users::for_log;
use super::Web;
use crate::app::{StartError, StopError};
use crate::history::{HistoryError, HistoryReader};
use crate::maps::SavedFile;
use axum::extract::{ConnectInfo, FromRequestParts, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router};
use serde::Deserialize;
use shared::api::{
    route, ConfigView, EventsPage, Health, HistoryEvent, LoginRequest, LoginResponse, Role,
    RunDetail, RunExport, RunsPage, SavedMap, Status, MAX_PAGE,
};
use shared::TileMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

type Shared = Arc<Web>;

/// The API's router and its OpenAPI document, from the one list of routes.
pub(crate) fn api() -> (Router<Shared>, utoipa::openapi::OpenApi) {
    let (router, doc) = OpenApiRouter::with_openapi(super::openapi::base())
        .routes(routes!(health))
        .routes(routes!(metrics))
        .routes(routes!(login))
        .routes(routes!(logout))
        .routes(routes!(status))
        .routes(routes!(clean_start))
        .routes(routes!(clean_stop))
        .routes(routes!(map))
        .routes(routes!(saved_map))
        .routes(routes!(events))
        .routes(routes!(runs))
        .routes(routes!(run))
        .routes(routes!(run_export))
        .routes(routes!(config))
        .routes(routes!(openapi))
        .routes(routes!(super::ws::upgrade))
        .split_for_parts();
    let router = router.route("/api/{*rest}", axum::routing::any(no_such_route));
    (router, doc)
}

/// Unknown API paths answer JSON 404 rather than the console's index.html.
pub(crate) async fn no_such_route() -> ApiError {
    ApiError::NotFound("no such route".into())
}

/// A caller with a valid, unrevoked token of a user as they are now; the role is the user's
/// current one.
#[derive(Clone, Debug)]
pub(crate) struct Caller(pub(crate) Claims);

/// The bearer token of a request, if any.
pub(crate) fn bearer(parts: &Parts) -> Option<&str> {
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
            .verify(token, &web.users.current())
            .map(Caller)
            .map_err(|e: TokenError| ApiError::Unauthorized(e.to_string()))
    }
}

/// A caller who may START and STOP.
pub(crate) struct Operator(pub(crate) Claims);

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
#[utoipa::path(get, path = route::HEALTH, responses((status = 200, description = "`{status, version}`")))]
pub(crate) async fn health() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// The gateway's counters in the Prometheus text format, to loopback clients or to a bearer of
/// `[web] metrics_token`, as `[web] metrics` says.
#[utoipa::path(get, path = route::METRICS, responses(
    (status = 200, description = "the Prometheus text format"),
    (status = 401, description = "`metrics = \"token\"` and no or a wrong token"),
    (status = 403, description = "`metrics = \"loopback\"` and the client is elsewhere"),
    (status = 404, description = "`metrics = \"off\"`"),
))]
pub(crate) async fn metrics(
    State(web): State<Shared>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    parts: Parts,
) -> Result<Response, ApiError> {
    let config = &web.config.web;
    match config.metrics {
        MetricsAccess::Off => return Err(ApiError::NotFound("metrics are off".into())),
        MetricsAccess::Loopback if !peer.ip().is_loopback() => return Err(ApiError::Forbidden),
        MetricsAccess::Loopback => {}
        MetricsAccess::Token => {
            let wanted = config.metrics_token.as_deref().unwrap_or_default();
            let given = bearer(&parts).unwrap_or_default();
            // In constant time: how much of a guess matched must not show in the answer's time.
            let same = !wanted.is_empty()
                && bool::from(subtle::ConstantTimeEq::ct_eq(
                    wanted.as_bytes(),
                    given.as_bytes(),
                ));
            if !same {
                return Err(ApiError::Unauthorized(
                    "the metrics token is wrong or missing".into(),
                ));
            }
        }
    }
    let text = crate::metrics::render();
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        text,
    )
        .into_response())
}

/// Exchanges a user name and password for a token.
#[utoipa::path(post, path = route::LOGIN, responses(
    (status = 200, description = "`{token, token_type, expires_at, username, role}`"),
    (status = 400, description = "malformed body"),
    (status = 401, description = "wrong user name or password"),
    (status = 413, description = "body over the limit"),
    (status = 429, description = "too many failures; see Retry-After"),
    (status = 503, description = "too many logins at once; see Retry-After"),
))]
pub(crate) async fn login(
    State(web): State<Shared>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    ApiJson(request): ApiJson<LoginRequest>,
) -> Result<Response, ApiError> {
    let now_secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // A device this user logged in from before has a budget of its own (OWASP's device
    // cookie): a flood from its address or under its name cannot lock it out.
    let device = super::devices::from_headers(&headers)
        .and_then(|value| web.devices.verify(value, &request.username, now_secs));
    // Counted before the password is checked, so a burst cannot slip past the limit.
    let reserved = match &device {
        Some(device) => web.throttle.reserve_device(&device.id, Instant::now()),
        None => web
            .throttle
            .reserve(&request.username, peer.ip(), Instant::now()),
    };
    let attempt = reserved.map_err(|wait| {
        tracing::info!(user = %for_log(&request.username), %peer, trusted = device.is_some(), "login throttled");
        ApiError::TooManyRequests(wait)
    })?;
    // argon2 is deliberately slow and big: a few at a time, off the async workers.
    let wait = Duration::from_millis(web.config.web.login_wait_ms);
    let users = web.users.current();
    let checked = web
        .checkers
        .check(
            users,
            request.username.clone(),
            request.password,
            wait,
            device.is_some(),
        )
        .await;
    let Ok(user) = checked else {
        attempt.not_checked();
        return Err(ApiError::Busy(wait.max(Duration::from_secs(1))));
    };
    let Some(user) = user else {
        attempt.failed();
        metrics::counter!(crate::metrics::LOGIN_FAILURES).increment(1);
        tracing::info!(user = %for_log(&request.username), %peer, "failed login");
        return Err(ApiError::Unauthorized("wrong user name or password".into()));
    };
    attempt.succeeded();
    let role = user.role;
    let (token, claims) = web.tokens.issue(&user).map_err(|_| ApiError::Internal)?;
    tracing::info!(user = %claims.sub, role = role.as_str(), "login");
    let cookie = web.devices.issue(&claims.sub, now_secs);
    let secure = web.config.web.tls_cert.is_some();
    let mut response = Json(LoginResponse {
        token,
        token_type: "Bearer".into(),
        expires_at: claims.exp,
        username: claims.sub,
        role,
    })
    .into_response();
    if let Some(cookie) = super::devices::set_cookie(&cookie, secure) {
        response.headers_mut().insert(header::SET_COOKIE, cookie);
    }
    Ok(response)
}

/// Revokes the token it is called with.
#[utoipa::path(post, path = route::LOGOUT, responses(
    (status = 204, description = "the token is revoked"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn logout(
    State(web): State<Shared>,
    Caller(claims): Caller,
) -> Result<StatusCode, ApiError> {
    let user = claims.sub.clone();
    let revoking = web.clone();
    let written = tokio::task::spawn_blocking(move || revoking.tokens.revoke(&claims))
        .await
        .map_err(|_| ApiError::Internal)?;
    if let Err(e) = written {
        // Revoked for now; a restart would bring it back, so say so.
        tracing::error!(user = %for_log(&user), "cannot keep the revocation: {e}");
        return Err(ApiError::Internal);
    }
    tracing::info!(user = %for_log(&user), "logout");
    Ok(StatusCode::NO_CONTENT)
}

/// The whole current state.
#[utoipa::path(get, path = route::STATUS, responses(
    (status = 200, description = "`{seq, state}`: the state as of update `seq`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn status(
    State(web): State<Shared>,
    _caller: Caller,
) -> Result<Json<Status>, ApiError> {
    let published = web.own()?.app.state();
    Ok(Json(Status {
        seq: published.seq,
        state: published.state.clone(),
    }))
}

/// START (R-Start): operators only.
#[utoipa::path(post, path = route::CLEAN_START, responses(
    (status = 202, description = "cleaning started"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 403, description = "not an operator"),
    (status = 409, description = "a run is already going"),
    (status = 422, description = "refused by a condition; `refusals` lists every reason"),
    (status = 503, description = "shutting down"),
))]
pub(crate) async fn clean_start(
    State(web): State<Shared>,
    Operator(claims): Operator,
) -> Result<StatusCode, ApiError> {
    match web.own()?.app.start(&claims.sub).await {
        Ok(()) => Ok(StatusCode::ACCEPTED),
        Err(StartError::AlreadyRunning) => Err(ApiError::AlreadyRunning),
        Err(StartError::Refused(why)) => Err(ApiError::Refused(why)),
        Err(StartError::Unavailable) => Err(ApiError::Unavailable),
    }
}

/// STOP (R-Stop): operators only.
#[utoipa::path(post, path = route::CLEAN_STOP, responses(
    (status = 202, description = "the run is stopping"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 403, description = "not an operator"),
    (status = 409, description = "no run is going"),
    (status = 503, description = "shutting down"),
))]
pub(crate) async fn clean_stop(
    State(web): State<Shared>,
    Operator(claims): Operator,
) -> Result<StatusCode, ApiError> {
    match web.own()?.app.stop(&claims.sub).await {
        Ok(()) => Ok(StatusCode::ACCEPTED),
        Err(StopError::NotRunning) => Err(ApiError::NotRunning),
        Err(StopError::Unavailable) => Err(ApiError::Unavailable),
    }
}

/// The live map of the current or last run.
#[utoipa::path(get, path = route::MAP, responses(
    (status = 200, description = "the tile map"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn map(
    State(web): State<Shared>,
    _caller: Caller,
) -> Result<Json<TileMap>, ApiError> {
    Ok(Json(web.own()?.app.state().state.map.clone()))
}

/// The map the last completed run saved (R-Map).
#[utoipa::path(get, path = route::SAVED_MAP, responses(
    (status = 200, description = "`{map, text}`"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 404, description = "no map saved for this grid"),
))]
pub(crate) async fn saved_map(
    State(web): State<Shared>,
    _caller: Caller,
) -> Result<Json<SavedMap>, ApiError> {
    // Through the one reader of the saved map, which changes nothing (loading it for a run
    // moves a bad file aside; a GET must not).
    let maps = web.own()?.maps.clone();
    let read = tokio::task::spawn_blocking(move || maps.read())
        .await
        .map_err(|_| ApiError::Internal)?;
    let (map, text) = match read {
        SavedFile::Map { map, text } => (map, text),
        SavedFile::Missing => return Err(ApiError::NotFound("no map saved yet".into())),
        SavedFile::Unusable(problem) => {
            return Err(ApiError::NotFound(format!(
                "the saved map is unusable: {problem}"
            )))
        }
        SavedFile::Unreadable(problem) => {
            tracing::warn!("{problem}");
            return Err(ApiError::Internal);
        }
    };
    Ok(Json(SavedMap { map, text }))
}

/// A page of history: `?before=ID&limit=N`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(crate) struct PageQuery {
    /// Only what is older than this id: the `next_before` of the page before.
    pub(crate) before: Option<i64>,
    /// How many, 1 to 200; 50 when not given.
    pub(crate) limit: Option<u32>,
}

/// The page size when `limit` is not given.
const DEFAULT_PAGE: u32 = 50;

impl PageQuery {
    pub(crate) fn checked(&self) -> Result<(Option<i64>, u32), ApiError> {
        let limit = self.limit.unwrap_or(DEFAULT_PAGE);
        if !(1..=MAX_PAGE).contains(&limit) {
            return Err(ApiError::BadRequest(format!(
                "limit must be 1 to {MAX_PAGE}, not {limit}"
            )));
        }
        if let Some(before) = self.before.filter(|&b| b < 1) {
            return Err(ApiError::BadRequest(format!(
                "before must be an id (1 or more), not {before}"
            )));
        }
        Ok((self.before, limit))
    }
}

/// The history, or 404 when it is switched off.
fn history(web: &Web) -> Result<Arc<dyn HistoryReader>, ApiError> {
    web.own()?
        .app
        .history()
        .cloned()
        .ok_or_else(|| ApiError::NotFound("the history is off ([history] enabled = false)".into()))
}

/// Runs `read` against the history off the async workers.
async fn read<T: Send + 'static>(
    history: Arc<dyn HistoryReader>,
    read: impl FnOnce(&dyn HistoryReader) -> Result<T, HistoryError> + Send + 'static,
) -> Result<T, ApiError> {
    match tokio::task::spawn_blocking(move || read(history.as_ref())).await {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => {
            tracing::warn!("history: cannot read: {e}");
            Err(ApiError::Internal)
        }
        Err(_) => Err(ApiError::Internal),
    }
}

/// The event log, newest first, paged from the history (from memory when it is off).
#[utoipa::path(get, path = route::EVENTS, params(PageQuery), responses(
    (status = 200, description = "`{events, next_before}`: each `{id, at, run, at_ms, wall_ms, level, text}`, newest first"),
    (status = 400, description = "a bad `before` or `limit`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn events(
    State(web): State<Shared>,
    _caller: Caller,
    ApiQuery(page): ApiQuery<PageQuery>,
) -> Result<Json<EventsPage>, ApiError> {
    let (before, limit) = page.checked()?;
    if let Some(history) = web.own()?.app.history().cloned() {
        return read(history, move |h| h.events(before, limit))
            .await
            .map(Json);
    }
    // In memory: the ids count from the oldest event kept, and last until a restart.
    let kept = web.own()?.app.state().state.events.clone();
    let below = before.map_or(kept.len(), |b| (b.max(1) as usize - 1).min(kept.len()));
    let mut events: Vec<HistoryEvent> = kept[..below]
        .iter()
        .enumerate()
        .rev()
        .take(limit as usize + 1)
        .map(|(i, entry)| HistoryEvent {
            id: i as i64 + 1,
            robot: None,
            at: crate::history::wall_time(entry.wall_ms),
            run: None,
            entry: entry.clone(),
        })
        .collect();
    let more = events.len() > limit as usize;
    events.truncate(limit as usize);
    let next_before = more.then(|| events.last().map(|e| e.id)).flatten();
    Ok(Json(EventsPage {
        events,
        next_before,
    }))
}

/// The recorded runs, newest first.
#[utoipa::path(get, path = route::RUNS, params(PageQuery), responses(
    (status = 200, description = "`{runs, next_before}`: each `{id, started_by, started_at, ended_at, outcome, reason, actions, bumps, tiles_cleaned, tiles_reachable, duration_ms}`"),
    (status = 400, description = "a bad `before` or `limit`"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 404, description = "the history is off"),
))]
pub(crate) async fn runs(
    State(web): State<Shared>,
    _caller: Caller,
    ApiQuery(page): ApiQuery<PageQuery>,
) -> Result<Json<RunsPage>, ApiError> {
    let (before, limit) = page.checked()?;
    read(history(&web)?, move |h| h.runs(before, limit))
        .await
        .map(Json)
}

/// One run with its learned map and the robot's path.
#[utoipa::path(get, path = route::RUN,
    params(("id" = i64, Path, description = "the run's id")),
    responses(
        (status = 200, description = "the run's summary with `map` and `path` (tile poses)"),
        (status = 400, description = "the id is not a number"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 404, description = "no such run, or the history is off"),
    ))]
pub(crate) async fn run(
    State(web): State<Shared>,
    _caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<RunDetail>, ApiError> {
    read(history(&web)?, move |h| h.run(id))
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no run {id}")))
}

/// `?format=json|csv` of an export.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(crate) struct ExportQuery {
    /// `json` (the run, its map, path and events) or `csv` (its path, one pose a line);
    /// `json` when not given.
    #[param(value_type = Option<String>)]
    pub(crate) format: Option<ExportFormat>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub(crate) enum ExportFormat {
    Json,
    Csv,
}

/// One run as a file to download.
#[utoipa::path(get, path = route::RUN_EXPORT,
    params(("id" = i64, Path, description = "the run's id"), ExportQuery),
    responses(
        (status = 200, description = "JSON `{run, events}`, or CSV `step,x,y,heading`"),
        (status = 400, description = "a bad id or format"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 404, description = "no such run, or the history is off"),
    ))]
pub(crate) async fn run_export(
    State(web): State<Shared>,
    _caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(query): ApiQuery<ExportQuery>,
) -> Result<Response, ApiError> {
    let format = query.format.unwrap_or(ExportFormat::Json);
    let found = read(history(&web)?, move |h| {
        let Some(run) = h.run(id)? else {
            return Ok(None);
        };
        let events = match format {
            ExportFormat::Json => h.run_events(id)?,
            ExportFormat::Csv => Vec::new(),
        };
        Ok(Some(RunExport { run, events }))
    })
    .await?;
    let export = found.ok_or_else(|| ApiError::NotFound(format!("no run {id}")))?;
    export_file(id, &export, format)
}

/// An export as a file to download, `run-{id}.json` or `.csv`.
pub(crate) fn export_file(
    id: i64,
    export: &RunExport,
    format: ExportFormat,
) -> Result<Response, ApiError> {
    let (body, kind, extension) = match format {
        ExportFormat::Json => (
            serde_json::to_vec_pretty(export).map_err(|_| ApiError::Internal)?,
            "application/json",
            "json",
        ),
        ExportFormat::Csv => (
            path_csv(&export.run).into_bytes(),
            "text/csv; charset=utf-8",
            "csv",
        ),
    };
    let disposition =
        HeaderValue::from_str(&format!("attachment; filename=\"run-{id}.{extension}\""))
            .map_err(|_| ApiError::Internal)?;
    Ok((
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(kind)),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        body,
    )
        .into_response())
}

/// A run's path as CSV, one pose a line from the start pose on.
fn path_csv(run: &RunDetail) -> String {
    let mut csv = String::from("step,x,y,heading\r\n");
    for (step, pose) in run.path.iter().enumerate() {
        csv.push_str(&format!(
            "{step},{},{},{}\r\n",
            pose.pos.x,
            pose.pos.y,
            pose.heading.letter()
        ));
    }
    csv
}

/// The settings that are not secret: grid, thresholds, window.
#[utoipa::path(get, path = route::CONFIG, responses(
    (status = 200, description = "`{settings, time_scale, events_kept}`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn config(
    State(web): State<Shared>,
    _caller: Caller,
) -> Result<Json<ConfigView>, ApiError> {
    Ok(Json(ConfigView {
        settings: web.own()?.app.state().state.settings.clone(),
        time_scale: web.config.time_scale,
        events_kept: web.config.cleaning.events_kept,
    }))
}

/// The OpenAPI document as served, encoded once when the router is made.
#[derive(Clone, Debug)]
pub(crate) struct Document(axum::body::Bytes);

impl Document {
    pub(crate) fn new(doc: &utoipa::openapi::OpenApi) -> Document {
        match serde_json::to_vec(doc) {
            Ok(json) => Document(json.into()),
            Err(e) => {
                tracing::error!("cannot encode the OpenAPI document: {e}");
                Document(axum::body::Bytes::from_static(b"{}"))
            }
        }
    }
}

/// This document.
#[utoipa::path(get, path = route::OPENAPI, responses(
    (status = 200, description = "OpenAPI 3"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn openapi(
    _caller: Caller,
    axum::Extension(doc): axum::Extension<Document>,
) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], doc.0).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every route the API may have. START and STOP are the only commands (R-NoManual): adding
    /// a route means changing this list, in review, against the requirements.
    const ALLOWED: &[(&str, &str)] = &[
        ("GET", route::HEALTH),
        ("GET", route::METRICS),
        ("POST", route::LOGIN),
        ("POST", route::LOGOUT),
        ("GET", route::STATUS),
        ("POST", route::CLEAN_START),
        ("POST", route::CLEAN_STOP),
        ("GET", route::MAP),
        ("GET", route::SAVED_MAP),
        ("GET", route::EVENTS),
        ("GET", route::RUNS),
        ("GET", route::RUN),
        ("GET", route::RUN_EXPORT),
        ("GET", route::CONFIG),
        ("GET", route::OPENAPI),
        ("GET", route::WS),
    ];

    /// Every (method, path) of the route list, as the router and the document both have it.
    fn table() -> Vec<(String, String)> {
        let (_, doc) = api();
        let mut routes = Vec::new();
        for (path, item) in &doc.paths.paths {
            let value = serde_json::to_value(item).expect("a path item");
            for method in [
                "get", "put", "post", "delete", "options", "head", "patch", "trace",
            ] {
                if value.get(method).is_some() {
                    routes.push((method.to_uppercase(), path.clone()));
                }
            }
        }
        routes.sort();
        routes
    }

    #[test]
    fn r_no_manual_the_router_has_only_the_listed_routes() {
        let mut allowed: Vec<(String, String)> = ALLOWED
            .iter()
            .map(|(m, p)| (m.to_string(), p.to_string()))
            .collect();
        allowed.sort();
        assert_eq!(table(), allowed);
        // The only commands are START and STOP.
        let commands: Vec<_> = table()
            .into_iter()
            .filter(|(m, p)| m == "POST" && p != route::LOGIN && p != route::LOGOUT)
            .map(|(_, p)| p)
            .collect();
        assert_eq!(commands, [route::CLEAN_START, route::CLEAN_STOP]);
    }

    #[test]
    fn the_openapi_document_is_openapi_3_with_the_bearer_scheme() {
        let json = serde_json::to_value(api().1).expect("JSON");
        assert!(json["openapi"]
            .as_str()
            .is_some_and(|v| v.starts_with("3.")));
        assert_eq!(
            json["components"]["securitySchemes"]["bearer"]["scheme"],
            "bearer"
        );
    }
}

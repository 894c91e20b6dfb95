//! A fleet's REST API: the same login, tokens and throttles as a gateway's (the same
//! handlers), and instead of one robot's routes, the site's robots and START and STOP for each,
//! and the site's history (`/api/runs`, `/api/events` as a gateway's, each record with its
//! robot, filtered by robot and outcome). A user's role holds for every robot unless their
//! `robots` list narrows what they operate; everyone logged in may read the history.

use super::errors::{ApiError, ApiPath, ApiQuery};
use super::routes::{Caller, ExportFormat, ExportQuery, PageQuery};
use super::Web;
use crate::fleet::postgres::{DatabaseError, Filter, SiteReader};
use crate::fleet::CommandError;
use crate::site::Order;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use axum::{Json, Router};
use serde::Deserialize;
use shared::api::{
    route, ErrorCode, EventsPage, FleetOverview, FleetRobotDetail, RunDetail, RunExport, RunsPage,
};
use std::sync::Arc;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

type Shared = Arc<Web>;

/// The fleet's router and its OpenAPI document, from the one list of its routes.
pub(crate) fn api() -> (Router<Shared>, utoipa::openapi::OpenApi) {
    let (router, doc) = OpenApiRouter::with_openapi(super::openapi::base())
        .routes(routes!(super::routes::health))
        .routes(routes!(super::routes::metrics))
        .routes(routes!(super::routes::login))
        .routes(routes!(super::routes::logout))
        .routes(routes!(robots))
        .routes(routes!(robot))
        .routes(routes!(robot_start))
        .routes(routes!(robot_stop))
        .routes(routes!(runs))
        .routes(routes!(run))
        .routes(routes!(run_export))
        .routes(routes!(events))
        .routes(routes!(super::ws::upgrade))
        .routes(routes!(super::ws::robot_upgrade))
        .routes(routes!(super::routes::openapi))
        .split_for_parts();
    let router = router.route(
        "/api/{*rest}",
        axum::routing::any(super::routes::no_such_route),
    );
    (router, doc)
}

/// The robots the caller may START and STOP, of those named.
fn operated<'a>(web: &Web, user: &str, robots: impl Iterator<Item = &'a str>) -> Vec<String> {
    let users = web.users.current();
    let Some(user) = users.find(user) else {
        return Vec::new();
    };
    robots
        .filter(|r| user.operates(r))
        .map(str::to_owned)
        .collect()
}

/// Every robot of the site, a card each.
#[utoipa::path(get, path = route::FLEET_ROBOTS, responses(
    (status = 200, description = "`{site, robots, operates}`"),
    (status = 401, description = "missing, expired or bad token"),
))]
pub(crate) async fn robots(
    State(web): State<Shared>,
    Caller(claims): Caller,
) -> Result<Json<FleetOverview>, ApiError> {
    let fleet = web.fleet()?;
    let robots = fleet.cards();
    let operates = operated(&web, &claims.sub, robots.iter().map(|r| r.robot.as_str()));
    Ok(Json(FleetOverview {
        site: fleet.site().to_owned(),
        robots,
        operates,
    }))
}

/// One robot's card and whole state.
#[utoipa::path(get, path = route::FLEET_ROBOT,
    params(("robot" = String, Path, description = "the robot's name on the site")),
    responses(
        (status = 200, description = "`{card, state}`"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 404, description = "no such robot on the site"),
    ))]
pub(crate) async fn robot(
    State(web): State<Shared>,
    _caller: Caller,
    ApiPath(robot): ApiPath<String>,
) -> Result<Json<FleetRobotDetail>, ApiError> {
    let (card, state) = web
        .fleet()?
        .robot(&robot)
        .ok_or_else(|| ApiError::NotFound(format!("no robot {robot:?} on this site")))?;
    Ok(Json(FleetRobotDetail { card, state }))
}

/// START for one robot (R-Start): sent signed to its gateway, which applies its own rules.
#[utoipa::path(post, path = route::FLEET_START,
    params(("robot" = String, Path, description = "the robot's name on the site")),
    responses(
        (status = 202, description = "the robot's gateway started cleaning"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 403, description = "not an operator of this robot"),
        (status = 404, description = "no such robot on the site"),
        (status = 409, description = "a run is already going"),
        (status = 422, description = "refused by a condition; `refusals` lists every reason"),
        (status = 503, description = "the robot is offline or did not answer"),
    ))]
pub(crate) async fn robot_start(
    State(web): State<Shared>,
    Caller(claims): Caller,
    ApiPath(robot): ApiPath<String>,
) -> Result<StatusCode, ApiError> {
    command(&web, &claims.sub, &robot, Order::Start).await
}

/// STOP for one robot (R-Stop).
#[utoipa::path(post, path = route::FLEET_STOP,
    params(("robot" = String, Path, description = "the robot's name on the site")),
    responses(
        (status = 202, description = "the robot is stopping"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 403, description = "not an operator of this robot"),
        (status = 404, description = "no such robot on the site"),
        (status = 409, description = "no run is going"),
        (status = 503, description = "the robot is offline or did not answer"),
    ))]
pub(crate) async fn robot_stop(
    State(web): State<Shared>,
    Caller(claims): Caller,
    ApiPath(robot): ApiPath<String>,
) -> Result<StatusCode, ApiError> {
    command(&web, &claims.sub, &robot, Order::Stop).await
}

/// Checks that `user` operates `robot`, sends the order and says what the robot answered.
async fn command(web: &Web, user: &str, robot: &str, order: Order) -> Result<StatusCode, ApiError> {
    let fleet = web.fleet()?;
    if operated(web, user, std::iter::once(robot)).is_empty() {
        return Err(ApiError::Forbidden);
    }
    let answer = fleet
        .command(robot, order, user)
        .await
        .map_err(|e| match e {
            CommandError::UnknownRobot(_) => ApiError::NotFound(e.to_string()),
            CommandError::Offline(_) | CommandError::NoAnswer(_) | CommandError::Unavailable => {
                ApiError::RobotUnavailable(e.to_string())
            }
        })?;
    if answer.accepted {
        return Ok(StatusCode::ACCEPTED);
    }
    let why = answer.reason.unwrap_or_default();
    Err(match answer.error {
        Some(ErrorCode::AlreadyRunning) => ApiError::AlreadyRunning,
        Some(ErrorCode::NotRunning) => ApiError::NotRunning,
        Some(ErrorCode::Refused) => ApiError::Refused(answer.refusals),
        _ => ApiError::RobotUnavailable(format!("robot {robot} refused: {why}")),
    })
}

/// A page of the site's history: `?before=ID&limit=N&robot=NAME&outcome=KIND`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(crate) struct SitePageQuery {
    /// Only what is older than this id: the `next_before` of the page before.
    before: Option<i64>,
    /// How many, 1 to 200; 50 when not given.
    limit: Option<u32>,
    /// Only this robot's.
    robot: Option<String>,
    /// Runs only: only those that ended so (`completed`, `stopped`, `interrupted`, …).
    outcome: Option<String>,
}

impl SitePageQuery {
    fn filter(self) -> Result<Filter, ApiError> {
        let (before, limit) = PageQuery {
            before: self.before,
            limit: self.limit,
        }
        .checked()?;
        if let Some(robot) = self
            .robot
            .as_ref()
            .filter(|r| !crate::site::config::is_topic_name(r))
        {
            return Err(ApiError::BadRequest(format!(
                "robot {:?} is not a robot's name",
                robot.chars().take(64).collect::<String>()
            )));
        }
        let outcome_name = |o: &String| {
            (1..=64).contains(&o.len()) && o.bytes().all(|b| b.is_ascii_lowercase() || b == b'_')
        };
        if self.outcome.as_ref().is_some_and(|o| !outcome_name(o)) {
            return Err(ApiError::BadRequest(
                "outcome must be an end's kind (completed, stopped, too_hot, …)".into(),
            ));
        }
        Ok(Filter {
            before,
            limit,
            robot: self.robot,
            outcome: self.outcome,
        })
    }
}

/// The site's history, or 404 when the fleet keeps none.
fn history(web: &Web) -> Result<Arc<SiteReader>, ApiError> {
    web.fleet()?.history().cloned().ok_or_else(|| {
        ApiError::NotFound("this fleet keeps no history ([fleet] database is not set)".into())
    })
}

/// A database error as the API says it: 503 while the database is away.
fn unavailable(e: DatabaseError) -> ApiError {
    tracing::warn!("the site's history: cannot read: {e}");
    match e {
        DatabaseError::BadRow(_) => ApiError::Internal,
        _ => ApiError::RobotUnavailable("the site's history database is unavailable".into()),
    }
}

/// The site's runs, newest first (by their start), each with its robot.
#[utoipa::path(get, path = route::RUNS, params(SitePageQuery), responses(
    (status = 200, description = "`{runs, next_before}`: each `{id, robot, started_by, started_at, ended_at, outcome, reason, actions, bumps, tiles_cleaned, tiles_reachable, duration_ms}`"),
    (status = 400, description = "a bad `before`, `limit`, `robot` or `outcome`"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 404, description = "the fleet keeps no history"),
    (status = 503, description = "the site's history database is away"),
))]
pub(crate) async fn runs(
    State(web): State<Shared>,
    _caller: Caller,
    ApiQuery(query): ApiQuery<SitePageQuery>,
) -> Result<Json<RunsPage>, ApiError> {
    let filter = query.filter()?;
    let page = history(&web)?.runs(&filter).await.map_err(unavailable)?;
    Ok(Json(page))
}

/// One run of the site with its learned map and the robot's path.
#[utoipa::path(get, path = route::RUN,
    params(("id" = i64, Path, description = "the run's id on the fleet")),
    responses(
        (status = 200, description = "the run's summary with `map` and `path` (tile poses)"),
        (status = 400, description = "the id is not a number"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 404, description = "no such run, or the fleet keeps no history"),
        (status = 503, description = "the site's history database is away"),
    ))]
pub(crate) async fn run(
    State(web): State<Shared>,
    _caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<RunDetail>, ApiError> {
    history(&web)?
        .run(id)
        .await
        .map_err(unavailable)?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no run {id}")))
}

/// One run of the site as a file to download.
#[utoipa::path(get, path = route::RUN_EXPORT,
    params(("id" = i64, Path, description = "the run's id on the fleet"), ExportQuery),
    responses(
        (status = 200, description = "JSON `{run, events}`, or CSV `step,x,y,heading`"),
        (status = 400, description = "a bad id or format"),
        (status = 401, description = "missing, expired or bad token"),
        (status = 404, description = "no such run, or the fleet keeps no history"),
        (status = 503, description = "the site's history database is away"),
    ))]
pub(crate) async fn run_export(
    State(web): State<Shared>,
    _caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(query): ApiQuery<ExportQuery>,
) -> Result<Response, ApiError> {
    let format = query.format.unwrap_or(ExportFormat::Json);
    let history = history(&web)?;
    let run = history
        .run(id)
        .await
        .map_err(unavailable)?
        .ok_or_else(|| ApiError::NotFound(format!("no run {id}")))?;
    let events = match format {
        ExportFormat::Json => history.run_events(id).await.map_err(unavailable)?,
        ExportFormat::Csv => Vec::new(),
    };
    super::routes::export_file(id, &RunExport { run, events }, format)
}

/// The site's events, newest first, each with its robot.
#[utoipa::path(get, path = route::EVENTS, params(SitePageQuery), responses(
    (status = 200, description = "`{events, next_before}`: each `{id, robot, at, run, at_ms, wall_ms, level, text}`, newest first"),
    (status = 400, description = "a bad `before`, `limit` or `robot`"),
    (status = 401, description = "missing, expired or bad token"),
    (status = 404, description = "the fleet keeps no history"),
    (status = 503, description = "the site's history database is away"),
))]
pub(crate) async fn events(
    State(web): State<Shared>,
    _caller: Caller,
    ApiQuery(query): ApiQuery<SitePageQuery>,
) -> Result<Json<EventsPage>, ApiError> {
    let filter = query.filter()?;
    let page = history(&web)?.events(&filter).await.map_err(unavailable)?;
    Ok(Json(page))
}

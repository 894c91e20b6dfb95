//! A fleet's REST API: the same login, tokens and throttles as a gateway's (the same
//! handlers), and instead of one robot's routes, the site's robots and START and STOP for each.
//! A user's role holds for every robot unless their `robots` list narrows what they operate.

use super::errors::{ApiError, ApiPath};
use super::routes::Caller;
use super::Web;
use crate::fleet::CommandError;
use crate::site::Order;
use axum::extract::State;
use axum::http::StatusCode;
use axum::{Json, Router};
use shared::api::{route, ErrorCode, FleetOverview, FleetRobotDetail};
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

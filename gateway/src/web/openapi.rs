//! The OpenAPI 3 document, generated from the handlers' `#[utoipa::path]` attributes.
//!
//! A test holds its paths against the router's table, so the two cannot drift apart.

use super::routes;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::OpenApi;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "ddr gateway",
        description = "START, STOP and the state of an autonomous cleaning robot. Every route but login and health needs `Authorization: Bearer <token>`; errors are `{\"error\", \"message\"}`. The live state is on the WebSocket at /ws."
    ),
    paths(
        routes::health,
        routes::login,
        routes::logout,
        routes::status,
        routes::clean_start,
        routes::clean_stop,
        routes::map,
        routes::saved_map,
        routes::events,
        routes::config,
        routes::openapi,
        super::ws::upgrade,
    )
)]
struct ApiDoc;

/// The document, with the bearer scheme.
pub fn document() -> utoipa::openapi::OpenApi {
    let mut doc = ApiDoc::openapi();
    let components = doc.components.get_or_insert_with(Default::default);
    components.add_security_scheme(
        "bearer",
        SecurityScheme::Http(
            HttpBuilder::new()
                .scheme(HttpAuthScheme::Bearer)
                .bearer_format("JWT")
                .build(),
        ),
    );
    doc
}

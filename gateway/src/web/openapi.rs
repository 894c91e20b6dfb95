//! The OpenAPI 3 document's frame: its title, description and bearer scheme. Its paths come
//! from the route list in `routes::api`, which also makes the router, so the two cannot drift
//! apart; the document is made once, with the router.

use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::OpenApi;

#[derive(OpenApi)]
#[openapi(info(
    title = "ddr gateway",
    description = "START, STOP and the state of an autonomous cleaning robot. Every route but login and health needs `Authorization: Bearer <token>`; errors are `{\"error\", \"message\"}`. The live state is on the WebSocket at /ws."
))]
struct ApiDoc;

/// The document without paths, with the bearer scheme; the route list adds the paths.
pub(crate) fn base() -> utoipa::openapi::OpenApi {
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

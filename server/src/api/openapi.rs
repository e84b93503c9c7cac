//! The OpenAPI document, generated from the code: each handler carries its path, parameters,
//! bodies and answers (`#[utoipa::path]`), the JSON types derive their schemas, and the
//! router is built through `utoipa-axum`, so an endpoint cannot be routed without being in
//! the document. Served at `/api/v1/openapi.json`.

use super::*;
use utoipa::Modify;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{OpenApi as Document, RefOr, Response as OpenApiResponse, ResponseBuilder};

/// A problem document (RFC 9457): every error answer's body (`application/problem+json`).
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct ProblemJson {
    /// Always `about:blank`.
    #[serde(rename = "type")]
    pub kind: String,
    /// The status's reason phrase.
    pub title: String,
    /// The HTTP status.
    pub status: u16,
    /// What was wrong, for a person.
    pub detail: String,
}

/// `POST /login`'s body.
#[derive(Debug, serde::Deserialize, utoipa::ToSchema)]
pub struct LoginRequest {
    /// The full or the read-only token.
    pub token: String,
}

#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "ispace",
        description = "Robots localised by a fixed camera array. Units: SI (m, rad, s); timestamps in ns; \
                       errors are application/problem+json."
    ),
    components(schemas(ProblemJson)),
    modifiers(&Credentials)
)]
struct ApiDoc;

/// With a token configured, every operation but `/health` and `/login` needs a credential:
/// the bearer scheme, and the 401 / 403 / 429 answers the access check gives.
struct Credentials;

impl Modify for Credentials {
    fn modify(&self, document: &mut Document) {
        let components = document.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("The full token, or the read-only one for GET (or the page's session cookie)"))
                    .build(),
            ),
        );
        let refused = |description: &str| -> RefOr<OpenApiResponse> {
            RefOr::T(
                ResponseBuilder::new()
                    .description(description)
                    .content(
                        "application/problem+json",
                        utoipa::openapi::ContentBuilder::new()
                            .schema(Some(utoipa::openapi::Ref::from_schema_name("ProblemJson")))
                            .build(),
                    )
                    .build(),
            )
        };
        for (path, item) in document.paths.paths.iter_mut() {
            let open = path.ends_with("/health") || path.ends_with("/login");
            for operation in [
                &mut item.get,
                &mut item.put,
                &mut item.post,
                &mut item.delete,
                &mut item.patch,
                &mut item.head,
                &mut item.options,
                &mut item.trace,
            ]
            .into_iter()
            .flatten()
            {
                let responses = &mut operation.responses.responses;
                // OpenAPI requires a description on every answer: the reason phrase where
                // the handler gives none.
                for (code, response) in responses.iter_mut() {
                    if let RefOr::T(response) = response
                        && response.description.is_empty()
                    {
                        let reason = code.parse().ok().and_then(|c| StatusCode::from_u16(c).ok());
                        response.description = reason.and_then(|c| c.canonical_reason()).unwrap_or("").to_owned();
                    }
                }
                if open {
                    continue;
                }
                operation.security = Some(vec![SecurityRequirement::new("bearer", Vec::<String>::new())]);
                let responses = &mut operation.responses.responses;
                responses.entry("401".into()).or_insert_with(|| refused("No credential, or a wrong one"));
                responses.entry("403".into()).or_insert_with(|| refused("The read-only token, for anything but GET"));
                responses
                    .entry("429".into())
                    .or_insert_with(|| refused("Too many refused credentials from this address"));
            }
        }
    }
}

/// The API's routes with their document (paths under `/api/v1`, `/metrics` at the root).
pub(super) fn routes(limit: usize) -> (Router<Arc<AppState>>, Document) {
    use utoipa_axum::router::OpenApiRouter;
    use utoipa_axum::routes;
    // Uploads stream their body to disk: no body limit there (the guard and the store cap
    // them); everything else keeps the ordinary cap.
    let uploads =
        OpenApiRouter::new().routes(routes!(list_sequences, post_sequence)).layer(DefaultBodyLimit::disable());
    let api = OpenApiRouter::new()
        .routes(routes!(health))
        .routes(routes!(access::login))
        .routes(routes!(get_cameras, put_cameras))
        .routes(routes!(calibrate_camera))
        .routes(routes!(latest_jpeg))
        .routes(routes!(post_camera_frame))
        .merge(uploads)
        .routes(routes!(get_sequence, delete_sequence))
        .routes(routes!(get_trajectory))
        .routes(routes!(get_occupancy))
        .routes(routes!(list_robots))
        .routes(routes!(get_robot))
        .routes(routes!(get_robot_trajectory))
        .routes(routes!(post_frameset))
        .routes(routes!(post_background))
        .routes(routes!(manipulators::list_manipulators))
        .routes(routes!(manipulators::get_manipulator, manipulators::put_manipulator, manipulators::delete_manipulator))
        .routes(routes!(manipulators::post_observation))
        .routes(routes!(manipulators::get_joints))
        .routes(routes!(onboard::list_onboard))
        .routes(routes!(onboard::put_onboard, onboard::delete_onboard))
        .routes(routes!(onboard::post_step))
        .routes(routes!(onboard::get_poses))
        .routes(routes!(get_live))
        .routes(routes!(events))
        .layer(DefaultBodyLimit::max(limit));
    let (router, mut document) = OpenApiRouter::with_openapi(<ApiDoc as utoipa::OpenApi>::openapi())
        .routes(routes!(metrics::get_metrics))
        .nest("/api/v1", api)
        .split_for_parts();
    document.info.version = env!("CARGO_PKG_VERSION").to_owned();
    document.paths.add_path_operation(
        "/api/v1/openapi.json",
        vec![utoipa::openapi::HttpMethod::Get],
        utoipa::openapi::path::OperationBuilder::new()
            .summary(Some("This document"))
            .tag("service")
            .response("200", ResponseBuilder::new().description("The OpenAPI document").build()),
    );
    Credentials.modify(&mut document);
    (router, document)
}

/// The OpenAPI document as JSON.
pub fn openapi() -> serde_json::Value {
    serde_json::to_value(routes(64 << 20).1).unwrap_or_default()
}

/// Every documented operation as (method in upper case, path), for clients and tests.
pub fn operations() -> Vec<(String, String)> {
    let document = routes(64 << 20).1;
    let mut out = Vec::new();
    for (path, item) in &document.paths.paths {
        for (method, operation) in [
            ("GET", &item.get),
            ("PUT", &item.put),
            ("POST", &item.post),
            ("DELETE", &item.delete),
            ("PATCH", &item.patch),
        ] {
            if operation.is_some() {
                out.push((method.to_owned(), path.clone()));
            }
        }
    }
    out
}

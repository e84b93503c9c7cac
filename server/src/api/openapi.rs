//! The OpenAPI document: the endpoint table the router is checked against.

use super::*;

/// One documented endpoint.
pub struct Endpoint {
    /// HTTP method (lower case).
    pub method: &'static str,
    /// Path under `/api/v1`.
    pub path: &'static str,
    /// What it does.
    pub summary: &'static str,
    /// Request body type, if any.
    pub body: Option<&'static str>,
    /// Status codes it answers with.
    pub responses: &'static [u16],
}

/// Every endpoint of the API (the OpenAPI document is generated from this table; a test
/// checks each is routed).
pub const ENDPOINTS: &[Endpoint] = &[
    Endpoint { method: "get", path: "/health", summary: "Liveness and pending jobs", body: None, responses: &[200] },
    Endpoint {
        method: "post",
        path: "/login",
        summary: "A session cookie (HttpOnly) of a token's role, for the page and its event stream",
        body: Some("application/json"),
        responses: &[200, 400, 401, 429],
    },
    Endpoint {
        method: "post",
        path: "/cameras/{id}/calibrate",
        summary: "A camera's pose from landmarks with known world positions",
        body: Some("application/json"),
        responses: &[200, 400, 404, 422],
    },
    Endpoint {
        method: "get",
        path: "/cameras/{id}/latest.jpg",
        summary: "A camera's latest live frame with the robots' regions drawn",
        body: None,
        responses: &[200, 404],
    },
    Endpoint { method: "get", path: "/cameras", summary: "The camera array", body: None, responses: &[200, 404] },
    Endpoint {
        method: "put",
        path: "/cameras",
        summary: "Set the camera array ({\"cameras\": [{\"id\", sensor.yaml keys}]}), validated",
        body: Some("application/json"),
        responses: &[200, 400, 401, 422],
    },
    Endpoint {
        method: "get",
        path: "/sequences",
        summary: "All posted sequences (jobs)",
        body: None,
        responses: &[200],
    },
    Endpoint {
        method: "post",
        path: "/sequences",
        summary: "Post an ASL sequence as a tar (optionally gzip), streamed; 202 with the job id; \
                  ?input=masks when the frames are binary silhouettes from another segmenter; \
                  ?empty_until_ns=NS when the recording shows the empty room up to NS; \
                  ?background=FOLDER when the archive's top-level FOLDER holds an empty-room clip",
        body: Some("application/x-tar"),
        responses: &[202, 400, 401, 413, 422],
    },
    Endpoint {
        method: "get",
        path: "/sequences/{id}",
        summary: "A job: state, frames done / total, error, summary",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "delete",
        path: "/sequences/{id}",
        summary: "Delete a job and its files",
        body: None,
        responses: &[204, 401, 404, 409],
    },
    Endpoint {
        method: "get",
        path: "/sequences/{id}/trajectory",
        summary: "The trajectory of a done job (tracks smoothed over the whole recording): JSON, `?format=csv`, or `?format=tum&robot=ID` (TUM, one robot)",
        body: None,
        responses: &[200, 400, 404, 409],
    },
    Endpoint {
        method: "post",
        path: "/framesets",
        summary: "A live frame-set: multipart, one image part per camera id and a timestamp_ns field",
        body: Some("multipart/form-data"),
        responses: &[202, 400, 401, 409, 422],
    },
    Endpoint {
        method: "post",
        path: "/cameras/{id}/frames",
        summary: "One camera's live frame: the image as the body with ?timestamp_ns= (or the X-Timestamp-Ns \
                  header), or multipart with an image part and a timestamp_ns field; grouped into frame-sets \
                  within half a frame period, a camera late past the deadline missing from its frame-set \
                  (answer: late, and the frame-sets released)",
        body: Some("image/jpeg"),
        responses: &[202, 400, 401, 404, 409, 422],
    },
    Endpoint {
        method: "post",
        path: "/background",
        summary: "The room is empty now: relearn the live background from the next frame-sets \
                  (optional JSON {\"frame_sets\": N}, default 15), then track anew",
        body: Some("application/json"),
        responses: &[202, 400, 401, 409],
    },
    Endpoint {
        method: "get",
        path: "/live",
        summary: "Live tracking state (training or tracking)",
        body: None,
        responses: &[200],
    },
    Endpoint {
        method: "get",
        path: "/occupancy",
        summary: "The occupancy grid's floor projection of the latest live frame-set (cells occupied at any height)",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "get",
        path: "/robots",
        summary: "Latest state of every robot: mobile robots, then manipulators with their joints",
        body: None,
        responses: &[200],
    },
    Endpoint {
        method: "get",
        path: "/manipulators",
        summary: "Registered manipulators with their latest joints",
        body: None,
        responses: &[200],
    },
    Endpoint {
        method: "put",
        path: "/manipulators/{id}",
        summary: "Register a manipulator: the manipulator file without frames (robot, T_world_base, camera(s), thresholds, pixel_sigma)",
        body: Some("application/json"),
        responses: &[200, 400, 401, 422],
    },
    Endpoint {
        method: "get",
        path: "/manipulators/{id}",
        summary: "A manipulator: its setup, count and latest joints",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "post",
        path: "/manipulators/{id}/observations",
        summary: "Marker pixels ({\"timestamp_ns\", \"markers\"}) or an image (image/png, image/jpeg; query timestamp_ns, camera): the joints",
        body: Some("application/json"),
        responses: &[200, 400, 401, 404, 415, 422],
    },
    Endpoint {
        method: "get",
        path: "/manipulators/{id}/joints",
        summary: "A manipulator's joint history (query: since, ns)",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "get",
        path: "/robots/{id}",
        summary: "Latest state of one robot",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "get",
        path: "/robots/{id}/trajectory",
        summary: "A robot's states (query: since, ns)",
        body: None,
        responses: &[200, 404],
    },
    Endpoint {
        method: "get",
        path: "/events",
        summary: "Server-sent events: job progress, robot updates, manipulator joints, live frames",
        body: None,
        responses: &[200],
    },
    Endpoint { method: "get", path: "/openapi.json", summary: "This document", body: None, responses: &[200] },
];

/// The OpenAPI 3.1 document of [`ENDPOINTS`].
pub fn openapi() -> serde_json::Value {
    let mut paths = serde_json::Map::new();
    for e in ENDPOINTS {
        let mut responses = serde_json::Map::new();
        for code in e.responses {
            let description = StatusCode::from_u16(*code).ok().and_then(|c| c.canonical_reason()).unwrap_or("");
            let content = if *code >= 400 { "application/problem+json" } else { "application/json" };
            responses
                .insert(code.to_string(), serde_json::json!({"description": description, "content": {content: {}}}));
        }
        let mut operation = serde_json::json!({"summary": e.summary, "responses": responses});
        if let Some(body) = e.body {
            operation["requestBody"] = serde_json::json!({"required": true, "content": {body: {}}});
        }
        if e.path.contains("{id}") {
            operation["parameters"] =
                serde_json::json!([{"name": "id", "in": "path", "required": true, "schema": {"type": "string"}}]);
        }
        if !matches!(e.path, "/health" | "/login") {
            operation["security"] = serde_json::json!([{"bearer": []}]);
        }
        let entry = paths.entry(e.path.to_owned()).or_insert_with(|| serde_json::json!({}));
        entry[e.method] = operation;
    }
    serde_json::json!({
        "openapi": "3.1.0",
        "info": {"title": "ispace", "version": env!("CARGO_PKG_VERSION"),
                 "description": "Robots localised by a fixed camera array. Units: SI (m, rad, s); timestamps in ns."},
        "servers": [{"url": "/api/v1"}],
        "paths": paths,
        "components": {"securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}}},
    })
}

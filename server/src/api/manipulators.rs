//! The manipulator endpoints: register an arm (its setup: description, base, cameras,
//! thresholds), post observations (marker pixels, or an image for sticker detection), read
//! the joint history. Each arm keeps its own [`ManipulatorSession`], so every observation
//! starts from the previous estimate.

use super::{AppState, Problem, ProblemJson, ServerEvent, Since, lenient_body, with_warnings};
use crate::manipulator::{ManipulatorSession, variable_names};
use crate::store::Store;
use axum::Json;
use axum::extract::{Path as UrlPath, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use pose::manipulator::format::{JointsFrameJson, MarkersJson, SetupJson};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// Most joint estimates kept per arm.
const HISTORY: usize = 100_000;

/// [`super::HISTORY_NS`] in the joints' timestamp type.
const HISTORY_NS_I64: i64 = super::HISTORY_NS as i64;

/// One registered arm.
pub(super) struct Manipulator {
    setup: SetupJson,
    session: ManipulatorSession,
    history: std::collections::VecDeque<JointsFrameJson>,
}

/// The registered arms.
pub(super) type Manipulators = BTreeMap<String, Arc<Mutex<Manipulator>>>;

fn build(setup: SetupJson) -> Result<Manipulator, String> {
    let checked = setup.setup().map_err(|e| e.to_string())?;
    Ok(Manipulator { setup, session: ManipulatorSession::new(checked), history: std::collections::VecDeque::new() })
}

/// The arms stored in the database (an entry that no longer parses is skipped with a
/// warning rather than stopping the server).
pub(super) fn load(stored: Vec<(String, String)>) -> Manipulators {
    let mut out = Manipulators::new();
    for (id, json) in stored {
        match serde_json::from_str::<SetupJson>(&json).map_err(|e| e.to_string()).and_then(build) {
            Ok(arm) => {
                out.insert(id, Arc::new(Mutex::new(arm)));
            }
            Err(e) => tracing::warn!(manipulator = %id, "stored manipulator skipped: {e}"),
        }
    }
    out
}

fn arm(state: &AppState, id: &str) -> Result<Arc<Mutex<Manipulator>>, Problem> {
    let arms = state.manipulators.read().map_err(|_| Problem::internal("manipulator table poisoned"))?;
    arms.get(id)
        .cloned()
        .ok_or_else(|| Problem::not_found(format!("no manipulator {id:?}: PUT /api/v1/manipulators/{id} first")))
}

/// What `GET /manipulators` lists per arm.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ManipulatorSummary {
    /// Id.
    pub id: String,
    /// Joint count.
    pub joints: usize,
    /// Marker names.
    pub markers: Vec<String>,
    /// Camera count.
    pub cameras: usize,
    /// Variable names of `theta` then `gap`.
    pub variables: Vec<String>,
    /// Estimates so far.
    pub observations: usize,
    /// The latest estimate.
    pub latest: Option<JointsFrameJson>,
}

fn summary(id: &str, arm: &Manipulator) -> ManipulatorSummary {
    let setup = arm.session.setup();
    ManipulatorSummary {
        id: id.to_owned(),
        joints: setup.arm.joint_count(),
        markers: setup.arm.markers.iter().map(|m| m.name.clone()).collect(),
        cameras: setup.cameras.len(),
        variables: variable_names(setup.arm.joint_count()),
        observations: arm.history.len(),
        latest: arm.history.back().cloned(),
    }
}

#[utoipa::path(put, path = "/manipulators/{id}", tag = "manipulators", summary = "An arm: D-H rows, markers, base, cameras",
    params(("id" = String, Path, description = "The arm's id")), request_body = SetupJson,
    responses((status = 200, body = ManipulatorSummary), (status = 400, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn put_manipulator(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, Problem> {
    super::valid_id("manipulator", &id)?;
    let (setup, warnings): (SetupJson, _) = lenient_body(&body, "not a manipulator setup")?;
    let arm = build(setup).map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e))?;
    let json = serde_json::to_string(&arm.setup).map_err(Problem::internal)?;
    let mut arms = state.manipulators.write().map_err(|_| Problem::internal("manipulator table poisoned"))?;
    super::room_for(&arms, &id, "manipulator")?;
    state.lock_store()?.put_manipulator(&id, &json)?;
    let answer = summary(&id, &arm);
    arms.insert(id, Arc::new(Mutex::new(arm)));
    Ok(Json(with_warnings(serde_json::to_value(answer).map_err(Problem::internal)?, warnings)))
}

#[utoipa::path(delete, path = "/manipulators/{id}", tag = "manipulators", summary = "Forget an arm: its setup and joints",
    params(("id" = String, Path, description = "The arm's id")),
    responses((status = 204), (status = 404, body = ProblemJson)))]
pub(super) async fn delete_manipulator(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<StatusCode, Problem> {
    let answer = super::forget_entry(&state, &state.manipulators, &id, "manipulator", Store::delete_manipulator)?;
    if let Some(viewer) = &state.viewer_joints {
        viewer.forget(&id);
    }
    Ok(answer)
}

#[utoipa::path(get, path = "/manipulators", tag = "manipulators", summary = "Every arm",
    responses((status = 200, body = Vec<ManipulatorSummary>)))]
pub(super) async fn list_manipulators(
    State(state): State<Arc<AppState>>,
) -> Result<Json<Vec<ManipulatorSummary>>, Problem> {
    let arms = state.manipulators.read().map_err(|_| Problem::internal("manipulator table poisoned"))?;
    let mut out = Vec::with_capacity(arms.len());
    for (id, arm) in arms.iter() {
        let arm = arm.lock().map_err(|_| Problem::internal("manipulator poisoned"))?;
        out.push(summary(id, &arm));
    }
    Ok(Json(out))
}

#[utoipa::path(get, path = "/manipulators/{id}", tag = "manipulators", summary = "An arm and its setup",
    params(("id" = String, Path, description = "The arm's id")),
    responses((status = 200, body = ManipulatorSummary, description = "With its `setup`"), (status = 404, body = ProblemJson)))]
pub(super) async fn get_manipulator(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<serde_json::Value>, Problem> {
    let arm = arm(&state, &id)?;
    let arm = arm.lock().map_err(|_| Problem::internal("manipulator poisoned"))?;
    let mut answer = serde_json::to_value(summary(&id, &arm)).map_err(Problem::internal)?;
    answer["setup"] = serde_json::to_value(&arm.setup).map_err(Problem::internal)?;
    Ok(Json(answer))
}

#[utoipa::path(get, path = "/manipulators/{id}/joints", tag = "manipulators", summary = "An arm's joint estimates",
    params(("id" = String, Path, description = "The arm's id"), Since),
    responses((status = 200, body = Vec<JointsFrameJson>), (status = 404, body = ProblemJson)))]
pub(super) async fn get_joints(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<Since>,
) -> Result<Json<Vec<JointsFrameJson>>, Problem> {
    let arm = arm(&state, &id)?;
    let arm = arm.lock().map_err(|_| Problem::internal("manipulator poisoned"))?;
    let since = query.since.map_or(i64::MIN, |s| i64::try_from(s).unwrap_or(i64::MAX));
    Ok(Json(arm.history.iter().filter(|f| f.timestamp_ns > since).cloned().collect()))
}

/// A marker observation posted as JSON.
#[derive(Debug, Deserialize, Serialize, utoipa::ToSchema)]
pub(super) struct ObservationJson {
    timestamp_ns: i64,
    markers: MarkersJson,
}

/// Query of an image observation.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct ImageQuery {
    timestamp_ns: Option<i64>,
    camera: Option<usize>,
}

enum Observation {
    Markers(ObservationJson),
    Image { timestamp_ns: i64, camera: usize, bytes: axum::body::Bytes },
}

#[utoipa::path(post, path = "/manipulators/{id}/observations", tag = "manipulators",
    summary = "Marker pixels (JSON) or an image (with ?timestamp_ns=) of an arm: its joints",
    params(("id" = String, Path, description = "The arm's id"), ImageQuery),
    request_body(content = ObservationJson, description = "Or an image/png or image/jpeg body"),
    responses((status = 200, body = JointsFrameJson), (status = 400, body = ProblemJson), (status = 404, body = ProblemJson),
        (status = 415, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn post_observation(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<ImageQuery>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Result<Response, Problem> {
    let arm = arm(&state, &id)?;
    let content_type =
        headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_ascii_lowercase();
    let mut warnings = Vec::new();
    let observation = if content_type.starts_with("application/json") {
        let (observation, ignored) = lenient_body(&body, "not an observation ({\"timestamp_ns\", \"markers\"})")?;
        warnings = ignored;
        Observation::Markers(observation)
    } else if content_type.starts_with("image/") {
        let timestamp_ns = query
            .timestamp_ns
            .ok_or_else(|| Problem::new(StatusCode::BAD_REQUEST, "an image observation needs ?timestamp_ns="))?;
        Observation::Image { timestamp_ns, camera: query.camera.unwrap_or(0), bytes: body }
    } else {
        return Err(Problem::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!("content type {content_type:?}: send application/json marker pixels or an image/png or image/jpeg"),
        ));
    };
    // Detection and the fit are CPU work: off the async threads.
    let worker = Arc::clone(&arm);
    let frame = tokio::task::spawn_blocking(move || -> Result<JointsFrameJson, Problem> {
        let mut arm = worker.lock().map_err(|_| Problem::internal("manipulator poisoned"))?;
        let result = match observation {
            Observation::Markers(o) => arm.session.markers(o.timestamp_ns, &o.markers),
            Observation::Image { timestamp_ns, camera, bytes } => {
                let image = image::load_from_memory(&bytes)
                    .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("undecodable image: {e}")))?
                    .to_rgb8();
                arm.session.images(timestamp_ns, &[(camera, image)])
            }
        };
        let frame = result.map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        if frame.theta.is_some() {
            arm.history.push_back(frame.clone());
            while arm.history.len() > HISTORY
                || arm
                    .history
                    .front()
                    .is_some_and(|f| f.timestamp_ns.saturating_add(HISTORY_NS_I64) < frame.timestamp_ns)
            {
                arm.history.pop_front();
            }
        }
        Ok(frame)
    })
    .await
    .map_err(Problem::internal)??;
    if frame.theta.is_none() {
        // Too few markers, or none found: reported, not guessed.
        return Err(Problem::new(StatusCode::UNPROCESSABLE_ENTITY, frame.error.unwrap_or_else(|| "no pose".into())));
    }
    if let Some(joints) = &state.viewer_joints {
        joints.log_joints(&id, u64::try_from(frame.timestamp_ns).unwrap_or(0), &frame);
    }
    let _ = state.events.send(ServerEvent::Manipulator { id, frame: frame.clone() });
    let answer = with_warnings(serde_json::to_value(&frame).map_err(Problem::internal)?, warnings);
    Ok((StatusCode::OK, Json(answer)).into_response())
}

/// The `/robots` entries of the arms that have an estimate.
pub(super) fn robot_entries(state: &AppState) -> Vec<serde_json::Value> {
    let Ok(arms) = state.manipulators.read() else { return Vec::new() };
    arms.iter()
        .filter_map(|(id, arm)| {
            let arm = arm.lock().ok()?;
            let latest = arm.history.back()?;
            let mut entry = serde_json::to_value(latest).ok()?;
            entry["id"] = serde_json::json!(id);
            entry["kind"] = serde_json::json!("manipulator");
            entry["source"] = serde_json::json!("markers");
            entry["variables"] = serde_json::json!(variable_names(arm.session.setup().arm.joint_count()));
            Some(entry)
        })
        .collect()
}

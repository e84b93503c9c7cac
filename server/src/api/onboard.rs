//! `/onboard`: robots that carry their own camera (seed 000). Each one's camera and landmark
//! map (`PUT /onboard/{id}`, kept in the database), its steps (`POST /onboard/{id}/steps`:
//! the landmarks seen and the odometry since the previous step) answered at once by the live
//! causal filter ([`OnboardTracker`], its noise levels learnt as steps arrive), its poses;
//! they are in `/robots` as `kind: onboard` and on the event stream.

use super::{AppState, Problem, ProblemJson, ServerEvent, Since, lenient_body, with_warnings};
use crate::onboard::{CameraJson, StepJson};
use crate::store::Store;
use axum::Json;
use axum::extract::{Path as UrlPath, Query, State};
use axum::http::StatusCode;
use nalgebra::{Point2, Point3};
use pose::onboard::{EkfParams, OnboardTracker, PoseOutput, Step};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};

/// An onboard robot's camera and landmark map (`PUT /onboard/{id}`): the onboard input
/// file's `camera` and `landmarks`.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OnboardSetupJson {
    /// The robot's camera (pinhole, px).
    pub camera: CameraJson,
    /// Landmark positions in the world (m) by name.
    #[schema(value_type = BTreeMap<String, Vec<f64>>)]
    pub landmarks: BTreeMap<String, [f64; 3]>,
}

/// The noise levels the filter uses now.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct NoiseJson {
    /// Landmark pixel noise (px).
    pub pixel_sigma_px: f64,
    /// Odometry translation noise per step and axis (m).
    pub odometry_sigma_m: f64,
    /// Odometry rotation noise per step and axis (rad).
    pub odometry_sigma_rad: f64,
}

/// One pose of an onboard robot's camera.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OnboardPoseJson {
    /// The robot's id.
    pub id: String,
    /// Always `onboard`.
    pub kind: String,
    /// Time of the step (ns).
    pub timestamp_ns: u64,
    /// Camera centre in the world (m).
    pub position: [f64; 3],
    /// From the previous pose (m/s); zero at the first.
    pub velocity: [f64; 3],
    /// Camera-to-world rotation, rows.
    pub rotation: [[f64; 3]; 3],
    /// The optical axis's heading on the floor (rad, about world z, 0 along +x).
    pub yaw: f64,
    /// Its standard deviation (rad).
    pub yaw_sigma: f64,
    /// Covariance of `position` (m², row-major 3x3).
    pub position_covariance: [f64; 9],
    /// Landmarks used at this step.
    pub landmarks_used: usize,
    /// The noise levels of this step's update.
    pub noise: NoiseJson,
}

/// One registered onboard robot.
pub(super) struct OnboardRobot {
    landmarks: BTreeMap<String, Point3<f64>>,
    tracker: OnboardTracker,
    history: VecDeque<OnboardPoseJson>,
}

/// The registered onboard robots.
pub(super) type OnboardRobots = BTreeMap<String, Arc<Mutex<OnboardRobot>>>;

/// Most poses kept per robot (besides [`super::HISTORY_NS`]).
const HISTORY: usize = 20_000;

fn build(setup: &OnboardSetupJson) -> Result<OnboardRobot, String> {
    let c = setup.camera;
    if ![c.fx, c.fy, c.cx, c.cy].iter().all(|v| v.is_finite()) || c.fx <= 0.0 || c.fy <= 0.0 {
        return Err(format!("camera: fx and fy must be positive and every value finite ({c:?})"));
    }
    if setup.landmarks.is_empty() {
        return Err("no landmarks".into());
    }
    if let Some((name, _)) = setup.landmarks.iter().find(|(_, p)| !p.iter().all(|v| v.is_finite())) {
        return Err(format!("landmark {name:?}: a coordinate is not finite"));
    }
    let camera = ispace_core::Intrinsics { fu: c.fx, fv: c.fy, cu: c.cx, cv: c.cy };
    let tracker = OnboardTracker::new(camera, EkfParams::default()).map_err(|e| e.to_string())?;
    let landmarks = setup.landmarks.iter().map(|(name, p)| (name.clone(), Point3::from(*p))).collect();
    Ok(OnboardRobot { landmarks, tracker, history: VecDeque::new() })
}

/// The robots stored in the database (one that no longer parses is skipped with a warning).
pub(super) fn load(stored: Vec<(String, String)>) -> OnboardRobots {
    let mut out = OnboardRobots::new();
    for (id, json) in stored {
        match serde_json::from_str::<OnboardSetupJson>(&json).map_err(|e| e.to_string()).and_then(|s| build(&s)) {
            Ok(robot) => {
                out.insert(id, Arc::new(Mutex::new(robot)));
            }
            Err(e) => tracing::warn!(onboard = %id, "stored onboard robot skipped: {e}"),
        }
    }
    out
}

/// What `GET /onboard` lists per robot.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OnboardSummary {
    /// Id.
    pub id: String,
    /// Landmarks in its map.
    pub landmarks: usize,
    /// Steps taken in since it was set up.
    pub steps: usize,
    /// The latest pose.
    pub latest: Option<OnboardPoseJson>,
}

fn summary(id: &str, robot: &OnboardRobot) -> OnboardSummary {
    OnboardSummary {
        id: id.to_owned(),
        landmarks: robot.landmarks.len(),
        steps: robot.tracker.steps(),
        latest: robot.history.back().cloned(),
    }
}

fn robot(state: &AppState, id: &str) -> Result<Arc<Mutex<OnboardRobot>>, Problem> {
    let robots = state.onboard.read().map_err(|_| Problem::internal("onboard table poisoned"))?;
    robots
        .get(id)
        .cloned()
        .ok_or_else(|| Problem::not_found(format!("no onboard robot {id:?}: PUT /api/v1/onboard/{id} first")))
}

#[utoipa::path(put, path = "/onboard/{id}", tag = "onboard",
    summary = "A robot carrying its own camera: the camera and the landmark map (it starts over)",
    params(("id" = String, Path, description = "The robot's id")), request_body = OnboardSetupJson,
    responses((status = 200, body = OnboardSummary), (status = 400, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn put_onboard(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, Problem> {
    super::valid_id("onboard robot", &id)?;
    let (setup, warnings): (OnboardSetupJson, _) = lenient_body(&body, "not an onboard setup ({camera, landmarks})")?;
    let robot = build(&setup).map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e))?;
    let mut robots = state.onboard.write().map_err(|_| Problem::internal("onboard table poisoned"))?;
    super::room_for(&robots, &id, "onboard robot")?;
    state.lock_store()?.put_onboard(&id, &serde_json::to_string(&setup).map_err(Problem::internal)?)?;
    let answer = serde_json::to_value(summary(&id, &robot)).map_err(Problem::internal)?;
    robots.insert(id, Arc::new(Mutex::new(robot)));
    Ok(Json(with_warnings(answer, warnings)))
}

#[utoipa::path(delete, path = "/onboard/{id}", tag = "onboard", summary = "Forget an onboard robot: its map and poses",
    params(("id" = String, Path, description = "The robot's id")),
    responses((status = 204), (status = 404, body = ProblemJson)))]
pub(super) async fn delete_onboard(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<StatusCode, Problem> {
    let answer = super::forget_entry(&state, &state.onboard, &id, "onboard robot", Store::delete_onboard)?;
    if let Some(viewer) = &state.viewer_onboard {
        viewer.forget(&id);
    }
    Ok(answer)
}

#[utoipa::path(get, path = "/onboard", tag = "onboard", summary = "Every onboard robot",
    responses((status = 200, body = Vec<OnboardSummary>)))]
pub(super) async fn list_onboard(State(state): State<Arc<AppState>>) -> Result<Json<Vec<OnboardSummary>>, Problem> {
    let robots = state.onboard.read().map_err(|_| Problem::internal("onboard table poisoned"))?;
    let mut out = Vec::with_capacity(robots.len());
    for (id, robot) in robots.iter() {
        let robot = robot.lock().map_err(|_| Problem::internal("onboard robot poisoned"))?;
        out.push(summary(id, &robot));
    }
    Ok(Json(out))
}

#[utoipa::path(post, path = "/onboard/{id}/steps", tag = "onboard",
    summary = "One step of an onboard robot (landmarks seen, odometry since the previous step): its pose",
    params(("id" = String, Path, description = "The robot's id")), request_body = StepJson,
    responses((status = 200, body = OnboardPoseJson), (status = 400, body = ProblemJson), (status = 404, body = ProblemJson),
        (status = 422, body = ProblemJson, description = "An unknown landmark, a value that is not finite, a step not after the last, a first step with fewer than 6 landmarks: nothing is stored")))]
pub(super) async fn post_step(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, Problem> {
    let robot = robot(&state, &id)?;
    let (step, warnings): (StepJson, _) = lenient_body(&body, "not a step ({timestamp_ns, odometry, observations})")?;
    let refuse = |detail: String| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, detail);
    // The filter's work is small (a few 6x6 solves; a noise re-estimate every few steps):
    // done here, under the robot's lock, so that its steps stay in order.
    let worker = Arc::clone(&robot);
    let pose = tokio::task::spawn_blocking(move || -> Result<OnboardPoseJson, Problem> {
        let mut robot = worker.lock().map_err(|_| Problem::internal("onboard robot poisoned"))?;
        let observations = step
            .observations
            .iter()
            .map(|o| {
                let world = robot.landmarks.get(&o.landmark).ok_or_else(|| {
                    refuse(format!("unknown landmark {:?} (the map has {})", o.landmark, robot.landmarks.len()))
                })?;
                Ok((*world, Point2::from(o.pixel)))
            })
            .collect::<Result<Vec<_>, Problem>>()?;
        let odometry = step.odometry.map(|o| {
            nalgebra::IsometryMatrix3::from_parts(
                nalgebra::Translation3::from(nalgebra::Vector3::from(o.translation)),
                nalgebra::Rotation3::new(nalgebra::Vector3::from(o.rotation)),
            )
        });
        let pose = robot
            .tracker
            .push(Step { timestamp_ns: step.timestamp_ns, odometry, observations })
            .map_err(|e| refuse(e.to_string()))?;
        let json = pose_json(&id, &pose, robot.history.back(), robot.tracker.params());
        robot.history.push_back(json.clone());
        while robot.history.len() > HISTORY
            || robot
                .history
                .front()
                .is_some_and(|p| p.timestamp_ns.saturating_add(super::HISTORY_NS) < json.timestamp_ns)
        {
            robot.history.pop_front();
        }
        Ok(json)
    })
    .await
    .map_err(Problem::internal)??;
    if let Some(viewer) = &state.viewer_onboard {
        viewer.log_pose(&pose.id, pose.timestamp_ns, pose.position, &pose.rotation);
    }
    let _ = state.events.send(ServerEvent::Onboard(pose.clone()));
    Ok(Json(with_warnings(serde_json::to_value(pose).map_err(Problem::internal)?, warnings)))
}

#[utoipa::path(get, path = "/onboard/{id}/poses", tag = "onboard", summary = "An onboard robot's poses of the last ten minutes",
    params(("id" = String, Path, description = "The robot's id"), Since),
    responses((status = 200, body = Vec<OnboardPoseJson>), (status = 404, body = ProblemJson)))]
pub(super) async fn get_poses(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<Since>,
) -> Result<Json<Vec<OnboardPoseJson>>, Problem> {
    let robot = robot(&state, &id)?;
    let robot = robot.lock().map_err(|_| Problem::internal("onboard robot poisoned"))?;
    let since = query.since.unwrap_or(0);
    Ok(Json(robot.history.iter().filter(|p| p.timestamp_ns > since).cloned().collect()))
}

/// The `/robots` entries of the onboard robots that have a pose.
pub(super) fn robot_entries(state: &AppState) -> Vec<serde_json::Value> {
    let Ok(robots) = state.onboard.read() else { return Vec::new() };
    robots
        .values()
        .filter_map(|robot| {
            let robot = robot.lock().ok()?;
            let mut entry = serde_json::to_value(robot.history.back()?).ok()?;
            entry["source"] = serde_json::json!("onboard");
            entry["heading_resolved"] = serde_json::json!(true);
            Some(entry)
        })
        .collect()
}

/// A pose as served: the optical axis's heading on the floor and its deviation from the
/// rotation error's covariance (`R φ` is the error in the world frame), the velocity from
/// the previous pose.
fn pose_json(id: &str, pose: &PoseOutput, previous: Option<&OnboardPoseJson>, params: &EkfParams) -> OnboardPoseJson {
    let r = pose.world_from_camera.rotation.matrix();
    let axis = r.column(2);
    let yaw = axis.y.atan2(axis.x);
    // d yaw = e_z . (R phi): its variance e_z^T R Sigma_phi R^T e_z.
    let row = r.row(2).transpose();
    let sigma_phi = pose.covariance.fixed_view::<3, 3>(0, 0);
    let yaw_sigma = (row.transpose() * sigma_phi * row)[(0, 0)].max(0.0).sqrt();
    let c = pose.world_from_camera.translation.vector;
    let position = [c.x, c.y, c.z];
    let velocity = previous
        .filter(|p| p.timestamp_ns < pose.timestamp_ns)
        .map(|p| {
            let dt = (pose.timestamp_ns - p.timestamp_ns) as f64 * 1e-9;
            [0, 1, 2].map(|i| (position[i] - p.position[i]) / dt)
        })
        .unwrap_or([0.0; 3]);
    let block = pose.covariance.fixed_view::<3, 3>(3, 3);
    OnboardPoseJson {
        id: id.to_owned(),
        kind: "onboard".to_owned(),
        timestamp_ns: pose.timestamp_ns,
        position,
        velocity,
        rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
        yaw,
        yaw_sigma,
        position_covariance: [0, 1, 2, 3, 4, 5, 6, 7, 8].map(|k| block[(k / 3, k % 3)]),
        landmarks_used: pose.landmarks_used,
        noise: NoiseJson {
            pixel_sigma_px: params.pixel_sigma_px,
            odometry_sigma_m: params.odometry_sigma_m,
            odometry_sigma_rad: params.odometry_sigma_rad,
        },
    }
}

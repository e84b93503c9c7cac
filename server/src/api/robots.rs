//! `/robots` and `/events`: the robots' latest states, their trajectories, and the live
//! event stream.

use super::*;

/// A robot's latest state as served by `/robots`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct RobotStatus {
    /// Id.
    pub id: u32,
    /// What it is (`mobile`: localised by the fixed cameras).
    pub kind: String,
    /// Time of the state (ns).
    pub timestamp_ns: u64,
    /// Where it came from (`live`).
    pub source: String,
    /// Position (m).
    pub position: [f64; 3],
    /// Velocity (m/s).
    pub velocity: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular_velocity: [f64; 3],
    /// Frame, heading, orientation and uncertainties.
    #[serde(flatten)]
    pub pose: formats::json::PoseJson,
    /// `measured` (the frame-set's own result), or `predicted`: the live path's early
    /// estimate of a frame-set whose motion waits for the next one (the track's prediction
    /// where the hull shows the robot), replaced by the measured one a frame-set later.
    #[serde(default)]
    pub estimate: Estimate,
}

/// How a robot state was obtained.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Estimate {
    /// From the frame-set's own measurements.
    #[default]
    Measured,
    /// Predicted by the track, the robot seen in the frame-set's hull; revised later.
    Predicted,
}

pub(super) fn robot_status(robot: &RobotJson, timestamp_ns: u64, source: &str) -> RobotStatus {
    RobotStatus {
        id: robot.id,
        kind: "mobile".to_owned(),
        timestamp_ns,
        source: source.to_owned(),
        position: robot.position,
        velocity: robot.velocity,
        angular_velocity: robot.angular_velocity,
        pose: robot.pose.clone(),
        estimate: Estimate::Measured,
    }
}

/// Mobile robots (kind `mobile`, [`RobotStatus`]), the other objects of the latest live
/// frame-set (kind `other`: people, furniture; no id), then manipulators (kind
/// `manipulator`: the latest joints of `POST /manipulators/{id}/observations`, with their
/// `variables`).
#[utoipa::path(get, path = "/robots", tag = "live",
    summary = "Live robots (kind mobile), other objects (kind other) and manipulators",
    responses((status = 200, description = "`mobile` entries are RobotStatus; `other` entries have a position and a box; `manipulator` entries their latest joints", body = Vec<serde_json::Value>)))]
pub(super) async fn list_robots(State(state): State<Arc<AppState>>) -> Result<Json<Vec<serde_json::Value>>, Problem> {
    let mut out = Vec::new();
    {
        let robots = state.robots.read().map_err(|_| Problem::internal("robot table poisoned"))?;
        let latest: Vec<&RobotStatus> = robots.values().filter_map(|h| h.back()).collect();
        // A robot whose track ended (not seen for a second while its source went on) is gone.
        let newest =
            |source: &str| latest.iter().filter(|r| r.source == source).map(|r| r.timestamp_ns).max().unwrap_or(0);
        for r in latest.iter().filter(|r| r.timestamp_ns + STALE_AFTER_NS >= newest(&r.source)) {
            out.push(serde_json::to_value(r).map_err(Problem::internal)?);
        }
    }
    // Other objects (people, furniture) of the latest live frame-set: no ids, not tracked.
    if let Some((timestamp_ns, floor)) =
        state.occupancy.read().map_err(|_| Problem::internal("occupancy poisoned"))?.as_ref()
    {
        for other in &floor.others {
            let mut value = serde_json::to_value(other).map_err(Problem::internal)?;
            value["timestamp_ns"] = serde_json::json!(timestamp_ns);
            out.push(value);
        }
    }
    out.extend(manipulators::robot_entries(&state));
    out.extend(onboard::robot_entries(&state));
    Ok(Json(out))
}

#[utoipa::path(get, path = "/robots/{id}", tag = "live", summary = "A live robot's latest state",
    params(("id" = u32, Path, description = "The robot's id")),
    responses((status = 200, body = RobotStatus), (status = 404, body = ProblemJson)))]
pub(super) async fn get_robot(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<RobotStatus>, Problem> {
    let robot = id.parse::<u32>().map_err(|_| Problem::not_found(format!("no robot {id:?}")))?;
    let robots = state.robots.read().map_err(|_| Problem::internal("robot table poisoned"))?;
    robots
        .get(&robot)
        .and_then(|h| h.back().cloned())
        .map(Json)
        .ok_or_else(|| Problem::not_found(format!("no robot {id}")))
}

/// `?since=` (ns): only states after that time.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct Since {
    /// Only states after this time (ns).
    pub(super) since: Option<u64>,
}

#[utoipa::path(get, path = "/robots/{id}/trajectory", tag = "live",
    summary = "A live robot's states of the last ten minutes", params(("id" = u32, Path, description = "The robot's id"), Since),
    responses((status = 200, body = Vec<RobotStatus>), (status = 404, body = ProblemJson)))]
pub(super) async fn get_robot_trajectory(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<Since>,
) -> Result<Json<Vec<RobotStatus>>, Problem> {
    let robot = id.parse::<u32>().map_err(|_| Problem::not_found(format!("no robot {id:?}")))?;
    let robots = state.robots.read().map_err(|_| Problem::internal("robot table poisoned"))?;
    let history = robots.get(&robot).ok_or_else(|| Problem::not_found(format!("no robot {id}")))?;
    let since = query.since.unwrap_or(0);
    Ok(Json(history.iter().filter(|s| s.timestamp_ns > since).cloned().collect()))
}

#[utoipa::path(get, path = "/events", tag = "live",
    summary = "Server-sent events: job, robot, frame, manipulator (the event name is the type)",
    responses((status = 200, description = "An event stream; each event's data is JSON", content_type = "text/event-stream", body = String)))]
pub(super) async fn events(
    State(state): State<Arc<AppState>>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, std::convert::Infallible>>> {
    let mut stopping = state.stopping.clone();
    let stopped = async move {
        let _ = stopping.wait_for(|stopping| *stopping).await;
    };
    let stream = tokio_stream::wrappers::BroadcastStream::new(state.events.subscribe()).take_until(stopped).filter_map(
        |event| async move {
            // A subscriber that falls behind skips what it missed rather than stalling the rest.
            let event = event.ok()?;
            let kind = match &event {
                ServerEvent::Job(_) => "job",
                ServerEvent::Robot(_) => "robot",
                ServerEvent::Frame { .. } => "frame",
                ServerEvent::Manipulator { .. } => "manipulator",
                ServerEvent::Onboard(_) => "onboard",
            };
            Event::default().event(kind).json_data(&event).ok().map(Ok)
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

//! The HTTP API (`ispace serve`): JSON under `/api/v1`, errors as RFC 9457
//! `application/problem+json`, live events as server-sent events.
//!
//! Posted sequences are streamed to disk (never held in memory), extracted safely
//! ([`crate::archive`]) and queued; one worker thread runs the pipeline off the async runtime
//! (rayon inside), so the API stays responsive while frames are crunched. Jobs and
//! trajectories live in SQLite ([`crate::store`]); a restart resumes queued and interrupted
//! jobs. Mutating requests need the bearer token when one is configured, and a non-loopback
//! bind is refused without one.

use crate::offline::{Recording, run_locate};
use crate::store::{JobRecord, JobState, Store, StoreError};
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Path as UrlPath, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use formats::Sequence;
use formats::json::{RobotJson, TrajectoryFrameJson, TrajectoryJson};
use futures_util::StreamExt;
use ispace_core::CameraArray;
use ispace_core::{FrameSet, LumaImage};
use pipeline::live::{LiveState, LiveTracker};
use pipeline::locate::LocateParams;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::io::AsyncWriteExt;
use tokio::sync::broadcast;

mod manipulators;

/// Server settings.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Data directory: the database, uploads and extracted sequences.
    pub data_dir: PathBuf,
    /// Bearer token every mutating request needs (when set).
    pub token: Option<String>,
    /// Largest sequence upload (bytes).
    pub sequence_limit_bytes: u64,
    /// Largest JSON or frame-set body (bytes).
    pub body_limit_bytes: usize,
    /// Time limit of a request other than an upload or the event stream.
    pub request_timeout: Duration,
}

impl ServerConfig {
    /// Defaults for a data directory: 4 GiB uploads, 64 MiB other bodies, 30 s requests.
    pub fn new(data_dir: PathBuf) -> Self {
        Self {
            data_dir,
            token: None,
            sequence_limit_bytes: 4 << 30,
            body_limit_bytes: 64 << 20,
            request_timeout: Duration::from_secs(30),
        }
    }
}

/// Why the server cannot start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A non-loopback address without a token.
    #[error("refusing to listen on {0} without a token: pass --token or set ISPACE_TOKEN (or bind to 127.0.0.1)")]
    NeedsToken(SocketAddr),
    /// The data directory or database is unusable.
    #[error("{0}")]
    Store(#[from] StoreError),
    /// I/O.
    #[error("{path}: {source}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// A problem (RFC 9457).
#[derive(Debug, Clone)]
pub struct Problem {
    status: StatusCode,
    detail: String,
}

impl Problem {
    fn new(status: StatusCode, detail: impl Into<String>) -> Self {
        Self { status, detail: detail.into() }
    }
    fn not_found(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, detail)
    }
    fn internal(error: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, error.to_string())
    }
}

impl IntoResponse for Problem {
    fn into_response(self) -> Response {
        let body = serde_json::json!({
            "type": "about:blank",
            "title": self.status.canonical_reason().unwrap_or("error"),
            "status": self.status.as_u16(),
            "detail": self.detail,
        });
        let mut response = (self.status, body.to_string()).into_response();
        response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/problem+json"));
        response
    }
}

impl From<StoreError> for Problem {
    fn from(e: StoreError) -> Self {
        Self::internal(e)
    }
}

/// A robot's latest state as served by `/robots`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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
}

/// What the event stream carries.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ServerEvent {
    /// A job's progress or state changed.
    Job(JobRecord),
    /// A robot's state.
    Robot(RobotStatus),
    /// A manipulator's joints were estimated.
    Manipulator {
        /// The arm's id.
        id: String,
        /// The estimate.
        #[serde(flatten)]
        frame: pose::manipulator::format::JointsFrameJson,
    },
    /// A live frame-set was processed: the cameras' latest images changed.
    Frame {
        /// Its time (ns).
        timestamp_ns: u64,
        /// The cameras that contributed.
        cameras_used: Vec<String>,
    },
}

/// Shared state of the handlers and the worker.
pub struct AppState {
    config: ServerConfig,
    store: Mutex<Store>,
    queue: std::sync::mpsc::Sender<String>,
    live: std::sync::mpsc::Sender<LiveMessage>,
    live_state: RwLock<Option<LiveState>>,
    cameras: RwLock<Option<CameraArray>>,
    events: broadcast::Sender<ServerEvent>,
    robots: RwLock<BTreeMap<u32, Vec<RobotStatus>>>,
    views: RwLock<Vec<Option<CameraView>>>,
    occupancy: RwLock<Option<(u64, pipeline::locate::FloorOccupancy)>>,
    manipulators: RwLock<manipulators::Manipulators>,
}

/// A camera's latest live frame with its final regions, drawn on request.
#[derive(Clone)]
struct CameraView {
    timestamp_ns: u64,
    images: Arc<FrameSet>,
    camera: usize,
    labels: Option<image::GrayImage>,
    region_ids: Vec<u32>,
}

/// Work for the live worker, in arrival order.
enum LiveMessage {
    /// A new camera array: start over.
    Cameras(CameraArray),
    /// A frame-set in the array's camera order.
    FrameSet(FrameSet),
    /// The room is empty now: learn the background from this many frame-sets, then track.
    Background(usize),
}

/// A robot not updated for this long while its source went on is no longer listed (the
/// tracker drops a track after a second without a match).
const STALE_AFTER_NS: u64 = 1_000_000_000;

/// Most states kept per robot for `/robots/{id}/trajectory`.
const ROBOT_HISTORY: usize = 100_000;

impl AppState {
    fn lock_store(&self) -> Result<std::sync::MutexGuard<'_, Store>, Problem> {
        self.store.lock().map_err(|_| Problem::internal("the database lock is poisoned"))
    }

    fn publish_job(&self, id: &str) {
        if let Ok(store) = self.store.lock()
            && let Ok(Some(job)) = store.job(id)
        {
            let _ = self.events.send(ServerEvent::Job(job));
        }
    }

    fn publish_robots(&self, source: &str, frame: &TrajectoryFrameJson) {
        let Ok(mut robots) = self.robots.write() else { return };
        for robot in &frame.robots {
            let status = robot_status(robot, frame.timestamp_ns, source);
            let history = robots.entry(robot.id).or_default();
            if history.len() >= ROBOT_HISTORY {
                history.remove(0);
            }
            history.push(status.clone());
            let _ = self.events.send(ServerEvent::Robot(status));
        }
    }
}

impl AppState {
    fn publish_views(&self, result: &pipeline::live::LiveResult) {
        let frame = &result.frame;
        let Ok(mut views) = self.views.write() else { return };
        views.resize(frame.status.len(), None);
        let mut used = Vec::new();
        let ids: Vec<String> =
            self.cameras.read().ok().and_then(|c| c.as_ref().map(|c| c.ids().to_vec())).unwrap_or_default();
        for (c, view) in views.iter_mut().enumerate() {
            if result.images.images.get(c).is_some_and(Option::is_some) {
                let labels = frame.segmentation.get(c).and_then(|s| s.as_ref()).map(|s| s.labels.clone());
                *view = Some(CameraView {
                    timestamp_ns: frame.timestamp_ns,
                    images: Arc::clone(&result.images),
                    camera: c,
                    labels,
                    region_ids: frame.region_ids.clone(),
                });
            }
            if frame.status.get(c) == Some(&pipeline::hull::CameraStatus::Used)
                && let Some(id) = ids.get(c)
            {
                used.push(id.clone());
            }
        }
        if let Ok(mut occupancy) = self.occupancy.write() {
            *occupancy = Some((frame.timestamp_ns, frame.floor.clone()));
        }
        let _ = self.events.send(ServerEvent::Frame { timestamp_ns: frame.timestamp_ns, cameras_used: used });
    }
}

/// Robot colours of the status page (the same list as `web/app.js`).
const PAGE_COLOURS: [[u8; 3]; 10] = [
    [0xf0, 0x88, 0x3e],
    [0x58, 0xa6, 0xff],
    [0x3f, 0xb9, 0x50],
    [0xd2, 0xa8, 0xff],
    [0xf7, 0x78, 0xba],
    [0xe3, 0xb3, 0x41],
    [0x56, 0xd4, 0xdd],
    [0xff, 0x7b, 0x72],
    [0xa5, 0xd6, 0xff],
    [0x7e, 0xe7, 0x87],
];

/// The latest frame of a camera as JPEG, with each robot's final region outlined in its colour.
async fn latest_jpeg(State(state): State<Arc<AppState>>, UrlPath(id): UrlPath<String>) -> Result<Response, Problem> {
    let index = state
        .cameras
        .read()
        .map_err(|_| Problem::internal("camera table poisoned"))?
        .as_ref()
        .and_then(|c| c.index_of(&id))
        .ok_or_else(|| Problem::not_found(format!("no camera {id:?}")))?;
    let view = state
        .views
        .read()
        .map_err(|_| Problem::internal("view table poisoned"))?
        .get(index)
        .cloned()
        .flatten()
        .ok_or_else(|| Problem::not_found(format!("no live frame of {id} yet")))?;
    let timestamp = view.timestamp_ns.to_string();
    let bytes = tokio::task::spawn_blocking(move || draw_view(&view)).await.map_err(Problem::internal)??;
    Ok((
        [(header::CONTENT_TYPE, "image/jpeg".to_owned()), (header::CACHE_CONTROL, "no-store".to_owned())],
        [("x-timestamp-ns", timestamp)],
        bytes,
    )
        .into_response())
}

fn draw_view(view: &CameraView) -> Result<Vec<u8>, Problem> {
    let Some(Some(luma)) = view.images.images.get(view.camera) else {
        return Err(Problem::not_found("no image"));
    };
    let (w, h) = luma.dimensions();
    let mut rgb = image::RgbImage::from_fn(w, h, |x, y| {
        let v = (luma.get_pixel(x, y).0[0].clamp(0.0, 1.0) * 255.0) as u8;
        image::Rgb([v, v, v])
    });
    if let Some(labels) = &view.labels {
        let at = |x: i64, y: i64| {
            (x >= 0 && y >= 0 && x < i64::from(w) && y < i64::from(h))
                .then(|| labels.get_pixel(x as u32, y as u32).0[0])
        };
        for y in 0..h {
            for x in 0..w {
                let l = labels.get_pixel(x, y).0[0];
                if l == 0 {
                    continue;
                }
                let (xi, yi) = (i64::from(x), i64::from(y));
                let border = [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|(dx, dy)| at(xi + dx, yi + dy) != Some(l));
                if border {
                    let id = view.region_ids.get(usize::from(l) - 1).copied().unwrap_or(0);
                    let colour =
                        if id == 0 { [255, 255, 255] } else { PAGE_COLOURS[(id as usize - 1) % PAGE_COLOURS.len()] };
                    rgb.put_pixel(x, y, image::Rgb(colour));
                }
            }
        }
    }
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 80).encode_image(&rgb).map_err(Problem::internal)?;
    Ok(bytes)
}

fn robot_status(robot: &RobotJson, timestamp_ns: u64, source: &str) -> RobotStatus {
    RobotStatus {
        id: robot.id,
        kind: "mobile".to_owned(),
        timestamp_ns,
        source: source.to_owned(),
        position: robot.position,
        velocity: robot.velocity,
        angular_velocity: robot.angular_velocity,
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Opens the data directory, starts the worker (resuming queued and interrupted jobs) and
/// returns the router.
pub fn app(config: ServerConfig) -> Result<Router, ServeError> {
    for dir in [config.data_dir.clone(), config.data_dir.join("jobs"), config.data_dir.join("uploads")] {
        std::fs::create_dir_all(&dir).map_err(|source| ServeError::Io { path: dir.clone(), source })?;
    }
    let store = Store::open(&config.data_dir.join("ispace.db"))?;
    let pending = store.requeue_interrupted()?;
    let cameras = store
        .cameras()?
        .and_then(|json| serde_json::from_str::<CamerasJson>(&json).ok())
        .and_then(|parsed| camera_array(&parsed).ok());
    let arms = manipulators::load(store.manipulators()?);
    let (queue, jobs) = std::sync::mpsc::channel::<String>();
    let (live, live_messages) = std::sync::mpsc::channel::<LiveMessage>();
    let (events, _) = broadcast::channel(4096);
    let state = Arc::new(AppState {
        config,
        store: Mutex::new(store),
        queue,
        live,
        live_state: RwLock::new(None),
        cameras: RwLock::new(cameras.clone()),
        events,
        robots: RwLock::new(BTreeMap::new()),
        views: RwLock::new(Vec::new()),
        occupancy: RwLock::new(None),
        manipulators: RwLock::new(arms),
    });
    for id in pending {
        let _ = state.queue.send(id);
    }
    if let Some(cameras) = cameras {
        let _ = state.live.send(LiveMessage::Cameras(cameras));
    }
    let live_state = Arc::clone(&state);
    std::thread::Builder::new()
        .name("ispace-live".into())
        .spawn(move || run_live(&live_state, &live_messages))
        .map_err(|source| ServeError::Io { path: PathBuf::from("live thread"), source })?;
    let worker_state = Arc::clone(&state);
    std::thread::Builder::new()
        .name("ispace-worker".into())
        .spawn(move || {
            while let Ok(id) = jobs.recv() {
                run_job(&worker_state, &id);
            }
        })
        .map_err(|source| ServeError::Io { path: PathBuf::from("worker thread"), source })?;
    Ok(router(state))
}

fn router(state: Arc<AppState>) -> Router {
    let limit = state.config.body_limit_bytes;
    let api = Router::new()
        .route("/health", get(health))
        .route("/cameras", get(get_cameras).put(put_cameras))
        .route("/cameras/{id}/calibrate", axum::routing::post(calibrate_camera))
        .route("/cameras/{id}/latest.jpg", get(latest_jpeg))
        .route("/sequences", get(list_sequences).post(post_sequence).layer(DefaultBodyLimit::disable()))
        .route("/sequences/{id}", get(get_sequence).delete(delete_sequence))
        .route("/sequences/{id}/trajectory", get(get_trajectory))
        .route("/occupancy", get(get_occupancy))
        .route("/robots", get(list_robots))
        .route("/robots/{id}", get(get_robot))
        .route("/robots/{id}/trajectory", get(get_robot_trajectory))
        .route("/framesets", axum::routing::post(post_frameset))
        .route("/background", axum::routing::post(post_background))
        .route("/manipulators", get(manipulators::list_manipulators))
        .route("/manipulators/{id}", get(manipulators::get_manipulator).put(manipulators::put_manipulator))
        .route("/manipulators/{id}/observations", axum::routing::post(manipulators::post_observation))
        .route("/manipulators/{id}/joints", get(manipulators::get_joints))
        .route("/live", get(get_live))
        .route("/events", get(events))
        .route("/openapi.json", get(|| async { Json(openapi()) }))
        .fallback(|| async { Problem::not_found("no such endpoint") });
    Router::new()
        .route("/", get(|| async { static_file("text/html; charset=utf-8", include_str!("../../web/index.html")) }))
        .route(
            "/app.js",
            get(|| async { static_file("text/javascript; charset=utf-8", include_str!("../../web/app.js")) }),
        )
        .route(
            "/style.css",
            get(|| async { static_file("text/css; charset=utf-8", include_str!("../../web/style.css")) }),
        )
        .nest("/api/v1", api)
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::from_fn_with_state(Arc::clone(&state), guard))
        .with_state(state)
}

/// The status page's files are embedded in the binary: no build step, nothing to install.
fn static_file(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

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
                  ?input=masks when the frames are binary silhouettes from another segmenter",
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
        summary: "The trajectory JSON of a done job (tracks smoothed over the whole recording)",
        body: None,
        responses: &[200, 404, 409],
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
        if e.method != "get" {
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

/// Token check on mutating requests, and the time limit on ordinary requests.
async fn guard(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let mutating = !matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if mutating && let Some(token) = &state.config.token {
        let given = request
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        if given != Some(token.as_str()) {
            discard_rest(&mut request.into_body().into_data_stream()).await;
            return closing(Problem::new(StatusCode::UNAUTHORIZED, "this request needs the server's bearer token"));
        }
    }
    let path = request.uri().path().to_owned();
    let upload = path.ends_with("/sequences") && request.method() == Method::POST;
    // A declared length over the ordinary cap is refused here, where the body can still be
    // read out, rather than by the extractor, which leaves the client a broken pipe.
    let limit = state.config.body_limit_bytes as u64;
    if !upload && content_length(request.headers()).is_some_and(|length| length > limit) {
        discard_rest(&mut request.into_body().into_data_stream()).await;
        return closing(too_large(limit));
    }
    let long = path.ends_with("/events") || upload;
    if long {
        return next.run(request).await;
    }
    match tokio::time::timeout(state.config.request_timeout, next.run(request)).await {
        Ok(response) => response,
        Err(_) => Problem::new(StatusCode::SERVICE_UNAVAILABLE, "the request took too long").into_response(),
    }
}

async fn health(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, Problem> {
    let jobs = state.lock_store()?.jobs()?;
    let queued = jobs.iter().filter(|j| matches!(j.state, JobState::Queued | JobState::Running)).count();
    Ok(Json(serde_json::json!({"status": "ok", "version": env!("CARGO_PKG_VERSION"), "jobs_pending": queued})))
}

/// The camera array as JSON: per camera its id and its `sensor.yaml` keys.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CamerasJson {
    /// Cameras.
    pub cameras: Vec<CameraJson>,
}

/// One camera: its id and the EuRoC `sensor.yaml` keys (design README).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CameraJson {
    /// Id (`cam0`).
    pub id: String,
    /// The `sensor.yaml` keys.
    #[serde(flatten)]
    pub sensor: serde_json::Map<String, serde_json::Value>,
}

async fn get_cameras(State(state): State<Arc<AppState>>) -> Result<Response, Problem> {
    match state.lock_store()?.cameras()? {
        Some(json) => Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response()),
        None => Err(Problem::not_found("no camera array configured: PUT /api/v1/cameras")),
    }
}

async fn put_cameras(State(state): State<Arc<AppState>>, body: axum::body::Bytes) -> Result<Response, Problem> {
    let parsed: CamerasJson = serde_json::from_slice(&body)
        .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("not a camera array: {e}")))?;
    let array = camera_array(&parsed).map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e))?;
    let json = serde_json::to_string(&parsed).map_err(Problem::internal)?;
    state.lock_store()?.put_cameras(&json)?;
    if let Ok(mut cameras) = state.cameras.write() {
        *cameras = Some(array.clone());
    }
    let _ = state.live.send(LiveMessage::Cameras(array));
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], json).into_response())
}

/// A camera pose as the `T_BS` key of `sensor.yaml` (4x4 row-major, camera to world).
fn t_bs_json(camera: &ispace_core::Camera) -> serde_json::Value {
    let pose = camera.world_from_camera().to_homogeneous();
    let data: Vec<f64> = (0..4).flat_map(|r| (0..4).map(move |c| pose[(r, c)])).collect();
    serde_json::json!({"rows": 4, "cols": 4, "data": data})
}

impl CameraJson {
    /// The JSON form of a camera's `sensor.yaml` (the format `PUT /cameras` takes).
    pub fn from_sensor(id: &str, config: &formats::sensor_yaml::SensorConfig) -> Self {
        let camera = &config.camera;
        let i = camera.intrinsics();
        let d = camera.distortion();
        let mut coefficients = vec![d.k1, d.k2, d.p1, d.p2];
        if d.k3 != 0.0 {
            coefficients.push(d.k3);
        }
        let r = camera.resolution();
        let mut sensor = serde_json::json!({
            "sensor_type": "camera",
            "T_BS": t_bs_json(camera),
            "resolution": [r.width, r.height],
            "camera_model": "pinhole",
            "intrinsics": [i.fu, i.fv, i.cu, i.cv],
            "distortion_model": "radial-tangential",
            "distortion_coefficients": coefficients,
        });
        if let Some(rate) = config.rate_hz {
            sensor["rate_hz"] = serde_json::json!(rate);
        }
        let sensor = match sensor {
            serde_json::Value::Object(map) => map,
            _ => serde_json::Map::new(),
        };
        Self { id: id.to_owned(), sensor }
    }
}

/// Calibrates one camera of the array from landmarks and stores its new pose.
async fn calibrate_camera(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, Problem> {
    let input: crate::calibrate::LandmarksJson = serde_json::from_slice(&body)
        .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("not a landmarks document: {e}")))?;
    let store = state.lock_store()?;
    let json = store
        .cameras()?
        .ok_or_else(|| Problem::new(StatusCode::CONFLICT, "no camera array configured: PUT /api/v1/cameras first"))?;
    let mut parsed: CamerasJson = serde_json::from_str(&json).map_err(Problem::internal)?;
    let array = camera_array(&parsed).map_err(Problem::internal)?;
    let index = array.index_of(&id).ok_or_else(|| Problem::not_found(format!("no camera {id:?}")))?;
    let (camera, estimate) = crate::calibrate::calibrate(&array.cameras()[index], &input)
        .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("camera {id}: {e}")))?;
    let t_bs = t_bs_json(&camera);
    parsed.cameras[index].sensor.insert("T_BS".into(), t_bs.clone());
    let updated = camera_array(&parsed).map_err(Problem::internal)?;
    store.put_cameras(&serde_json::to_string(&parsed).map_err(Problem::internal)?)?;
    drop(store);
    if let Ok(mut cameras) = state.cameras.write() {
        *cameras = Some(updated.clone());
    }
    let _ = state.live.send(LiveMessage::Cameras(updated));
    let mut answer = crate::calibrate::summary(&estimate, input.landmarks.len());
    answer["camera"] = serde_json::json!(id);
    answer["T_BS"] = t_bs["data"].clone();
    Ok(Json(answer))
}

/// Validates a camera array: every camera through the `sensor.yaml` reader.
fn camera_array(parsed: &CamerasJson) -> Result<CameraArray, String> {
    if parsed.cameras.is_empty() {
        return Err("the camera array is empty".into());
    }
    let mut cameras = Vec::new();
    for camera in &parsed.cameras {
        // JSON is YAML: the sensor.yaml reader validates every key (NaN, focal, T_BS, ...).
        let text = serde_json::Value::Object(camera.sensor.clone()).to_string();
        let config = formats::sensor_yaml::parse(&text, Path::new(&camera.id))
            .map_err(|e| format!("camera {}: {e}", camera.id))?;
        cameras.push((camera.id.clone(), config.camera));
    }
    CameraArray::new(cameras).map_err(|e| e.to_string())
}

/// The live worker: frame-sets in arrival order through the live tracker.
fn run_live(state: &AppState, messages: &std::sync::mpsc::Receiver<LiveMessage>) {
    let mut tracker: Option<LiveTracker> = None;
    while let Ok(first) = messages.recv() {
        // Real time: when frame-sets arrive faster than they are processed, only the newest
        // waiting one is taken (camera changes are never skipped).
        let mut message = first;
        while let LiveMessage::FrameSet(_) = message {
            match messages.try_recv() {
                Ok(next) => message = next,
                Err(_) => break,
            }
        }
        match message {
            LiveMessage::Cameras(cameras) => tracker = Some(LiveTracker::new(cameras, LocateParams::default())),
            LiveMessage::Background(frame_sets) => {
                if let Some(live) = &tracker {
                    tracker = Some(LiveTracker::learning_empty_room(
                        live.cameras().clone(),
                        LocateParams::default(),
                        frame_sets,
                    ));
                }
            }
            LiveMessage::FrameSet(set) => {
                let Some(live) = tracker.as_mut() else { continue };
                let pushed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| live.push(set)));
                match pushed {
                    Err(panic) => {
                        // A frame-set that crashes the pipeline costs the tracks, not the
                        // server: start over with the same cameras.
                        eprintln!("error: live tracking crashed, starting over: {}", panic_message(&*panic));
                        tracker = Some(LiveTracker::new(live.cameras().clone(), LocateParams::default()));
                    }
                    Ok(Ok(results)) => {
                        for result in results {
                            state.publish_robots("live", &crate::offline::located_json(&result.frame));
                            state.publish_views(&result);
                        }
                    }
                    Ok(Err(e)) => {
                        // Training failed (for instance a camera never sent a frame): start over.
                        eprintln!("warning: live tracking: {e}");
                        tracker = Some(LiveTracker::new(live.cameras().clone(), LocateParams::default()));
                    }
                }
            }
        }
        if let Ok(mut s) = state.live_state.write() {
            *s = tracker.as_ref().map(LiveTracker::state);
        }
    }
}

/// `POST /background`'s optional body.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BackgroundRequest {
    /// Frame-sets of the empty room to learn from.
    frame_sets: Option<usize>,
}

/// Most frame-sets `POST /background` may ask for (a minute at 15 Hz): the training keeps
/// them all in memory.
const MAX_BACKGROUND_FRAME_SETS: usize = 900;

async fn post_background(State(state): State<Arc<AppState>>, body: axum::body::Bytes) -> Result<Response, Problem> {
    let request: BackgroundRequest = if body.iter().all(u8::is_ascii_whitespace) {
        BackgroundRequest::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("body: {e}")))?
    };
    let frame_sets = request.frame_sets.unwrap_or(pipeline::live::LIVE_TRAINING_FRAME_SETS);
    if !(2..=MAX_BACKGROUND_FRAME_SETS).contains(&frame_sets) {
        return Err(Problem::new(
            StatusCode::BAD_REQUEST,
            format!("frame_sets {frame_sets}: between 2 and {MAX_BACKGROUND_FRAME_SETS}"),
        ));
    }
    if state.cameras.read().map_err(|_| Problem::internal("camera table poisoned"))?.is_none() {
        return Err(Problem::new(StatusCode::CONFLICT, "no camera array configured: PUT /api/v1/cameras first"));
    }
    state
        .live
        .send(LiveMessage::Background(frame_sets))
        .map_err(|_| Problem::internal("the live worker has stopped"))?;
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({"state": "training", "frame_sets": frame_sets, "empty_room": true})),
    )
        .into_response())
}

async fn get_live(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, Problem> {
    let live = *state.live_state.read().map_err(|_| Problem::internal("live state poisoned"))?;
    Ok(Json(match live {
        Some(s) => serde_json::to_value(s).map_err(Problem::internal)?,
        None => serde_json::json!({"state": "no cameras"}),
    }))
}

/// A live frame-set: multipart, one image part per camera named by its id, and a
/// `timestamp_ns` field. Cameras without a part are missing from the frame-set.
async fn post_frameset(
    State(state): State<Arc<AppState>>,
    mut multipart: axum::extract::Multipart,
) -> Result<Response, Problem> {
    let mut timestamp_ns = None;
    // The whole body is read before anything is refused: an answer sent over an unread body
    // makes the client's next request on the same connection fail.
    let mut named: Vec<(String, axum::body::Bytes)> = Vec::new();
    while let Some(field) =
        multipart.next_field().await.map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("multipart: {e}")))?
    {
        let name = field.name().unwrap_or_default().to_owned();
        let data =
            field.bytes().await.map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("part {name:?}: {e}")))?;
        if name == "timestamp_ns" {
            let text = std::str::from_utf8(&data).unwrap_or_default().trim().to_owned();
            timestamp_ns = Some(
                text.parse::<u64>()
                    .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("timestamp_ns {text:?}: {e}")))?,
            );
            continue;
        }
        named.push((name, data));
    }
    let cameras =
        state.cameras.read().map_err(|_| Problem::internal("camera table poisoned"))?.clone().ok_or_else(|| {
            Problem::new(StatusCode::CONFLICT, "no camera array configured: PUT /api/v1/cameras first")
        })?;
    let mut parts: Vec<(usize, axum::body::Bytes)> = Vec::new();
    for (name, data) in named {
        let index = cameras.index_of(&name).ok_or_else(|| {
            Problem::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("no camera {name:?} in the array ({})", cameras.ids().join(", ")),
            )
        })?;
        parts.push((index, data));
    }
    let timestamp_ns =
        timestamp_ns.ok_or_else(|| Problem::new(StatusCode::BAD_REQUEST, "the frame-set has no timestamp_ns field"))?;
    if parts.is_empty() {
        return Err(Problem::new(StatusCode::BAD_REQUEST, "the frame-set has no images"));
    }
    let decoding_cameras = cameras.clone();
    type Decoded = (Vec<Option<LumaImage>>, Vec<Option<ispace_core::ChromaImage>>);
    let (images, chroma) = tokio::task::spawn_blocking(move || -> Result<Decoded, Problem> {
        let mut images: Vec<Option<LumaImage>> = vec![None; decoding_cameras.len()];
        let mut chroma = vec![None; decoding_cameras.len()];
        for (index, data) in parts {
            let id = &decoding_cameras.ids()[index];
            let (image, colour) = formats::decode_frame(&data)
                .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("camera {id}: {e}")))?;
            let r = decoding_cameras.cameras()[index].resolution();
            if image.dimensions() != (r.width, r.height) {
                return Err(Problem::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    format!(
                        "camera {id}: image is {}x{}, the camera is {}x{}",
                        image.width(),
                        image.height(),
                        r.width,
                        r.height
                    ),
                ));
            }
            images[index] = Some(image);
            chroma[index] = colour;
        }
        Ok((images, chroma))
    })
    .await
    .map_err(Problem::internal)??;
    let received: Vec<&str> =
        images.iter().zip(cameras.ids()).filter(|(i, _)| i.is_some()).map(|(_, id)| id.as_str()).collect();
    let body = serde_json::json!({"timestamp_ns": timestamp_ns, "cameras": received});
    state
        .live
        .send(LiveMessage::FrameSet(FrameSet { timestamp_ns, images, chroma }))
        .map_err(|_| Problem::internal("the live worker has stopped"))?;
    Ok((StatusCode::ACCEPTED, Json(body)).into_response())
}

async fn list_sequences(State(state): State<Arc<AppState>>) -> Result<Json<Vec<JobRecord>>, Problem> {
    Ok(Json(state.lock_store()?.jobs()?))
}

async fn get_sequence(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<JobRecord>, Problem> {
    state.lock_store()?.job(&id)?.map(Json).ok_or_else(|| Problem::not_found(format!("no sequence {id:?}")))
}

async fn get_trajectory(State(state): State<Arc<AppState>>, UrlPath(id): UrlPath<String>) -> Result<Response, Problem> {
    let store = state.lock_store()?;
    let job = store.job(&id)?.ok_or_else(|| Problem::not_found(format!("no sequence {id:?}")))?;
    match store.trajectory(&id)? {
        Some(json) => Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response()),
        None => Err(Problem::new(StatusCode::CONFLICT, format!("sequence {id:?} is {:?}, not done", job.state))),
    }
}

async fn delete_sequence(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<StatusCode, Problem> {
    {
        let store = state.lock_store()?;
        let job = store.job(&id)?.ok_or_else(|| Problem::not_found(format!("no sequence {id:?}")))?;
        if job.state == JobState::Running {
            return Err(Problem::new(StatusCode::CONFLICT, format!("sequence {id:?} is being processed")));
        }
        store.delete_job(&id)?;
    }
    let dir = state.config.data_dir.join("jobs").join(&id);
    let _ = tokio::fs::remove_dir_all(&dir).await;
    Ok(StatusCode::NO_CONTENT)
}

/// A job id: time-ordered and unique within the process.
fn new_job_id() -> String {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("{:x}-{:x}-{n}", now_ns(), std::process::id())
}

/// How much of a refused request's body the server still reads, and for how long.
const LINGER_BYTES: u64 = 256 << 20;
const LINGER_TIME: Duration = Duration::from_secs(20);

/// Reads and discards the rest of a refused request's body (up to [`LINGER_BYTES`] or
/// [`LINGER_TIME`]). A client such as ureq sends its whole body before it reads the answer;
/// closing on it mid-upload gives it a broken pipe instead of the 413 or 401 (the "lingering
/// close" of nginx).
async fn discard_rest(stream: &mut axum::body::BodyDataStream) {
    let drain = async {
        let mut drained = 0u64;
        while let Some(Ok(chunk)) = stream.next().await {
            drained += chunk.len() as u64;
            if drained > LINGER_BYTES {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(LINGER_TIME, drain).await;
}

/// A problem answered with `Connection: close`, after a body that was not read.
fn closing(problem: Problem) -> Response {
    let mut response = problem.into_response();
    response.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

fn content_length(headers: &HeaderMap) -> Option<u64> {
    headers.get(header::CONTENT_LENGTH)?.to_str().ok()?.parse().ok()
}

fn too_large(limit: u64) -> Problem {
    Problem::new(StatusCode::PAYLOAD_TOO_LARGE, format!("the body is larger than {limit} bytes"))
}

/// `POST /sequences`'s query.
#[derive(Debug, Default, serde::Deserialize)]
struct SequenceQuery {
    /// What the frames are: `frames` (camera images, the default) or `masks` (binary
    /// silhouettes from another segmenter).
    input: Option<String>,
}

async fn post_sequence(
    State(state): State<Arc<AppState>>,
    Query(query): Query<SequenceQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, Problem> {
    let input = query.input.unwrap_or_else(|| "frames".to_owned());
    if input != "frames" && input != "masks" {
        discard_rest(&mut body.into_data_stream()).await;
        return Ok(closing(Problem::new(
            StatusCode::BAD_REQUEST,
            format!("input {input:?}: frames (camera images) or masks (binary silhouettes)"),
        )));
    }
    let limit = state.config.sequence_limit_bytes;
    if content_length(&headers).is_some_and(|length| length > limit) {
        discard_rest(&mut body.into_data_stream()).await;
        return Ok(closing(too_large(limit)));
    }
    let id = new_job_id();
    let upload = state.config.data_dir.join("uploads").join(format!("{id}.tar"));
    // Stream the body to disk, counting.
    let mut stream = body.into_data_stream();
    let written = async {
        let mut file = tokio::fs::File::create(&upload).await.map_err(Problem::internal)?;
        let mut total = 0u64;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("reading the body: {e}")))?;
            total += chunk.len() as u64;
            if total > limit {
                return Err(too_large(limit));
            }
            file.write_all(&chunk).await.map_err(Problem::internal)?;
        }
        file.flush().await.map_err(Problem::internal)?;
        Ok::<u64, Problem>(total)
    }
    .await;
    if let Err(problem) = written {
        let _ = tokio::fs::remove_file(&upload).await;
        if problem.status == StatusCode::PAYLOAD_TOO_LARGE {
            discard_rest(&mut stream).await;
            return Ok(closing(problem));
        }
        return Err(problem);
    }
    let jobs_dir = state.config.data_dir.join("jobs");
    let job_id = id.clone();
    let extracted = tokio::task::spawn_blocking(move || extract_upload(&upload, &jobs_dir, &job_id))
        .await
        .map_err(Problem::internal)?;
    extracted?;
    state.lock_store()?.insert_job_of(&id, now_ns(), &input)?;
    state.publish_job(&id);
    state.queue.send(id.clone()).map_err(|_| Problem::internal("the worker has stopped"))?;
    let location = format!("/api/v1/sequences/{id}");
    let body = serde_json::json!({"id": id, "state": "queued", "location": location});
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, location)], Json(body)).into_response())
}

/// Extracts an uploaded archive into `jobs/<id>/` through a staging folder, and checks it
/// is a readable sequence; on any error nothing is left behind.
fn extract_upload(upload: &Path, jobs_dir: &Path, id: &str) -> Result<(), Problem> {
    let staging = jobs_dir.join(format!(".{id}.partial"));
    let result = (|| {
        std::fs::create_dir_all(&staging).map_err(Problem::internal)?;
        let file = std::fs::File::open(upload).map_err(Problem::internal)?;
        crate::archive::extract(file, &staging, &crate::archive::ArchiveLimits::default())
            .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, e.to_string()))?;
        let root = crate::archive::sequence_root(&staging);
        Sequence::open(&root)
            .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("not a sequence: {e}")))?;
        std::fs::rename(&staging, jobs_dir.join(id)).map_err(Problem::internal)
    })();
    let _ = std::fs::remove_file(upload);
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result
}

/// Runs one job on the worker thread.
fn run_job(state: &AppState, id: &str) {
    let dir = state.config.data_dir.join("jobs").join(id);
    // A panic in the pipeline fails this job with its message; the worker goes on with the
    // next one (nothing it shares with later jobs is left half-changed: the store is written
    // only below, and the progress callback's lock guards are released before it returns).
    let outcome = guarded(|| locate_job(state, id, &dir));
    if let Ok(mut store) = state.store.lock() {
        let stored = match &outcome {
            Ok((trajectory, summary)) => serde_json::to_string(trajectory)
                .map_err(|e| e.to_string())
                .and_then(|json| store.finish(id, &json, summary).map_err(|e| e.to_string())),
            Err(e) => Err(e.clone()),
        };
        if let Err(e) = stored {
            let _ = store.fail(id, &e);
        }
    }
    state.publish_job(id);
}

/// `work`'s result, or its panic as an error naming the panic's message.
fn guarded<T>(work: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work))
        .unwrap_or_else(|panic| Err(format!("internal error: {}", panic_message(&*panic))))
}

/// The text of a caught panic's payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_owned())
}

/// A job's pipeline run: the trajectory and its summary.
fn locate_job(state: &AppState, id: &str, dir: &Path) -> Result<(TrajectoryJson, serde_json::Value), String> {
    let sequence = Sequence::open(&crate::archive::sequence_root(dir)).map_err(|e| e.to_string())?;
    let total = ispace_core::FrameSource::frame_sets(&sequence).len() as u64;
    let input = {
        let store = state.store.lock().map_err(|_| "database lock poisoned")?;
        store.set_running(id, total).map_err(|e| e.to_string())?;
        store.job_input(id).map_err(|e| e.to_string())?
    };
    state.publish_job(id);
    let params = LocateParams {
        training: pipeline::hull::TrainingParams { masks: input == "masks", ..Default::default() },
        ..LocateParams::default()
    };
    // A recording's robots are not in the space now: they are served by the job's
    // trajectory, not under /robots (whose ids are the live tracker's).
    let run = run_locate(&Recording::new(sequence), params, None, &|done| {
        if let Ok(store) = state.store.lock() {
            let _ = store.set_progress(id, done as u64);
        }
        state.publish_job(id);
    })
    .map_err(|e| e.to_string())?;
    let mut summary = serde_json::json!({
        "frame_sets": run.trajectory.frames.len(),
        "mean_greedy_iterations": run.iterations.iter().sum::<usize>() as f64 / run.iterations.len().max(1) as f64,
        "warnings": run.warnings,
    });
    if let Some(scores) = &run.scores {
        summary["ground_truth"] = serde_json::json!({
            "position_rmse_xy_m": scores.rmse_xy_m(),
            "position_rmse_3d_m": scores.rmse_xyz_m(),
            "velocity_rmse_m_per_frame": scores.rmse_velocity_m_per_frame(),
            "yaw_rate_rmse_rad_s": scores.rmse_yaw_rate_rad_s(),
            "id_switches": scores.id_switches,
            "missed": scores.missed,
            "false_robots": scores.false_positives,
        });
    }
    Ok((run.trajectory, summary))
}

async fn get_occupancy(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, Problem> {
    let occupancy = state.occupancy.read().map_err(|_| Problem::internal("occupancy poisoned"))?;
    let (timestamp_ns, floor) =
        occupancy.as_ref().ok_or_else(|| Problem::not_found("no live frame-set processed yet"))?;
    let mut value = serde_json::to_value(floor).map_err(Problem::internal)?;
    value["timestamp_ns"] = serde_json::json!(timestamp_ns);
    Ok(Json(value))
}

/// Mobile robots (kind `mobile`, [`RobotStatus`]), the other objects of the latest live
/// frame-set (kind `other`: people, furniture; no id), then manipulators (kind
/// `manipulator`: the latest joints of `POST /manipulators/{id}/observations`, with their
/// `variables`).
async fn list_robots(State(state): State<Arc<AppState>>) -> Result<Json<Vec<serde_json::Value>>, Problem> {
    let mut out = Vec::new();
    {
        let robots = state.robots.read().map_err(|_| Problem::internal("robot table poisoned"))?;
        let latest: Vec<&RobotStatus> = robots.values().filter_map(|h| h.last()).collect();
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
    Ok(Json(out))
}

async fn get_robot(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<RobotStatus>, Problem> {
    let robot = id.parse::<u32>().map_err(|_| Problem::not_found(format!("no robot {id:?}")))?;
    let robots = state.robots.read().map_err(|_| Problem::internal("robot table poisoned"))?;
    robots
        .get(&robot)
        .and_then(|h| h.last().cloned())
        .map(Json)
        .ok_or_else(|| Problem::not_found(format!("no robot {id}")))
}

/// `?since=` (ns): only states after that time.
#[derive(Debug, serde::Deserialize)]
struct Since {
    since: Option<u64>,
}

async fn get_robot_trajectory(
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

async fn events(
    State(state): State<Arc<AppState>>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, std::convert::Infallible>>> {
    let stream =
        tokio_stream::wrappers::BroadcastStream::new(state.events.subscribe()).filter_map(|event| async move {
            // A subscriber that falls behind skips what it missed rather than stalling the rest.
            let event = event.ok()?;
            let kind = match &event {
                ServerEvent::Job(_) => "job",
                ServerEvent::Robot(_) => "robot",
                ServerEvent::Frame { .. } => "frame",
                ServerEvent::Manipulator { .. } => "manipulator",
            };
            Event::default().event(kind).json_data(&event).ok().map(Ok)
        });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// Binds and serves until Ctrl-C. Prints the address it listens on (the port when `:0`).
pub async fn serve(bind: SocketAddr, config: ServerConfig) -> Result<(), ServeError> {
    let listener = bind_checked(bind, &config).await?;
    serve_on(listener, config).await
}

/// Binds `bind`, refusing a non-loopback address without a token.
pub async fn bind_checked(bind: SocketAddr, config: &ServerConfig) -> Result<tokio::net::TcpListener, ServeError> {
    if !bind.ip().is_loopback() && config.token.is_none() {
        return Err(ServeError::NeedsToken(bind));
    }
    tokio::net::TcpListener::bind(bind)
        .await
        .map_err(|source| ServeError::Io { path: PathBuf::from(bind.to_string()), source })
}

/// Serves on a bound listener until Ctrl-C, printing its address first.
pub async fn serve_on(listener: tokio::net::TcpListener, config: ServerConfig) -> Result<(), ServeError> {
    let app = app(config)?;
    let local = listener.local_addr().map_err(|source| ServeError::Io { path: PathBuf::from("listener"), source })?;
    println!("listening on http://{local}");
    axum::serve(listener, app)
        .with_graceful_shutdown(async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
        .map_err(|source| ServeError::Io { path: PathBuf::from(local.to_string()), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panicking_job_becomes_its_error() {
        let caught: Result<(), String> = guarded(|| panic!("empty matrix"));
        assert_eq!(caught, Err("internal error: empty matrix".to_owned()));
        let formatted: Result<(), String> = guarded(|| panic!("frame {} of {}", 3, 4));
        assert_eq!(formatted, Err("internal error: frame 3 of 4".to_owned()));
        assert_eq!(guarded(|| Ok::<_, String>(7)), Ok(7));
    }
}

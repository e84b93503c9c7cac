//! The HTTP API (`ispace serve`): JSON under `/api/v1`, errors as RFC 9457
//! `application/problem+json`, live events as server-sent events.
//!
//! Posted sequences are streamed to disk (never held in memory), extracted safely
//! ([`crate::archive`]) and queued; one worker thread runs the pipeline off the async runtime
//! (rayon inside), so the API stays responsive while frames are crunched. Jobs and
//! trajectories live in SQLite ([`crate::store`]); a restart resumes queued and interrupted
//! jobs. With a token configured every request but `/health` and `/login` needs a credential
//! ([`access`]: the token, a read-only token, or the page's session cookie), and a
//! non-loopback bind is refused without one.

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
use ispace_core::sync::{FrameSynchroniser, SyncParams};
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

mod access;
mod cameras;
mod live;
mod manipulators;
mod metrics;
mod onboard;
mod openapi;
mod robots;
mod sequences;

use cameras::*;
pub use cameras::{CameraJson, CamerasJson};
use live::*;
pub use openapi::{ProblemJson, openapi, operations};
use robots::*;
pub use robots::{Estimate, RobotStatus};
use sequences::*;

/// Server settings.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Data directory: the database, uploads and extracted sequences.
    pub data_dir: PathBuf,
    /// The full token (`Authorization: Bearer`): when a token is set, every endpoint but
    /// `/health`, `/login` and the page's files needs it, the read-only token or a session.
    pub token: Option<String>,
    /// A token that may only read (GET and HEAD).
    pub read_token: Option<String>,
    /// Largest sequence upload (bytes).
    pub sequence_limit_bytes: u64,
    /// Largest JSON or frame-set body (bytes).
    pub body_limit_bytes: usize,
    /// Time limit of a request other than an upload or the event stream.
    pub request_timeout: Duration,
    /// How long a frame-set of per-camera frames waits for its missing cameras after its
    /// first frame (`None`: 1.5 frame periods). Longer for cameras on a network with jitter.
    pub sync_deadline: Option<Duration>,
    /// Where to serve the Foxglove WebSocket protocol (`foxglove.sdk.v1`): the live
    /// robots, cameras, images and occupancy on [`crate::viewer`]'s channels.
    pub foxglove: Option<SocketAddr>,
    /// A folder to record the same channels to as MCAP (`live-<unix seconds>.mcap`, closed
    /// and indexed when the server stops).
    pub record: Option<PathBuf>,
}

impl ServerConfig {
    /// Defaults for a data directory: 4 GiB uploads, 64 MiB other bodies, 30 s requests.
    pub fn new(data_dir: PathBuf) -> Self {
        Self {
            data_dir,
            token: None,
            read_token: None,
            sequence_limit_bytes: 4 << 30,
            body_limit_bytes: 64 << 20,
            request_timeout: Duration::from_secs(30),
            sync_deadline: None,
            foxglove: None,
            record: None,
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

/// A robot's or arm's id in a path: 1-64 letters, digits, `-` or `_`.
fn valid_id(what: &str, id: &str) -> Result<(), Problem> {
    let ok = !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(Problem::new(StatusCode::BAD_REQUEST, format!("{what} id {id:?}: use 1-64 letters, digits, - or _")))
    }
}

/// Most entries of one kind (arms, onboard robots) a server keeps: their ids come from
/// clients and each holds state, so the count is what bounds their memory.
const MAX_CLIENT_ENTRIES: usize = 64;

/// Whether `id` may be put into a table of client-named entries: a known id is put again
/// (it starts over); a new one past [`MAX_CLIENT_ENTRIES`] is a 422.
fn room_for<T>(table: &BTreeMap<String, T>, id: &str, what: &str) -> Result<(), Problem> {
    if table.contains_key(id) || table.len() < MAX_CLIENT_ENTRIES {
        return Ok(());
    }
    Err(Problem::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        format!("at most {MAX_CLIENT_ENTRIES} {what}s: put a known id again to start it over, or DELETE one"),
    ))
}

/// `DELETE` of a client-named entry: out of its table and out of the database
/// (`delete_stored`), a 404 when it was in neither. The table stays locked meanwhile, so a
/// concurrent put cannot land between the two.
fn forget_entry<T>(
    state: &AppState,
    table: &RwLock<BTreeMap<String, T>>,
    id: &str,
    what: &str,
    delete_stored: impl FnOnce(&Store, &str) -> Result<bool, StoreError>,
) -> Result<StatusCode, Problem> {
    let mut entries = table.write().map_err(|_| Problem::internal(format!("{what} table poisoned")))?;
    let stored = delete_stored(&*state.lock_store()?, id)?;
    if entries.remove(id).is_none() && !stored {
        return Err(Problem::not_found(format!("no {what} {id:?}")));
    }
    Ok(StatusCode::NO_CONTENT)
}

/// A JSON body read as exchange formats are read (see [`crate::lenient`]): fields its type
/// does not have are ignored, and named in the answer's `warnings` (one per field name); a
/// body that is not JSON of the type is a 400 whose detail starts with `what`.
fn lenient_body<T: serde::de::DeserializeOwned + serde::Serialize>(
    body: &[u8],
    what: &str,
) -> Result<(T, Vec<String>), Problem> {
    let (value, ignored) = crate::lenient::from_json(body, false)
        .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("{what}: {e}")))?;
    Ok((value, ignored.warnings()))
}

/// `answer` with the `warnings` of [`lenient_body`] when there are any.
fn with_warnings(mut answer: serde_json::Value, warnings: Vec<String>) -> serde_json::Value {
    if !warnings.is_empty() {
        answer["warnings"] = serde_json::json!(warnings);
    }
    answer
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
    /// A robot carrying its own camera took a step.
    Onboard(onboard::OnboardPoseJson),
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
    live_stats: RwLock<LiveStats>,
    cameras: RwLock<Option<CameraArray>>,
    events: broadcast::Sender<ServerEvent>,
    robots: RwLock<BTreeMap<u32, std::collections::VecDeque<RobotStatus>>>,
    views: RwLock<Vec<Option<CameraView>>>,
    occupancy: RwLock<Option<(u64, pipeline::locate::FloorOccupancy)>>,
    manipulators: RwLock<manipulators::Manipulators>,
    /// Robots carrying their own camera (seed 000).
    onboard: RwLock<onboard::OnboardRobots>,
    /// Frames posted camera by camera, grouped into frame-sets (`POST /cameras/{id}/frames`).
    sync: Mutex<Option<FrameSynchroniser<DecodedFrame>>>,
    /// Per camera id, whose clock its posted timestamps are (`sender` or `arrival`).
    camera_clocks: RwLock<BTreeMap<String, String>>,
    /// The Foxglove context of `--foxglove` (its WebSocket server is its sink).
    viewer_context: Option<Arc<foxglove::Context>>,
    /// The channels of the configured cameras' space on it.
    viewer: RwLock<Option<Arc<crate::viewer::SceneChannels>>>,
    /// The manipulators' joints on it.
    viewer_joints: Option<crate::viewer::JointChannels>,
    /// The onboard robots' poses on it.
    viewer_onboard: Option<crate::viewer::OnboardChannels>,
    /// Page sessions and refused attempts.
    access: access::Access,
    /// The figures `/metrics` serves.
    metrics: metrics::Metrics,
    /// True once the server stops.
    stopping: tokio::sync::watch::Receiver<bool>,
}

/// A decoded frame: luminance, and the chromaticity of a colour frame.
type DecodedFrame = (LumaImage, Option<ispace_core::ChromaImage>);

/// A camera's latest live frame with its final regions, drawn on request.
#[derive(Clone)]
struct CameraView {
    timestamp_ns: u64,
    images: Arc<FrameSet>,
    camera: usize,
    labels: Option<image::GrayImage>,
    region_ids: Vec<u32>,
}

/// The live camera array and the cameras of it that send masks, not images.
#[derive(Debug, Clone)]
struct LiveCameras {
    cameras: CameraArray,
    mask_cameras: Vec<String>,
    /// The fastest camera's frame period (ns), when the array gives rates.
    period_ns: Option<u64>,
    /// Keys of the cameras' objects the `sensor.yaml` format does not have (ignored), each
    /// with the cameras that have it.
    ignored_keys: std::collections::BTreeMap<String, Vec<String>>,
}

impl LiveCameras {
    /// How the live tracker runs on these cameras.
    fn params(&self) -> LocateParams {
        let mut params = LocateParams::default();
        params.training.mask_cameras = self.mask_cameras.clone();
        params
    }
}

/// Work for the live worker, in arrival order.
enum LiveMessage {
    /// A new camera array: start over.
    Cameras(LiveCameras),
    /// A frame-set in the array's camera order, and when its POST arrived.
    FrameSet(FrameSet, std::time::Instant),
    /// The room is empty now: learn the background from this many frame-sets, then track.
    Background(usize),
}

/// A robot not updated for this long while its source went on is no longer listed (the
/// tracker drops a track after a second without a match).
const STALE_AFTER_NS: u64 = 1_000_000_000;

/// How far back each robot's states are kept for `/robots/{id}/trajectory` (ns): ten
/// minutes, so that a server running for weeks holds a bounded history (a whole run's
/// trajectory is a recording's job).
pub(crate) const HISTORY_NS: u64 = 600_000_000_000;

/// Most robots whose histories are kept; the one updated longest ago goes first.
const MAX_ROBOTS_KEPT: usize = 256;

impl AppState {
    /// Makes `live` the camera array: the table, a fresh synchroniser, and the live worker
    /// told to start over.
    fn set_cameras(&self, live: LiveCameras) {
        if let Ok(mut cameras) = self.cameras.write() {
            *cameras = Some(live.cameras.clone());
        }
        if let Some(context) = &self.viewer_context
            && let Ok(mut viewer) = self.viewer.write()
        {
            *viewer = Some(Arc::new(crate::viewer::SceneChannels::new(context, &live.cameras)));
        }
        if let Ok(mut sync) = self.sync.lock() {
            *sync = Some(FrameSynchroniser::new(
                live.cameras.len(),
                SyncParams { period_ns: live.period_ns, deadline: self.config.sync_deadline },
            ));
        }
        let _ = self.live.send(LiveMessage::Cameras(live));
    }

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
        self.publish_estimates(source, frame, Estimate::Measured);
    }

    /// Publishes a frame-set's robots; a measured state replaces the predicted one of the
    /// same frame-set in the robots' histories (the events keep both, in order).
    fn publish_estimates(&self, source: &str, frame: &TrajectoryFrameJson, estimate: Estimate) {
        let Ok(mut robots) = self.robots.write() else { return };
        for robot in &frame.robots {
            let mut status = robot_status(robot, frame.timestamp_ns, source);
            status.estimate = estimate;
            if !robots.contains_key(&robot.id) {
                // A new robot: those gone for longer than the history keeps go.
                robots.retain(|_, h| {
                    h.back().is_some_and(|last| last.timestamp_ns.saturating_add(HISTORY_NS) >= status.timestamp_ns)
                });
            }
            if !robots.contains_key(&robot.id) && robots.len() >= MAX_ROBOTS_KEPT {
                let oldest =
                    robots.iter().min_by_key(|(_, h)| h.back().map_or(0, |s| s.timestamp_ns)).map(|(id, _)| *id);
                if let Some(oldest) = oldest {
                    robots.remove(&oldest);
                }
            }
            let history = robots.entry(robot.id).or_default();
            if history.back().is_some_and(|last| last.timestamp_ns == status.timestamp_ns) {
                history.pop_back();
            }
            history.push_back(status.clone());
            while history.front().is_some_and(|s| s.timestamp_ns.saturating_add(HISTORY_NS) < status.timestamp_ns) {
                history.pop_front();
            }
            let _ = self.events.send(ServerEvent::Robot(status));
        }
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Opens the data directory, starts the worker (resuming queued and interrupted jobs) and
/// returns the router.
pub fn app(config: ServerConfig) -> Result<Router, ServeError> {
    app_with_viewer(config, None, tokio::sync::watch::channel(false).1)
}

/// [`app`] publishing the live space on `viewer_context` too (its sinks: the Foxglove
/// WebSocket server of [`serve_on`]).
/// `stopping` turns true when the server begins to stop: the event streams end then, so that
/// the graceful shutdown does not wait for subscribers that never leave.
fn app_with_viewer(
    config: ServerConfig,
    viewer_context: Option<Arc<foxglove::Context>>,
    stopping: tokio::sync::watch::Receiver<bool>,
) -> Result<Router, ServeError> {
    for dir in [config.data_dir.clone(), config.data_dir.join("jobs"), config.data_dir.join("uploads")] {
        std::fs::create_dir_all(&dir).map_err(|source| ServeError::Io { path: dir.clone(), source })?;
    }
    let store = Store::open(&config.data_dir.join("ispace.db"))?;
    let pending = store.requeue_interrupted()?;
    let live_cameras = store
        .cameras()?
        .and_then(|json| serde_json::from_str::<CamerasJson>(&json).ok())
        .and_then(|parsed| cameras::live_cameras(&parsed).ok());
    let arms = manipulators::load(store.manipulators()?);
    let onboard_robots = onboard::load(store.onboard()?);
    let (queue, jobs) = std::sync::mpsc::channel::<String>();
    let (live, live_messages) = std::sync::mpsc::channel::<LiveMessage>();
    let (events, _) = broadcast::channel(4096);
    let state = Arc::new(AppState {
        config,
        store: Mutex::new(store),
        queue,
        live,
        live_state: RwLock::new(None),
        live_stats: RwLock::new(LiveStats::default()),
        cameras: RwLock::new(None),
        events,
        robots: RwLock::new(BTreeMap::new()),
        views: RwLock::new(Vec::new()),
        occupancy: RwLock::new(None),
        manipulators: RwLock::new(arms),
        onboard: RwLock::new(onboard_robots),
        sync: Mutex::new(None),
        camera_clocks: RwLock::new(BTreeMap::new()),
        viewer_joints: viewer_context.as_ref().map(crate::viewer::JointChannels::new),
        viewer_onboard: viewer_context.as_ref().map(crate::viewer::OnboardChannels::new),
        viewer_context,
        viewer: RwLock::new(None),
        access: access::Access::default(),
        metrics: metrics::Metrics::default(),
        stopping,
    });
    for id in pending {
        let _ = state.queue.send(id);
    }
    if let Some(live) = live_cameras {
        state.set_cameras(live);
    }
    let sync_state = Arc::clone(&state);
    std::thread::Builder::new()
        .name("ispace-sync".into())
        .spawn(move || run_sync_deadlines(&sync_state))
        .map_err(|source| ServeError::Io { path: PathBuf::from("sync thread"), source })?;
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
    let (routes, document) = openapi::routes(limit);
    let document = Arc::new(serde_json::to_value(&document).unwrap_or_default());
    let routes = routes.route("/api/v1/openapi.json", get(move || async move { Json((*document).clone()) }));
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
        .merge(routes)
        .fallback(|| async { Problem::not_found("no such endpoint") })
        .route_layer(axum::middleware::from_fn(metrics::tag_route))
        .layer(axum::middleware::from_fn_with_state(Arc::clone(&state), guard))
        .layer(axum::middleware::from_fn_with_state(Arc::clone(&state), metrics::count_requests))
        .with_state(state)
}

/// The status page's files are embedded in the binary: no build step, nothing to install.
fn static_file(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

/// Credentials (see [`access`]), and the time limit on ordinary requests.
async fn guard(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    if let Err(problem) = access::check(&state, &request) {
        discard_rest(&mut request.into_body().into_data_stream()).await;
        return closing(problem);
    }
    let upload = is_upload(&request);
    // A declared length over the ordinary cap is refused here, where the body can still be
    // read out, rather than by the extractor, which leaves the client a broken pipe.
    let limit = state.config.body_limit_bytes as u64;
    if !upload && content_length(request.headers()).is_some_and(|length| length > limit) {
        discard_rest(&mut request.into_body().into_data_stream()).await;
        return closing(too_large(limit));
    }
    if unbounded(&request) {
        return next.run(request).await;
    }
    match tokio::time::timeout(state.config.request_timeout, next.run(request)).await {
        Ok(response) => response,
        Err(_) => Problem::new(StatusCode::SERVICE_UNAVAILABLE, "the request took too long").into_response(),
    }
}

/// A sequence upload: streamed to disk, with its own size limit.
fn is_upload(request: &Request) -> bool {
    request.uri().path().ends_with("/sequences") && request.method() == Method::POST
}

/// A request with no time limit (the event stream, an upload): not timed by the guard, nor
/// in the request-duration histogram.
fn unbounded(request: &Request) -> bool {
    request.uri().path().ends_with("/events") || is_upload(request)
}

/// `GET /health`'s answer.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
struct Health {
    /// Always `ok` when it answers.
    status: &'static str,
    /// The server's version.
    version: &'static str,
    /// Jobs queued or running.
    jobs_pending: usize,
}

#[utoipa::path(get, path = "/health", tag = "service", summary = "Liveness, version and pending jobs (no credential needed)",
    responses((status = 200, body = Health)))]
async fn health(State(state): State<Arc<AppState>>) -> Result<Json<Health>, Problem> {
    let jobs = state.lock_store()?.jobs()?;
    let jobs_pending = jobs.iter().filter(|j| matches!(j.state, JobState::Queued | JobState::Running)).count();
    Ok(Json(Health { status: "ok", version: env!("CARGO_PKG_VERSION"), jobs_pending }))
}

/// Binds and serves until Ctrl-C or SIGTERM. Prints the address it listens on (the port when `:0`).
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

/// Serves on a bound listener until Ctrl-C or SIGTERM (what systemd and Docker send),
/// printing its address first.
pub async fn serve_on(listener: tokio::net::TcpListener, config: ServerConfig) -> Result<(), ServeError> {
    serve_until(listener, config, stop_signal()).await
}

/// How long the requests in flight may take once the server stops.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Completes on Ctrl-C (SIGINT) or, on Unix, SIGTERM.
pub async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut terminate) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = terminate.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

/// [`serve_on`] until `shutdown` completes (then the requests in flight finish, the
/// Foxglove server stops and a recording is closed).
pub async fn serve_until(
    listener: tokio::net::TcpListener,
    config: ServerConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let local = listener.local_addr().map_err(|source| ServeError::Io { path: PathBuf::from("listener"), source })?;
    let config_foxglove = config.foxglove;
    let context = (config.foxglove.is_some() || config.record.is_some()).then(foxglove::Context::new);
    let foxglove = match (config.foxglove, &context) {
        (Some(address), Some(context)) => {
            let server = foxglove::WebSocketServer::new()
                .name("ispace")
                .context(context)
                .bind(address.ip().to_string(), address.port())
                .start()
                .await
                .map_err(|e| ServeError::Io {
                    path: PathBuf::from(format!("foxglove {address}")),
                    source: std::io::Error::other(e.to_string()),
                })?;
            if !address.ip().is_loopback() {
                tracing::warn!(%address, "the Foxglove server has no access control: anyone who reaches it sees the cameras");
            }
            Some(server)
        }
        _ => None,
    };
    let recording = match (&config.record, &context) {
        (Some(dir), Some(context)) => {
            std::fs::create_dir_all(dir).map_err(|source| ServeError::Io { path: dir.clone(), source })?;
            let path = dir.join(format!("live-{}.mcap", now_ns() / 1_000_000_000));
            let writer = context
                .mcap_writer()
                .create_new_buffered_file(&path)
                .map_err(|e| ServeError::Io { path: path.clone(), source: std::io::Error::other(e.to_string()) })?;
            tracing::info!(path = %path.display(), "recording the live channels");
            Some((path, writer))
        }
        _ => None,
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut stopped = stop_rx.clone();
    let data_dir = config.data_dir.clone();
    let app = app_with_viewer(config, context, stop_rx)?;
    println!("listening on http://{local}");
    tracing::info!(address = %local, data = %data_dir.display(), "listening");
    if let (Some(server), Some(address)) = (&foxglove, config_foxglove) {
        // On stderr: stdout's first line is the HTTP address, which scripts read.
        eprintln!("foxglove on ws://{}:{}", address.ip(), server.port());
    }
    let graceful = async move {
        shutdown.await;
        // The event streams end, then the requests in flight get SHUTDOWN_GRACE to finish.
        let _ = stop_tx.send(true);
    };
    let serving = axum::serve(listener, app.into_make_service_with_connect_info::<SocketAddr>())
        .with_graceful_shutdown(graceful)
        .into_future();
    tokio::pin!(serving);
    let served = tokio::select! {
        result = &mut serving => result,
        () = async {
            let _ = stopped.wait_for(|stopping| *stopping).await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        } => {
            tracing::warn!("requests still open {} s after the stop signal: closed", SHUTDOWN_GRACE.as_secs());
            Ok(())
        }
    }
    .map_err(|source| ServeError::Io { path: PathBuf::from(local.to_string()), source });
    if let Some(server) = foxglove {
        server.stop().wait().await;
    }
    if let Some((path, writer)) = recording
        && let Err(e) = writer.close()
    {
        tracing::warn!(path = %path.display(), "closing the recording: {e}");
    }
    served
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

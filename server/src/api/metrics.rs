//! `GET /metrics`: the server's figures in the OpenMetrics text format Prometheus scrapes.
//!
//! Two kinds of figures: those counted where they happen (HTTP requests, live frame-sets,
//! stage and latency histograms), held in [`Metrics`]'s registry; and those read off the
//! server's state at each scrape (jobs by state, per-camera frames from the synchroniser,
//! event-stream subscribers), written from a registry made for that scrape. Labels are
//! bounded: a route is its pattern (`/api/v1/robots/{id}`), never the raw path, so a client
//! cannot grow the label set.

use super::{AppState, Problem};
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::encoding::text::{encode_eof, encode_registry};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::{Family, MetricConstructor};
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Registry, Unit};
use std::sync::Arc;
use std::time::Duration;

/// A request's labels.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct HttpLabels {
    /// The route's pattern, or `other` for what no route matched or was refused before routing.
    route: String,
    method: String,
    status: u16,
}

/// A route's label.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    route: String,
}

/// A pipeline stage's label.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StageLabels {
    stage: &'static str,
}

/// How a live frame-set was located.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct LocatedLabels {
    /// `measured` (the greedy loop refined it) or `hull_only`.
    how: &'static str,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct CameraLabels {
    camera: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StateLabels {
    state: &'static str,
}

/// Histogram buckets from `start` seconds up by factors of two.
#[derive(Clone)]
struct Buckets {
    start_s: f64,
    count: u16,
}

impl MetricConstructor<Histogram> for Buckets {
    fn new_metric(&self) -> Histogram {
        Histogram::new(exponential_buckets(self.start_s, 2.0, self.count))
    }
}

/// The figures counted as they happen.
pub(crate) struct Metrics {
    registry: Registry,
    http_requests: Family<HttpLabels, Counter>,
    http_seconds: Family<RouteLabels, Histogram, Buckets>,
    framesets_received: Counter,
    framesets_located: Family<LocatedLabels, Counter>,
    stage_seconds: Family<StageLabels, Histogram, Buckets>,
    latency_seconds: Histogram,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("ispace");
        // 0.5 ms to 8 s: a health check to a sequence's upload.
        let http_seconds = Family::new_with_constructor(Buckets { start_s: 0.0005, count: 15 });
        // 0.25 ms to 4 s: a tracking step to a 16-camera hull stage on a slow machine.
        let stage_seconds = Family::new_with_constructor(Buckets { start_s: 0.00025, count: 15 });
        let latency_seconds = Histogram::new(exponential_buckets(0.005, 2.0, 11));
        let http_requests = Family::default();
        let framesets_received = Counter::default();
        let framesets_located = Family::default();
        registry.register("http_requests", "HTTP requests by route pattern, method and status", http_requests.clone());
        registry.register_with_unit(
            "http_request_duration",
            "HTTP request durations by route pattern (event streams and uploads excluded)",
            Unit::Seconds,
            http_seconds.clone(),
        );
        registry.register("live_framesets_received", "Live frame-sets received", framesets_received.clone());
        registry.register(
            "live_framesets_located",
            "Live frame-sets located: measured (refined by the greedy loop) or hull_only (no time for it)",
            framesets_located.clone(),
        );
        registry.register_with_unit(
            "stage_duration",
            "Wall time per live frame-set and stage: decode (per camera frame), hull, pyramids, greedy, tracking",
            Unit::Seconds,
            stage_seconds.clone(),
        );
        registry.register_with_unit(
            "live_latency",
            "Time from a live frame-set's arrival to its measured result",
            Unit::Seconds,
            latency_seconds.clone(),
        );
        Self {
            registry,
            http_requests,
            http_seconds,
            framesets_received,
            framesets_located,
            stage_seconds,
            latency_seconds,
        }
    }
}

impl Metrics {
    /// A live frame-set arrived.
    pub(crate) fn frameset_received(&self) {
        self.framesets_received.inc();
    }

    /// A live frame-set was located `latency_s` after it arrived, with these stage times.
    pub(crate) fn frameset_located(&self, latency_s: f64, refined: bool, times: &pipeline::locate::LocateTimes) {
        self.framesets_located
            .get_or_create(&LocatedLabels { how: if refined { "measured" } else { "hull_only" } })
            .inc();
        self.latency_seconds.observe(latency_s);
        for (stage, time) in
            [("hull", times.hull), ("pyramids", times.pyramids), ("greedy", times.greedy), ("tracking", times.tracking)]
        {
            self.stage(stage, time);
        }
    }

    /// A stage took `time`.
    pub(crate) fn stage(&self, stage: &'static str, time: Duration) {
        self.stage_seconds.get_or_create(&StageLabels { stage }).observe(time.as_secs_f64());
    }
}

/// Counts every request by route pattern, method and status, and times the short ones.
/// Outermost, so that refused requests count too.
pub(super) async fn count_requests(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let method = request.method().as_str().to_owned();
    let long = super::unbounded(&request);
    let started = std::time::Instant::now();
    let response = next.run(request).await;
    let route = response.extensions().get::<RoutePattern>().map_or("other", |r| r.0.as_str()).to_owned();
    let status = response.status().as_u16();
    tracing::debug!(route, method, status, elapsed_ms = started.elapsed().as_secs_f64() * 1e3, "request");
    if !long {
        state
            .metrics
            .http_seconds
            .get_or_create(&RouteLabels { route: route.clone() })
            .observe(started.elapsed().as_secs_f64());
    }
    state.metrics.http_requests.get_or_create(&HttpLabels { route, method, status }).inc();
    response
}

/// The matched route's pattern, carried from inside the router out to [`count_requests`].
#[derive(Clone)]
struct RoutePattern(String);

/// Inside the router (a route layer): tags the response with its route's pattern.
pub(super) async fn tag_route(request: Request, next: Next) -> Response {
    let pattern = request.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned());
    let mut response = next.run(request).await;
    if let Some(pattern) = pattern {
        response.extensions_mut().insert(RoutePattern(pattern));
    }
    response
}

/// `GET /metrics`.
#[utoipa::path(get, path = "/metrics", tag = "service", summary = "The server's figures for Prometheus (OpenMetrics text)",
    responses((status = 200, content_type = "application/openmetrics-text; version=1.0.0; charset=utf-8", body = String)))]
pub(super) async fn get_metrics(State(state): State<Arc<AppState>>) -> Result<Response, Problem> {
    let snapshot = snapshot(&state)?;
    let mut text = String::new();
    let written = encode_registry(&mut text, &state.metrics.registry)
        .and_then(|()| encode_registry(&mut text, &snapshot))
        .and_then(|()| encode_eof(&mut text));
    written.map_err(Problem::internal)?;
    let mut response = text.into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/openmetrics-text; version=1.0.0; charset=utf-8"),
    );
    Ok(response)
}

/// The figures read off the server's state now.
fn snapshot(state: &AppState) -> Result<Registry, Problem> {
    let mut registry = Registry::with_prefix("ispace");
    let jobs = Family::<StateLabels, Gauge>::default();
    for state_name in ["queued", "running", "done", "failed"] {
        jobs.get_or_create(&StateLabels { state: state_name }).set(0);
    }
    for job in state.lock_store()?.jobs()? {
        jobs.get_or_create(&StateLabels { state: job.state.as_str() }).inc();
    }
    registry.register("jobs", "Sequence jobs by state", jobs);
    let subscribers = Gauge::<i64>::default();
    // The event streams are the broadcast's only receivers.
    subscribers.set(i64::try_from(state.events.receiver_count()).unwrap_or(i64::MAX));
    registry.register("event_subscribers", "Clients following /events", subscribers);
    let frames = Family::<CameraLabels, Counter>::default();
    let late = Family::<CameraLabels, Counter>::default();
    let missing = Family::<CameraLabels, Counter>::default();
    let rate = Family::<CameraLabels, Gauge<f64, std::sync::atomic::AtomicU64>>::default();
    let ids: Vec<String> =
        state.cameras.read().ok().and_then(|c| c.as_ref().map(|c| c.ids().to_vec())).unwrap_or_default();
    if let Ok(sync) = state.sync.lock()
        && let Some(sync) = sync.as_ref()
    {
        for (stats, id) in sync.camera_stats().iter().zip(&ids) {
            let camera = CameraLabels { camera: id.clone() };
            frames.get_or_create(&camera).inc_by(stats.received);
            late.get_or_create(&camera).inc_by(stats.late);
            missing.get_or_create(&camera).inc_by(stats.missing);
            rate.get_or_create(&camera).set(stats.arrival_hz.unwrap_or(0.0));
        }
    }
    registry.register("camera_frames", "Frames posted camera by camera since the cameras were set", frames);
    registry.register("camera_frames_late", "Frames that came after their frame-set had gone (dropped)", late);
    registry.register("camera_frames_missing", "Frame-sets released without this camera's frame", missing);
    registry.register_with_unit(
        "camera_frame_rate",
        "Each camera's recent arrival rate",
        Unit::Other("hertz".into()),
        rate,
    );
    Ok(registry)
}

//! The live path: `/framesets`, `/background`, `/live`, `/occupancy`, and the worker thread
//! that runs the live tracker on the frame-sets in arrival order.

use super::*;
use pipeline::locate::Budget;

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

impl AppState {
    /// One located frame-set on the Foxglove channels (with `--foxglove`): the cameras, the
    /// robots, the occupancy, and the images a viewer subscribed to (drawn as `latest.jpg`
    /// draws them; encoding costs a few ms per camera, so only those).
    fn publish_viewer(&self, result: &pipeline::live::LiveResult, located: &TrajectoryFrameJson) {
        let Some(viewer) = self.viewer.read().ok().and_then(|v| v.clone()) else { return };
        let timestamp_ns = result.frame.timestamp_ns;
        viewer.log_cameras(timestamp_ns);
        viewer.log_robots(timestamp_ns, &located.robots);
        viewer.log_occupancy(timestamp_ns, &result.frame.floor);
        let views = self.views.read().map(|v| v.clone()).unwrap_or_default();
        for (c, view) in views.iter().enumerate() {
            if let Some(view) = view.as_ref().filter(|v| v.timestamp_ns == timestamp_ns && viewer.wants_image(c))
                && let Ok(jpeg) = cameras::draw_view(view)
            {
                viewer.log_image(c, timestamp_ns, &jpeg);
            }
        }
    }
}

/// Frame-sets over which the live figures are taken (20 s at 15 Hz).
const STATS_WINDOW: usize = 300;

/// What the live path did lately, for `GET /live` and the page.
#[derive(Debug, Clone, Default)]
pub(super) struct LiveStats {
    /// Arrival times of the last frame-sets.
    arrivals: std::collections::VecDeque<std::time::Instant>,
    /// Per located frame-set of the window: seconds from its POST to its result, and
    /// whether the greedy loop refined it.
    results: std::collections::VecDeque<(f64, bool)>,
    /// Frame-sets received since the cameras were set.
    pub(super) received: u64,
    /// Frame-sets located.
    pub(super) located: u64,
    /// Of those, located by their hulls only (no time for the greedy loop).
    pub(super) hull_only: u64,
}

impl LiveStats {
    fn arrived(&mut self, at: std::time::Instant) {
        self.received += 1;
        self.arrivals.push_back(at);
        if self.arrivals.len() > STATS_WINDOW {
            self.arrivals.pop_front();
        }
    }

    fn located(&mut self, latency_s: f64, refined: bool) {
        self.located += 1;
        self.hull_only += u64::from(!refined);
        self.results.push_back((latency_s, refined));
        if self.results.len() > STATS_WINDOW {
            self.results.pop_front();
        }
    }

    /// The frame period of the feed, from the median gap of the recent arrivals.
    fn period_s(&self) -> Option<f64> {
        let mut gaps: Vec<f64> = self
            .arrivals
            .iter()
            .zip(self.arrivals.iter().skip(1))
            .map(|(a, b)| b.saturating_duration_since(*a).as_secs_f64())
            .collect();
        if gaps.len() < 2 {
            return None;
        }
        gaps.sort_by(f64::total_cmp);
        Some(gaps[gaps.len() / 2]).filter(|p| *p > 0.0)
    }

    /// The figures as `GET /live` serves them.
    pub(super) fn to_json(&self) -> serde_json::Value {
        let rate = |times: &std::collections::VecDeque<std::time::Instant>| match (times.front(), times.back()) {
            (Some(a), Some(b)) if times.len() > 1 => {
                (times.len() - 1) as f64 / b.saturating_duration_since(*a).as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        };
        let mut latencies: Vec<f64> = self.results.iter().map(|(l, _)| *l).collect();
        latencies.sort_by(f64::total_cmp);
        let at = |q: f64| {
            (!latencies.is_empty()).then(|| latencies[((latencies.len() - 1) as f64 * q).round() as usize] * 1e3)
        };
        let refined = self.results.iter().filter(|(_, r)| *r).count();
        serde_json::json!({
            "received": self.received,
            "located": self.located,
            "hull_only": self.hull_only,
            "skipped": self.received.saturating_sub(self.located),
            "arrival_hz": rate(&self.arrivals),
            "refined_fraction": if self.results.is_empty() { serde_json::Value::Null } else { serde_json::json!(refined as f64 / self.results.len() as f64) },
            "latency_ms": {"p50": at(0.5), "p95": at(0.95), "max": at(1.0)},
        })
    }
}

/// The live worker: every frame-set, in arrival order, through the live tracker. None is
/// skipped: when frame-sets wait (the feed is faster than the greedy loop), the pair gets
/// no greedy loop and the frame-set is located by its hull and the tracker
/// ([`Budget::HullOnly`]); otherwise the loop may run until the next frame-set is due
/// ([`Budget::Until`], from the measured arrival rate), so a slow machine degrades the
/// refinement, not the frame-sets reported or the tracks.
pub(super) fn run_live(state: &AppState, messages: &std::sync::mpsc::Receiver<LiveMessage>) {
    let mut tracker: Option<LiveTracker> = None;
    // How the tracker runs on the current cameras (which of them send masks).
    let mut params = LocateParams::default();
    let mut waiting: std::collections::VecDeque<LiveMessage> = std::collections::VecDeque::new();
    // When each waiting or unanswered frame-set's POST arrived, by timestamp.
    let mut arrived_at: BTreeMap<u64, std::time::Instant> = BTreeMap::new();
    let arrive = |message: LiveMessage,
                  waiting: &mut std::collections::VecDeque<LiveMessage>,
                  arrived_at: &mut BTreeMap<u64, std::time::Instant>| {
        if let LiveMessage::FrameSet(set, at) = &message {
            arrived_at.insert(set.timestamp_ns, *at);
            if let Ok(mut stats) = state.live_stats.write() {
                stats.arrived(*at);
            }
            state.metrics.frameset_received();
        }
        waiting.push_back(message);
    };
    loop {
        if waiting.is_empty() {
            let Ok(message) = messages.recv() else { return };
            arrive(message, &mut waiting, &mut arrived_at);
        }
        // What else has arrived meanwhile tells how far behind the feed this worker is.
        while let Ok(next) = messages.try_recv() {
            arrive(next, &mut waiting, &mut arrived_at);
        }
        let Some(message) = waiting.pop_front() else { continue };
        match message {
            LiveMessage::Cameras(cameras) => {
                params = cameras.params();
                tracker = Some(LiveTracker::new(cameras.cameras, params.clone()));
                if let Ok(mut stats) = state.live_stats.write() {
                    *stats = LiveStats::default();
                }
            }
            LiveMessage::Background(frame_sets) => {
                if let Some(live) = &tracker {
                    tracker =
                        Some(LiveTracker::learning_empty_room(live.cameras().clone(), params.clone(), frame_sets));
                }
            }
            LiveMessage::FrameSet(set, received) => {
                let Some(live) = tracker.as_mut() else { continue };
                let behind = waiting.iter().any(|m| matches!(m, LiveMessage::FrameSet(..)));
                let period = state.live_stats.read().ok().and_then(|s| s.period_s());
                let budget = match period {
                    _ if behind => Budget::HullOnly,
                    // The next frame-set is due a period after this one arrived; leave a
                    // tenth of it for tracking and publishing.
                    Some(p) => Budget::Until(received + std::time::Duration::from_secs_f64(0.9 * p)),
                    None => Budget::Full,
                };
                let pushed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| live.push_budgeted(set, budget)));
                match pushed {
                    Err(panic) => {
                        // A frame-set that crashes the pipeline costs the tracks, not the
                        // server: start over with the same cameras.
                        tracing::error!("live tracking crashed, starting over: {}", panic_message(&*panic));
                        tracker = Some(LiveTracker::new(live.cameras().clone(), params.clone()));
                    }
                    Ok(Ok(results)) => {
                        let count = results.len();
                        for (k, result) in results.into_iter().enumerate() {
                            if let Some((timestamp_ns, first)) = &result.first_frames {
                                let late = crate::offline::trajectory_frame_json(*timestamp_ns, first, &[]);
                                state.publish_robots("live", &late);
                            }
                            let located = crate::offline::located_json(&result.frame);
                            state.publish_robots("live", &located);
                            state.publish_views(&result);
                            state.publish_viewer(&result, &located);
                            // The newest frame-set's early estimates (of a burst, only the last
                            // result's are news).
                            if k + 1 == count
                                && let Some((timestamp_ns, predicted)) = &result.preview
                            {
                                let early = crate::offline::trajectory_frame_json(*timestamp_ns, predicted, &[]);
                                state.publish_estimates("live", &early, Estimate::Predicted);
                            }
                            let received = arrived_at.get(&result.frame.timestamp_ns).copied();
                            if let Ok(mut stats) = state.live_stats.write() {
                                let latency = received.map_or(0.0, |r| r.elapsed().as_secs_f64());
                                stats.located(latency, result.frame.greedy.is_some());
                                state.metrics.frameset_located(
                                    latency,
                                    result.frame.greedy.is_some(),
                                    &result.frame.times,
                                );
                            }
                        }
                    }
                    Ok(Err(e)) => {
                        // Training failed (for instance a camera never sent a frame): start over.
                        tracing::warn!("live tracking starts over: {e}");
                        tracker = Some(LiveTracker::new(live.cameras().clone(), params.clone()));
                    }
                }
            }
        }
        // A frame-set's result comes with the next one's (or the training's end): keep the
        // arrival times that may still be asked for.
        while arrived_at.len() > STATS_WINDOW {
            arrived_at.pop_first();
        }
        if let Ok(mut s) = state.live_state.write() {
            *s = tracker.as_ref().map(LiveTracker::state);
        }
    }
}

/// `POST /background`'s optional body.
#[derive(Debug, Default, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct BackgroundRequest {
    /// Frame-sets of the empty room to learn from.
    frame_sets: Option<usize>,
}

/// Most frame-sets `POST /background` may ask for (a minute at 15 Hz): the training keeps
/// them all in memory.
pub(super) const MAX_BACKGROUND_FRAME_SETS: usize = 900;

#[utoipa::path(post, path = "/background", tag = "live",
    summary = "The room is empty now: learn the background from the next frame-sets, then track",
    request_body(content = Option<BackgroundRequest>, description = "Optional; `frame_sets` 2 to 900 (default 15)"),
    responses((status = 202, body = serde_json::Value), (status = 400, body = ProblemJson), (status = 409, body = ProblemJson)))]
pub(super) async fn post_background(
    State(state): State<Arc<AppState>>,
    body: axum::body::Bytes,
) -> Result<Response, Problem> {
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

#[utoipa::path(get, path = "/live", tag = "live",
    summary = "The live path: training or tracking, frame-sets received and located, latency, per-camera sync",
    responses((status = 200, body = serde_json::Value)))]
pub(super) async fn get_live(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, Problem> {
    let live = *state.live_state.read().map_err(|_| Problem::internal("live state poisoned"))?;
    let mut body = match live {
        Some(s) => serde_json::to_value(s).map_err(Problem::internal)?,
        None => serde_json::json!({"state": "no cameras"}),
    };
    body["stats"] = state.live_stats.read().map_err(|_| Problem::internal("live stats poisoned"))?.to_json();
    if let Some(sync) = sync_json(&state) {
        body["sync"] = sync;
    }
    Ok(Json(body))
}

/// A live frame-set: multipart, one image part per camera named by its id, and a
/// `timestamp_ns` field. Cameras without a part are missing from the frame-set.
#[utoipa::path(post, path = "/framesets", tag = "live",
    summary = "A live frame-set: multipart, one PNG or JPEG part per camera named by its id, and a timestamp_ns field",
    request_body(content = Vec<u8>, content_type = "multipart/form-data"),
    responses((status = 202, body = serde_json::Value, description = "`{timestamp_ns, cameras}`"),
        (status = 400, body = ProblemJson), (status = 409, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn post_frameset(
    State(state): State<Arc<AppState>>,
    mut multipart: axum::extract::Multipart,
) -> Result<Response, Problem> {
    let received_at = std::time::Instant::now();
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
    let decoding_state = Arc::clone(&state);
    type Decoded = (Vec<Option<LumaImage>>, Vec<Option<ispace_core::ChromaImage>>);
    let (images, chroma) = tokio::task::spawn_blocking(move || -> Result<Decoded, Problem> {
        let mut images: Vec<Option<LumaImage>> = vec![None; decoding_cameras.len()];
        let mut chroma = vec![None; decoding_cameras.len()];
        for (index, data) in parts {
            let started = std::time::Instant::now();
            let (image, colour) = decode_camera_frame(&decoding_cameras, index, &data)?;
            decoding_state.metrics.stage("decode", started.elapsed());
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
        .send(LiveMessage::FrameSet(FrameSet { timestamp_ns, images, chroma }, received_at))
        .map_err(|_| Problem::internal("the live worker has stopped"))?;
    Ok((StatusCode::ACCEPTED, Json(body)).into_response())
}

/// Decodes camera `index`'s image, refusing a corrupt one or one whose size is not the
/// camera's.
fn decode_camera_frame(cameras: &CameraArray, index: usize, data: &[u8]) -> Result<DecodedFrame, Problem> {
    let id = &cameras.ids()[index];
    let r = cameras.cameras()[index].resolution();
    let refuse = |detail: String| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("camera {id}: {detail}"));
    let check = |(w, h): (u32, u32)| {
        if (w, h) == (r.width, r.height) {
            Ok(())
        } else {
            Err(refuse(format!("image is {w}x{h}, the camera is {}x{}", r.width, r.height)))
        }
    };
    // The header first: a frame of another size is refused before it is decoded (and
    // before anything is allocated for the size it claims).
    check(formats::frame_dimensions(data).map_err(&refuse)?)?;
    let (image, colour) = formats::decode_frame(data).map_err(&refuse)?;
    check(image.dimensions())?;
    Ok((image, colour))
}

/// `POST /cameras/{id}/frames`' query.
#[derive(Debug, Default, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub(super) struct FrameQuery {
    /// The frame's capture time (ns); or the `X-Timestamp-Ns` header, or a multipart field.
    timestamp_ns: Option<u64>,
    /// Whose clock the timestamp is: `sender` (the camera's own, the default), `rtcp` (the
    /// camera's wall clock from its RTCP sender reports), `pipeline` (a GStreamer pipeline's
    /// buffer times moved to the sender's wall clock) or `arrival` (when the frame reached
    /// the sender, for streams that carry no capture time).
    clock: Option<String>,
    /// The image's colour was coded coarser than its brightness before it became these bytes
    /// (a video frame's 4:2:0 chroma sent as raw pixels); JPEG says so itself.
    coarse_colour: Option<bool>,
}

/// One camera's frame: the image as the body (`image/jpeg`, `image/png`) with its capture
/// time in `?timestamp_ns=` or the `X-Timestamp-Ns` header, or a multipart body with an
/// `image` part and a `timestamp_ns` field. The server groups the cameras' frames into
/// frame-sets ([`FrameSynchroniser`]) and hands each to the live path when no more frames
/// can join it.
#[utoipa::path(post, path = "/cameras/{id}/frames", tag = "live",
    summary = "One camera's live frame (the image as the body, or multipart); the server groups frames into frame-sets",
    params(("id" = String, Path, description = "The camera's id"), FrameQuery,
        ("X-Timestamp-Ns" = Option<u64>, Header, description = "The capture time (ns), instead of ?timestamp_ns=")),
    request_body(content = Vec<u8>, content_type = "image/jpeg"),
    responses((status = 202, body = serde_json::Value), (status = 400, body = ProblemJson), (status = 404, body = ProblemJson),
        (status = 409, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn post_camera_frame(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<FrameQuery>,
    request: Request,
) -> Result<Response, Problem> {
    use axum::extract::FromRequest;
    let wall_ns = now_ns();
    let header_time = request.headers().get("x-timestamp-ns").and_then(|v| v.to_str().ok()).map(str::to_owned);
    let multipart = request
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|t| t.starts_with("multipart/form-data"));
    let parse_time = |text: &str| {
        text.trim()
            .parse::<u64>()
            .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("timestamp_ns {text:?}: {e}")))
    };
    let clock = query.clock.unwrap_or_else(|| "sender".to_owned());
    if !matches!(clock.as_str(), "sender" | "rtcp" | "pipeline" | "arrival") {
        return Err(Problem::new(
            StatusCode::BAD_REQUEST,
            format!("clock {clock:?}: sender, rtcp, pipeline or arrival"),
        ));
    }
    let mut timestamp_ns = query.timestamp_ns;
    if let Some(text) = &header_time {
        timestamp_ns = Some(parse_time(text)?);
    }
    // The whole body is read before anything is refused (see `post_frameset`).
    let data = if multipart {
        let mut form = axum::extract::Multipart::from_request(request, &())
            .await
            .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("multipart: {e}")))?;
        let mut image = None;
        while let Some(field) =
            form.next_field().await.map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("multipart: {e}")))?
        {
            let name = field.name().unwrap_or_default().to_owned();
            let bytes = field
                .bytes()
                .await
                .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("part {name:?}: {e}")))?;
            match name.as_str() {
                "timestamp_ns" => timestamp_ns = Some(parse_time(std::str::from_utf8(&bytes).unwrap_or_default())?),
                "image" => image = Some(bytes),
                other => {
                    return Err(Problem::new(
                        StatusCode::BAD_REQUEST,
                        format!("unknown part {other:?}: a frame has an `image` part and a `timestamp_ns` field"),
                    ));
                }
            }
        }
        image.ok_or_else(|| Problem::new(StatusCode::BAD_REQUEST, "the multipart body has no `image` part"))?
    } else {
        axum::body::Bytes::from_request(request, &())
            .await
            .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("body: {e}")))?
    };
    let timestamp_ns = timestamp_ns.ok_or_else(|| {
        Problem::new(StatusCode::BAD_REQUEST, "the frame has no timestamp_ns (query, X-Timestamp-Ns header or field)")
    })?;
    if data.is_empty() {
        return Err(Problem::new(StatusCode::BAD_REQUEST, "the frame has no image"));
    }
    let cameras =
        state.cameras.read().map_err(|_| Problem::internal("camera table poisoned"))?.clone().ok_or_else(|| {
            Problem::new(StatusCode::CONFLICT, "no camera array configured: PUT /api/v1/cameras first")
        })?;
    let index = cameras
        .index_of(&id)
        .ok_or_else(|| Problem::not_found(format!("no camera {id:?} in the array ({})", cameras.ids().join(", "))))?;
    let decoding = cameras.clone();
    let coarse_colour = query.coarse_colour.unwrap_or(false);
    let decoding_state = Arc::clone(&state);
    let (luma, colour) = tokio::task::spawn_blocking(move || {
        let started = std::time::Instant::now();
        let decoded = decode_camera_frame(&decoding, index, &data);
        decoding_state.metrics.stage("decode", started.elapsed());
        decoded
    })
    .await
    .map_err(Problem::internal)??;
    let frame = (luma, if coarse_colour { colour.map(ispace_core::ChromaImage::with_coarse_colour) } else { colour });
    // A frame counts as arrived once it is decoded: a frame-set's deadline for its missing
    // cameras starts when its first frame is ready, so cameras whose frames came together
    // but decoded one after another on a busy server are not late. (The clock offset keeps
    // the request's wall time.)
    let arrived = std::time::Instant::now();
    let (pushed, released) = {
        let mut sync = state.sync.lock().map_err(|_| Problem::internal("synchroniser poisoned"))?;
        let sync = sync.as_mut().ok_or_else(|| Problem::internal("no synchroniser for the camera array"))?;
        sync.push(index, timestamp_ns, frame, arrived, wall_ns)
            .map_err(|e| Problem::new(StatusCode::CONFLICT, format!("camera {id}: {e}")))?
    };
    let released_ns = send_synced(&state, released);
    if let Ok(mut clocks) = state.camera_clocks.write()
        && clocks.get(&id) != Some(&clock)
    {
        clocks.insert(id.clone(), clock);
    }
    let body = serde_json::json!({
        "camera": id,
        "timestamp_ns": timestamp_ns,
        "late": pushed == ispace_core::sync::Pushed::Late,
        "released": released_ns,
    });
    Ok((StatusCode::ACCEPTED, Json(body)).into_response())
}

/// Hands released frame-sets to the live worker; returns their timestamps.
fn send_synced(state: &AppState, released: Vec<ispace_core::sync::SyncedFrameSet<DecodedFrame>>) -> Vec<u64> {
    let mut out = Vec::with_capacity(released.len());
    for set in released {
        out.push(set.timestamp_ns);
        let (mut images, mut chroma) = (Vec::with_capacity(set.frames.len()), Vec::with_capacity(set.frames.len()));
        for frame in set.frames {
            let (luma, colour) = frame.map_or((None, None), |(_, (luma, colour))| (Some(luma), colour));
            images.push(luma);
            chroma.push(colour);
        }
        let frame_set = FrameSet { timestamp_ns: set.timestamp_ns, images, chroma };
        let _ = state.live.send(LiveMessage::FrameSet(frame_set, std::time::Instant::now()));
    }
    out
}

/// The synchroniser's deadlines: frame-sets whose missing cameras are past waiting for go to
/// the live worker without them. Runs for the server's life.
pub(super) fn run_sync_deadlines(state: &AppState) {
    loop {
        let (released, next) = match state.sync.lock() {
            Ok(mut guard) => match guard.as_mut() {
                Some(sync) => {
                    let now = std::time::Instant::now();
                    (sync.poll(now), sync.next_deadline())
                }
                None => (Vec::new(), None),
            },
            Err(_) => return,
        };
        send_synced(state, released);
        let now = std::time::Instant::now();
        let wait = next.map_or(Duration::from_millis(20), |at| at.saturating_duration_since(now));
        std::thread::sleep(wait.clamp(Duration::from_millis(1), Duration::from_millis(20)));
    }
}

/// The synchroniser's figures for `GET /live`: its period, tolerance and deadline, the
/// timestamp spread within frame-sets and per camera its arrival rate, clock offset, late
/// and missing frames; `None` before any camera posted a frame of its own.
fn sync_json(state: &AppState) -> Option<serde_json::Value> {
    let guard = state.sync.lock().ok()?;
    let sync = guard.as_ref()?;
    let stats = sync.camera_stats();
    if stats.iter().all(|s| s.received == 0) {
        return None;
    }
    let ids: Vec<String> =
        state.cameras.read().ok().and_then(|c| c.as_ref().map(|c| c.ids().to_vec())).unwrap_or_default();
    let clocks = state.camera_clocks.read().ok()?;
    let cameras: serde_json::Map<String, serde_json::Value> = stats
        .iter()
        .zip(&ids)
        .map(|(s, id)| {
            (
                id.clone(),
                serde_json::json!({
                    "received": s.received,
                    "late": s.late,
                    "missing": s.missing,
                    "arrival_hz": s.arrival_hz,
                    "clock_offset_ms": s.clock_offset_ms,
                    "period_ms": s.period_ms,
                    "timestamps": clocks.get(id).map_or("sender", String::as_str),
                }),
            )
        })
        .collect();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let spread =
        sync.spread_ns().map(|(p50, max)| serde_json::json!({"p50": p50 as f64 / 1e6, "max": max as f64 / 1e6}));
    Some(serde_json::json!({
        "period_ms": sync.period_ns() as f64 / 1e6,
        "tolerance_ms": sync.tolerance_ns() as f64 / 1e6,
        "deadline_ms": ms(sync.deadline()),
        "pending": sync.pending(),
        "spread_ms": spread,
        "cameras": cameras,
    }))
}

#[utoipa::path(get, path = "/occupancy", tag = "live", summary = "The latest live frame-set's floor occupancy",
    responses((status = 200, body = serde_json::Value), (status = 404, body = ProblemJson)))]
pub(super) async fn get_occupancy(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, Problem> {
    let occupancy = state.occupancy.read().map_err(|_| Problem::internal("occupancy poisoned"))?;
    let (timestamp_ns, floor) =
        occupancy.as_ref().ok_or_else(|| Problem::not_found("no live frame-set processed yet"))?;
    let mut value = serde_json::to_value(floor).map_err(Problem::internal)?;
    value["timestamp_ns"] = serde_json::json!(timestamp_ns);
    Ok(Json(value))
}

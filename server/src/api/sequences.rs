//! `/sequences`: recordings posted as jobs (streamed to disk, extracted safely, queued), the
//! job worker that runs the offline driver on them, their trajectories.

use super::*;

#[utoipa::path(get, path = "/sequences", tag = "jobs", summary = "Every posted recording's job",
    responses((status = 200, body = Vec<JobRecord>)))]
pub(super) async fn list_sequences(State(state): State<Arc<AppState>>) -> Result<Json<Vec<JobRecord>>, Problem> {
    Ok(Json(state.lock_store()?.jobs()?))
}

#[utoipa::path(get, path = "/sequences/{id}", tag = "jobs", summary = "One job: state, progress, result summary",
    params(("id" = String, Path, description = "The job's id")),
    responses((status = 200, body = JobRecord), (status = 404, body = ProblemJson)))]
pub(super) async fn get_sequence(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<JobRecord>, Problem> {
    state.lock_store()?.job(&id)?.map(Json).ok_or_else(|| Problem::not_found(format!("no sequence {id:?}")))
}

/// `?format=json|csv|tum` and, for TUM (one robot per file), `&robot=ID`.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub(super) struct TrajectoryQuery {
    /// `json` (default), `csv` or `tum`.
    format: Option<String>,
    /// For `tum`: the robot (a TUM file holds one).
    robot: Option<u32>,
}

#[utoipa::path(get, path = "/sequences/{id}/trajectory", tag = "jobs",
    summary = "A done job's trajectory, tracks smoothed over the recording",
    params(("id" = String, Path, description = "The job's id"), TrajectoryQuery),
    responses((status = 200, body = formats::json::TrajectoryJson, description = "JSON; text/csv or TUM text with ?format="),
        (status = 400, body = ProblemJson), (status = 404, body = ProblemJson), (status = 409, body = ProblemJson, description = "Not done yet")))]
pub(super) async fn get_trajectory(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    Query(query): Query<TrajectoryQuery>,
) -> Result<Response, Problem> {
    let store = state.lock_store()?;
    let job = store.job(&id)?.ok_or_else(|| Problem::not_found(format!("no sequence {id:?}")))?;
    let Some(json) = store.trajectory(&id)? else {
        return Err(Problem::new(StatusCode::CONFLICT, format!("sequence {id:?} is {:?}, not done", job.state)));
    };
    drop(store);
    let parsed = || {
        serde_json::from_str::<TrajectoryJson>(&json)
            .map_err(|e| Problem::internal(format!("the stored trajectory of {id:?}: {e}")))
    };
    match query.format.as_deref().unwrap_or("json") {
        "json" => Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response()),
        "csv" => {
            let csv = formats::trajectory_files::trajectory_csv(&parsed()?);
            Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], csv).into_response())
        }
        "tum" => {
            let trajectory = parsed()?;
            let ids = formats::trajectory_files::robot_ids(&trajectory);
            let listed = || ids.iter().map(u32::to_string).collect::<Vec<_>>().join(", ");
            let robot = query.robot.ok_or_else(|| {
                Problem::new(
                    StatusCode::BAD_REQUEST,
                    format!("TUM holds one robot: add &robot=ID (robots: {})", listed()),
                )
            })?;
            if !ids.contains(&robot) {
                return Err(Problem::not_found(format!("no robot {robot} in sequence {id:?} (robots: {})", listed())));
            }
            let tum = formats::trajectory_files::tum(&trajectory, robot);
            Ok(([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], tum).into_response())
        }
        other => Err(Problem::new(StatusCode::BAD_REQUEST, format!("format {other:?}: json, csv or tum"))),
    }
}

#[utoipa::path(delete, path = "/sequences/{id}", tag = "jobs", summary = "Delete a job, its files and trajectory",
    params(("id" = String, Path, description = "The job's id")),
    responses((status = 204), (status = 404, body = ProblemJson), (status = 409, body = ProblemJson, description = "It is running")))]
pub(super) async fn delete_sequence(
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
pub(super) fn new_job_id() -> String {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("{:x}-{:x}-{n}", now_ns(), std::process::id())
}

/// How much of a refused request's body the server still reads, and for how long.
pub(super) const LINGER_BYTES: u64 = 256 << 20;

pub(super) const LINGER_TIME: Duration = Duration::from_secs(20);

/// Reads and discards the rest of a refused request's body (up to [`LINGER_BYTES`] or
/// [`LINGER_TIME`]). A client such as ureq sends its whole body before it reads the answer;
/// closing on it mid-upload gives it a broken pipe instead of the 413 or 401 (the "lingering
/// close" of nginx).
pub(super) async fn discard_rest(stream: &mut axum::body::BodyDataStream) {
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
pub(super) fn closing(problem: Problem) -> Response {
    let mut response = problem.into_response();
    response.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

pub(super) fn content_length(headers: &HeaderMap) -> Option<u64> {
    headers.get(header::CONTENT_LENGTH)?.to_str().ok()?.parse().ok()
}

pub(super) fn too_large(limit: u64) -> Problem {
    Problem::new(StatusCode::PAYLOAD_TOO_LARGE, format!("the body is larger than {limit} bytes"))
}

/// `POST /sequences`'s query.
#[derive(Debug, Default, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct SequenceQuery {
    /// What the frames are: `frames` (camera images, the default) or `masks` (binary
    /// silhouettes from another segmenter).
    input: Option<String>,
    /// The recording shows the empty room up to this time (ns): learn the background there.
    empty_until_ns: Option<u64>,
    /// The archive's top-level folder that holds an empty-room clip (the same cameras) to
    /// learn the background from; the sequence is the other folder.
    background: Option<String>,
}

impl SequenceQuery {
    /// The job's options, or why the query cannot be run.
    fn options(self) -> Result<crate::store::JobOptions, String> {
        let input = self.input.unwrap_or_else(|| "frames".to_owned());
        if input != "frames" && input != "masks" {
            return Err(format!("input {input:?}: frames (camera images) or masks (binary silhouettes)"));
        }
        if input == "masks" && (self.empty_until_ns.is_some() || self.background.is_some()) {
            return Err("masks are silhouettes already: no background is learnt (drop empty_until_ns and background)"
                .to_owned());
        }
        if self.empty_until_ns.is_some() && self.background.is_some() {
            return Err("the background comes from the empty start or from a clip, not both".to_owned());
        }
        if let Some(folder) = &self.background
            && !crate::archive::is_folder_name(folder)
        {
            return Err(format!("background {folder:?}: the name of one top-level folder of the archive"));
        }
        Ok(crate::store::JobOptions { input, empty_until_ns: self.empty_until_ns, background: self.background })
    }
}

#[utoipa::path(post, path = "/sequences", tag = "jobs",
    summary = "A recording as a job: a tar (or tar.gz) of an ASL folder, or a ROS 2 MCAP recording",
    params(SequenceQuery),
    request_body(content = Vec<u8>, content_type = "application/x-tar", description = "Streamed to disk, never held in memory"),
    responses((status = 202, body = serde_json::Value, description = "Queued: `{id, state, location, warnings}`"), (status = 400, body = ProblemJson),
        (status = 409, body = ProblemJson), (status = 413, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn post_sequence(
    State(state): State<Arc<AppState>>,
    Query(query): Query<SequenceQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, Problem> {
    let options = match query.options() {
        Ok(options) => options,
        Err(reason) => {
            discard_rest(&mut body.into_data_stream()).await;
            return Ok(closing(Problem::new(StatusCode::BAD_REQUEST, reason)));
        }
    };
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
    let clip = options.background.clone();
    // An MCAP recording takes its cameras from the server's camera array.
    let cameras = state
        .lock_store()?
        .cameras()?
        .and_then(|json| serde_json::from_str::<CamerasJson>(&json).ok())
        .and_then(|parsed| parsed.sensor_configs().ok());
    let extracted = tokio::task::spawn_blocking(move || {
        extract_upload(&upload, &jobs_dir, &job_id, clip.as_deref(), cameras.as_deref())
    })
    .await
    .map_err(Problem::internal)?;
    let warnings = extracted?;
    state.lock_store()?.insert_job_with(&id, now_ns(), &options)?;
    state.publish_job(&id);
    state.queue.send(id.clone()).map_err(|_| Problem::internal("the worker has stopped"))?;
    let location = format!("/api/v1/sequences/{id}");
    let body = super::with_warnings(serde_json::json!({"id": id, "state": "queued", "location": location}), warnings);
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, location)], Json(body)).into_response())
}

/// Extracts an uploaded archive into `jobs/<id>/` through a staging folder, and checks it
/// is a readable sequence (with, in its folder `clip`, an empty-room clip of the same
/// cameras); on any error nothing is left behind. Returns one warning per `sensor.yaml` key
/// the format does not have (ignored) and per sensor folder that is not a camera (skipped).
pub(super) fn extract_upload(
    upload: &Path,
    jobs_dir: &Path,
    id: &str,
    clip: Option<&str>,
    cameras: Option<&[(String, formats::sensor_yaml::SensorConfig)]>,
) -> Result<Vec<String>, Problem> {
    let staging = jobs_dir.join(format!(".{id}.partial"));
    let result = (|| {
        std::fs::create_dir_all(&staging).map_err(Problem::internal)?;
        let mut file = std::fs::File::open(upload).map_err(Problem::internal)?;
        let mut magic = [0u8; 8];
        let is_mcap = std::io::Read::read_exact(&mut file, &mut magic).is_ok() && magic == *b"\x89MCAP0\r\n";
        if is_mcap {
            if clip.is_some() {
                return Err(Problem::new(
                    StatusCode::BAD_REQUEST,
                    "an MCAP recording has no folders: post the empty-room clip as its own recording",
                ));
            }
            let cameras = cameras.ok_or_else(|| {
                Problem::new(
                    StatusCode::CONFLICT,
                    "an MCAP recording takes the server's cameras: PUT /api/v1/cameras first",
                )
            })?;
            formats::mcap_input::mcap_to_sequence(upload, cameras, &[], &staging.join("sequence")).map_err(|e| {
                // The error names the file: the upload, not the server's path to it.
                let message = e.to_string().replace(&upload.display().to_string(), "the upload");
                Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("not a usable recording: {message}"))
            })?;
        } else {
            let file = std::fs::File::open(upload).map_err(Problem::internal)?;
            crate::archive::extract(file, &staging, &crate::archive::ArchiveLimits::default())
                .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, e.to_string()))?;
        }
        let root = crate::archive::sequence_root_beside(&staging, clip);
        let sequence = Sequence::open(&root)
            .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, format!("not a sequence: {e}")))?;
        let mut warnings = crate::lenient::sensor_key_warnings(&sequence.ignored_sensor_keys(), false)
            .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        warnings.extend(sequence.skipped_sensors().iter().map(|s| format!("sensor folder {s} skipped: not a camera")));
        if let Some(folder) = clip {
            let path = staging.join(folder);
            if !path.is_dir() {
                return Err(Problem::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    format!("the archive has no folder {folder:?} for the background clip"),
                ));
            }
            Recording::with_clip(sequence, Some(&path))
                .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        }
        std::fs::rename(&staging, jobs_dir.join(id)).map_err(Problem::internal)?;
        Ok(warnings)
    })();
    let _ = std::fs::remove_file(upload);
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result
}

/// Runs one job on the worker thread.
pub(super) fn run_job(state: &AppState, id: &str) {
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
pub(super) fn guarded<T>(work: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work))
        .unwrap_or_else(|panic| Err(format!("internal error: {}", panic_message(&*panic))))
}

/// The text of a caught panic's payload.
pub(super) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_owned())
}

/// A job's pipeline run: the trajectory and its summary.
pub(super) fn locate_job(
    state: &AppState,
    id: &str,
    dir: &Path,
) -> Result<(TrajectoryJson, serde_json::Value), String> {
    let options = state.lock_store().map_err(|e| e.detail)?.job_options(id).map_err(|e| e.to_string())?;
    let clip = options.background.as_deref();
    let sequence = Sequence::open(&crate::archive::sequence_root_beside(dir, clip)).map_err(|e| e.to_string())?;
    let total = ispace_core::FrameSource::frame_sets(&sequence).len() as u64;
    state.lock_store().map_err(|e| e.detail)?.set_running(id, total).map_err(|e| e.to_string())?;
    state.publish_job(id);
    let recording = Recording::with_clip(sequence, clip.map(|c| dir.join(c)).as_deref()).map_err(|e| e.to_string())?;
    let params = LocateParams {
        training: pipeline::hull::TrainingParams {
            masks: options.input == "masks",
            mask_cameras: Vec::new(),
            empty_until_ns: options.empty_until_ns,
        },
        ..LocateParams::default()
    };
    // A recording's robots are not in the space now: they are served by the job's
    // trajectory, not under /robots (whose ids are the live tracker's).
    let run = run_locate(&recording, params, None, &|done| {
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
        // Per camera: `empty` (learnt from the empty room: its start, up to `empty_until_ns`,
        // or the clip) or `robust` (robots present from the start), and on how many frames.
        "training": run.training.iter().map(|mode| match mode {
            None => serde_json::json!({"mode": "masks"}),
            Some(segmentation::TrainingMode::EmptyFrames(n)) => serde_json::json!({"mode": "empty", "frames": n}),
            Some(segmentation::TrainingMode::Robust(n)) => serde_json::json!({"mode": "robust", "frames": n}),
        }).collect::<Vec<_>>(),
    });
    if let Some(scores) = &run.scores {
        summary["ground_truth"] = serde_json::json!({
            "position_rmse_xy_m": scores.rmse_xy_m(),
            "position_rmse_3d_m": scores.rmse_xyz_m(),
            "velocity_rmse_m_per_frame": scores.rmse_velocity_m_per_frame(),
            "yaw_rate_rmse_rad_s": scores.rmse_yaw_rate_rad_s(),
            "yaw_rmse_rad": scores.rmse_yaw_rad(),
            "yaw_flipped": scores.yaw_flipped,
            "id_switches": scores.id_switches,
            "missed": scores.missed,
            "false_robots": scores.false_positives,
        });
    }
    Ok((run.trajectory, summary))
}

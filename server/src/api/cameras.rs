//! `/cameras`: the camera array (GET, PUT), landmark calibration, each camera's latest frame
//! with its robots' regions drawn.

use super::*;

use crate::viewer::PAGE_COLOURS;

/// The latest frame of a camera as JPEG, with each robot's final region outlined in its colour.
#[utoipa::path(get, path = "/cameras/{id}/latest.jpg", tag = "cameras",
    summary = "A camera's latest live frame with the robots' regions drawn",
    params(("id" = String, Path, description = "The camera's id")),
    responses((status = 200, content_type = "image/jpeg", body = Vec<u8>), (status = 404, body = ProblemJson)))]
pub(super) async fn latest_jpeg(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
) -> Result<Response, Problem> {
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

pub(super) fn draw_view(view: &CameraView) -> Result<Vec<u8>, Problem> {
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
    formats::encode_jpeg(&rgb, 80).map_err(Problem::internal)
}

/// The camera array as JSON: per camera its id and its `sensor.yaml` keys.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct CamerasJson {
    /// Cameras.
    pub cameras: Vec<CameraJson>,
}

impl CamerasJson {
    /// Every camera through the `sensor.yaml` reader (NaN, focal lengths, `T_BS`, ...): its
    /// id and configuration, in order; the error names the camera.
    pub fn sensor_configs(&self) -> Result<Vec<(String, formats::sensor_yaml::SensorConfig)>, String> {
        self.cameras
            .iter()
            .map(|camera| {
                // JSON is YAML: the sensor.yaml reader validates every key.
                let text = serde_json::Value::Object(camera.sensor.clone()).to_string();
                formats::sensor_yaml::parse(&text, Path::new(&camera.id))
                    .map(|config| (camera.id.clone(), config))
                    .map_err(|e| format!("camera {}: {e}", camera.id))
            })
            .collect()
    }
}

/// One camera: its id and the EuRoC `sensor.yaml` keys (design README).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct CameraJson {
    /// Id (`cam0`).
    pub id: String,
    /// The `sensor.yaml` keys (`T_BS`, `rate_hz`, `resolution`, `camera_model`,
    /// `intrinsics`, `distortion_model`, `distortion_coefficients`).
    #[serde(flatten)]
    #[schema(value_type = std::collections::HashMap<String, serde_json::Value>)]
    pub sensor: serde_json::Map<String, serde_json::Value>,
}

#[utoipa::path(get, path = "/cameras", tag = "cameras", summary = "The camera array",
    responses((status = 200, body = CamerasJson), (status = 404, body = ProblemJson)))]
pub(super) async fn get_cameras(State(state): State<Arc<AppState>>) -> Result<Response, Problem> {
    match state.lock_store()?.cameras()? {
        Some(json) => Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response()),
        None => Err(Problem::not_found("no camera array configured: PUT /api/v1/cameras")),
    }
}

#[utoipa::path(put, path = "/cameras", tag = "cameras",
    summary = "Set the camera array (validated as sensor.yaml files; the live path starts over)",
    request_body = CamerasJson,
    responses((status = 200, body = CamerasJson, description = "As stored, with `warnings` for ignored keys"),
        (status = 400, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn put_cameras(
    State(state): State<Arc<AppState>>,
    body: axum::body::Bytes,
) -> Result<Response, Problem> {
    let parsed: CamerasJson = serde_json::from_slice(&body)
        .map_err(|e| Problem::new(StatusCode::BAD_REQUEST, format!("not a camera array: {e}")))?;
    let live = live_cameras(&parsed).map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e))?;
    let warnings = crate::lenient::sensor_key_warnings(&live.ignored_keys, false)
        .map_err(|e| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
    let json = serde_json::to_string(&parsed).map_err(Problem::internal)?;
    state.lock_store()?.put_cameras(&json)?;
    state.set_cameras(live);
    // The array as stored, with one warning per ignored key name when there are any.
    let answer = if warnings.is_empty() {
        json
    } else {
        let value = serde_json::to_value(&parsed).map_err(Problem::internal)?;
        super::with_warnings(value, warnings).to_string()
    };
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], answer).into_response())
}

/// A camera pose as the `T_BS` key of `sensor.yaml` (4x4 row-major, camera to world).
pub(super) fn t_bs_json(camera: &ispace_core::Camera) -> serde_json::Value {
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
        let coefficients = formats::sensor_yaml::distortion_coefficients(d);
        let r = camera.resolution();
        let mut sensor = serde_json::json!({
            "sensor_type": "camera",
            "T_BS": t_bs_json(camera),
            "resolution": [r.width, r.height],
            "camera_model": "pinhole",
            "intrinsics": [i.fu, i.fv, i.cu, i.cv],
            "distortion_model": d.model.name(),
            "distortion_coefficients": coefficients,
        });
        if let Some(rate) = config.rate_hz {
            sensor["rate_hz"] = serde_json::json!(rate);
        }
        if config.masks {
            sensor["input"] = serde_json::json!("masks");
        }
        let sensor = match sensor {
            serde_json::Value::Object(map) => map,
            _ => serde_json::Map::new(),
        };
        Self { id: id.to_owned(), sensor }
    }
}

/// Calibrates one camera of the array from landmarks and stores its new pose.
#[utoipa::path(post, path = "/cameras/{id}/calibrate", tag = "cameras",
    summary = "A camera's pose from landmarks with known world positions; stored",
    params(("id" = String, Path, description = "The camera's id")),
    request_body = crate::calibrate::LandmarksJson,
    responses((status = 200, body = serde_json::Value, description = "The estimate: residuals, the new `T_BS`"),
        (status = 400, body = ProblemJson), (status = 404, body = ProblemJson), (status = 409, body = ProblemJson), (status = 422, body = ProblemJson)))]
pub(super) async fn calibrate_camera(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, Problem> {
    let (input, warnings): (crate::calibrate::LandmarksJson, _) = lenient_body(&body, "not a landmarks document")?;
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
    let updated = live_cameras(&parsed).map_err(Problem::internal)?;
    store.put_cameras(&serde_json::to_string(&parsed).map_err(Problem::internal)?)?;
    drop(store);
    state.set_cameras(updated);
    let mut answer = crate::calibrate::summary(&estimate, input.landmarks.len());
    answer["camera"] = serde_json::json!(id);
    answer["T_BS"] = t_bs["data"].clone();
    Ok(Json(with_warnings(answer, warnings)))
}

/// Validates a camera array: every camera through the `sensor.yaml` reader.
pub(super) fn camera_array(parsed: &CamerasJson) -> Result<CameraArray, String> {
    live_cameras(parsed).map(|live| live.cameras)
}

/// The camera array and which of its cameras send masks (`"input": "masks"`).
pub(super) fn live_cameras(parsed: &CamerasJson) -> Result<LiveCameras, String> {
    if parsed.cameras.is_empty() {
        return Err("the camera array is empty".into());
    }
    let (mut cameras, mut mask_cameras) = (Vec::new(), Vec::new());
    let mut fastest_hz: Option<f64> = None;
    let mut ignored_keys: std::collections::BTreeMap<String, Vec<String>> = std::collections::BTreeMap::new();
    for (id, config) in parsed.sensor_configs()? {
        if config.masks {
            mask_cameras.push(id.clone());
        }
        if let Some(rate) = config.rate_hz {
            fastest_hz = Some(fastest_hz.map_or(rate, |f| f.max(rate)));
        }
        for key in config.ignored_keys {
            ignored_keys.entry(key).or_default().push(id.clone());
        }
        cameras.push((id, config.camera));
    }
    let cameras = CameraArray::new(cameras).map_err(|e| e.to_string())?;
    let period_ns = fastest_hz.map(|hz| (1e9 / hz).round() as u64);
    Ok(LiveCameras { cameras, mask_cameras, period_ns, ignored_keys })
}

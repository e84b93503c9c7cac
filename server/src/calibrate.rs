//! Calibrating a fixed camera from landmarks (seed 000): the input format shared by
//! `ispace calibrate` and `POST /api/v1/cameras/{id}/calibrate`.

use ispace_core::Camera;
use ispace_core::calibration::{CalibrationError, Landmark, PoseEstimate, estimate_pose};

/// One landmark: its world position and where the camera sees it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct LandmarkJson {
    /// Name, for error messages.
    pub name: Option<String>,
    /// World position (m).
    pub world: [f64; 3],
    /// Pixel (distorted, as in the image).
    pub pixel: [f64; 2],
    /// The camera that sees it there, when landmarks of several cameras share one file
    /// (`ispace cameras import`); a single camera's calibration does not look at it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
}

/// `{"landmarks": [...]}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct LandmarksJson {
    /// The landmarks.
    pub landmarks: Vec<LandmarkJson>,
}

/// The calibrated camera (same intrinsics, new pose) and the estimate; the error names the
/// landmarks at fault.
pub fn calibrate(camera: &Camera, input: &LandmarksJson) -> Result<(Camera, PoseEstimate), String> {
    let landmarks: Vec<Landmark> =
        input.landmarks.iter().map(|l| Landmark { world: l.world.into(), pixel: l.pixel.into() }).collect();
    let estimate = estimate_pose(camera, &landmarks).map_err(|e| {
        let named = |i: usize| input.landmarks.get(i).and_then(|l| l.name.clone()).unwrap_or_else(|| format!("#{i}"));
        let detail = match &e {
            CalibrationError::BehindCamera { indices } => {
                format!(" ({})", indices.iter().map(|i| named(*i)).collect::<Vec<_>>().join(", "))
            }
            _ => String::new(),
        };
        format!("{e}{detail}")
    })?;
    let calibrated =
        Camera::new(*camera.intrinsics(), *camera.distortion(), camera.resolution(), estimate.world_from_camera)
            .map_err(|e| e.to_string())?;
    Ok((calibrated, estimate))
}

/// The figures a calibration reports: RMS error, camera centre and standard deviations.
pub fn summary(estimate: &PoseEstimate, landmarks: usize) -> serde_json::Value {
    let c = estimate.world_from_camera.translation.vector;
    let sd = |i: usize| estimate.covariance[(i, i)].max(0.0).sqrt();
    serde_json::json!({
        "landmarks": landmarks,
        "rms_px": estimate.rms_px,
        "centre_m": [c.x, c.y, c.z],
        "centre_std_m": [sd(3), sd(4), sd(5)],
        "rotation_std_rad": (sd(0).powi(2) + sd(1).powi(2) + sd(2).powi(2)).sqrt(),
    })
}

//! The JSON files and bodies ispace writes (design README): the trajectory of `ispace locate`
//! and the API, and `hull.json` of `ispace hull`. Plain data: the pipeline's states are turned
//! into these by whoever writes them.

use serde::{Deserialize, Serialize};

/// One robot in the trajectory JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RobotJson {
    /// Persistent id.
    pub id: u32,
    /// Body centre (m).
    pub position: [f64; 3],
    /// Velocity of that point (m/s).
    pub velocity: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular_velocity: [f64; 3],
    /// Heading, orientation and uncertainty.
    #[serde(flatten)]
    pub pose: PoseJson,
}

/// A robot's full planar pose beside its position (design README): its frame, heading,
/// orientation and uncertainties. Each field has a default, so trajectories written before
/// these fields existed still read (their heading unknown: `yaw_sigma` pi).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoseJson {
    /// The frame the pose is in (`world`: the floor at z = 0, z up).
    #[serde(default = "world_frame")]
    pub frame_id: String,
    /// Heading about world z (rad, continuous, 0 along +x).
    #[serde(default)]
    pub yaw: f64,
    /// The same rotation as a Hamilton quaternion `[qx, qy, qz, qw]`.
    #[serde(default = "identity_quaternion")]
    pub orientation: [f64; 4],
    /// Covariance of `position` (m^2, row-major 3x3).
    #[serde(default)]
    pub position_covariance: [f64; 9],
    /// Standard deviation of `yaw` (rad).
    #[serde(default = "unknown_yaw_sigma")]
    pub yaw_sigma: f64,
    /// Whether the front is known (the robot has driven along its axis); until then `yaw`
    /// may be off by pi (a box looks the same from both ends).
    #[serde(default)]
    pub heading_resolved: bool,
}

fn world_frame() -> String {
    "world".to_owned()
}

fn identity_quaternion() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

fn unknown_yaw_sigma() -> f64 {
    std::f64::consts::PI
}

impl PoseJson {
    /// A planar pose: heading `yaw_rad` about world z, position standard deviations per axis
    /// (their covariance diagonal).
    pub fn planar(yaw_rad: f64, yaw_sigma_rad: f64, position_sigma_m: [f64; 3], heading_resolved: bool) -> Self {
        let [sx, sy, sz] = position_sigma_m;
        let (s, c) = (0.5 * yaw_rad).sin_cos();
        Self {
            frame_id: world_frame(),
            yaw: yaw_rad,
            orientation: [0.0, 0.0, s, c],
            position_covariance: [sx * sx, 0.0, 0.0, 0.0, sy * sy, 0.0, 0.0, 0.0, sz * sz],
            yaw_sigma: yaw_sigma_rad,
            heading_resolved,
        }
    }
}

impl Default for PoseJson {
    fn default() -> Self {
        Self {
            frame_id: world_frame(),
            yaw: 0.0,
            orientation: identity_quaternion(),
            position_covariance: [0.0; 9],
            yaw_sigma: unknown_yaw_sigma(),
            heading_resolved: false,
        }
    }
}

/// An object that is no robot (`kind: "other"`: a person, furniture). Not tracked; reported
/// per frame-set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OtherJson {
    /// Always `"other"`.
    pub kind: String,
    /// Centroid of its hull (m).
    pub position: [f64; 3],
    /// Minimum corner of its hull's bounding box (m).
    pub bbox_min: [f64; 3],
    /// Maximum corner (m).
    pub bbox_max: [f64; 3],
}

/// One frame-set in the trajectory JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrajectoryFrameJson {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// Robots seen.
    pub robots: Vec<RobotJson>,
    /// Other objects seen (people, furniture: `kind: other`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub others: Vec<OtherJson>,
}

/// The trajectory JSON written by `ispace locate` and served by the API.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrajectoryJson {
    /// Per frame-set.
    pub frames: Vec<TrajectoryFrameJson>,
}

/// A candidate as written to `hull.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateJson {
    /// Centroid of the component (m).
    pub centroid: [f64; 3],
    /// Minimum corner of its bounding box (m).
    pub bbox_min: [f64; 3],
    /// Maximum corner (m).
    pub bbox_max: [f64; 3],
    /// Occupied volume (m³).
    pub volume_m3: f64,
}

/// One frame-set in `hull.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HullFrameJson {
    /// The frame-set's time (ns).
    pub timestamp_ns: u64,
    /// Robot candidates, largest first.
    pub candidates: Vec<CandidateJson>,
    /// Cameras left out of the carving (degenerate or frozen), by id.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub excluded_cameras: Vec<String>,
    /// Objects too tall to be robots (`kind: other`: people, furniture).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub others: Vec<CandidateJson>,
}

/// The whole of `hull.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HullJson {
    /// Per frame-set, in time order.
    pub frames: Vec<HullFrameJson>,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A trajectory written before the pose fields existed reads with the heading unknown;
    /// a planar pose's quaternion is the yaw's, and it round-trips with every field.
    #[test]
    fn poses_read_old_trajectories_and_round_trip() {
        let old = r#"{"id": 1, "position": [1, 2, 0.15], "velocity": [0, 0, 0], "angular_velocity": [0, 0, 0.1]}"#;
        let robot: RobotJson = serde_json::from_str(old).unwrap();
        assert_eq!(robot.pose, PoseJson::default());
        assert_eq!(robot.pose.frame_id, "world");
        assert_eq!(robot.pose.yaw_sigma, std::f64::consts::PI);

        let pose = PoseJson::planar(2.0, 0.03, [0.01, 0.02, 0.005], true);
        let [qx, qy, qz, qw] = pose.orientation;
        assert_eq!((qx, qy), (0.0, 0.0));
        // The quaternion's rotation of +x is the heading's.
        let (x, y) = (qw * qw - qz * qz, 2.0 * qw * qz);
        assert!((y.atan2(x) - 2.0).abs() < 1e-12 && ((qw * qw + qz * qz) - 1.0).abs() < 1e-12);
        assert_eq!(pose.position_covariance[4], 0.02 * 0.02);
        let robot = RobotJson { pose, ..robot };
        let text = serde_json::to_string(&robot).unwrap();
        for key in
            ["\"frame_id\":\"world\"", "\"yaw\":2.0", "\"orientation\"", "\"position_covariance\"", "\"yaw_sigma\""]
        {
            assert!(text.contains(key), "{key} in {text}");
        }
        assert_eq!(serde_json::from_str::<RobotJson>(&text).unwrap(), robot);
    }
}

//! The JSON files and bodies ispace writes (design README): the trajectory of `ispace locate`
//! and the API, and `hull.json` of `ispace hull`. Plain data: the pipeline's states are turned
//! into these by whoever writes them.

use serde::{Deserialize, Serialize};

/// One robot in the trajectory JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotJson {
    /// Persistent id.
    pub id: u32,
    /// Body centre (m).
    pub position: [f64; 3],
    /// Velocity of that point (m/s).
    pub velocity: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular_velocity: [f64; 3],
}

/// An object that is no robot (`kind: "other"`: a person, furniture). Not tracked; reported
/// per frame-set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

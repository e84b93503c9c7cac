//! Ground truth: the true state of every robot per frame-set, as fixtures render it and
//! `groundtruth/data.csv` stores it.

/// One robot at one instant. `position` is the centre of the robot's bounding box and
/// `velocity` that point's velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruthRow {
    /// Timestamp (ns) of the frame-set.
    pub timestamp_ns: u64,
    /// The robot's id.
    pub robot: u32,
    /// Position of the bounding-box centre (m, world).
    pub position_m: [f64; 3],
    /// Heading about world z (rad).
    pub yaw_rad: f64,
    /// Linear velocity of the centre (m/s).
    pub velocity_m_s: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular_velocity_rad_s: [f64; 3],
}

//! Pose estimation of robots that carry their own camera (seed 000), from landmark sightings
//! plus odometry. Depends on `visualhull` for the one-frame landmark solution; used by
//! `server`.
//!
//! - [`onboard`]: the onboard-camera tracker. [`onboard::track_ekf`] is an iterated EKF on the
//!   6-DOF pose with odometry noise in prediction and reprojection measurements, so steps with
//!   fewer than 6 landmarks, or none, still give a pose.

pub mod onboard;

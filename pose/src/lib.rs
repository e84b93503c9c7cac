//! Pose estimation of robots that carry their own camera (seed 000), from landmark sightings
//! plus odometry. Depends on `visualhull` for the one-frame landmark solution; used by
//! `server`.
//!
//! - [`onboard`]: the onboard-camera tracker. [`onboard::track_ekf`] is an iterated EKF on the
//!   6-DOF pose with odometry noise (estimated from the data) in prediction and reprojection
//!   measurements, so steps with fewer than 6 landmarks, or none, still give a pose;
//!   [`onboard::track_ekf_smoothed`] adds a backward pass for recorded sequences, and
//!   [`onboard::batch_optimum`] is the offline least-squares reference.

pub mod onboard;

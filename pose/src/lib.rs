//! Pose estimation: robots that carry their own camera (seed 000), from landmark sightings
//! plus odometry, and manipulator joint angles from coloured markers seen by the fixed
//! cameras (seed 002). Depends on `ispace-core` for the camera model and the one-frame
//! landmark solution; used by `server`.
//!
//! Architecture invariant: poses from observations, numbers in and out; no file system, and
//! nothing of the pipeline or the server (the arm's JSON types are plain serde data).
//!
//! - [`onboard`]: the onboard-camera tracker. [`onboard::track_ekf`] is an iterated EKF on the
//!   6-DOF pose with odometry noise (estimated from the data) in prediction and reprojection
//!   measurements, so steps with fewer than 6 landmarks, or none, still give a pose;
//!   [`onboard::track_ekf_smoothed`] adds a backward pass for recorded sequences, and
//!   [`onboard::batch_optimum`] is the offline least-squares reference.
//! - [`furtak`]: the paper's recursive filtration on the 11-vector g, kept faithful so its
//!   published behaviour can be reproduced beside the EKF.
//! - [`manipulator`]: the arm description, the joint solver, D-H identification, the camera
//!   scale factor, sticker detection, test motions and the paper's error metrics.

pub mod furtak;
pub mod manipulator;
pub mod onboard;

/// The seed-000 fixture scenarios in the tracker's types, for the tests of both filters.
#[cfg(test)]
pub(crate) fn scenario_steps(s: &fixtures::onboard::OnboardScenario) -> (ispace_core::Intrinsics, Vec<onboard::Step>) {
    let k = s.camera;
    let steps = s
        .steps
        .iter()
        .map(|st| onboard::Step {
            timestamp_ns: st.timestamp_ns,
            odometry: st.odometry.map(|o| o.transform()),
            observations: st.observations.iter().map(|(i, px)| (s.landmarks[*i].1, *px)).collect(),
        })
        .collect();
    (k, steps)
}

//! `ispace onboard`: the JSON formats of onboard-camera tracking (design README) around
//! `pose::onboard`, and the seed-000 experiments written in that format.

use crate::lenient::IgnoredFields;
use fixtures::onboard::OnboardScenario;
use ispace_core::Intrinsics;
use nalgebra::{IsometryMatrix3, Point2, Point3, Rotation3, Translation3, Vector3};
use pose::onboard::{PoseOutput, Step};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use thiserror::Error;

/// Why an onboard input file cannot be used.
#[derive(Debug, Error)]
pub enum OnboardInputError {
    /// Not JSON of the expected shape.
    #[error("not an onboard input file: {0}")]
    Syntax(#[from] crate::lenient::LenientError),
    /// An observation names a landmark the file does not define.
    #[error("step {step} (t={timestamp_ns} ns): unknown landmark {name:?}")]
    UnknownLandmark {
        /// The step's index.
        step: usize,
        /// Its timestamp.
        timestamp_ns: u64,
        /// The name given.
        name: String,
    },
}

/// The camera of the input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraJson {
    /// Focal lengths and principal point (px).
    pub fx: f64,
    /// Vertical focal length (px).
    pub fy: f64,
    /// Principal point column (px).
    pub cx: f64,
    /// Principal point row (px).
    pub cy: f64,
}

/// Odometry of a step: `T_prev_curr = [Rodrigues(rotation) | translation]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdometryJson {
    /// Translation (m) in the previous camera frame.
    pub translation: [f64; 3],
    /// Rotation vector (rad).
    pub rotation: [f64; 3],
}

/// A landmark sighting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationJson {
    /// The landmark's name.
    pub landmark: String,
    /// Its pixel.
    pub pixel: [f64; 2],
}

/// One step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepJson {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// Motion since the previous step, or null.
    pub odometry: Option<OdometryJson>,
    /// Landmarks seen.
    pub observations: Vec<ObservationJson>,
}

/// The whole input file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnboardInputJson {
    /// The camera.
    pub camera: CameraJson,
    /// Landmark positions (m) by name.
    pub landmarks: BTreeMap<String, [f64; 3]>,
    /// The steps in time order.
    pub steps: Vec<StepJson>,
}

/// One output pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseJson {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// Camera centre in the world (m).
    pub position: [f64; 3],
    /// Camera-to-world rotation, rows.
    pub rotation: [[f64; 3]; 3],
    /// Standard deviation of the position (m), per axis.
    pub position_std_m: [f64; 3],
    /// Landmarks used at this step.
    pub landmarks_used: usize,
}

/// The output file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosesJson {
    /// One pose per input step.
    pub poses: Vec<PoseJson>,
}

/// Parses an input file into the tracker's types, with the fields it ignored (refused when
/// `strict`).
pub fn parse_input(text: &str, strict: bool) -> Result<(Intrinsics, Vec<Step>, IgnoredFields), OnboardInputError> {
    let (input, ignored): (OnboardInputJson, _) = crate::lenient::from_json(text.as_bytes(), strict)?;
    let c = input.camera;
    let camera = Intrinsics { fu: c.fx, fv: c.fy, cu: c.cx, cv: c.cy };
    let steps = input
        .steps
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let observations = s
                .observations
                .iter()
                .map(|o| {
                    let world = input.landmarks.get(&o.landmark).ok_or_else(|| OnboardInputError::UnknownLandmark {
                        step: k,
                        timestamp_ns: s.timestamp_ns,
                        name: o.landmark.clone(),
                    })?;
                    Ok((Point3::from(*world), Point2::from(o.pixel)))
                })
                .collect::<Result<Vec<_>, OnboardInputError>>()?;
            let odometry = s.odometry.map(|o| {
                IsometryMatrix3::from_parts(
                    Translation3::from(Vector3::from(o.translation)),
                    Rotation3::new(Vector3::from(o.rotation)),
                )
            });
            Ok(Step { timestamp_ns: s.timestamp_ns, odometry, observations })
        })
        .collect::<Result<Vec<_>, OnboardInputError>>()?;
    Ok((camera, steps, ignored))
}

/// The output JSON of tracked poses.
pub fn poses_json(poses: &[PoseOutput]) -> PosesJson {
    PosesJson {
        poses: poses
            .iter()
            .map(|p| {
                let r = p.world_from_camera.rotation.matrix();
                PoseJson {
                    timestamp_ns: p.timestamp_ns,
                    position: p.world_from_camera.translation.vector.into(),
                    rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
                    position_std_m: [3, 4, 5].map(|i| p.covariance[(i, i)].max(0.0).sqrt()),
                    landmarks_used: p.landmarks_used,
                }
            })
            .collect(),
    }
}

/// A seed-000 experiment in the tracker's types.
pub fn scenario_steps(s: &OnboardScenario) -> (Intrinsics, Vec<Step>) {
    let camera = s.camera;
    let steps = s
        .steps
        .iter()
        .map(|st| Step {
            timestamp_ns: st.timestamp_ns,
            odometry: st.odometry.map(|o| o.transform()),
            observations: st.observations.iter().map(|(i, px)| (s.landmarks[*i].1, *px)).collect(),
        })
        .collect();
    (camera, steps)
}

/// A seed-000 experiment as an input file, and its true poses in the output format.
pub fn scenario_json(s: &OnboardScenario) -> (OnboardInputJson, PosesJson) {
    let input = OnboardInputJson {
        camera: CameraJson { fx: s.camera.fu, fy: s.camera.fv, cx: s.camera.cu, cy: s.camera.cv },
        landmarks: s.landmarks.iter().map(|(name, p)| (name.clone(), p.coords.into())).collect(),
        steps: s
            .steps
            .iter()
            .map(|st| StepJson {
                timestamp_ns: st.timestamp_ns,
                odometry: st
                    .odometry
                    .map(|o| OdometryJson { translation: o.translation.into(), rotation: o.rotation.into() }),
                observations: st
                    .observations
                    .iter()
                    .map(|(i, px)| ObservationJson { landmark: s.landmarks[*i].0.clone(), pixel: [px.x, px.y] })
                    .collect(),
            })
            .collect(),
    };
    let truth = PosesJson {
        poses: s
            .truth
            .iter()
            .zip(&s.steps)
            .map(|(t, st)| {
                let r = t.rotation.matrix();
                PoseJson {
                    timestamp_ns: st.timestamp_ns,
                    position: t.translation.vector.into(),
                    rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
                    position_std_m: [0.0; 3],
                    landmarks_used: st.observations.len(),
                }
            })
            .collect(),
    };
    (input, truth)
}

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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[schema(as = OnboardCameraJson)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OdometryJson {
    /// Translation (m) in the previous camera frame.
    pub translation: [f64; 3],
    /// Rotation vector (rad).
    pub rotation: [f64; 3],
}

/// A landmark sighting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[schema(as = OnboardObservationJson)]
pub struct ObservationJson {
    /// The landmark's name.
    pub landmark: String,
    /// Its pixel.
    pub pixel: [f64; 2],
}

/// One step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[schema(as = OnboardStepJson)]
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

/// Mean position (m) and rotation (rad) error of `poses` against `truth`.
pub fn mean_errors(poses: &[IsometryMatrix3<f64>], truth: &[IsometryMatrix3<f64>]) -> (f64, f64) {
    let n = poses.len().min(truth.len()).max(1) as f64;
    let (mut p, mut r) = (0.0, 0.0);
    for (pose, t) in poses.iter().zip(truth) {
        p += (pose.translation.vector - t.translation.vector).norm();
        r += ispace_core::rotation::angle(&pose.rotation.rotation_to(&t.rotation));
    }
    (p / n, r / n)
}

/// One cell of `ispace onboard-bench --sweep`: an experiment's path with a known pixel
/// noise and odometry noise (the same figure in m and rad per axis and step), over seeds.
#[derive(Debug, Clone)]
pub struct SweepCell {
    /// The smoothed EKF's mean position error (m), its noise levels estimated, over seeds.
    pub ekf_m: f64,
    /// Its mean rotation error (rad).
    pub ekf_rad: f64,
    /// The batch optimum given the true noise levels: mean position error (m).
    pub batch_m: f64,
    /// Its mean rotation error (rad).
    pub batch_rad: f64,
    /// Per seed, the noise levels the EKF estimated.
    pub estimates: Vec<pose::onboard::NoiseEstimate>,
}

/// The smallest odometry noise the batch optimum is given where the odometry is exact (m,
/// rad): a weight of 1/σ² beyond which it is exact to the least-squares solver anyway.
const EXACT_ODOMETRY_SIGMA: f64 = 2e-5;

/// Runs one sweep cell (see [`SweepCell`]). Exp3's path has its distortion replaced by the
/// cell's noise, so that every cell's truth is a known Gaussian noise.
pub fn sweep_cell(
    which: fixtures::onboard::Experiment,
    pixel_sigma_px: f64,
    odometry_sigma: f64,
    seeds: &[u64],
) -> Result<SweepCell, pose::onboard::OnboardError> {
    use fixtures::onboard::{experiment, with_exact_odometry, with_odometry_noise, with_pixel_noise};
    use pose::onboard::{EkfParams, NoiseFit, batch_optimum, estimate_noise_offline, track_ekf_smoothed};
    let mut cell = SweepCell { ekf_m: 0.0, ekf_rad: 0.0, batch_m: 0.0, batch_rad: 0.0, estimates: Vec::new() };
    for &seed in seeds {
        let exact = with_exact_odometry(&experiment(which, seed));
        let noisy = if odometry_sigma > 0.0 {
            with_odometry_noise(&exact, seed, odometry_sigma, odometry_sigma)
        } else {
            exact
        };
        let s = with_pixel_noise(&noisy, seed, pixel_sigma_px);
        let (camera, steps) = scenario_steps(&s);
        let params = EkfParams::default();
        cell.estimates.push(estimate_noise_offline(&camera, &steps, &params)?);
        let smoothed: Vec<_> =
            track_ekf_smoothed(&camera, &steps, &params)?.iter().map(|p| p.world_from_camera).collect();
        let known = EkfParams {
            pixel_sigma_px,
            odometry_sigma_m: odometry_sigma.max(EXACT_ODOMETRY_SIGMA),
            odometry_sigma_rad: odometry_sigma.max(EXACT_ODOMETRY_SIGMA),
            estimate: NoiseFit::NONE,
            ..params
        };
        let batch = batch_optimum(&camera, &steps, &known, &smoothed)?;
        let (ep, er) = mean_errors(&smoothed, &s.truth);
        let (bp, br) = mean_errors(&batch, &s.truth);
        let n = seeds.len() as f64;
        cell.ekf_m += ep / n;
        cell.ekf_rad += er / n;
        cell.batch_m += bp / n;
        cell.batch_rad += br / n;
    }
    Ok(cell)
}

//! Tracking a robot's own camera from landmark sightings and odometry.
//!
//! State: the camera pose `world_from_camera = (R, c)` with a 6x6 covariance over the error
//! `(φ, δc)`, where `R = R̂ exp([φ]×)` (rotation error in the camera frame) and `c = ĉ + δc`.
//!
//! **Prediction** with odometry `T_prev_curr = (R_o, t_o)`: `R ← R R_o`, `c ← c + R t_o`;
//! to first order `φ' = R_oᵀ φ + n_φ`, `δc' = δc − R [t_o]× φ + R n_t`, with `n_φ`, `n_t` the
//! odometry noise per step. A step without odometry (after the first) is predicted as no
//! motion with a large noise.
//!
//! **Update** by Gauss-Newton on the prior plus the reprojection errors of the landmarks
//! seen (an iterated EKF): `(P⁻¹ + HᵀH/σ²) Δ = Hᵀr/σ² − P⁻¹ δ`, with
//! `∂p_c/∂φ = [p_c]×`, `∂p_c/∂c = −Rᵀ`. Any number of landmarks works, none included.
//!
//! **Initialisation**: the first step must show at least 6 landmarks; the one-frame solution
//! of `ispace_core::calibration` is the linearisation point, and the first step's landmarks
//! enter by the same update as every later step's, from a vague prior.
//!
//! **Smoothing** ([`track_ekf_smoothed`]): for a recorded sequence a Rauch-Tung-Striebel
//! backward pass on the same error parameterisation carries later steps' information back.
//!
//! **Noise levels** ([`estimate_noise`]): the pixel noise and the odometry's translation and
//! rotation noise maximise the filter's innovation likelihood, `Σ_k log N(r_k; 0, S_k)` with
//! `S_k = H_k P_k⁻ H_kᵀ + σ_px² I` over the steps after the first, each σ by a
//! one-dimensional search in its logarithm, in turns; their standard errors come from the
//! likelihood's curvature. The causal filter re-estimates them from the steps so far as
//! steps arrive.

use ispace_core::calibration::{CalibrationError, Landmark, PoseEstimate, estimate_pose};
use ispace_core::rotation::log as rotation_log;
use ispace_core::{Camera, Distortion, Intrinsics, Resolution};
use nalgebra::{
    IsometryMatrix3, Matrix2x3, Matrix3, Matrix6, Point2, Point3, Rotation3, Translation3, Vector3, Vector6,
};
use thiserror::Error;

/// One step of the input: odometry since the previous step and the landmarks seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// `T_prev_curr`, the camera's motion since the previous step in the previous camera
    /// frame; `None` when the robot reports none.
    pub odometry: Option<IsometryMatrix3<f64>>,
    /// (world position, observed pixel) of every landmark seen.
    pub observations: Vec<(Point3<f64>, Point2<f64>)>,
}

/// Noise levels of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfParams {
    /// Landmark pixel noise (px, per axis).
    pub pixel_sigma_px: f64,
    /// Odometry translation noise per step (m, per axis).
    pub odometry_sigma_m: f64,
    /// Odometry rotation noise per step (rad, per axis).
    pub odometry_sigma_rad: f64,
    /// Gauss-Newton iterations of each update.
    pub iterations: usize,
    /// Which of the three noise levels to estimate from the data ([`estimate_noise`]); the
    /// others are taken as given, and the given values start the search.
    pub estimate: NoiseFit,
}

/// Which noise levels [`estimate_noise`] estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoiseFit {
    /// The landmark pixel noise.
    pub pixel: bool,
    /// The odometry's translation noise.
    pub odometry_m: bool,
    /// The odometry's rotation noise.
    pub odometry_rad: bool,
}

impl NoiseFit {
    /// All three.
    pub const ALL: Self = Self { pixel: true, odometry_m: true, odometry_rad: true };
    /// None: the given values are used as they are.
    pub const NONE: Self = Self { pixel: false, odometry_m: false, odometry_rad: false };

    fn any(self) -> bool {
        self.pixel || self.odometry_m || self.odometry_rad
    }
}

impl Default for EkfParams {
    /// Odometry of a wheeled robot over a step of a few centimetres: a couple of centimetres
    /// and a few hundredths of a radian, loose enough for distorted odometry; the landmarks,
    /// when there are enough, then dominate.
    fn default() -> Self {
        Self {
            pixel_sigma_px: 0.5,
            odometry_sigma_m: 0.02,
            odometry_sigma_rad: 0.05,
            iterations: 5,
            estimate: NoiseFit::ALL,
        }
    }
}

/// Noise of a step without odometry: practically unknown motion.
const NO_ODOMETRY_SIGMA: (f64, f64) = (1.0, 1.0);

/// Prior (m, rad) around the first frame's one-frame solution before its landmarks are taken
/// in: wide against any one-frame error, narrow enough to keep the information matrix well
/// conditioned.
const VAGUE_PRIOR_SIGMA: (f64, f64) = (10.0, 1.0);

/// Landmarks seen at the first step needed to start.
pub const MIN_INITIAL_LANDMARKS: usize = 6;

/// The estimate at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseOutput {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// The camera pose (camera to world).
    pub world_from_camera: IsometryMatrix3<f64>,
    /// Covariance of (φ, δc) in (rad, m).
    pub covariance: Matrix6<f64>,
    /// Landmarks used at this step.
    pub landmarks_used: usize,
}

/// Why tracking cannot run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OnboardError {
    /// No steps at all.
    #[error("no steps to track")]
    NoSteps,
    /// The first step shows too few landmarks to start from.
    #[error("the first step shows {found} landmarks; at least 6 are needed to start")]
    TooFewToStart {
        /// How many it shows.
        found: usize,
    },
    /// The first step's one-frame solution failed.
    #[error("the first step's pose: {0}")]
    Initialisation(#[from] CalibrationError),
    /// Invalid camera intrinsics.
    #[error("invalid camera: {0}")]
    Camera(String),
    /// A live step no later than the one before.
    #[error("step at {timestamp_ns} ns is not after the previous one ({previous_ns} ns)")]
    OutOfOrder {
        /// The previous step's time.
        previous_ns: u64,
        /// This step's.
        timestamp_ns: u64,
    },
    /// A number is NaN or infinite.
    #[error("step {step}: non-finite {what}")]
    NonFinite {
        /// The step's index.
        step: usize,
        /// What was not finite.
        what: &'static str,
    },
}

fn pixel_jacobian(k: &Intrinsics, p: &Point3<f64>) -> (Point2<f64>, Matrix2x3<f64>) {
    let iz = 1.0 / p.z;
    (
        Point2::new(k.fu * p.x * iz + k.cu, k.fv * p.y * iz + k.cv),
        Matrix2x3::new(k.fu * iz, 0.0, -k.fu * p.x * iz * iz, 0.0, k.fv * iz, -k.fv * p.y * iz * iz),
    )
}

/// One iterated-EKF update of `(rotation, centre, covariance)` with the step's observations:
/// the landmarks used, and the log-likelihood of the innovation at the prediction,
/// `log N(r; 0, H P Hᵀ + σ² I)`, through the 6x6 information matrix (Woodbury and the
/// determinant lemma: `rᵀS⁻¹r = rᵀr/σ² − bᵀA⁻¹b`, `log det S = m log σ² + log det P +
/// log det A`, with `A = P⁻¹ + HᵀH/σ²`, `b = Hᵀr/σ²`).
fn update(
    k: &Intrinsics,
    params: &EkfParams,
    rotation: &mut Rotation3<f64>,
    centre: &mut Point3<f64>,
    covariance: &mut Matrix6<f64>,
    observations: &[(Point3<f64>, Point2<f64>)],
) -> (usize, f64) {
    let Some(prior_information) = covariance.try_inverse() else { return (0, 0.0) };
    let log_det_prior =
        covariance.cholesky().map_or(0.0, |c| 2.0 * c.l().diagonal().iter().map(|d| d.ln()).sum::<f64>());
    let mut log_likelihood = 0.0;
    let inv_var = 1.0 / (params.pixel_sigma_px * params.pixel_sigma_px);
    let (prior_rotation, prior_centre) = (*rotation, *centre);
    let mut information = prior_information;
    let mut used = 0;
    for iteration in 0..params.iterations.max(1) {
        // The current error relative to the prior, in the prior's parameterisation.
        let phi = rotation_log(&(prior_rotation.inverse() * *rotation));
        let delta = Vector6::new(
            phi.x,
            phi.y,
            phi.z,
            centre.x - prior_centre.x,
            centre.y - prior_centre.y,
            centre.z - prior_centre.z,
        );
        let mut lhs = prior_information;
        let mut rhs = -(prior_information * delta);
        let mut residual_sq = 0.0;
        used = 0;
        for (world, pixel) in observations {
            let p_camera = Point3::from(rotation.inverse() * (world - *centre));
            if p_camera.z <= 1e-3 {
                continue;
            }
            let (predicted, d_pixel) = pixel_jacobian(k, &p_camera);
            let mut h = nalgebra::Matrix2x6::zeros();
            h.fixed_view_mut::<2, 3>(0, 0).copy_from(&(d_pixel * p_camera.coords.cross_matrix()));
            h.fixed_view_mut::<2, 3>(0, 3).copy_from(&(d_pixel * -rotation.inverse().matrix()));
            let r = pixel - predicted;
            lhs += h.transpose() * h * inv_var;
            rhs += h.transpose() * r * inv_var;
            residual_sq += r.norm_squared();
            used += 1;
        }
        let Some(cholesky) = lhs.cholesky() else { break };
        let step = cholesky.solve(&rhs);
        if iteration == 0 && used > 0 {
            // At the prediction (delta = 0), as the innovation's distribution is defined.
            let m = 2.0 * used as f64;
            let log_det_lhs = 2.0 * cholesky.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
            let mahalanobis = residual_sq * inv_var - rhs.dot(&step);
            let log_det_s = m * (params.pixel_sigma_px * params.pixel_sigma_px).ln() + log_det_prior + log_det_lhs;
            log_likelihood = -0.5 * (mahalanobis + log_det_s + m * (2.0 * std::f64::consts::PI).ln());
        }
        *rotation *= Rotation3::new(Vector3::new(step[0], step[1], step[2]));
        *centre += Vector3::new(step[3], step[4], step[5]);
        information = lhs;
        if step.norm() < 1e-10 {
            break;
        }
    }
    if let Some(posterior) = information.try_inverse() {
        *covariance = 0.5 * (posterior + posterior.transpose());
    }
    (used, log_likelihood)
}

/// The onboard pinhole as the library's camera type (any pose), for the one-frame solution.
pub(crate) fn library_camera(camera: &Intrinsics) -> Result<Camera, OnboardError> {
    Camera::new(
        *camera,
        Distortion::none(),
        Resolution { width: (2.0 * camera.cu).max(1.0) as u32, height: (2.0 * camera.cv).max(1.0) as u32 },
        IsometryMatrix3::identity(),
    )
    .map_err(|e| OnboardError::Camera(e.to_string()))
}

/// The one-frame solution (linear, then Levenberg-Marquardt) of every step that shows at
/// least [`MIN_INITIAL_LANDMARKS`] landmarks, without odometry or any other step: what
/// per-frame PnP gives, the reference the filters must beat. `None` for the other steps and
/// for degenerate landmark sets.
pub fn one_frame_poses(camera: &Intrinsics, steps: &[Step]) -> Result<Vec<Option<PoseEstimate>>, OnboardError> {
    let cam = library_camera(camera)?;
    Ok(steps
        .iter()
        .map(|s| {
            let landmarks: Vec<Landmark> =
                s.observations.iter().map(|(w, p)| Landmark { world: *w, pixel: *p }).collect();
            (landmarks.len() >= MIN_INITIAL_LANDMARKS).then(|| estimate_pose(&cam, &landmarks).ok()).flatten()
        })
        .collect())
}

/// What the forward pass predicted for a step, kept for the backward (smoothing) pass.
struct Prediction {
    /// Error transition from the previous step's filtered error to this step's predicted one.
    transition: Matrix6<f64>,
    rotation: Rotation3<f64>,
    centre: Point3<f64>,
    covariance: Matrix6<f64>,
}

/// Tracks the camera over all steps, causally: each pose uses only the steps up to it (see
/// the module documentation). The noise levels flagged in `params.estimate` are re-estimated
/// from the steps so far (at every step up to [`CAUSAL_REESTIMATE_STEPS`], then every
/// [`CAUSAL_REESTIMATE_STEPS`] steps), as a live filter would.
pub fn track_ekf(camera: &Intrinsics, steps: &[Step], params: &EkfParams) -> Result<Vec<PoseOutput>, OnboardError> {
    check_steps(steps)?;
    let mut current = *params;
    let mut params_at = |k: usize| {
        // Every step while few have arrived (the given levels are a guess), then every
        // CAUSAL_REESTIMATE_STEPS.
        if params.estimate.any()
            && k >= 2
            && (k < CAUSAL_REESTIMATE_STEPS || k.is_multiple_of(CAUSAL_REESTIMATE_STEPS))
            && let Ok(estimate) = estimate_noise(camera, &steps[..=k], &current)
        {
            current = estimate.params(&current);
        }
        current
    };
    run(camera, steps, &mut params_at).map(|run| run.poses)
}

/// How often the causal filter re-estimates its noise levels (steps).
pub const CAUSAL_REESTIMATE_STEPS: usize = 8;

/// [`track_ekf`] followed by a Rauch-Tung-Striebel backward pass on the pose manifold, for a
/// recorded sequence: every pose then also uses the steps after it. Where odometry is good
/// and landmarks are few this is what brings the filter to the offline optimum. The noise
/// levels flagged in `params.estimate` are estimated from the whole recording first.
pub fn track_ekf_smoothed(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
) -> Result<Vec<PoseOutput>, OnboardError> {
    check_steps(steps)?;
    let params =
        if params.estimate.any() { estimate_noise_offline(camera, steps, params)?.params(params) } else { *params };
    let mut smoothed = rts(camera, steps, &params)?;
    // The filter froze each step's information at its own linearisation point; relinearising
    // every residual about the smoothed poses to convergence is the iterated smoother
    // (Gauss-Newton on all steps at once).
    let start: Vec<IsometryMatrix3<f64>> = smoothed.iter().map(|p| p.world_from_camera).collect();
    for (pose, relinearised) in smoothed.iter_mut().zip(relinearise(camera, steps, &params, start)) {
        pose.world_from_camera = relinearised;
    }
    Ok(smoothed)
}

/// The smoothed poses of the filter and RTS pass alone (no relinearisation).
fn smoothed_poses(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
) -> Result<Vec<IsometryMatrix3<f64>>, OnboardError> {
    Ok(rts(camera, steps, params)?.into_iter().map(|p| p.world_from_camera).collect())
}

/// The forward filter and the Rauch-Tung-Striebel backward pass with fixed noise levels.
fn rts(camera: &Intrinsics, steps: &[Step], params: &EkfParams) -> Result<Vec<PoseOutput>, OnboardError> {
    let params = *params;
    let Run { poses: filtered, predictions, .. } = run(camera, steps, &mut |_| params)?;
    let mut smoothed = filtered.clone();
    for k in (0..filtered.len().saturating_sub(1)).rev() {
        let prediction = &predictions[k];
        let Some(predicted_information) = prediction.covariance.try_inverse() else { continue };
        let gain = filtered[k].covariance * prediction.transition.transpose() * predicted_information;
        // The smoothed pose of k+1 relative to what the filter predicted for it.
        let next = &smoothed[k + 1].world_from_camera;
        let phi = rotation_log(&(prediction.rotation.inverse() * next.rotation));
        let dc = next.translation.vector - prediction.centre.coords;
        let correction = gain * Vector6::new(phi.x, phi.y, phi.z, dc.x, dc.y, dc.z);
        let pose = &filtered[k].world_from_camera;
        smoothed[k].world_from_camera = IsometryMatrix3::from_parts(
            Translation3::from(pose.translation.vector + Vector3::new(correction[3], correction[4], correction[5])),
            pose.rotation * Rotation3::new(Vector3::new(correction[0], correction[1], correction[2])),
        );
        let covariance =
            filtered[k].covariance + gain * (smoothed[k + 1].covariance - prediction.covariance) * gain.transpose();
        smoothed[k].covariance = 0.5 * (covariance + covariance.transpose());
    }
    Ok(smoothed)
}

/// The residuals of one step's landmarks at `pose` (px / σ), and their Jacobian in the
/// pose's (φ, δc) error.
fn landmark_block(
    camera: &Intrinsics,
    step: &Step,
    pose: &IsometryMatrix3<f64>,
    sigma_px: f64,
) -> (nalgebra::DVector<f64>, nalgebra::DMatrix<f64>) {
    let m = step.observations.len();
    let mut r = nalgebra::DVector::zeros(2 * m);
    let mut j = nalgebra::DMatrix::zeros(2 * m, 6);
    let rotation = pose.rotation;
    let centre = Point3::from(pose.translation.vector);
    for (i, (world, pixel)) in step.observations.iter().enumerate() {
        let p_camera = Point3::from(rotation.inverse() * (world - centre));
        if p_camera.z <= 1e-3 {
            continue;
        }
        let (predicted, d_pixel) = pixel_jacobian(camera, &p_camera);
        let dr = d_pixel * p_camera.coords.cross_matrix() / sigma_px;
        let dc = d_pixel * -rotation.inverse().matrix() / sigma_px;
        for row in 0..2 {
            for col in 0..3 {
                j[(2 * i + row, col)] = dr[(row, col)];
                j[(2 * i + row, 3 + col)] = dc[(row, col)];
            }
        }
        r[2 * i] = (predicted.x - pixel.x) / sigma_px;
        r[2 * i + 1] = (predicted.y - pixel.y) / sigma_px;
    }
    (r, j)
}

/// A pose moved by `d` = (φ, δc): the rotation on the right, the centre added.
fn moved(pose: &IsometryMatrix3<f64>, d: &[f64]) -> IsometryMatrix3<f64> {
    IsometryMatrix3::from_parts(
        Translation3::from(pose.translation.vector + Vector3::new(d[3], d[4], d[5])),
        pose.rotation * Rotation3::new(Vector3::new(d[0], d[1], d[2])),
    )
}

/// The odometry residual of a step between two poses (rotation / σ_r, translation / σ_t):
/// the relative motion against the reported one, as [`batch_optimum`] weighs it.
fn odometry_residual(
    step: &Step,
    previous: &IsometryMatrix3<f64>,
    pose: &IsometryMatrix3<f64>,
    params: &EkfParams,
) -> Vector6<f64> {
    let (sigma_t, sigma_r) = match &step.odometry {
        Some(_) => (params.odometry_sigma_m, params.odometry_sigma_rad),
        None => NO_ODOMETRY_SIGMA,
    };
    let reported = step.odometry.unwrap_or_else(IsometryMatrix3::identity);
    let error = reported.inverse() * (previous.inverse() * pose);
    let phi = rotation_log(&error.rotation) / sigma_r;
    let t = error.translation.vector / sigma_t;
    Vector6::new(phi.x, phi.y, phi.z, t.x, t.y, t.z)
}

/// The Gauss-Newton normal equations of every landmark and odometry residual at `poses`
/// (whitened by their σ): diagonal blocks, super-diagonal blocks, the right side (minus the
/// gradient), and the cost `Σ r²`. The odometry blocks' Jacobians by central differences.
struct NormalEquations {
    diagonal: Vec<Matrix6<f64>>,
    upper: Vec<Matrix6<f64>>,
    rhs: Vec<Vector6<f64>>,
    cost: f64,
}

fn normal_equations(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
    poses: &[IsometryMatrix3<f64>],
) -> NormalEquations {
    let n = steps.len().min(poses.len());
    let mut eq = NormalEquations {
        diagonal: vec![Matrix6::zeros(); n],
        upper: vec![Matrix6::zeros(); n],
        rhs: vec![Vector6::zeros(); n],
        cost: 0.0,
    };
    for k in 0..n {
        let (r, j) = landmark_block(camera, &steps[k], &poses[k], params.pixel_sigma_px);
        let jt_j = j.transpose() * &j;
        let jt_r = j.transpose() * &r;
        eq.diagonal[k] += Matrix6::from_iterator(jt_j.iter().copied());
        eq.rhs[k] -= Vector6::from_iterator(jt_r.iter().copied());
        eq.cost += r.norm_squared();
        if k > 0 {
            let r0 = odometry_residual(&steps[k], &poses[k - 1], &poses[k], params);
            let h = 1e-6;
            let mut ja = Matrix6::zeros();
            let mut jb = Matrix6::zeros();
            for c in 0..6 {
                let mut d = [0.0; 6];
                d[c] = h;
                let plus_a = odometry_residual(&steps[k], &moved(&poses[k - 1], &d), &poses[k], params);
                let plus_b = odometry_residual(&steps[k], &poses[k - 1], &moved(&poses[k], &d), params);
                d[c] = -h;
                let minus_a = odometry_residual(&steps[k], &moved(&poses[k - 1], &d), &poses[k], params);
                let minus_b = odometry_residual(&steps[k], &poses[k - 1], &moved(&poses[k], &d), params);
                ja.set_column(c, &((plus_a - minus_a) / (2.0 * h)));
                jb.set_column(c, &((plus_b - minus_b) / (2.0 * h)));
            }
            eq.diagonal[k - 1] += ja.transpose() * ja;
            eq.diagonal[k] += jb.transpose() * jb;
            eq.upper[k - 1] += ja.transpose() * jb;
            eq.rhs[k - 1] -= ja.transpose() * r0;
            eq.rhs[k] -= jb.transpose() * r0;
            eq.cost += r0.norm_squared();
        }
    }
    eq
}

/// The cost `Σ r²` of every whitened residual at `poses`.
fn batch_cost(camera: &Intrinsics, steps: &[Step], params: &EkfParams, poses: &[IsometryMatrix3<f64>]) -> f64 {
    let mut c = 0.0;
    for k in 0..steps.len().min(poses.len()) {
        c += landmark_block(camera, &steps[k], &poses[k], params.pixel_sigma_px).0.norm_squared();
        if k > 0 {
            c += odometry_residual(&steps[k], &poses[k - 1], &poses[k], params).norm_squared();
        }
    }
    c
}

/// Gauss-Newton (Levenberg-damped) on every landmark and odometry residual of the
/// recording, from `start`: the normal equations of a chain are block tridiagonal, solved
/// in O(n) by block elimination (what a Kalman smoother does, here about the current poses).
fn relinearise(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
    start: Vec<IsometryMatrix3<f64>>,
) -> Vec<IsometryMatrix3<f64>> {
    let mut poses = start;
    let mut current = batch_cost(camera, steps, params, &poses);
    let mut damping = 1e-6;
    for _ in 0..20 {
        let eq = normal_equations(camera, steps, params, &poses);
        let Some((step, _)) = solve_block_tridiagonal(&eq.diagonal, &eq.upper, &eq.rhs, damping) else { break };
        let candidate: Vec<IsometryMatrix3<f64>> =
            poses.iter().zip(&step).map(|(p, d)| moved(p, d.as_slice())).collect();
        let next = batch_cost(camera, steps, params, &candidate);
        if next < current {
            let change = step.iter().map(|d| d.norm_squared()).sum::<f64>().sqrt();
            poses = candidate;
            let improvement = current - next;
            current = next;
            damping = (damping * 0.3).max(1e-9);
            if change < 1e-10 || improvement < 1e-12 * current.max(1.0) {
                break;
            }
        } else {
            damping *= 10.0;
            if damping > 1e6 {
                break;
            }
        }
    }
    poses
}

/// The batch problem's marginal likelihood of the noise levels (Laplace's approximation
/// about the optimum `x*`): `log p(z | σ) ≈ −½ Σ r_i² − Σ log σ_i − ½ log det(JᵀJ)` up to a
/// constant, with `r` the whitened residuals. Unlike the filter's innovation likelihood it
/// does not inherit the filter's frozen linearisations, which with exact odometry make a
/// small odometry noise look likelier than none. The optimum is sought from `start` and
/// returned.
fn batch_log_likelihood(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
    start: &[IsometryMatrix3<f64>],
) -> (f64, Vec<IsometryMatrix3<f64>>) {
    let poses = relinearise(camera, steps, params, start.to_vec());
    let eq = normal_equations(camera, steps, params, &poses);
    let Some((_, log_det)) = solve_block_tridiagonal(&eq.diagonal, &eq.upper, &eq.rhs, 0.0) else {
        return (f64::NEG_INFINITY, poses);
    };
    let mut log_sigmas = 0.0;
    for (k, step) in steps.iter().enumerate() {
        log_sigmas += 2.0 * step.observations.len() as f64 * params.pixel_sigma_px.ln();
        if k > 0 {
            let (sigma_t, sigma_r) = match &step.odometry {
                Some(_) => (params.odometry_sigma_m, params.odometry_sigma_rad),
                None => NO_ODOMETRY_SIGMA,
            };
            log_sigmas += 3.0 * (sigma_t.ln() + sigma_r.ln());
        }
    }
    (-0.5 * eq.cost - log_sigmas - 0.5 * log_det, poses)
}

/// Solves the block-tridiagonal system (diagonal blocks `d`, super-diagonal `u`, `u_kᵀ`
/// below) plus `damping` times each diagonal's own diagonal, by block forward elimination
/// and back substitution; also the log-determinant of the (damped) matrix, the sum of its
/// eliminated blocks'. `None` when a block is singular.
fn solve_block_tridiagonal(
    d: &[Matrix6<f64>],
    u: &[Matrix6<f64>],
    b: &[Vector6<f64>],
    damping: f64,
) -> Option<(Vec<Vector6<f64>>, f64)> {
    let mut log_det = 0.0;
    let n = d.len();
    let mut c_prime = vec![Matrix6::<f64>::zeros(); n];
    let mut d_prime = vec![Vector6::<f64>::zeros(); n];
    for k in 0..n {
        let mut m = d[k] + Matrix6::from_diagonal(&d[k].diagonal()) * damping;
        let mut rhs = b[k];
        if k > 0 {
            let lower = u[k - 1].transpose();
            m -= lower * c_prime[k - 1];
            rhs -= lower * d_prime[k - 1];
        }
        let cholesky = m.cholesky()?;
        log_det += 2.0 * cholesky.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
        c_prime[k] = if k + 1 < n { cholesky.solve(&u[k]) } else { Matrix6::zeros() };
        d_prime[k] = cholesky.solve(&rhs);
    }
    let mut x = vec![Vector6::<f64>::zeros(); n];
    for k in (0..n).rev() {
        x[k] = if k + 1 < n { d_prime[k] - c_prime[k] * x[k + 1] } else { d_prime[k] };
    }
    Some((x, log_det))
}

/// Refuses what no filter can start from: no steps, non-finite numbers, too few landmarks
/// at the first step.
fn check_steps(steps: &[Step]) -> Result<(), OnboardError> {
    let first = steps.first().ok_or(OnboardError::NoSteps)?;
    for (i, s) in steps.iter().enumerate() {
        let finite_odometry = s
            .odometry
            .is_none_or(|o| o.translation.vector.iter().chain(o.rotation.matrix().iter()).all(|v| v.is_finite()));
        if !finite_odometry {
            return Err(OnboardError::NonFinite { step: i, what: "odometry" });
        }
        if !s.observations.iter().all(|(w, p)| w.iter().chain(p.iter()).all(|v| v.is_finite())) {
            return Err(OnboardError::NonFinite { step: i, what: "observation" });
        }
    }
    if first.observations.len() < MIN_INITIAL_LANDMARKS {
        return Err(OnboardError::TooFewToStart { found: first.observations.len() });
    }
    Ok(())
}

/// What a forward pass gives.
struct Run {
    poses: Vec<PoseOutput>,
    /// What it predicted at every step after the first.
    predictions: Vec<Prediction>,
    /// The innovation log-likelihood of the steps after the first.
    log_likelihood: f64,
}

/// The filter's state between steps: the pose and the covariance of its error.
#[derive(Debug, Clone)]
struct FilterState {
    rotation: Rotation3<f64>,
    centre: Point3<f64>,
    covariance: Matrix6<f64>,
}

impl FilterState {
    /// Starts from the first step (at least [`MIN_INITIAL_LANDMARKS`] landmarks).
    fn start(camera: &Intrinsics, first: &Step, params: &EkfParams) -> Result<(Self, PoseOutput), OnboardError> {
        // The one-frame solution needs a camera of the library's type: the same pinhole, any pose.
        let cam = library_camera(camera)?;
        let landmarks: Vec<Landmark> =
            first.observations.iter().map(|(w, p)| Landmark { world: *w, pixel: *p }).collect();
        let initial = estimate_pose(&cam, &landmarks)?;
        // The one-frame solution is only the linearisation point: its covariance is over another
        // perturbation (left, on camera_from_world, which flips the sign of the rotation-centre
        // correlation) and scaled by its own residuals, not by the pixel noise the filter
        // assumes. The first frame's landmarks enter through the filter's own update instead,
        // from a prior too wide to matter, so its information has the filter's parameterisation
        // and weights, as every later step's does.
        let (vague_m, vague_rad) = (VAGUE_PRIOR_SIGMA.0.powi(2), VAGUE_PRIOR_SIGMA.1.powi(2));
        let mut state = Self {
            rotation: initial.world_from_camera.rotation,
            centre: Point3::from(initial.world_from_camera.translation.vector),
            covariance: Matrix6::from_diagonal(&Vector6::new(
                vague_rad, vague_rad, vague_rad, vague_m, vague_m, vague_m,
            )),
        };
        update(camera, params, &mut state.rotation, &mut state.centre, &mut state.covariance, &first.observations);
        let pose = state.output(first.timestamp_ns, first.observations.len());
        Ok((state, pose))
    }

    /// Predicts with the step's odometry and updates with its landmarks: the pose, what was
    /// predicted, and the innovation's log-likelihood.
    fn advance(&mut self, camera: &Intrinsics, step: &Step, params: &EkfParams) -> (PoseOutput, Prediction, f64) {
        let (motion, (sigma_t, sigma_r)) = match &step.odometry {
            Some(o) => (*o, (params.odometry_sigma_m, params.odometry_sigma_rad)),
            None => (IsometryMatrix3::identity(), NO_ODOMETRY_SIGMA),
        };
        let (r_o, t_o) = (motion.rotation, motion.translation.vector);
        let mut f = Matrix6::identity();
        f.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_o.inverse().into_inner());
        f.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-(self.rotation.matrix() * t_o.cross_matrix())));
        let mut noise = Matrix6::zeros();
        noise.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * sigma_r * sigma_r));
        let r = self.rotation.matrix();
        noise.fixed_view_mut::<3, 3>(3, 3).copy_from(&(r * Matrix3::identity() * (sigma_t * sigma_t) * r.transpose()));
        self.centre += self.rotation * t_o;
        self.rotation *= r_o;
        self.covariance = f * self.covariance * f.transpose() + noise;
        let prediction =
            Prediction { transition: f, rotation: self.rotation, centre: self.centre, covariance: self.covariance };
        let (used, log_likelihood) =
            update(camera, params, &mut self.rotation, &mut self.centre, &mut self.covariance, &step.observations);
        (self.output(step.timestamp_ns, used), prediction, log_likelihood)
    }

    fn output(&self, timestamp_ns: u64, landmarks_used: usize) -> PoseOutput {
        PoseOutput {
            timestamp_ns,
            world_from_camera: IsometryMatrix3::from_parts(Translation3::from(self.centre.coords), self.rotation),
            covariance: self.covariance,
            landmarks_used,
        }
    }
}

/// The forward filter, each step `k` with the noise levels `params_at(k)` (checked input).
fn run(
    camera: &Intrinsics,
    steps: &[Step],
    params_at: &mut dyn FnMut(usize) -> EkfParams,
) -> Result<Run, OnboardError> {
    let first = steps.first().ok_or(OnboardError::NoSteps)?;
    let (mut state, pose) = FilterState::start(camera, first, &params_at(0))?;
    let mut poses = Vec::with_capacity(steps.len());
    let mut predictions = Vec::with_capacity(steps.len());
    let mut log_likelihood = 0.0;
    poses.push(pose);
    for (k, step) in steps.iter().enumerate().skip(1) {
        let (pose, prediction, step_likelihood) = state.advance(camera, step, &params_at(k));
        poses.push(pose);
        predictions.push(prediction);
        log_likelihood += step_likelihood;
    }
    Ok(Run { poses, predictions, log_likelihood })
}

/// Steps a live tracker keeps to re-estimate its noise levels from.
pub const LIVE_NOISE_WINDOW_STEPS: usize = 256;

/// A live onboard tracker: steps arrive one at a time and each is answered at once by the
/// causal filter, whose noise levels are re-estimated from the recent steps as in
/// [`track_ekf`] (over at most [`LIVE_NOISE_WINDOW_STEPS`], so a robot running for weeks
/// costs the same per step).
#[derive(Debug, Clone)]
pub struct OnboardTracker {
    camera: Intrinsics,
    params: EkfParams,
    state: Option<FilterState>,
    recent: std::collections::VecDeque<Step>,
    pushed: usize,
}

impl OnboardTracker {
    /// A tracker of a camera with these intrinsics; `params` start (and, where
    /// `params.estimate` says, seed the estimate of) the noise levels.
    pub fn new(camera: Intrinsics, params: EkfParams) -> Result<Self, OnboardError> {
        library_camera(&camera)?;
        Ok(Self { camera, params, state: None, recent: std::collections::VecDeque::new(), pushed: 0 })
    }

    /// The noise levels in use.
    pub fn params(&self) -> &EkfParams {
        &self.params
    }

    /// Steps taken in so far.
    pub fn steps(&self) -> usize {
        self.pushed
    }

    /// Takes one step in and gives its pose. A step that cannot be used (not finite, older
    /// than the last, or a first step with fewer than [`MIN_INITIAL_LANDMARKS`] landmarks)
    /// is refused and changes nothing.
    pub fn push(&mut self, step: Step) -> Result<PoseOutput, OnboardError> {
        check_steps(std::slice::from_ref(&step)).or_else(|e| match e {
            OnboardError::TooFewToStart { .. } if self.state.is_some() => Ok(()),
            other => Err(other),
        })?;
        if let Some(last) = self.recent.back()
            && step.timestamp_ns <= last.timestamp_ns
        {
            return Err(OnboardError::OutOfOrder { previous_ns: last.timestamp_ns, timestamp_ns: step.timestamp_ns });
        }
        let pose = match &mut self.state {
            None => {
                let (state, pose) = FilterState::start(&self.camera, &step, &self.params)?;
                self.state = Some(state);
                pose
            }
            Some(state) => {
                let k = self.pushed;
                if self.params.estimate.any()
                    && k >= 2
                    && (k < CAUSAL_REESTIMATE_STEPS || k.is_multiple_of(CAUSAL_REESTIMATE_STEPS))
                {
                    // From the oldest kept step the filter can start from, to this one.
                    let mut window: Vec<Step> = self.recent.iter().cloned().collect();
                    window.push(step.clone());
                    if let Some(from) = window.iter().position(|s| s.observations.len() >= MIN_INITIAL_LANDMARKS)
                        && window.len() - from > 2
                        && let Ok(estimate) = estimate_noise(&self.camera, &window[from..], &self.params)
                    {
                        self.params = estimate.params(&self.params);
                    }
                }
                state.advance(&self.camera, &step, &self.params).0
            }
        };
        self.recent.push_back(step);
        if self.recent.len() > LIVE_NOISE_WINDOW_STEPS {
            self.recent.pop_front();
        }
        self.pushed += 1;
        Ok(pose)
    }
}

/// The innovation log-likelihood of `steps` under the noise levels of `params` (the steps
/// after the first; the first starts the filter from a vague prior).
pub fn log_likelihood(camera: &Intrinsics, steps: &[Step], params: &EkfParams) -> Result<f64, OnboardError> {
    check_steps(steps)?;
    run(camera, steps, &mut |_| *params).map(|run| run.log_likelihood)
}

/// One noise level as estimated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SigmaEstimate {
    /// The maximum-likelihood value (px, m or rad), or the given one when not estimated.
    pub value: f64,
    /// Its standard error, from the likelihood's curvature in `log σ` (same unit as
    /// `value`); `None` when not estimated or not determined.
    pub standard_error: Option<f64>,
    /// Whether the data determine it: estimated, away from the search's bounds, and known
    /// to within a factor of about 1.5 (the standard error of `log σ` under 0.4). Exact
    /// odometry, for one, drives its σ to the lower bound: not determined, only small.
    pub determined: bool,
}

/// The three noise levels of a recording ([`estimate_noise`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseEstimate {
    /// Landmark pixel noise (px).
    pub pixel_sigma_px: SigmaEstimate,
    /// Odometry translation noise per step and axis (m).
    pub odometry_sigma_m: SigmaEstimate,
    /// Odometry rotation noise per step and axis (rad).
    pub odometry_sigma_rad: SigmaEstimate,
    /// The innovation log-likelihood at the estimate.
    pub log_likelihood: f64,
}

impl NoiseEstimate {
    /// `base` with these noise levels.
    pub fn params(&self, base: &EkfParams) -> EkfParams {
        EkfParams {
            pixel_sigma_px: self.pixel_sigma_px.value,
            odometry_sigma_m: self.odometry_sigma_m.value,
            odometry_sigma_rad: self.odometry_sigma_rad.value,
            ..*base
        }
    }
}

/// Where the search for each σ looks (px, m, rad): from far below any sensor's noise to
/// far above.
const SIGMA_BOUNDS: [(f64, f64); 3] = [(0.02, 50.0), (ODOMETRY_SIGMA_FLOOR, 0.1), (ODOMETRY_SIGMA_FLOOR, 0.5)];

/// The smallest odometry noise the estimate reports (m and rad per axis and step): exact
/// odometry, as far as any data can tell.
pub const ODOMETRY_SIGMA_FLOOR: f64 = 1e-5;

/// The noise levels flagged in `params.estimate` by maximum likelihood of the filter's
/// innovations (see the module documentation), the others as given. Rounds of golden-section
/// searches in `log σ`, one σ at a time, from the given values; standard errors from the
/// numerical Hessian of the log-likelihood in `log σ` over the estimated ones.
pub fn estimate_noise(camera: &Intrinsics, steps: &[Step], params: &EkfParams) -> Result<NoiseEstimate, OnboardError> {
    check_steps(steps)?;
    let likelihood = |theta: &[f64; 3]| -> f64 {
        run(camera, steps, &mut |_| with_sigmas(params, theta)).map_or(f64::NEG_INFINITY, |r| r.log_likelihood)
    };
    Ok(maximise(steps, params, &likelihood))
}

/// The noise levels of a whole recording, for the offline (smoothed) estimate: the maximum
/// of the batch problem's marginal likelihood (see [`batch_log_likelihood`]), searched from
/// the innovation likelihood's estimate, each evaluation's optimum sought from the smoothed
/// poses of that estimate.
pub fn estimate_noise_offline(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
) -> Result<NoiseEstimate, OnboardError> {
    let first = estimate_noise(camera, steps, params)?.params(params);
    let start = smoothed_poses(camera, steps, &first)?;
    let likelihood =
        |theta: &[f64; 3]| -> f64 { batch_log_likelihood(camera, steps, &with_sigmas(&first, theta), &start).0 };
    Ok(maximise(steps, &first, &likelihood))
}

/// `params` with the noise levels `exp(theta)`.
fn with_sigmas(params: &EkfParams, theta: &[f64; 3]) -> EkfParams {
    EkfParams {
        pixel_sigma_px: theta[0].exp(),
        odometry_sigma_m: theta[1].exp(),
        odometry_sigma_rad: theta[2].exp(),
        ..*params
    }
}

/// The noise levels flagged in `params.estimate` that maximise `likelihood` (a function of
/// `log σ`), the others as given (see [`estimate_noise`]).
fn maximise(steps: &[Step], params: &EkfParams, likelihood: &dyn Fn(&[f64; 3]) -> f64) -> NoiseEstimate {
    let fit = [params.estimate.pixel, params.estimate.odometry_m, params.estimate.odometry_rad];
    let bounds = SIGMA_BOUNDS.map(|(lo, hi)| (f64::ln(lo), f64::ln(hi)));
    let given = [params.pixel_sigma_px, params.odometry_sigma_m, params.odometry_sigma_rad];
    let mut theta = [0, 1, 2].map(|i| {
        let (lo, hi) = bounds[i];
        given[i].max(1e-300).ln().clamp(lo, hi)
    });
    // Steps without odometry carry no odometry noise: nothing to estimate there.
    let has_odometry = steps.iter().skip(1).any(|s| s.odometry.is_some());
    let estimated = [fit[0], fit[1] && has_odometry, fit[2] && has_odometry];
    for _round in 0..3 {
        for i in (0..3).filter(|&i| estimated[i]) {
            theta[i] = golden_section(bounds[i], |x| {
                let mut t = theta;
                t[i] = x;
                likelihood(&t)
            });
        }
    }
    // Exact odometry leaves the likelihood flat towards σ = 0, and its maximum drifts to
    // wherever the filter's linearisation errors are best absorbed: a σ the data cannot tell
    // from the floor (a likelihood-ratio test at 5 %: 2 ΔL < 3.84, one degree of freedom)
    // is taken at the floor, where the batch optimum of exact odometry is.
    // (Each evaluation is a whole filter run, or a batch solve offline: each once.)
    let mut centre = likelihood(&theta);
    for i in [1, 2].into_iter().filter(|&i| estimated[i]) {
        let mut floor = theta;
        floor[i] = bounds[i].0;
        let at_floor = likelihood(&floor);
        if 2.0 * (centre - at_floor) < LIKELIHOOD_RATIO_5_PERCENT {
            (theta, centre) = (floor, at_floor);
        }
    }
    // Curvature in log σ: central differences, h = 0.05 (5 % in σ).
    let free: Vec<usize> = (0..3).filter(|&i| estimated[i]).collect();
    let h = 0.05;
    let at = |d: &[(usize, f64)]| {
        let mut t = theta;
        for (i, step) in d {
            t[*i] += step;
        }
        likelihood(&t)
    };
    let n = free.len();
    let mut hessian = nalgebra::DMatrix::<f64>::zeros(n, n);
    for (a, &i) in free.iter().enumerate() {
        hessian[(a, a)] = (at(&[(i, h)]) - 2.0 * centre + at(&[(i, -h)])) / (h * h);
        for (b, &j) in free.iter().enumerate().skip(a + 1) {
            let mixed = (at(&[(i, h), (j, h)]) - at(&[(i, h), (j, -h)]) - at(&[(i, -h), (j, h)])
                + at(&[(i, -h), (j, -h)]))
                / (4.0 * h * h);
            hessian[(a, b)] = mixed;
            hessian[(b, a)] = mixed;
        }
    }
    let covariance = (-hessian).try_inverse();
    let sigma = |i: usize| -> SigmaEstimate {
        let value = theta[i].exp();
        let Some(a) = free.iter().position(|&f| f == i) else {
            return SigmaEstimate { value: given[i], standard_error: None, determined: false };
        };
        let se_log = covariance.as_ref().map(|c| c[(a, a)]).filter(|v| v.is_finite() && *v > 0.0).map(f64::sqrt);
        let (lo, hi) = bounds[i];
        let interior = theta[i] > lo + 0.05 && theta[i] < hi - 0.05;
        SigmaEstimate {
            value,
            standard_error: se_log.map(|s| s * value),
            determined: interior && se_log.is_some_and(|s| s < 0.4),
        }
    };
    NoiseEstimate {
        pixel_sigma_px: sigma(0),
        odometry_sigma_m: sigma(1),
        odometry_sigma_rad: sigma(2),
        log_likelihood: centre,
    }
}

/// The chi-square quantile of one degree of freedom at 95 %.
const LIKELIHOOD_RATIO_5_PERCENT: f64 = 3.841;

/// The maximiser of `f` over `[lo, hi]` by golden-section search (f unimodal there; the
/// innovation likelihood is, in each log σ), to 1e-4 of the interval.
fn golden_section((mut lo, mut hi): (f64, f64), f: impl Fn(f64) -> f64) -> f64 {
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (hi - ratio * (hi - lo), lo + ratio * (hi - lo));
    let (mut fa, mut fb) = (f(a), f(b));
    while hi - lo > 1e-4 * (SIGMA_SEARCH_SPAN) {
        if fa >= fb {
            hi = b;
            (b, fb) = (a, fa);
            a = hi - ratio * (hi - lo);
            fa = f(a);
        } else {
            lo = a;
            (a, fa) = (b, fb);
            b = lo + ratio * (hi - lo);
            fb = f(b);
        }
    }
    if fa >= fb { a } else { b }
}

/// The width of a search in log σ the tolerance refers to (about the bounds' span).
const SIGMA_SEARCH_SPAN: f64 = 8.0;

/// The offline optimum over all poses at once: least squares on every landmark's reprojection
/// error (weight 1/σ_px²) and every step's odometry error (the relative motion against the
/// reported one, weights from the odometry noise), by Levenberg-Marquardt from `start`.
/// The reference the filters are compared against; its Jacobian is by central differences
/// (offline, so simplicity over speed).
pub fn batch_optimum(
    camera: &Intrinsics,
    steps: &[Step],
    params: &EkfParams,
    start: &[IsometryMatrix3<f64>],
) -> Result<Vec<IsometryMatrix3<f64>>, OnboardError> {
    use ispace_core::lm::{LeastSquares, LmParams, minimise, numeric_jacobian};
    use nalgebra::{DMatrix, DVector};
    if steps.is_empty() || start.len() != steps.len() {
        return Err(OnboardError::NoSteps);
    }
    let params =
        if params.estimate.any() { estimate_noise_offline(camera, steps, params)?.params(params) } else { *params };
    struct Batch<'a> {
        camera: &'a Intrinsics,
        steps: &'a [Step],
        params: EkfParams,
    }
    impl Batch<'_> {
        fn residuals(&self, poses: &[IsometryMatrix3<f64>]) -> DVector<f64> {
            let mut r = Vec::new();
            for (k, (step, pose)) in self.steps.iter().zip(poses).enumerate() {
                for (world, pixel) in &step.observations {
                    let p = pose.inverse_transform_point(world);
                    let (predicted, _) = pixel_jacobian(self.camera, &Point3::new(p.x, p.y, p.z.max(1e-3)));
                    r.push((predicted.x - pixel.x) / self.params.pixel_sigma_px);
                    r.push((predicted.y - pixel.y) / self.params.pixel_sigma_px);
                }
                if k > 0 {
                    let (sigma_t, sigma_r) = match &step.odometry {
                        Some(_) => (self.params.odometry_sigma_m, self.params.odometry_sigma_rad),
                        None => NO_ODOMETRY_SIGMA,
                    };
                    let reported = step.odometry.unwrap_or_else(IsometryMatrix3::identity);
                    let error = reported.inverse() * (poses[k - 1].inverse() * pose);
                    r.extend(rotation_log(&error.rotation).iter().map(|v| v / sigma_r));
                    r.extend(error.translation.vector.iter().map(|v| v / sigma_t));
                }
            }
            DVector::from_vec(r)
        }
    }
    impl LeastSquares<Vec<IsometryMatrix3<f64>>> for Batch<'_> {
        fn evaluate(&self, poses: &Vec<IsometryMatrix3<f64>>) -> (DVector<f64>, DMatrix<f64>) {
            let r = self.residuals(poses);
            let j = numeric_jacobian(|d| self.residuals(&self.step(poses, d)), &DVector::zeros(6 * poses.len()), 1e-6);
            (r, j)
        }
        fn step(&self, poses: &Vec<IsometryMatrix3<f64>>, delta: &DVector<f64>) -> Vec<IsometryMatrix3<f64>> {
            poses
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    let d = delta.rows(6 * k, 6);
                    IsometryMatrix3::from_parts(
                        Translation3::from(p.translation.vector + Vector3::new(d[3], d[4], d[5])),
                        p.rotation * Rotation3::new(Vector3::new(d[0], d[1], d[2])),
                    )
                })
                .collect()
        }
    }
    let problem = Batch { camera, steps, params };
    let (poses, _) = minimise(&problem, start.to_vec(), &LmParams { max_iterations: 30, ..LmParams::default() });
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fixtures::onboard::{Experiment, OnboardScenario, experiment};

    fn steps_of(s: &OnboardScenario) -> (Intrinsics, Vec<Step>) {
        crate::scenario_steps(s)
    }

    /// Mean position (m) and rotation (rad) errors over all steps, and the final ones.
    fn errors(s: &OnboardScenario, poses: &[PoseOutput]) -> ((f64, f64), (f64, f64)) {
        let e: Vec<(f64, f64)> = poses
            .iter()
            .zip(&s.truth)
            .map(|(p, t)| {
                let cos =
                    ((p.world_from_camera.rotation.matrix().transpose() * t.rotation.matrix()).trace() - 1.0) / 2.0;
                ((p.world_from_camera.translation.vector - t.translation.vector).norm(), cos.clamp(-1.0, 1.0).acos())
            })
            .collect();
        let n = e.len() as f64;
        let mean = (e.iter().map(|x| x.0).sum::<f64>() / n, e.iter().map(|x| x.1).sum::<f64>() / n);
        (mean, *e.last().unwrap_or(&(f64::NAN, f64::NAN)))
    }

    #[test]
    fn odometry_composition_matches_an_independent_se3_computation() {
        // Compose by matrices: X_world = T_wp X_prev, X_prev = T_pc X_curr.
        let t_wp = IsometryMatrix3::from_parts(
            Translation3::new(0.3, -1.0, 0.8),
            Rotation3::new(Vector3::new(0.1, -0.4, 1.2)),
        );
        let t_pc = IsometryMatrix3::from_parts(
            Translation3::new(0.05, 0.01, 0.07),
            Rotation3::new(Vector3::new(0.0, 0.07, 0.01)),
        );
        let expected = t_wp.to_homogeneous() * t_pc.to_homogeneous();
        // The filter's prediction: c' = c + R t, R' = R R_o.
        let centre = t_wp.translation.vector + t_wp.rotation * t_pc.translation.vector;
        let rotation = t_wp.rotation * t_pc.rotation;
        assert!((expected.fixed_view::<3, 1>(0, 3) - centre).norm() < 1e-12);
        assert!((expected.fixed_view::<3, 3>(0, 0) - rotation.matrix()).norm() < 1e-12);
    }

    /// Tracks an experiment as `ispace onboard` does by default (EKF plus backward pass) and
    /// checks its mean errors; returns the poses for further checks.
    fn check(which: Experiment, max_mean_m: f64, max_mean_rad: f64) -> Vec<PoseOutput> {
        let s = experiment(which, 1);
        let (k, steps) = steps_of(&s);
        let poses = track_ekf_smoothed(&k, &steps, &EkfParams::default()).unwrap();
        assert_eq!(poses.len(), steps.len(), "a pose at every step");
        let ((mean_p, mean_r), (last_p, last_r)) = errors(&s, &poses);
        println!(
            "{which:?} ekf: mean {:.2} mm {:.2} mrad, final {:.2} mm {:.2} mrad",
            mean_p * 1e3,
            mean_r * 1e3,
            last_p * 1e3,
            last_r * 1e3
        );
        assert!(mean_p <= max_mean_m && mean_r <= max_mean_rad, "{which:?}: mean {mean_p} m {mean_r} rad");
        poses
    }

    /// Against the offline optimum over the same data. The smoothed EKF is a Gauss-Newton
    /// smoother of the same linearised problem, so it must land on the optimum itself (within
    /// 2 %; it was 1.55x off while the first frame entered through the one-frame covariance).
    /// The causal filter cannot use later steps to correct earlier poses: within 1.5x where
    /// odometry is noisy (exp1 with a real robot's noise, exp3), within 2x with the paper's
    /// exact odometry, and at about 2.2x on exp2 (7 landmarks), held to 2.5x there.
    #[test]
    fn the_ekf_is_close_to_the_batch_optimum() {
        let exp1 = experiment(Experiment::Accurate, 1);
        let exp1_noisy = fixtures::onboard::with_odometry_noise(&exp1, 1, 5e-4, 5e-4);
        for (name, s) in [
            ("exp1", exp1),
            ("exp1 with odometry noise", exp1_noisy),
            ("exp2", experiment(Experiment::Sparse, 1)),
            ("exp3", experiment(Experiment::DistortedOdometry, 1)),
        ] {
            let bound = 1.4;
            let (k, steps) = steps_of(&s);
            let poses = track_ekf(&k, &steps, &EkfParams::default()).unwrap();
            let start: Vec<_> = poses.iter().map(|p| p.world_from_camera).collect();
            let batch = batch_optimum(&k, &steps, &EkfParams::default(), &start).unwrap();
            let as_outputs: Vec<PoseOutput> =
                batch.iter().zip(&poses).map(|(b, p)| PoseOutput { world_from_camera: *b, ..p.clone() }).collect();
            let ((ekf_p, ekf_r), _) = errors(&s, &poses);
            let ((batch_p, batch_r), _) = errors(&s, &as_outputs);
            let ((smooth_p, smooth_r), _) = errors(&s, &track_ekf_smoothed(&k, &steps, &EkfParams::default()).unwrap());
            println!(
                "{name}: ekf {:.2} mm {:.2} mrad, smoothed {:.2} mm {:.2} mrad, batch {:.2} mm {:.2} mrad",
                ekf_p * 1e3,
                ekf_r * 1e3,
                smooth_p * 1e3,
                smooth_r * 1e3,
                batch_p * 1e3,
                batch_r * 1e3
            );
            // The causal filter, learning its noise as steps arrive, against the same filter
            // given the levels the whole recording's likelihood picks (what no live filter
            // can know at its start).
            let whole = estimate_noise(&k, &steps, &EkfParams::default()).unwrap().params(&EkfParams::default());
            let known = track_ekf(&k, &steps, &EkfParams { estimate: NoiseFit::NONE, ..whole }).unwrap();
            let ((known_p, known_r), _) = errors(&s, &known);
            println!(
                "{name}: causal with the whole recording's levels {:.2} mm {:.2} mrad",
                known_p * 1e3,
                known_r * 1e3
            );
            assert!(ekf_p <= bound * known_p && ekf_r <= bound * known_r, "{name}");
            assert!(smooth_p <= 1.02 * batch_p && smooth_r <= 1.02 * batch_r, "{name}: smoothed");
        }
    }

    /// The premise: fused with odometry, the filter does at least as well as per-frame
    /// PnP wherever PnP has a pose, on every experiment and seed; and PnP has none where a
    /// step shows fewer than 6 landmarks.
    #[test]
    fn the_ekf_does_at_least_as_well_as_per_frame_pnp() {
        for seed in [1, 2, 3] {
            for which in [Experiment::Accurate, Experiment::Sparse, Experiment::DistortedOdometry] {
                let s = experiment(which, seed);
                let (k, steps) = steps_of(&s);
                let pnp = one_frame_poses(&k, &steps).unwrap();
                for (p, step) in pnp.iter().zip(&steps) {
                    assert_eq!(p.is_some(), step.observations.len() >= MIN_INITIAL_LANDMARKS);
                }
                let ekf = track_ekf_smoothed(&k, &steps, &EkfParams::default()).unwrap();
                let (mut e_ekf, mut e_pnp, mut n) = ((0.0, 0.0), (0.0, 0.0), 0.0);
                for ((p, e), t) in pnp.iter().zip(&ekf).zip(&s.truth) {
                    let Some(p) = p else { continue };
                    let error = |pose: &IsometryMatrix3<f64>| {
                        (
                            (pose.translation.vector - t.translation.vector).norm(),
                            ispace_core::rotation::angle(&pose.rotation.rotation_to(&t.rotation)),
                        )
                    };
                    let (a, b) = (error(&e.world_from_camera), error(&p.world_from_camera));
                    e_ekf = (e_ekf.0 + a.0, e_ekf.1 + a.1);
                    e_pnp = (e_pnp.0 + b.0, e_pnp.1 + b.1);
                    n += 1.0;
                }
                println!(
                    "{which:?} seed {seed}: ekf {:.2} mm {:.3} mrad, PnP {:.2} mm {:.3} mrad over {n} steps",
                    e_ekf.0 / n * 1e3,
                    e_ekf.1 / n * 1e3,
                    e_pnp.0 / n * 1e3,
                    e_pnp.1 / n * 1e3
                );
                assert!(e_ekf.0 <= e_pnp.0 && e_ekf.1 <= e_pnp.1, "{which:?} seed {seed}");
            }
        }
    }

    #[test]
    fn experiment_1_accurate_odometry() {
        check(Experiment::Accurate, 0.002, 0.002);
    }

    #[test]
    fn experiment_2_keeps_going_without_landmarks() {
        let poses = check(Experiment::Sparse, 0.01, 0.005);
        assert_eq!(poses[12].landmarks_used, 0);
        assert_eq!(poses[20].landmarks_used, 3);
    }

    #[test]
    fn experiment_3_distorted_odometry() {
        check(Experiment::DistortedOdometry, 0.003, 0.001);
    }

    /// The setting of the experiments: with about 10 landmarks a one-frame solution per step
    /// is good to about 2 mm (what the filters are compared against).
    #[test]
    fn one_frame_solutions_reach_about_2_mm() {
        for which in [Experiment::Accurate, Experiment::DistortedOdometry] {
            let s = experiment(which, 1);
            let cam = library_camera(&steps_of(&s).0).unwrap();
            let errors: Vec<f64> = s
                .steps
                .iter()
                .zip(&s.truth)
                .map(|(st, t)| {
                    let l: Vec<Landmark> = st
                        .observations
                        .iter()
                        .map(|(i, px)| Landmark { world: s.landmarks[*i].1, pixel: *px })
                        .collect();
                    let p = estimate_pose(&cam, &l).unwrap();
                    (p.world_from_camera.translation.vector - t.translation.vector).norm()
                })
                .collect();
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            println!("{which:?}: one-frame mean {:.2} mm", mean * 1e3);
            assert!((0.001..0.003).contains(&mean), "{which:?}: one-frame mean {mean} m");
        }
    }

    #[test]
    fn the_likelihood_recovers_known_noise_levels() {
        use fixtures::onboard::{with_odometry_noise, with_pixel_noise};
        // Odometry noise of a real robot (1.5 mm, 1.5 mrad per axis and step) and 1 px of pixel
        // noise, over three seeds: each estimate within three of its standard errors of the truth.
        for seed in 1..=3 {
            let s = with_pixel_noise(
                &with_odometry_noise(&experiment(Experiment::Accurate, seed), seed, 1.5e-3, 1.5e-3),
                seed,
                1.0,
            );
            let (k, steps) = steps_of(&s);
            let estimate = estimate_noise(&k, &steps, &EkfParams::default()).unwrap();
            for (name, e, truth) in [
                ("pixel", estimate.pixel_sigma_px, 1.0),
                ("translation", estimate.odometry_sigma_m, 1.5e-3),
                ("rotation", estimate.odometry_sigma_rad, 1.5e-3),
            ] {
                let se = e.standard_error.unwrap_or(f64::INFINITY);
                println!("seed {seed} {name}: {:.4e} +- {se:.1e} (truth {truth:e})", e.value);
                assert!(e.determined, "seed {seed}: {name} {e:?}");
                assert!((e.value - truth).abs() <= 3.0 * se, "seed {seed}: {name} {e:?}, truth {truth}");
            }
            // The likelihood is at its maximum there: a step in any sigma lowers it.
            let best = estimate.params(&EkfParams::default());
            for scale in [0.7, 1.4] {
                let moved = EkfParams { odometry_sigma_m: best.odometry_sigma_m * scale, ..best };
                assert!(log_likelihood(&k, &steps, &moved).unwrap() < estimate.log_likelihood);
            }
        }
        // Exact odometry: its sigma goes to the search's floor, small and not determined; the
        // pixel noise (0.5 px in the fixtures) still is.
        let (k, steps) = steps_of(&experiment(Experiment::Accurate, 1));
        let estimate = estimate_noise(&k, &steps, &EkfParams::default()).unwrap();
        assert!(estimate.odometry_sigma_m.value < 2e-4 && !estimate.odometry_sigma_m.determined, "{estimate:?}");
        let pixel = estimate.pixel_sigma_px;
        assert!(pixel.determined && (pixel.value - 0.5).abs() < 3.0 * pixel.standard_error.unwrap(), "{pixel:?}");
        // Given values are kept: nothing estimated, nothing determined.
        let given = EkfParams { estimate: NoiseFit::NONE, ..EkfParams::default() };
        let kept = estimate_noise(&k, &steps, &given).unwrap();
        assert_eq!(kept.pixel_sigma_px.value, 0.5);
        assert!(!kept.odometry_sigma_rad.determined);
    }

    /// The innovation likelihood against a direct evaluation: the same steps' innovations
    /// through the full 2m x 2m covariance S = H P H^T + sigma^2 I, at one step.
    #[test]
    fn the_innovation_likelihood_matches_the_full_covariance() {
        let s = experiment(Experiment::Accurate, 4);
        let (k, steps) = steps_of(&s);
        let params = EkfParams { estimate: NoiseFit::NONE, pixel_sigma_px: 0.8, ..EkfParams::default() };
        let two = log_likelihood(&k, &steps[..2], &params).unwrap();
        // The same by hand: the filter after step 0, predicted to step 1.
        let Run { poses, predictions, .. } = run(&k, &steps[..2], &mut |_| params).unwrap();
        assert_eq!(poses.len(), 2);
        let prediction = &predictions[0];
        let (rotation, centre, p) = (prediction.rotation, prediction.centre, prediction.covariance);
        let observations = &steps[1].observations;
        let m = 2 * observations.len();
        let mut h = nalgebra::DMatrix::<f64>::zeros(m, 6);
        let mut r = nalgebra::DVector::<f64>::zeros(m);
        for (i, (world, pixel)) in observations.iter().enumerate() {
            let p_camera = Point3::from(rotation.inverse() * (world - centre));
            let (predicted, d_pixel) = pixel_jacobian(&k, &p_camera);
            let block = d_pixel * p_camera.coords.cross_matrix();
            let block_c = d_pixel * -rotation.inverse().matrix();
            for row in 0..2 {
                for col in 0..3 {
                    h[(2 * i + row, col)] = block[(row, col)];
                    h[(2 * i + row, 3 + col)] = block_c[(row, col)];
                }
            }
            r[2 * i] = pixel.x - predicted.x;
            r[2 * i + 1] = pixel.y - predicted.y;
        }
        let p = nalgebra::DMatrix::from_iterator(6, 6, p.iter().copied());
        let cov = &h * p * h.transpose() + nalgebra::DMatrix::identity(m, m) * 0.64;
        let chol = cov.clone().cholesky().unwrap();
        let log_det = 2.0 * chol.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
        let direct = -0.5 * (r.dot(&chol.solve(&r)) + log_det + m as f64 * (2.0 * std::f64::consts::PI).ln());
        assert!((two - direct).abs() < 1e-6 * direct.abs().max(1.0), "{two} against {direct}");
    }

    /// Steps pushed one at a time give the causal filter's poses, and a bad step changes
    /// nothing.
    #[test]
    fn the_live_tracker_is_the_causal_filter() {
        let s = fixtures::onboard::with_odometry_noise(&experiment(Experiment::Accurate, 5), 5, 1e-3, 1e-3);
        let (k, steps) = steps_of(&s);
        let batch = track_ekf(&k, &steps, &EkfParams::default()).unwrap();
        let mut live = OnboardTracker::new(k, EkfParams::default()).unwrap();
        let mut few = steps[0].clone();
        few.observations.truncate(5);
        assert_eq!(live.push(few).unwrap_err(), OnboardError::TooFewToStart { found: 5 });
        for (step, expected) in steps.iter().zip(&batch) {
            let pose = live.push(step.clone()).unwrap();
            assert_eq!(pose, *expected);
            // A repeated step and a NaN pixel are refused; the next step still matches.
            assert!(matches!(live.push(step.clone()), Err(OnboardError::OutOfOrder { .. })));
            let mut bad = step.clone();
            bad.timestamp_ns += 1;
            if let Some(o) = bad.observations.first_mut() {
                o.1.x = f64::NAN;
                assert!(matches!(live.push(bad), Err(OnboardError::NonFinite { .. })));
            }
        }
        assert_eq!(live.steps(), steps.len());
    }

    /// The block elimination against a dense solve of the same system.
    #[test]
    fn the_block_tridiagonal_solve_is_the_dense_one() {
        let n = 5;
        let value = |k: usize, i: usize, j: usize| ((k * 37 + i * 11 + j * 5) % 17) as f64 / 17.0 - 0.5;
        let mut d = Vec::new();
        let mut u = Vec::new();
        let mut b = Vec::new();
        for k in 0..n {
            let a = Matrix6::from_fn(|i, j| value(k, i, j));
            d.push(a * a.transpose() + Matrix6::identity() * 8.0);
            u.push(Matrix6::from_fn(|i, j| value(k + 9, i, j)));
            b.push(Vector6::from_fn(|i, _| value(k + 20, i, 0)));
        }
        let mut dense = nalgebra::DMatrix::<f64>::zeros(6 * n, 6 * n);
        for k in 0..n {
            dense.view_mut((6 * k, 6 * k), (6, 6)).copy_from(&d[k]);
            if k + 1 < n {
                dense.view_mut((6 * k, 6 * k + 6), (6, 6)).copy_from(&u[k]);
                dense.view_mut((6 * k + 6, 6 * k), (6, 6)).copy_from(&u[k].transpose());
            }
        }
        let rhs = nalgebra::DVector::from_iterator(6 * n, b.iter().flat_map(|v| v.iter().copied()));
        let expected = dense.clone().lu().solve(&rhs).unwrap();
        let (x, log_det) = solve_block_tridiagonal(&d, &u, &b, 0.0).unwrap();
        let dense_log_det = dense.cholesky().unwrap().l().diagonal().iter().map(|v| 2.0 * v.ln()).sum::<f64>();
        assert!((log_det - dense_log_det).abs() < 1e-9, "{log_det} against {dense_log_det}");
        for k in 0..n {
            for i in 0..6 {
                assert!((x[k][i] - expected[6 * k + i]).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn starting_needs_six_landmarks_and_finite_input() {
        let s = experiment(Experiment::Accurate, 2);
        let (k, mut steps) = steps_of(&s);
        assert_eq!(track_ekf(&k, &[], &EkfParams::default()).unwrap_err(), OnboardError::NoSteps);
        let mut few = steps.clone();
        few[0].observations.truncate(5);
        assert_eq!(track_ekf(&k, &few, &EkfParams::default()).unwrap_err(), OnboardError::TooFewToStart { found: 5 });
        steps[3].observations[0].1.x = f64::NAN;
        assert_eq!(
            track_ekf(&k, &steps, &EkfParams::default()).unwrap_err(),
            OnboardError::NonFinite { step: 3, what: "observation" }
        );
    }
}

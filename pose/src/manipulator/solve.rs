//! Joint angles and gripper gap from marker pixels (seed 002, "Joint angles"), by
//! Levenberg-Marquardt on reprojection residuals in pixels, stacked over every camera that
//! sees markers.
//!
//! Beyond the paper's `nlinfit` on algebraic residuals:
//! - residuals are pixels, so their weights are the detector's noise and the chi-square of
//!   the fit tests whether the pose explains the markers at all (`consistent`);
//! - joint limits bound the steps (projected LM), and the previous frame is the start;
//! - the covariance comes from the Jacobian at the solution with a vague prior, so a variable
//!   the markers do not determine (theta_5 with the gripper closed: S then lies on the roll
//!   axis) shows as a huge standard deviation and is reported as unobservable, not printed as
//!   if it were measured;
//! - for every pair of consecutive parallel joints (the Scorbot's shoulder and elbow) the
//!   elbow-flipped pose, which puts the wrist at the same place, is solved too: the better one
//!   wins, and when both fit the frame is flagged ambiguous.

use ispace_core::Camera;
use nalgebra::{DMatrix, DVector, Point2, Point3, Vector3};

use super::ManipulatorError;
use super::arm::{Arm, Joints};

/// Knobs of the pose solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveParams {
    /// Standard deviation of a marker pixel (px): weights, chi-square test and covariance.
    pub pixel_sigma: f64,
    /// Most LM iterations per start.
    pub max_iterations: usize,
    /// A joint angle whose standard deviation exceeds this (rad) is reported unobservable.
    pub max_std_rad: f64,
    /// The gap is reported unobservable above this standard deviation (m).
    pub max_std_gap_m: f64,
    /// Two solutions closer than this in every joint (rad) are the same pose.
    pub same_pose_rad: f64,
    /// The pixels are centroids of the stickers' image regions (a blob detector's output):
    /// a marker with a radius and a normal is then predicted at the centroid of its
    /// projected disc, which perspective moves off the projection of its centre (by
    /// `f (r/Z)² tan(tilt)`: 0.05-0.1 px for a 1 cm sticker at 1.3 m and f = 1270 px, the
    /// size of a good detector's whole error).
    pub disc_centroids: bool,
}

impl Default for SolveParams {
    fn default() -> Self {
        Self {
            pixel_sigma: 1.0,
            max_iterations: 50,
            max_std_rad: 0.1,
            max_std_gap_m: 0.01,
            same_pose_rad: 0.02,
            disc_centroids: false,
        }
    }
}

/// One marker seen by one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerObservation {
    /// Camera index.
    pub camera: usize,
    /// Marker index in the arm's description.
    pub marker: usize,
    /// Pixel `[u, v]`.
    pub pixel: [f64; 2],
    /// The detector's own standard deviation of this pixel per axis (px), when it knows it
    /// (a thin or cluttered sticker's centroid is less certain): the residual is then
    /// weighted by `hypot(pixel_sigma, sigma_px)`.
    pub sigma_px: Option<f64>,
}

impl MarkerObservation {
    /// The observations of one frame from per-camera lists of marker pixels (index = marker
    /// in the description; `None` where a camera does not see it).
    pub fn from_pixels<Q: Copy + Into<[f64; 2]>, P: AsRef<[Option<Q>]>>(per_camera: &[P]) -> Vec<Self> {
        per_camera
            .iter()
            .enumerate()
            .flat_map(|(camera, pixels)| {
                pixels.as_ref().iter().enumerate().filter_map(move |(marker, p)| {
                    p.map(|pixel| Self { camera, marker, pixel: pixel.into(), sigma_px: None })
                })
            })
            .collect()
    }
}

/// The solver's answer for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// The estimate. Unobservable variables keep their start value.
    pub joints: Joints,
    /// Standard deviation per variable (theta_1..theta_n in rad, then the gap in m); `None`
    /// for a variable the markers do not determine in this frame.
    pub std: Vec<Option<f64>>,
    /// Full covariance of the variables (with the vague prior that stands in for "unknown").
    pub covariance: DMatrix<f64>,
    /// RMS reprojection residual (px).
    pub residual_rms_px: f64,
    /// Sum of squared residuals over sigma²: chi-square with `dof` degrees of freedom.
    pub chi2: f64,
    /// Residual degrees of freedom (equations minus determined variables).
    pub dof: usize,
    /// The optimiser met its tolerances.
    pub converged: bool,
    /// `chi2` within the 99.9 % quantile: the pose explains the markers.
    pub consistent: bool,
    /// Another, distinct pose (elbow-flipped) explains the markers as well.
    pub ambiguous: bool,
    /// That other pose, when one was found within the noise.
    pub alternative: Option<Joints>,
    /// LM iterations over all starts.
    pub iterations: usize,
}

/// Vague prior standard deviations standing in for "no information": an angle is known to
/// within a turn, the gap within its range.
const PRIOR_STD_RAD: f64 = std::f64::consts::PI;
/// LM iterations of each spread start before the most promising are kept.
const PROBE_ITERATIONS: usize = 8;
/// Spread starts run to convergence.
const PROBES_KEPT: usize = 8;
/// The cold-start grids, (samples per joint, joints), tried in turn until the markers are
/// explained: 81 starts, then 625.
const COLD_GRIDS: [(usize, usize); 2] = [(3, 4), (5, 4)];
/// z of the 99.9 % normal quantile, for the chi-square consistency test.
const Z_999: f64 = 3.09;

/// The 99.9 % quantile of chi-square with `dof` degrees of freedom (Wilson-Hilferty).
pub fn chi2_quantile_999(dof: usize) -> f64 {
    match dof {
        0 => return 0.0,
        // Exact: the normal quantile squared, and -2 ln(0.001).
        1 => return Z_999 * Z_999,
        2 => return -2.0 * 0.001f64.ln(),
        _ => {}
    }
    let k = dof as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + Z_999 * a.sqrt()).powi(3)
}

/// The stacked problem of one frame.
struct Problem<'a> {
    arm: &'a Arm,
    cameras: &'a [Camera],
    observations: &'a [MarkerObservation],
    /// Per observation, what the predicted pixel adds to the projection of the marker's
    /// point (the projected disc's centroid offset, held fixed during a refinement: it
    /// changes with the pose only at second order).
    offsets: Vec<[f64; 2]>,
    sigma: f64,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl Problem<'_> {
    fn variables(&self) -> usize {
        self.arm.variable_count()
    }

    /// Whitened residuals and Jacobian at `x` (angles then gap); `false` when a marker falls
    /// behind a camera.
    fn evaluate(&self, x: &[f64], r: &mut DVector<f64>, j: &mut DMatrix<f64>, columns: &mut [Vector3<f64>]) -> bool {
        let n = self.arm.joint_count();
        let frames = self.arm.link_frames(&x[..n]);
        for (k, obs) in self.observations.iter().enumerate() {
            let (Some(p), Some(camera)) =
                (self.arm.marker_with_jacobian(&frames, obs.marker, x[n], columns), self.cameras.get(obs.camera))
            else {
                return false;
            };
            let Some((uv, d_uv)) = camera.project_with_jacobian(&p) else { return false };
            let offset = self.offsets.get(k).copied().unwrap_or([0.0; 2]);
            let sigma = obs.sigma_px.filter(|s| s.is_finite() && *s > 0.0).map_or(self.sigma, |s| self.sigma.hypot(s));
            r[2 * k] = (uv.x + offset[0] - obs.pixel[0]) / sigma;
            r[2 * k + 1] = (uv.y + offset[1] - obs.pixel[1]) / sigma;
            for (v, column) in columns.iter().enumerate() {
                let d = d_uv * column;
                j[(2 * k, v)] = d.x / sigma;
                j[(2 * k + 1, v)] = d.y / sigma;
            }
        }
        true
    }

    fn cost(&self, x: &[f64], scratch: &mut Scratch) -> Option<f64> {
        self.evaluate(x, &mut scratch.r, &mut scratch.j, &mut scratch.columns).then(|| scratch.r.norm_squared())
    }

    /// Projected Levenberg-Marquardt from `start`: returns the solution, its chi-square, the
    /// iterations and whether a tolerance was met.
    fn refine(
        &self,
        start: &[f64],
        max_iterations: usize,
        scratch: &mut Scratch,
    ) -> Option<(Vec<f64>, f64, usize, bool)> {
        let nv = self.variables();
        let mut x: Vec<f64> =
            start.iter().zip(self.lo.iter().zip(&self.hi)).map(|(v, (l, h))| v.clamp(*l, *h)).collect();
        let mut cost = self.cost(&x, scratch)?;
        let mut lambda = 1e-3;
        let mut converged = false;
        let mut iterations = 0;
        let mut candidate = vec![0.0; nv];
        while iterations < max_iterations {
            iterations += 1;
            let jt = scratch.j.transpose();
            let jtj = &jt * &scratch.j;
            let g = &jt * &scratch.r;
            let floor = 1e-12 * (0..nv).map(|i| jtj[(i, i)]).fold(0.0, f64::max).max(1e-300);
            let mut accepted = false;
            while lambda < 1e12 {
                let mut a = jtj.clone();
                for i in 0..nv {
                    a[(i, i)] += lambda * jtj[(i, i)].max(floor) + floor;
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let delta = chol.solve(&(-&g));
                for i in 0..nv {
                    candidate[i] = (x[i] + delta[i]).clamp(self.lo[i], self.hi[i]);
                }
                let step: f64 = x.iter().zip(&candidate).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                if step < 1e-12 {
                    converged = true;
                    break;
                }
                match self.cost(&candidate, scratch) {
                    Some(c) if c < cost => {
                        let decrease = (cost - c) / cost.max(1e-300);
                        x.copy_from_slice(&candidate);
                        cost = c;
                        lambda = (lambda / 10.0).max(1e-9);
                        accepted = true;
                        converged = decrease < 1e-10 || step < 1e-10;
                        break;
                    }
                    _ => lambda *= 10.0,
                }
            }
            // Leave the scratch Jacobian at x for the next iteration and for the caller.
            self.cost(&x, scratch)?;
            if converged || !accepted {
                converged |= !accepted && lambda >= 1e12;
                break;
            }
        }
        Some((x, cost, iterations, converged))
    }
}

/// Buffers reused across LM iterations and starts.
struct Scratch {
    r: DVector<f64>,
    j: DMatrix<f64>,
    columns: Vec<Vector3<f64>>,
}

/// The covariance at `x` with a vague prior, `(JᵀJ/σ² + P)⁻¹` (J already whitened), and the
/// standard deviation of each variable the markers determine.
fn uncertainty(
    problem: &Problem,
    x: &[f64],
    structural: &[bool],
    params: &SolveParams,
    scratch: &mut Scratch,
) -> Result<(DMatrix<f64>, Vec<Option<f64>>), ManipulatorError> {
    let n = problem.arm.joint_count();
    let nv = problem.variables();
    problem.cost(x, scratch).ok_or_else(|| ManipulatorError::NoPose("marker behind a camera".into()))?;
    let mut information = scratch.j.transpose() * &scratch.j;
    for v in 0..nv {
        let prior_std = if v < n { PRIOR_STD_RAD } else { (problem.hi[v] - problem.lo[v]).max(1e-3) };
        information[(v, v)] += 1.0 / (prior_std * prior_std);
    }
    let covariance = information
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| ManipulatorError::NoPose("singular information matrix".into()))?;
    let std = (0..nv)
        .map(|v| {
            let s = covariance[(v, v)].max(0.0).sqrt();
            let limit = if v < n { params.max_std_rad } else { params.max_std_gap_m };
            (structural[v] && s <= limit).then_some(s)
        })
        .collect();
    Ok((covariance, std))
}

/// Whether two solutions agree in every joint the markers determine: closer than `tol` or
/// than 5 of its standard deviations (a poorly determined joint ends LM runs from different
/// starts at slightly different places along its flat valley).
fn same_pose(a: &[f64], b: &[f64], std: &[Option<f64>], n: usize, tol: f64) -> bool {
    (0..n).all(|v| std[v].is_none_or(|s| (a[v] - b[v]).abs() < tol.max(5.0 * s)))
}

/// The elbow-flipped starts of `x`: for joints j, j+1 with parallel axes (alpha_j = 0) and
/// links a_j, a_{j+1}, the other elbow reaching the same wrist point is
/// `theta_j' = theta_j + 2 psi`, `theta_{j+1}' = -theta_{j+1}` with
/// `psi = atan2(a_{j+1} sin theta_{j+1}, a_j + a_{j+1} cos theta_{j+1})`; when joint j+2 is
/// parallel too it takes back the orientation change so the wrist keeps its attitude.
pub fn mirror_starts(arm: &Arm, x: &[f64]) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    let n = arm.joint_count();
    for j in 0..n.saturating_sub(1) {
        let (row, next) = (arm.dh[j], arm.dh[j + 1]);
        if row.alpha_rad.abs() > 1e-9 || row.a_m <= 0.0 || next.a_m <= 0.0 || next.d_m.abs() > 1e-9 {
            continue;
        }
        let (t_j, t_k) = (x[j] + row.theta_offset_rad, x[j + 1] + next.theta_offset_rad);
        let psi = (next.a_m * t_k.sin()).atan2(row.a_m + next.a_m * t_k.cos());
        let mut y = x.to_vec();
        y[j] = t_j + 2.0 * psi - row.theta_offset_rad;
        y[j + 1] = -t_k - next.theta_offset_rad;
        let turn = (y[j] - x[j]) + (y[j + 1] - x[j + 1]);
        if j + 2 < n && next.alpha_rad.abs() < 1e-9 {
            y[j + 2] -= turn;
        }
        out.push(y);
    }
    out
}

/// Starts spread over the first `joints` joints' ranges (`samples` cell centres each), for
/// a frame with no usable previous solution.
fn cold_starts(arm: &Arm, samples: usize, joints: usize) -> Vec<Vec<f64>> {
    let (lo, hi) = arm.bounds();
    let nv = arm.variable_count();
    let mid: Vec<f64> = lo.iter().zip(&hi).map(|(l, h)| 0.5 * (l + h)).collect();
    let grid: Vec<f64> = (0..samples).map(|i| (i as f64 + 0.5) / samples as f64).collect();
    let spread = arm.joint_count().min(joints);
    let mut out = Vec::new();
    let total = grid.len().pow(spread as u32);
    for code in 0..total {
        let mut x = mid.clone();
        let mut c = code;
        for (v, value) in x.iter_mut().enumerate().take(spread) {
            *value = lo[v] + grid[c % grid.len()] * (hi[v] - lo[v]);
            c /= grid.len();
        }
        x[nv - 1] = lo[nv - 1] + 0.25 * (hi[nv - 1] - lo[nv - 1]);
        out.push(x);
    }
    out
}

/// Solves one frame from `start` (the previous frame's estimate), or from spread starts when
/// `start` is `None`.
pub fn solve(
    arm: &Arm,
    cameras: &[Camera],
    observations: &[MarkerObservation],
    start: Option<&Joints>,
    params: &SolveParams,
) -> Result<Solution, ManipulatorError> {
    solve_reacquiring(arm, cameras, observations, start, &[], params)
}

/// Starts per variable re-acquired by [`solve_reacquiring`]: spread over its range, so that
/// every basin of a roll (and its mirror half a turn away) has one.
const REACQUIRE_STARTS_ANGLE: usize = 8;
/// Starts for a re-acquired gap, spread over its range.
const REACQUIRE_STARTS_GAP: usize = 3;

/// [`solve`], where `held[v]` says that variable `v` of `start` was not determined in the
/// frame it comes from: its value is a held guess, not an estimate. Each held variable the
/// markers depend on now is solved afresh, from starts spread over its range (every
/// combination, the other variables at `start`), beside `start` itself; two of them that fit
/// within the noise and differ make the frame `ambiguous`.
pub fn solve_reacquiring(
    arm: &Arm,
    cameras: &[Camera],
    observations: &[MarkerObservation],
    start: Option<&Joints>,
    held: &[bool],
    params: &SolveParams,
) -> Result<Solution, ManipulatorError> {
    let n = arm.joint_count();
    let nv = arm.variable_count();
    for obs in observations {
        if obs.camera >= cameras.len() {
            return Err(ManipulatorError::CameraIndex(obs.camera.to_string()));
        }
        if obs.marker >= arm.markers.len() {
            return Err(ManipulatorError::UnknownMarker(format!("#{}", obs.marker)));
        }
    }
    // Which variables any observed marker depends on at all.
    let structural: Vec<bool> =
        (0..nv).map(|v| observations.iter().any(|o| arm.marker_depends_on(o.marker, v))).collect();
    let needed = structural.iter().filter(|s| **s).count();
    let equations = 2 * observations.len();
    if equations < needed || observations.is_empty() {
        let seen: Vec<&str> = observations.iter().map(|o| arm.markers[o.marker].name.as_str()).collect();
        let missing = arm.markers.iter().map(|m| m.name.clone()).filter(|m| !seen.contains(&m.as_str())).collect();
        return Err(ManipulatorError::TooFewMarkers { equations, needed, missing });
    }
    let (lo, hi) = arm.bounds();
    let start_x: Option<Vec<f64>> = start.map(|joints| {
        let mut x = joints.theta_rad.clone();
        x.resize(n, 0.0);
        x.push(joints.gap_m);
        x
    });
    let offsets_at = |x: Option<&Vec<f64>>| match x {
        Some(x) if params.disc_centroids => disc_offsets(arm, cameras, observations, x),
        _ => vec![[0.0; 2]; observations.len()],
    };
    let mut problem = Problem {
        arm,
        cameras,
        observations,
        offsets: offsets_at(start_x.as_ref()),
        sigma: params.pixel_sigma,
        lo,
        hi,
    };
    let mut scratch =
        Scratch { r: DVector::zeros(equations), j: DMatrix::zeros(equations, nv), columns: vec![Vector3::zeros(); nv] };
    let mut iterations = 0;
    // Spread starts, each run a few iterations; the most promising are then run to the end.
    // Spread starts, each run a few iterations; the most promising are then run to the end.
    let probe = |samples: usize, joints: usize, scratch: &mut Scratch, iterations: &mut usize| -> Vec<Vec<f64>> {
        let mut probes: Vec<(Vec<f64>, f64)> = cold_starts(arm, samples, joints)
            .iter()
            .filter_map(|x| {
                let (y, c, it, _) = problem.refine(x, PROBE_ITERATIONS, scratch)?;
                *iterations += it;
                Some((y, c))
            })
            .collect();
        probes.sort_by(|a, b| a.1.total_cmp(&b.1));
        probes.into_iter().take(PROBES_KEPT).map(|p| p.0).collect()
    };
    let mut best: Option<(Vec<f64>, f64, bool)> = None;
    // Every refined solution, for the ambiguity check: one view can admit other poses than
    // the elbow mirror.
    let mut found: Vec<(Vec<f64>, f64)> = Vec::new();
    let mut consider =
        |x: &[f64], best: &mut Option<(Vec<f64>, f64, bool)>, scratch: &mut Scratch, iterations: &mut usize| {
            if let Some((y, cost, it, converged)) = problem.refine(x, params.max_iterations, scratch) {
                *iterations += it;
                found.push((y.clone(), cost));
                if best.as_ref().is_none_or(|b| cost < b.1) {
                    *best = Some((y, cost, converged));
                }
            }
        };
    let threshold = chi2_quantile_999(equations.saturating_sub(needed));
    let fits = |best: &Option<(Vec<f64>, f64, bool)>| best.as_ref().is_some_and(|b| b.1 <= threshold);
    let grids: &[(usize, usize)] = if let Some(base) = &start_x {
        consider(base, &mut best, &mut scratch, &mut iterations);
        // Variables held while undetermined and determined again: afresh from spread starts.
        let reacquired: Vec<usize> =
            (0..nv).filter(|&v| held.get(v).copied().unwrap_or(false) && structural[v]).collect();
        let mut starts = vec![base.clone()];
        for &v in &reacquired {
            let count = if v == n { REACQUIRE_STARTS_GAP } else { REACQUIRE_STARTS_ANGLE };
            let (low, high) = (problem.lo[v], problem.hi[v]);
            let mut spread = Vec::with_capacity(starts.len() * count);
            for x in &starts {
                for k in 0..count {
                    let mut y = x.clone();
                    y[v] = low + (k as f64 + 0.5) / count as f64 * (high - low);
                    spread.push(y);
                }
            }
            starts = spread;
        }
        if !reacquired.is_empty() {
            for x in &starts {
                consider(x, &mut best, &mut scratch, &mut iterations);
            }
        }
        // A fit from the previous frame far worse than the noise allows: theta_n may have been
        // unobservable there (its value a guess), and the gap is bounded below, so a start half
        // a turn off stalls at gap = 0; or the arm moved further than one frame should. Try
        // quarter turns of theta_n, then the coarse grid. A fit only somewhat above the
        // threshold is the test's expected false alarm, not a wrong basin.
        let far_off = best.as_ref().is_none_or(|b| b.1 > (2.0 * threshold).max(threshold + 25.0));
        // At the gap's lower bound the roll cannot turn the finger towards its marker (the
        // gradient vanishes there) and the gap cannot go negative: a corner, left by turning.
        let cornered = structural[n] && best.as_ref().is_some_and(|b| b.0[n] <= problem.lo[n] + 1e-9 && b.1 > 0.0);
        if far_off || cornered {
            for turn in [0.5, -0.5, 1.0] {
                let mut x = base.clone();
                x[n - 1] += turn * std::f64::consts::PI;
                consider(&x, &mut best, &mut scratch, &mut iterations);
            }
        }
        if far_off && !fits(&best) { &COLD_GRIDS[..1] } else { &[] }
    } else {
        &COLD_GRIDS
    };
    // A coarse grid over the first four joints, then, with no start and the markers still not
    // explained, a finer one.
    for &(samples, joints) in grids {
        if fits(&best) {
            break;
        }
        for x in probe(samples, joints, &mut scratch, &mut iterations) {
            consider(&x, &mut best, &mut scratch, &mut iterations);
        }
    }
    let Some((mut x, mut cost, mut converged)) = best else {
        return Err(ManipulatorError::NoPose("every start put a marker behind a camera".into()));
    };
    // The disc centroids at the pose found (the start's were a guess): refine once more.
    if params.disc_centroids {
        problem.offsets = offsets_at(Some(&x));
        if let Some((y, c, it, conv)) = problem.refine(&x, params.max_iterations, &mut scratch) {
            iterations += it;
            (x, cost, converged) = (y, c, conv);
        }
    }
    // The mirror: solve from the elbow-flipped pose, keep the better, flag a tie; the other
    // starts' solutions compete for the alternative too.
    let structural_std: Vec<Option<f64>> = structural.iter().map(|s| s.then_some(0.0)).collect();
    let mut alternative: Option<(Vec<f64>, f64)> = None;
    for (y, c) in found {
        if !same_pose(&x, &y, &structural_std, n, params.same_pose_rad) && alternative.as_ref().is_none_or(|a| c < a.1)
        {
            alternative = Some((y, c));
        }
    }
    for flipped in mirror_starts(arm, &x) {
        let Some((y, c, it, conv)) = problem.refine(&flipped, params.max_iterations, &mut scratch) else { continue };
        iterations += it;
        if same_pose(&x, &y, &structural_std, n, params.same_pose_rad) {
            continue;
        }
        if c < cost {
            alternative = Some((x.clone(), cost));
            (x, cost, converged) = (y, c, conv);
        } else if alternative.as_ref().is_none_or(|a| c < a.1) {
            alternative = Some((y, c));
        }
    }
    let (covariance, std) = uncertainty(&problem, &x, &structural, params, &mut scratch)?;
    let determined = std.iter().filter(|s| s.is_some()).count();
    let dof = equations.saturating_sub(determined);
    let threshold = chi2_quantile_999(dof);
    let consistent = cost <= threshold.max(f64::EPSILON) || dof == 0;
    // Ambiguous: the other pose differs in a variable the markers determine, fits within the
    // noise and is no worse than 3 sigma of the best.
    let ambiguous = alternative.as_ref().is_some_and(|(y, c)| {
        !same_pose(&x, y, &std, n, params.same_pose_rad) && *c <= threshold.max(9.0) && (c - cost) < 9.0
    });
    let to_joints = |v: &[f64]| Joints { theta_rad: v[..n].to_vec(), gap_m: v[n] };
    // A variable the markers do not determine is reported at the start's value (the last
    // determined one) rather than wherever the damped steps left it: it moves no marker but
    // the one whose residual it absorbed, so the others are unaffected.
    let mut reported = x.clone();
    if let Some(start) = &start_x {
        for v in 0..nv {
            if std[v].is_none() {
                reported[v] = start[v];
            }
        }
    }
    Ok(Solution {
        joints: to_joints(&reported),
        std,
        covariance,
        residual_rms_px: (cost / observations.len() as f64 / 2.0).sqrt() * params.pixel_sigma,
        chi2: cost,
        dof,
        converged,
        consistent,
        ambiguous,
        alternative: if ambiguous { alternative.map(|(v, _)| to_joints(&v)) } else { None },
        iterations,
    })
}

/// The Cramer-Rao bound of one frame: the covariance `σ² (JᵀJ)⁻¹` of the variables at the
/// true pose, for unbiased estimates from these markers; `None` when singular.
///
/// A joint that moves only finger markers (the Scorbot's roll theta_5) turns the finger's
/// offset `gap * axis`: the pair (roll, gap) are polar coordinates of that offset, singular at
/// gap = 0 where the roll is unobservable and the estimator's free roll absorbs the finger's
/// offset in both directions. The bound is therefore computed in Cartesian coordinates of the
/// offset (the roll's column divided by the gap), which is regular everywhere and leaves the
/// other joints' bounds unchanged for gap > 0; the roll's own variance is the returned entry
/// over gap² (infinite with the gripper closed).
pub fn cramer_rao(
    arm: &Arm,
    cameras: &[Camera],
    observations: &[MarkerObservation],
    truth: &Joints,
    pixel_sigma: f64,
) -> Option<DMatrix<f64>> {
    let mut x = truth.theta_rad.clone();
    let gap = truth.gap_m.max(1e-9);
    x.push(gap);
    let (_, mut j) = whitened_reprojection(arm, cameras, observations, &x, pixel_sigma)?;
    for v in roll_joints(arm, observations) {
        let scaled = j.column(v) / gap;
        j.set_column(v, &scaled);
    }
    (j.transpose() * &j).try_inverse()
}

/// Joints that move only finger markers among the observed ones.
pub fn roll_joints(arm: &Arm, observations: &[MarkerObservation]) -> Vec<usize> {
    (0..arm.joint_count())
        .filter(|&v| {
            let moved: Vec<&MarkerObservation> =
                observations.iter().filter(|o| arm.marker_depends_on(o.marker, v)).collect();
            !moved.is_empty() && moved.iter().all(|o| arm.markers[o.marker].gap_axis.is_some())
        })
        .collect()
}

/// Reprojection residuals over `sigma` (pixel minus observation) and their Jacobian with
/// respect to the variables `x` (angles, then the gap); `None` when a marker falls behind a
/// camera. Shared with the identification, which also needs them per static pose.
pub fn whitened_reprojection(
    arm: &Arm,
    cameras: &[Camera],
    observations: &[MarkerObservation],
    x: &[f64],
    sigma: f64,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let (lo, hi) = arm.bounds();
    let nv = arm.variable_count();
    let problem = Problem { arm, cameras, observations, offsets: Vec::new(), sigma, lo, hi };
    let mut scratch = Scratch {
        r: DVector::zeros(2 * observations.len()),
        j: DMatrix::zeros(2 * observations.len(), nv),
        columns: vec![Vector3::zeros(); nv],
    };
    problem.cost(x, &mut scratch)?;
    Some((scratch.r, scratch.j))
}

/// Vertices of the polygon standing in for a projected sticker's outline: its centroid is
/// then within 1e-4 px of the projected disc's for stickers of a few to tens of pixels.
const DISC_VERTICES: usize = 48;

/// The centroid (px) of the image of a disc (centre, unit normal, radius in m): the polygon
/// of its projected rim, by the shoelace formula; `None` when part of the rim is behind the
/// camera or the disc is seen edge-on.
pub fn projected_disc_centroid(
    camera: &Camera,
    centre: &Point3<f64>,
    normal: &Vector3<f64>,
    radius_m: f64,
) -> Option<Point2<f64>> {
    // Two unit vectors spanning the disc's plane.
    let helper = if normal.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = normal.cross(&helper).try_normalize(1e-12)?;
    let e2 = normal.cross(&e1);
    let mut rim = [Point2::origin(); DISC_VERTICES];
    for (k, vertex) in rim.iter_mut().enumerate() {
        let (s, c) = (std::f64::consts::TAU * k as f64 / DISC_VERTICES as f64).sin_cos();
        *vertex = camera.project(&(centre + radius_m * (c * e1 + s * e2)))?;
    }
    let (mut area2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for k in 0..DISC_VERTICES {
        let (a, b) = (rim[k], rim[(k + 1) % DISC_VERTICES]);
        let cross = a.x * b.y - b.x * a.y;
        area2 += cross;
        cx += (a.x + b.x) * cross;
        cy += (a.y + b.y) * cross;
    }
    (area2.abs() > 1e-9).then(|| Point2::new(cx / (3.0 * area2), cy / (3.0 * area2)))
}

/// Per observation at pose `x`: the projected disc's centroid minus the projection of its
/// centre, for markers with a radius and a normal (zero for the others).
fn disc_offsets(arm: &Arm, cameras: &[Camera], observations: &[MarkerObservation], x: &[f64]) -> Vec<[f64; 2]> {
    let n = arm.joint_count();
    let frames = arm.link_frames(&x[..n]);
    observations
        .iter()
        .map(|o| {
            let offset = || {
                let marker = arm.markers.get(o.marker)?;
                let normal = frames.frames.get(marker.link)?.rotation * marker.normal?;
                let camera = cameras.get(o.camera)?;
                let centre = arm.marker_position(&frames, o.marker, x[n])?;
                if marker.radius_m <= 0.0 {
                    return None;
                }
                let centroid = projected_disc_centroid(camera, &centre, &normal, marker.radius_m)?;
                let projected = camera.project(&centre)?;
                Some([centroid.x - projected.x, centroid.y - projected.y])
            };
            offset().unwrap_or([0.0; 2])
        })
        .collect()
}

/// The pixels of every marker at `joints`, per camera (`None` behind a camera or off the
/// image).
pub fn project_markers(arm: &Arm, cameras: &[Camera], joints: &Joints) -> Vec<Vec<Option<[f64; 2]>>> {
    let frames = arm.link_frames(&joints.theta_rad);
    cameras
        .iter()
        .map(|camera| {
            (0..arm.markers.len())
                .map(|m| {
                    let p = arm.marker_position(&frames, m, joints.gap_m)?;
                    let px = camera.project(&p)?;
                    camera.contains(&px).then_some([px.x, px.y])
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::arm::scorbot;
    use super::super::format::simplified_world_from_camera;
    use super::*;
    use ispace_core::{Distortion, Intrinsics, Resolution};

    fn paper_camera() -> Camera {
        Camera::new(
            Intrinsics { fu: 5067.32, fv: 5067.32, cu: 1831.5, cv: 1373.5 },
            Distortion::none(),
            Resolution { width: 3664, height: 2748 },
            simplified_world_from_camera(1.355),
        )
        .unwrap()
    }

    fn observe(arm: &Arm, cameras: &[Camera], joints: &Joints, noise: &[[f64; 2]]) -> Vec<MarkerObservation> {
        let px = project_markers(arm, cameras, joints);
        let mut out = Vec::new();
        for (c, per) in px.iter().enumerate() {
            for (m, p) in per.iter().enumerate() {
                if let Some(p) = p {
                    let e = noise.get(out.len()).copied().unwrap_or([0.0, 0.0]);
                    out.push(MarkerObservation {
                        camera: c,
                        marker: m,
                        pixel: [p[0] + e[0], p[1] + e[1]],
                        sigma_px: None,
                    });
                }
            }
        }
        out
    }

    /// The tool 45 degrees below horizontal: pointing straight down, the plane S turns in
    /// with theta_5 would contain the paper camera's viewing direction, and theta_5 and the
    /// gap would share one observable image direction.
    fn truth() -> Joints {
        Joints { theta_rad: vec![1.0, -0.9, 1.3, -1.185, 0.5], gap_m: 0.03 }
    }

    #[test]
    fn recovers_a_noiseless_pose_from_a_distant_start() {
        let arm = scorbot();
        let cameras = [paper_camera()];
        let obs = observe(&arm, &cameras, &truth(), &[]);
        let far = Joints { theta_rad: vec![0.2, -0.2, 0.6, 0.3, -0.3], gap_m: 0.01 };
        let sol = solve(&arm, &cameras, &obs, Some(&far), &SolveParams::default()).unwrap();
        for (e, t) in sol.joints.theta_rad.iter().zip(&truth().theta_rad) {
            assert!((e - t).abs() < 1e-7, "{:?}", sol.joints);
        }
        assert!((sol.joints.gap_m - 0.03).abs() < 1e-9);
        assert!(sol.converged && sol.consistent && !sol.ambiguous);
        assert!(sol.std.iter().all(Option::is_some), "{:?}", sol.std);
        // And with no start at all.
        let cold = solve(&arm, &cameras, &obs, None, &SolveParams::default()).unwrap();
        assert!((cold.joints.theta_rad[1] - truth().theta_rad[1]).abs() < 1e-7, "{:?}", cold.joints);
    }

    #[test]
    fn the_elbow_flipped_start_reaches_the_same_wrist() {
        let arm = scorbot();
        let x = [1.0, -0.9, 1.3, -1.185, 0.5, 0.03];
        let flipped = &mirror_starts(&arm, &x)[0];
        let (a, b) = (arm.link_frames(&x[..5]), arm.link_frames(&flipped[..5]));
        assert!((a.frames[3].translation.vector - b.frames[3].translation.vector).norm() < 1e-12);
        assert!((a.frames[5].rotation.angle_to(&b.frames[5].rotation)) < 1e-12, "the wrist keeps its attitude");
        assert!((a.frames[2].translation.vector - b.frames[2].translation.vector).norm() > 0.05, "the elbow moved");
    }

    #[test]
    fn never_stays_on_the_mirror() {
        // Start on the elbow-flipped pose: the solver must come back to the true one.
        let arm = scorbot();
        let cameras = [paper_camera()];
        let obs = observe(&arm, &cameras, &truth(), &[]);
        let x = [1.0, -0.9, 1.3, -1.185, 0.5, 0.03];
        let flipped = &mirror_starts(&arm, &x)[0];
        let start = Joints { theta_rad: flipped[..5].to_vec(), gap_m: 0.03 };
        let sol = solve(&arm, &cameras, &obs, Some(&start), &SolveParams::default()).unwrap();
        assert!((sol.joints.theta_rad[2] - 1.3).abs() < 1e-6, "{:?}", sol.joints);
    }

    #[test]
    fn theta_5_is_unobservable_with_the_gripper_closed() {
        let arm = scorbot();
        let cameras = [paper_camera()];
        let closed = Joints { gap_m: 0.0, ..truth() };
        let obs = observe(&arm, &cameras, &closed, &[[0.3, -0.2], [0.1, 0.4], [-0.5, 0.2], [0.2, 0.1]]);
        let sol = solve(&arm, &cameras, &obs, Some(&closed), &SolveParams::default()).unwrap();
        assert!(sol.std[4].is_none(), "theta_5 std {:?}", sol.std);
        assert!(sol.std[..4].iter().all(Option::is_some));
        // Open: determined.
        let obs = observe(&arm, &cameras, &truth(), &[]);
        let sol = solve(&arm, &cameras, &obs, Some(&truth()), &SolveParams::default()).unwrap();
        assert!(sol.std[4].is_some_and(|s| s < 0.05));
    }

    #[test]
    fn too_few_markers_is_reported_not_guessed() {
        let arm = scorbot();
        let cameras = [paper_camera()];
        let obs = observe(&arm, &cameras, &truth(), &[]);
        // P alone: 2 equations for theta_1..theta_3.
        let err = solve(&arm, &cameras, &obs[1..2], Some(&truth()), &SolveParams::default()).unwrap_err();
        assert!(
            matches!(&err, ManipulatorError::TooFewMarkers { equations: 2, needed: 3, missing } if missing == &["B", "R", "S"]),
            "{err}"
        );
        assert!(solve(&arm, &cameras, &[], None, &SolveParams::default()).is_err());
        // B, P, R alone fix theta_1..theta_4; theta_5 and the gap stay unobservable.
        let sol = solve(&arm, &cameras, &obs[..3], Some(&truth()), &SolveParams::default()).unwrap();
        assert!(sol.std[4].is_none() && sol.std[5].is_none());
        assert!((sol.joints.theta_rad[1] - truth().theta_rad[1]).abs() < 1e-6);
    }

    #[test]
    fn markers_no_pose_explains_are_flagged_inconsistent() {
        let arm = scorbot();
        let cameras = [paper_camera()];
        let mut obs = observe(&arm, &cameras, &truth(), &[]);
        // S dragged 80 px away from where any gap can put it relative to R... and B moved too.
        obs[0].pixel[0] += 300.0;
        obs[3].pixel[1] += 400.0;
        let sol = solve(&arm, &cameras, &obs, Some(&truth()), &SolveParams::default()).unwrap();
        assert!(!sol.consistent, "chi2 {} dof {}", sol.chi2, sol.dof);
    }

    #[test]
    fn two_cameras_stack_and_tighten() {
        let arm = scorbot();
        let side = Camera::new(
            Intrinsics { fu: 2500.0, fv: 2500.0, cu: 960.0, cv: 600.0 },
            Distortion { k1: -0.1, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0, ..Distortion::none() },
            Resolution { width: 1920, height: 1200 },
            ispace_core::look_at(
                &nalgebra::Point3::new(1.2, 0.6, 0.5),
                &nalgebra::Point3::new(0.0, 0.1, 0.1),
                &Vector3::z(),
            )
            .unwrap(),
        )
        .unwrap();
        let one = [paper_camera()];
        let two = [paper_camera(), side];
        let a =
            solve(&arm, &one, &observe(&arm, &one, &truth(), &[]), Some(&truth()), &SolveParams::default()).unwrap();
        let b =
            solve(&arm, &two, &observe(&arm, &two, &truth(), &[]), Some(&truth()), &SolveParams::default()).unwrap();
        assert!((b.joints.theta_rad[0] - 1.0).abs() < 1e-7);
        for v in 0..6 {
            assert!(b.std[v].unwrap() < a.std[v].unwrap(), "variable {v}: {:?} vs {:?}", b.std, a.std);
        }
    }

    #[test]
    fn without_the_elbow_marker_the_mirror_is_flagged() {
        // P, R and S fix the wrist and the tool but not the elbow: both elbows fit exactly.
        let arm = scorbot();
        let cameras = [paper_camera()];
        let obs = observe(&arm, &cameras, &truth(), &[]);
        let sol = solve(&arm, &cameras, &obs[1..], Some(&truth()), &SolveParams::default()).unwrap();
        assert!(sol.ambiguous, "{sol:?}");
        let other = sol.alternative.unwrap();
        assert!((other.theta_rad[2] + truth().theta_rad[2]).abs() < 1e-4, "the other elbow: {other:?}");
        // With B the data decide.
        let sol = solve(&arm, &cameras, &obs, Some(&truth()), &SolveParams::default()).unwrap();
        assert!(!sol.ambiguous && sol.alternative.is_none());
    }

    #[test]
    fn chi2_quantile_is_close_to_tables() {
        // Table values of the 99.9 % quantile.
        for (dof, q) in [(2, 13.816), (4, 18.467), (10, 29.588)] {
            assert!((chi2_quantile_999(dof) - q).abs() / q < 0.02, "{dof}: {}", chi2_quantile_999(dof));
        }
    }

    /// The polygon centroid against the centroid of the disc's image integrated by brute
    /// force (ray-plane intersections on a 1/8 px grid), for a tilted sticker close enough
    /// for perspective to move the centroid a visible fraction of a pixel.
    #[test]
    fn projected_disc_centroid_matches_integration() {
        let camera = paper_camera();
        let axis = camera.world_from_camera().rotation * Vector3::z();
        let centre = camera.centre_in_world() + 0.4 * axis + Vector3::new(0.03, -0.02, 0.0);
        // Tilted 60 degrees away from the line of sight.
        let across = axis.cross(&Vector3::x()).normalize();
        let normal = (-axis * 0.5 + across * 0.75f64.sqrt()).normalize();
        let radius = 0.01;
        let polygon = projected_disc_centroid(&camera, &centre, &normal, radius).unwrap();
        let projected = camera.project(&centre).unwrap();
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let span = 140.0;
        let steps = (2.0 * span * 8.0) as i32;
        for i in 0..steps {
            for j in 0..steps {
                let q = Point2::new(
                    projected.x - span + (f64::from(i) + 0.5) / 8.0,
                    projected.y - span + (f64::from(j) + 0.5) / 8.0,
                );
                let Some((origin, dir)) = camera.ray_in_world(&q) else { continue };
                let t = (centre - origin).dot(&normal) / dir.dot(&normal);
                if t > 0.0 && (origin + dir.into_inner() * t - centre).norm() <= radius {
                    n += 1.0;
                    sx += q.x;
                    sy += q.y;
                }
            }
        }
        let brute = Point2::new(sx / n, sy / n);
        let offset = (polygon - projected).norm();
        assert!(offset > 0.5, "perspective moves the centroid: {offset} px");
        assert!((polygon - brute).norm() < 0.02, "polygon {polygon:?}, integrated {brute:?}, centre {projected:?}");
    }

    /// Blob centroids of the stickers (not projections of their centres) with the camera
    /// close: modelled, the pose comes back exactly; ignored, it does not.
    #[test]
    fn disc_centroids_are_modelled() {
        let arm = scorbot();
        let truth = truth();
        let camera = {
            let c = paper_camera();
            let frames = arm.link_frames(&truth.theta_rad);
            let target = arm.marker_position(&frames, 1, truth.gap_m).unwrap();
            // Half the paper's distance: the offsets grow with (r/Z)^2.
            let shift = (target - c.centre_in_world()) * 0.5;
            let pose = nalgebra::IsometryMatrix3::from_parts(
                nalgebra::Translation3::from(c.centre_in_world().coords + shift),
                c.world_from_camera().rotation,
            );
            Camera::new(*c.intrinsics(), Distortion::none(), c.resolution(), pose).unwrap()
        };
        let cameras = [camera];
        let x: Vec<f64> = truth.theta_rad.iter().copied().chain([truth.gap_m]).collect();
        let mut obs = observe(&arm, &cameras, &truth, &[]);
        let offsets = disc_offsets(&arm, &cameras, &obs, &x);
        let largest = offsets.iter().map(|o| o[0].hypot(o[1])).fold(0.0, f64::max);
        assert!(largest > 0.3, "the discs' centroids sit off their centres: {offsets:?}");
        for (o, d) in obs.iter_mut().zip(&offsets) {
            o.pixel = [o.pixel[0] + d[0], o.pixel[1] + d[1]];
        }
        let params = SolveParams { pixel_sigma: 0.1, ..SolveParams::default() };
        let error = |sol: &Solution| {
            sol.joints.theta_rad.iter().zip(&truth.theta_rad).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
        };
        let modelled =
            solve(&arm, &cameras, &obs, Some(&truth), &SolveParams { disc_centroids: true, ..params }).unwrap();
        assert!(error(&modelled) < 1e-6, "{:?}", modelled.joints);
        assert!(modelled.chi2 < 1e-6, "{}", modelled.chi2);
        let ignored = solve(&arm, &cameras, &obs, Some(&truth), &params).unwrap();
        assert!(error(&ignored) > 100.0 * error(&modelled).max(1e-9), "{:?}", ignored.joints);
    }
}

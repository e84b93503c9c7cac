//! D-H parameter identification (seed 002, "D-H parameter identification"): many static poses
//! with known joint readings and observed marker pixels; Levenberg-Marquardt over the chosen
//! description parameters (the paper's eight: a2, d1, dB, dP, a3, dR, d5, d6), with the
//! parameter covariance and the mean square error.
//!
//! Two estimators:
//! - [`identify`] (the paper's): joint readings taken as exact, residuals the reprojection
//!   errors;
//! - [`identify_errors_in_variables`]: the readings are measurements too (encoders have
//!   resolution and backlash), so every pose's true joint values are unknowns with the reading
//!   as a prior of known spread. The normal equations are block-arrow shaped (a few global
//!   parameters, one small block per pose) and are solved by the Schur complement, as in
//!   bundle adjustment.
//!
//! Parameters are named fields of the description (`"dh.2.a"` is a2, joint numbers from 1;
//! `"marker.B.offset.z"`), with an optional leading `-` for a field that holds minus the
//! parameter, and several fields per parameter when one length appears twice (the Scorbot's
//! d5 is both the roll-axis offset and the height of the R sticker on the roll housing).

use ispace_core::Camera;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::ManipulatorError;
use super::arm::Arm;
use super::format::{MarkersJson, Setup, SetupJson};
use super::solve::{MarkerObservation, whitened_reprojection};

/// A named parameter and the description fields it sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterJson {
    /// Name in reports ("a2").
    pub name: String,
    /// Fields: `dh.<joint>.<a|d|alpha|theta_offset>` or `marker.<name>.offset.<x|y|z>`, each
    /// with an optional leading `-`.
    pub targets: Vec<String>,
}

/// One static pose: the joint readings and the marker pixels.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StaticPoseJson {
    /// Joint readings (rad).
    pub theta: Vec<f64>,
    /// Gripper gap reading (m).
    #[serde(default)]
    pub gap: f64,
    /// Marker pixels, as in a solve frame.
    pub markers: MarkersJson,
}

/// The `ispace manipulator identify` input: the nominal setup (as in the solve file), the
/// parameters to identify, and the static poses. `joint_sigma_rad` and `gap_sigma_m` are the
/// readings' spreads for the errors-in-variables estimator.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IdentifyJson {
    /// Nominal arm, base, camera(s), pixel noise.
    #[serde(flatten)]
    pub setup: SetupJson,
    /// Joint reading spread (rad); default 0.001.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_sigma_rad: Option<f64>,
    /// Gap reading spread (m); default 0.0005.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_sigma_m: Option<f64>,
    /// What to identify.
    pub parameters: Vec<ParameterJson>,
    /// The poses.
    pub poses: Vec<StaticPoseJson>,
}

/// Where a parameter lives.
#[derive(Debug, Clone, PartialEq)]
enum Field {
    Dh { row: usize, which: DhField },
    MarkerOffset { marker: usize, axis: usize },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum DhField {
    A,
    D,
    Alpha,
    ThetaOffset,
}

/// Central-difference step of the parameter Jacobian (1 µm, or 1 µrad).
const FD_STEP: f64 = 1e-6;

/// An arm at some parameters and at each parameter moved either way by [`FD_STEP`].
struct ParameterArms {
    arm: Arm,
    plus: Vec<Arm>,
    minus: Vec<Arm>,
}

/// A parameter: its fields with their signs.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Name.
    pub name: String,
    fields: Vec<(f64, Field)>,
}

fn parse_target(arm: &Arm, target: &str) -> Result<(f64, Field), ManipulatorError> {
    let bad = || {
        ManipulatorError::Identification(format!(
            "target {target:?}: expected dh.<joint>.<a|d|alpha|theta_offset> or marker.<name>.offset.<x|y|z>"
        ))
    };
    let (sign, path) = match target.strip_prefix('-') {
        Some(rest) => (-1.0, rest),
        None => (1.0, target),
    };
    let parts: Vec<&str> = path.split('.').collect();
    let field = match parts.as_slice() {
        ["dh", joint, which] => {
            let row = joint.parse::<usize>().ok().filter(|j| (1..=arm.dh.len()).contains(j)).ok_or_else(bad)? - 1;
            let which = match *which {
                "a" => DhField::A,
                "d" => DhField::D,
                "alpha" => DhField::Alpha,
                "theta_offset" => DhField::ThetaOffset,
                _ => return Err(bad()),
            };
            Field::Dh { row, which }
        }
        ["marker", name, "offset", axis] => {
            let marker = arm.marker_index(name).ok_or_else(|| ManipulatorError::UnknownMarker((*name).into()))?;
            let axis = ["x", "y", "z"].iter().position(|a| a == axis).ok_or_else(bad)?;
            Field::MarkerOffset { marker, axis }
        }
        _ => return Err(bad()),
    };
    Ok((sign, field))
}

fn field_mut<'a>(arm: &'a mut Arm, field: &Field) -> &'a mut f64 {
    match *field {
        Field::Dh { row, which } => {
            let r = &mut arm.dh[row];
            match which {
                DhField::A => &mut r.a_m,
                DhField::D => &mut r.d_m,
                DhField::Alpha => &mut r.alpha_rad,
                DhField::ThetaOffset => &mut r.theta_offset_rad,
            }
        }
        Field::MarkerOffset { marker, axis } => &mut arm.markers[marker].offset_m[axis],
    }
}

impl Parameter {
    /// Parses a parameter against an arm.
    pub fn parse(arm: &Arm, json: &ParameterJson) -> Result<Self, ManipulatorError> {
        if json.targets.is_empty() {
            return Err(ManipulatorError::Identification(format!("parameter {} has no targets", json.name)));
        }
        let fields = json.targets.iter().map(|t| parse_target(arm, t)).collect::<Result<_, _>>()?;
        Ok(Self { name: json.name.clone(), fields })
    }

    /// Its value in `arm` (from the first field).
    pub fn value(&self, arm: &Arm) -> f64 {
        let mut copy = arm.clone();
        let (sign, field) = &self.fields[0];
        sign * *field_mut(&mut copy, field)
    }

    /// Sets every field of the parameter in `arm`.
    pub fn set(&self, arm: &mut Arm, value: f64) {
        for (sign, field) in &self.fields {
            *field_mut(arm, field) = sign * value;
        }
    }
}

/// One static pose in the solver's types.
#[derive(Debug, Clone)]
pub struct StaticPose {
    /// Joint readings then the gap reading.
    pub reading: Vec<f64>,
    /// Marker pixels.
    pub observations: Vec<MarkerObservation>,
}

/// An identification problem, checked.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The nominal setup (arm, cameras).
    pub setup: Setup,
    /// Parameters to identify.
    pub parameters: Vec<Parameter>,
    /// The poses.
    pub poses: Vec<StaticPose>,
    /// Joint reading spread (rad).
    pub joint_sigma_rad: f64,
    /// Gap reading spread (m).
    pub gap_sigma_m: f64,
}

impl IdentifyJson {
    /// Checks and converts the input.
    pub fn problem(&self) -> Result<Identification, ManipulatorError> {
        let setup = self.setup.setup()?;
        let parameters: Vec<Parameter> =
            self.parameters.iter().map(|p| Parameter::parse(&setup.arm, p)).collect::<Result<_, _>>()?;
        if parameters.is_empty() {
            return Err(ManipulatorError::Identification("no parameters to identify".into()));
        }
        let n = setup.arm.joint_count();
        let poses = self
            .poses
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if p.theta.len() != n || p.theta.iter().chain([&p.gap]).any(|v| !v.is_finite()) {
                    return Err(ManipulatorError::Identification(format!(
                        "pose {i}: need {n} finite joint readings and a gap"
                    )));
                }
                let observations = setup
                    .marker_pixels(&p.markers)?
                    .into_iter()
                    .map(|(camera, marker, pixel)| MarkerObservation { camera, marker, pixel, sigma_px: None })
                    .collect();
                let mut reading = p.theta.clone();
                reading.push(p.gap);
                Ok(StaticPose { reading, observations })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let equations: usize = poses.iter().map(|p| 2 * p.observations.len()).sum();
        if equations <= parameters.len() {
            return Err(ManipulatorError::Identification(format!(
                "{equations} marker equations for {} parameters: add poses",
                parameters.len()
            )));
        }
        let positive = |v: Option<f64>, default: f64, name: &str| match v.unwrap_or(default) {
            s if s.is_finite() && s > 0.0 => Ok(s),
            s => Err(ManipulatorError::Identification(format!("{name} must be positive, got {s}"))),
        };
        Ok(Identification {
            joint_sigma_rad: positive(self.joint_sigma_rad, 0.001, "joint_sigma_rad")?,
            gap_sigma_m: positive(self.gap_sigma_m, 0.0005, "gap_sigma_m")?,
            setup,
            parameters,
            poses,
        })
    }
}

/// The identified parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentifiedParameter {
    /// Name.
    pub name: String,
    /// Nominal value (m or rad).
    pub nominal: f64,
    /// Estimate.
    pub estimate: f64,
    /// Diagonal of the covariance (m² or rad²).
    pub variance: f64,
}

/// What an identification reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentificationReport {
    /// Method: "least-squares" or "errors-in-variables".
    pub method: &'static str,
    /// Per parameter.
    pub parameters: Vec<IdentifiedParameter>,
    /// Mean square reprojection error per residual, SSR / (N - p) (px²), the paper's MSE.
    pub mse_px2: f64,
    /// RMS reprojection residual (px).
    pub rms_px: f64,
    /// LM iterations.
    pub iterations: usize,
    /// Poses used.
    pub poses: usize,
}

impl Identification {
    fn arm_with(&self, beta: &[f64]) -> Arm {
        let mut arm = self.setup.arm.clone();
        for (p, v) in self.parameters.iter().zip(beta) {
            p.set(&mut arm, *v);
        }
        arm
    }

    fn nominal(&self) -> Vec<f64> {
        self.parameters.iter().map(|p| p.value(&self.setup.arm)).collect()
    }

    fn cameras(&self) -> &[Camera] {
        &self.setup.cameras
    }

    /// The arm at parameters `beta`, and at each parameter moved by ±[`FD_STEP`]: built once
    /// per evaluation, shared by every pose.
    fn arms_at(&self, beta: &[f64]) -> ParameterArms {
        let moved = |k: usize, by: f64| {
            let mut b = beta.to_vec();
            b[k] += by;
            self.arm_with(&b)
        };
        ParameterArms {
            arm: self.arm_with(beta),
            plus: (0..beta.len()).map(|k| moved(k, FD_STEP)).collect(),
            minus: (0..beta.len()).map(|k| moved(k, -FD_STEP)).collect(),
        }
    }

    /// Whitened residuals of pose `i` at the parameters of `arms` and joint values `x`, with
    /// the Jacobian in `x` and (by central differences) in the parameters.
    fn pose_terms(
        &self,
        arms: &ParameterArms,
        i: usize,
        x: &[f64],
    ) -> Option<(DVector<f64>, DMatrix<f64>, DMatrix<f64>)> {
        let pose = &self.poses[i];
        let sigma = self.setup.pixel_sigma;
        let (r, jx) = whitened_reprojection(&arms.arm, self.cameras(), &pose.observations, x, sigma)?;
        let mut jb = DMatrix::zeros(r.len(), arms.plus.len());
        for (k, (plus, minus)) in arms.plus.iter().zip(&arms.minus).enumerate() {
            let (rp, _) = whitened_reprojection(plus, self.cameras(), &pose.observations, x, sigma)?;
            let (rm, _) = whitened_reprojection(minus, self.cameras(), &pose.observations, x, sigma)?;
            jb.set_column(k, &((rp - rm) / (2.0 * FD_STEP)));
        }
        Some((r, jx, jb))
    }

    fn reading_sigma(&self, v: usize) -> f64 {
        if v + 1 < self.setup.arm.variable_count() { self.joint_sigma_rad } else { self.gap_sigma_m }
    }

    fn report(
        &self,
        method: &'static str,
        beta: &[f64],
        covariance: &DMatrix<f64>,
        ssr_whitened: f64,
        iterations: usize,
    ) -> IdentificationReport {
        let equations: usize = self.poses.iter().map(|p| 2 * p.observations.len()).sum();
        let ssr_px2 = ssr_whitened * self.setup.pixel_sigma.powi(2);
        IdentificationReport {
            method,
            parameters: self
                .parameters
                .iter()
                .zip(self.nominal())
                .enumerate()
                .map(|(k, (p, nominal))| IdentifiedParameter {
                    name: p.name.clone(),
                    nominal,
                    estimate: beta[k],
                    variance: covariance[(k, k)],
                })
                .collect(),
            mse_px2: ssr_px2 / (equations - beta.len()) as f64,
            rms_px: (ssr_px2 / equations as f64).sqrt(),
            iterations,
            poses: self.poses.len(),
        }
    }
}

fn unidentifiable(names: &[Parameter]) -> ManipulatorError {
    ManipulatorError::Identification(format!(
        "the poses do not determine every parameter of [{}] (singular normal equations): vary the joints more, or drop one of two parameters that only act together",
        names.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
    ))
}

/// Refuses normal equations whose correlation matrix is numerically singular: two parameters
/// that only act together (a Cholesky factorisation alone succeeds on round-off).
fn check_identifiable(information: &DMatrix<f64>, parameters: &[Parameter]) -> Result<(), ManipulatorError> {
    let p = information.nrows();
    let scale: Vec<f64> = (0..p).map(|k| 1.0 / information[(k, k)].max(1e-300).sqrt()).collect();
    let correlation = DMatrix::from_fn(p, p, |a, b| information[(a, b)] * scale[a] * scale[b]);
    let eigen = correlation.symmetric_eigenvalues();
    let (lo, hi) = eigen.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    if lo.is_nan() || lo <= 1e-10 * hi {
        return Err(unidentifiable(parameters));
    }
    Ok(())
}

/// The paper's estimator: joint readings exact, LM over the parameters on the reprojection
/// residuals. The covariance is `MSE (JᵀJ)⁻¹` with the Jacobian in pixels.
pub fn identify(problem: &Identification) -> Result<IdentificationReport, ManipulatorError> {
    let mut beta = problem.nominal();
    let p = beta.len();
    let evaluate = |beta: &[f64]| -> Option<(f64, DMatrix<f64>, DVector<f64>)> {
        let mut jtj = DMatrix::zeros(p, p);
        let mut jtr = DVector::zeros(p);
        let mut ssr = 0.0;
        let arms = problem.arms_at(beta);
        for (i, pose) in problem.poses.iter().enumerate() {
            let (r, _, jb) = problem.pose_terms(&arms, i, &pose.reading)?;
            ssr += r.norm_squared();
            jtj += jb.transpose() * &jb;
            jtr += jb.transpose() * &r;
        }
        Some((ssr, jtj, jtr))
    };
    let bad_start = || ManipulatorError::Identification("a marker is behind a camera at the nominal parameters".into());
    let (mut ssr, mut jtj, mut jtr) = evaluate(&beta).ok_or_else(bad_start)?;
    check_identifiable(&jtj, &problem.parameters)?;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    while iterations < 100 {
        iterations += 1;
        let mut a = jtj.clone();
        for k in 0..p {
            a[(k, k)] *= 1.0 + lambda;
        }
        let delta = a.cholesky().ok_or_else(|| unidentifiable(&problem.parameters))?.solve(&(-&jtr));
        let candidate: Vec<f64> = beta.iter().zip(delta.iter()).map(|(b, d)| b + d).collect();
        match evaluate(&candidate) {
            Some((s, j2, r2)) if s < ssr => {
                let done = (ssr - s) / ssr.max(1e-300) < 1e-12 || delta.amax() < 1e-12;
                (beta, ssr, jtj, jtr) = (candidate, s, j2, r2);
                lambda = (lambda / 10.0).max(1e-12);
                if done {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e10 {
                    break;
                }
            }
        }
    }
    let equations: usize = problem.poses.iter().map(|p| 2 * p.observations.len()).sum();
    // Whitened residuals: MSE in sigma² units scales the inverse information.
    let mse_whitened = ssr / (equations - p) as f64;
    let covariance = jtj.try_inverse().ok_or_else(|| unidentifiable(&problem.parameters))? * mse_whitened;
    Ok(problem.report("least-squares", &beta, &covariance, ssr, iterations))
}

/// Errors-in-variables: parameters and every pose's true joint values, residuals the
/// reprojection errors over `pixel_sigma` and the readings' deviations over their sigmas.
/// LM with the Schur complement on the parameter block.
pub fn identify_errors_in_variables(problem: &Identification) -> Result<IdentificationReport, ManipulatorError> {
    let mut beta = problem.nominal();
    let p = beta.len();
    let nv = problem.setup.arm.variable_count();
    let mut xs: Vec<Vec<f64>> = problem.poses.iter().map(|pose| pose.reading.clone()).collect();
    type Terms = Vec<(DVector<f64>, DMatrix<f64>, DMatrix<f64>)>;
    let evaluate = |beta: &[f64], xs: &[Vec<f64>]| -> Option<(f64, Terms)> {
        let mut cost = 0.0;
        let mut terms = Vec::with_capacity(xs.len());
        let arms = problem.arms_at(beta);
        for (i, x) in xs.iter().enumerate() {
            let t = problem.pose_terms(&arms, i, x)?;
            cost += t.0.norm_squared();
            for (v, (value, reading)) in x.iter().zip(&problem.poses[i].reading).enumerate() {
                cost += ((value - reading) / problem.reading_sigma(v)).powi(2);
            }
            terms.push(t);
        }
        Some((cost, terms))
    };
    let bad_start = || ManipulatorError::Identification("a marker is behind a camera at the nominal parameters".into());
    let (mut cost, mut terms) = evaluate(&beta, &xs).ok_or_else(bad_start)?;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut done = false;
    let schur_at_solution = loop {
        // Normal equations, block by block.
        let mut h_bb = DMatrix::zeros(p, p);
        let mut g_b = DVector::zeros(p);
        let mut blocks = Vec::with_capacity(xs.len());
        for (i, (r, jx, jb)) in terms.iter().enumerate() {
            let mut h_xx = jx.transpose() * jx;
            let mut g_x = jx.transpose() * r;
            for v in 0..nv {
                let s = problem.reading_sigma(v);
                h_xx[(v, v)] += 1.0 / (s * s);
                g_x[v] += (xs[i][v] - problem.poses[i].reading[v]) / (s * s);
            }
            h_bb += jb.transpose() * jb;
            g_b += jb.transpose() * r;
            blocks.push((h_xx, jb.transpose() * jx, g_x));
        }
        // The parameter step, the pose steps and the Schur complement.
        type Step = (DVector<f64>, Vec<DVector<f64>>, DMatrix<f64>);
        let damped_solve = |lambda: f64| -> Option<Step> {
            let mut s = h_bb.clone();
            for k in 0..p {
                s[(k, k)] *= 1.0 + lambda;
            }
            let mut rhs = -&g_b;
            let mut inverses = Vec::with_capacity(blocks.len());
            for (h_xx, h_bx, g_x) in &blocks {
                let mut a = h_xx.clone();
                for v in 0..nv {
                    a[(v, v)] *= 1.0 + lambda;
                }
                let inv = a.cholesky()?.inverse();
                s -= h_bx * &inv * h_bx.transpose();
                rhs += h_bx * (&inv * g_x);
                inverses.push(inv);
            }
            let d_beta = s.clone().cholesky()?.solve(&rhs);
            let d_xs = blocks
                .iter()
                .zip(&inverses)
                .map(|((_, h_bx, g_x), inv)| -(inv * (g_x + h_bx.transpose() * &d_beta)))
                .collect();
            Some((d_beta, d_xs, s))
        };
        if done || iterations >= 100 {
            // The parameters' covariance: the inverse of the undamped Schur complement.
            break damped_solve(0.0).map(|(_, _, s)| s);
        }
        iterations += 1;
        if iterations == 1 {
            // The parameters' information with the joints free: what the poses determine.
            let s = damped_solve(0.0).map(|(_, _, s)| s).ok_or_else(|| unidentifiable(&problem.parameters))?;
            check_identifiable(&s, &problem.parameters)?;
        }
        let Some((d_beta, d_xs, _)) = damped_solve(lambda) else {
            return Err(unidentifiable(&problem.parameters));
        };
        let beta_new: Vec<f64> = beta.iter().zip(d_beta.iter()).map(|(b, d)| b + d).collect();
        let xs_new: Vec<Vec<f64>> =
            xs.iter().zip(&d_xs).map(|(x, d)| x.iter().zip(d.iter()).map(|(a, b)| a + b).collect()).collect();
        match evaluate(&beta_new, &xs_new) {
            Some((c, t)) if c < cost => {
                done = (cost - c) / cost.max(1e-300) < 1e-12;
                (beta, xs, cost, terms) = (beta_new, xs_new, c, t);
                lambda = (lambda / 10.0).max(1e-12);
            }
            _ => {
                lambda *= 10.0;
                done = lambda > 1e10;
            }
        }
    };
    let covariance =
        schur_at_solution.and_then(|s| s.try_inverse()).ok_or_else(|| unidentifiable(&problem.parameters))?;
    let reprojection_ssr: f64 = terms.iter().map(|(r, _, _)| r.norm_squared()).sum();
    Ok(problem.report("errors-in-variables", &beta, &covariance, reprojection_ssr, iterations))
}

/// The paper's eight parameters (equation (26)) for the shipped Scorbot description
/// ([`super::arm::scorbot`]): d5 sets both the roll frame's offset and the height of R on the
/// roll housing; dB and dP are the depths of B and P below their links' z axes.
pub fn scorbot_parameters() -> Vec<ParameterJson> {
    let p = |name: &str, targets: &[&str]| ParameterJson {
        name: name.into(),
        targets: targets.iter().map(|t| (*t).into()).collect(),
    };
    vec![
        p("a2", &["dh.2.a"]),
        p("d1", &["dh.1.d"]),
        p("dB", &["-marker.B.offset.z"]),
        p("dP", &["-marker.P.offset.z"]),
        p("a3", &["dh.3.a"]),
        p("dR", &["marker.R.offset.y"]),
        p("d5", &["dh.5.d", "marker.R.offset.z"]),
        p("d6", &["marker.S.offset.z"]),
    ]
}

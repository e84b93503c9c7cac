//! Scoring the solver on a sequence with known joints: per variable the RMSE beside the
//! Cramer-Rao bound of the same frames, and the paper's MAD / RMSE / MAPE (Tables 4, 5).

use std::time::Instant;

use ispace_core::Camera;
use serde::Serialize;

use super::arm::{Arm, Joints};
use super::metrics::{ErrorStats, error_stats};
use super::solve::{MarkerObservation, SolveParams, cramer_rao, mirror_starts, roll_joints, solve_reacquiring};

/// A frame with its truth.
#[derive(Debug, Clone)]
pub struct TruthFrame {
    /// Time (ns).
    pub timestamp_ns: i64,
    /// The true (commanded) joints.
    pub truth: Joints,
    /// Marker pixels.
    pub observations: Vec<MarkerObservation>,
}

/// One variable's figures. Angles in degrees, the gap in millimetres, as the paper reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariableReport {
    /// "theta1" .. "gap".
    pub name: String,
    /// Frames scored: reported by the solver and, for the roll and the gap, with the gripper
    /// open (gap at least `min_gap_for_roll_m`).
    pub frames: usize,
    /// Frames (of all, scored or not) where the solver said the variable is not determined.
    pub unobservable_frames: usize,
    /// MAD, RMSE, MAPE against the truth.
    pub stats: Option<ErrorStats>,
    /// RMS of the per-frame Cramer-Rao standard deviations over the scored frames.
    pub crb_rmse: Option<f64>,
    /// RMSE over the bound.
    pub ratio: Option<f64>,
}

/// A whole sequence's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceReport {
    /// Per variable.
    pub variables: Vec<VariableReport>,
    /// The gap's error while the gripper is closed (below `min_gap_for_roll_m`), in mm: the
    /// bound `gap >= 0` makes it a one-sided (biased) estimate there, outside the bound's
    /// reach.
    pub closed_gap: Option<ErrorStats>,
    /// Frames solved.
    pub frames: usize,
    /// Frames the solver refused (too few markers, ...).
    pub failed: usize,
    /// Frames flagged ambiguous.
    pub ambiguous: usize,
    /// Frames whose estimate is nearer the elbow-flipped truth than the truth.
    pub on_mirror: usize,
    /// Frames whose chi-square test failed.
    pub inconsistent: usize,
    /// Mean solve time per frame (µs), warm-started.
    pub mean_solve_us: f64,
    /// Slowest frame (µs).
    pub max_solve_us: f64,
}

/// Solves every frame in order (each from the previous solution) and scores it.
pub fn evaluate(
    arm: &Arm,
    cameras: &[Camera],
    frames: &[TruthFrame],
    params: &SolveParams,
    min_gap_for_roll_m: f64,
) -> SequenceReport {
    let n = arm.joint_count();
    let nv = arm.variable_count();
    let mut pairs: Vec<Vec<(f64, f64)>> = vec![Vec::new(); nv];
    let mut bound: Vec<Vec<f64>> = vec![Vec::new(); nv];
    let mut unobservable = vec![0; nv];
    let mut closed_gap = Vec::new();
    let (mut failed, mut ambiguous, mut on_mirror, mut inconsistent) = (0, 0, 0, 0);
    let mut previous: Option<Joints> = None;
    let mut held: Vec<bool> = Vec::new();
    let mut times = Vec::with_capacity(frames.len());
    for frame in frames {
        let started = Instant::now();
        let result = solve_reacquiring(arm, cameras, &frame.observations, previous.as_ref(), &held, params);
        times.push(started.elapsed().as_secs_f64() * 1e6);
        let Ok(sol) = result else {
            failed += 1;
            continue;
        };
        ambiguous += usize::from(sol.ambiguous);
        inconsistent += usize::from(!sol.consistent);
        let mut truth_x = frame.truth.theta_rad.clone();
        truth_x.push(frame.truth.gap_m);
        let distance = |a: &[f64], b: &[f64]| a.iter().zip(b).take(n).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        let mut est_x = sol.joints.theta_rad.clone();
        est_x.push(sol.joints.gap_m);
        if mirror_starts(arm, &truth_x).iter().any(|m| distance(&est_x, m) < distance(&est_x, &truth_x)) {
            on_mirror += 1;
        }
        let crb = cramer_rao(arm, cameras, &frame.observations, &frame.truth, params.pixel_sigma);
        let rolls = roll_joints(arm, &frame.observations);
        let closed = frame.truth.gap_m < min_gap_for_roll_m;
        for v in 0..nv {
            if sol.std[v].is_none() {
                unobservable[v] += 1;
            }
            // The roll and the gap are polar coordinates of the finger's offset: scored, like
            // the paper's figures imply, only while the gripper is open.
            if closed && (v == n || rolls.contains(&v)) {
                if v == n {
                    closed_gap.push((truth_x[v] * 1000.0, est_x[v] * 1000.0));
                }
                continue;
            }
            if sol.std[v].is_none() {
                continue;
            }
            let unit = if v < n { 180.0 / std::f64::consts::PI } else { 1000.0 };
            pairs[v].push((truth_x[v] * unit, est_x[v] * unit));
            if let Some(c) = &crb {
                let over = if rolls.contains(&v) { frame.truth.gap_m * frame.truth.gap_m } else { 1.0 };
                bound[v].push(c[(v, v)] / over * unit * unit);
            }
        }
        held = sol.std.iter().map(Option::is_none).collect();
        previous = Some(sol.joints);
    }
    let variables = (0..nv)
        .map(|v| {
            let stats = error_stats(&pairs[v]);
            let crb_rmse = (!bound[v].is_empty() && bound[v].len() == pairs[v].len())
                .then(|| (bound[v].iter().sum::<f64>() / bound[v].len() as f64).sqrt());
            VariableReport {
                name: if v < n { format!("theta{}", v + 1) } else { "gap".into() },
                frames: pairs[v].len(),
                unobservable_frames: unobservable[v],
                ratio: stats.zip(crb_rmse).map(|(s, c)| s.rmse / c),
                stats,
                crb_rmse,
            }
        })
        .collect();
    let mean_solve_us = times.iter().sum::<f64>() / times.len().max(1) as f64;
    SequenceReport {
        variables,
        closed_gap: error_stats(&closed_gap),
        frames: frames.len(),
        failed,
        ambiguous,
        on_mirror,
        inconsistent,
        mean_solve_us,
        max_solve_us: times.iter().copied().fold(0.0, f64::max),
    }
}

//! Scoring results against ground truth: position errors, detections, depth errors.

use crate::track::TrackState;
use ispace_core::GroundTruthRow;
use nalgebra::Point3;

/// A candidate farther than this (XY, m) from a true robot does not count as finding it:
/// about half a robot's length.
pub const MATCH_GATE_M: f64 = 0.25;

/// Matched pairs `(XY distance, estimate, truth)`, and per estimate and per true robot
/// whether it was matched.
type Matching = (Vec<(f64, usize, usize)>, Vec<bool>, Vec<bool>);

/// Matches estimates to true robots greedily, closest pairs first, within [`MATCH_GATE_M`]
/// in XY. Returns the pairs `(XY distance, estimate, truth)` and which of each were used.
fn match_nearest(estimates: &[Point3<f64>], truth: &[GroundTruthRow]) -> Matching {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (e, p) in estimates.iter().enumerate() {
        for (t, row) in truth.iter().enumerate() {
            let d = ((p.x - row.position_m[0]).powi(2) + (p.y - row.position_m[1]).powi(2)).sqrt();
            if d <= MATCH_GATE_M {
                pairs.push((d, e, t));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_e, mut used_t) = (vec![false; estimates.len()], vec![false; truth.len()]);
    let mut matched = Vec::new();
    for (d, e, t) in pairs {
        if used_e[e] || used_t[t] {
            continue;
        }
        used_e[e] = true;
        used_t[t] = true;
        matched.push((d, e, t));
    }
    (matched, used_e, used_t)
}

/// Running scores of robot positions against ground truth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PositionScores {
    /// Frame-sets that have at least one true robot.
    pub frames_with_robots: usize,
    /// Of those, frame-sets where every true robot was matched.
    pub frames_all_found: usize,
    /// XY error of every matched robot (m).
    pub xy_errors_m: Vec<f64>,
    /// 3-D error of every matched robot (m).
    pub xyz_errors_m: Vec<f64>,
    /// True robots without a match.
    pub missed: usize,
    /// Estimates without a true robot.
    pub false_positives: usize,
}

fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

impl PositionScores {
    /// Adds one frame-set: estimates are matched greedily to the nearest true robot (XY)
    /// within [`MATCH_GATE_M`], closest pairs first.
    pub fn add(&mut self, estimates: &[Point3<f64>], truth: &[GroundTruthRow]) {
        let (pairs, used_e, used_t) = match_nearest(estimates, truth);
        for (d, e, t) in pairs {
            self.xy_errors_m.push(d);
            let p = &estimates[e];
            let q = truth[t].position_m;
            self.xyz_errors_m.push(((p.x - q[0]).powi(2) + (p.y - q[1]).powi(2) + (p.z - q[2]).powi(2)).sqrt());
        }
        let missed = used_t.iter().filter(|u| !**u).count();
        self.missed += missed;
        self.false_positives += used_e.iter().filter(|u| !**u).count();
        if !truth.is_empty() {
            self.frames_with_robots += 1;
            self.frames_all_found += usize::from(missed == 0);
        }
    }

    /// Median XY error (m).
    pub fn median_xy_m(&self) -> Option<f64> {
        median(&self.xy_errors_m)
    }

    /// Median 3-D error (m).
    pub fn median_xyz_m(&self) -> Option<f64> {
        median(&self.xyz_errors_m)
    }

    /// Fraction of robot frame-sets in which every robot was found.
    pub fn all_found_fraction(&self) -> f64 {
        if self.frames_with_robots == 0 { 1.0 } else { self.frames_all_found as f64 / self.frames_with_robots as f64 }
    }

    /// One line for people.
    pub fn summary(&self) -> String {
        let mm = |v: Option<f64>| v.map_or_else(|| "n/a".to_owned(), |m| format!("{:.1} mm", m * 1e3));
        format!(
            "all robots found in {}/{} frame-sets ({:.1} %), median error {} XY, {} 3D, {} missed, {} false",
            self.frames_all_found,
            self.frames_with_robots,
            100.0 * self.all_found_fraction(),
            mm(self.median_xy_m()),
            mm(self.median_xyz_m()),
            self.missed,
            self.false_positives
        )
    }
}

/// Bin width of [`ErrorHistogram`] (m).
pub const ERROR_BIN_M: f64 = 1e-4;

/// Absolute errors counted in 0.1 mm bins up to 1 m (larger ones in the last bin): a median
/// exact to a tenth of a millimetre in constant memory, however long the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorHistogram {
    bins: Vec<u64>,
    count: u64,
}

impl Default for ErrorHistogram {
    fn default() -> Self {
        Self { bins: vec![0; 10_000], count: 0 }
    }
}

impl ErrorHistogram {
    /// Counts one absolute error (m).
    pub fn add(&mut self, error_m: f64) {
        let last = self.bins.len() - 1;
        let bin = ((error_m.abs() / ERROR_BIN_M) as usize).min(last);
        self.bins[bin] += 1;
        self.count += 1;
    }

    /// Number of errors counted.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The median (centre of its bin), when anything was counted.
    pub fn median_m(&self) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let half = self.count.div_ceil(2);
        let mut seen = 0;
        for (i, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= half {
                return Some((i as f64 + 0.5) * ERROR_BIN_M);
            }
        }
        None
    }

    /// Counts the absolute depth errors inside a true robot mask where an estimate exists.
    pub fn add_depth_errors(&mut self, estimate: &[f32], truth: &[f32], truth_mask: &[u8]) {
        for ((e, t), m) in estimate.iter().zip(truth).zip(truth_mask) {
            if *m != 0 && *e > 0.0 && *t > 0.0 {
                self.add(f64::from((e - t).abs()));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(x: f64, y: f64) -> GroundTruthRow {
        GroundTruthRow {
            timestamp_ns: 0,
            robot: 1,
            position_m: [x, y, 0.15],
            yaw_rad: 0.0,
            velocity_m_s: [0.0; 3],
            angular_velocity_rad_s: [0.0; 3],
        }
    }

    #[test]
    fn greedy_matching_counts_misses_and_false_positives() {
        let mut scores = PositionScores::default();
        scores.add(&[Point3::new(0.01, 0.0, 0.15), Point3::new(2.0, 2.0, 0.1)], &[row(0.0, 0.0), row(1.0, 0.0)]);
        assert_eq!(scores.xy_errors_m.len(), 1);
        assert!((scores.xy_errors_m[0] - 0.01).abs() < 1e-12);
        assert_eq!((scores.missed, scores.false_positives, scores.frames_all_found), (1, 1, 0));
        scores.add(&[], &[]);
        assert_eq!(scores.frames_with_robots, 1);
        let mut depth = ErrorHistogram::default();
        depth.add_depth_errors(&[1.0, 0.0, 2.5], &[1.1, 1.0, 2.0], &[1, 1, 0]);
        assert_eq!(depth.count(), 1);
        assert!((depth.median_m().unwrap() - 0.1).abs() <= ERROR_BIN_M);
        let mut h = ErrorHistogram::default();
        for e in [0.003, 0.001, 0.002, 5.0] {
            h.add(e);
        }
        assert!((h.median_m().unwrap() - 0.002).abs() <= ERROR_BIN_M, "{:?}", h.median_m());
    }
}

/// Scores of a tracked trajectory against ground truth (`ispace locate`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrajectoryScores {
    /// Squared XY position errors (m²) of matched robots.
    pub xy_sq: Vec<f64>,
    /// Squared 3-D position errors (m²).
    pub xyz_sq: Vec<f64>,
    /// Squared velocity errors (m² per frame²), where a velocity was reported.
    pub velocity_sq: Vec<f64>,
    /// Squared yaw-rate errors ((rad/s)²).
    pub yaw_rate_sq: Vec<f64>,
    /// Squared heading errors (rad², wrapped to a half turn).
    pub yaw_sq: Vec<f64>,
    /// Matched robot-frames whose heading is more than a quarter turn off (the front
    /// taken for the back).
    pub yaw_flipped: usize,
    /// True robots without an estimate.
    pub missed: usize,
    /// Estimates without a true robot.
    pub false_positives: usize,
    /// Times a true robot's matched id changed.
    pub id_switches: usize,
    /// True robot-frames.
    pub truth_count: usize,
    last_id: std::collections::HashMap<u32, u32>,
}

fn rms(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| (values.iter().sum::<f64>() / values.len() as f64).sqrt())
}

impl TrajectoryScores {
    /// Adds one frame-set's tracks (`frame_s`: the frame period, for errors per frame); the
    /// yaw rate scored is the tracks' angular velocity about z.
    pub fn add(&mut self, estimates: &[TrackState], truth: &[GroundTruthRow], frame_s: f64) {
        let positions: Vec<Point3<f64>> = estimates.iter().map(|e| e.position_m).collect();
        let (pairs, used_e, used_t) = match_nearest(&positions, truth);
        for (d, e, t) in pairs {
            let (est, row) = (&estimates[e], &truth[t]);
            self.xy_sq.push(d * d);
            let dz = est.position_m.z - row.position_m[2];
            self.xyz_sq.push(d * d + dz * dz);
            let dv = est.velocity_m_s - nalgebra::Vector3::from(row.velocity_m_s);
            self.velocity_sq.push((dv * frame_s).norm_squared());
            self.yaw_rate_sq.push((est.angular_velocity_rad_s.z - row.angular_velocity_rad_s[2]).powi(2));
            let yaw_error = angle_difference(est.yaw_rad, row.yaw_rad);
            self.yaw_sq.push(yaw_error * yaw_error);
            self.yaw_flipped += usize::from(yaw_error.abs() > std::f64::consts::FRAC_PI_2);
            if let Some(previous) = self.last_id.insert(row.robot, est.id)
                && previous != est.id
            {
                self.id_switches += 1;
            }
        }
        self.truth_count += truth.len();
        self.missed += used_t.iter().filter(|u| !**u).count();
        self.false_positives += used_e.iter().filter(|u| !**u).count();
    }

    /// Position RMSE in the floor plane (m).
    pub fn rmse_xy_m(&self) -> Option<f64> {
        rms(&self.xy_sq)
    }

    /// 3-D position RMSE (m).
    pub fn rmse_xyz_m(&self) -> Option<f64> {
        rms(&self.xyz_sq)
    }

    /// Velocity RMSE (m per frame).
    pub fn rmse_velocity_m_per_frame(&self) -> Option<f64> {
        rms(&self.velocity_sq)
    }

    /// Yaw-rate RMSE (rad/s).
    pub fn rmse_yaw_rate_rad_s(&self) -> Option<f64> {
        rms(&self.yaw_rate_sq)
    }

    /// Heading RMSE (rad).
    pub fn rmse_yaw_rad(&self) -> Option<f64> {
        rms(&self.yaw_sq)
    }
}

/// `a - b` wrapped to `(-pi, pi]`.
pub fn angle_difference(a: f64, b: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let d = (a - b).rem_euclid(TAU);
    if d > PI { d - TAU } else { d }
}

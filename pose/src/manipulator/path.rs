//! Test motions (seed 002, "Path planning"): each Cartesian coordinate a quintic polynomial
//! with position, velocity and acceleration given at both ends (the 6x6 system of the paper's
//! equation (28)), segments chained through waypoints, and numeric inverse kinematics from
//! the tool point to joint angles.

use nalgebra::{DMatrix, DVector, Matrix6, Point3, Vector3, Vector6};

use super::ManipulatorError;
use super::arm::Arm;

/// `x(t) = c0 + c1 t + ... + c5 t^5` on `[t0, tf]`, held at the ends outside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    /// Start time (s).
    pub t0: f64,
    /// End time (s).
    pub tf: f64,
    /// Coefficients c0..c5 (in absolute time).
    pub c: [f64; 6],
}

impl Quintic {
    /// Solves equation (28) for the coefficients from `[x, v, a]` at `t0` and at `tf`.
    pub fn new(t0: f64, tf: f64, start: [f64; 3], end: [f64; 3]) -> Result<Self, ManipulatorError> {
        if !(t0.is_finite() && tf.is_finite() && tf > t0) {
            return Err(ManipulatorError::BadDescription(format!("quintic needs t0 < tf, got {t0} and {tf}")));
        }
        let row = |t: f64| {
            [
                [1.0, t, t * t, t.powi(3), t.powi(4), t.powi(5)],
                [0.0, 1.0, 2.0 * t, 3.0 * t * t, 4.0 * t.powi(3), 5.0 * t.powi(4)],
                [0.0, 0.0, 2.0, 6.0 * t, 12.0 * t * t, 20.0 * t.powi(3)],
            ]
        };
        let (a, b) = (row(t0), row(tf));
        let m = Matrix6::from_fn(|i, j| if i < 3 { a[i][j] } else { b[i - 3][j] });
        let rhs = Vector6::new(start[0], start[1], start[2], end[0], end[1], end[2]);
        let c = m
            .lu()
            .solve(&rhs)
            .ok_or_else(|| ManipulatorError::BadDescription("quintic boundary system is singular".into()))?;
        Ok(Self { t0, tf, c: [c[0], c[1], c[2], c[3], c[4], c[5]] })
    }

    /// Position, velocity and acceleration at `t` (held at the ends outside `[t0, tf]`).
    pub fn eval(&self, t: f64) -> [f64; 3] {
        let held = t.clamp(self.t0, self.tf);
        let c = &self.c;
        let x = c[0] + held * (c[1] + held * (c[2] + held * (c[3] + held * (c[4] + held * c[5]))));
        if t != held {
            return [x, 0.0, 0.0];
        }
        let v = c[1] + held * (2.0 * c[2] + held * (3.0 * c[3] + held * (4.0 * c[4] + held * 5.0 * c[5])));
        let a = 2.0 * c[2] + held * (6.0 * c[3] + held * (12.0 * c[4] + held * 20.0 * c[5]));
        [x, v, a]
    }
}

/// A scalar motion through waypoints `(time, value)`, at rest at each (the paper's choice:
/// zero velocity and acceleration at both ends of every segment).
#[derive(Debug, Clone, PartialEq)]
pub struct RestToRest {
    segments: Vec<Quintic>,
    first: f64,
}

impl RestToRest {
    /// Chains quintics through the waypoints (times strictly increasing).
    pub fn new(waypoints: &[(f64, f64)]) -> Result<Self, ManipulatorError> {
        let Some(&(_, first)) = waypoints.first() else {
            return Err(ManipulatorError::BadDescription("a motion needs at least one waypoint".into()));
        };
        let segments = waypoints
            .windows(2)
            .map(|w| Quintic::new(w[0].0, w[1].0, [w[0].1, 0.0, 0.0], [w[1].1, 0.0, 0.0]))
            .collect::<Result<_, _>>()?;
        Ok(Self { segments, first })
    }

    /// Value at `t`.
    pub fn at(&self, t: f64) -> f64 {
        match self.segments.iter().find(|s| t <= s.tf).or(self.segments.last()) {
            Some(s) => s.eval(t)[0],
            None => self.first,
        }
    }
}

/// A 3D tool path: one [`RestToRest`] per coordinate through the same waypoint times.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolPath {
    axes: [RestToRest; 3],
}

impl ToolPath {
    /// Through `(time, point)` waypoints.
    pub fn new(waypoints: &[(f64, Point3<f64>)]) -> Result<Self, ManipulatorError> {
        let axis = |k: usize| RestToRest::new(&waypoints.iter().map(|(t, p)| (*t, p[k])).collect::<Vec<_>>());
        Ok(Self { axes: [axis(0)?, axis(1)?, axis(2)?] })
    }

    /// The point at `t`.
    pub fn at(&self, t: f64) -> Point3<f64> {
        Point3::new(self.axes[0].at(t), self.axes[1].at(t), self.axes[2].at(t))
    }
}

/// How the tool's approach axis (the last frame's z) is constrained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Approach {
    /// Along this world direction (normalised); reachable only within the arm's plane for
    /// a 5-joint arm.
    Direction(Vector3<f64>),
    /// At this angle below the base's horizontal (rad), pointing away from the base axis in
    /// the vertical plane through the tool point: what a 5-joint arm whose links stay in one
    /// plane with its base axis can meet anywhere it reaches.
    BelowHorizontal(f64),
}

/// What inverse kinematics aims at: the origin of the last link frame at `position` (world)
/// with its approach axis constrained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolTarget {
    /// Tool point in the world (m).
    pub position: Point3<f64>,
    /// The approach constraint.
    pub approach: Approach,
}

/// Weight of the approach residual (a unit vector) against the position residual (m): an
/// approach error of 1 mrad costs as much as 0.1 mm.
const APPROACH_WEIGHT_M: f64 = 0.1;

/// Numeric inverse kinematics by damped Gauss-Newton over all joints but the last (which
/// turns about the approach axis and is assigned separately), from `start` (which picks the
/// branch: elbow up or down). The last joint keeps its `start` value.
pub fn inverse_kinematics(arm: &Arm, target: &ToolTarget, start: &[f64]) -> Result<Vec<f64>, ManipulatorError> {
    let n = arm.joint_count();
    if start.len() != n {
        return Err(ManipulatorError::BadDescription(format!("IK start has {} angles, the arm {n}", start.len())));
    }
    let approach = match target.approach {
        Approach::Direction(v) => v,
        Approach::BelowHorizontal(angle) => {
            let up = arm.world_from_base.rotation * Vector3::z();
            let out = target.position - Point3::from(arm.world_from_base.translation.vector);
            let radial = (out - up * out.dot(&up)).try_normalize(1e-9).ok_or_else(|| {
                ManipulatorError::Unreachable("the tool point is on the base axis: no outward direction".into())
            })?;
            radial * angle.cos() - up * angle.sin()
        }
    }
    .try_normalize(1e-12)
    .ok_or_else(|| ManipulatorError::Unreachable("zero approach vector".into()))?;
    let (lo, hi) = arm.bounds();
    let free = n - 1;
    let mut x = start.to_vec();
    let residual = |x: &[f64]| {
        let frames = arm.link_frames(x);
        let tool = frames.frames[n];
        let p = Point3::from(tool.translation.vector);
        let z = tool.rotation * Vector3::z();
        let mut r = DVector::zeros(6);
        r.fixed_rows_mut::<3>(0).copy_from(&(p - target.position));
        r.fixed_rows_mut::<3>(3).copy_from(&((z - approach) * APPROACH_WEIGHT_M));
        let mut j = DMatrix::zeros(6, free);
        for k in 0..free {
            let frame = frames.frames[k];
            let axis = frame.rotation * Vector3::z();
            let o = Point3::from(frame.translation.vector);
            j.fixed_view_mut::<3, 1>(0, k).copy_from(&axis.cross(&(p - o)));
            j.fixed_view_mut::<3, 1>(3, k).copy_from(&(axis.cross(&z) * APPROACH_WEIGHT_M));
        }
        (r, j)
    };
    let mut lambda = 1e-6;
    let (mut r, mut j) = residual(&x);
    for _ in 0..200 {
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut a = jtj.clone();
        for i in 0..free {
            a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
        }
        let Some(delta) = a.cholesky().map(|c| c.solve(&(-&g))) else { break };
        let mut y = x.clone();
        for i in 0..free {
            y[i] = (x[i] + delta[i]).clamp(lo[i], hi[i]);
        }
        let (r2, j2) = residual(&y);
        if r2.norm_squared() < r.norm_squared() {
            let small = delta.amax() < 1e-13;
            (x, r, j) = (y, r2, j2);
            lambda = (lambda * 0.3).max(1e-12);
            if small || r.norm() < 1e-12 {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    let miss = r.fixed_rows::<3>(0).norm();
    if miss > 1e-6 || r.fixed_rows::<3>(3).norm() > 1e-6 {
        return Err(ManipulatorError::Unreachable(format!(
            "the closest pose misses the tool point by {:.1} mm (target {:.3?})",
            miss * 1e3,
            target.position.coords.as_slice()
        )));
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::super::arm::scorbot;
    use super::*;

    #[test]
    fn quintic_meets_its_boundary_conditions() {
        let q = Quintic::new(2.0, 5.0, [1.0, 0.5, -0.2], [4.0, -0.1, 0.3]).unwrap();
        let [x0, v0, a0] = q.eval(2.0);
        let [xf, vf, af] = q.eval(5.0);
        for (got, want) in [(x0, 1.0), (v0, 0.5), (a0, -0.2), (xf, 4.0), (vf, -0.1), (af, 0.3)] {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        // Rest to rest is the closed form 10 s^3 - 15 s^4 + 6 s^5.
        let r = Quintic::new(0.0, 2.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        let s: f64 = 0.3;
        assert!((r.eval(0.6)[0] - (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5))).abs() < 1e-12);
        assert_eq!(r.eval(9.0), [1.0, 0.0, 0.0]);
        assert!(Quintic::new(1.0, 1.0, [0.0; 3], [0.0; 3]).is_err());
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        let q = Quintic::new(0.0, 3.0, [0.0, 1.0, 0.0], [2.0, 0.0, 1.0]).unwrap();
        for t in [0.4, 1.5, 2.7] {
            let h = 1e-6;
            let v = (q.eval(t + h)[0] - q.eval(t - h)[0]) / (2.0 * h);
            let a = (q.eval(t + h)[1] - q.eval(t - h)[1]) / (2.0 * h);
            assert!((v - q.eval(t)[1]).abs() < 1e-6 && (a - q.eval(t)[2]).abs() < 1e-6);
        }
    }

    #[test]
    fn waypoints_are_passed_at_rest() {
        let p = ToolPath::new(&[
            (0.0, Point3::new(0.06, 0.10, 0.06)),
            (5.0, Point3::new(0.08, 0.13, 0.03)),
            (9.0, Point3::new(0.09, 0.14, 0.03)),
        ])
        .unwrap();
        assert!((p.at(5.0) - Point3::new(0.08, 0.13, 0.03)).norm() < 1e-12);
        assert!((p.at(20.0) - Point3::new(0.09, 0.14, 0.03)).norm() < 1e-12);
        let v = (p.at(5.0 + 1e-4) - p.at(5.0 - 1e-4)).norm() / 2e-4;
        assert!(v < 1e-6, "at rest at the waypoint: {v}");
    }

    #[test]
    fn inverse_kinematics_reaches_and_refuses() {
        let arm = scorbot();
        let down = -Vector3::z();
        let target = ToolTarget { position: Point3::new(0.06, 0.10, 0.06), approach: Approach::Direction(down) };
        let theta = inverse_kinematics(&arm, &target, &[0.5, -1.0, 1.5, -0.5, 0.3]).unwrap();
        let frames = arm.link_frames(&theta);
        assert!((Point3::from(frames.frames[5].translation.vector) - target.position).norm() < 1e-6);
        assert!((frames.frames[5].rotation * Vector3::z() - down).norm() < 1e-6);
        assert_eq!(theta[4], 0.3, "the roll is assigned, not solved");
        // 45 degrees below horizontal: the pitch theta_2 + theta_3 + theta_4 is -45 degrees.
        let tilted = ToolTarget {
            position: Point3::new(0.08, 0.13, 0.03),
            approach: Approach::BelowHorizontal(0.25 * std::f64::consts::PI),
        };
        let theta = inverse_kinematics(&arm, &tilted, &[0.5, -1.0, 1.5, -0.5, 0.3]).unwrap();
        assert!((theta[1] + theta[2] + theta[3] + 0.25 * std::f64::consts::PI).abs() < 1e-5, "{theta:?}");
        let frames = arm.link_frames(&theta);
        assert!((Point3::from(frames.frames[5].translation.vector) - tilted.position).norm() < 1e-6);
        let far = ToolTarget { position: Point3::new(1.0, 0.0, 0.0), approach: Approach::Direction(down) };
        assert!(matches!(
            inverse_kinematics(&arm, &far, &[0.0, -0.5, 1.0, 0.0, 0.0]),
            Err(ManipulatorError::Unreachable(_))
        ));
    }
}

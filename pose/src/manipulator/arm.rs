//! The arm as a description: Denavit-Hartenberg rows, markers fixed in link frames, the
//! gripper gap, and forward kinematics with the exact derivative of every marker's position.
//!
//! Seed 002 prints the marker positions of the Scorbot as closed forms (its equations
//! (8)-(19)), with typos. Here nothing is specific to one arm: a marker is a point fixed in
//! link frame `link` (frame i is after joint i; 0 is the base), and its world position comes
//! from the chain `world_from_base * A_1 * ... * A_link`, with
//! `A_i = Rot_z(theta_i + theta_offset_i) Trans_z(d_i) Trans_x(a_i) Rot_x(alpha_i)`.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use super::ManipulatorError;

/// One Denavit-Hartenberg row (revolute joint).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// Link twist `alpha` (rad).
    pub alpha_rad: f64,
    /// Link length `a` along the new x axis (m).
    pub a_m: f64,
    /// Link offset `d` along the previous z axis (m).
    pub d_m: f64,
    /// Constant added to the joint variable (rad).
    pub theta_offset_rad: f64,
    /// Joint limits `[min, max]` of the joint variable (rad, before the offset).
    pub limits_rad: [f64; 2],
}

/// A coloured sticker fixed in a link frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// The name the observations use ("B", "P", ...).
    pub name: String,
    /// Link frame it is fixed in (0 = base, i = after joint i).
    pub link: usize,
    /// Position in that frame (m) with the gripper closed.
    pub offset_m: Vector3<f64>,
    /// For a marker on a gripper finger: the unit direction in the link frame along which it
    /// moves with the gap (its position is `offset + gap * gap_axis`).
    pub gap_axis: Option<Vector3<f64>>,
    /// Sticker radius (m), used to size the detector's expected blob; 0 when unknown.
    pub radius_m: f64,
    /// Unit normal of the sticker's disc in the link frame (towards the side it is seen
    /// from), when known: with the radius it gives the centroid of the projected disc, which
    /// a blob detector measures, rather than the projection of its centre.
    pub normal: Option<Vector3<f64>>,
}

/// A serial arm of revolute joints plus a gripper gap.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    /// D-H rows, joint 1 first.
    pub dh: Vec<DhRow>,
    /// Markers the cameras see.
    pub markers: Vec<Marker>,
    /// Range of the gripper gap `[min, max]` (m).
    pub gap_range_m: [f64; 2],
    /// The base frame in the world.
    pub world_from_base: Isometry3<f64>,
}

/// Joint variables of one pose: the joint angles and the gripper gap.
#[derive(Debug, Clone, PartialEq)]
pub struct Joints {
    /// Joint angles (rad), one per D-H row.
    pub theta_rad: Vec<f64>,
    /// Gripper gap (m).
    pub gap_m: f64,
}

/// Every link frame in the world at one pose: `frames[0]` is the base, `frames[i]` the frame
/// after joint i.
#[derive(Debug, Clone)]
pub struct LinkFrames {
    /// `world_from_link_i`.
    pub frames: Vec<Isometry3<f64>>,
}

/// One D-H transform `A_i` for a joint angle (rad).
pub fn dh_transform(row: &DhRow, theta_rad: f64) -> Isometry3<f64> {
    let rot_z = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta_rad + row.theta_offset_rad);
    let rot_x = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha_rad);
    // Rot_z(theta) Trans_z(d) Trans_x(a) Rot_x(alpha): the translation is d along z then a
    // along the rotated x.
    let translation = Vector3::new(0.0, 0.0, row.d_m) + rot_z * Vector3::new(row.a_m, 0.0, 0.0);
    Isometry3::from_parts(Translation3::from(translation), rot_z * rot_x)
}

impl Arm {
    /// Checks the description: finite numbers, markers on existing links, unit gap axes,
    /// ordered limits.
    pub fn validate(&self) -> Result<(), ManipulatorError> {
        let bad = |what: String| Err(ManipulatorError::BadDescription(what));
        if self.dh.is_empty() {
            return bad("no D-H rows".into());
        }
        for (i, row) in self.dh.iter().enumerate() {
            let values = [row.alpha_rad, row.a_m, row.d_m, row.theta_offset_rad, row.limits_rad[0], row.limits_rad[1]];
            if values.iter().any(|v| !v.is_finite()) {
                return bad(format!("D-H row {} has a non-finite number", i + 1));
            }
            if row.limits_rad[0] >= row.limits_rad[1] {
                return bad(format!("D-H row {}: limits must be [min, max] with min < max", i + 1));
            }
        }
        if self.markers.is_empty() {
            return bad("no markers".into());
        }
        for (i, m) in self.markers.iter().enumerate() {
            if self.markers[..i].iter().any(|earlier| earlier.name == m.name) {
                return bad(format!("marker {:?} is listed twice", m.name));
            }
            if m.link > self.dh.len() {
                return bad(format!(
                    "marker {:?} is on link {} but the arm has {} links",
                    m.name,
                    m.link,
                    self.dh.len()
                ));
            }
            if m.offset_m.iter().any(|v| !v.is_finite()) || !m.radius_m.is_finite() || m.radius_m < 0.0 {
                return bad(format!("marker {:?} has a non-finite offset or radius", m.name));
            }
            if let Some(axis) = m.gap_axis
                && (!axis.iter().all(|v| v.is_finite()) || (axis.norm() - 1.0).abs() > 1e-6)
            {
                return bad(format!("marker {:?}: gap_axis must be a unit vector", m.name));
            }
            if let Some(normal) = m.normal
                && (!normal.iter().all(|v| v.is_finite()) || (normal.norm() - 1.0).abs() > 1e-6)
            {
                return bad(format!("marker {:?}: normal must be a unit vector", m.name));
            }
        }
        let [lo, hi] = self.gap_range_m;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return bad("gap_range must be [min, max] with min <= max".into());
        }
        Ok(())
    }

    /// Number of joint angles.
    pub fn joint_count(&self) -> usize {
        self.dh.len()
    }

    /// Number of estimated variables: the joint angles and the gap.
    pub fn variable_count(&self) -> usize {
        self.dh.len() + 1
    }

    /// Index of a marker by name.
    pub fn marker_index(&self, name: &str) -> Option<usize> {
        self.markers.iter().position(|m| m.name == name)
    }

    /// World frames of every link at `theta_rad` (one angle per row; extra angles ignored,
    /// missing ones taken as 0).
    pub fn link_frames(&self, theta_rad: &[f64]) -> LinkFrames {
        let mut frames = Vec::with_capacity(self.dh.len() + 1);
        let mut world_from_link = self.world_from_base;
        frames.push(world_from_link);
        for (i, row) in self.dh.iter().enumerate() {
            world_from_link *= dh_transform(row, theta_rad.get(i).copied().unwrap_or(0.0));
            frames.push(world_from_link);
        }
        LinkFrames { frames }
    }

    /// The point of marker `index` in its link frame at gap `gap_m`.
    pub fn marker_in_link(&self, index: usize, gap_m: f64) -> Option<Vector3<f64>> {
        let m = self.markers.get(index)?;
        Some(m.offset_m + m.gap_axis.map_or(Vector3::zeros(), |axis| axis * gap_m))
    }

    /// World position of marker `index`.
    pub fn marker_position(&self, frames: &LinkFrames, index: usize, gap_m: f64) -> Option<Point3<f64>> {
        let m = self.markers.get(index)?;
        let local = self.marker_in_link(index, gap_m)?;
        Some(frames.frames.get(m.link)? * Point3::from(local))
    }

    /// World position of marker `index` and its derivative with respect to every variable
    /// (columns: theta_1..theta_n, then the gap). A revolute joint j moves every point of
    /// links >= j about its axis `z_{j-1}` through `o_{j-1}`: `dp/dtheta_j = z × (p - o)`.
    pub fn marker_with_jacobian(
        &self,
        frames: &LinkFrames,
        index: usize,
        gap_m: f64,
        jacobian: &mut [Vector3<f64>],
    ) -> Option<Point3<f64>> {
        let m = self.markers.get(index)?;
        let p = self.marker_position(frames, index, gap_m)?;
        for (j, column) in jacobian.iter_mut().enumerate().take(self.dh.len()) {
            *column = if m.link > j {
                let frame = frames.frames.get(j)?;
                let axis = frame.rotation * Vector3::z();
                axis.cross(&(p - Point3::from(frame.translation.vector)))
            } else {
                Vector3::zeros()
            };
        }
        if let Some(column) = jacobian.get_mut(self.dh.len()) {
            let link_rotation: Matrix3<f64> = frames.frames.get(m.link)?.rotation.to_rotation_matrix().into_inner();
            *column = m.gap_axis.map_or(Vector3::zeros(), |axis| link_rotation * axis);
        }
        Some(p)
    }

    /// Which variables can move marker `index` at all (structure, not numbers): joints up to
    /// its link, and the gap for a finger marker.
    pub fn marker_depends_on(&self, index: usize, variable: usize) -> bool {
        let Some(m) = self.markers.get(index) else { return false };
        if variable < self.dh.len() { m.link > variable } else { m.gap_axis.is_some() }
    }

    /// Lower and upper bounds of every variable (angles, then the gap).
    pub fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let mut lo: Vec<f64> = self.dh.iter().map(|r| r.limits_rad[0]).collect();
        let mut hi: Vec<f64> = self.dh.iter().map(|r| r.limits_rad[1]).collect();
        lo.push(self.gap_range_m[0]);
        hi.push(self.gap_range_m[1]);
        (lo, hi)
    }
}

/// The paper's modified Scorbot (seed 002, Table 1 with `a_1 = 0`) with the D-H parameters
/// it identified (Table 2) and its four stickers: B on the elbow housing, P on the wrist, R on
/// the wrist-roll housing, S on a gripper finger. The paper gives no joint limits; these
/// are wide (the examples fold the elbow past 150 degrees) and only keep the solver off
/// poses the arm cannot take (the upper arm below the table, the elbow through itself).
pub fn scorbot() -> Arm {
    use std::f64::consts::FRAC_PI_2;
    let deg = f64::to_radians;
    let (a2, d1, db, dp, a3, dr, d5, d6) =
        (0.1435879, 0.0433867, 0.0442829, 0.0589250, 0.1885091, 0.0600098, 0.0207383, 0.0595518);
    let row = |alpha_rad, a_m, d_m, limits_deg: [f64; 2]| DhRow {
        alpha_rad,
        a_m,
        d_m,
        theta_offset_rad: 0.0,
        limits_rad: [deg(limits_deg[0]), deg(limits_deg[1])],
    };
    let marker = |name: &str, link, offset: [f64; 3], gap_axis: Option<Vector3<f64>>, normal: Vector3<f64>| Marker {
        name: name.into(),
        link,
        offset_m: Vector3::from(offset),
        gap_axis,
        radius_m: 0.01,
        normal: Some(normal),
    };
    Arm {
        dh: vec![
            row(-FRAC_PI_2, 0.0, d1, [-155.0, 155.0]),
            row(0.0, a2, 0.0, [-150.0, 60.0]),
            row(0.0, a3, 0.0, [-165.0, 165.0]),
            row(-FRAC_PI_2, 0.0, 0.0, [-165.0, 165.0]),
            row(0.0, 0.0, d5, [-180.0, 180.0]),
        ],
        markers: vec![
            // The joint axes z_1..z_3 are parallel; stickers sit `d` out from them along -z.
            // The stickers face outwards, along -z of frames 2 and 3 (the arm plane's normal).
            marker("B", 2, [0.0, 0.0, -db], None, -Vector3::z()),
            marker("P", 3, [0.0, 0.0, -dp], None, -Vector3::z()),
            // On the housing of joint 5, which turns with joint 4: -z_3 is +y in frame 4.
            marker("R", 4, [0.0, dr, d5], None, Vector3::y()),
            // On the finger's side, which turns with the roll: +y of frame 5.
            marker("S", 5, [0.0, 0.0, d6], Some(-Vector3::x()), Vector3::y()),
        ],
        gap_range_m: [0.0, 0.07],
        world_from_base: Isometry3::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's equation (6)-(7) (0A5), transcribed: the orientation and origin of frame 5.
    fn paper_frame5(t: &[f64], a2: f64, a3: f64, d1: f64, d5: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let (c1, s1) = (t[0].cos(), t[0].sin());
        let (c5, s5) = (t[4].cos(), t[4].sin());
        let (c2, s2) = (t[1].cos(), t[1].sin());
        let (c23, s23) = ((t[1] + t[2]).cos(), (t[1] + t[2]).sin());
        let (c234, s234) = ((t[1] + t[2] + t[3]).cos(), (t[1] + t[2] + t[3]).sin());
        let r = Matrix3::new(
            c1 * c234 * c5 + s1 * s5,
            -c1 * c234 * s5 + s1 * c5,
            -c1 * s234,
            s1 * c234 * c5 - c1 * s5,
            -s1 * c234 * s5 - c1 * c5,
            -s1 * s234,
            -s234 * c5,
            s234 * s5,
            -c234,
        );
        let reach = a2 * c2 + a3 * c23 - d5 * s234;
        (r, Vector3::new(c1 * reach, s1 * reach, d1 - a2 * s2 - a3 * s23 - d5 * c234))
    }

    #[test]
    fn chain_matches_the_papers_closed_form_for_frame_5() {
        let arm = scorbot();
        let [r2, r3, r5] = [arm.dh[1], arm.dh[2], arm.dh[4]];
        for theta in [[0.0, 0.0, 0.0, 0.0, 0.0], [0.3, -0.7, 1.1, -0.4, 0.9], [-2.0, 0.5, -1.3, 2.2, -3.0]] {
            let frames = arm.link_frames(&theta);
            let (r, p) = paper_frame5(&theta, r2.a_m, r3.a_m, arm.dh[0].d_m, r5.d_m);
            let frame5 = frames.frames[5];
            assert!((frame5.rotation.to_rotation_matrix().into_inner() - r).abs().max() < 1e-12);
            assert!((frame5.translation.vector - p).abs().max() < 1e-12);
        }
    }

    #[test]
    fn markers_at_hand_computed_positions() {
        // theta = 0, worked out by hand from Table 1 with a_1 = 0: the arm lies along +x,
        // z_1..z_3 = +y, and frame 4 has z pointing down and y = -y.
        let arm = scorbot();
        let frames = arm.link_frames(&[0.0; 5]);
        let (a2, a3, d1, d5) = (arm.dh[1].a_m, arm.dh[2].a_m, arm.dh[0].d_m, arm.dh[4].d_m);
        let pos = |name: &str, gap: f64| arm.marker_position(&frames, arm.marker_index(name).unwrap(), gap).unwrap();
        // B: the elbow (a2, 0, d1) moved -d_B along z_2 = +y.
        assert!((pos("B", 0.0) - Point3::new(a2, -0.0442829, d1)).norm() < 1e-12);
        assert!((pos("P", 0.0) - Point3::new(a2 + a3, -0.0589250, d1)).norm() < 1e-12);
        // Frame 4 at theta = 0: z_4 points down (-z), y_4 = -y_3 = -y.
        assert!((pos("R", 0.0) - Point3::new(a2 + a3, -0.0600098, d1 - d5)).norm() < 1e-12);
        // S: d5 + d6 below the wrist; the gap axis -x_5 = -x at theta = 0.
        assert!((pos("S", 0.03) - Point3::new(a2 + a3 - 0.03, 0.0, d1 - d5 - 0.0595518)).norm() < 1e-12);
        // Base rotation by 90 deg about z turns the arm to +y.
        let mut turned = arm.clone();
        turned.dh[0].theta_offset_rad = std::f64::consts::FRAC_PI_2;
        let f = turned.link_frames(&[0.0; 5]);
        let b = turned.marker_position(&f, 0, 0.0).unwrap();
        assert!((b - Point3::new(0.0442829, a2, d1)).norm() < 1e-12);
    }

    #[test]
    fn marker_jacobian_matches_finite_differences() {
        let mut arm = scorbot();
        arm.world_from_base = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.2, -0.1, 0.7));
        let theta = [0.4, -0.6, 0.9, -0.3, 0.8];
        let gap = 0.025;
        let frames = arm.link_frames(&theta);
        for index in 0..arm.markers.len() {
            let mut jac = vec![Vector3::zeros(); 6];
            arm.marker_with_jacobian(&frames, index, gap, &mut jac).unwrap();
            for v in 0..6 {
                let h = 1e-6;
                let at = |delta: f64| {
                    let mut t = theta.to_vec();
                    let mut g = gap;
                    if v < 5 {
                        t[v] += delta
                    } else {
                        g += delta
                    }
                    arm.marker_position(&arm.link_frames(&t), index, g).unwrap()
                };
                let numeric = (at(h) - at(-h)) / (2.0 * h);
                assert!((numeric - jac[v]).norm() < 1e-8, "marker {index} variable {v}: {numeric} vs {}", jac[v]);
                assert_eq!(jac[v].norm() > 0.0, arm.marker_depends_on(index, v));
            }
        }
    }

    #[test]
    fn a_closed_gripper_hides_theta_5() {
        let arm = scorbot();
        let frames = arm.link_frames(&[0.4, -0.6, 0.9, -0.3, 0.8]);
        let mut jac = vec![Vector3::zeros(); 6];
        arm.marker_with_jacobian(&frames, 3, 0.0, &mut jac).unwrap();
        assert!(jac[4].norm() < 1e-15, "S lies on the roll axis when the gap is 0");
    }

    #[test]
    fn validation_names_the_problem() {
        let mut arm = scorbot();
        arm.markers[1].link = 9;
        assert!(matches!(arm.validate(), Err(ManipulatorError::BadDescription(m)) if m.contains("link 9")));
        let mut arm = scorbot();
        arm.markers[3].gap_axis = Some(Vector3::new(2.0, 0.0, 0.0));
        assert!(arm.validate().is_err());
        let mut arm = scorbot();
        arm.dh[2].a_m = f64::NAN;
        assert!(arm.validate().is_err());
        let mut arm = scorbot();
        arm.markers[2].name = "B".into();
        assert!(arm.validate().is_err());
        assert!(scorbot().validate().is_ok());
    }
}

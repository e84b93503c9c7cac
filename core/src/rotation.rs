//! The SO(3) logarithm, robust where nalgebra's is not.
//!
//! `Rotation3::angle` takes `acos((trace - 1) / 2)`, which is NaN when rounding lifts the
//! argument above 1, as it does for the products of nearly equal rotations that filters and
//! solvers compare every step (nalgebra issue #793), and which loses all precision below
//! about 1e-8 rad. Here the angle is `2 atan2(|q_v|, q_w)` of the unit quaternion (Shepperd's
//! conversion), finite and accurate from 0 to π.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

/// The rotation vector `θ u` of `r` (rad): `Rotation3::new(log(r)) == r`, with `θ` in `[0, π]`.
pub fn log(r: &Rotation3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(r);
    // q and -q are the same rotation; the one with w >= 0 gives the angle in [0, π].
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-150 {
        // sin(θ/2) ≈ θ/2: the vector part is half the rotation vector.
        return 2.0 * v;
    }
    v * (2.0 * s.atan2(w) / s)
}

/// The rotation angle of `r` (rad, in `[0, π]`).
pub fn angle(r: &Rotation3<f64>) -> f64 {
    log(r).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_logarithm_inverts_the_exponential_from_zero_to_pi() {
        let axis = Vector3::new(0.3, -0.8, 0.5).normalize();
        for theta in [0.0, 1e-300, 1e-14, 1e-10, 1e-6, 1e-3, 0.5, 2.0, 3.1, std::f64::consts::PI - 1e-9] {
            let back = log(&Rotation3::new(axis * theta));
            let error = (back - axis * theta).norm();
            assert!(error <= 1e-12 * theta.max(1e-300) + 1e-300, "θ = {theta}: {back:?}, error {error}");
        }
        assert!(
            (angle(&Rotation3::new(Vector3::new(0.0, std::f64::consts::PI, 0.0))) - std::f64::consts::PI).abs() < 1e-12
        );
    }

    #[test]
    fn nearly_equal_rotations_give_a_finite_small_difference() {
        // The case that made nalgebra's scaled_axis NaN inside the onboard filter: a pose and
        // the same pose moved by 1e-10 rad.
        let r = Rotation3::new(Vector3::new(0.4, -1.3, 2.2));
        for k in 0..200 {
            let d = Vector3::new(1.0, -2.0, 0.5 + k as f64 * 0.01) * 1e-10;
            let difference = r.inverse() * (r * Rotation3::new(d));
            let back = log(&difference);
            assert!(back.iter().all(|v| v.is_finite()), "{back:?}");
            assert!((back - d).norm() < 1e-14, "{back:?} against {d:?}");
        }
    }

    proptest! {
        #[test]
        fn log_round_trips(x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0, theta in 0.0f64..(std::f64::consts::PI - 1e-6)) {
            let axis = Vector3::new(x, y, z);
            prop_assume!(axis.norm() > 1e-3);
            let v = axis.normalize() * theta;
            let r = Rotation3::new(v);
            let back = log(&r);
            prop_assert!((Rotation3::new(back).matrix() - r.matrix()).abs().max() < 1e-12);
            prop_assert!((back - v).norm() < 1e-9, "{:?} against {:?}", back, v);
        }
    }
}

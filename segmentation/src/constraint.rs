//! The multi-camera 3D brightness constraint (seed 001, equation (1)).
//!
//! A point of region k moves rigidly, `dP_w/dt = v + w x (P_w - C)` about the region's
//! centroid `C`. In camera i (`P_c = R P_w + T`) its pixel moves by `J(P_c) dP_c/dt`, where
//! `J` is the Jacobian of the full projection (pinhole and lens distortion). The projection
//! depends only on the direction of `P_c`, so with `P_c = Z p`, `p = (x_n, y_n, 1)` the
//! undistorted normalised ray, `J(P_c) = J(p) / Z`. With `s = J(p)^T grad I` and
//! `c = R C + T` (the centroid in the camera frame), brightness constancy
//! `I_t + grad I . dx/dt = 0` becomes
//!
//! ```text
//!     psi(x) = I_t + (1/Z) (R^T s) . v + [R^T (p x s + (s x c) / Z)] . w          (1)
//! ```
//!
//! which is the seed's equation (1) with `T' = T + R C` (for a pinhole camera `s` is exactly
//! the seed's `(f_u I_x, f_v I_y, -(x I_x + y I_y))` over `f`-scaled coordinates); with lens
//! distortion it stays exact because `J` is the distorted projection's Jacobian.
//!
//! [`CameraGeometry`] holds, per camera and pyramid level, the ray `p` and `J(p)` of every
//! pixel: the cameras are fixed, so these are computed once per camera array.

use ispace_core::{Camera, Intrinsics, Resolution};
use nalgebra::{Matrix2x3, Matrix3, Point3, Rotation3, Vector3};
use rayon::prelude::*;
use visualhull::pixel_rays;

/// Which motions a region may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum MotionModel {
    /// Ground robot: `v_x, v_y, w_z` (3 unknowns).
    #[default]
    Planar,
    /// Free rigid body: `v, w` (6 unknowns).
    Full,
}

impl MotionModel {
    /// The unknowns' indices into the 6-vector `(v, w)`.
    pub fn columns(self) -> &'static [usize] {
        match self {
            Self::Planar => &[0, 1, 5],
            Self::Full => &[0, 1, 2, 3, 4, 5],
        }
    }

    /// Number of unknowns.
    pub fn dof(self) -> usize {
        self.columns().len()
    }
}

/// A rigid motion over one frame interval about a fixed centre:
/// `P -> C + translation + rotation (P - C)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidMotion {
    /// The centre `C` (world, m): the region's centroid at the first frame.
    pub centre: Point3<f64>,
    /// Displacement of the centre over the interval (m).
    pub translation: Vector3<f64>,
    /// Rotation over the interval.
    pub rotation: Rotation3<f64>,
}

impl RigidMotion {
    /// No motion about `centre`.
    pub fn identity(centre: Point3<f64>) -> Self {
        Self { centre, translation: Vector3::zeros(), rotation: Rotation3::identity() }
    }

    /// Moves a world point.
    #[inline]
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        self.centre + self.translation + self.rotation * (p - self.centre)
    }

    /// The rotation as an axis-angle vector (rad).
    pub fn rotation_vector(&self) -> Vector3<f64> {
        ispace_core::rotation::log(&self.rotation)
    }

    /// The constant twist that produces this motion over one interval (SE(3) logarithm about
    /// the centre): the angular velocity `w` and the centre's velocity `v` *at the start* of
    /// the interval, both per interval. The chord `translation` is the mean velocity; for a
    /// robot turning by `theta` per frame it points `theta / 2` off the start velocity, which
    /// at 0.1 rad per frame is a 5 % error in velocity.
    pub fn twist(&self) -> (Vector3<f64>, Vector3<f64>) {
        let w = ispace_core::rotation::log(&self.rotation);
        let theta = w.norm();
        if theta < 1e-9 {
            return (self.translation, w);
        }
        let k = nalgebra::Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0);
        let v_matrix = nalgebra::Matrix3::identity()
            + k * ((1.0 - theta.cos()) / (theta * theta))
            + k * k * ((theta - theta.sin()) / (theta * theta * theta));
        let v = v_matrix.try_inverse().map_or(self.translation, |inverse| inverse * self.translation);
        (v, w)
    }

    /// `self ∘ delta⁻¹` for a small increment `delta = (dv, dw)` about the same centre: the
    /// inverse-compositional update.
    pub fn compose_inverse(&self, delta: &[f64; 6]) -> Self {
        let dv = Vector3::new(delta[0], delta[1], delta[2]);
        let dr = Rotation3::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5]));
        let rotation = self.rotation * dr.inverse();
        Self { centre: self.centre, translation: self.translation - rotation * dv, rotation }
    }

    /// The same motion about another centre (`C' = centre`), as the tracker needs when the
    /// reference point moves.
    pub fn about(&self, centre: Point3<f64>) -> Self {
        // C + t + R(P - C) = C' + t' + R(P - C')  =>  t' = C - C' + t + R(C' - C)
        let translation = self.centre - centre + self.translation + self.rotation * (centre - self.centre);
        Self { centre, translation, rotation: self.rotation }
    }
}

/// The row of equation (1) for one pixel: `a . (v, w)` predicts `-I_t`.
///
/// `s` is `J(p)^T grad I`, `p` the normalised ray, `z` the depth, `rotation` the camera's
/// `R` (world to camera) and `centre_cam` the region's centre in the camera frame.
#[inline]
pub fn constraint_row(
    s: &Vector3<f64>,
    p: &Vector3<f64>,
    z: f64,
    rotation: &Matrix3<f64>,
    centre_cam: &Vector3<f64>,
) -> [f64; 6] {
    let inv_z = 1.0 / z;
    let v = rotation.tr_mul(s) * inv_z;
    let w = rotation.tr_mul(&(p.cross(s) + s.cross(centre_cam) * inv_z));
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

/// The rays and projection Jacobians of one pyramid level of one camera.
#[derive(Debug, Clone)]
pub struct LevelRays {
    /// The camera at this level (intrinsics scaled by `2^-l`).
    pub camera: Camera,
    /// Per pixel `(x_n, y_n)` of the undistorted normalised ray (NaN where none).
    pub rays: Vec<[f32; 2]>,
    /// Per pixel `J(p)` (2x3, row-major) of the projection at `P_c = p`.
    pub jacobians: Vec<[f32; 6]>,
}

/// One fixed camera's geometry for the brightness constraint, all pyramid levels.
#[derive(Debug, Clone)]
pub struct CameraGeometry {
    /// `R` of `P_c = R P_w + T`.
    pub rotation: Matrix3<f64>,
    /// `T`.
    pub translation: Vector3<f64>,
    /// Level 0 first.
    pub levels: Vec<LevelRays>,
}

/// The camera seen at pyramid level `level`: pixel centres follow
/// `u_l = (u_0 + 0.5) / 2^l - 0.5`, so `c_l = (c_0 + 0.5) / 2^l - 0.5` and `f_l = f_0 / 2^l`.
pub fn camera_at_level(camera: &Camera, level: usize) -> Option<Camera> {
    let scale = 0.5f64.powi(level as i32);
    let k = camera.intrinsics();
    let r = camera.resolution();
    let intrinsics = Intrinsics {
        fu: k.fu * scale,
        fv: k.fv * scale,
        cu: (k.cu + 0.5) * scale - 0.5,
        cv: (k.cv + 0.5) * scale - 0.5,
    };
    let resolution = Resolution { width: (r.width >> level).max(1), height: (r.height >> level).max(1) };
    Camera::new(intrinsics, *camera.distortion(), resolution, *camera.world_from_camera()).ok()
}

impl CameraGeometry {
    /// Precomputes `levels` levels (parallel over pixels).
    pub fn new(camera: &Camera, levels: usize) -> Self {
        Self::with_level_zero_rays(camera, levels, pixel_rays(camera))
    }

    /// [`Self::new`] from the camera's level-0 rays as [`pixel_rays`] gives them (the hull
    /// stage's tables hold them already: the undistortion of every pixel is the dearest part
    /// of building these tables). Rays of another length are recomputed.
    pub fn with_level_zero_rays(camera: &Camera, levels: usize, level_zero: Vec<[f32; 2]>) -> Self {
        let pose = camera.camera_from_world();
        let mut level_zero = Some(level_zero);
        let levels = (0..levels.max(1))
            .filter_map(|l| camera_at_level(camera, l))
            .map(|camera| {
                // Taken by the first level only, and only if it has that level's size.
                let given = level_zero.take().filter(|r| r.len() == camera.resolution().pixel_count());
                let rays = given.unwrap_or_else(|| pixel_rays(&camera));
                let jacobians = rays
                    .par_iter()
                    .map(|ray| {
                        let n = ray.map(f64::from);
                        let jac = (n[0].is_finite() && n[1].is_finite())
                            .then(|| camera.project_from_camera_with_jacobian(&Point3::new(n[0], n[1], 1.0)))
                            .flatten();
                        jac.map_or([f32::NAN; 6], |(_, j)| {
                            [j[(0, 0)], j[(0, 1)], j[(0, 2)], j[(1, 0)], j[(1, 1)], j[(1, 2)]].map(|v| v as f32)
                        })
                    })
                    .collect();
                LevelRays { camera, rays, jacobians }
            })
            .collect();
        Self { rotation: *pose.rotation.matrix(), translation: pose.translation.vector, levels }
    }

    /// The camera-frame position of a world point.
    #[inline]
    pub fn to_camera(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.rotation * p.coords + self.translation
    }

    /// The world position of the point at depth `z` on the ray `(x_n, y_n, 1)`.
    #[inline]
    pub fn to_world(&self, ray: [f32; 2], z: f64) -> Point3<f64> {
        let pc = Vector3::new(f64::from(ray[0]) * z, f64::from(ray[1]) * z, z);
        Point3::from(self.rotation.tr_mul(&(pc - self.translation)))
    }
}

/// `s = J^T g` for a stored 2x3 Jacobian and an image gradient.
#[inline]
pub fn gradient_to_s(jacobian: &[f32; 6], gx: f32, gy: f32) -> Vector3<f64> {
    let j = Matrix2x3::new(
        f64::from(jacobian[0]),
        f64::from(jacobian[1]),
        f64::from(jacobian[2]),
        f64::from(jacobian[3]),
        f64::from(jacobian[4]),
        f64::from(jacobian[5]),
    );
    j.tr_mul(&nalgebra::Vector2::new(f64::from(gx), f64::from(gy)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ispace_core::{Distortion, look_at};
    use nalgebra::IsometryMatrix3;

    fn camera(distortion: Distortion) -> Camera {
        let pose: IsometryMatrix3<f64> =
            look_at(&Point3::new(3.5, -2.0, 2.6), &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
        Camera::new(
            Intrinsics { fu: 520.0, fv: 515.0, cu: 321.0, cv: 238.0 },
            distortion,
            Resolution { width: 640, height: 480 },
            pose,
        )
        .unwrap()
    }

    /// Equation (1) against finite differences of a projected rigid motion: for an image
    /// whose gradient is `g` at the pixel, `a . rho` must equal `g . d(pixel)/d(epsilon)`
    /// when the point moves by `epsilon rho`.
    #[test]
    fn the_row_is_the_derivative_of_the_projected_rigid_motion() {
        for distortion in
            [Distortion::none(), Distortion { k1: -0.3, k2: 0.07, p1: 2e-4, p2: -2e-4, k3: 0.0, ..Distortion::none() }]
        {
            let cam = camera(distortion);
            let geometry = CameraGeometry::new(&cam, 1);
            let level = &geometry.levels[0];
            let centre = Point3::new(0.3, -0.2, 0.15);
            let centre_cam = geometry.to_camera(&centre);
            for (k, &(u, v)) in [(100usize, 80usize), (320, 240), (600, 400), (50, 430)].iter().enumerate() {
                let i = v * 640 + u;
                let ray = level.rays[i];
                let z = 3.0 + 0.4 * k as f64;
                let p_w = geometry.to_world(ray, z);
                let g = (0.7f32 - 0.2 * k as f32, -0.4f32 + 0.3 * k as f32);
                let s = gradient_to_s(&level.jacobians[i], g.0, g.1);
                let p = Vector3::new(f64::from(ray[0]), f64::from(ray[1]), 1.0);
                let a = constraint_row(&s, &p, z, &geometry.rotation, &centre_cam);
                let rho = [0.05, -0.02, 0.03, 0.2, -0.1, 0.4];
                let h = 1e-6;
                let moved = |eps: f64| {
                    let m = RigidMotion {
                        centre,
                        translation: Vector3::new(rho[0], rho[1], rho[2]) * eps,
                        rotation: Rotation3::from_scaled_axis(Vector3::new(rho[3], rho[4], rho[5]) * eps),
                    };
                    cam.project(&m.apply(&p_w)).unwrap()
                };
                let d = (moved(h) - moved(-h)) / (2.0 * h);
                let expected = f64::from(g.0) * d.x + f64::from(g.1) * d.y;
                let got: f64 = a.iter().zip(&rho).map(|(a, r)| a * r).sum();
                assert!((got - expected).abs() < 1e-5 * expected.abs().max(1.0), "{got} vs {expected}");
            }
        }
    }

    #[test]
    fn shared_level_zero_rays_give_the_same_geometry() {
        let cam = camera(Distortion { k1: -0.2, k2: 0.03, p1: 1e-3, p2: -5e-4, k3: 0.0, ..Distortion::none() });
        let own = CameraGeometry::new(&cam, 3);
        let shared = CameraGeometry::with_level_zero_rays(&cam, 3, pixel_rays(&cam));
        // The wrong length (another camera's rays) is not taken: the rays are recomputed.
        let wrong = CameraGeometry::with_level_zero_rays(&cam, 3, vec![[0.0; 2]; 7]);
        for geometry in [&shared, &wrong] {
            assert_eq!(geometry.levels.len(), own.levels.len());
            for (a, b) in geometry.levels.iter().zip(&own.levels) {
                assert_eq!(a.rays.len(), b.rays.len());
                let same = |x: f32, y: f32| (x.is_nan() && y.is_nan()) || x == y;
                assert!(a.rays.iter().flatten().zip(b.rays.iter().flatten()).all(|(x, y)| same(*x, *y)));
                assert!(a.jacobians.iter().flatten().zip(b.jacobians.iter().flatten()).all(|(x, y)| same(*x, *y)));
            }
        }
        // And the rays are the camera's: through the pixel and back.
        let (w, level) = (cam.resolution().width as usize, &own.levels[0]);
        for i in (0..level.rays.len()).step_by(997) {
            let [x, y] = level.rays[i].map(f64::from);
            let back = cam.project_from_camera(&Point3::new(x, y, 1.0)).unwrap();
            assert!((back.x - (i % w) as f64).abs() < 1e-4 && (back.y - (i / w) as f64).abs() < 1e-4, "pixel {i}");
        }
    }

    #[test]
    fn level_rays_match_the_level_zero_rays_at_the_same_point() {
        let cam = camera(Distortion { k1: -0.2, k2: 0.03, p1: 0.0, p2: 0.0, k3: 0.0, ..Distortion::none() });
        let geometry = CameraGeometry::new(&cam, 3);
        // Level-2 pixel (40, 30) is centred at level-0 (161.5, 121.5): compare with the
        // level-0 camera's unprojection there.
        let ray2 = geometry.levels[2].rays[30 * 160 + 40];
        let d = cam.unproject(&nalgebra::Point2::new(161.5, 121.5)).unwrap();
        let n = nalgebra::Vector2::new(d.x / d.z, d.y / d.z);
        assert!((f64::from(ray2[0]) - n.x).abs() < 1e-6 && (f64::from(ray2[1]) - n.y).abs() < 1e-6);
    }

    /// A robot on a circle at constant speed: the twist gives the velocity at the start of the
    /// interval, not the chord.
    #[test]
    fn the_twist_of_an_arc_is_the_velocity_at_its_start() {
        let (radius, angle) = (1.0f64, 0.1f64);
        // Start at (r, 0) heading +y, turn by `angle` about the origin.
        let start = Point3::new(radius, 0.0, 0.15);
        let end = Point3::new(radius * angle.cos(), radius * angle.sin(), 0.15);
        let m = RigidMotion {
            centre: start,
            translation: end - start,
            rotation: Rotation3::from_axis_angle(&Vector3::z_axis(), angle),
        };
        let (v, w) = m.twist();
        assert!((v - Vector3::new(0.0, radius * angle, 0.0)).norm() < 1e-12, "{v}");
        assert!((w - Vector3::new(0.0, 0.0, angle)).norm() < 1e-12);
    }

    #[test]
    fn compose_inverse_undoes_a_small_increment() {
        let m = RigidMotion {
            centre: Point3::new(0.5, 0.2, 0.1),
            translation: Vector3::new(0.02, -0.01, 0.0),
            rotation: Rotation3::from_euler_angles(0.0, 0.0, 0.05),
        };
        let delta = [0.003, 0.001, -0.002, 0.01, -0.02, 0.03];
        let inc = RigidMotion {
            centre: m.centre,
            translation: Vector3::new(delta[0], delta[1], delta[2]),
            rotation: Rotation3::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5])),
        };
        let updated = m.compose_inverse(&delta);
        let p = Point3::new(1.0, -0.3, 0.25);
        // updated(inc(p)) == m(p)
        assert!((updated.apply(&inc.apply(&p)) - m.apply(&p)).norm() < 1e-12);
        let moved = m.about(Point3::new(-0.4, 0.9, 0.0));
        assert!((moved.apply(&p) - m.apply(&p)).norm() < 1e-12);
    }
}

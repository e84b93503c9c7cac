//! The OpenCV pinhole camera with radial-tangential distortion, posed in the world.

use nalgebra::{
    IsometryMatrix3, Matrix2, Matrix2x3, Matrix3, Matrix4, Point2, Point3, Rotation3, Translation3, Unit, Vector2,
    Vector3,
};
use thiserror::Error;

/// How far `RᵀR` may be from the identity before a rotation is refused (max abs entry).
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

/// Points closer than this to the camera plane (metres, along the optical axis) do not
/// project: the perspective division would blow up.
const MIN_DEPTH_M: f64 = 1e-6;

/// Largest squared normalised radius searched for the distortion's valid domain
/// (r = 10 is about 84 degrees off axis, beyond any pinhole lens).
const MAX_RADIUS_SQ: f64 = 100.0;

/// Newton iterations allowed when inverting the distortion.
const UNDISTORT_MAX_ITERATIONS: usize = 50;

/// Residual (normalised image units) at which the distortion inverse counts as converged:
/// 1e-13 is about 1e-10 px for any real focal length.
const UNDISTORT_TOLERANCE: f64 = 1e-13;

/// Why a camera description was refused. Each variant names the `sensor.yaml` field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CameraError {
    /// A number is NaN or infinite.
    #[error("field `{field}` is not finite ({value})")]
    NonFinite {
        /// The field, as named in `sensor.yaml`.
        field: String,
        /// The offending value.
        value: f64,
    },
    /// A focal length or a rate is zero or negative.
    #[error("field `{field}` must be positive, got {value}")]
    NonPositive {
        /// For instance `intrinsics[0] (fu)` or `rate_hz`.
        field: String,
        /// The offending value.
        value: f64,
    },
    /// The image has no pixels.
    #[error("field `resolution` must be positive in both axes, got [{width}, {height}]")]
    ZeroResolution {
        /// Width in pixels.
        width: i64,
        /// Height in pixels.
        height: i64,
    },
    /// The rotation block of the pose is not orthonormal within [`ORTHONORMAL_TOLERANCE`].
    #[error(
        "field `T_BS`: rotation is not orthonormal (max |RᵀR - I| = {deviation:.3e}, tolerance 1e-6); \
         fix the calibration at its source, it is not silently re-orthonormalised"
    )]
    NotOrthonormal {
        /// Largest absolute entry of `RᵀR - I`.
        deviation: f64,
    },
    /// The rotation block has determinant -1: a reflection, not a camera pose.
    #[error("field `T_BS`: rotation has determinant {determinant:.6}, a reflection, not a rotation")]
    Reflection {
        /// The determinant found.
        determinant: f64,
    },
    /// The bottom row of a homogeneous transform is not `[0, 0, 0, 1]`.
    #[error("field `T_BS`: bottom row must be [0, 0, 0, 1], got {row:?}")]
    NotRigid {
        /// The bottom row found.
        row: [f64; 4],
    },
    /// A list has the wrong number of values.
    #[error("field `{field}` must have {expected} values, got {found}")]
    WrongLength {
        /// The field.
        field: String,
        /// What is accepted, e.g. "4" or "4 or 5".
        expected: String,
        /// How many were given.
        found: usize,
    },
    /// A model name this crate does not implement.
    #[error("field `{field}`: unsupported value {value:?} (supported: {supported})")]
    Unsupported {
        /// The field.
        field: String,
        /// The value given.
        value: String,
        /// What is supported.
        supported: String,
    },
}

/// Pinhole intrinsics in pixels: focal lengths and principal point (EuRoC `intrinsics`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Horizontal focal length (px).
    pub fu: f64,
    /// Vertical focal length (px).
    pub fv: f64,
    /// Principal point, column (px, from the centre of the top-left pixel).
    pub cu: f64,
    /// Principal point, row (px).
    pub cv: f64,
}

/// Which lens model the distortion coefficients belong to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DistortionModel {
    /// Brown-Conrady in OpenCV's order: radial `k1, k2, k3` on r², tangential `p1, p2`
    /// (EuRoC `radial-tangential`, Kalibr `radtan`, ROS `plumb_bob`).
    #[default]
    RadialTangential,
    /// Kannala-Brandt on the angle off axis, as OpenCV's `fisheye` module, Kalibr's and
    /// EuRoC's `equidistant` and ROS's `equidistant`: `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ +
    /// k4 θ⁸)` with `θ = atan r`, the point moved radially to `θ_d`. `p1`, `p2` are zero.
    Equidistant,
}

impl DistortionModel {
    /// The name `sensor.yaml` gives it.
    pub fn name(self) -> &'static str {
        match self {
            Self::RadialTangential => "radial-tangential",
            Self::Equidistant => "equidistant",
        }
    }
}

/// Lens distortion coefficients of one [`DistortionModel`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distortion {
    /// Radial r² coefficient (equidistant: θ²).
    pub k1: f64,
    /// Radial r⁴ coefficient (equidistant: θ⁴).
    pub k2: f64,
    /// Tangential coefficient p1 (radial-tangential only).
    pub p1: f64,
    /// Tangential coefficient p2 (radial-tangential only).
    pub p2: f64,
    /// Radial r⁶ coefficient (0 when the file gives four coefficients; equidistant: θ⁶).
    pub k3: f64,
    /// Equidistant θ⁸ coefficient (0 for radial-tangential).
    pub k4: f64,
    /// The model the coefficients are of.
    pub model: DistortionModel,
}

/// The equidistant model's `θ_d(θ)` and its derivative.
#[inline]
fn equidistant_theta(d: &Distortion, theta: f64) -> (f64, f64) {
    let t2 = theta * theta;
    let poly = 1.0 + t2 * (d.k1 + t2 * (d.k2 + t2 * (d.k3 + t2 * d.k4)));
    let slope = 1.0 + t2 * (3.0 * d.k1 + t2 * (5.0 * d.k2 + t2 * (7.0 * d.k3 + t2 * 9.0 * d.k4)));
    (theta * poly, slope)
}

/// Below this undistorted radius the equidistant mapping is taken as its Taylor series
/// (`θ_d / r = 1 + (k1 - 1/3) r² + ...`): the exact form divides by r.
const EQUIDISTANT_SMALL_RADIUS: f64 = 1e-4;

impl Distortion {
    /// No distortion at all.
    pub const fn none() -> Self {
        Self { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0, k4: 0.0, model: DistortionModel::RadialTangential }
    }

    /// The equidistant (fisheye) model with its four coefficients.
    pub const fn equidistant(k1: f64, k2: f64, k3: f64, k4: f64) -> Self {
        Self { k1, k2, p1: 0.0, p2: 0.0, k3, k4, model: DistortionModel::Equidistant }
    }

    /// Maps undistorted normalised coordinates to distorted ones (what [`Self::apply`]
    /// gives, without the Jacobian: the voxel tables project millions of points).
    #[inline]
    pub fn distort(&self, x: Vector2<f64>) -> Vector2<f64> {
        if self.model == DistortionModel::Equidistant {
            let r2 = x.norm_squared();
            let r = r2.sqrt();
            if r < EQUIDISTANT_SMALL_RADIUS {
                return x * (1.0 + (self.k1 - 1.0 / 3.0) * r2);
            }
            return x * (equidistant_theta(self, r.atan()).0 / r);
        }
        let (xn, yn) = (x.x, x.y);
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xy = xn * yn;
        Vector2::new(
            xn * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * xn * xn),
            yn * radial + self.p1 * (r2 + 2.0 * yn * yn) + 2.0 * self.p2 * xy,
        )
    }

    /// Maps undistorted normalised coordinates to distorted ones, with the 2x2 Jacobian.
    pub fn apply(&self, x: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        if self.model == DistortionModel::Equidistant {
            // x_d = s(r) x with s = θ_d / r: J = s I + (s'(r) / r) x xᵀ.
            let r2 = x.norm_squared();
            let r = r2.sqrt();
            let (s, ds_over_r) = if r < EQUIDISTANT_SMALL_RADIUS {
                (1.0 + (self.k1 - 1.0 / 3.0) * r2, 2.0 * (self.k1 - 1.0 / 3.0))
            } else {
                let (theta_d, slope) = equidistant_theta(self, r.atan());
                let d_theta_d_dr = slope / (1.0 + r2);
                (theta_d / r, (d_theta_d_dr * r - theta_d) / (r2 * r))
            };
            let outer = x * x.transpose();
            return (x * s, Matrix2::identity() * s + outer * ds_over_r);
        }
        let (xn, yn) = (x.x, x.y);
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r2
        let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let xy = xn * yn;
        let xd = xn * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * xn * xn);
        let yd = yn * radial + self.p1 * (r2 + 2.0 * yn * yn) + 2.0 * self.p2 * xy;
        // d r2 / dx = 2x, d r2 / dy = 2y
        let dxd_dx = radial + xn * dradial * 2.0 * xn + 2.0 * self.p1 * yn + 6.0 * self.p2 * xn;
        let dxd_dy = xn * dradial * 2.0 * yn + 2.0 * self.p1 * xn + 2.0 * self.p2 * yn;
        let dyd_dx = yn * dradial * 2.0 * xn + 2.0 * self.p1 * xn + 2.0 * self.p2 * yn;
        let dyd_dy = radial + yn * dradial * 2.0 * yn + 6.0 * self.p1 * yn + 2.0 * self.p2 * xn;
        (Vector2::new(xd, yd), Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy))
    }

    /// The squared undistorted radius up to which the radial mapping is monotonic, i.e.
    /// where the model is invertible. Beyond it a polynomial lens model folds back on
    /// itself and points would project to wrong pixels.
    fn valid_radius_sq(&self) -> f64 {
        match self.model {
            // d/dr [r (1 + k1 s + k2 s² + k3 s³)] with s = r² is 1 + 3 k1 s + 5 k2 s² + 7 k3 s³.
            DistortionModel::RadialTangential => {
                first_fold(|s| 1.0 + s * (3.0 * self.k1 + s * (5.0 * self.k2 + s * 7.0 * self.k3)), MAX_RADIUS_SQ)
                    .unwrap_or(MAX_RADIUS_SQ)
            }
            // dθ_d/dθ on θ = atan r (r and θ grow together).
            DistortionModel::Equidistant => {
                first_fold(|theta| equidistant_theta(self, theta).1, MAX_RADIUS_SQ.sqrt().atan())
                    .map_or(MAX_RADIUS_SQ, |theta| theta.tan().powi(2))
            }
        }
    }

    fn coefficients(&self) -> [(&'static str, f64); 6] {
        [("k1", self.k1), ("k2", self.k2), ("p1", self.p1), ("p2", self.p2), ("k3", self.k3), ("k4", self.k4)]
    }
}

/// The first parameter in (0, u_max] where a mapping's slope stops being positive (where
/// it folds back on itself), to bisection precision; `None` if it is monotonic throughout.
fn first_fold(slope: impl Fn(f64) -> f64, u_max: f64) -> Option<f64> {
    const STEPS: usize = 4000;
    let mut previous = 0.0;
    for i in 1..=STEPS {
        let u = u_max * i as f64 / STEPS as f64;
        if slope(u) <= 0.0 {
            let (mut lo, mut hi) = (previous, u);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if slope(mid) > 0.0 { lo = mid } else { hi = mid }
            }
            return Some(lo);
        }
        previous = u;
    }
    None
}

/// Image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Resolution {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl Resolution {
    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// A calibrated camera fixed in the world.
///
/// Owns the intrinsics, the distortion and the pose `world_from_camera` (EuRoC `T_BS` in this
/// project: `X_world = T_BS X_cam`). The inverse pose is cached because every projection
/// needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    intrinsics: Intrinsics,
    distortion: Distortion,
    resolution: Resolution,
    world_from_camera: IsometryMatrix3<f64>,
    camera_from_world: IsometryMatrix3<f64>,
    valid_radius_sq: f64,
}

fn check_finite(field: &str, value: f64) -> Result<(), CameraError> {
    if value.is_finite() { Ok(()) } else { Err(CameraError::NonFinite { field: field.to_owned(), value }) }
}

impl Camera {
    /// Builds a camera, refusing non-finite numbers, non-positive focal lengths and an empty
    /// image.
    pub fn new(
        intrinsics: Intrinsics,
        distortion: Distortion,
        resolution: Resolution,
        world_from_camera: IsometryMatrix3<f64>,
    ) -> Result<Self, CameraError> {
        for (name, value) in [
            ("intrinsics[0] (fu)", intrinsics.fu),
            ("intrinsics[1] (fv)", intrinsics.fv),
            ("intrinsics[2] (cu)", intrinsics.cu),
            ("intrinsics[3] (cv)", intrinsics.cv),
        ] {
            check_finite(name, value)?;
        }
        for (name, value) in [("intrinsics[0] (fu)", intrinsics.fu), ("intrinsics[1] (fv)", intrinsics.fv)] {
            if value <= 0.0 {
                return Err(CameraError::NonPositive { field: name.to_owned(), value });
            }
        }
        for (name, value) in distortion.coefficients() {
            check_finite(&format!("distortion_coefficients ({name})"), value)?;
        }
        let foreign = match distortion.model {
            DistortionModel::RadialTangential => [("k4", distortion.k4)].to_vec(),
            DistortionModel::Equidistant => [("p1", distortion.p1), ("p2", distortion.p2)].to_vec(),
        };
        if let Some((name, value)) = foreign.into_iter().find(|(_, v)| *v != 0.0) {
            return Err(CameraError::Unsupported {
                field: format!("distortion_coefficients ({name})"),
                value: value.to_string(),
                supported: format!("0: the {} model has no {name}", distortion.model.name()),
            });
        }
        if resolution.width == 0 || resolution.height == 0 {
            return Err(CameraError::ZeroResolution {
                width: i64::from(resolution.width),
                height: i64::from(resolution.height),
            });
        }
        for value in world_from_camera.translation.vector.iter().chain(world_from_camera.rotation.matrix().iter()) {
            check_finite("T_BS", *value)?;
        }
        check_rotation(world_from_camera.rotation.matrix())?;
        Ok(Self {
            intrinsics,
            distortion,
            resolution,
            camera_from_world: world_from_camera.inverse(),
            world_from_camera,
            valid_radius_sq: distortion.valid_radius_sq(),
        })
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The distortion coefficients.
    pub fn distortion(&self) -> &Distortion {
        &self.distortion
    }

    /// The image size.
    pub fn resolution(&self) -> Resolution {
        self.resolution
    }

    /// The camera's pose: maps camera coordinates to world coordinates.
    pub fn world_from_camera(&self) -> &IsometryMatrix3<f64> {
        &self.world_from_camera
    }

    /// The inverse pose: maps world coordinates to camera coordinates (`P_c = R P_w + T`).
    pub fn camera_from_world(&self) -> &IsometryMatrix3<f64> {
        &self.camera_from_world
    }

    /// The optical centre in the world.
    pub fn centre_in_world(&self) -> Point3<f64> {
        Point3::from(self.world_from_camera.translation.vector)
    }

    /// Squared normalised radius (undistorted) inside which the lens model is invertible.
    pub fn valid_radius_sq(&self) -> f64 {
        self.valid_radius_sq
    }

    /// Whether a pixel coordinate lies on the image (pixel centres at integers).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x < f64::from(self.resolution.width) - 0.5
            && pixel.y < f64::from(self.resolution.height) - 0.5
    }

    /// Projects a world point to a pixel. `None` when the point is behind the camera or
    /// outside the lens model's valid domain; a pixel off the image is still returned (see
    /// [`Camera::contains`]).
    pub fn project(&self, p_world: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_from_camera(&(self.camera_from_world * p_world))
    }

    /// Projects a point given in camera coordinates.
    pub fn project_from_camera(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        let normalised = self.normalise(p_camera)?;
        Some(self.to_pixel(self.distortion.distort(normalised)))
    }

    /// Projects a world point and returns `d pixel / d p_world` (2x3) beside the pixel.
    pub fn project_with_jacobian(&self, p_world: &Point3<f64>) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        let p_camera = self.camera_from_world * p_world;
        let (pixel, d_pixel_d_camera) = self.project_from_camera_with_jacobian(&p_camera)?;
        Some((pixel, d_pixel_d_camera * self.camera_from_world.rotation.matrix()))
    }

    /// Projects a camera-frame point and returns `d pixel / d p_camera` (2x3).
    pub fn project_from_camera_with_jacobian(&self, p_camera: &Point3<f64>) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        let normalised = self.normalise(p_camera)?;
        let (distorted, d_distorted) = self.distortion.apply(normalised);
        let inv_z = 1.0 / p_camera.z;
        // d (X/Z, Y/Z) / d (X, Y, Z)
        let d_normalised = Matrix2x3::new(inv_z, 0.0, -normalised.x * inv_z, 0.0, inv_z, -normalised.y * inv_z);
        let focal = Matrix2::new(self.intrinsics.fu, 0.0, 0.0, self.intrinsics.fv);
        Some((self.to_pixel(distorted), focal * d_distorted * d_normalised))
    }

    /// The unit ray in camera coordinates through a pixel, undistorting iteratively.
    /// `None` when the pixel lies outside the image of the lens model's valid domain.
    pub fn unproject(&self, pixel: &Point2<f64>) -> Option<Unit<Vector3<f64>>> {
        let normalised = self.undistort(Vector2::new(
            (pixel.x - self.intrinsics.cu) / self.intrinsics.fu,
            (pixel.y - self.intrinsics.cv) / self.intrinsics.fv,
        ))?;
        Some(Unit::new_normalize(Vector3::new(normalised.x, normalised.y, 1.0)))
    }

    /// The ray through a pixel in world coordinates: the camera centre and a unit direction.
    pub fn ray_in_world(&self, pixel: &Point2<f64>) -> Option<(Point3<f64>, Unit<Vector3<f64>>)> {
        let direction = self.unproject(pixel)?;
        Some((self.centre_in_world(), Unit::new_unchecked(self.world_from_camera.rotation * direction.into_inner())))
    }

    /// Inverts the distortion by Newton's method on the 2x2 Jacobian, starting from the
    /// distorted point itself; steps are halved when they would leave the valid domain.
    pub fn undistort(&self, distorted: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut x = distorted;
        if x.norm_squared() > self.valid_radius_sq {
            x *= (self.valid_radius_sq / x.norm_squared()).sqrt() * 0.5;
        }
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (value, jacobian) = self.distortion.apply(x);
            let residual = value - distorted;
            if residual.norm() < UNDISTORT_TOLERANCE {
                return Some(x);
            }
            let step = jacobian.try_inverse()? * residual;
            let mut next = x - step;
            let mut halvings = 0;
            while next.norm_squared() > self.valid_radius_sq {
                halvings += 1;
                if halvings > 40 {
                    return None;
                }
                next = x - step * 0.5f64.powi(halvings);
            }
            x = next;
        }
        let (value, _) = self.distortion.apply(x);
        ((value - distorted).norm() < UNDISTORT_TOLERANCE * 100.0).then_some(x)
    }

    fn normalise(&self, p_camera: &Point3<f64>) -> Option<Vector2<f64>> {
        // Written so that a NaN depth is refused too.
        if p_camera.z.is_nan() || p_camera.z <= MIN_DEPTH_M {
            return None;
        }
        let normalised = Vector2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        (normalised.norm_squared() <= self.valid_radius_sq).then_some(normalised)
    }

    fn to_pixel(&self, distorted: Vector2<f64>) -> Point2<f64> {
        Point2::new(
            self.intrinsics.fu * distorted.x + self.intrinsics.cu,
            self.intrinsics.fv * distorted.y + self.intrinsics.cv,
        )
    }
}

/// Refuses a rotation block that is not orthonormal or not proper.
fn check_rotation(r: &Matrix3<f64>) -> Result<(), CameraError> {
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    if deviation.is_nan() || deviation > ORTHONORMAL_TOLERANCE {
        return Err(CameraError::NotOrthonormal { deviation });
    }
    let determinant = r.determinant();
    if determinant < 0.0 {
        return Err(CameraError::Reflection { determinant });
    }
    Ok(())
}

/// Validates a 4x4 homogeneous camera-to-world transform (EuRoC `T_BS`) and turns it into a
/// pose, keeping the rotation matrix exactly as given so that writing it back reproduces the
/// file.
pub fn pose_from_matrix(m: &Matrix4<f64>) -> Result<IsometryMatrix3<f64>, CameraError> {
    for value in m.iter() {
        check_finite("T_BS", *value)?;
    }
    let row = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if row != [0.0, 0.0, 0.0, 1.0] {
        return Err(CameraError::NotRigid { row });
    }
    let rotation: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    check_rotation(&rotation)?;
    Ok(IsometryMatrix3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        Rotation3::from_matrix_unchecked(rotation),
    ))
}

/// The pose of a camera at `eye` looking at `target`, in OpenCV axes (x right, y down,
/// z forward), with image "up" towards world `up`. Returns `world_from_camera`.
///
/// `None` when `eye == target` or the viewing direction is parallel to `up`.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>, up: &Vector3<f64>) -> Option<IsometryMatrix3<f64>> {
    let forward = (target - eye).try_normalize(1e-12)?;
    let right = forward.cross(up).try_normalize(1e-12)?;
    let down = forward.cross(&right);
    let rotation = Matrix3::from_columns(&[right, down, forward]);
    Some(IsometryMatrix3::from_parts(Translation3::from(eye.coords), Rotation3::from_matrix_unchecked(rotation)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strongly distorted 640x480 camera like the `distorted` fixture preset.
    fn distorted_camera() -> Camera {
        let pose = look_at(&Point3::new(2.9, 2.9, 2.8), &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
        Camera::new(
            Intrinsics { fu: 448.0, fv: 447.0, cu: 321.3, cv: 238.7 },
            Distortion { k1: -0.3, k2: 0.07, p1: 2e-4, p2: -3e-4, k3: 0.0, ..Distortion::none() },
            Resolution { width: 640, height: 480 },
            pose,
        )
        .unwrap()
    }

    #[test]
    fn unproject_then_project_round_trips_over_the_whole_image() {
        let camera = distorted_camera();
        let mut worst: f64 = 0.0;
        for v in (0..480).step_by(3) {
            for u in (0..640).step_by(3) {
                let pixel = Point2::new(u as f64, v as f64);
                let ray = camera.unproject(&pixel).expect("every pixel has a ray");
                let p_camera = Point3::from(ray.into_inner() * 3.7);
                let back = camera.project_from_camera(&p_camera).unwrap();
                worst = worst.max((back - pixel).norm());
            }
        }
        assert!(worst < 1e-6, "worst round trip {worst} px");
    }

    #[test]
    fn project_then_unproject_round_trips_through_the_world() {
        let camera = distorted_camera();
        for (i, j) in [(0.0, 0.0), (1.3, -0.7), (-1.0, 1.4), (0.4, 0.2)] {
            let p_world = Point3::new(i, j, 0.1);
            let pixel = camera.project(&p_world).unwrap();
            let (origin, direction) = camera.ray_in_world(&pixel).unwrap();
            let towards = (p_world - origin).normalize();
            assert!((towards - direction.into_inner()).norm() < 1e-9);
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let camera = distorted_camera();
        let h = 1e-6;
        for p in [Point3::new(0.3, -0.2, 0.15), Point3::new(-1.2, 1.1, 0.6), Point3::new(1.5, 1.4, 0.0)] {
            let (_, jacobian) = camera.project_with_jacobian(&p).unwrap();
            for axis in 0..3 {
                let mut plus = p;
                let mut minus = p;
                plus[axis] += h;
                minus[axis] -= h;
                let numeric = (camera.project(&plus).unwrap() - camera.project(&minus).unwrap()) / (2.0 * h);
                let analytic = jacobian.column(axis);
                assert!(
                    (numeric - analytic).norm() < 1e-5 * (1.0 + analytic.norm()),
                    "axis {axis}: numeric {numeric} analytic {analytic}"
                );
            }
        }
    }

    #[test]
    fn points_behind_the_camera_do_not_project() {
        let camera = distorted_camera();
        let behind = camera.world_from_camera() * Point3::new(0.0, 0.0, -1.0);
        assert!(camera.project(&behind).is_none());
    }

    #[test]
    fn folding_lens_model_has_a_finite_domain() {
        // k1 = -0.3 alone folds back at r² = 1 / (3 · 0.3).
        let d = Distortion { k1: -0.3, ..Distortion::none() };
        assert!((d.valid_radius_sq() - 1.0 / 0.9).abs() < 1e-9);
        assert_eq!(Distortion::none().valid_radius_sq(), MAX_RADIUS_SQ);
    }

    #[test]
    fn look_at_uses_opencv_axes() {
        let pose = look_at(&Point3::new(0.0, 0.0, 0.0), &Point3::new(1.0, 0.0, 0.0), &Vector3::z()).unwrap();
        let r = pose.rotation.matrix();
        assert_eq!(r.column(0), Vector3::new(0.0, -1.0, 0.0)); // x right = -y world when facing +x
        assert_eq!(r.column(1), Vector3::new(0.0, 0.0, -1.0)); // y down
        assert_eq!(r.column(2), Vector3::new(1.0, 0.0, 0.0)); // z forward
    }

    #[test]
    fn invalid_numbers_are_refused_by_field() {
        let pose = IsometryMatrix3::identity();
        let res = Resolution { width: 10, height: 10 };
        let good = Intrinsics { fu: 1.0, fv: 1.0, cu: 0.0, cv: 0.0 };
        let err = Camera::new(Intrinsics { fv: -1.0, ..good }, Distortion::none(), res, pose).unwrap_err();
        assert!(matches!(err, CameraError::NonPositive { ref field, .. } if field.contains("fv")));
        let err = Camera::new(good, Distortion { p2: f64::NAN, ..Distortion::none() }, res, pose).unwrap_err();
        assert!(matches!(err, CameraError::NonFinite { ref field, .. } if field.contains("p2")));
        let err = Camera::new(good, Distortion::none(), Resolution { width: 0, height: 3 }, pose).unwrap_err();
        assert!(matches!(err, CameraError::ZeroResolution { .. }));
    }

    #[test]
    fn pose_matrix_validation() {
        let mut m = Matrix4::identity();
        m[(0, 1)] = 1e-5;
        assert!(matches!(pose_from_matrix(&m), Err(CameraError::NotOrthonormal { .. })));
        let mut m = Matrix4::identity();
        m[(2, 2)] = -1.0;
        assert!(matches!(pose_from_matrix(&m), Err(CameraError::Reflection { .. })));
        let mut m = Matrix4::identity();
        m[(3, 0)] = 0.5;
        assert!(matches!(pose_from_matrix(&m), Err(CameraError::NotRigid { .. })));
        let mut m = Matrix4::identity();
        m[(1, 3)] = f64::INFINITY;
        assert!(matches!(pose_from_matrix(&m), Err(CameraError::NonFinite { .. })));
        // Tiny deviations within 1e-6 are accepted as they are.
        let mut m = Matrix4::identity();
        m[(0, 1)] = 1e-7;
        assert_eq!(pose_from_matrix(&m).unwrap().rotation.matrix()[(0, 1)], 1e-7);
    }

    proptest::proptest! {
        #[test]
        fn distortion_jacobian_matches_differences(
            x in -0.8f64..0.8, y in -0.6f64..0.6,
            k1 in -0.3f64..0.1, k2 in 0.0f64..0.1, p1 in -1e-3f64..1e-3, p2 in -1e-3f64..1e-3, k3 in -0.01f64..0.01,
        ) {
            let d = Distortion { k1, k2, p1, p2, k3, ..Distortion::none() };
            let h = 1e-7;
            let (_, j) = d.apply(Vector2::new(x, y));
            let dx = (d.apply(Vector2::new(x + h, y)).0 - d.apply(Vector2::new(x - h, y)).0) / (2.0 * h);
            let dy = (d.apply(Vector2::new(x, y + h)).0 - d.apply(Vector2::new(x, y - h)).0) / (2.0 * h);
            proptest::prop_assert!((dx - j.column(0)).norm() < 1e-6);
            proptest::prop_assert!((dy - j.column(1)).norm() < 1e-6);
            // The Jacobian-free mapping is the same one.
            proptest::prop_assert!((d.distort(Vector2::new(x, y)) - d.apply(Vector2::new(x, y)).0).norm() < 1e-15);
        }

        #[test]
        fn undistort_inverts_distort_inside_the_domain(
            x in -1.2f64..1.2, y in -1.0f64..1.0,
            k1 in -0.35f64..0.1, k2 in 0.0f64..0.1, p1 in -1e-3f64..1e-3, p2 in -1e-3f64..1e-3,
        ) {
            let camera = Camera::new(
                Intrinsics { fu: 500.0, fv: 500.0, cu: 320.0, cv: 240.0 },
                Distortion { k1, k2, p1, p2, k3: 0.0, ..Distortion::none() },
                Resolution { width: 640, height: 480 },
                IsometryMatrix3::identity(),
            ).unwrap();
            let p = Vector2::new(x, y);
            proptest::prop_assume!(p.norm_squared() < 0.9 * camera.valid_radius_sq());
            let (distorted, _) = camera.distortion().apply(p);
            let back = camera.undistort(distorted).unwrap();
            proptest::prop_assert!((back - p).norm() < 1e-9, "{back} vs {p}");
        }

        /// The equidistant model: its Jacobian against central differences (near the axis,
        /// where the Taylor form takes over, too), and OpenCV's fisheye formula.
        #[test]
        fn equidistant_jacobian_and_formula(
            x in -1.5f64..1.5, y in -1.2f64..1.2, tiny in proptest::bool::ANY,
            k1 in -0.1f64..0.1, k2 in -0.05f64..0.05, k3 in -0.01f64..0.01, k4 in -0.005f64..0.005,
        ) {
            let d = Distortion::equidistant(k1, k2, k3, k4);
            let p = if tiny { Vector2::new(x, y) * 1e-5 } else { Vector2::new(x, y) };
            let h = if tiny { 1e-9 } else { 1e-7 };
            let (value, j) = d.apply(p);
            let dx = (d.apply(Vector2::new(p.x + h, p.y)).0 - d.apply(Vector2::new(p.x - h, p.y)).0) / (2.0 * h);
            let dy = (d.apply(Vector2::new(p.x, p.y + h)).0 - d.apply(Vector2::new(p.x, p.y - h)).0) / (2.0 * h);
            proptest::prop_assert!((dx - j.column(0)).norm() < 1e-6, "{dx} vs {}", j.column(0));
            proptest::prop_assert!((dy - j.column(1)).norm() < 1e-6, "{dy} vs {}", j.column(1));
            proptest::prop_assert!((d.distort(p) - value).norm() < 1e-15);
            // cv::fisheye::distortPoints: θ = atan(r), θ_d = θ (1 + k1 θ² + ...), x_d = (θ_d / r) x.
            let r = p.norm();
            let theta = r.atan();
            let theta_d = theta * (1.0 + k1 * theta.powi(2) + k2 * theta.powi(4) + k3 * theta.powi(6) + k4 * theta.powi(8));
            let expected = if r > 0.0 { p * (theta_d / r) } else { p };
            proptest::prop_assert!((value - expected).norm() < 1e-12 * (1.0 + r), "{value} vs {expected}");
        }

        #[test]
        fn equidistant_undistort_inverts_distort(
            x in -3.0f64..3.0, y in -3.0f64..3.0,
            k1 in -0.1f64..0.1, k2 in -0.05f64..0.05, k3 in -0.01f64..0.01, k4 in -0.005f64..0.005,
        ) {
            let camera = Camera::new(
                Intrinsics { fu: 300.0, fv: 300.0, cu: 320.0, cv: 240.0 },
                Distortion::equidistant(k1, k2, k3, k4),
                Resolution { width: 640, height: 480 },
                IsometryMatrix3::identity(),
            ).unwrap();
            let p = Vector2::new(x, y);
            proptest::prop_assume!(p.norm_squared() < 0.9 * camera.valid_radius_sq());
            let back = camera.undistort(camera.distortion().distort(p)).unwrap();
            proptest::prop_assert!((back - p).norm() < 1e-9 * (1.0 + p.norm()), "{back} vs {p}");
        }
    }

    /// A camera model refuses coefficients its model does not have.
    #[test]
    fn coefficients_of_the_other_model_are_refused() {
        let k = Intrinsics { fu: 300.0, fv: 300.0, cu: 320.0, cv: 240.0 };
        let res = Resolution { width: 640, height: 480 };
        let pose = IsometryMatrix3::identity();
        let fisheye = Distortion { p1: 1e-3, ..Distortion::equidistant(0.1, 0.0, 0.0, 0.0) };
        let err = Camera::new(k, fisheye, res, pose).unwrap_err();
        assert!(err.to_string().contains("p1") && err.to_string().contains("equidistant"), "{err}");
        let radtan = Distortion { k4: 0.01, ..Distortion::none() };
        assert!(Camera::new(k, radtan, res, pose).unwrap_err().to_string().contains("k4"));
        // A strong fisheye keeps a wide valid domain (the slope of θ_d stays positive).
        let wide = Camera::new(k, Distortion::equidistant(-0.02, 0.003, 0.0, 0.0), res, pose).unwrap();
        assert!(wide.valid_radius_sq() > 50.0, "{}", wide.valid_radius_sq());
    }
}

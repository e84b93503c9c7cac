//! Camera pose from landmarks in one frame (seed 000, eq. 4-19), then Levenberg-Marquardt.
//!
//! **Linear solution** (Ito-Ishii). With `A2 = a2·c`, each landmark `p` seen at `(i, j)`
//! gives two equations linear in the 11-vector `g = (a', B', D', u1, u2)`:
//! `i = (a'·p) i + B'·p + u1` and `j = (a'·p) j + D'·p + u2`, stacked as `N g = w` and solved
//! by least squares (>= 6 non-coplanar landmarks). The camera centre follows from
//! `[a'; B'; D'] c = (1, -u1, -u2)`, the axes from `a2 = A2 a'`,
//! `a1 = -(A2 B' + i_p a2) / f_i`, `a3 = -(A2 D' + j_p a2) / f_j`, with `|a2| = 1` fixing
//! `|A2|` and the landmarks being in front of the camera fixing its sign. The intrinsics
//! are known, so the equations are written in undistorted normalised image coordinates, and
//! both sides are Hartley-normalised (centred, scaled) before the solve.
//!
//! With noise the recovered rotation is not orthonormal: it is projected onto SO(3) (nearest
//! rotation by SVD), then the pose is refined by LM on the reprojection error through the
//! full lens model, and its covariance is `σ² (JᵀJ)⁻¹` with `σ²` from the residuals.
//!
//! In this module `a1`, `a2`, `a3` are the OpenCV camera axes x, z (optical), y. The paper's
//! own image axis `j` points the other way; [`paper_camera_from_world`] maps its angles.

use crate::Camera;
use crate::lm::{LeastSquares, LmParams, LmReport, minimise};
use nalgebra::{
    DMatrix, DVector, IsometryMatrix3, Matrix3, Matrix6, Point2, Point3, Rotation3, Translation3, Vector2, Vector3,
};
use thiserror::Error;

/// Landmarks the linear solution needs at the least.
pub const MIN_LANDMARKS: usize = 6;

/// Ratio of the smallest to the largest spread of the landmarks below which they count as
/// coplanar (the 11-parameter system is then rank-deficient).
const COPLANARITY_RATIO: f64 = 1e-3;

/// A landmark: a known world point and where the camera sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark {
    /// World position (m).
    pub world: Point3<f64>,
    /// Observed pixel (distorted, as in the image).
    pub pixel: Point2<f64>,
}

/// Why a pose cannot be computed from the landmarks given.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrationError {
    /// Fewer than [`MIN_LANDMARKS`].
    #[error("{found} landmarks given; the linear solution needs at least 6")]
    TooFewLandmarks {
        /// How many were given.
        found: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("landmark {index} has a non-finite coordinate")]
    NonFinite {
        /// Its index.
        index: usize,
    },
    /// Two landmarks at the same world position.
    #[error("landmarks {first} and {second} are at the same world position")]
    Duplicate {
        /// The first index.
        first: usize,
        /// The second index.
        second: usize,
    },
    /// All landmarks (nearly) on one plane.
    #[error(
        "the landmarks are coplanar (thickness {ratio:.1e} of their extent); the 11-parameter solution needs them spread in depth"
    )]
    Coplanar {
        /// Smallest over largest principal spread.
        ratio: f64,
    },
    /// A pixel outside the lens model's invertible domain.
    #[error("landmark {index}: pixel outside the lens model's domain")]
    Unprojectable {
        /// Its index.
        index: usize,
    },
    /// Landmarks that end up behind the camera.
    #[error("landmarks {indices:?} lie behind the camera: wrong correspondences?")]
    BehindCamera {
        /// Their indices.
        indices: Vec<usize>,
    },
    /// The linear system has no unique solution.
    #[error("the linear system is singular for these landmarks")]
    Singular,
    /// An observation names a camera the rig does not have.
    #[error("observation {index} is of camera {camera}, which the rig does not have")]
    NoSuchCamera {
        /// The observation's index.
        index: usize,
        /// The camera index it gives.
        camera: usize,
    },
}

/// A refined pose with its quality.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// The camera pose (camera to world).
    pub world_from_camera: IsometryMatrix3<f64>,
    /// The linear (Ito-Ishii) solution before refinement.
    pub linear_world_from_camera: IsometryMatrix3<f64>,
    /// RMS reprojection error after refinement (px).
    pub rms_px: f64,
    /// Covariance of (rotation vector, camera centre) in (rad, m); the rotation perturbation
    /// is applied on the left of camera_from_world.
    pub covariance: Matrix6<f64>,
    /// What the refinement did.
    pub report: LmReport,
}

/// The paper's rotation from its angles (alpha about X, beta about Y, phi about Z; seed 000
/// eq. 1-3): rows `a1, a2, a3`, with `a2` the optical axis.
pub fn paper_axes(alpha: f64, beta: f64, phi: f64) -> Matrix3<f64> {
    let (sa, ca) = alpha.sin_cos();
    let (sb, cb) = beta.sin_cos();
    let (sf, cf) = phi.sin_cos();
    Matrix3::new(
        cb * cf + sa * sb * sf,
        ca * sf,
        -sb * cf + sa * cb * sf,
        -cb * sf + sa * sb * cf,
        ca * cf,
        sb * sf + sa * cb * cf,
        ca * sb,
        -sa,
        ca * cb,
    )
}

/// The OpenCV camera_from_world rotation of the paper's axes. The paper's triad is
/// right-handed with `a2` forward, so OpenCV's y (down) is `-a3`: the paper's image row `j`
/// grows upwards, `v = c_v - (j - j_p)`.
pub fn paper_camera_from_world(axes: &Matrix3<f64>) -> Rotation3<f64> {
    let (a1, a2, a3) = (axes.row(0), axes.row(1), axes.row(2));
    Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[a1.into_owned(), -a3.into_owned(), a2.into_owned()]))
}

/// Nearest rotation (Frobenius) to a 3x3 matrix.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(Rotation3::from_matrix_unchecked(u * d * v_t))
}

fn validate(landmarks: &[Landmark]) -> Result<(), CalibrationError> {
    if landmarks.len() < MIN_LANDMARKS {
        return Err(CalibrationError::TooFewLandmarks { found: landmarks.len() });
    }
    for (index, l) in landmarks.iter().enumerate() {
        if !(l.world.iter().all(|v| v.is_finite()) && l.pixel.iter().all(|v| v.is_finite())) {
            return Err(CalibrationError::NonFinite { index });
        }
    }
    let centroid = landmarks.iter().fold(Vector3::zeros(), |s, l| s + l.world.coords) / landmarks.len() as f64;
    let extent = landmarks.iter().map(|l| (l.world.coords - centroid).norm()).fold(0.0, f64::max);
    for (first, a) in landmarks.iter().enumerate() {
        for (offset, b) in landmarks[first + 1..].iter().enumerate() {
            if (a.world - b.world).norm() <= 1e-9 * extent.max(1.0) {
                return Err(CalibrationError::Duplicate { first, second: first + 1 + offset });
            }
        }
    }
    let mut scatter = Matrix3::zeros();
    for l in landmarks {
        let d = l.world.coords - centroid;
        scatter += d * d.transpose();
    }
    let eig = scatter.symmetric_eigenvalues();
    let ratio = (eig.min().max(0.0) / eig.max().max(f64::MIN_POSITIVE)).sqrt();
    if ratio < COPLANARITY_RATIO {
        return Err(CalibrationError::Coplanar { ratio });
    }
    Ok(())
}

/// The Ito-Ishii linear solution for a camera of known intrinsics and distortion.
pub fn linear_pose(camera: &Camera, landmarks: &[Landmark]) -> Result<IsometryMatrix3<f64>, CalibrationError> {
    validate(landmarks)?;
    let k = camera.intrinsics();
    let image: Vec<Vector2<f64>> = landmarks
        .iter()
        .enumerate()
        .map(|(index, l)| {
            camera
                .undistort(Vector2::new((l.pixel.x - k.cu) / k.fu, (l.pixel.y - k.cv) / k.fv))
                .ok_or(CalibrationError::Unprojectable { index })
        })
        .collect::<Result<_, _>>()?;
    let n = landmarks.len() as f64;
    // Hartley normalisation: image points to mean distance sqrt(2), world to sqrt(3).
    let image_mean = image.iter().sum::<Vector2<f64>>() / n;
    let image_scale =
        std::f64::consts::SQRT_2 / (image.iter().map(|p| (p - image_mean).norm()).sum::<f64>() / n).max(1e-12);
    let world_mean = landmarks.iter().map(|l| l.world.coords).sum::<Vector3<f64>>() / n;
    let world_scale =
        3f64.sqrt() / (landmarks.iter().map(|l| (l.world.coords - world_mean).norm()).sum::<f64>() / n).max(1e-12);
    let mut big_n = DMatrix::<f64>::zeros(2 * landmarks.len(), 11);
    let mut w = DVector::<f64>::zeros(2 * landmarks.len());
    for (r, (l, x)) in landmarks.iter().zip(&image).enumerate() {
        let p = (l.world.coords - world_mean) * world_scale;
        let (i, j) = ((x.x - image_mean.x) * image_scale, (x.y - image_mean.y) * image_scale);
        for c in 0..3 {
            big_n[(2 * r, c)] = i * p[c];
            big_n[(2 * r, 3 + c)] = p[c];
            big_n[(2 * r + 1, c)] = j * p[c];
            big_n[(2 * r + 1, 6 + c)] = p[c];
        }
        big_n[(2 * r, 9)] = 1.0;
        big_n[(2 * r + 1, 10)] = 1.0;
        w[2 * r] = i;
        w[2 * r + 1] = j;
    }
    let svd = big_n.svd(true, true);
    let singular = svd.singular_values.max() * 1e-10;
    if svd.singular_values.min() <= singular {
        return Err(CalibrationError::Singular);
    }
    let g = svd.solve(&w, singular).map_err(|_| CalibrationError::Singular)?;
    let a_prime = Vector3::new(g[0], g[1], g[2]);
    let b_prime = Vector3::new(g[3], g[4], g[5]);
    let d_prime = Vector3::new(g[6], g[7], g[8]);
    let (u1, u2) = (g[9], g[10]);
    // Camera centre (normalised world frame): [a'; B'; D'] c = (1, -u1, -u2).
    let m = Matrix3::from_rows(&[a_prime.transpose(), b_prime.transpose(), d_prime.transpose()]);
    let centre = m.try_inverse().ok_or(CalibrationError::Singular)? * Vector3::new(1.0, -u1, -u2);
    // |a2| = 1 fixes |A2|; landmarks in front (a2·(p - c) > 0) fix its sign.
    let in_front: Vec<f64> =
        landmarks.iter().map(|l| a_prime.dot(&((l.world.coords - world_mean) * world_scale - centre))).collect();
    let sign = if in_front.iter().filter(|d| **d > 0.0).count() * 2 >= in_front.len() { 1.0 } else { -1.0 };
    let behind: Vec<usize> = in_front.iter().enumerate().filter(|(_, d)| **d * sign <= 0.0).map(|(i, _)| i).collect();
    if !behind.is_empty() {
        return Err(CalibrationError::BehindCamera { indices: behind });
    }
    let a2_scale = sign / a_prime.norm();
    let a2 = a_prime * a2_scale;
    // In the normalised image, f = image_scale and the principal point is -scale * mean.
    let (f, ip, jp) = (image_scale, -image_scale * image_mean.x, -image_scale * image_mean.y);
    let a1 = -(b_prime * a2_scale + a2 * ip) / f;
    let a3 = -(d_prime * a2_scale + a2 * jp) / f;
    let rows = Matrix3::from_rows(&[a1.transpose(), a3.transpose(), a2.transpose()]);
    let camera_from_world = nearest_rotation(&rows).ok_or(CalibrationError::Singular)?;
    let centre_world = world_mean + centre / world_scale;
    Ok(IsometryMatrix3::from_parts(Translation3::from(centre_world), camera_from_world.inverse()))
}

/// One camera of a rig: its lens (intrinsics and distortion; its own pose is not used) and
/// where it sits on the rig.
#[derive(Debug, Clone, Copy)]
pub struct RigCamera<'a> {
    /// The camera's lens model.
    pub camera: &'a Camera,
    /// The rig frame in the camera's frame: `X_camera = camera_from_rig X_rig`.
    pub camera_from_rig: IsometryMatrix3<f64>,
}

/// A landmark seen by one camera of a rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigObservation {
    /// Index of the camera in the rig.
    pub camera: usize,
    /// The landmark and its pixel in that camera.
    pub landmark: Landmark,
}

/// A rig's pose from landmarks seen by any of its cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct RigEstimate {
    /// The rig pose (rig to world).
    pub world_from_rig: IsometryMatrix3<f64>,
    /// RMS reprojection error over all observations after refinement (px).
    pub rms_px: f64,
    /// Covariance of (rotation vector, rig origin) in (rad, m), the rotation perturbation
    /// applied on the left of rig_from_world.
    pub covariance: Matrix6<f64>,
    /// The camera whose linear solution started the refinement.
    pub start_camera: usize,
    /// What the refinement did.
    pub report: LmReport,
}

/// Reprojection residuals of a rig pose (rig_from_world rotation, rig origin in the world)
/// over landmarks seen by its cameras; one camera at the rig origin is the single-camera
/// problem.
struct Reprojection<'a> {
    cameras: &'a [RigCamera<'a>],
    observations: &'a [RigObservation],
}

type PoseState = (Rotation3<f64>, Point3<f64>);

/// Residual of a point that does not project: large enough to push the solver away.
const UNPROJECTED_RESIDUAL_PX: f64 = 1e4;

impl LeastSquares<PoseState> for Reprojection<'_> {
    fn evaluate(&self, (rotation, centre): &PoseState) -> (DVector<f64>, DMatrix<f64>) {
        let mut r = DVector::zeros(2 * self.observations.len());
        let mut j = DMatrix::zeros(2 * self.observations.len(), 6);
        for (k, o) in self.observations.iter().enumerate() {
            let Some(rig) = self.cameras.get(o.camera) else {
                r[2 * k] = UNPROJECTED_RESIDUAL_PX;
                r[2 * k + 1] = UNPROJECTED_RESIDUAL_PX;
                continue;
            };
            let l = &o.landmark;
            let p_rig = Point3::from(rotation * (l.world - centre));
            let p_camera = rig.camera_from_rig * p_rig;
            match rig.camera.project_from_camera_with_jacobian(&p_camera) {
                Some((pixel, d_pixel)) => {
                    r[2 * k] = pixel.x - l.pixel.x;
                    r[2 * k + 1] = pixel.y - l.pixel.y;
                    // d p_rig / d omega = -[p_rig]x (left perturbation), d p_rig / d c = -R,
                    // then through the fixed camera_from_rig rotation.
                    let r_cr = rig.camera_from_rig.rotation.matrix();
                    let d_omega = r_cr * -p_rig.coords.cross_matrix();
                    let d_centre = r_cr * -rotation.matrix();
                    j.view_mut((2 * k, 0), (2, 3)).copy_from(&(d_pixel * d_omega));
                    j.view_mut((2 * k, 3), (2, 3)).copy_from(&(d_pixel * d_centre));
                }
                None => {
                    r[2 * k] = UNPROJECTED_RESIDUAL_PX;
                    r[2 * k + 1] = UNPROJECTED_RESIDUAL_PX;
                }
            }
        }
        (r, j)
    }

    fn step(&self, (rotation, centre): &PoseState, delta: &DVector<f64>) -> PoseState {
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        (Rotation3::new(omega) * rotation, centre + Vector3::new(delta[3], delta[4], delta[5]))
    }
}

/// LM from `start` (rig to world) over the observations: the refined pose, the RMS error
/// and the covariance `σ² (JᵀJ)⁻¹` with `σ²` from the residuals.
fn refine(
    cameras: &[RigCamera<'_>],
    observations: &[RigObservation],
    start: &IsometryMatrix3<f64>,
) -> (IsometryMatrix3<f64>, f64, Matrix6<f64>, LmReport) {
    let problem = Reprojection { cameras, observations };
    let start = (start.rotation.inverse(), Point3::from(start.translation.vector));
    let ((rotation, centre), report) = minimise(&problem, start, &LmParams::default());
    let n = observations.len() as f64;
    let dof = (2.0 * n - 6.0).max(1.0);
    let sigma2 = 2.0 * report.final_cost / dof;
    let covariance = report
        .information
        .clone()
        .try_inverse()
        .map(|inv| Matrix6::from_iterator(inv.iter().copied()) * sigma2)
        .unwrap_or_else(|| Matrix6::from_element(f64::INFINITY));
    let pose = IsometryMatrix3::from_parts(Translation3::from(centre.coords), rotation.inverse());
    (pose, (2.0 * report.final_cost / n.max(1.0)).sqrt(), covariance, report)
}

/// The linear solution refined by LM on the reprojection error, with its covariance.
pub fn estimate_pose(camera: &Camera, landmarks: &[Landmark]) -> Result<PoseEstimate, CalibrationError> {
    let linear = linear_pose(camera, landmarks)?;
    let cameras = [RigCamera { camera, camera_from_rig: IsometryMatrix3::identity() }];
    let observations: Vec<RigObservation> =
        landmarks.iter().map(|&landmark| RigObservation { camera: 0, landmark }).collect();
    let (world_from_camera, rms_px, covariance, report) = refine(&cameras, &observations, &linear);
    Ok(PoseEstimate { world_from_camera, linear_world_from_camera: linear, rms_px, covariance, report })
}

/// A rig's pose from landmarks seen by its cameras, the relative poses of the cameras held
/// fixed: the linear solution of the camera that sees the most landmarks (it needs
/// [`MIN_LANDMARKS`] of them, spread in depth), then LM over every observation of every
/// camera. Errors name the observations by their index in `observations`.
pub fn estimate_rig_pose(
    cameras: &[RigCamera<'_>],
    observations: &[RigObservation],
) -> Result<RigEstimate, CalibrationError> {
    if let Some(index) = observations.iter().position(|o| o.camera >= cameras.len()) {
        return Err(CalibrationError::NoSuchCamera { index, camera: observations[index].camera });
    }
    let count = |c: usize| observations.iter().filter(|o| o.camera == c).count();
    let start_camera = (0..cameras.len()).max_by_key(|&c| (count(c), std::cmp::Reverse(c))).unwrap_or(0);
    let indices: Vec<usize> = (0..observations.len()).filter(|&k| observations[k].camera == start_camera).collect();
    let seen: Vec<Landmark> = indices.iter().map(|&k| observations[k].landmark).collect();
    let rig = cameras.get(start_camera).ok_or(CalibrationError::TooFewLandmarks { found: 0 })?;
    // Errors of the linear solution index the starting camera's landmarks: map them back.
    let linear = linear_pose(rig.camera, &seen).map_err(|e| e.reindexed(&indices))?;
    let start = linear * rig.camera_from_rig;
    let (world_from_rig, rms_px, covariance, report) = refine(cameras, observations, &start);
    Ok(RigEstimate { world_from_rig, rms_px, covariance, start_camera, report })
}

impl CalibrationError {
    /// The error with landmark indices mapped through `indices` (a subset's index to the
    /// full list's).
    fn reindexed(self, indices: &[usize]) -> Self {
        let map = |i: usize| indices.get(i).copied().unwrap_or(i);
        match self {
            Self::NonFinite { index } => Self::NonFinite { index: map(index) },
            Self::Duplicate { first, second } => Self::Duplicate { first: map(first), second: map(second) },
            Self::Unprojectable { index } => Self::Unprojectable { index: map(index) },
            Self::BehindCamera { indices: behind } => {
                Self::BehindCamera { indices: behind.into_iter().map(map).collect() }
            }
            other => other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lm::numeric_jacobian;
    use crate::{Distortion, Intrinsics, Resolution, look_at};

    fn camera(distortion: Distortion) -> Camera {
        let pose = look_at(&Point3::new(2.2, -1.9, 1.6), &Point3::new(0.0, 0.0, 0.8), &nalgebra::Vector3::z()).unwrap();
        Camera::new(
            Intrinsics { fu: 1000.0, fv: 1000.0, cu: 600.0, cv: 600.0 },
            distortion,
            Resolution { width: 1200, height: 1200 },
            pose,
        )
        .unwrap()
    }

    /// Landmarks spread in a volume around the camera's target, about 3 m away, covering
    /// most of the 1200 px image as a calibration set should.
    fn landmarks(camera: &Camera, n: usize, noise_px: f64, seed: u64) -> Vec<Landmark> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let world = Point3::new(-1.2 + 2.4 * next(), -1.2 + 2.4 * next(), 0.0 + 1.8 * next());
                let pixel = camera.project(&world).unwrap();
                // Box-Muller pixel noise.
                let (u1, u2) = (next().max(1e-300), next());
                let radius = noise_px * (-2.0 * u1.ln()).sqrt();
                let angle = std::f64::consts::TAU * u2;
                Landmark { world, pixel: Point2::new(pixel.x + radius * angle.cos(), pixel.y + radius * angle.sin()) }
            })
            .collect()
    }

    /// Centre distance (m) and rotation angle between two poses (rad, clamped so that a
    /// round-off trace just above 3 does not give NaN).
    fn pose_error(a: &IsometryMatrix3<f64>, b: &IsometryMatrix3<f64>) -> (f64, f64) {
        let cos = ((a.rotation.matrix().transpose() * b.rotation.matrix()).trace() - 1.0) / 2.0;
        ((a.translation.vector - b.translation.vector).norm(), cos.clamp(-1.0, 1.0).acos())
    }

    #[test]
    fn the_linear_solution_is_exact_on_noiseless_data() {
        for distortion in
            [Distortion::none(), Distortion { k1: -0.2, k2: 0.05, p1: 1e-4, p2: -2e-4, k3: 0.0, ..Distortion::none() }]
        {
            let cam = camera(distortion);
            let pose = linear_pose(&cam, &landmarks(&cam, 8, 0.0, 3)).unwrap();
            let (dc, dr) = pose_error(&pose, cam.world_from_camera());
            assert!(dc < 1e-9 && dr < 1e-9, "centre {dc} m, rotation {dr} rad");
        }
    }

    #[test]
    fn the_papers_angles_map_onto_an_opencv_camera() {
        let (alpha, beta, phi) = (0.3, -0.7, 1.1);
        let axes = paper_axes(alpha, beta, phi);
        assert!((axes * axes.transpose() - Matrix3::identity()).abs().max() < 1e-12);
        let rotation = paper_camera_from_world(&axes);
        assert!((rotation.matrix().determinant() - 1.0).abs() < 1e-12);
        // The paper's projection (f, principal point (ip, jp)) against the OpenCV camera.
        let (f, ip, jp) = (1000.0, 600.0, 600.0);
        let c = Vector3::new(0.4, -3.0, 1.2);
        let world_from_camera = IsometryMatrix3::from_parts(Translation3::from(c), rotation.inverse());
        let cam = Camera::new(
            Intrinsics { fu: f, fv: f, cu: ip, cv: jp },
            Distortion::none(),
            Resolution { width: 1200, height: 1200 },
            world_from_camera,
        )
        .unwrap();
        let a2 = axes.row(1).transpose();
        // A point on the paper's optical axis, offset along a1 and a3.
        let p = Point3::from(c + a2 * 3.0 + axes.row(0).transpose() * 0.2 + axes.row(2).transpose() * 0.1);
        let d = p.coords - c;
        let (i, j) = (
            f * axes.row(0).dot(&d.transpose()) / a2.dot(&d) + ip,
            f * axes.row(2).dot(&d.transpose()) / a2.dot(&d) + jp,
        );
        let pixel = cam.project(&p).unwrap();
        assert!((pixel.x - i).abs() < 1e-9, "u {} vs i {i}", pixel.x);
        assert!((pixel.y - (jp - (j - jp))).abs() < 1e-9, "v {} vs j {j}", pixel.y);
    }

    #[test]
    fn one_frame_calibration_on_8_landmarks_with_half_a_pixel_of_noise() {
        let cam = camera(Distortion { k1: -0.1, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0, ..Distortion::none() });
        let distance = (cam.centre_in_world() - Point3::new(0.0, 0.0, 0.8)).norm();
        assert!((distance - 3.0).abs() < 0.2, "the scene is about 3 m away ({distance})");
        let mut errors = Vec::new();
        for seed in 1..=40 {
            let estimate = estimate_pose(&cam, &landmarks(&cam, 8, 0.5, seed)).unwrap();
            assert!(estimate.report.converged);
            assert!(estimate.rms_px < 1.0, "rms {}", estimate.rms_px);
            errors.push(pose_error(&estimate.world_from_camera, cam.world_from_camera()).0);
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        println!("mean camera-centre error {:.2} mm over 40 trials", mean * 1e3);
        assert!(mean <= 0.005, "mean camera-centre error {:.1} mm", mean * 1e3);
    }

    #[test]
    fn covariance_matches_the_spread_of_the_estimates() {
        let cam = camera(Distortion::none());
        let truth = landmarks(&cam, 10, 0.0, 9);
        let (mut centres, mut predicted) = (Vec::new(), 0.0);
        for seed in 0..200u64 {
            let noisy: Vec<Landmark> = landmarks(&cam, 10, 0.5, 1000 + seed)
                .iter()
                .zip(&truth)
                .map(|(n, t)| Landmark { world: t.world, pixel: t.pixel + (n.pixel - cam.project(&n.world).unwrap()) })
                .collect();
            let e = estimate_pose(&cam, &noisy).unwrap();
            centres.push(e.world_from_camera.translation.vector.x);
            predicted += e.covariance[(3, 3)].sqrt() / 200.0;
        }
        let mean = centres.iter().sum::<f64>() / 200.0;
        let spread = (centres.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / 199.0).sqrt();
        assert!((predicted / spread - 1.0).abs() < 0.3, "predicted sigma {predicted}, observed {spread}");
    }

    #[test]
    fn the_reprojection_jacobian_matches_central_differences() {
        let cam = camera(Distortion { k1: -0.2, k2: 0.05, p1: 1e-4, p2: -2e-4, k3: 0.0, ..Distortion::none() });
        let points = landmarks(&cam, 6, 0.3, 5);
        let cameras = [RigCamera { camera: &cam, camera_from_rig: IsometryMatrix3::identity() }];
        let observations: Vec<RigObservation> =
            points.iter().map(|&landmark| RigObservation { camera: 0, landmark }).collect();
        let problem = Reprojection { cameras: &cameras, observations: &observations };
        let state = (
            cam.camera_from_world().rotation * Rotation3::new(Vector3::new(0.01, -0.02, 0.015)),
            cam.centre_in_world() + Vector3::new(0.03, -0.02, 0.01),
        );
        let (_, analytic) = problem.evaluate(&state);
        let numeric = numeric_jacobian(|d| problem.evaluate(&problem.step(&state, d)).0, &DVector::zeros(6), 1e-7);
        assert!((analytic - numeric).abs().max() < 1e-3, "max difference in px per unit");
    }

    /// Three cameras on a rig looking at one volume from different sides; the rig's origin
    /// is not at any camera.
    fn rig() -> (IsometryMatrix3<f64>, Vec<Camera>) {
        let world_from_rig = IsometryMatrix3::from_parts(
            Translation3::new(0.3, -0.2, 2.5),
            Rotation3::from_euler_angles(0.1, -0.2, 0.7),
        );
        let target = Point3::new(0.0, 0.0, 0.8);
        let cameras = [Point3::new(2.2, -1.9, 1.6), Point3::new(-2.4, -1.5, 2.0), Point3::new(0.3, 2.6, 2.2)]
            .iter()
            .enumerate()
            .map(|(i, eye)| {
                let pose = look_at(eye, &target, &nalgebra::Vector3::z()).unwrap();
                let distortion =
                    Distortion { k1: -0.1 * i as f64, k2: 0.01, p1: 1e-4, p2: 0.0, k3: 0.0, ..Distortion::none() };
                Camera::new(
                    Intrinsics { fu: 1000.0, fv: 990.0, cu: 600.0, cv: 610.0 },
                    distortion,
                    Resolution { width: 1200, height: 1200 },
                    pose,
                )
                .unwrap()
            })
            .collect();
        (world_from_rig, cameras)
    }

    fn rig_observations(cameras: &[Camera], counts: &[usize], noise_px: f64, seed: u64) -> Vec<RigObservation> {
        cameras
            .iter()
            .zip(counts)
            .enumerate()
            .flat_map(|(c, (cam, &n))| {
                landmarks(cam, n, noise_px, seed + c as u64)
                    .into_iter()
                    .map(move |landmark| RigObservation { camera: c, landmark })
            })
            .collect()
    }

    /// A rig's pose is recovered exactly from noiseless landmarks, also when only one of its
    /// cameras sees enough of them for a linear solution, and the joint Jacobian matches
    /// central differences with cameras off the rig origin.
    #[test]
    fn a_rig_pose_from_landmarks_of_several_cameras() {
        let (world_from_rig, cameras) = rig();
        let rig_cameras: Vec<RigCamera> = cameras
            .iter()
            .map(|c| RigCamera { camera: c, camera_from_rig: c.camera_from_world() * world_from_rig })
            .collect();
        let observations = rig_observations(&cameras, &[3, 8, 2], 0.0, 11);
        let estimate = estimate_rig_pose(&rig_cameras, &observations).unwrap();
        assert_eq!(estimate.start_camera, 1);
        let (dc, dr) = pose_error(&estimate.world_from_rig, &world_from_rig);
        assert!(dc < 1e-9 && dr < 1e-9, "origin {dc} m, rotation {dr} rad");
        assert!(estimate.rms_px < 1e-9);

        let problem = Reprojection { cameras: &rig_cameras, observations: &observations };
        let state = (
            world_from_rig.rotation.inverse() * Rotation3::new(Vector3::new(0.01, -0.02, 0.015)),
            Point3::from(world_from_rig.translation.vector + Vector3::new(0.03, -0.02, 0.01)),
        );
        let (_, analytic) = problem.evaluate(&state);
        let numeric = numeric_jacobian(|d| problem.evaluate(&problem.step(&state, d)).0, &DVector::zeros(6), 1e-7);
        assert!((analytic - numeric).abs().max() < 1e-3, "max difference in px per unit");

        // With noise, all cameras together beat the best one alone.
        let (mut joint, mut single) = (0.0, 0.0);
        for seed in 0..20 {
            let noisy = rig_observations(&cameras, &[8, 8, 8], 0.5, 100 + 3 * seed);
            let all = estimate_rig_pose(&rig_cameras, &noisy).unwrap();
            let one: Vec<RigObservation> = noisy.iter().filter(|o| o.camera == 0).copied().collect();
            let alone = estimate_rig_pose(&rig_cameras, &one).unwrap();
            joint += pose_error(&all.world_from_rig, &world_from_rig).0 / 20.0;
            single += pose_error(&alone.world_from_rig, &world_from_rig).0 / 20.0;
        }
        assert!(joint < 0.7 * single, "mean origin error: joint {joint} m, camera 0 alone {single} m");

        let bad = [RigObservation { camera: 3, ..observations[0] }];
        assert_eq!(
            estimate_rig_pose(&rig_cameras, &bad).unwrap_err(),
            CalibrationError::NoSuchCamera { index: 0, camera: 3 }
        );
        let mut nan = observations.clone();
        nan[5].landmark.pixel.y = f64::NAN;
        assert_eq!(estimate_rig_pose(&rig_cameras, &nan).unwrap_err(), CalibrationError::NonFinite { index: 5 });
    }

    #[test]
    fn degenerate_inputs_say_what_is_wrong() {
        let cam = camera(Distortion::none());
        let good = landmarks(&cam, 8, 0.0, 4);
        assert_eq!(linear_pose(&cam, &good[..5]).unwrap_err(), CalibrationError::TooFewLandmarks { found: 5 });
        let mut duplicate = good.clone();
        duplicate[6] = duplicate[2];
        assert_eq!(linear_pose(&cam, &duplicate).unwrap_err(), CalibrationError::Duplicate { first: 2, second: 6 });
        let coplanar: Vec<Landmark> = good
            .iter()
            .map(|l| {
                let world = Point3::new(l.world.x, l.world.y, 0.5);
                Landmark { world, pixel: cam.project(&world).unwrap() }
            })
            .collect();
        assert!(matches!(linear_pose(&cam, &coplanar).unwrap_err(), CalibrationError::Coplanar { .. }));
        let mut nan = good.clone();
        nan[3].pixel.x = f64::NAN;
        assert_eq!(linear_pose(&cam, &nan).unwrap_err(), CalibrationError::NonFinite { index: 3 });
        // Two landmarks whose correspondences put them behind the camera.
        let mut behind = good.clone();
        for l in behind.iter_mut().take(2) {
            l.world = cam.centre_in_world() + (cam.centre_in_world() - l.world);
        }
        assert!(matches!(
            linear_pose(&cam, &behind),
            Err(CalibrationError::BehindCamera { .. }) | Err(CalibrationError::Singular)
        ));
    }
}

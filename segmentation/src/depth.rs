//! Step 2 of the greedy minimisation: a region's depth map in one camera (seed 001).
//!
//! With the curves and the motion fixed the energy in the depths of region k in camera i is
//! `sum psi(Z)^2 + mu sum |grad Z|^2` (the paper's `g(a) = a^2`). The seed's descent
//! `dZ/dtau = (2/Z^2)(s . v_c) psi + mu Laplacian(Z)` is the gradient of that energy with
//! `psi` linearised at small motion. Here `psi` is the *warped* residual of
//! [`crate::motion`] and its derivative `psi_Z` is taken exactly (chain rule through the
//! motion and the distorted projection, evaluated at the warped pixel), which reduces to the
//! seed's `-(1/Z^2) s . v_c` for small motions. The quadratic in Z with `psi` linearised is
//! then minimised by Gauss-Seidel sweeps (exact coordinate descent: each pixel moves to the
//! minimum of the energy along its own depth) instead of fixed-step gradient descent, which
//! needs no step size and cannot diverge.
//!
//! Depth is observable only where `psi_Z != 0` (motion with a component along the image
//! gradient); elsewhere the smoothness term carries it from observable neighbours. Two
//! physical bounds hold it: a pixel cannot be nearer than the visual hull's first voxel
//! (the hull contains the robot), and one descent step moves it at most `max_step_m`.

use crate::constraint::RigidMotion;
use crate::motion::{CameraFrames, PixelBox};
use ispace_core::DepthMap;
use nalgebra::{Point2, Point3, Vector2};

/// Settings of the depth step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthParams {
    /// Gauss-Seidel sweeps per step.
    pub sweeps: usize,
    /// Expected depth difference between neighbouring pixels (m): sets the smoothness
    /// weight `mu = 1 / step^2` (the data term is in units of the residual noise).
    pub step_sigma_m: f64,
    /// Expected error of the hull's depth (m): the weight of the pull towards it.
    pub hull_sigma_m: f64,
    /// Largest change of one pixel's depth in one step (m).
    pub max_step_m: f64,
    /// How far in front of the hull's first voxel centre the surface may be (m): half a
    /// voxel diagonal.
    pub hull_slack_m: f64,
}

impl Default for DepthParams {
    fn default() -> Self {
        Self { sweeps: 6, step_sigma_m: 0.005, hull_sigma_m: 0.03, max_step_m: 0.02, hull_slack_m: 0.02 }
    }
}

/// What a depth step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DepthReport {
    /// Pixels of the region.
    pub pixels: usize,
    /// Pixels where the data weigh more than the pull to the hull.
    pub observable: usize,
    /// Mean absolute change (m).
    pub mean_change_m: f64,
}

/// One depth step for region `label` of one camera (its pixels lie in `crop`). `depth` is updated in place inside the
/// region; `lower` is the hull's depth (0 where none).
#[allow(clippy::too_many_arguments)]
pub fn refine_depth(
    frames: &CameraFrames<'_>,
    labels: &image::GrayImage,
    crop: PixelBox,
    depth: &mut DepthMap,
    lower: &DepthMap,
    label: u8,
    motion: &RigidMotion,
    params: &DepthParams,
) -> DepthReport {
    if crop.is_empty() {
        return DepthReport::default();
    }
    let geometry = frames.geometry;
    let (Some(rays), Some(first), Some(second)) =
        (geometry.levels.first(), frames.first.level(0), frames.second.level(0))
    else {
        return DepthReport::default();
    };
    let (cw, ch) = ((crop.x1 - crop.x0) as usize, (crop.y1 - crop.y0) as usize);
    let w0 = labels.width() as usize;
    let labels = labels.as_raw();
    let gain = f64::from(frames.gain);
    // Crop-local linearisation: z0, psi, psi_Z (NaN outside the region).
    let mut z0 = vec![f64::NAN; cw * ch];
    let mut psi = vec![0.0; cw * ch];
    let mut psi_z = vec![0.0; cw * ch];
    let rotation = *motion.rotation.matrix();
    for y in 0..ch {
        for x in 0..cw {
            let gi = (y + crop.y0 as usize) * w0 + x + crop.x0 as usize;
            if labels[gi] != label {
                continue;
            }
            let z = f64::from(depth.as_raw()[gi]);
            let ray = rays.rays[gi];
            if !(z > 0.0 && z.is_finite() && ray[0].is_finite()) {
                continue;
            }
            let p_w = geometry.to_world(ray, z);
            let moved = geometry.to_camera(&motion.apply(&p_w));
            let Some((pixel, jacobian)) = rays.camera.project_from_camera_with_jacobian(&Point3::from(moved)) else {
                continue;
            };
            let Some(sample) = second.sample(pixel.x as f32, pixel.y as f32) else { continue };
            let li = y * cw + x;
            z0[li] = z;
            psi[li] = gain * f64::from(sample.value) - f64::from(first.image[gi]);
            // d P'_c / dZ = R_cam R_m R_cam^T p, p = (x_n, y_n, 1).
            let p = nalgebra::Vector3::new(f64::from(ray[0]), f64::from(ray[1]), 1.0);
            let d_moved = geometry.rotation * (rotation * geometry.rotation.tr_mul(&p));
            let d_pixel = jacobian * d_moved;
            psi_z[li] = gain * Vector2::new(f64::from(sample.gx), f64::from(sample.gy)).dot(&d_pixel);
        }
    }
    let pixels = z0.iter().filter(|z| z.is_finite()).count();
    if pixels == 0 {
        return DepthReport::default();
    }
    // Weights as inverse variances: the data by the region's robust residual scale, the
    // pull to the hull by the hull's depth error, the smoothness by the expected depth step
    // between neighbours.
    let mut magnitudes: Vec<f64> = z0.iter().zip(&psi).filter(|(z, _)| z.is_finite()).map(|(_, p)| p.abs()).collect();
    let mid = magnitudes.len() / 2;
    let scale = (1.4826 * *magnitudes.select_nth_unstable_by(mid, f64::total_cmp).1)
        .max(f64::from(frames.noise_sigma) * 0.3)
        .max(1e-6);
    let w_data = 1.0 / (scale * scale);
    let prior = 1.0 / (params.hull_sigma_m * params.hull_sigma_m);
    let mu = 1.0 / (params.step_sigma_m * params.step_sigma_m);
    let observable = psi_z.iter().zip(&z0).filter(|(d, z)| z.is_finite() && **d * **d * w_data > prior).count();
    let lower_raw = lower.as_raw();
    let bounds: Vec<(f64, f64)> = (0..cw * ch)
        .map(|li| {
            let gi = (li / cw + crop.y0 as usize) * w0 + li % cw + crop.x0 as usize;
            let hull = f64::from(lower_raw[gi]);
            let lo = if hull > 0.0 { hull - params.hull_slack_m } else { 0.0 };
            ((z0[li] - params.max_step_m).max(lo), z0[li] + params.max_step_m)
        })
        .collect();
    // A pull to the hull's depth anchors the pixels the data cannot see (the smoothness term
    // fixes only differences); Levenberg damping keeps one linearised step local.
    let damping = prior;
    let hull_at: Vec<f64> = (0..cw * ch)
        .map(|li| f64::from(lower_raw[(li / cw + crop.y0 as usize) * w0 + li % cw + crop.x0 as usize]))
        .collect();
    let mut z = z0.clone();
    for _ in 0..params.sweeps {
        for y in 0..ch {
            for x in 0..cw {
                let li = y * cw + x;
                if !z0[li].is_finite() {
                    continue;
                }
                let (mut sum, mut n) = (0.0, 0.0);
                for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= cw as i64 || ny >= ch as i64 {
                        continue;
                    }
                    let zn = z[ny as usize * cw + nx as usize];
                    if zn.is_finite() {
                        sum += zn;
                        n += 1.0;
                    }
                }
                // argmin_Z w (psi + psi_Z (Z - z0))^2 + mu sum_j (Z - Z_j)^2
                //          + damping (Z - z0)^2 + prior (Z - Z_hull)^2
                let d2 = w_data * psi_z[li] * psi_z[li];
                let anchor = if hull_at[li] > 0.0 { hull_at[li] } else { z0[li] };
                let value = (d2 * z0[li] - w_data * psi_z[li] * psi[li] + mu * sum + damping * z0[li] + prior * anchor)
                    / (d2 + mu * n + damping + prior);
                let (lo, hi) = bounds[li];
                if value.is_finite() {
                    z[li] = value.clamp(lo, hi.max(lo));
                }
            }
        }
    }
    let mut change = 0.0;
    let raw = depth.as_mut();
    for li in 0..cw * ch {
        if z0[li].is_finite() {
            let gi = (li / cw + crop.y0 as usize) * w0 + li % cw + crop.x0 as usize;
            change += (z[li] - z0[li]).abs();
            raw[gi] = z[li] as f32;
        }
    }
    DepthReport { pixels, observable, mean_change_m: change / pixels as f64 }
}

/// The least-squares plane `Z = a + b u + c v` through a region's depths in `crop`, used to
/// give pixels the region may grow into a depth. `None` for fewer than 3 pixels.
pub fn depth_plane(labels: &image::GrayImage, depth: &DepthMap, label: u8, crop: PixelBox) -> Option<[f64; 3]> {
    let w = labels.width() as usize;
    let (mut ata, mut atb) = (nalgebra::Matrix3::<f64>::zeros(), nalgebra::Vector3::<f64>::zeros());
    let mut n = 0usize;
    let (cx, cy) = (f64::from(crop.x0 + crop.x1) * 0.5, f64::from(crop.y0 + crop.y1) * 0.5);
    for y in crop.y0..crop.y1 {
        for x in crop.x0..crop.x1 {
            let i = y as usize * w + x as usize;
            let z = f64::from(depth.as_raw()[i]);
            if labels.as_raw()[i] != label || z.is_nan() || z <= 0.0 {
                continue;
            }
            let row = nalgebra::Vector3::new(1.0, f64::from(x) - cx, f64::from(y) - cy);
            ata += row * row.transpose();
            atb += row * z;
            n += 1;
        }
    }
    if n < 3 {
        return None;
    }
    // A tiny ridge keeps a one-row region solvable (flat along the missing direction).
    ata += nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(0.0, 1e-6, 1e-6)) * n as f64;
    let x = ata.cholesky()?.solve(&atb);
    Some([x[0] - x[1] * cx - x[2] * cy, x[1], x[2]])
}

/// Evaluates a [`depth_plane`] at a pixel.
#[inline]
pub fn plane_depth(plane: &[f64; 3], pixel: Point2<f64>) -> f64 {
    plane[0] + plane[1] * pixel.x + plane[2] * pixel.y
}

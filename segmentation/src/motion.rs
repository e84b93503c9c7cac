//! Step 1 of the greedy minimisation: a region's rigid motion by least squares over the pixels
//! of every camera (seed 001, equation (1) stacked over cameras, `A rho = b`).
//!
//! Beyond the paper's single linearisation, the solve is *direct image alignment*:
//! coarse-to-fine over the pyramid, and at each level Gauss-Newton in the
//! inverse-compositional form. The rows `a(x)` of equation (1) are taken on frame t (the
//! template) once per level; each iteration warps frame t+1 with the current motion and depth
//! (`x' = pi(M(P(x)))`), solves `A delta = I_{t+1}(x') - I_t(x)` and updates
//! `M <- M o M_delta^-1`. This keeps the constraint exact for image motions of many pixels per
//! frame. Residuals are weighted by Huber's function (IRLS) at a scale re-estimated every
//! iteration from the residuals' median absolute deviation, never below the noise level the
//! background model measured: occlusion edges and specular pixels lose their pull.
//!
//! A region whose pixels do not constrain the motion (too few textured pixels, or an
//! ill-conditioned normal matrix) is refused with a typed error, not guessed.

use crate::constraint::{CameraGeometry, MotionModel, RigidMotion, constraint_row, gradient_to_s};
pub use crate::pyramid::PixelBox;
use crate::pyramid::Pyramid;
use image::GrayImage;
use ispace_core::DepthMap;
use nalgebra::{DMatrix, DVector, Matrix6, Point3, SymmetricEigen, Vector3, Vector6};
use rayon::prelude::*;
use thiserror::Error;

/// One camera's pair of frames and what it knows of them.
#[derive(Debug, Clone, Copy)]
pub struct CameraFrames<'a> {
    /// The camera's fixed geometry.
    pub geometry: &'a CameraGeometry,
    /// Frame t.
    pub first: &'a Pyramid,
    /// Frame t+1.
    pub second: &'a Pyramid,
    /// Factor bringing frame t+1's light level to frame t's (global gain change).
    pub gain: f32,
    /// Sensor noise of one frame (intensity units), as the background model measured it.
    pub noise_sigma: f32,
}

/// One camera's current segmentation: which region owns each pixel, and its depth.
#[derive(Debug, Clone, Copy)]
pub struct RegionView<'a> {
    /// The frames.
    pub frames: CameraFrames<'a>,
    /// Per pixel, the region label (0 = background).
    pub labels: &'a GrayImage,
    /// Per pixel, camera-frame depth (m) where a region is.
    pub depth: &'a DepthMap,
    /// Every labelled pixel lies in this box.
    pub crop: PixelBox,
}

/// Settings of the motion solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionParams {
    /// Unknowns.
    pub model: MotionModel,
    /// Gauss-Newton iterations per pyramid level at most.
    pub iterations_per_level: usize,
    /// Stop a level when the increment moves the region's points less than this (m).
    pub tolerance_m: f64,
    /// Samples per camera and level at most (the best-textured are kept).
    pub max_samples_per_camera: usize,
    /// Huber's constant in units of the residual scale.
    pub huber_k: f64,
    /// Fewest textured samples per unknown at level 0.
    pub min_samples_per_dof: usize,
    /// Largest accepted condition number of the scaled normal matrix.
    pub max_condition: f64,
    /// The coarsest pyramid level used: all of them from an uncertain start; a refinement
    /// from a solution good to a fraction of a pixel needs the finest only.
    pub coarsest_level: usize,
}

impl Default for MotionParams {
    fn default() -> Self {
        Self {
            model: MotionModel::Planar,
            iterations_per_level: 8,
            tolerance_m: 2e-5,
            max_samples_per_camera: 2500,
            huber_k: 1.345,
            min_samples_per_dof: 20,
            max_condition: 1e7,
            coarsest_level: usize::MAX,
        }
    }
}

/// Why a region's motion is not estimated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MotionError {
    /// Too few pixels with enough gradient.
    #[error("region {label}: {textured} textured pixels, {needed} needed to determine its motion")]
    Untextured {
        /// The region.
        label: u8,
        /// Textured pixels found.
        textured: usize,
        /// Needed.
        needed: usize,
    },
    /// The pixels do not determine every unknown.
    #[error("region {label}: the motion is ill-conditioned (condition number {condition:.3e})")]
    IllConditioned {
        /// The region.
        label: u8,
        /// Condition number of the scaled normal matrix.
        condition: f64,
    },
}

/// A region's estimated motion over one frame interval.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionEstimate {
    /// The motion (about the region's centre).
    pub motion: RigidMotion,
    /// Covariance of the increment `(v, w)` at the solution (per frame units; zero rows and
    /// columns for the unknowns the model fixes).
    pub covariance: Matrix6<f64>,
    /// Samples used at level 0, all cameras.
    pub samples: usize,
    /// Robust residual scale at level 0 (intensity).
    pub residual_scale: f64,
    /// Condition number of the scaled normal matrix at level 0.
    pub condition: f64,
    /// Gauss-Newton iterations, all levels.
    pub iterations: usize,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    p_w: Point3<f64>,
    a: [f64; 6],
    i0: f32,
    view: u16,
}

/// A typical radius of a robot (m), used only to scale the rotation columns before the
/// condition number is taken, so that it compares metres with radians fairly.
const ROTATION_SCALE_M: f64 = 0.2;

/// Estimates the motion of region `label` from frame t to t+1 over all views, starting from
/// `initial` (for instance the tracker's prediction).
pub fn estimate_motion(
    views: &[RegionView<'_>],
    label: u8,
    initial: RigidMotion,
    params: &MotionParams,
) -> Result<MotionEstimate, MotionError> {
    let levels =
        views.iter().map(|v| v.frames.first.levels().len().min(v.frames.second.levels().len())).min().unwrap_or(0);
    let columns = params.model.columns();
    let mut motion = initial;
    let mut iterations = 0;
    let mut last = None;
    let mut residuals = Vec::new();
    for level in (0..levels.min(params.coarsest_level.saturating_add(1))).rev() {
        let samples = collect_samples(views, label, &motion.centre, level, params.max_samples_per_camera);
        let textured = samples.len();
        let needed = params.min_samples_per_dof * columns.len();
        if textured < needed {
            if level == 0 {
                return Err(MotionError::Untextured { label, textured, needed });
            }
            continue;
        }
        let noise_floor = views.iter().map(|v| f64::from(v.frames.noise_sigma)).fold(f64::INFINITY, f64::min).max(1e-4)
            * 0.3
            / f64::from(1u32 << level);
        for _ in 0..params.iterations_per_level {
            iterations += 1;
            let (h, b, scale) = normal_equations(views, &samples, &motion, level, params, noise_floor, &mut residuals);
            let Some(delta) = solve(&h, &b, columns) else { break };
            motion = motion.compose_inverse(&delta);
            last = Some((h, scale, samples.len()));
            // Largest displacement the increment causes on a point one robot radius away.
            let step = Vector3::new(delta[0], delta[1], delta[2]).norm()
                + Vector3::new(delta[3], delta[4], delta[5]).norm() * ROTATION_SCALE_M;
            if step < params.tolerance_m * f64::from(1u32 << level) {
                break;
            }
        }
    }
    let Some((h, scale, samples)) = last else {
        return Err(MotionError::Untextured { label, textured: 0, needed: params.min_samples_per_dof * columns.len() });
    };
    let condition = condition_number(&h, columns);
    if condition.is_nan() || condition > params.max_condition {
        return Err(MotionError::IllConditioned { label, condition });
    }
    let mut covariance = Matrix6::zeros();
    let reduced = DMatrix::from_fn(columns.len(), columns.len(), |r, c| h[(columns[r], columns[c])]);
    if let Some(inverse) = reduced.try_inverse() {
        for (r, &i) in columns.iter().enumerate() {
            for (c, &j) in columns.iter().enumerate() {
                covariance[(i, j)] = inverse[(r, c)] * scale * scale;
            }
        }
    }
    Ok(MotionEstimate { motion, covariance, samples, residual_scale: scale, condition, iterations })
}

/// The pixels of `label` at `level` in every view: template value, world point and row of
/// equation (1) (about `centre`). Pixels near the region's border at this level are left
/// out (their smoothed value mixes in the neighbour), and so are flat ones.
fn collect_samples(
    views: &[RegionView<'_>],
    label: u8,
    centre: &Point3<f64>,
    level: usize,
    max_per_camera: usize,
) -> Vec<Sample> {
    let per_view: Vec<Vec<Sample>> = views
        .par_iter()
        .enumerate()
        .map(|(vi, view)| {
            let geometry = view.frames.geometry;
            let (Some(rays), Some(image)) = (geometry.levels.get(level), view.frames.first.level(level)) else {
                return Vec::new();
            };
            let scale = 1u32 << level;
            let (w0, h0) = view.labels.dimensions();
            let labels = view.labels.as_raw();
            let depth = view.depth.as_raw();
            let at = |x: i64, y: i64| -> bool {
                x >= 0
                    && y >= 0
                    && (x as u32) < w0
                    && (y as u32) < h0
                    && labels[y as usize * w0 as usize + x as usize] == label
            };
            let centre_cam = geometry.to_camera(centre);
            // Flat pixels carry no information: a gradient under the smoothed noise level.
            let min_gradient = 0.5 * view.frames.noise_sigma / scale as f32;
            let mut out = Vec::new();
            let crop = view.crop;
            let (lx0, ly0) = (crop.x0 / scale, crop.y0 / scale);
            let (lx1, ly1) =
                (crop.x1.div_ceil(scale).min(image.width as u32), crop.y1.div_ceil(scale).min(image.height as u32));
            let reach = i64::from(scale);
            for ly in ly0..ly1 {
                for lx in lx0..lx1 {
                    // The level pixel's centre in level-0 pixels, and the border test a level
                    // pixel away on each side.
                    let (cx, cy) = (i64::from(lx * scale + scale / 2), i64::from(ly * scale + scale / 2));
                    if !(at(cx, cy)
                        && at(cx - reach, cy)
                        && at(cx + reach, cy)
                        && at(cx, cy - reach)
                        && at(cx, cy + reach))
                    {
                        continue;
                    }
                    // Only where the template's pyramid is exact.
                    if !image.exact.contains(lx, ly) {
                        continue;
                    }
                    let z = f64::from(depth[cy as usize * w0 as usize + cx as usize]);
                    if !(z > 0.0 && z.is_finite()) {
                        continue;
                    }
                    let i = ly as usize * image.width + lx as usize;
                    let (gx, gy) = image.gradient(i);
                    if gx.hypot(gy) < min_gradient {
                        continue;
                    }
                    let ray = rays.rays[i];
                    if !ray[0].is_finite() {
                        continue;
                    }
                    let s = gradient_to_s(&rays.jacobians[i], gx, gy);
                    let p = Vector3::new(f64::from(ray[0]), f64::from(ray[1]), 1.0);
                    let a = constraint_row(&s, &p, z, &geometry.rotation, &centre_cam);
                    out.push((
                        gx * gx + gy * gy,
                        Sample { p_w: geometry.to_world(ray, z), a, i0: image.image[i], view: vi as u16 },
                    ));
                }
            }
            if out.len() > max_per_camera {
                // Keep the best-textured pixels.
                out.select_nth_unstable_by(max_per_camera, |a, b| b.0.total_cmp(&a.0));
                out.truncate(max_per_camera);
            }
            out.into_iter().map(|(_, s)| s).collect()
        })
        .collect();
    per_view.into_iter().flatten().collect()
}

/// The residual of one sample under a motion: `gain I_{t+1}(pi(M P)) - I_t(x)`.
#[inline]
fn residual(view: &RegionView<'_>, sample: &Sample, motion: &RigidMotion, level: usize) -> Option<f64> {
    let geometry = view.frames.geometry;
    let rays = geometry.levels.get(level)?;
    let moved = geometry.to_camera(&motion.apply(&sample.p_w));
    let pixel = rays.camera.project_from_camera(&Point3::from(moved))?;
    let value = view.frames.second.level(level)?.value_at(pixel.x as f32, pixel.y as f32)?;
    Some(f64::from(value * view.frames.gain - sample.i0))
}

/// `H = sum w a a^T`, `b = sum w a e` with Huber weights, and the robust residual scale.
fn normal_equations(
    views: &[RegionView<'_>],
    samples: &[Sample],
    motion: &RigidMotion,
    level: usize,
    params: &MotionParams,
    noise_floor: f64,
    residuals: &mut Vec<f64>,
) -> (Matrix6<f64>, Vector6<f64>, f64) {
    residuals.clear();
    residuals.par_extend(
        samples.par_iter().map(|s| residual(&views[usize::from(s.view)], s, motion, level).unwrap_or(f64::NAN)),
    );
    let mut magnitudes: Vec<f64> = residuals.iter().filter(|e| e.is_finite()).map(|e| e.abs()).collect();
    let scale = if magnitudes.is_empty() {
        noise_floor
    } else {
        let mid = magnitudes.len() / 2;
        let (_, median, _) = magnitudes.select_nth_unstable_by(mid, f64::total_cmp);
        (1.4826 * *median).max(noise_floor)
    };
    let k = params.huber_k * scale;
    let (h, b) = samples
        .par_iter()
        .zip(residuals.par_iter())
        .fold(
            || (Matrix6::zeros(), Vector6::zeros()),
            |(mut h, mut b): (Matrix6<f64>, Vector6<f64>), (s, &e)| {
                if e.is_finite() {
                    let w = if e.abs() <= k { 1.0 } else { k / e.abs() };
                    let a = Vector6::from_column_slice(&s.a);
                    h += a * a.transpose() * w;
                    b += a * (w * e);
                }
                (h, b)
            },
        )
        .reduce(|| (Matrix6::zeros(), Vector6::zeros()), |(h1, b1), (h2, b2)| (h1 + h2, b1 + b2));
    (h, b, scale)
}

/// Solves the normal equations restricted to `columns`; the other unknowns stay 0.
fn solve(h: &Matrix6<f64>, b: &Vector6<f64>, columns: &[usize]) -> Option<[f64; 6]> {
    let n = columns.len();
    let reduced = DMatrix::from_fn(n, n, |r, c| h[(columns[r], columns[c])]);
    let rhs = DVector::from_fn(n, |r, _| b[columns[r]]);
    let x = reduced.cholesky()?.solve(&rhs);
    let mut delta = [0.0; 6];
    for (r, &c) in columns.iter().enumerate() {
        delta[c] = x[r];
    }
    delta.iter().all(|v| v.is_finite()).then_some(delta)
}

/// Condition number of the normal matrix with rotations scaled to metres and every column
/// normalised: 1 for perfectly separable unknowns.
fn condition_number(h: &Matrix6<f64>, columns: &[usize]) -> f64 {
    let n = columns.len();
    let unit = |c: usize| if c >= 3 { 1.0 / ROTATION_SCALE_M } else { 1.0 };
    let raw = DMatrix::from_fn(n, n, |r, c| h[(columns[r], columns[c])] * unit(columns[r]) * unit(columns[c]));
    let d: Vec<f64> = (0..n).map(|i| raw[(i, i)].max(f64::MIN_POSITIVE).sqrt()).collect();
    let scaled = DMatrix::from_fn(n, n, |r, c| raw[(r, c)] / (d[r] * d[c]));
    let eigen = SymmetricEigen::new(scaled).eigenvalues;
    let (lo, hi) = eigen.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| (lo.min(e), hi.max(e)));
    if lo <= 0.0 { f64::INFINITY } else { hi / lo }
}

/// The box holding every pixel of labels `1..=count` inside `crop` (empty when there is none).
pub fn labelled_box(labels: &GrayImage, crop: PixelBox, count: usize) -> PixelBox {
    label_boxes(labels, crop, count).iter().fold(PixelBox::default(), |a, b| a.union(b))
}

/// The bounding box of every non-zero label inside `crop`, per label (index = label).
pub fn label_boxes(labels: &GrayImage, crop: PixelBox, count: usize) -> Vec<PixelBox> {
    let mut boxes = vec![PixelBox::default(); count + 1];
    let w = labels.width() as usize;
    let raw = labels.as_raw();
    let x1 = crop.x1.min(labels.width()) as usize;
    let x0 = (crop.x0 as usize).min(x1);
    for y in crop.y0..crop.y1.min(labels.height()) {
        let row = &raw[y as usize * w + x0..y as usize * w + x1];
        // Most rows and stretches hold no region: 32 labels at a time, an OR over a vector.
        for (chunk_index, chunk) in row.chunks(32).enumerate() {
            if chunk.iter().fold(0u8, |any, &l| any | l) == 0 {
                continue;
            }
            for (offset, &l) in chunk.iter().enumerate() {
                let l = usize::from(l);
                if l == 0 || l > count {
                    continue;
                }
                let x = (x0 + chunk_index * 32 + offset) as u32;
                let b = &mut boxes[l];
                if b.is_empty() {
                    *b = PixelBox { x0: x, y0: y, x1: x + 1, y1: y + 1 };
                } else {
                    b.x0 = b.x0.min(x);
                    b.y0 = b.y0.min(y);
                    b.x1 = b.x1.max(x + 1);
                    b.y1 = b.y1.max(y + 1);
                }
            }
        }
    }
    boxes
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn label_boxes_match_a_plain_scan(
            width in 1u32..90,
            height in 1u32..12,
            seed in 0u64..1000,
            crop in (0u32..100, 0u32..14, 0u32..100, 0u32..14),
        ) {
            // Sparse labels 0..=4 (count 3: label 4 is beyond it and ignored).
            let labels = GrayImage::from_fn(width, height, |x, y| {
                let h = (u64::from(x) * 7919 + u64::from(y) * 104_729 + seed * 1_299_709) % 97;
                image::Luma([if h < 5 { (h % 5) as u8 } else { 0 }])
            });
            let crop = PixelBox { x0: crop.0, y0: crop.1, x1: crop.2, y1: crop.3 };
            let mut expected = vec![PixelBox::default(); 4];
            for y in crop.y0..crop.y1.min(height) {
                for x in crop.x0..crop.x1.min(width) {
                    let l = usize::from(labels.get_pixel(x, y).0[0]);
                    if l == 0 || l > 3 {
                        continue;
                    }
                    expected[l] = expected[l].union(&PixelBox { x0: x, y0: y, x1: x + 1, y1: y + 1 });
                }
            }
            prop_assert_eq!(label_boxes(&labels, crop, 3), expected);
        }
    }

    /// Motion recovery on synthetic rows with a known rho: exact without noise, for both
    /// models (the planar model on rows whose other unknowns are zero).
    #[test]
    fn the_least_squares_recovers_a_known_motion_exactly() {
        let rho = [0.012, -0.007, 0.003, 0.02, -0.01, 0.035];
        let (mut h, mut b) = (Matrix6::zeros(), Vector6::zeros());
        for k in 0..200 {
            let t = k as f64 * 0.37;
            let a = Vector6::new(
                t.sin(),
                (1.3 * t).cos(),
                (0.7 * t).sin() * 0.5,
                (2.1 * t).cos() * 0.3,
                (0.4 * t).sin(),
                (1.7 * t).sin(),
            );
            let e: f64 = a.iter().zip(&rho).map(|(a, r)| a * r).sum();
            h += a * a.transpose();
            b += a * e;
        }
        let full = solve(&h, &b, MotionModel::Full.columns()).unwrap();
        for (x, r) in full.iter().zip(&rho) {
            assert!((x - r).abs() < 1e-12, "{x} vs {r}");
        }
        assert!(condition_number(&h, MotionModel::Full.columns()).is_finite());
        // A rank-deficient system is refused, not solved.
        let mut flat = Matrix6::zeros();
        flat[(0, 0)] = 1.0;
        assert!(condition_number(&flat, MotionModel::Planar.columns()).is_infinite());
    }
}

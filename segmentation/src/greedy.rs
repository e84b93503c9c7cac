//! The greedy minimisation of seed 001's energy (eq. 18) for one frame pair: after the
//! initialisation (hull masks and depths), repeat
//!
//! 1. motion of every region by least squares over all cameras ([`crate::motion`]),
//! 2. depth of every region per camera ([`crate::depth`]),
//! 3. curves of every camera by multi-region level sets ([`crate::levelset`]),
//!
//! until the motions, the curves and the depths stop changing, or an iteration cap. Steps 2
//! and 3 are per camera and run in parallel (rayon); step 1 couples the cameras and is
//! parallel inside.
//!
//! The curve costs are the seed's `xi = psi^2` of each region's motion (in units of the
//! residual noise, truncated so that one occluded or specular pixel cannot dominate) plus,
//! beyond the paper, the background model's verdict: a pixel the silhouette calls background
//! costs a robot region `silhouette_weight`, and vice versa. Without it a flat robot face
//! (where `psi = 0` for every motion) could be claimed by the background at no cost.
//!
//! The curves of regions whose boxes (grown by `crop_margin_px`) do not meet evolve on crops
//! of their own, competing only with the background: robots apart in the image cannot
//! contest a pixel, and one crop spanning them all would cost the area between them.

use crate::constraint::RigidMotion;
use crate::depth::{DepthParams, DepthReport, depth_plane, plane_depth, refine_depth};
use crate::levelset::{CurveParams, LevelSet};
use crate::motion::{
    CameraFrames, MotionError, MotionEstimate, MotionParams, PixelBox, RegionView, estimate_motion, label_boxes,
    labelled_box,
};
use image::GrayImage;
use ispace_core::DepthMap;
use nalgebra::{Point2, Point3};
use rayon::prelude::*;

/// Settings of the greedy loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GreedyParams {
    /// Step 1.
    pub motion: MotionParams,
    /// Step 2.
    pub depth: DepthParams,
    /// Step 3.
    pub curves: CurveParams,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Converged when no region's motion changes a point one robot radius away by more
    /// than this (m per frame) ...
    pub motion_tolerance_m: f64,
    /// ... no more than this fraction of the robots' pixels changes region ...
    pub label_tolerance: f64,
    /// ... and the depths change by less than this on average (m). A motion or depth change
    /// that has stopped shrinking (by a fifth per iteration) counts as below its tolerance:
    /// it is the noise level of the data, which a fixed tolerance cannot know.
    pub depth_tolerance_m: f64,
    /// Cost of disagreeing with the background model's silhouette (noise-normalised units).
    pub silhouette_weight: f32,
    /// Truncation of the noise-normalised `psi^2`.
    pub cost_cap: f32,
    /// Pixels around the robots that the curves may claim.
    pub crop_margin_px: u32,
    /// The coarsest pyramid level of the motion's refinements after the first iteration.
    /// They start from the last solution, good to a fraction of a pixel, and the curves and
    /// depths change it by little more: the second level's reach (a few pixels) is ample,
    /// and the coarser levels cost 10-15 % of the loop for nothing.
    pub refine_coarsest_level: usize,
    /// Anytime: no iteration starts after this instant (the first always runs). Live, it is
    /// when the next frame-set is due; offline there is none and the tolerances decide.
    pub deadline: Option<std::time::Instant>,
}

impl Default for GreedyParams {
    fn default() -> Self {
        Self {
            motion: MotionParams::default(),
            depth: DepthParams::default(),
            curves: CurveParams::default(),
            max_iterations: 10,
            motion_tolerance_m: 2e-4,
            label_tolerance: 0.01,
            depth_tolerance_m: 2e-3,
            silhouette_weight: 2.0,
            cost_cap: 9.0,
            crop_margin_px: 8,
            refine_coarsest_level: 1,
            deadline: None,
        }
    }
}

/// Motion and depth changes that shrink by less than this factor from one iteration to the
/// next have settled (see [`settled`]).
const STALL_RATIO: f64 = 0.8;

/// Whether an iteration's `change` has settled: below its `tolerance`, or no longer shrinking
/// from the `previous` iteration's. The motions and the depth descent settle at the level
/// their data's noise allows, which no fixed tolerance knows. An infinite change (a motion
/// found or refused) has not settled.
fn settled(change: f64, previous: f64, tolerance: f64) -> bool {
    change <= tolerance || (change.is_finite() && change > STALL_RATIO * previous)
}

/// One camera's segmentation state through the loop.
#[derive(Debug, Clone)]
pub struct CameraState {
    /// Per pixel its region (0 = background, k = the k-th region).
    pub labels: GrayImage,
    /// Camera-frame depth (m) of the labelled pixels.
    pub depth: DepthMap,
    /// The hull's depth: a near bound of the surface.
    pub hull_depth: DepthMap,
    /// The background model's silhouette (non-zero = foreground).
    pub silhouette: GrayImage,
    /// Pixels (row-major indices) the background model explains as a shadow in either frame
    /// of the pair: their change between the frames is the shadow's, not a motion's.
    pub shadows: Vec<u32>,
    /// Pixels (row-major, ascending) of objects that are no robots (people): left out of the
    /// silhouette, but a region beside them may be cut by them.
    pub occluders: Vec<u32>,
    /// Every labelled pixel lies in this box.
    pub crop: PixelBox,
}

impl CameraState {
    /// Starts from the initialisation: labels and depths of the hull stage.
    pub fn new(labels: GrayImage, depth: DepthMap, silhouette: GrayImage) -> Self {
        let (w, h) = labels.dimensions();
        let everything = PixelBox { x0: 0, y0: 0, x1: w, y1: h };
        let crop = labelled_box(&labels, everything, 255);
        Self { hull_depth: depth.clone(), labels, depth, silhouette, shadows: Vec::new(), occluders: Vec::new(), crop }
    }

    /// With the pixels the background model explains as shadows in the pair's two frames.
    pub fn with_shadows(mut self, shadows: Vec<u32>) -> Self {
        self.shadows = shadows;
        self
    }

    /// With the pixels of other objects (ascending row-major indices).
    pub fn with_occluders(mut self, occluders: Vec<u32>) -> Self {
        self.occluders = occluders;
        self
    }

    /// Whether pixel `i` (row-major) is another object's.
    pub fn is_occluder(&self, i: u32) -> bool {
        self.occluders.binary_search(&i).is_ok()
    }
}

/// A region to follow: its label in the camera states, its centre and the motion expected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionInit {
    /// Label (1-based).
    pub label: u8,
    /// Motion to start from (its centre is the region's centroid).
    pub initial: RigidMotion,
}

/// The outcome of one region.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionOutcome {
    /// Label.
    pub label: u8,
    /// The motion, or why there is none.
    pub motion: Result<MotionEstimate, MotionError>,
}

/// The outcome of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct GreedyOutcome {
    /// Iterations run.
    pub iterations: usize,
    /// Whether the tolerances were met before the cap.
    pub converged: bool,
    /// Per region.
    pub regions: Vec<RegionOutcome>,
}

/// Runs the greedy loop. `frames[c]` and `states[c]` are camera c's frame pair and state
/// (`None`: the camera is left out of this frame pair).
pub fn minimise(
    frames: &[Option<CameraFrames<'_>>],
    states: &mut [Option<CameraState>],
    regions: &[RegionInit],
    params: &GreedyParams,
) -> GreedyOutcome {
    let count = regions.iter().map(|r| usize::from(r.label)).max().unwrap_or(0);
    let mut outcomes: Vec<RegionOutcome> = regions
        .iter()
        .map(|r| RegionOutcome {
            label: r.label,
            motion: Err(MotionError::Untextured { label: r.label, textured: 0, needed: 0 }),
        })
        .collect();
    let mut converged = false;
    let mut iterations = 0;
    let mut previous_change = (f64::INFINITY, f64::INFINITY);
    for iteration in 0..params.max_iterations {
        if iteration > 0 && params.deadline.is_some_and(|d| std::time::Instant::now() >= d) {
            break;
        }
        iterations = iteration + 1;
        // Step 1: motions (coarse-to-fine on the first pass, then refinement on the finest
        // levels from the previous solution).
        let mut motion_change = 0.0f64;
        for (region, outcome) in regions.iter().zip(outcomes.iter_mut()) {
            let views = region_views(frames, states, region.label);
            let start = outcome.motion.as_ref().map_or(region.initial, |m| m.motion);
            let mut motion_params = params.motion;
            if iteration > 0 {
                motion_params.iterations_per_level = motion_params.iterations_per_level.min(3);
                motion_params.coarsest_level = params.refine_coarsest_level;
            }
            let estimate = estimate_motion(&views, region.label, start, &motion_params);
            if let (Ok(new), Ok(old)) = (&estimate, &outcome.motion) {
                motion_change = motion_change.max(displacement(&new.motion, &old.motion));
            } else if estimate.is_ok() != outcome.motion.is_ok() {
                motion_change = f64::INFINITY;
            }
            outcome.motion = estimate;
        }
        let motions: Vec<Option<RigidMotion>> = (0..=count)
            .map(|label| {
                outcomes
                    .iter()
                    .find(|o| usize::from(o.label) == label)
                    .and_then(|o| o.motion.as_ref().ok())
                    .map(|m| m.motion)
            })
            .collect();

        // Steps 2 and 3, per camera in parallel.
        let reports: Vec<(DepthReport, usize, usize)> = states
            .par_iter_mut()
            .zip(frames.par_iter())
            .map(|(state, frames)| match (state, frames) {
                (Some(state), Some(frames)) => camera_steps(state, frames, &motions, params),
                _ => (DepthReport::default(), 0, 0),
            })
            .collect();
        let (depth_sum, depth_pixels, changed, pixels) =
            reports.iter().fold((0.0, 0usize, 0usize, 0usize), |acc, (d, c, p)| {
                (acc.0 + d.mean_change_m * d.pixels as f64, acc.1 + d.pixels, acc.2 + c, acc.3 + p)
            });
        let depth_change = if depth_pixels > 0 { depth_sum / depth_pixels as f64 } else { 0.0 };
        let label_change = if pixels > 0 { changed as f64 / pixels as f64 } else { 0.0 };
        let motion_settled = settled(motion_change, previous_change.0, params.motion_tolerance_m);
        let depth_settled = settled(depth_change, previous_change.1, params.depth_tolerance_m);
        previous_change = (motion_change, depth_change);
        if iteration > 0 && motion_settled && label_change <= params.label_tolerance && depth_settled {
            converged = true;
            break;
        }
    }
    GreedyOutcome { iterations, converged, regions: outcomes }
}

/// How far a point one robot radius from the centre ends up between two motions (m).
fn displacement(a: &RigidMotion, b: &RigidMotion) -> f64 {
    let b = b.about(a.centre);
    (a.translation - b.translation).norm() + ispace_core::rotation::angle(&(a.rotation.inverse() * b.rotation)) * 0.2
}

fn region_views<'a>(
    frames: &'a [Option<CameraFrames<'a>>],
    states: &'a [Option<CameraState>],
    label: u8,
) -> Vec<RegionView<'a>> {
    frames
        .iter()
        .zip(states)
        .filter_map(|(f, s)| {
            let (f, s) = (f.as_ref()?, s.as_ref()?);
            let boxes = label_boxes(&s.labels, s.crop, usize::from(label));
            let crop = boxes.get(usize::from(label)).copied().filter(|b| !b.is_empty())?;
            Some(RegionView { frames: *f, labels: &s.labels, depth: &s.depth, crop })
        })
        .collect()
}

/// Steps 2 and 3 in one camera. Returns the depth report and (changed, total) robot pixels.
fn camera_steps(
    state: &mut CameraState,
    frames: &CameraFrames<'_>,
    motions: &[Option<RigidMotion>],
    params: &GreedyParams,
) -> (DepthReport, usize, usize) {
    let (w, h) = state.labels.dimensions();
    let regions = motions.len().saturating_sub(1);
    if state.crop.is_empty() || regions == 0 {
        return (DepthReport::default(), 0, 0);
    }
    // Where both frames' pyramids hold exact values (all of the image unless they were
    // built around the robots only): the steps read level 0 directly.
    let known = match (frames.first.level(0), frames.second.level(0)) {
        (Some(a), Some(b)) => a.exact.intersection(&b.exact),
        _ => PixelBox::default(),
    };
    // Step 2: depth per region.
    let boxes = label_boxes(&state.labels, state.crop, regions);
    let mut report = DepthReport::default();
    for (label, motion) in motions.iter().enumerate().skip(1) {
        let (Some(motion), Some(&crop)) = (motion, boxes.get(label)) else { continue };
        let crop = crop.intersection(&known);
        if crop.is_empty() {
            continue;
        }
        let r = refine_depth(
            frames,
            &state.labels,
            crop,
            &mut state.depth,
            &state.hull_depth,
            label as u8,
            motion,
            &params.depth,
        );
        report.pixels += r.pixels;
        report.observable += r.observable;
        report.mean_change_m += r.mean_change_m * r.pixels as f64;
    }
    if report.pixels > 0 {
        report.mean_change_m /= report.pixels as f64;
    }

    // Step 3: curves, on a crop around each group of regions close enough to compete.
    let (Some(first), Some(second)) = (frames.first.level(0), frames.second.level(0)) else {
        return (report, 0, 0);
    };
    let groups: Vec<(PixelBox, Vec<usize>)> = curve_groups(&boxes, params.crop_margin_px, w, h)
        .into_iter()
        .map(|(crop, members)| (crop.intersection(&known), members))
        .filter(|(crop, _)| !crop.is_empty())
        .collect();
    let planes: Vec<Option<[f64; 3]>> = (0..=regions)
        .map(|l| {
            if l == 0 { None } else { boxes.get(l).and_then(|b| depth_plane(&state.labels, &state.depth, l as u8, *b)) }
        })
        .collect();
    // The background residual sets the noise scale of every cost in this camera.
    let background_residual = |gi: usize| f64::from(frames.gain * second.image[gi] - first.image[gi]);
    let mut magnitudes: Vec<f64> = groups
        .iter()
        .flat_map(|(crop, _)| {
            (crop.y0..crop.y1).flat_map(move |y| (crop.x0..crop.x1).map(move |x| (y * w + x) as usize))
        })
        .filter(|&gi| state.silhouette.as_raw()[gi] == 0)
        .map(|gi| background_residual(gi).abs())
        .collect();
    let floor = f64::from(frames.noise_sigma) * 0.3;
    let sigma = if magnitudes.is_empty() {
        floor
    } else {
        let mid = magnitudes.len() / 2;
        (1.4826 * *magnitudes.select_nth_unstable_by(mid, f64::total_cmp).1).max(floor)
    };
    let costs = CurveCosts { motions, planes: &planes, inv_var: 1.0 / (sigma * sigma) };
    let (mut changed, mut total, mut searched) = (0, 0, PixelBox::default());
    for (crop, members) in &groups {
        let (c, t) = evolve_group(state, frames, &costs, params, *crop, members);
        changed += c;
        total += t;
        searched = searched.union(crop);
    }
    state.crop = labelled_box(&state.labels, searched, regions);
    (report, changed, total)
}

/// The regions of one camera in groups whose crops (their boxes grown by `margin`) do not
/// meet: regions apart in the image cannot compete for a pixel, and evolving them on one crop
/// spanning both made every pass cost the area between them. Each group with its crop, the
/// union of its members' grown boxes; labels (1-based) with an empty box are left out.
fn curve_groups(boxes: &[PixelBox], margin: u32, width: u32, height: u32) -> Vec<(PixelBox, Vec<usize>)> {
    let mut groups: Vec<(PixelBox, Vec<usize>)> = boxes
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, b)| !b.is_empty())
        .map(|(label, b)| (b.grown(margin, width, height), vec![label]))
        .collect();
    // Merging two groups grows their crop, which may then meet a third: repeat until none meet.
    while let Some((i, j)) = (0..groups.len())
        .flat_map(|i| (i + 1..groups.len()).map(move |j| (i, j)))
        .find(|&(i, j)| groups[i].0.intersects(&groups[j].0))
    {
        let (crop, members) = groups.swap_remove(j);
        groups[i].0 = groups[i].0.union(&crop);
        groups[i].1.extend(members);
    }
    groups
}

/// What the curve costs of a camera are made of: the regions' motions and depth planes (by
/// label) and the inverse variance of the background residual.
struct CurveCosts<'a> {
    motions: &'a [Option<RigidMotion>],
    planes: &'a [Option<[f64; 3]>],
    inv_var: f64,
}

/// Step 3 on one group's crop: the level sets of `members` (labels) against the background,
/// written back into the state. Returns (changed, total) robot pixels of the crop.
fn evolve_group(
    state: &mut CameraState,
    frames: &CameraFrames<'_>,
    costs_of: &CurveCosts<'_>,
    params: &GreedyParams,
    crop: PixelBox,
    members: &[usize],
) -> (usize, usize) {
    let (w, _) = state.labels.dimensions();
    let (cw, ch) = ((crop.x1 - crop.x0) as usize, (crop.y1 - crop.y0) as usize);
    let (Some(first), Some(second), Some(rays)) =
        (frames.first.level(0), frames.second.level(0), frames.geometry.levels.first())
    else {
        return (0, 0);
    };
    let global = |x: usize, y: usize| (y + crop.y0 as usize) * w as usize + x + crop.x0 as usize;
    let background_residual = |gi: usize| f64::from(frames.gain * second.image[gi] - first.image[gi]);
    let (inv_var, cap, beta) = (costs_of.inv_var, f64::from(params.cost_cap), params.silhouette_weight);
    // Local labels: 0 background, k the k-th member (no other region reaches the crop).
    let local_of = |label: u8| members.iter().position(|&m| m == usize::from(label)).map_or(0, |k| k as u8 + 1);
    let labels_raw = state.labels.as_raw();
    let mut crop_labels: Vec<u8> = (0..cw * ch).map(|li| local_of(labels_raw[global(li % cw, li / cw)])).collect();
    let mut level_set = LevelSet::from_labels(&crop_labels, cw, ch, members.len());
    let reach = params.curves.band_px + 1.0;
    let in_band: Vec<bool> = (0..cw * ch)
        .map(|li| (1..=members.len()).any(|k| level_set.phi(k).is_some_and(|p| p[li].abs() < reach)))
        .collect();
    let mut shadow = vec![false; cw * ch];
    for &i in &state.shadows {
        let (x, y) = (i % w, i / w);
        if x >= crop.x0 && x < crop.x1 && y >= crop.y0 && y < crop.y1 {
            shadow[(y - crop.y0) as usize * cw + (x - crop.x0) as usize] = true;
        }
    }
    let mut costs = vec![vec![0.0f32; cw * ch]; members.len() + 1];
    let depth_raw = state.depth.as_raw();
    #[allow(clippy::needless_range_loop)] // one pixel index into several cost planes
    for li in 0..cw * ch {
        // Only the narrow band evolves: costs elsewhere are never read.
        if !in_band[li] {
            continue;
        }
        let (x, y) = (li % cw, li / cw);
        let gi = global(x, y);
        let foreground = state.silhouette.as_raw()[gi] != 0;
        let e0 = background_residual(gi);
        // A moving shadow changes the floor's brightness as a moving robot would, and a robot's
        // motion carries its own cast shadow along: without this, the curves claim the strip
        // of shadow at the robot's foot (a region half a pixel low, 4 mm in XY at 5 m).
        let data0 = if shadow[li] { 0.0 } else { (e0 * e0 * inv_var).min(cap) as f32 };
        costs[0][li] = data0 + if foreground { beta } else { 0.0 };
        for (k, &label) in members.iter().enumerate() {
            let prior = if foreground { 0.0 } else { beta };
            let data = match (&costs_of.motions[label], costs_of.planes[label]) {
                (Some(motion), Some(plane)) => {
                    let own = labels_raw[gi] == label as u8 && depth_raw[gi] > 0.0;
                    let pixel = Point2::new(f64::from(x as u32 + crop.x0), f64::from(y as u32 + crop.y0));
                    let z = if own { f64::from(depth_raw[gi]) } else { plane_depth(&plane, pixel) };
                    let ray = rays.rays[gi];
                    warped_residual(frames, ray, z, motion, gi).map_or(cap, |e| (e * e * inv_var).min(cap))
                }
                // No motion: the region holds its pixels (it cannot be evaluated).
                _ => {
                    if labels_raw[gi] == label as u8 {
                        0.0
                    } else {
                        cap
                    }
                }
            };
            costs[k + 1][li] = data as f32 + prior;
        }
    }
    level_set.evolve(&costs, &params.curves);
    let before = crop_labels.clone();
    level_set.labels_into(&mut crop_labels);
    let (mut changed, mut total) = (0, 0);
    let hull = state.hull_depth.as_raw();
    for li in 0..cw * ch {
        let gi = global(li % cw, li / cw);
        let (old, new) = (before[li], crop_labels[li]);
        total += usize::from(old != 0 || new != 0);
        if old == new {
            continue;
        }
        changed += 1;
        let label = if new == 0 { 0 } else { members[usize::from(new) - 1] };
        state.labels.as_mut()[gi] = label as u8;
        let depth = if label == 0 {
            0.0
        } else {
            let pixel = Point2::new(f64::from((li % cw) as u32 + crop.x0), f64::from((li / cw) as u32 + crop.y0));
            let z = costs_of.planes[label].map_or(0.0, |p| plane_depth(&p, pixel));
            let lower = f64::from(hull[gi]) - params.depth.hull_slack_m;
            if hull[gi] > 0.0 { z.max(lower) } else { z }
        };
        state.depth.as_mut()[gi] = depth as f32;
    }
    (changed, total)
}

/// `gain I_{t+1}(pi(M P)) - I_t(x)` for the level-0 pixel `gi` at depth `z`.
fn warped_residual(frames: &CameraFrames<'_>, ray: [f32; 2], z: f64, motion: &RigidMotion, gi: usize) -> Option<f64> {
    if !(z > 0.0 && ray[0].is_finite()) {
        return None;
    }
    let geometry = frames.geometry;
    let rays = geometry.levels.first()?;
    let moved = geometry.to_camera(&motion.apply(&geometry.to_world(ray, z)));
    let pixel = rays.camera.project_from_camera(&Point3::from(moved))?;
    let value = frames.second.level(0)?.value_at(pixel.x as f32, pixel.y as f32)?;
    Some(f64::from(frames.gain * value - frames.first.level(0)?.image[gi]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x0: u32, y0: u32, x1: u32, y1: u32) -> PixelBox {
        PixelBox { x0, y0, x1, y1 }
    }

    #[test]
    fn a_change_settles_below_its_tolerance_or_once_it_stops_shrinking() {
        assert!(settled(0.5, 10.0, 1.0), "below the tolerance");
        assert!(!settled(1.5, 2.4, 1.0), "still shrinking by more than a fifth");
        assert!(settled(2.0, 2.4, 1.0), "stalled above the tolerance");
        assert!(!settled(5.0, f64::INFINITY, 1.0), "the first change has nothing to stall against");
        assert!(!settled(f64::INFINITY, f64::INFINITY, 1.0), "a motion found or refused");
        assert!(!settled(f64::INFINITY, 0.3, 1.0), "a motion found or refused after a settled one");
    }

    #[test]
    fn regions_apart_evolve_on_crops_of_their_own_and_near_ones_share_one() {
        // Label 0 (background) has no box; label 3 is absent from this camera.
        let boxes = [PixelBox::default(), b(10, 10, 30, 30), b(200, 10, 220, 30), PixelBox::default()];
        let groups = curve_groups(&boxes, 8, 320, 240);
        assert_eq!(groups, vec![(b(2, 2, 38, 38), vec![1]), (b(192, 2, 228, 38), vec![2])]);

        // Grown by 8 px the two boxes meet (a 12 px gap): one group, one crop.
        let boxes = [PixelBox::default(), b(10, 10, 30, 30), b(42, 10, 60, 30)];
        let groups = curve_groups(&boxes, 8, 320, 240);
        assert_eq!(groups, vec![(b(2, 2, 68, 38), vec![1, 2])]);

        // Regions 1 and 3 meet at a corner; their merged crop reaches region 2, which meets
        // neither alone: all three end in one group, and no two crops share a pixel.
        let boxes =
            [PixelBox::default(), b(10, 10, 30, 30), b(44, 10, 50, 20), b(32, 32, 50, 50), b(300, 200, 310, 230)];
        let groups = curve_groups(&boxes, 4, 320, 240);
        assert_eq!(groups.len(), 2);
        let mut members: Vec<usize> = groups[0].1.clone();
        members.sort_unstable();
        assert_eq!(members, vec![1, 2, 3]);
        assert_eq!(groups[1].1, vec![4]);
        assert!(!groups[0].0.intersects(&groups[1].0));
        assert_eq!(groups[1].0, b(296, 196, 314, 234));
    }
}

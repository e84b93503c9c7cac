//! The whole pipeline over frame-sets (`ispace locate`, and later the live server): the hull
//! stage, then per consecutive pair of frame-sets the greedy minimisation of seed 001
//! (motion, depth, curves), the robots' positions from their final segmentation, and the
//! tracker.
//!
//! A frame-set's robots are known once the next frame-set has arrived (the motion is
//! estimated between the two), so [`Locator::push`] returns the previous frame-set's result
//! and [`Locator::finish`] the last one (solved against the frame-set before it). Offline
//! runs are pipelined ([`Locator::pipelined`]): frame-set k's greedy loop and tracking run
//! beside the decoding, hull stage and pyramids of k + 2, which share nothing with them but
//! the read-only tables. Four cameras do not split evenly over two cores, and each stage's
//! idle core now picks up the other's work: on `single` the run went from 2.47 to 2.29 s
//! (wall, median of 8 alternating runs), the same results.
//!
//! **Fused candidates.** When two robots pass close, their hulls fuse into one component.
//! The tracker knows where each should be: a component holding the predictions of several
//! tracks is split between them (each voxel to the nearest prediction), and the greedy loop
//! then separates their silhouettes by their different motions, which is what the seed's
//! motion segmentation is for.
//!
//! **Positions.** A robot's position is the point the rays through its regions' centroids
//! meet, over the cameras that see it whole ([`crate::position`]); when fewer than two do,
//! the centroid of its hull carved again from the final curves (each voxel must project into
//! the robot's refined region in every camera that sees it, one miss tolerated from four
//! cameras), without the hull's phantom roof and floor skirt
//! ([`visualhull::body_centre`]). That refined hull also gives the body's footprint
//! which tells the robot's pixels from the dark floor at its foot. Its velocity is the
//! motion's, moved to that point. (Carving further by the refined depths was tried and made
//! positions worse: depth from a robot's own motion is observable only to some centimetres
//! at 4 m.)

use crate::hull::{CameraStatus, HullError, HullFrame, HullStage};
use crate::position::{BodyFootprint, centroid_position};
use crate::track::{Measurement, TrackState, Tracker, TrackerParams};
use ispace_core::{DecodedFrames, FrameSet, FrameSource};
use nalgebra::{Point3, Rotation3, Vector3};
use rayon::prelude::*;
use segmentation::BackgroundParams;
use segmentation::constraint::{CameraGeometry, RigidMotion};
use segmentation::greedy::{CameraState, GreedyOutcome, GreedyParams, RegionInit, minimise};
use segmentation::motion::{CameraFrames, PixelBox, labelled_box};
use segmentation::pyramid::{Pyramid, levels_for};
use std::borrow::Borrow;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};
use visualhull::{CandidateProjection, CandidateVolume, HullParams, RobotCandidate, VoxelTables};

/// Pipeline settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LocateParams {
    /// Background model.
    pub background: BackgroundParams,
    /// Carving.
    pub hull: HullParams,
    /// The greedy loop.
    pub greedy: GreedyParams,
    /// Tracker.
    pub tracker: TrackerParams,
    /// Fastest robot expected (m/s): sets the pyramid depth from each camera's focal length,
    /// distance and frame rate.
    pub max_speed_m_s: f64,
    /// Coarse-to-fine pyramid (off: one level, the paper's single linearisation).
    pub pyramid: bool,
    /// Ablation: hull centroids only, velocities by finite differences in the tracker.
    pub hull_only: bool,
    /// What the silhouettes come from and what the background learns from.
    pub training: crate::hull::TrainingParams,
    /// Offline runs ([`run_locate`]): revise every track by the fixed-interval smoother once
    /// the sequence is in (off: the causal filter's estimates, as a live run reports them).
    pub smooth: bool,
}

impl Default for LocateParams {
    fn default() -> Self {
        Self {
            background: BackgroundParams::default(),
            hull: HullParams::default(),
            greedy: GreedyParams::default(),
            tracker: TrackerParams::default(),
            max_speed_m_s: 2.0,
            pyramid: true,
            hull_only: false,
            training: crate::hull::TrainingParams::default(),
            smooth: true,
        }
    }
}

/// Which floor cells of the grid hold an occupied voxel at any height (the map's view of the
/// occupancy grid).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FloorOccupancy {
    /// Corner of cell (0, 0) (m).
    pub origin_m: [f64; 2],
    /// Cell size (m).
    pub cell_m: f64,
    /// Cells along x and y.
    pub size: [usize; 2],
    /// Occupied cells as `[ix, iy]`.
    pub cells: Vec<[usize; 2]>,
    /// Objects too tall to be robots, seen in the same frame-set.
    pub others: Vec<OtherObject>,
}

/// An object that is no robot (a person, furniture): taller than
/// [`visualhull::HullParams::max_robot_height_m`]. Not tracked; reported per frame-set.
/// Serialised (for the page's map) as the trajectory JSON's `kind: "other"` entries are.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OtherObject {
    /// Always `"other"`.
    pub kind: &'static str,
    /// Centroid of its hull (m).
    pub position: [f64; 3],
    /// Minimum corner of its hull's bounding box (m).
    pub bbox_min: [f64; 3],
    /// Maximum corner (m).
    pub bbox_max: [f64; 3],
}

impl OtherObject {
    /// An object's hull.
    pub fn of(candidate: &RobotCandidate) -> Self {
        Self {
            kind: "other",
            position: candidate.centroid_m.coords.into(),
            bbox_min: candidate.bbox_min_m.coords.into(),
            bbox_max: candidate.bbox_max_m.coords.into(),
        }
    }
}

impl FloorOccupancy {
    /// The floor cells of the robot candidates' and the other objects' voxels.
    pub fn of(candidates: &[RobotCandidate], others: &[RobotCandidate], spec: &visualhull::GridSpec) -> Self {
        let mut cells: Vec<[usize; 2]> = candidates
            .iter()
            .chain(others)
            .flat_map(|c| c.voxels.iter())
            .map(|&id| {
                let c = spec.coords(id);
                [c[0], c[1]]
            })
            .collect();
        cells.sort_unstable();
        cells.dedup();
        let dims = spec.dims();
        Self {
            origin_m: [spec.origin_m.x, spec.origin_m.y],
            cell_m: spec.cell_m,
            size: [dims[0], dims[1]],
            cells,
            others: others.iter().map(OtherObject::of).collect(),
        }
    }
}

/// Wall-clock time per stage of one frame-set.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LocateTimes {
    /// Background, hull, depth initialisation.
    pub hull: Duration,
    /// Pyramids.
    pub pyramids: Duration,
    /// Greedy loop.
    pub greedy: Duration,
    /// Positions and tracker.
    pub tracking: Duration,
}

/// The result of one frame-set.
#[derive(Debug, Clone)]
pub struct LocatedFrame {
    /// Time (ns).
    pub timestamp_ns: u64,
    /// Confirmed robots seen in it.
    pub robots: Vec<TrackState>,
    /// Tracks started in it, not confirmed yet (a robot's first frame, or a spurious blob).
    pub tentative: Vec<TrackState>,
    /// The greedy loop's outcome (none for the last frame-set or without robots).
    pub greedy: Option<GreedyOutcome>,
    /// Per camera, its final labels and depths (for `--debug-dir`).
    pub segmentation: Vec<Option<CameraState>>,
    /// Per camera, whether it was used.
    pub status: Vec<CameraStatus>,
    /// Per region label - 1 of `segmentation`, the track id it went to (0: a fragment).
    pub region_ids: Vec<u32>,
    /// The occupancy grid's floor projection (the hull's candidates, any height).
    pub floor: FloorOccupancy,
    /// Stage times.
    pub times: LocateTimes,
}

struct Pending {
    frame: HullFrame,
    pyramids: Vec<Option<Pyramid>>,
    times: LocateTimes,
}

/// What the greedy loop of one frame-set pair may spend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Budget {
    /// To its tolerances (offline).
    Full,
    /// No iteration after this instant (the first always runs): the anytime loop of a live
    /// feed, stopped when the next frame-set is due.
    Until(Instant),
    /// No greedy loop: the hull's positions through the tracker, when frame-sets arrive
    /// faster than they can be refined. The frame-set still gets its estimate.
    HullOnly,
}

/// The pipeline's state over a stream of frame-sets.
pub struct Locator {
    stage: HullStage,
    front: FrontEnd,
    solver: Solver,
    /// Frame-sets through the hull stage whose robots are not solved yet: one, or two when
    /// pipelined.
    waiting: VecDeque<Pending>,
    /// The last frame-set solved: what the last one is solved against.
    before: Option<Pending>,
    /// Whether a frame-set's greedy loop runs while the next one goes through the hull stage.
    pipelined: bool,
}

/// The per-frame-set work before the greedy loop, beyond the hull stage: the pyramids.
struct FrontEnd {
    levels: usize,
    /// Pixels a pyramid window reaches beyond its robots' boxes.
    margin_px: u32,
    /// Per camera, its level-0 size.
    resolutions: Vec<(u32, u32)>,
    /// Spare pyramids, reused.
    spare: Vec<Option<Pyramid>>,
    /// Per camera, the box of the last frame-set's robot candidates (level-0 pixels).
    last_boxes: Vec<Option<PixelBox>>,
}

/// What solves a pair of frame-sets and tracks the robots.
struct Solver {
    /// What the next pair may spend.
    budget: Budget,
    tables: Arc<VoxelTables>,
    /// Per camera, its sensor noise (fixed once trained).
    noise_sigma: Vec<f32>,
    geometry: Vec<CameraGeometry>,
    tracker: Tracker,
    params: LocateParams,
    /// The frame period the pyramid was sized for (s).
    period_s: f64,
}

/// Consecutive frame-sets further apart than this many frame periods are not linearised
/// against each other: the pyramid is sized for one period's image motion at the highest
/// speed, and holds one dropped frame-set (twice that), not a pause of the feed or a scene
/// that restarts elsewhere. Such a frame-set is located by its hull alone.
const MAX_LINEARISED_GAP_PERIODS: f64 = 2.5;

/// Pyramid levels a camera needs for a robot at `speed_m_s` and `rate_hz`.
pub fn pyramid_levels(cameras: &ispace_core::CameraArray, speed_m_s: f64, rate_hz: f64) -> usize {
    cameras
        .cameras()
        .iter()
        .map(|camera| {
            // The nearest floor point in view bounds the image motion from above.
            let height = camera.centre_in_world().z.max(0.5);
            let focal = camera.intrinsics().fu.max(camera.intrinsics().fv);
            let motion_px = focal * speed_m_s / (rate_hz.max(1e-3) * height);
            let r = camera.resolution();
            levels_for(r.width as usize, r.height as usize, motion_px)
        })
        .max()
        .unwrap_or(1)
}

impl Locator {
    /// Trains the stage on a recording's frames and precomputes the cameras' tables.
    pub fn for_source(source: &dyn FrameSource, params: LocateParams) -> Result<Self, HullError> {
        Self::for_source_keeping_frames(source, None, params).map(|(locator, _)| locator)
    }

    /// [`Self::for_source`], the background learnt from `clip` when there is one (see
    /// [`HullStage::train_keeping_frames`]), returning also the frames the training decoded,
    /// for the run.
    pub fn for_source_keeping_frames(
        source: &dyn FrameSource,
        clip: Option<&dyn FrameSource>,
        params: LocateParams,
    ) -> Result<(Self, DecodedFrames), HullError> {
        let (stage, decoded) =
            HullStage::train_keeping_frames(source, clip, &params.training, &params.background, params.hull.clone())?;
        let rate = source.frame_period_ns().map_or(15.0, |p| 1e9 / p as f64);
        Ok((Self::new(stage, rate, params), decoded))
    }

    /// From a trained stage, for frames at `rate_hz`; not pipelined.
    pub fn new(stage: HullStage, rate_hz: f64, mut params: LocateParams) -> Self {
        // Masks carry no brightness for the constraint: the greedy loop runs on the cameras
        // of images, and with fewer than two of them positions come from the hull alone.
        let image_cameras = (0..stage.tables().cameras().len()).filter(|&c| !stage.takes_masks_from(c)).count();
        params.hull_only |= image_cameras < 2;
        let tables = stage.shared_tables();
        let cameras = tables.cameras();
        let levels = if params.pyramid { pyramid_levels(cameras, params.max_speed_m_s, rate_hz) } else { 1 };
        // Level 0's rays are the hull tables' own: each pixel is undistorted once.
        let geometry = cameras
            .cameras()
            .par_iter()
            .enumerate()
            .map(|(i, c)| CameraGeometry::with_level_zero_rays(c, levels, tables.pixel_rays(i).to_vec()))
            .collect();
        // Each coarser level loses about four of its pixels at a window's edges (smoothing,
        // halving, derivatives), and the curves reach a crop margin beyond a region.
        let rim: usize = (1..levels).map(|l| 4usize << l).sum::<usize>() + 1;
        let margin_px = u32::try_from(rim).unwrap_or(u32::MAX) + 2 * params.greedy.crop_margin_px + 8;
        let front = FrontEnd {
            levels,
            margin_px,
            resolutions: cameras.cameras().iter().map(|c| (c.resolution().width, c.resolution().height)).collect(),
            spare: vec![None; cameras.len()],
            last_boxes: vec![None; cameras.len()],
        };
        let noise_sigma = stage.models().map(|m| m.map_or(0.0, |m| m.noise_sigma())).collect();
        let period_s = 1.0 / rate_hz.max(1e-3);
        let solver = Solver {
            budget: Budget::Full,
            tables,
            noise_sigma,
            geometry,
            tracker: Tracker::new(params.tracker),
            params,
            period_s,
        };
        Self { stage, front, solver, waiting: VecDeque::new(), before: None, pipelined: false }
    }

    /// Pipelined (offline runs): frame-set k's greedy loop and tracking run beside frame-set
    /// k + 2's hull stage and pyramids, so that either fills the other's idle core (four
    /// cameras do not split evenly over two). Results are the same; each comes one frame-set
    /// later.
    pub fn pipelined(mut self, on: bool) -> Self {
        self.pipelined = on;
        self
    }

    /// Keeps every track's history, so that [`Self::smoothed`] can revise the tracks over
    /// the whole recording (offline runs).
    pub fn keeping_history(mut self) -> Self {
        self.solver.tracker = Tracker::with_history(self.solver.params.tracker);
        self
    }

    /// The tracks revised by the fixed-interval smoother, by `(id, timestamp_ns)`; empty
    /// unless [`Self::keeping_history`].
    pub fn smoothed(&self) -> std::collections::HashMap<(u32, u64), TrackState> {
        self.solver.tracker.smoothed()
    }

    /// The hull stage (background models, tables).
    pub fn stage(&self) -> &HullStage {
        &self.stage
    }

    /// Pyramid levels in use.
    pub fn levels(&self) -> usize {
        self.front.levels
    }

    /// Takes the next frame-set; returns the result of the oldest frame-set not yet returned
    /// whose next frame-set is in (the previous one, or with pipelining the one before it).
    pub fn push(&mut self, set: &FrameSet) -> Option<LocatedFrame> {
        self.push_with(|| set)
    }

    /// [`Self::push`] with what the pair this frame-set completes may spend (live: from the
    /// arrival rate). Every frame-set still gets its hull stage and pyramids, so the pair
    /// after a hull-only one runs the greedy loop as usual.
    pub fn push_budgeted(&mut self, set: &FrameSet, budget: Budget) -> Option<LocatedFrame> {
        self.solver.budget = budget;
        let located = self.push_with(|| set);
        self.solver.budget = Budget::Full;
        located
    }

    /// [`Self::push`] with the frame-set from `load` (decoding it, say): pipelined, the
    /// loading too runs beside the greedy loop.
    pub fn push_with<S: Borrow<FrameSet>>(&mut self, load: impl FnOnce() -> S + Send) -> Option<LocatedFrame> {
        let Self { stage, front, solver, waiting, .. } = self;
        // The tracks as last updated (pipelined, a frame-set or two old: well inside the gate).
        stage.set_tracked(solver.tracker.predict(0).iter().map(|t| t.position_m).collect());
        if self.pipelined && waiting.len() >= 2 {
            let mut first = waiting.pop_front()?;
            let second = waiting.front()?;
            let (current, result) =
                rayon::join(|| front.run(stage, load().borrow()), || solver.solve(&mut first, second));
            waiting.push_back(current);
            self.retire(first);
            return Some(result);
        }
        waiting.push_back(front.run(stage, load().borrow()));
        if self.pipelined || waiting.len() < 2 {
            return None;
        }
        let mut first = waiting.pop_front()?;
        let result = waiting.front().map(|second| solver.solve(&mut first, second));
        self.retire(first);
        result
    }

    /// Early estimates of the newest frame-set pushed, whose motion waits for the next one:
    /// each confirmed track's prediction at its time where its hull holds a robot candidate
    /// within the association gate. The tracker is not changed; the frame-set's measured
    /// result follows with the next push.
    pub fn preview(&self) -> Option<(u64, Vec<TrackState>)> {
        let newest = self.waiting.back()?;
        let frame = &newest.frame;
        let gate = self.solver.params.tracker.gate_m;
        let predicted = self.solver.tracker.predict(frame.timestamp_ns);
        let seen: Vec<TrackState> = predicted
            .into_iter()
            .filter(|t| frame.candidates.iter().any(|c| (c.centroid_m.xy() - t.position_m.xy()).norm() <= gate))
            .collect();
        Some((frame.timestamp_ns, seen))
    }

    /// The results still held, in order: with no next frame-set, the last one's motion and
    /// curves are solved against the one before it (the motion backwards in time); hull
    /// positions when it is the only one.
    pub fn finish(&mut self) -> Vec<LocatedFrame> {
        let mut results = Vec::new();
        while self.waiting.len() >= 2 {
            let Some(mut first) = self.waiting.pop_front() else { break };
            if let Some(second) = self.waiting.front() {
                results.push(self.solver.solve(&mut first, second));
            }
            self.retire(first);
        }
        if let Some(mut last) = self.waiting.pop_front() {
            results.push(match self.before.take() {
                Some(before) => self.solver.solve(&mut last, &before),
                None => self.solver.locate_by_hull(&last.frame, &last.frame.candidates, last.times),
            });
        }
        results
    }

    /// Keeps a solved frame-set for [`Self::finish`], and the one it replaces's pyramids for
    /// reuse.
    fn retire(&mut self, solved: Pending) {
        if let Some(older) = self.before.replace(solved) {
            self.front.spare = older.pyramids;
        }
    }
}

impl FrontEnd {
    /// The hull stage and the pyramids of one frame-set.
    fn run(&mut self, stage: &mut HullStage, set: &FrameSet) -> Pending {
        let started = Instant::now();
        let frame = stage.process(set);
        let hull_time = started.elapsed();
        let levels = self.levels;
        let mut pyramids = std::mem::take(&mut self.spare);
        pyramids.resize_with(set.images.len(), || None);
        let windows = self.pyramid_windows(&frame);
        // A camera of masks has no brightness for the constraint: no pyramid.
        let stage = &*stage;
        pyramids.par_iter_mut().zip(set.images.par_iter()).zip(windows.par_iter()).enumerate().for_each(
            |(c, ((pyramid, image), window))| match image {
                Some(image) if !stage.takes_masks_from(c) => {
                    pyramid.get_or_insert_with(Pyramid::default).rebuild_within(image, levels, *window)
                }
                _ => *pyramid = None,
            },
        );
        let times = LocateTimes { hull: hull_time, pyramids: started.elapsed() - hull_time, ..LocateTimes::default() };
        Pending { frame, pyramids, times }
    }

    /// Per camera, the part of frame-set `frame`'s image its pyramid is built over: around
    /// its robot candidates and the previous frame-set's. A frame's pyramid is read around
    /// its own robots (as the pair's first frame) and around where the previous frame's
    /// robots moved to (as the second). Empty without robots in either.
    fn pyramid_windows(&mut self, frame: &HullFrame) -> Vec<PixelBox> {
        self.last_boxes.resize(frame.projections.len(), None);
        frame
            .projections
            .iter()
            .zip(self.last_boxes.iter_mut())
            .enumerate()
            .map(|(c, (projection, last))| {
                let now = projection.as_ref().map(|p| {
                    let (w, h) = p.labels.dimensions();
                    labelled_box(&p.labels, PixelBox { x0: 0, y0: 0, x1: w, y1: h }, 255)
                });
                let now = now.filter(|b| !b.is_empty());
                let robots = match (now, *last) {
                    (Some(b), Some(before)) => b.union(&before),
                    (Some(b), None) | (None, Some(b)) => b,
                    (None, None) => PixelBox::default(),
                };
                *last = now;
                let (w, h) = self.resolutions.get(c).copied().unwrap_or((0, 0));
                if robots.is_empty() { robots } else { robots.grown(self.margin_px, w, h) }
            })
            .collect()
    }
}

impl Solver {
    /// A frame-set located from its hull candidates alone (no motion): the ablation, the
    /// last frame-set, a frame-set without robots.
    fn locate_by_hull(
        &mut self,
        frame: &HullFrame,
        candidates: &[RobotCandidate],
        mut times: LocateTimes,
    ) -> LocatedFrame {
        let started = Instant::now();
        let tables = &*self.tables;
        let measurements: Vec<Measurement> = candidates
            .iter()
            .map(|c| {
                let mut m = hull_measurement(c, tables);
                // The hull's own footprint (phantom wedges and all): a coarser axis than the
                // refined hull's, but a heading where there is no motion.
                m.long_axis = visualhull::body_layers(tables.spec(), &c.voxels)
                    .and_then(|layers| BodyFootprint::of(tables.spec(), &c.voxels, &layers).long_axis());
                m
            })
            .collect();
        let floor = FloorOccupancy::of(candidates, &frame.others, tables.spec());
        let (_, robots) = self.tracker.update(frame.timestamp_ns, &measurements);
        let tentative = self.tracker.tentative(frame.timestamp_ns);
        times.tracking = started.elapsed();
        LocatedFrame {
            timestamp_ns: frame.timestamp_ns,
            robots,
            tentative,
            greedy: None,
            segmentation: vec![None; frame.status.len()],
            status: frame.status.clone(),
            region_ids: Vec::new(),
            floor,
            times,
        }
    }

    /// Solves `previous` against `current`; the hull stage's initial projections of
    /// `previous` are moved into the greedy loop's states (nothing reads them afterwards).
    fn solve(&mut self, previous: &mut Pending, current: &Pending) -> LocatedFrame {
        let initial = std::mem::take(&mut previous.frame.projections);
        let previous = &*previous;
        let frame = &previous.frame;
        // Negative for the last frame-set, solved against the one before it.
        let dt_s = (current.frame.timestamp_ns as f64 - frame.timestamp_ns as f64) * 1e-9;
        let tables = &*self.tables;
        let predictions = self.tracker.predict(frame.timestamp_ns);
        let (candidates, hints) = split_fused(&frame.candidates, &predictions, tables);
        let split = candidates.len() != frame.candidates.len();

        let linearisable = dt_s.abs() >= 1e-6 && dt_s.abs() <= MAX_LINEARISED_GAP_PERIODS * self.period_s;
        if self.params.hull_only || candidates.is_empty() || !linearisable || self.budget == Budget::HullOnly {
            return self.locate_by_hull(frame, &candidates, previous.times);
        }
        // Initial curves and depths: the hull stage's, or the split candidates' projections.
        let projections: Vec<Option<CandidateProjection>> = if split {
            let volume = CandidateVolume::new(tables.spec(), &candidates);
            frame
                .silhouettes
                .par_iter()
                .zip(frame.status.par_iter())
                .enumerate()
                .map(|(c, (s, st))| {
                    s.as_ref()
                        .filter(|_| *st == CameraStatus::Used)
                        .map(|s| tables.project_labelled(c, &candidates, &volume, &s.mask))
                })
                .collect()
        } else {
            initial
        };
        // Per camera in parallel: each state copies and scans whole images.
        let mut states: Vec<Option<CameraState>> = projections
            .into_par_iter()
            .enumerate()
            .zip(frame.silhouettes.par_iter().zip(current.frame.silhouettes.par_iter()))
            .zip(current.pyramids.par_iter().zip(current.frame.status.par_iter()))
            .map(|(((c, projection), (silhouette, next_silhouette)), (next, next_status))| {
                let usable = next.is_some() && *next_status != CameraStatus::Missing;
                match (projection, silhouette, usable) {
                    (Some(p), Some(s), true) => {
                        let next_shadows = next_silhouette.as_ref().map_or(&[][..], |n| &n.shadows[..]);
                        let shadows = [&s.shadows[..], next_shadows].concat();
                        let occluders = frame.other_pixels.get(c).cloned().unwrap_or_default();
                        Some(
                            CameraState::new(p.labels, p.depth, s.mask.clone())
                                .with_shadows(shadows)
                                .with_occluders(occluders),
                        )
                    }
                    _ => None,
                }
            })
            .collect();
        let frames: Vec<Option<CameraFrames<'_>>> = (0..states.len())
            .map(|c| {
                let (Some(first), Some(second)) = (previous.pyramids[c].as_ref(), current.pyramids[c].as_ref()) else {
                    return None;
                };
                let (Some(s0), Some(s1)) = (frame.silhouettes[c].as_ref(), current.frame.silhouettes[c].as_ref())
                else {
                    return None;
                };
                states[c].as_ref()?;
                Some(CameraFrames {
                    geometry: &self.geometry[c],
                    first,
                    second,
                    gain: if s1.gain > 0.0 { s0.gain / s1.gain } else { 1.0 },
                    noise_sigma: self.noise_sigma.get(c).copied().unwrap_or(0.0),
                })
            })
            .collect();
        let regions: Vec<RegionInit> = candidates
            .iter()
            .zip(&hints)
            .enumerate()
            .map(|(k, (candidate, hint))| {
                let centre = candidate.centroid_m;
                let initial = match hint {
                    Some(track) => RigidMotion {
                        centre,
                        translation: track.velocity_m_s * dt_s,
                        rotation: Rotation3::from_axis_angle(&Vector3::z_axis(), track.angular_velocity_rad_s.z * dt_s),
                    },
                    None => RigidMotion::identity(centre),
                };
                RegionInit { label: (k + 1).min(255) as u8, initial }
            })
            .collect();
        let mut times = previous.times;
        let greedy_started = Instant::now();
        let mut greedy = self.params.greedy;
        if let Budget::Until(deadline) = self.budget {
            greedy.deadline = Some(deadline);
        }
        let outcome = minimise(&frames, &mut states, &regions, &greedy);
        times.greedy = greedy_started.elapsed();
        let tracking_started = Instant::now();
        let measurements: Vec<Measurement> = candidates
            .iter()
            .zip(&outcome.regions)
            .map(|(candidate, region)| {
                let label = region.label;
                let body = refined_voxels(candidate, label, &states, &self.geometry, tables);
                let layers = visualhull::body_layers(tables.spec(), &body);
                let hull_position = layers
                    .as_ref()
                    .map_or(candidate.centroid_m, |l| visualhull::body_centre_in(tables.spec(), &body, l));
                let footprint = layers.as_ref().map(|l| BodyFootprint::of(tables.spec(), &body, l));
                // The rays through the regions' centroids, triangulated: on `single`, tracked
                // (when introduced), 4.8 / 6.0 mm XY / 3D against 5.2 / 6.4 for the refined
                // hull's XY with the same height (every preset gains 0.4-1.5 mm). The hull's
                // centroid is biased
                // even from true masks (its phantom volume depends on where the robot stands
                // among the cameras: 5.1 mm XY from the true masks, where the rays give 3.1);
                // the refined hull stays the fallback.
                let position = centroid_position(label, &states, &self.geometry, hull_position, footprint.as_ref())
                    .filter(|p| inside_grown_box(p, candidate, 0.1))
                    .unwrap_or(hull_position);
                let mut m = hull_measurement(candidate, tables);
                m.position_m = position;
                m.long_axis = footprint.as_ref().and_then(BodyFootprint::long_axis);
                // A motion faster than the pipeline is sized for is a failed alignment, not a
                // measurement.
                let max_step_m = self.params.max_speed_m_s * dt_s.abs() * 1.5;
                let estimate = region.motion.as_ref().ok().filter(|e| e.motion.translation.norm() <= max_step_m);
                if let Some(estimate) = estimate {
                    let (v_interval, w_interval) = estimate.motion.twist();
                    let (v_centre, w) = (v_interval / dt_s, w_interval / dt_s);
                    let v = v_centre + w.cross(&(position - estimate.motion.centre));
                    let interval_s = dt_s.abs();
                    let sigma_v =
                        (estimate.covariance[(0, 0)] + estimate.covariance[(1, 1)]).max(0.0).sqrt() / interval_s;
                    let sigma_w = estimate.covariance[(5, 5)].max(0.0).sqrt() / interval_s;
                    // The least-squares covariance knows the pixel noise, not the model's
                    // errors (shading that changes as the robot turns, depth, the outline):
                    // on the fixtures it claims 0.04 mm per frame where the velocities are
                    // 0.9 mm off, and a filter that believes it integrates their bias (at
                    // 30 Hz, 8 mm of drift across single's path). A motion is not measured
                    // better than a fraction of a pixel of its finest view.
                    let floor = motion_floor_m(&self.geometry, &position).map_or(0.0, |f| f / interval_s);
                    m.velocity = Some((v, sigma_v.max(1e-4 / interval_s).max(floor)));
                    m.yaw_rate = Some((w.z, sigma_w.max(1e-4 / interval_s)));
                    m.angular_velocity = Some(w);
                }
                m
            })
            .collect();
        let (ids, robots) = self.tracker.update(frame.timestamp_ns, &measurements);
        let tentative = self.tracker.tentative(frame.timestamp_ns);
        times.tracking = tracking_started.elapsed();
        LocatedFrame {
            timestamp_ns: frame.timestamp_ns,
            robots,
            tentative,
            greedy: Some(outcome),
            segmentation: states,
            status: frame.status.clone(),
            region_ids: ids,
            floor: FloorOccupancy::of(&candidates, &frame.others, tables.spec()),
            times,
        }
    }
}

/// Smallest error of a measured motion, in pixels of the camera that sees the robot finest:
/// a quarter pixel, the accuracy image alignment reaches on real data with its model errors.
const MOTION_FLOOR_PX: f64 = 0.25;

/// [`MOTION_FLOOR_PX`] in metres at `position`: the pixel footprint of the nearest view.
fn motion_floor_m(geometry: &[CameraGeometry], position: &Point3<f64>) -> Option<f64> {
    geometry
        .iter()
        .filter_map(|g| {
            let z = g.to_camera(position).z;
            let fu = g.levels.first()?.camera.intrinsics().fu;
            (z > 0.0 && fu > 0.0).then(|| MOTION_FLOOR_PX * z / fu)
        })
        .reduce(f64::min)
}

/// A hull candidate as a measurement. The position's per-axis sigma is one voxel: a hull
/// centroid's error, and kept for the rays' positions too, whose errors (3-5 mm on the
/// fixtures) drift slowly with the robot's place: trusted more (half a pixel or a pixel of
/// the nearest view), the filter follows that drift and every preset gets worse.
fn hull_measurement(candidate: &RobotCandidate, tables: &VoxelTables) -> Measurement {
    Measurement {
        position_m: candidate.centroid_m,
        position_sigma_m: tables.spec().cell_m,
        velocity: None,
        yaw_rate: None,
        long_axis: None,
        angular_velocity: None,
    }
}

/// Splits every candidate that holds the predictions of several tracks between them (each
/// voxel to the nearest prediction in the floor plane). Returns the candidates with, per
/// candidate, the track whose motion predicts it.
fn split_fused(
    candidates: &[RobotCandidate],
    predictions: &[TrackState],
    tables: &VoxelTables,
) -> (Vec<RobotCandidate>, Vec<Option<TrackState>>) {
    let spec = tables.spec();
    let margin = 0.05;
    // Two predictions closer than this are one robot's, not two robots touching.
    let min_separation_m = 0.15;
    let min_voxels = (tables.params().min_volume_m3 / spec.cell_m.powi(3)).ceil() as usize;
    let mut out = Vec::new();
    let mut hints = Vec::new();
    for candidate in candidates {
        let mut inside: Vec<&TrackState> = predictions
            .iter()
            .filter(|p| {
                let q = p.position_m;
                q.x >= candidate.bbox_min_m.x - margin
                    && q.x <= candidate.bbox_max_m.x + margin
                    && q.y >= candidate.bbox_min_m.y - margin
                    && q.y <= candidate.bbox_max_m.y + margin
            })
            .collect();
        let mut kept: Vec<&TrackState> = Vec::new();
        for p in inside.drain(..) {
            if kept.iter().all(|k| (k.position_m.xy() - p.position_m.xy()).norm() >= min_separation_m) {
                kept.push(p);
            }
        }
        let inside = kept;
        if inside.len() < 2 {
            out.push(candidate.clone());
            // The nearest prediction, if any is near.
            let hint = predictions
                .iter()
                .map(|p| ((p.position_m.xy() - candidate.centroid_m.xy()).norm(), p))
                .filter(|(d, _)| *d < 0.3)
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, p)| *p);
            hints.push(hint);
            continue;
        }
        let mut parts: Vec<Vec<u32>> = vec![Vec::new(); inside.len()];
        for &id in &candidate.voxels {
            let c = spec.centre(id);
            let nearest = inside
                .iter()
                .enumerate()
                .map(|(k, p)| (k, (p.position_m.xy() - c.xy()).norm_squared()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map_or(0, |(k, _)| k);
            parts[nearest].push(id);
        }
        if parts.iter().any(|p| p.len() < min_voxels) {
            // One prediction holds (almost) nothing: not two robots.
            out.push(candidate.clone());
            hints.push(None);
            continue;
        }
        for (part, prediction) in parts.into_iter().zip(inside) {
            out.push(crate::hull::candidate_of(part, spec));
            hints.push(Some(*prediction));
        }
    }
    (out, hints)
}

/// The candidate's voxels that survive carving by the refined regions: each must project
/// into region `label` in every camera that sees it, one miss tolerated from
/// [`HullParams::tolerate_miss_from`] cameras; empty when nothing survives. (Carving a box
/// grown around the candidate instead, so that the curves could win back what the
/// silhouettes missed, raised the hull's roof: 22 mm 3D error on `single` against 15.6.)
///
/// A camera does not see a voxel whose pixel shows something in front of it: an occluder
/// (another object, a person, between it and the camera) or another robot's region nearer
/// than the voxel. Counting those as misses carved the hidden part of the body away: on
/// `people`, while a person covered half the robot in two cameras, the refined body kept
/// only its visible half, its footprint sat 16 cm off, and the rays' floor test threw away
/// the true regions' pixels (15-22 cm errors for five frame-sets).
fn refined_voxels(
    candidate: &RobotCandidate,
    label: u8,
    states: &[Option<CameraState>],
    geometry: &[CameraGeometry],
    tables: &VoxelTables,
) -> Vec<u32> {
    let params = tables.params();
    let spec = tables.spec();
    candidate
        .voxels
        .par_iter()
        .copied()
        .filter(|&id| {
            let (mut seen, mut inside) = (0usize, 0usize);
            for (c, state) in states.iter().enumerate() {
                let (Some(state), Some(pixel)) = (state, tables.voxel_pixel(c, id)) else { continue };
                let here = state.labels.as_raw()[pixel as usize];
                if here != label && hidden_at(state, geometry.get(c), pixel, here, &spec.centre(id)) {
                    continue;
                }
                seen += 1;
                inside += usize::from(here == label);
            }
            let allowed_misses = usize::from(seen >= params.tolerate_miss_from);
            seen > 0 && inside + allowed_misses >= seen
        })
        .collect()
}

/// Whether the point `p` is hidden at `pixel` of a camera whose final label there is
/// `here` (not the point's region): behind an occluder, or behind another region's surface.
fn hidden_at(state: &CameraState, geometry: Option<&CameraGeometry>, pixel: u32, here: u8, p: &Point3<f64>) -> bool {
    if state.is_occluder(pixel) {
        return true;
    }
    if here == 0 {
        return false;
    }
    let surface_m = state.depth.as_raw().get(pixel as usize).copied().unwrap_or(0.0);
    geometry.is_some_and(|g| surface_m > 0.0 && f64::from(surface_m) < g.to_camera(p).z)
}

/// Whether `p` lies in the candidate's box grown by `margin_m` (a triangulated centre outside
/// it came from regions that are not this robot's).
fn inside_grown_box(p: &Point3<f64>, candidate: &RobotCandidate, margin_m: f64) -> bool {
    let grow = Vector3::repeat(margin_m);
    let (lo, hi) = (candidate.bbox_min_m - grow, candidate.bbox_max_m + grow);
    (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i])
}

/// Adds to `frame` the tentative tracks that `next` reports confirmed: offline, a track's
/// confirmation one frame-set later need not cost a robot its first frame.
pub fn backfill_first_frames(frame: &mut LocatedFrame, next: &LocatedFrame) {
    for state in &frame.tentative {
        let Some(confirmed) = next.robots.iter().find(|r| r.id == state.id) else { continue };
        if frame.robots.iter().all(|r| r.id != state.id) {
            frame.robots.push(first_frame_state(state, confirmed));
        }
    }
}

/// A track's tentative first state as reported once `confirmed` (its state a frame-set
/// later) is: a front the track has learnt since (see [`crate::track`]) turns the first
/// frame's heading too, as the track turns its own past steps.
pub fn first_frame_state(tentative: &TrackState, confirmed: &TrackState) -> TrackState {
    use std::f64::consts::{FRAC_PI_2, PI};
    let mut state = *tentative;
    if confirmed.heading_resolved && !state.heading_resolved {
        if crate::evaluate::angle_difference(confirmed.yaw_rad, state.yaw_rad).abs() > FRAC_PI_2 {
            state.yaw_rad += PI;
        }
        state.heading_resolved = true;
    }
    state
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::GrayImage;
    use ispace_core::{Camera, DepthMap, Distortion, Intrinsics, Resolution, look_at};

    /// A point is hidden where an occluder or a nearer region covers its pixel, and seen
    /// (a miss that carves it) where the pixel is background or a farther region.
    #[test]
    fn a_point_behind_an_occluder_or_a_nearer_region_is_hidden() {
        let pose = look_at(&Point3::new(0.0, -3.0, 2.0), &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
        let intrinsics = Intrinsics { fu: 300.0, fv: 300.0, cu: 40.0, cv: 30.0 };
        let camera = Camera::new(intrinsics, Distortion::none(), Resolution { width: 80, height: 60 }, pose).unwrap();
        let geometry = CameraGeometry::new(&camera, 1);
        let p = Point3::new(0.0, 0.0, 0.2);
        let depth_m = geometry.to_camera(&p).z;
        let (mut labels, mut depth) = (GrayImage::new(80, 60), DepthMap::new(80, 60));
        // Pixel 0: background; 1: an occluder; 2: region 2 in front; 3: region 2 behind.
        labels.as_mut()[2] = 2;
        labels.as_mut()[3] = 2;
        depth.as_mut()[2] = (depth_m - 0.3) as f32;
        depth.as_mut()[3] = (depth_m + 0.3) as f32;
        let state = CameraState::new(labels.clone(), depth, labels).with_occluders(vec![1]);
        let hidden = |pixel: u32| hidden_at(&state, Some(&geometry), pixel, state.labels.as_raw()[pixel as usize], &p);
        assert!(!hidden(0));
        assert!(hidden(1));
        assert!(hidden(2));
        assert!(!hidden(3));
    }
}

//! The initialisation stage of the pipeline: background models -> silhouettes -> visual hull
//! -> robot candidates -> initial masks and depth, per frame-set (`ispace hull`).
//!
//! Cameras are independent until the carving, so segmentation runs per camera in parallel.
//! A camera whose silhouette is degenerate (nearly all foreground, or an implausible light
//! gain: covered, blinded, lights off) or whose frame is frozen is left out of the carving
//! for that frame-set, so one bad camera cannot empty the grid.

use ispace_core::{CameraArray, ChromaImage, DecodedFrames, Frame, FrameSet, FrameSource, LumaImage};
use rayon::prelude::*;
use segmentation::background::{
    LEADING_TRAINING_FRAMES, frozen_sample, is_frozen, shows_empty_start, training_indices,
};
use segmentation::{BackgroundModel, BackgroundParams, SegmentScratch, Silhouette};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use visualhull::{CandidateProjection, CandidateVolume, GridSpec, HullParams, RobotCandidate, VoxelTables};

/// Foreground fraction above which a silhouette is degenerate.
pub const DEGENERATE_FRACTION: f32 = 0.5;

/// Light gains outside this range mean the camera no longer sees the trained scene.
pub const PLAUSIBLE_GAIN: (f32, f32) = (0.25, 4.0);

/// Why the hull stage cannot start.
#[derive(Debug, Error)]
pub enum HullError {
    /// A frame could not be had.
    #[error(transparent)]
    Frame(#[from] ispace_core::FrameError),
    /// A camera has no frames to learn its background from.
    #[error("camera {0} has no frames to train its background model on")]
    NoTrainingFrames(String),
    /// A background model could not be trained.
    #[error("camera {camera}: {source}")]
    Background {
        /// The camera id.
        camera: String,
        /// What went wrong.
        source: segmentation::background::BackgroundError,
    },
    /// `--empty-until` is before a camera's first frame.
    #[error("camera {camera} has no frame at or before the empty-room time {until_ns} ns")]
    NoEmptyFrames {
        /// The camera id.
        camera: String,
        /// The time given.
        until_ns: u64,
    },
    /// No floor area is seen by enough cameras to carve.
    #[error("no floor area is seen by {0} or more cameras: nothing to carve")]
    NoCoverage(usize),
    /// A camera said to give masks is not in the array.
    #[error("mask camera {0} is not one of the cameras")]
    UnknownMaskCamera(String),
}

/// What one camera contributed to a frame-set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraStatus {
    /// Used in the carving.
    Used,
    /// No frame in this frame-set.
    Missing,
    /// Left out: the silhouette covers this fraction of the image, or the gain is implausible.
    Degenerate {
        /// Foreground fraction.
        fraction: f32,
        /// Estimated light gain.
        gain: f32,
    },
    /// Left out: the frame did not change at all since the previous one.
    Frozen,
}

/// Wall-clock time of each stage for one frame-set.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Background model and silhouette clean-up, all cameras.
    pub background: Duration,
    /// Carving and components.
    pub hull: Duration,
    /// Initial masks and depth maps.
    pub depth: Duration,
}

/// The result of one frame-set.
#[derive(Debug, Clone)]
pub struct HullFrame {
    /// The frame-set's time (ns).
    pub timestamp_ns: u64,
    /// Robot candidates, largest first.
    pub candidates: Vec<RobotCandidate>,
    /// Objects too tall to be robots (people, furniture), largest first; their pixels are out
    /// of `silhouettes` and `projections`.
    pub others: Vec<RobotCandidate>,
    /// Per camera, those pixels (row-major, ascending).
    pub other_pixels: Vec<Vec<u32>>,
    /// Per camera, its contribution.
    pub status: Vec<CameraStatus>,
    /// Per camera, its silhouette (when it had a frame).
    pub silhouettes: Vec<Option<Silhouette>>,
    /// Per used camera, which candidate each pixel shows and its initial depth.
    pub projections: Vec<Option<CandidateProjection>>,
    /// Time per stage.
    pub times: StageTimes,
}

/// One camera's share of the hull stage: its background model and the memory of its last
/// frame. Per frame-set a frame goes in and a [`CameraSegment`] comes out, then the
/// camera's own update; nothing of another camera is read. This is the unit that can run
/// beside its camera (what crosses that boundary, and its size: ARCHITECTURE.md).
#[derive(Debug, Clone)]
pub struct CameraUnit {
    /// `None`: the camera's frames are silhouettes already.
    model: Option<BackgroundModel>,
    resolution: ispace_core::Resolution,
    /// A pixel sample of the previous frame (frozen-camera test).
    previous: Option<Vec<f32>>,
    scratch: SegmentScratch,
}

/// What a [`CameraUnit`] sends for one frame-set: its silhouette (none without a usable
/// frame) and whether the hull should use it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSegment {
    /// The silhouette, when the frame could be segmented.
    pub silhouette: Option<Silhouette>,
    /// The camera's contribution.
    pub status: CameraStatus,
}

impl CameraUnit {
    /// A unit for a camera of `resolution` with its trained `model` (`None`: masks).
    pub fn new(model: Option<BackgroundModel>, resolution: ispace_core::Resolution) -> Self {
        Self { model, resolution, previous: None, scratch: SegmentScratch::default() }
    }

    /// The background model (`None` for a camera of masks).
    pub fn model(&self) -> Option<&BackgroundModel> {
        self.model.as_ref()
    }

    /// Segments one frame (`None`: the camera sent none): the silhouette, and the camera
    /// left out when its frame froze or its silhouette is degenerate.
    pub fn segment(&mut self, image: Option<&LumaImage>, chroma: Option<&ChromaImage>) -> CameraSegment {
        let missing = CameraSegment { silhouette: None, status: CameraStatus::Missing };
        let Some(image) = image else { return missing };
        let Some(model) = &self.model else {
            if image.dimensions() != (self.resolution.width, self.resolution.height) {
                return missing;
            }
            // Another segmenter's verdict is taken as it is: a mask of an empty room is
            // constant, which is not a frozen camera, and a large object is no fault.
            return CameraSegment { silhouette: Some(mask_silhouette(image)), status: CameraStatus::Used };
        };
        let Ok(silhouette) = model.segment_colour(image, chroma, &mut self.scratch) else { return missing };
        let frozen =
            self.previous.as_ref().is_some_and(|p| is_frozen(p, &frozen_sample(image.as_raw()), model.noise_sigma()));
        let implausible = !(PLAUSIBLE_GAIN.0..=PLAUSIBLE_GAIN.1).contains(&silhouette.gain);
        let status = if frozen {
            CameraStatus::Frozen
        } else if silhouette.foreground_fraction > DEGENERATE_FRACTION || implausible {
            CameraStatus::Degenerate { fraction: silhouette.foreground_fraction, gain: silhouette.gain }
        } else {
            CameraStatus::Used
        };
        CameraSegment { silhouette: Some(silhouette), status }
    }

    /// After the frame-set: the background's slow update where the camera was used, and
    /// the frame remembered for the frozen-camera test (nothing for a camera of masks).
    pub fn update(&mut self, image: Option<&LumaImage>, segment: &CameraSegment) {
        let Some(model) = &mut self.model else { return };
        if let (Some(image), Some(silhouette), CameraStatus::Used) = (image, &segment.silhouette, segment.status) {
            model.update(image, silhouette);
        }
        if let Some(image) = image {
            self.previous = Some(frozen_sample(image.as_raw()));
        }
    }
}

/// Trained state of the stage: one [`CameraUnit`] per camera and the voxel tables.
pub struct HullStage {
    units: Vec<CameraUnit>,
    /// Shared so that a frame-set's greedy loop can read them while the next one is carved.
    tables: Arc<VoxelTables>,
    /// The candidates' voxel labels, kept from frame-set to frame-set (a grid-sized buffer).
    volume: CandidateVolume,
    /// Problems met while training.
    warnings: Vec<String>,
    /// Where robots were last tracked (m): a small component there is the robot, not a piece
    /// of a person beside it.
    tracked_m: Vec<nalgebra::Point3<f64>>,
}

/// Where the silhouettes come from and what the background models learn from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingParams {
    /// The frames are silhouettes already (binary masks from another segmenter, foreground
    /// brighter than half scale): no background model; the pipeline runs on the hull alone.
    pub masks: bool,
    /// The cameras (by id) whose frames are silhouettes while the others' are images (a
    /// segmenter that runs on some cameras only): those skip the background model, and the
    /// greedy loop runs on the image cameras.
    pub mask_cameras: Vec<String>,
    /// The recording's frames up to this time (ns, inclusive) show the empty room: the models
    /// learn from them, whatever the detection would say.
    pub empty_until_ns: Option<u64>,
}

/// One camera's training frames: `(frame index, luma, colour)`.
type TrainingFrames = Vec<(usize, LumaImage, Option<ChromaImage>)>;

/// Decodes the frames `indices` of camera `c` of `source`; unreadable ones are left out
/// with a warning, not fatal.
fn decode_training_frames(
    source: &dyn FrameSource,
    c: usize,
    indices: &[usize],
    frames: &mut TrainingFrames,
    warnings: &mut Vec<String>,
) {
    for &i in indices.iter().filter(|&&i| i < source.frame_count(c)) {
        match source.frame(c, i) {
            Ok(Frame { luma, chroma }) => frames.push((i, luma, chroma)),
            Err(e) => warnings.push(format!("training frame left out: {e}")),
        }
    }
}

/// At most [`segmentation::background::MAX_TRAINING_FRAMES`] of `0..count`, spread evenly.
fn spread_indices(count: usize) -> Vec<usize> {
    let n = count.min(segmentation::background::MAX_TRAINING_FRAMES);
    (0..n).map(|k| k * count / n.max(1)).collect()
}

impl HullStage {
    /// Trains the background models of every camera on its first frames (see
    /// [`training_indices`]) and precomputes the voxel tables over the covered floor.
    pub fn train(source: &dyn FrameSource, background: &BackgroundParams, hull: HullParams) -> Result<Self, HullError> {
        Self::train_keeping_frames(source, None, &TrainingParams::default(), background, hull).map(|(stage, _)| stage)
    }

    /// Trains as `training` says ([`Self::train`] by default), or on `clip`, a separate
    /// recording of the empty room with the same cameras (ids and sizes), when there is one.
    /// Returns also the leading frames it decoded of `source` (at most
    /// [`LEADING_TRAINING_FRAMES`] per camera), which the run then need not decode again.
    ///
    /// This is the one place where training frames are chosen, for recordings and live
    /// frame-sets alike: the empty-start test, the training indices and the chroma learning.
    pub fn train_keeping_frames(
        source: &dyn FrameSource,
        clip: Option<&dyn FrameSource>,
        training: &TrainingParams,
        background: &BackgroundParams,
        hull: HullParams,
    ) -> Result<(Self, DecodedFrames), HullError> {
        let cameras = source.cameras();
        let is_mask: Vec<bool> =
            cameras.ids().iter().map(|id| training.masks || training.mask_cameras.contains(id)).collect();
        if let Some(unknown) = training.mask_cameras.iter().find(|id| !cameras.ids().contains(id)) {
            return Err(HullError::UnknownMaskCamera(unknown.clone()));
        }
        if is_mask.iter().all(|m| *m) {
            return Ok((Self::for_masks(cameras.clone(), hull)?, DecodedFrames::default()));
        }
        type Trained = (Option<BackgroundModel>, Vec<String>, TrainingFrames);
        let trained = cameras
            .ids()
            .par_iter()
            .enumerate()
            .map(|(c, id)| -> Result<Trained, HullError> {
                if is_mask[c] {
                    return Ok((None, Vec::new(), Vec::new()));
                }
                let (mut frames, mut warnings) = (Vec::new(), Vec::new());
                let known_empty = if let Some(clip) = clip {
                    decode_training_frames(clip, c, &spread_indices(clip.frame_count(c)), &mut frames, &mut warnings);
                    true
                } else if let Some(until) = training.empty_until_ns {
                    let count = (0..source.frame_count(c))
                        .take_while(|&i| source.timestamp_ns(c, i).is_some_and(|t| t <= until))
                        .count();
                    decode_training_frames(source, c, &spread_indices(count), &mut frames, &mut warnings);
                    if frames.is_empty() {
                        return Err(HullError::NoEmptyFrames { camera: id.clone(), until_ns: until });
                    }
                    true
                } else {
                    // The leading frames first: when they show the empty space they are all the
                    // training takes, and the frames spread over the sequence for a robust
                    // training (four in five of them) are never decoded.
                    let indices = training_indices(source.frame_count(c));
                    let (leading, spread) = indices.split_at(LEADING_TRAINING_FRAMES.min(indices.len()));
                    decode_training_frames(source, c, leading, &mut frames, &mut warnings);
                    let lumas: Vec<&LumaImage> = frames.iter().map(|(_, f, _)| f).collect();
                    if !shows_empty_start(&lumas, background) {
                        decode_training_frames(source, c, spread, &mut frames, &mut warnings);
                    }
                    false
                };
                if frames.is_empty() {
                    return Err(HullError::NoTrainingFrames(id.clone()));
                }
                let lumas: Vec<&LumaImage> = frames.iter().map(|(_, f, _)| f).collect();
                let trained = if known_empty {
                    BackgroundModel::train_on_empty(&lumas, background.clone())
                } else {
                    BackgroundModel::train(&lumas, background.clone())
                };
                let mut model = trained.map_err(|source| HullError::Background { camera: id.clone(), source })?;
                // Colour frames: the shadow test may also use the background's colour.
                let chroma: Vec<&ChromaImage> = frames.iter().filter_map(|(_, _, c)| c.as_ref()).collect();
                if chroma.len() == frames.len() {
                    model.learn_chroma(&chroma);
                }
                // A clip's frames are not the sequence's; of the sequence's, the leading ones
                // are handed to the run.
                let kept = if clip.is_some() {
                    Vec::new()
                } else {
                    frames.into_iter().filter(|(i, _, _)| *i < LEADING_TRAINING_FRAMES).collect()
                };
                Ok((Some(model), warnings, kept))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut models = Vec::with_capacity(trained.len());
        let (mut decoded, mut warnings) = (DecodedFrames::default(), Vec::new());
        for (c, (model, skipped, kept)) in trained.into_iter().enumerate() {
            models.push(model);
            warnings.extend(skipped);
            for (i, frame, chroma) in kept {
                decoded.insert(c, i, Frame { luma: frame, chroma });
            }
        }
        let mut stage = Self::with_camera_models(cameras.clone(), models, hull)?;
        stage.warnings.extend(warnings);
        Ok((stage, decoded))
    }

    /// A stage whose frames are silhouettes already (see [`TrainingParams::masks`]).
    pub fn for_masks(cameras: CameraArray, hull: HullParams) -> Result<Self, HullError> {
        let models = vec![None; cameras.len()];
        Self::with_camera_models(cameras, models, hull)
    }

    /// Whether every camera's frames are taken as silhouettes (no background model).
    pub fn takes_masks(&self) -> bool {
        self.units.iter().all(|u| u.model.is_none())
    }

    /// Whether camera `c`'s frames are taken as silhouettes (it has no background model).
    pub fn takes_masks_from(&self, c: usize) -> bool {
        self.units.get(c).is_some_and(|u| u.model.is_none())
    }

    /// Where the tracker last saw its robots (m), for the next frame-sets.
    pub fn set_tracked(&mut self, positions_m: Vec<nalgebra::Point3<f64>>) {
        self.tracked_m = positions_m;
    }

    /// Problems met while training (frames left out).
    pub fn training_warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Builds the stage from trained models (one per camera, in array order).
    pub fn with_models(
        cameras: CameraArray,
        models: Vec<BackgroundModel>,
        hull: HullParams,
    ) -> Result<Self, HullError> {
        Self::with_camera_models(cameras, models.into_iter().map(Some).collect(), hull)
    }

    /// [`Self::with_models`] with, per camera, its model or `None` for a camera whose frames
    /// are silhouettes.
    pub fn with_camera_models(
        cameras: CameraArray,
        models: Vec<Option<BackgroundModel>>,
        mut hull: HullParams,
    ) -> Result<Self, HullError> {
        let mut warnings = Vec::new();
        if cameras.len() < hull.min_views {
            // Fewer cameras than views asked for: carve with what there is (a large phantom
            // volume with one or two views, but still a place to start from).
            warnings.push(format!(
                "only {} camera(s): voxels need {} view(s) instead of {}",
                cameras.len(),
                cameras.len(),
                hull.min_views
            ));
            hull.min_views = cameras.len().max(1);
        }
        let min_views = hull.min_views;
        let spec = GridSpec::covering(&cameras, &hull).ok_or(HullError::NoCoverage(min_views))?;
        let tables = Arc::new(VoxelTables::new(&cameras, spec, hull));
        let mut models = models;
        models.resize_with(cameras.len(), || None);
        let units = models
            .into_iter()
            .zip(cameras.cameras())
            .map(|(model, c)| CameraUnit::new(model, c.resolution()))
            .collect();
        Ok(Self { units, tables, volume: CandidateVolume::default(), warnings, tracked_m: Vec::new() })
    }

    /// The background models, per camera (`None` for a camera whose frames are silhouettes).
    pub fn models(&self) -> impl Iterator<Item = Option<&BackgroundModel>> {
        self.units.iter().map(CameraUnit::model)
    }

    /// The per-camera units, in camera order.
    pub fn units(&self) -> &[CameraUnit] {
        &self.units
    }

    /// The voxel tables.
    pub fn tables(&self) -> &VoxelTables {
        &self.tables
    }

    /// The voxel tables, shared.
    pub fn shared_tables(&self) -> Arc<VoxelTables> {
        Arc::clone(&self.tables)
    }

    /// Processes one frame-set: silhouettes, carving, candidates, initial masks and depth.
    pub fn process(&mut self, set: &FrameSet) -> HullFrame {
        let started = Instant::now();
        let segments: Vec<CameraSegment> = self
            .units
            .par_iter_mut()
            .enumerate()
            .map(|(c, unit)| {
                let image = set.images.get(c).and_then(Option::as_ref);
                let segment = unit.segment(image, set.chroma.get(c).and_then(Option::as_ref));
                // The slow background update where the camera was used, and the frame kept
                // for the frozen-camera test: the unit's own state, for the next frame-set.
                unit.update(image, &segment);
                segment
            })
            .collect();
        let results = segments.into_iter().map(|s| (s.silhouette, s.status));
        let (silhouettes, status): (Vec<Option<Silhouette>>, Vec<CameraStatus>) = results.unzip();
        let background_done = Instant::now();

        let used: Vec<Option<&image::GrayImage>> = silhouettes
            .iter()
            .zip(&status)
            .map(|(s, st)| s.as_ref().filter(|_| *st == CameraStatus::Used).map(|s| &s.mask))
            .collect();
        let grid = self.tables.carve(&used);
        // Robots first, then what is too tall to be one (people, furniture), each group
        // largest first: the labels of the projections below follow this order.
        let params = self.tables.params();
        let mut components = grid.components(params.min_volume_m3);
        split_tracked_robots(&mut components, &self.tracked_m, self.tables.spec(), params);
        // `partition` visits the components in order, so the flags line up with them.
        let mut other = classify_others(&components, params.max_robot_height_m, &self.tracked_m).into_iter();
        let (mut candidates, others): (Vec<_>, Vec<_>) =
            components.into_iter().partition(|_| !other.next().unwrap_or(false));
        let robots = candidates.len();
        candidates.extend(others);
        let hull_done = Instant::now();

        let tables = &self.tables;
        self.volume.relabel(tables.spec(), &candidates);
        let volume = &self.volume;
        let mut projections: Vec<Option<CandidateProjection>> = used
            .par_iter()
            .enumerate()
            .map(|(c, mask)| mask.map(|m| tables.project_labelled(c, &candidates, volume, m)))
            .collect();
        let others = candidates.split_off(robots);
        // Another object's pixels are nobody's to refine: out of the robots' labels and out
        // of the silhouettes the greedy loop gets (a robot beside a person keeps its own).
        let mut other_pixels: Vec<Vec<u32>> = vec![Vec::new(); projections.len()];
        if !others.is_empty() {
            let first_other = u8::try_from(robots + 1).unwrap_or(u8::MAX);
            projections.par_iter_mut().zip(other_pixels.par_iter_mut()).for_each(|(projection, pixels)| {
                let Some(p) = projection else { return };
                for (i, (label, depth)) in p.labels.iter_mut().zip(p.depth.iter_mut()).enumerate() {
                    if *label >= first_other {
                        (*label, *depth) = (0, 0.0);
                        pixels.push(i as u32);
                    }
                }
            });
        }
        let depth_done = Instant::now();

        // Taken out of the silhouettes only now: the units' slow update must not learn them.
        let mut silhouettes = silhouettes;
        for (silhouette, pixels) in silhouettes.iter_mut().zip(&other_pixels) {
            if let (Some(s), false) = (silhouette, pixels.is_empty()) {
                let mask = &mut *s.mask;
                for &i in pixels {
                    if let Some(v) = mask.get_mut(i as usize) {
                        *v = 0;
                    }
                }
            }
        }
        let cleanup_time = depth_done.elapsed();
        HullFrame {
            timestamp_ns: set.timestamp_ns,
            candidates,
            others,
            other_pixels,
            status,
            silhouettes,
            projections,
            times: StageTimes {
                background: background_done - started + cleanup_time,
                hull: hull_done - background_done,
                depth: depth_done - hull_done,
            },
        }
    }
}

/// A candidate of the given voxels: centroid, bounding box and volume.
pub(crate) fn candidate_of(voxels: Vec<u32>, spec: &visualhull::GridSpec) -> RobotCandidate {
    let half = nalgebra::Vector3::repeat(0.5 * spec.cell_m);
    let (mut lo, mut hi, mut sum) = (
        nalgebra::Point3::from(nalgebra::Vector3::repeat(f64::INFINITY)),
        nalgebra::Point3::from(nalgebra::Vector3::repeat(f64::NEG_INFINITY)),
        nalgebra::Vector3::zeros(),
    );
    for &id in &voxels {
        let c = spec.centre(id);
        lo = lo.inf(&(c - half));
        hi = hi.sup(&(c + half));
        sum += c.coords;
    }
    RobotCandidate {
        centroid_m: nalgebra::Point3::from(sum / voxels.len().max(1) as f64),
        bbox_min_m: lo,
        bbox_max_m: hi,
        volume_m3: voxels.len() as f64 * spec.cell_m.powi(3),
        voxels,
    }
}

/// Horizontal gap (m) within which a small component beside another object is taken for a
/// piece of it (a person's hand, a foot whose leg the hull lost).
const FRAGMENT_GAP_M: f64 = 0.2;

/// A component beside another object is a piece of it when its volume is below this share of
/// the object's: a robot beside a person keeps its whole hull (occlusion by foreground does
/// not carve), so it stays far above.
const FRAGMENT_SHARE: f64 = 0.25;

/// A component this close (m, horizontally) to a tracked robot is that robot, beside a
/// person or not.
const TRACKED_GATE_M: f64 = 0.3;

/// Horizontal reach (m) of a robot around its tracked centre when it is cut out of a taller
/// component: a Pioneer's half diagonal (0.29 m) and a margin.
const ROBOT_SPLIT_RADIUS_M: f64 = 0.35;

/// A tracked robot whose hull has merged with a person's (standing beside it in some
/// cameras' view) is cut back out: the tall component's voxels within
/// [`ROBOT_SPLIT_RADIUS_M`] of the track and below the robot height become the robot's
/// candidate, the rest stays the person's.
fn split_tracked_robots(
    candidates: &mut Vec<RobotCandidate>,
    tracked_m: &[nalgebra::Point3<f64>],
    spec: &visualhull::GridSpec,
    params: &HullParams,
) {
    let min_voxels = (params.min_volume_m3 / spec.cell_m.powi(3)).ceil() as usize;
    let mut extra = Vec::new();
    for candidate in candidates.iter_mut() {
        if candidate.bbox_max_m.z <= params.max_robot_height_m {
            continue;
        }
        for p in tracked_m {
            let inside = p.x >= candidate.bbox_min_m.x
                && p.x <= candidate.bbox_max_m.x
                && p.y >= candidate.bbox_min_m.y
                && p.y <= candidate.bbox_max_m.y;
            if !inside {
                continue;
            }
            // A voxel's top, not its centre, must stay under the robot height.
            let top = params.max_robot_height_m - 0.5 * spec.cell_m;
            let (robot, rest): (Vec<u32>, Vec<u32>) = candidate.voxels.iter().partition(|&&id| {
                let c = spec.centre(id);
                c.z <= top && (c.x - p.x).hypot(c.y - p.y) <= ROBOT_SPLIT_RADIUS_M
            });
            if robot.len() < min_voxels || rest.len() < min_voxels {
                continue;
            }
            extra.push(candidate_of(robot, spec));
            *candidate = candidate_of(rest, spec);
        }
    }
    candidates.extend(extra);
}

/// Which candidates are no robots: those whose top is above `max_robot_height_m`, and the
/// small pieces beside them that are not where a robot is tracked (`tracked_m`).
fn classify_others(
    candidates: &[RobotCandidate],
    max_robot_height_m: f64,
    tracked_m: &[nalgebra::Point3<f64>],
) -> Vec<bool> {
    let tall: Vec<bool> = candidates.iter().map(|c| c.bbox_max_m.z > max_robot_height_m).collect();
    let gap = |a: &RobotCandidate, b: &RobotCandidate| {
        let dx = (a.bbox_min_m.x - b.bbox_max_m.x).max(b.bbox_min_m.x - a.bbox_max_m.x).max(0.0);
        let dy = (a.bbox_min_m.y - b.bbox_max_m.y).max(b.bbox_min_m.y - a.bbox_max_m.y).max(0.0);
        dx.hypot(dy)
    };
    candidates
        .iter()
        .zip(&tall)
        .map(|(c, &is_tall)| {
            let tracked =
                tracked_m.iter().any(|p| (p.x - c.centroid_m.x).hypot(p.y - c.centroid_m.y) <= TRACKED_GATE_M);
            is_tall
                || !tracked
                    && candidates.iter().zip(&tall).any(|(o, &o_tall)| {
                        o_tall && gap(c, o) <= FRAGMENT_GAP_M && c.volume_m3 < FRAGMENT_SHARE * o.volume_m3
                    })
        })
        .collect()
}

/// A silhouette from a mask frame: foreground where brighter than half scale.
fn mask_silhouette(image: &LumaImage) -> Silhouette {
    let mask = image::GrayImage::from_fn(image.width(), image.height(), |x, y| {
        image::Luma([if image.get_pixel(x, y).0[0] > 0.5 { 255 } else { 0 }])
    });
    let foreground = mask.as_raw().iter().filter(|v| **v != 0).count();
    Silhouette {
        foreground_fraction: foreground as f32 / mask.as_raw().len().max(1) as f32,
        mask,
        gain: 1.0,
        shadow_pixels: 0,
        shadows: Vec::new(),
        unexplained: Vec::new(),
    }
}

//! The initialisation stage of the pipeline: background models -> silhouettes -> visual hull
//! -> robot candidates -> initial masks and depth, per frame-set (`ispace hull`).
//!
//! Cameras are independent until the carving, so segmentation runs per camera in parallel.
//! A camera whose silhouette is degenerate (nearly all foreground, or an implausible light
//! gain: covered, blinded, lights off) or whose frame is frozen is left out of the carving
//! for that frame-set, so one bad camera cannot empty the grid.

use crate::sequence::{DecodedFrames, FrameSet, LumaImage, Sequence, SequenceError};
use rayon::prelude::*;
use segmentation::background::{
    ChromaImage, LEADING_TRAINING_FRAMES, frozen_sample, is_frozen, shows_empty_start, training_indices,
};
use segmentation::{BackgroundModel, BackgroundParams, SegmentScratch, Silhouette};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use visualhull::CameraArray;
use visualhull::hull::{CandidateProjection, CandidateVolume, GridSpec, HullParams, RobotCandidate, VoxelTables};

/// Foreground fraction above which a silhouette is degenerate.
pub const DEGENERATE_FRACTION: f32 = 0.5;

/// Light gains outside this range mean the camera no longer sees the trained scene.
pub const PLAUSIBLE_GAIN: (f32, f32) = (0.25, 4.0);

/// Why the hull stage cannot start.
#[derive(Debug, Error)]
pub enum HullError {
    /// Reading the sequence failed.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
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
    /// The empty-room clip cannot serve this sequence.
    #[error("background clip {path}: {reason}")]
    BackgroundClip {
        /// The clip's folder.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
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

/// Trained state of the stage: one background model per camera and the voxel tables.
pub struct HullStage {
    models: Vec<BackgroundModel>,
    scratch: Vec<SegmentScratch>,
    /// Shared so that a frame-set's greedy loop can read them while the next one is carved.
    tables: Arc<VoxelTables>,
    /// The candidates' voxel labels, kept from frame-set to frame-set (a grid-sized buffer).
    volume: CandidateVolume,
    /// Per camera, a pixel sample of its previous frame (frozen-camera test).
    previous: Vec<Option<Vec<f32>>>,
    /// Problems met while training.
    warnings: Vec<String>,
    /// The frames are silhouettes: no models (see [`TrainingParams::masks`]).
    masks: bool,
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
    /// The recording's frames up to this time (ns, inclusive) show the empty room: the models
    /// learn from them, whatever the detection would say.
    pub empty_until_ns: Option<u64>,
    /// A separate recording of the empty room (an ASL folder holding every camera of the
    /// sequence, same ids and sizes): the models learn from it.
    pub background_clip: Option<std::path::PathBuf>,
}

/// One camera's training frames: `(frame index, luma, colour)`.
type TrainingFrames = Vec<(usize, LumaImage, Option<ChromaImage>)>;

/// Decodes the frames `indices` of camera `c` of `sequence`; unreadable ones are left out
/// with a warning, not fatal.
fn decode_training_frames(
    sequence: &Sequence,
    c: usize,
    indices: &[usize],
    frames: &mut TrainingFrames,
    warnings: &mut Vec<String>,
) {
    let Some(stream) = sequence.streams().get(c) else { return };
    for &i in indices {
        let Some(frame) = stream.frames.get(i) else { continue };
        match sequence.load_colour(c, frame) {
            Ok((luma, chroma)) => frames.push((i, luma, chroma)),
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
    pub fn train(sequence: &Sequence, background: &BackgroundParams, hull: HullParams) -> Result<Self, HullError> {
        Self::train_keeping_frames(sequence, &TrainingParams::default(), background, hull).map(|(stage, _)| stage)
    }

    /// Trains as `training` says ([`Self::train`] by default), returning also the leading
    /// frames it decoded (at most [`LEADING_TRAINING_FRAMES`] per camera), which the run then
    /// need not decode again.
    pub fn train_keeping_frames(
        sequence: &Sequence,
        training: &TrainingParams,
        background: &BackgroundParams,
        hull: HullParams,
    ) -> Result<(Self, DecodedFrames), HullError> {
        if training.masks {
            return Ok((Self::for_masks(sequence.cameras().clone(), hull)?, DecodedFrames::default()));
        }
        let clip = training
            .background_clip
            .as_deref()
            .map(|path| -> Result<Sequence, HullError> {
                let clip = Sequence::open(path)?;
                let clip = clip
                    .with_cameras(sequence.cameras().ids())
                    .map_err(|e| HullError::BackgroundClip { path: path.to_owned(), reason: e.to_string() })?;
                for (id, (ours, theirs)) in sequence
                    .cameras()
                    .ids()
                    .iter()
                    .zip(sequence.cameras().cameras().iter().zip(clip.cameras().cameras()))
                {
                    if ours.resolution() != theirs.resolution() {
                        return Err(HullError::BackgroundClip {
                            path: path.to_owned(),
                            reason: format!(
                                "camera {id} is {}x{} there, {}x{} in the sequence",
                                theirs.resolution().width,
                                theirs.resolution().height,
                                ours.resolution().width,
                                ours.resolution().height
                            ),
                        });
                    }
                }
                Ok(clip)
            })
            .transpose()?;
        type Trained = (BackgroundModel, Vec<String>, TrainingFrames);
        let trained = sequence
            .streams()
            .par_iter()
            .enumerate()
            .map(|(c, stream)| -> Result<Trained, HullError> {
                let (mut frames, mut warnings) = (Vec::new(), Vec::new());
                let known_empty = if let Some(clip) = &clip {
                    let count = clip.streams().get(c).map_or(0, |s| s.frames.len());
                    decode_training_frames(clip, c, &spread_indices(count), &mut frames, &mut warnings);
                    true
                } else if let Some(until) = training.empty_until_ns {
                    let count = stream.frames.iter().take_while(|f| f.timestamp_ns <= until).count();
                    decode_training_frames(sequence, c, &spread_indices(count), &mut frames, &mut warnings);
                    if frames.is_empty() {
                        return Err(HullError::NoEmptyFrames { camera: stream.id.clone(), until_ns: until });
                    }
                    true
                } else {
                    // The leading frames first: when they show the empty space they are all the
                    // training takes, and the frames spread over the sequence for a robust
                    // training (four in five of them) are never decoded.
                    let indices = training_indices(stream.frames.len());
                    let (leading, spread) = indices.split_at(LEADING_TRAINING_FRAMES.min(indices.len()));
                    decode_training_frames(sequence, c, leading, &mut frames, &mut warnings);
                    let lumas: Vec<&LumaImage> = frames.iter().map(|(_, f, _)| f).collect();
                    if !shows_empty_start(&lumas, background) {
                        decode_training_frames(sequence, c, spread, &mut frames, &mut warnings);
                    }
                    false
                };
                if frames.is_empty() {
                    return Err(HullError::NoTrainingFrames(stream.id.clone()));
                }
                let lumas: Vec<&LumaImage> = frames.iter().map(|(_, f, _)| f).collect();
                let trained = if known_empty {
                    BackgroundModel::train_on_empty(&lumas, background.clone())
                } else {
                    BackgroundModel::train(&lumas, background.clone())
                };
                let mut model =
                    trained.map_err(|source| HullError::Background { camera: stream.id.clone(), source })?;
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
                Ok((model, warnings, kept))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut models = Vec::with_capacity(trained.len());
        let (mut decoded, mut warnings) = (DecodedFrames::default(), Vec::new());
        for (c, (model, skipped, kept)) in trained.into_iter().enumerate() {
            models.push(model);
            warnings.extend(skipped);
            for (i, frame, chroma) in kept {
                decoded.insert(c, i, frame, chroma);
            }
        }
        let mut stage = Self::with_models(sequence.cameras().clone(), models, hull)?;
        stage.warnings.extend(warnings);
        Ok((stage, decoded))
    }

    /// A stage whose frames are silhouettes already (see [`TrainingParams::masks`]).
    pub fn for_masks(cameras: CameraArray, hull: HullParams) -> Result<Self, HullError> {
        let mut stage = Self::with_models(cameras, Vec::new(), hull)?;
        stage.masks = true;
        Ok(stage)
    }

    /// Whether the frames are taken as silhouettes (no background model).
    pub fn takes_masks(&self) -> bool {
        self.masks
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
        let previous = vec![None; cameras.len()];
        let scratch = vec![SegmentScratch::default(); cameras.len()];
        Ok(Self {
            models,
            scratch,
            tables,
            volume: CandidateVolume::default(),
            previous,
            warnings,
            masks: false,
            tracked_m: Vec::new(),
        })
    }

    /// The background models, per camera.
    pub fn models(&self) -> &[BackgroundModel] {
        &self.models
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
        let (models, tables, masks) = (&self.models, &self.tables, self.masks);
        let results: Vec<(Option<Silhouette>, CameraStatus)> = set
            .images
            .par_iter()
            .enumerate()
            .zip(self.previous.par_iter())
            .zip(self.scratch.par_iter_mut())
            .map(|(((c, image), previous), scratch)| {
                let Some(image) = image else { return (None, CameraStatus::Missing) };
                if masks {
                    let size = tables.cameras().cameras().get(c).map(|camera| camera.resolution());
                    if size.is_none_or(|r| image.dimensions() != (r.width, r.height)) {
                        return (None, CameraStatus::Missing);
                    }
                    // Another segmenter's verdict is taken as it is: a mask of an empty room is
                    // constant, which is not a frozen camera, and a large object is no fault.
                    return (Some(mask_silhouette(image)), CameraStatus::Used);
                }
                let Some(model) = models.get(c) else { return (None, CameraStatus::Missing) };
                let chroma = set.chroma.get(c).and_then(Option::as_ref);
                let Ok(silhouette) = model.segment_colour(image, chroma, scratch) else {
                    return (None, CameraStatus::Missing);
                };
                let frozen = previous
                    .as_ref()
                    .is_some_and(|p| is_frozen(p, &frozen_sample(image.as_raw()), model.noise_sigma()));
                let implausible = !(PLAUSIBLE_GAIN.0..=PLAUSIBLE_GAIN.1).contains(&silhouette.gain);
                let status = if frozen {
                    CameraStatus::Frozen
                } else if silhouette.foreground_fraction > DEGENERATE_FRACTION || implausible {
                    CameraStatus::Degenerate { fraction: silhouette.foreground_fraction, gain: silhouette.gain }
                } else {
                    CameraStatus::Used
                };
                (Some(silhouette), status)
            })
            .collect();
        let (silhouettes, status): (Vec<Option<Silhouette>>, Vec<CameraStatus>) = results.into_iter().unzip();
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

        // Slow background update on the cameras that were used, and the frames remembered
        // for the frozen-camera test: part of the background model's cost (none for masks:
        // no models, so the zip below is empty).
        self.models
            .par_iter_mut()
            .zip(self.previous.par_iter_mut())
            .zip(set.images.par_iter())
            .zip(silhouettes.par_iter().zip(status.par_iter()))
            .for_each(|(((model, previous), image), (silhouette, st))| {
                if let (Some(image), Some(silhouette), CameraStatus::Used) = (image, silhouette, st) {
                    model.update(image, silhouette);
                }
                if let Some(image) = image {
                    *previous = Some(frozen_sample(image.as_raw()));
                }
            });
        // Taken out of the silhouettes only now: the slow update above must not learn them.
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
        let update_time = depth_done.elapsed();
        HullFrame {
            timestamp_ns: set.timestamp_ns,
            candidates,
            others,
            other_pixels,
            status,
            silhouettes,
            projections,
            times: StageTimes {
                background: background_done - started + update_time,
                hull: hull_done - background_done,
                depth: depth_done - hull_done,
            },
        }
    }
}

/// A candidate of the given voxels: centroid, bounding box and volume.
pub(crate) fn candidate_of(voxels: Vec<u32>, spec: &visualhull::hull::GridSpec) -> RobotCandidate {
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
    spec: &visualhull::hull::GridSpec,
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

/// A candidate as written to `hull.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CandidateJson {
    /// Centroid of the component (m).
    pub centroid: [f64; 3],
    /// Minimum corner of its bounding box (m).
    pub bbox_min: [f64; 3],
    /// Maximum corner (m).
    pub bbox_max: [f64; 3],
    /// Occupied volume (m³).
    pub volume_m3: f64,
}

impl CandidateJson {
    /// The JSON form of a candidate.
    pub fn of(c: &RobotCandidate) -> Self {
        Self {
            centroid: c.centroid_m.coords.into(),
            bbox_min: c.bbox_min_m.coords.into(),
            bbox_max: c.bbox_max_m.coords.into(),
            volume_m3: c.volume_m3,
        }
    }
}

/// One frame-set in `hull.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HullFrameJson {
    /// The frame-set's time (ns).
    pub timestamp_ns: u64,
    /// Robot candidates, largest first.
    pub candidates: Vec<CandidateJson>,
    /// Cameras left out of the carving (degenerate or frozen), by id.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub excluded_cameras: Vec<String>,
    /// Objects too tall to be robots (`kind: other`: people, furniture).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub others: Vec<CandidateJson>,
}

/// The whole of `hull.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HullJson {
    /// Per frame-set, in time order.
    pub frames: Vec<HullFrameJson>,
}

impl HullFrame {
    /// The JSON form of this frame-set.
    pub fn to_json(&self, cameras: &CameraArray) -> HullFrameJson {
        HullFrameJson {
            timestamp_ns: self.timestamp_ns,
            candidates: self.candidates.iter().map(CandidateJson::of).collect(),
            others: self.others.iter().map(CandidateJson::of).collect(),
            excluded_cameras: self
                .status
                .iter()
                .zip(cameras.ids())
                .filter(|(s, _)| matches!(s, CameraStatus::Degenerate { .. } | CameraStatus::Frozen))
                .map(|(_, id)| id.clone())
                .collect(),
        }
    }

    /// Writes, per camera, the silhouette, the candidate labels and the initial depth as
    /// 8-bit PNGs for a person to look at: `<dir>/<camera>/<timestamp>_{silhouette,candidates,depth}.png`.
    pub fn write_debug(&self, dir: &std::path::Path, cameras: &CameraArray) -> Result<(), SequenceError> {
        use crate::sequence::{FrameFormat, encode_image};
        for (c, id) in cameras.ids().iter().enumerate() {
            let folder = dir.join(id);
            std::fs::create_dir_all(&folder).map_err(SequenceError::io(&folder))?;
            let ts = self.timestamp_ns;
            if let Some(s) = &self.silhouettes[c] {
                encode_image(&folder.join(format!("{ts}_silhouette.png")), &s.mask, FrameFormat::Png)?;
            }
            if let Some(p) = &self.projections[c] {
                encode_image(
                    &folder.join(format!("{ts}_candidates.png")),
                    &labels_picture(&p.labels),
                    FrameFormat::Png,
                )?;
                encode_image(&folder.join(format!("{ts}_depth.png")), &depth_picture(&p.depth), FrameFormat::Png)?;
            }
        }
        Ok(())
    }
}

/// Region labels in colour for a person to look at (black: background).
pub(crate) fn labels_picture(labels: &image::GrayImage) -> image::RgbImage {
    const PALETTE: [[u8; 3]; 6] =
        [[230, 60, 50], [60, 120, 230], [60, 200, 90], [230, 190, 40], [180, 70, 200], [40, 200, 200]];
    image::RgbImage::from_fn(labels.width(), labels.height(), |x, y| match labels.get_pixel(x, y).0[0] {
        0 => image::Rgb([0, 0, 0]),
        l => image::Rgb(PALETTE[(usize::from(l) - 1) % PALETTE.len()]),
    })
}

/// A depth map as grey levels: near is bright, 0 where there is no depth.
pub(crate) fn depth_picture(depth: &visualhull::hull::DepthMap) -> image::GrayImage {
    let values = depth.as_raw().iter().filter(|d| **d > 0.0);
    let (lo, hi) = values.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| (lo.min(*d), hi.max(*d)));
    image::GrayImage::from_fn(depth.width(), depth.height(), |x, y| {
        let d = depth.get_pixel(x, y).0[0];
        image::Luma([if d > 0.0 { (255.0 - 200.0 * (d - lo) / (hi - lo).max(1e-3)) as u8 } else { 0 }])
    })
}

/// Everything a run over a sequence produced, for the command line and the benchmarks.
pub struct HullRun {
    /// Per frame-set output.
    pub frames: Vec<HullFrameJson>,
    /// Position scores, when the sequence has ground truth.
    pub scores: Option<crate::evaluate::PositionScores>,
    /// Depth-initialisation errors inside the true masks (m), when the sequence is a fixture.
    pub depth_errors: crate::evaluate::ErrorHistogram,
    /// Silhouette pixel counts against the true masks (true positives, false positives,
    /// false negatives) over frame-sets with robots, when the sequence is a fixture.
    pub silhouette_counts: [usize; 3],
    /// Decode time and stage times per frame-set.
    pub times: Vec<(Duration, StageTimes)>,
    /// Training and table set-up time.
    pub setup: Duration,
    /// Decoding and processing of all frame-sets (no scoring, no debug output).
    pub processing: Duration,
    /// How each camera's background was trained.
    pub training: Vec<segmentation::TrainingMode>,
    /// Human-readable warnings (cameras left out and back in).
    pub warnings: Vec<String>,
    /// The voxel grid, for people: bounds, size and table memory.
    pub grid: Option<String>,
    /// On a fixture, the depth errors of the hull of the true masks (see
    /// [`true_mask_hull_depth_errors`]).
    pub depth_floor_errors: crate::evaluate::ErrorHistogram,
}

impl HullRun {
    /// Silhouette F-measure against the true masks, when there were any.
    pub fn silhouette_f_measure(&self) -> Option<f64> {
        let [tp, fp, fneg] = self.silhouette_counts.map(|c| c as f64);
        (tp + fp + fneg > 0.0).then(|| 2.0 * tp / (2.0 * tp + fp + fneg))
    }
}

/// Runs the hull stage over a whole sequence. `progress` is called after every frame-set.
/// Like [`crate::locate::run_locate`], as one task on rayon's pool.
pub fn run_hull(
    sequence: &Sequence,
    training: &TrainingParams,
    hull: &HullParams,
    debug_dir: Option<&std::path::Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<HullRun, HullError> {
    rayon::scope(|_| hull_sequence(sequence, training, hull, debug_dir, progress))
}

fn hull_sequence(
    sequence: &Sequence,
    training: &TrainingParams,
    hull: &HullParams,
    debug_dir: Option<&std::path::Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<HullRun, HullError> {
    let setup_started = Instant::now();
    let (mut stage, mut decoded) =
        HullStage::train_keeping_frames(sequence, training, &BackgroundParams::default(), hull.clone())?;
    let setup = setup_started.elapsed();
    let spec = stage.tables().spec();
    let dims = spec.dims();
    let grid = Some(format!(
        "{}x{}x{} voxels of {:.0} mm from ({:.2}, {:.2}, {:.2}) m, tables {:.0} MB",
        dims[0],
        dims[1],
        dims[2],
        spec.cell_m * 1e3,
        spec.origin_m.x,
        spec.origin_m.y,
        spec.origin_m.z,
        stage.tables().memory_bytes() as f64 / 1e6
    ));
    let truth = sequence.ground_truth()?;
    let fixture_truth = crate::fixture::truth_dir(sequence.root()).is_dir();
    let cameras = sequence.cameras().clone();
    let mut scores = truth.as_ref().map(|_| crate::evaluate::PositionScores::default());
    let mut depth_errors = crate::evaluate::ErrorHistogram::default();
    let mut silhouette_counts = [0usize; 3];
    let mut processing = Duration::ZERO;
    let mut frames = Vec::new();
    let mut times = Vec::new();
    let mut warnings = stage.training_warnings().to_vec();
    let mut last_status = vec![CameraStatus::Used; cameras.len()];
    for (k, index) in sequence.frame_sets().iter().enumerate() {
        let decode_started = Instant::now();
        let (set, unreadable) = sequence.load_frame_set_reusing(index, &mut decoded);
        let decode = decode_started.elapsed();
        for error in unreadable {
            warnings.push(format!("t={} ns: frame left out: {error}", index.timestamp_ns));
        }
        let frame = stage.process(&set);
        processing += decode_started.elapsed();
        for (c, status) in frame.status.iter().enumerate() {
            let was_out = matches!(last_status[c], CameraStatus::Degenerate { .. } | CameraStatus::Frozen);
            let is_out = matches!(status, CameraStatus::Degenerate { .. } | CameraStatus::Frozen);
            if is_out != was_out {
                let id = &cameras.ids()[c];
                warnings.push(match status {
                    CameraStatus::Degenerate { fraction, gain } => format!(
                        "t={} ns: camera {id} left out: {:.0} % foreground, light gain {gain:.2}",
                        frame.timestamp_ns,
                        fraction * 100.0
                    ),
                    CameraStatus::Frozen => format!("t={} ns: camera {id} left out: frame frozen", frame.timestamp_ns),
                    _ => format!("t={} ns: camera {id} back in use", frame.timestamp_ns),
                });
            }
            if *status != CameraStatus::Missing {
                last_status[c] = *status;
            }
        }
        if let (Some(scores), Some(truth)) = (scores.as_mut(), truth.as_ref()) {
            let rows: Vec<_> = truth
                .iter()
                .filter(|r| r.timestamp_ns.abs_diff(frame.timestamp_ns) <= sequence.default_tolerance_ns())
                .copied()
                .collect();
            let estimates: Vec<_> = frame.candidates.iter().map(|c| c.centroid_m).collect();
            scores.add(&estimates, &rows);
        }
        if fixture_truth {
            for (c, projection) in frame.projections.iter().enumerate() {
                let (Some(projection), Some(i)) = (projection, index.frames[c]) else { continue };
                let id = &cameras.ids()[c];
                let ts = sequence.streams()[c].frames[i].timestamp_ns;
                let (Ok(mask), Ok(depth)) = (
                    crate::fixture::read_truth_mask(&crate::fixture::truth_mask_path(sequence.root(), id, ts)),
                    crate::fixture::read_truth_depth(&crate::fixture::truth_depth_path(sequence.root(), id, ts)),
                ) else {
                    continue;
                };
                depth_errors.add_depth_errors(projection.depth.as_raw(), depth.as_raw(), mask.as_raw());
                if let Some(silhouette) = &frame.silhouettes[c]
                    && mask.as_raw().iter().any(|m| *m != 0)
                {
                    for (found, truth) in silhouette.mask.as_raw().iter().zip(mask.as_raw()) {
                        match (*found != 0, *truth != 0) {
                            (true, true) => silhouette_counts[0] += 1,
                            (true, false) => silhouette_counts[1] += 1,
                            (false, true) => silhouette_counts[2] += 1,
                            _ => {}
                        }
                    }
                }
            }
        }
        if let Some(dir) = debug_dir {
            frame.write_debug(dir, &cameras)?;
        }
        frames.push(frame.to_json(&cameras));
        times.push((decode, frame.times));
        progress(k + 1);
    }
    let training = stage.models().iter().map(BackgroundModel::training).collect();
    // Every third frame-set is plenty for a median.
    let depth_floor_errors = if fixture_truth {
        true_mask_hull_depth_errors(sequence, stage.tables(), 3)?
    } else {
        crate::evaluate::ErrorHistogram::default()
    };
    Ok(HullRun {
        frames,
        scores,
        depth_errors,
        silhouette_counts,
        times,
        setup,
        processing,
        training,
        warnings,
        grid,
        depth_floor_errors,
    })
}

/// The floor of the depth initialisation on a fixture: depth errors (m) of the visual hull
/// carved from the *true* masks (perfect silhouettes) with the same tables, on every
/// `step`-th frame-set. What the pipeline reaches beyond this is silhouette error; this
/// itself is the phantom volume of the cameras' hull.
pub fn true_mask_hull_depth_errors(
    sequence: &Sequence,
    tables: &VoxelTables,
    step: usize,
) -> Result<crate::evaluate::ErrorHistogram, SequenceError> {
    use crate::fixture::{read_truth_depth, read_truth_mask, truth_depth_path, truth_mask_path};
    let root = sequence.root();
    let ids = sequence.cameras().ids();
    let mut errors = crate::evaluate::ErrorHistogram::default();
    for set in sequence.frame_sets().iter().step_by(step.max(1)) {
        let masks = ids
            .iter()
            .map(|id| {
                read_truth_mask(&truth_mask_path(root, id, set.timestamp_ns)).map(|m| {
                    image::GrayImage::from_fn(m.width(), m.height(), |x, y| {
                        image::Luma([if m.get_pixel(x, y).0[0] != 0 { 255 } else { 0 }])
                    })
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if masks.iter().all(|m| m.as_raw().iter().all(|v| *v == 0)) {
            continue;
        }
        let grid = tables.carve(&masks.iter().map(Some).collect::<Vec<_>>());
        let candidates = grid.components(tables.params().min_volume_m3);
        for (c, id) in ids.iter().enumerate() {
            let projection = tables.project_candidates(c, &candidates, &masks[c]);
            let truth = read_truth_depth(&truth_depth_path(root, id, set.timestamp_ns))?;
            errors.add_depth_errors(projection.depth.as_raw(), truth.as_raw(), masks[c].as_raw());
        }
    }
    Ok(errors)
}

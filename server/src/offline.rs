//! The offline driver of `ispace hull` and `ispace locate` (and of posted jobs): a recording
//! from disk through the pipeline. One loop for both commands: decode each frame-set (frames
//! that cannot be read are left out with a warning), push it, report cameras left out and
//! back in, score against the ground truth, write the debug pictures.
//!
//! The pipeline itself never sees a file: the recording is an `ispace_core::FrameSource`,
//! and everything that reads or writes files (the ground truth, a fixture's true masks, the
//! debug PNGs, the empty-room clip) is here.

use formats::json::{CandidateJson, HullFrameJson, OtherJson, RobotJson, TrajectoryFrameJson, TrajectoryJson};
use formats::truth::{read_truth_depth, read_truth_mask, truth_depth_path, truth_dir, truth_mask_path};
use formats::{FrameFormat, GroundTruthRow, Sequence, SequenceError, encode_image};
use ispace_core::{CameraArray, DecodedFrames, FrameSet, FrameSetIndex, FrameSource, decode_frame_set};
use pipeline::hull::{CameraStatus, HullError, HullFrame, HullStage, StageTimes, TrainingParams};
use pipeline::locate::{LocateParams, LocateTimes, LocatedFrame, Locator, OtherObject, backfill_first_frames};
use pipeline::track::TrackState;
use segmentation::greedy::CameraState;
use segmentation::{BackgroundModel, BackgroundParams};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use visualhull::{HullParams, RobotCandidate, VoxelTables};

/// Why an offline run stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The pipeline could not start.
    #[error(transparent)]
    Hull(#[from] HullError),
    /// Reading the recording's side files or writing the debug pictures failed.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    /// The empty-room clip cannot serve this sequence.
    #[error("background clip {path}: {reason}")]
    BackgroundClip {
        /// The clip's folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// A recording to run: the sequence and, when the background is to be learnt from a separate
/// recording of the empty room (`--background`), that clip, restricted to the sequence's
/// cameras.
pub struct Recording {
    /// The sequence.
    pub sequence: Sequence,
    /// The empty-room clip, same cameras (ids and sizes).
    pub clip: Option<Sequence>,
}

impl Recording {
    /// The sequence alone.
    pub fn new(sequence: Sequence) -> Self {
        Self { sequence, clip: None }
    }

    /// The sequence with the empty-room clip at `clip` (when given), which must hold every
    /// camera of the sequence at the same size.
    pub fn with_clip(sequence: Sequence, clip: Option<&Path>) -> Result<Self, RunError> {
        let Some(path) = clip else { return Ok(Self::new(sequence)) };
        let bad = |reason: String| RunError::BackgroundClip { path: path.to_owned(), reason };
        let clip = Sequence::open(path)?.with_cameras(sequence.cameras().ids()).map_err(|e| bad(e.to_string()))?;
        for (id, (ours, theirs)) in
            sequence.cameras().ids().iter().zip(sequence.cameras().cameras().iter().zip(clip.cameras().cameras()))
        {
            if ours.resolution() != theirs.resolution() {
                return Err(bad(format!(
                    "camera {id} is {}x{} there, {}x{} in the sequence",
                    theirs.resolution().width,
                    theirs.resolution().height,
                    ours.resolution().width,
                    ours.resolution().height
                )));
            }
        }
        Ok(Self { sequence, clip: Some(clip) })
    }

    fn clip(&self) -> Option<&dyn FrameSource> {
        self.clip.as_ref().map(|c| c as &dyn FrameSource)
    }

    /// `training` with the cameras whose `sensor.yaml` says `input: masks` among the mask
    /// cameras.
    fn training(&self, training: &TrainingParams) -> TrainingParams {
        let mut training = training.clone();
        for stream in self.sequence.streams().iter().filter(|s| s.sensor.masks) {
            if !training.mask_cameras.contains(&stream.id) {
                training.mask_cameras.push(stream.id.clone());
            }
        }
        training
    }
}

impl From<Sequence> for Recording {
    fn from(sequence: Sequence) -> Self {
        Self::new(sequence)
    }
}

/// The frame-set loop both commands share: what they learn of each frame-set besides their
/// own result.
struct Driver<'a> {
    sequence: &'a Sequence,
    truth: Option<Vec<GroundTruthRow>>,
    tolerance_ns: u64,
    warnings: Vec<String>,
    last_status: Vec<CameraStatus>,
}

impl<'a> Driver<'a> {
    fn new(sequence: &'a Sequence, training_warnings: &[String]) -> Result<Self, RunError> {
        Ok(Self {
            sequence,
            truth: sequence.ground_truth()?,
            tolerance_ns: sequence.default_tolerance_ns(),
            warnings: training_warnings.to_vec(),
            last_status: vec![CameraStatus::Used; sequence.cameras().len()],
        })
    }

    /// Decodes a frame-set, keeping a warning for each frame left out.
    fn decode(&self, index: &FrameSetIndex, decoded: &mut DecodedFrames) -> (FrameSet, Vec<String>) {
        let (set, errors) = decode_frame_set(self.sequence, index, decoded);
        let warnings = errors.iter().map(|e| format!("t={} ns: frame left out: {e}", index.timestamp_ns)).collect();
        (set, warnings)
    }

    /// A warning when a camera is left out of the carving or comes back.
    fn camera_status(&mut self, timestamp_ns: u64, status: &[CameraStatus]) {
        for (c, status) in status.iter().enumerate() {
            let Some(last) = self.last_status.get_mut(c) else { continue };
            let was_out = matches!(last, CameraStatus::Degenerate { .. } | CameraStatus::Frozen);
            let is_out = matches!(status, CameraStatus::Degenerate { .. } | CameraStatus::Frozen);
            if is_out != was_out {
                let id = &self.sequence.cameras().ids()[c];
                self.warnings.push(match status {
                    CameraStatus::Degenerate { fraction, gain } => format!(
                        "t={timestamp_ns} ns: camera {id} left out: {:.0} % foreground, light gain {gain:.2}",
                        fraction * 100.0
                    ),
                    CameraStatus::Frozen => format!("t={timestamp_ns} ns: camera {id} left out: frame frozen"),
                    _ => format!("t={timestamp_ns} ns: camera {id} back in use"),
                });
            }
            if *status != CameraStatus::Missing {
                *last = *status;
            }
        }
    }

    /// The ground-truth rows of the frame-set at `timestamp_ns`, when there is ground truth.
    fn truth_at(&self, timestamp_ns: u64) -> Option<Vec<GroundTruthRow>> {
        let truth = self.truth.as_ref()?;
        Some(truth.iter().filter(|r| r.timestamp_ns.abs_diff(timestamp_ns) <= self.tolerance_ns).copied().collect())
    }
}

/// A candidate as `hull.json` has it.
fn candidate_json(c: &RobotCandidate) -> CandidateJson {
    CandidateJson {
        centroid: c.centroid_m.coords.into(),
        bbox_min: c.bbox_min_m.coords.into(),
        bbox_max: c.bbox_max_m.coords.into(),
        volume_m3: c.volume_m3,
    }
}

/// A hull frame-set as `hull.json` has it.
pub fn hull_frame_json(frame: &HullFrame, cameras: &CameraArray) -> HullFrameJson {
    HullFrameJson {
        timestamp_ns: frame.timestamp_ns,
        candidates: frame.candidates.iter().map(candidate_json).collect(),
        others: frame.others.iter().map(candidate_json).collect(),
        excluded_cameras: frame
            .status
            .iter()
            .zip(cameras.ids())
            .filter(|(s, _)| matches!(s, CameraStatus::Degenerate { .. } | CameraStatus::Frozen))
            .map(|(_, id)| id.clone())
            .collect(),
    }
}

/// A track's state as the trajectory JSON has it.
pub fn robot_json(state: &TrackState) -> RobotJson {
    RobotJson {
        id: state.id,
        position: state.position_m.coords.into(),
        velocity: state.velocity_m_s.into(),
        angular_velocity: state.angular_velocity_rad_s.into(),
        pose: formats::json::PoseJson::planar(
            state.yaw_rad,
            state.yaw_sigma_rad,
            state.position_sigma_m.into(),
            state.heading_resolved,
        ),
    }
}

/// An other object as the trajectory JSON has it.
pub fn other_json(other: &OtherObject) -> OtherJson {
    OtherJson {
        kind: other.kind.to_owned(),
        position: other.position,
        bbox_min: other.bbox_min,
        bbox_max: other.bbox_max,
    }
}

/// A located frame-set as the trajectory JSON has it.
pub fn trajectory_frame_json(timestamp_ns: u64, robots: &[TrackState], others: &[OtherObject]) -> TrajectoryFrameJson {
    TrajectoryFrameJson {
        timestamp_ns,
        robots: robots.iter().map(robot_json).collect(),
        others: others.iter().map(other_json).collect(),
    }
}

/// A located frame-set as the trajectory JSON has it (the causal estimates).
pub fn located_json(frame: &LocatedFrame) -> TrajectoryFrameJson {
    trajectory_frame_json(frame.timestamp_ns, &frame.robots, &frame.floor.others)
}

/// Writes, per camera, the silhouette, the candidate labels and the initial depth as 8-bit
/// PNGs for a person to look at: `<dir>/<camera>/<timestamp>_{silhouette,candidates,depth}.png`.
fn write_hull_debug(frame: &HullFrame, dir: &Path, cameras: &CameraArray) -> Result<(), SequenceError> {
    for (c, id) in cameras.ids().iter().enumerate() {
        let folder = dir.join(id);
        std::fs::create_dir_all(&folder).map_err(SequenceError::io(&folder))?;
        let ts = frame.timestamp_ns;
        if let Some(s) = &frame.silhouettes[c] {
            encode_image(&folder.join(format!("{ts}_silhouette.png")), &s.mask, FrameFormat::Png)?;
        }
        if let Some(p) = &frame.projections[c] {
            encode_image(&folder.join(format!("{ts}_candidates.png")), &labels_picture(&p.labels), FrameFormat::Png)?;
            encode_image(&folder.join(format!("{ts}_depth.png")), &depth_picture(&p.depth), FrameFormat::Png)?;
        }
    }
    Ok(())
}

/// A located frame-set's PNGs for a person to look at:
/// `<dir>/<camera>/<timestamp>_{regions,contours,depth,silhouette}.png` (final regions in
/// colour; region borders in white over the silhouette in grey; final depth, near bright;
/// what the curves were given from the background model: its silhouette 255, the pixels
/// it explains as shadows in either frame of the pair 96, both 176).
fn write_located_debug(frame: &LocatedFrame, dir: &Path, cameras: &CameraArray) -> Result<(), SequenceError> {
    for (state, id) in frame.segmentation.iter().zip(cameras.ids()) {
        let Some(state) = state else { continue };
        let folder = dir.join(id);
        std::fs::create_dir_all(&folder).map_err(SequenceError::io(&folder))?;
        let (w, h) = state.labels.dimensions();
        let label_at = |x: i64, y: i64| {
            (x >= 0 && y >= 0 && x < i64::from(w) && y < i64::from(h))
                .then(|| state.labels.get_pixel(x as u32, y as u32).0[0])
        };
        let contours = image::GrayImage::from_fn(w, h, |x, y| {
            let l = state.labels.get_pixel(x, y).0[0];
            let (xi, yi) = (i64::from(x), i64::from(y));
            let edge = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(dx, dy)| label_at(xi + dx, yi + dy).is_some_and(|n| n != l));
            let silhouette = state.silhouette.get_pixel(x, y).0[0] != 0;
            image::Luma([if edge {
                255
            } else if silhouette {
                70
            } else {
                0
            }])
        });
        let ts = frame.timestamp_ns;
        encode_image(&folder.join(format!("{ts}_regions.png")), &labels_picture(&state.labels), FrameFormat::Png)?;
        encode_image(&folder.join(format!("{ts}_contours.png")), &contours, FrameFormat::Png)?;
        encode_image(&folder.join(format!("{ts}_depth.png")), &depth_picture(&state.depth), FrameFormat::Png)?;
        encode_image(&folder.join(format!("{ts}_silhouette.png")), &silhouette_picture(state), FrameFormat::Png)?;
    }
    Ok(())
}

/// The background model's verdicts as the curves saw them: silhouette 255, shadow 96 (a
/// shadow in either frame of the pair, whose change the background region explains at no
/// cost), both 176 (a silhouette pixel of frame t that is a shadow in frame t+1), else 0.
fn silhouette_picture(state: &CameraState) -> image::GrayImage {
    let mut picture = state.silhouette.clone();
    for v in picture.iter_mut() {
        *v = if *v != 0 { 255 } else { 0 };
    }
    let raw: &mut [u8] = picture.as_mut();
    for &i in &state.shadows {
        if let Some(v) = raw.get_mut(i as usize) {
            *v = if *v == 255 { 176 } else { 96 };
        }
    }
    picture
}

/// Region labels in colour for a person to look at (black: background).
fn labels_picture(labels: &image::GrayImage) -> image::RgbImage {
    const PALETTE: [[u8; 3]; 6] =
        [[230, 60, 50], [60, 120, 230], [60, 200, 90], [230, 190, 40], [180, 70, 200], [40, 200, 200]];
    image::RgbImage::from_fn(labels.width(), labels.height(), |x, y| match labels.get_pixel(x, y).0[0] {
        0 => image::Rgb([0, 0, 0]),
        l => image::Rgb(PALETTE[(usize::from(l) - 1) % PALETTE.len()]),
    })
}

/// A depth map as grey levels: near is bright, 0 where there is no depth.
fn depth_picture(depth: &ispace_core::DepthMap) -> image::GrayImage {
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
    pub scores: Option<pipeline::evaluate::PositionScores>,
    /// Depth-initialisation errors inside the true masks (m), when the sequence is a fixture.
    pub depth_errors: pipeline::evaluate::ErrorHistogram,
    /// Silhouette pixel counts against the true masks (true positives, false positives,
    /// false negatives) over frame-sets with robots, when the sequence is a fixture.
    pub silhouette_counts: [usize; 3],
    /// Decode time and stage times per frame-set.
    pub times: Vec<(Duration, StageTimes)>,
    /// Training and table set-up time.
    pub setup: Duration,
    /// Decoding and processing of all frame-sets (no scoring, no debug output).
    pub processing: Duration,
    /// How each camera's background was trained (`None`: its frames are masks).
    pub training: Vec<Option<segmentation::TrainingMode>>,
    /// Human-readable warnings (cameras left out and back in).
    pub warnings: Vec<String>,
    /// The voxel grid, for people: bounds, size and table memory.
    pub grid: Option<String>,
    /// On a fixture, the depth errors of the hull of the true masks (see
    /// [`true_mask_hull_depth_errors`]).
    pub depth_floor_errors: pipeline::evaluate::ErrorHistogram,
}

impl HullRun {
    /// Silhouette F-measure against the true masks, when there were any.
    pub fn silhouette_f_measure(&self) -> Option<f64> {
        let [tp, fp, fneg] = self.silhouette_counts.map(|c| c as f64);
        (tp + fp + fneg > 0.0).then(|| 2.0 * tp / (2.0 * tp + fp + fneg))
    }
}

/// The voxel grid and its tables' memory so far, in a line.
pub fn grid_summary(tables: &visualhull::VoxelTables) -> String {
    let spec = tables.spec();
    let dims = spec.dims();
    format!(
        "{}x{}x{} voxels of {:.0} mm from ({:.2}, {:.2}, {:.2}) m, tables {:.0} MB",
        dims[0],
        dims[1],
        dims[2],
        spec.cell_m * 1e3,
        spec.origin_m.x,
        spec.origin_m.y,
        spec.origin_m.z,
        tables.memory_bytes() as f64 / 1e6
    )
}

/// Runs the hull stage over a whole recording. `progress` is called after every frame-set.
/// Like [`run_locate`], as one task on rayon's pool.
pub fn run_hull(
    recording: &Recording,
    training: &TrainingParams,
    hull: &HullParams,
    debug_dir: Option<&Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<HullRun, RunError> {
    rayon::scope(|_| hull_recording(recording, training, hull, debug_dir, progress))
}

fn hull_recording(
    recording: &Recording,
    training: &TrainingParams,
    hull: &HullParams,
    debug_dir: Option<&Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<HullRun, RunError> {
    let sequence = &recording.sequence;
    let setup_started = Instant::now();
    let training = recording.training(training);
    let (mut stage, mut decoded) = HullStage::train_keeping_frames(
        sequence,
        recording.clip(),
        &training,
        &BackgroundParams::default(),
        hull.clone(),
    )?;
    let setup = setup_started.elapsed();
    let grid = Some(grid_summary(stage.tables()));
    let mut driver = Driver::new(sequence, stage.training_warnings())?;
    let fixture_truth = truth_dir(sequence.root()).is_dir();
    let cameras = sequence.cameras().clone();
    let mut scores = driver.truth.as_ref().map(|_| pipeline::evaluate::PositionScores::default());
    let mut depth_errors = pipeline::evaluate::ErrorHistogram::default();
    let mut silhouette_counts = [0usize; 3];
    let mut processing = Duration::ZERO;
    let mut frames = Vec::new();
    let mut times = Vec::new();
    for (k, index) in sequence.frame_sets().iter().enumerate() {
        let decode_started = Instant::now();
        let (set, unreadable) = driver.decode(index, &mut decoded);
        let decode = decode_started.elapsed();
        driver.warnings.extend(unreadable);
        let frame = stage.process(&set);
        processing += decode_started.elapsed();
        driver.camera_status(frame.timestamp_ns, &frame.status);
        if let (Some(scores), Some(rows)) = (scores.as_mut(), driver.truth_at(frame.timestamp_ns)) {
            let estimates: Vec<_> = frame.candidates.iter().map(|c| c.centroid_m).collect();
            scores.add(&estimates, &rows);
        }
        if fixture_truth {
            for (c, projection) in frame.projections.iter().enumerate() {
                let (Some(projection), Some(i)) = (projection, index.frames[c]) else { continue };
                let id = &cameras.ids()[c];
                let ts = sequence.streams()[c].frames[i].timestamp_ns;
                let (Ok(mask), Ok(depth)) = (
                    read_truth_mask(&truth_mask_path(sequence.root(), id, ts)),
                    read_truth_depth(&truth_depth_path(sequence.root(), id, ts)),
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
            write_hull_debug(&frame, dir, &cameras)?;
        }
        frames.push(hull_frame_json(&frame, &cameras));
        times.push((decode, frame.times));
        progress(k + 1);
    }
    let training = stage.models().map(|m| m.map(BackgroundModel::training)).collect();
    // Every third frame-set is plenty for a median.
    let depth_floor_errors = if fixture_truth {
        true_mask_hull_depth_errors(sequence, stage.tables(), 3)?
    } else {
        pipeline::evaluate::ErrorHistogram::default()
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
        warnings: driver.warnings,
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
) -> Result<pipeline::evaluate::ErrorHistogram, SequenceError> {
    let root = sequence.root();
    let ids = sequence.cameras().ids();
    let mut errors = pipeline::evaluate::ErrorHistogram::default();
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

//LOCATE
/// The outcome of [`run_locate`].
#[derive(Debug, Clone)]
pub struct LocateRun {
    /// The trajectory.
    pub trajectory: TrajectoryJson,
    /// Scores, when the sequence has ground truth.
    pub scores: Option<pipeline::evaluate::TrajectoryScores>,
    /// Greedy iterations per frame pair with robots.
    pub iterations: Vec<usize>,
    /// Frame pairs whose loop met its tolerances.
    pub converged: usize,
    /// Regions whose motion was refused, with the reason.
    pub refused: Vec<String>,
    /// Per frame-set: decode time and stage times.
    pub times: Vec<(Duration, LocateTimes)>,
    /// Training and table precomputation.
    pub setup: Duration,
    /// Pyramid levels used.
    pub levels: usize,
    /// Problems met (frames left out, cameras excluded).
    pub warnings: Vec<String>,
    /// How each camera's background was trained (`None`: its frames are masks).
    pub training: Vec<Option<segmentation::TrainingMode>>,
    /// The voxel grid and its tables at the end of the run ([`grid_summary`]).
    pub grid: String,
}

/// Runs the whole pipeline over a recording. `progress` is called after every frame-set.
///
/// The run itself is one task on rayon's pool ([`rayon::scope`]), so that every parallel
/// stage inside it starts from a worker thread. Started from another thread, each of the
/// dozen parallel stages of a frame-set would hand its work to the pool and put the caller
/// to sleep until it is done: a third thread on two cores, woken a thousand times a run
/// (5 % of the wall time on `single`).
pub fn run_locate(
    recording: &Recording,
    params: LocateParams,
    debug_dir: Option<&Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<LocateRun, RunError> {
    rayon::scope(|_| locate_recording(recording, params, debug_dir, progress))
}

/// One located frame-set as the run keeps it until the smoother has revised its tracks.
struct KeptFrame {
    timestamp_ns: u64,
    robots: Vec<TrackState>,
    others: Vec<OtherObject>,
}

fn locate_recording(
    recording: &Recording,
    params: LocateParams,
    debug_dir: Option<&Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<LocateRun, RunError> {
    let sequence = &recording.sequence;
    let setup_started = Instant::now();
    let smooth = params.smooth;
    // The training's decoded leading frames are the run's first frame-sets.
    let params = LocateParams { training: recording.training(&params.training), ..params };
    let (locator, mut decoded) = Locator::for_source_keeping_frames(sequence, recording.clip(), params)?;
    let mut locator = locator.pipelined(true);
    if smooth {
        locator = locator.keeping_history();
    }
    let setup = setup_started.elapsed();
    let mut driver = Driver::new(sequence, locator.stage().training_warnings())?;
    let frame_s = sequence.frame_period_ns().map_or(1.0 / 15.0, |p| p as f64 * 1e-9);
    let mut run = LocateRun {
        trajectory: TrajectoryJson::default(),
        scores: driver.truth.as_ref().map(|_| pipeline::evaluate::TrajectoryScores::default()),
        iterations: Vec::new(),
        converged: 0,
        refused: Vec::new(),
        times: Vec::new(),
        setup,
        levels: locator.levels(),
        warnings: Vec::new(),
        training: locator.stage().models().map(|m| m.map(BackgroundModel::training)).collect(),
        grid: String::new(),
    };
    let cameras = sequence.cameras().clone();
    let mut kept: Vec<KeptFrame> = Vec::new();
    let mut record = |run: &mut LocateRun, driver: &mut Driver, frame: LocatedFrame, decode: Duration| {
        if let Some(outcome) = &frame.greedy {
            run.iterations.push(outcome.iterations);
            run.converged += usize::from(outcome.converged);
            for region in &outcome.regions {
                if let Err(e) = &region.motion {
                    run.refused.push(format!("t={} ns: {e}", frame.timestamp_ns));
                }
            }
        }
        driver.camera_status(frame.timestamp_ns, &frame.status);
        if let Some(dir) = debug_dir {
            write_located_debug(&frame, dir, &cameras)?;
        }
        run.times.push((decode, frame.times));
        // Scored once every frame is in: the smoother revises them.
        kept.push(KeptFrame { timestamp_ns: frame.timestamp_ns, robots: frame.robots, others: frame.floor.others });
        Ok::<(), RunError>(())
    };
    let mut decode_times = std::collections::VecDeque::new();
    // Each result waits for the next one: a track confirmed there reports its first frame
    // here too (offline, the confirmation need not cost a robot its first frame).
    let mut held: Option<(LocatedFrame, Duration)> = None;
    let mut record =
        |run: &mut LocateRun, driver: &mut Driver, next: Option<(LocatedFrame, Duration)>| -> Result<(), RunError> {
            if let Some((mut frame, decode)) = held.take() {
                if let Some((next, _)) = &next {
                    backfill_first_frames(&mut frame, next);
                }
                record(run, driver, frame, decode)?;
            }
            held = next;
            Ok(())
        };
    for (k, index) in sequence.frame_sets().iter().enumerate() {
        let (mut decode_time, mut unreadable) = (Duration::ZERO, Vec::new());
        // Decoded inside the push, beside the greedy loop of an earlier frame-set.
        let located = locator.push_with(|| {
            let decode_started = Instant::now();
            let (set, warnings) = driver.decode(index, &mut decoded);
            (decode_time, unreadable) = (decode_started.elapsed(), warnings);
            set
        });
        decode_times.push_back(decode_time);
        driver.warnings.extend(unreadable);
        if let Some(frame) = located {
            let decode = decode_times.pop_front().unwrap_or_default();
            record(&mut run, &mut driver, Some((frame, decode)))?;
        }
        progress(k + 1);
    }
    for frame in locator.finish() {
        let decode = decode_times.pop_front().unwrap_or_default();
        record(&mut run, &mut driver, Some((frame, decode)))?;
    }
    record(&mut run, &mut driver, None)?;
    if smooth {
        let smoothed = locator.smoothed();
        for frame in &mut kept {
            for robot in &mut frame.robots {
                if let Some(state) = smoothed.get(&(robot.id, frame.timestamp_ns)) {
                    *robot = *state;
                }
            }
        }
    }
    if let Some(scores) = run.scores.as_mut() {
        for frame in &kept {
            let Some(rows) = driver.truth_at(frame.timestamp_ns) else { continue };
            scores.add(&frame.robots, &rows, frame_s);
        }
    }
    run.trajectory.frames = kept.iter().map(|f| trajectory_frame_json(f.timestamp_ns, &f.robots, &f.others)).collect();
    run.warnings = driver.warnings;
    run.grid = grid_summary(locator.stage().tables());
    Ok(run)
}

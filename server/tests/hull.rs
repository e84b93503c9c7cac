//! The hull stage on rendered fixtures: robots found where they are, nothing in the empty
//! room, and bad cameras left out instead of emptying the grid.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{EMPTY_FRAMES, Preset, Scene, SceneConfig};
use formats::json::HullJson;
use formats::{FrameFormat, Sequence};
use ispace::fixture::write_fixture;
use ispace::offline::{HullRun, Recording, RunError, run_hull};
use ispace_core::Resolution;
use pipeline::hull::TrainingParams;
use std::path::{Path, PathBuf};
use visualhull::HullParams;

mod common;

/// At 320x240 a pixel is about 1.6 cm on the floor, twice as coarse as at 640x480; with the
/// colour shadow test the median is about 10 mm there (22 mm without it, on the same frames).
const MAX_MEDIAN_XY_M: f64 = 0.015;
const MAX_MEDIAN_DEPTH_M: f64 = 0.045;
/// How far the depth initialisation may be above that of the hull of the true masks.
const DEPTH_ABOVE_FLOOR_M: f64 = 0.012;

fn fixture(preset: Preset, frames: usize, format: FrameFormat) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let config = SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let path = write_fixture(&scene, &dir.path().join("seq"), format, &|_| {}).unwrap();
    (dir, path)
}

/// The hull stage over the sequence at `path` with default knobs, trained as `training` says
/// and, with `clip`, on that empty-room recording.
fn hull_of(path: &Path, training: &TrainingParams, clip: Option<&Path>) -> Result<HullRun, RunError> {
    let recording = Recording::with_clip(Sequence::open(path).unwrap(), clip)?;
    run_hull(&recording, training, &HullParams::default(), None, &|_| {})
}

fn frame_files(path: &Path, camera: &str) -> Vec<PathBuf> {
    let sequence = Sequence::open(path).unwrap();
    let c = sequence.cameras().index_of(camera).unwrap();
    sequence.streams()[c].frames.iter().map(|f| f.file.clone()).collect()
}

#[test]
fn single_robot_found_where_it_is_and_nothing_in_the_empty_room() {
    let (_dir, path) = fixture(Preset::Single, 30, FrameFormat::Png);
    let run = hull_of(&path, &TrainingParams::default(), None).unwrap();
    assert!(matches!(run.training[0], Some(segmentation::TrainingMode::EmptyFrames(n)) if n >= 5));
    for frame in &run.frames[..EMPTY_FRAMES] {
        assert!(frame.candidates.is_empty(), "candidates in the empty room at {}", frame.timestamp_ns);
    }
    let f = run.silhouette_f_measure().unwrap();
    assert!(f >= 0.95, "silhouette F-measure {f}");
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());
    let depth = run.depth_errors.median_m().unwrap();
    assert!(depth <= MAX_MEDIAN_DEPTH_M, "median depth error {depth} m");
    // Close to what perfect silhouettes would give: the rest is the cameras' phantom volume.
    let floor = run.depth_floor_errors.median_m().unwrap();
    assert!(depth <= floor + DEPTH_ABOVE_FLOOR_M, "median depth error {depth} m, true-mask hull {floor} m");
    assert!(run.warnings.is_empty(), "{:?}", run.warnings);
}

#[test]
fn robots_present_from_the_start_on_jpeg_frames() {
    // The robust training needs a recording long enough for the robot to leave every pixel
    // for more than half of it: the default 70 frames.
    let (_dir, path) = fixture(Preset::NoEmptyStart, 70, FrameFormat::JPEG);
    let run = hull_of(&path, &TrainingParams::default(), None).unwrap();
    assert!(matches!(run.training[0], Some(segmentation::TrainingMode::Robust(_))));
    let scores = run.scores.unwrap();
    assert!(scores.all_found_fraction() >= 0.9, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());
}

/// Compressed frames of the empty room differ by the codec's artefacts here and there, not by
/// a patch: the empty start is found (it used to take the robust training on every JPEG
/// recording), and the room before the robot enters holds no candidate.
#[test]
fn an_empty_start_is_found_on_jpeg_frames() {
    let (_dir, path) = fixture(Preset::Single, 20, FrameFormat::JPEG);
    let run = hull_of(&path, &TrainingParams::default(), None).unwrap();
    assert!(
        run.training.iter().all(|m| *m == Some(segmentation::TrainingMode::EmptyFrames(EMPTY_FRAMES))),
        "{:?}",
        run.training
    );
    for frame in &run.frames[..EMPTY_FRAMES] {
        assert!(frame.candidates.is_empty(), "candidates in the empty room at {}", frame.timestamp_ns);
    }
    let scores = run.scores.unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());
}

#[test]
fn a_blinded_and_a_frozen_camera_a_corrupt_and_a_dropped_frame() {
    let (_dir, path) = fixture(Preset::Single, 30, FrameFormat::Png);
    // cam1 is covered by something white from frame 18 on; cam2 freezes at frame 20.
    for file in &frame_files(&path, "cam1")[18..] {
        image::RgbImage::from_pixel(320, 240, image::Rgb([250, 250, 250])).save(file).unwrap();
    }
    let cam2 = frame_files(&path, "cam2");
    for file in &cam2[21..] {
        std::fs::copy(&cam2[20], file).unwrap();
    }
    // cam0's frame 15 is corrupt: that view is lost, with a warning naming the file.
    let cam0 = frame_files(&path, "cam0");
    std::fs::write(&cam0[15], b"\x89PNG truncated").unwrap();
    // cam3 drops frame 25.
    let cam3 = frame_files(&path, "cam3");
    std::fs::remove_file(&cam3[25]).unwrap();
    let csv = path.join("cam3/data.csv");
    let name = cam3[25].file_name().unwrap().to_string_lossy().into_owned();
    let text = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, text.lines().filter(|l| !l.ends_with(&name)).map(|l| format!("{l}\n")).collect::<String>())
        .unwrap();

    let run = hull_of(&path, &TrainingParams::default(), None).unwrap();
    assert_eq!(run.frames.len(), 30, "the frame-set without cam3 is still there");
    assert!(run.warnings.iter().any(|w| w.contains("cam1") && w.contains("foreground")), "{:?}", run.warnings);
    assert!(run.warnings.iter().any(|w| w.contains("cam2") && w.contains("frozen")), "{:?}", run.warnings);
    let corrupt = cam0[15].display().to_string();
    assert!(run.warnings.iter().any(|w| w.contains(&corrupt) && w.contains("decode")), "{:?}", run.warnings);
    for frame in &run.frames[21..] {
        assert!(
            frame.excluded_cameras.contains(&"cam1".to_owned()) && frame.excluded_cameras.contains(&"cam2".to_owned())
        );
    }
    // With two of four cameras left out the robot is still found from the remaining two
    // views, except in the frame-set where cam3 dropped its frame and one view is left.
    let scores = run.scores.unwrap();
    assert!(scores.missed <= 1, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= 2.0 * MAX_MEDIAN_XY_M, "{}", scores.summary());
}

#[test]
fn hull_command_writes_the_candidates_json() {
    let (dir, path) = fixture(Preset::TwoRobots, 14, FrameFormat::Png);
    let out = dir.path().join("hull.json");
    let debug = dir.path().join("debug");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
        .arg("hull")
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .arg("--debug-dir")
        .arg(&debug)
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("against ground truth"), "{stdout}");
    let json: HullJson = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(json.frames.len(), 14);
    let last = json.frames.last().unwrap();
    assert_eq!(last.candidates.len(), 2, "both robots at the last frame-set");
    for c in &last.candidates {
        assert!(c.volume_m3 > 0.02 && c.bbox_min[2] < 0.05 && c.centroid[2] > 0.05);
    }
    let ts = last.timestamp_ns;
    for kind in ["silhouette", "candidates", "depth"] {
        assert!(debug.join("cam0").join(format!("{ts}_{kind}.png")).is_file(), "{kind} debug image");
    }
    // A missing sequence is an error naming it, not a panic.
    let missing =
        std::process::Command::new(env!("CARGO_BIN_EXE_ispace")).args(["hull", "/nonexistent/seq"]).output().unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/seq"));
}

/// The training's leading frames are handed to the run instead of being decoded twice: the
/// same images as a fresh decode, each handed over once, a corrupt one left out of both.
#[test]
fn the_trainings_decoded_frames_are_handed_to_the_run_once() {
    use ispace_core::{DecodedFrames, FrameSource, decode_frame_set};
    use pipeline::hull::HullStage;
    use segmentation::BackgroundParams;
    let (_dir, path) = fixture(Preset::Single, 16, FrameFormat::Png);
    std::fs::write(&frame_files(&path, "cam1")[3], b"not a png").unwrap();
    let sequence = Sequence::open(&path).unwrap();
    let (stage, mut decoded) = HullStage::train_keeping_frames(
        &sequence,
        None,
        &TrainingParams::default(),
        &BackgroundParams::default(),
        HullParams::default(),
    )
    .unwrap();
    let leading = segmentation::background::LEADING_TRAINING_FRAMES;
    assert_eq!(decoded.len(), 4 * leading - 1);
    assert!(stage.training_warnings().iter().any(|w| w.contains("training frame left out")));
    for index in sequence.frame_sets() {
        let (reused, reused_errors) = decode_frame_set(&sequence, &index, &mut decoded);
        let (fresh, fresh_errors) = decode_frame_set(&sequence, &index, &mut DecodedFrames::default());
        assert_eq!(reused_errors.len(), fresh_errors.len());
        assert_eq!(reused.images, fresh.images);
        assert_eq!(reused.chroma, fresh.chroma);
    }
    assert!(decoded.is_empty());
}

/// Silhouettes from another segmenter: black while the room is empty (constant frames the
/// background model used to crash on), then the robot's mask. As masks they skip the
/// background model; taken for camera images they are a handled case, not a panic.
#[test]
fn mask_frames_are_silhouettes_and_constant_frames_do_not_crash_the_model() {
    let (dir, path) = fixture(Preset::Single, 24, FrameFormat::Png);
    let masks = common::masks_sequence(&path, &dir.path().join("masks"));
    let sequence = Sequence::open(&masks).unwrap();
    let training = TrainingParams { masks: true, ..TrainingParams::default() };
    let run = hull_of(&masks, &training, None).unwrap();
    assert!(run.training.iter().all(Option::is_none), "no background model is trained on masks");
    for frame in &run.frames[..EMPTY_FRAMES] {
        assert!(frame.candidates.is_empty(), "candidates in the empty room at {}", frame.timestamp_ns);
        assert!(frame.excluded_cameras.is_empty(), "a constant mask is no frozen camera");
    }
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());
    // The true silhouettes: the hull's own error only.
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());
    // Through the whole pipeline: the hull and the tracker.
    let params = pipeline::locate::LocateParams { training, ..Default::default() };
    let located = ispace::offline::run_locate(&Recording::new(sequence.clone()), params, None, &|_| {}).unwrap();
    let scores = located.scores.unwrap();
    assert_eq!((scores.id_switches, scores.missed, scores.false_positives), (0, 0, 0), "{scores:?}");
    assert!(scores.rmse_xy_m().unwrap() < 0.02, "{scores:?}");
    // The same frames taken as camera images: trained, run, no panic.
    let as_images = hull_of(&masks, &TrainingParams::default(), None);
    assert!(as_images.is_ok(), "{:?}", as_images.err());
}

/// A segmenter that runs on two of the four cameras: those give masks, the others images.
/// The mask cameras skip the background model, the image cameras train theirs, and the
/// whole pipeline (hull, greedy loop on the image cameras, tracker) finds the robot in
/// every frame-set and nothing else.
#[test]
fn some_cameras_give_masks_and_the_others_images() {
    let (dir, path) = fixture(Preset::Single, 24, FrameFormat::Png);
    let mixed = common::mixed_sequence(&path, &dir.path().join("mixed"), &["cam1", "cam3"], false);
    let training =
        TrainingParams { mask_cameras: vec!["cam1".to_owned(), "cam3".to_owned()], ..TrainingParams::default() };
    let run = hull_of(&mixed, &training, None).unwrap();
    let trained: Vec<bool> = run.training.iter().map(Option::is_some).collect();
    assert_eq!(trained, [true, false, true, false]);
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());
    let params = pipeline::locate::LocateParams { training: training.clone(), ..Default::default() };
    let sequence = Sequence::open(&mixed).unwrap();
    let located = ispace::offline::run_locate(&Recording::new(sequence), params, None, &|_| {}).unwrap();
    let scores = located.scores.unwrap();
    println!("mixed masks and images: {:.1} mm XY", scores.rmse_xy_m().unwrap_or(f64::NAN) * 1e3);
    assert_eq!((scores.id_switches, scores.missed, scores.false_positives), (0, 0, 0), "{scores:?}");
    assert!(scores.rmse_xy_m().unwrap() < 0.02, "{scores:?}");
    assert!(located.iterations.iter().any(|&n| n > 0), "the greedy loop ran on the image cameras");
    // The same said by the cameras' sensor.yaml (`input: masks`), as a recording carries it.
    let mixed = common::mixed_sequence(&path, &dir.path().join("marked"), &["cam1", "cam3"], true);
    let run = hull_of(&mixed, &TrainingParams::default(), None).unwrap();
    let trained: Vec<bool> = run.training.iter().map(Option::is_some).collect();
    assert_eq!(trained, [true, false, true, false]);
    assert_eq!(run.scores.as_ref().unwrap().false_positives, 0);
    // A mask camera that is not in the array is named.
    let wrong = TrainingParams { mask_cameras: vec!["cam9".to_owned()], ..TrainingParams::default() };
    let error = hull_of(&mixed, &wrong, None).err().expect("an unknown camera is refused");
    assert!(error.to_string().contains("cam9"), "{error}");
}

/// `--empty-until` trains on the frames the user names as the empty room; `--background`
/// on a separate clip of it; both say what is wrong with a bad one.
#[test]
fn the_empty_room_can_be_named_by_time_or_by_a_clip() {
    let (dir, path) = fixture(Preset::Single, 24, FrameFormat::Png);
    let sequence = Sequence::open(&path).unwrap();
    let last_empty = sequence.streams()[0].frames[EMPTY_FRAMES - 1].timestamp_ns;
    let training = TrainingParams { empty_until_ns: Some(last_empty), ..TrainingParams::default() };
    let run = hull_of(&path, &training, None).unwrap();
    assert!(
        run.training.iter().all(|m| *m == Some(segmentation::TrainingMode::EmptyFrames(EMPTY_FRAMES))),
        "{:?}",
        run.training
    );
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());

    let first = sequence.streams()[0].frames[0].timestamp_ns;
    let early = TrainingParams { empty_until_ns: Some(first - 1), ..TrainingParams::default() };
    let error = hull_of(&path, &early, None).err().unwrap().to_string();
    assert!(error.contains("no frame at or before"), "{error}");

    // A clip of the empty room: the scene's first frames rendered on their own.
    let config = SceneConfig {
        frames: EMPTY_FRAMES,
        resolution: Resolution { width: 320, height: 240 },
        ..SceneConfig::default()
    };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    let clip = write_fixture(&scene, &dir.path().join("clip"), FrameFormat::Png, &|_| {}).unwrap();
    let run = hull_of(&path, &TrainingParams::default(), Some(&clip)).unwrap();
    assert!(run.training.iter().all(|m| *m == Some(segmentation::TrainingMode::EmptyFrames(EMPTY_FRAMES))));
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());

    // The clip recorded under another exposure (12 % darker, as auto exposure gives between
    // an empty-room recording and the run): the model's gain takes it up.
    let mut darker = scene.clone();
    darker.gain = fixtures::LightGain::Pulse { from_s: -1.0, to_s: 1e6, gain: 0.88, ramp_s: 0.01 };
    let clip = write_fixture(&darker, &dir.path().join("darker"), FrameFormat::Png, &|_| {}).unwrap();
    let run = hull_of(&path, &TrainingParams::default(), Some(&clip)).unwrap();
    for frame in &run.frames[..EMPTY_FRAMES] {
        assert!(frame.candidates.is_empty(), "candidates in the empty room at {}", frame.timestamp_ns);
    }
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.frames_all_found, scores.frames_with_robots, "{}", scores.summary());
    assert_eq!(scores.false_positives, 0, "{}", scores.summary());
    assert!(scores.median_xy_m().unwrap() <= MAX_MEDIAN_XY_M, "{}", scores.summary());

    // A clip of other cameras, or of another size, is refused by name.
    let small = SceneConfig { resolution: Resolution { width: 160, height: 120 }, ..config.clone() };
    let other = write_fixture(
        &Scene::preset(Preset::Single, &small).unwrap(),
        &dir.path().join("small"),
        FrameFormat::Png,
        &|_| {},
    )
    .unwrap();
    let error = hull_of(&path, &TrainingParams::default(), Some(&other)).err().unwrap().to_string();
    assert!(error.contains("160x120 there, 320x240 in the sequence"), "{error}");
    let three = SceneConfig { cameras: 3, ..config };
    let fewer = write_fixture(
        &Scene::preset(Preset::Single, &three).unwrap(),
        &dir.path().join("three"),
        FrameFormat::Png,
        &|_| {},
    )
    .unwrap();
    let error = hull_of(&path, &TrainingParams::default(), Some(&fewer)).err().unwrap().to_string();
    assert!(error.contains("cam3"), "{error}");
}

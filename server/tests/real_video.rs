//! The pipeline on what real cameras deliver: the `real-camera` preset as JPEG at quality 60
//! (exposure steps, white balance drift, vignetting, flicker, correlated noise, motion blur,
//! codec artefacts), learnt from the sequence's empty start or from an empty-room clip taken
//! under another exposure, at the README's 640x480 and held to the figure (1.5 times
//! `single`'s); a robot that stops for ten seconds; people walking among the robot. The
//! lossless presets run at 320x240 (half the pixels' reach of the 640x480 figures).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{EMPTY_FRAMES, LightGain, Preset, Scene, SceneConfig};
use formats::{FrameFormat, Sequence};
use ispace::fixture::write_fixture;
use ispace::offline::{LocateRun, Recording, run_locate};
use ispace_core::Resolution;
use pipeline::evaluate::TrajectoryScores;
use pipeline::hull::TrainingParams;
use pipeline::locate::LocateParams;
use std::path::{Path, PathBuf};

/// `single` at 320x240 reaches 8.1 mm XY; the real-video presets may be 1.5 times that.
const MAX_RMSE_XY_M: f64 = 0.012;
/// `single` at 640x480 over 70 frames (the README's figures: 3.9 mm XY, 4.7 mm 3D) times 1.5.
const MAX_JPEG_RMSE_XY_M: f64 = 1.5 * 0.0039;
const MAX_JPEG_RMSE_3D_M: f64 = 1.5 * 0.0047;

fn config(frames: usize) -> SceneConfig {
    SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() }
}

fn write(scene: &Scene, dir: &Path, name: &str, format: FrameFormat) -> PathBuf {
    write_fixture(scene, &dir.join(name), format, &|_| {}).unwrap()
}

fn locate(path: &Path, training: TrainingParams) -> (LocateRun, TrajectoryScores) {
    locate_with_clip(path, None, training)
}

/// [`locate`] with the background learnt from the empty-room clip at `clip`.
fn locate_with_clip(path: &Path, clip: Option<&Path>, training: TrainingParams) -> (LocateRun, TrajectoryScores) {
    let recording = Recording::with_clip(Sequence::open(path).unwrap(), clip).unwrap();
    let run = run_locate(&recording, LocateParams { training, ..LocateParams::default() }, None, &|_| {}).unwrap();
    let scores = run.scores.clone().unwrap();
    (run, scores)
}

fn assert_every_robot_and_nothing_else(scores: &TrajectoryScores) {
    assert_eq!((scores.id_switches, scores.missed, scores.false_positives), (0, 0, 0), "{scores:?}");
}

#[test]
fn real_camera_jpeg_from_its_empty_start_and_from_a_darker_clip() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset(Preset::RealCamera, &SceneConfig::default()).unwrap();
    let jpeg = FrameFormat::Jpeg { quality: 60 };
    let path = write(&scene, dir.path(), "seq", jpeg);
    let (run, scores) = locate(&path, TrainingParams::default());
    println!("real-camera q60: {:.1} mm XY", scores.rmse_xy_m().unwrap_or(f64::NAN) * 1e3);
    assert_every_robot_and_nothing_else(&scores);
    for frame in &run.trajectory.frames[..EMPTY_FRAMES] {
        assert!(frame.robots.is_empty(), "a robot in the empty room at {}", frame.timestamp_ns);
    }
    assert!(scores.rmse_xy_m().unwrap() <= MAX_JPEG_RMSE_XY_M, "{scores:?}");
    assert!(scores.rmse_xyz_m().unwrap() <= MAX_JPEG_RMSE_3D_M, "{scores:?}");

    // The room recorded empty before the run, 10 % darker (auto exposure).
    let mut empty = scene.clone();
    empty.robots.clear();
    empty.frames = 15;
    empty.gain = LightGain::Pulse { from_s: -1.0, to_s: 1e6, gain: 0.9, ramp_s: 0.01 };
    let clip = write(&empty, dir.path(), "empty", jpeg);
    let (_, scores) = locate_with_clip(&path, Some(&clip), TrainingParams::default());
    println!("real-camera q60 from a darker clip: {:.1} mm XY", scores.rmse_xy_m().unwrap_or(f64::NAN) * 1e3);
    assert_every_robot_and_nothing_else(&scores);
    assert!(scores.rmse_xy_m().unwrap() <= MAX_JPEG_RMSE_XY_M, "{scores:?}");
    assert!(scores.rmse_xyz_m().unwrap() <= MAX_JPEG_RMSE_3D_M, "{scores:?}");
}

/// Ten seconds standing still: three time constants of the background's slow update, which
/// never learns the pixels of what it sees as foreground.
#[test]
fn a_robot_that_stops_for_ten_seconds_stays_a_robot() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset(Preset::RobotStops, &config(200)).unwrap();
    let stop = scene.robots[0].pause.unwrap();
    let path = write(&scene, dir.path(), "seq", FrameFormat::Png);
    let (run, scores) = locate(&path, TrainingParams::default());
    assert_every_robot_and_nothing_else(&scores);
    assert!(scores.rmse_xy_m().unwrap() <= MAX_RMSE_XY_M, "{scores:?}");
    // Its last frames standing still: still there, with the same id, not moving.
    let last_still = scene.timestamp_ns(((stop.from_s + stop.duration_s - 0.5) * scene.rate_hz) as usize);
    let frame = run.trajectory.frames.iter().find(|f| f.timestamp_ns == last_still).unwrap();
    assert_eq!(frame.robots.len(), 1, "{frame:?}");
    let speed = frame.robots[0].velocity[0].hypot(frame.robots[0].velocity[1]);
    assert!(speed < 0.02, "standing still at {speed} m/s");
}

/// People are reported as other objects, never as robots, and the robot they walk past is
/// kept with its id.
#[test]
fn people_are_other_objects_and_the_robot_among_them_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset(Preset::People, &config(40)).unwrap();
    let path = write(&scene, dir.path(), "seq", FrameFormat::Png);
    let (run, scores) = locate(&path, TrainingParams::default());
    println!("people: {:.1} mm XY", scores.rmse_xy_m().unwrap_or(f64::NAN) * 1e3);
    assert_every_robot_and_nothing_else(&scores);
    // As accurate as without the people: the cameras a person hides the robot from do not
    // carve its hidden part away.
    assert!(scores.rmse_xy_m().unwrap() <= MAX_RMSE_XY_M, "{scores:?}");
    let with_people = &run.trajectory.frames[EMPTY_FRAMES..];
    let seen = with_people.iter().filter(|f| !f.others.is_empty()).count();
    assert!(seen * 10 >= with_people.len() * 9, "others in {seen} of {} frame-sets", with_people.len());
    // The height rule is what tells them apart: allowed robots as tall as the carved
    // space, the people become robots.
    let sequence = Sequence::open(&path).unwrap();
    let mut tall = LocateParams::default();
    tall.hull.max_robot_height_m = 1.5;
    let as_robots = run_locate(&Recording::new(sequence.clone()), tall, None, &|_| {}).unwrap().scores.unwrap();
    assert!(as_robots.false_positives > 0, "{as_robots:?}");
    // No other object where the robot is: they are the people (and pieces of them).
    for (k, frame) in run.trajectory.frames.iter().enumerate() {
        for other in &frame.others {
            assert_eq!(other.kind, "other");
            for robot in scene.robot_states(k) {
                let d = (other.position[0] - robot.centre.x).hypot(other.position[1] - robot.centre.y);
                assert!(d > 0.25, "an other object {d} m from the robot at {}: {other:?}", frame.timestamp_ns);
            }
        }
    }
}

/// The empty room recorded before the run under another exposure that varies across the
/// image (10 % darker at the centre, a third at the corners: auto exposure and vignetting as
/// a wide lens shows them), as a lab records its background. GPCA's global gain with the
/// per-pixel residual levels copes (5.5 mm XY; a smooth per-cell gain field on top was tried
/// and measured worse, 7.3 mm).
#[test]
fn an_empty_room_clip_under_an_uneven_exposure_change() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset(Preset::Single, &config(30)).unwrap();
    let path = write(&scene, dir.path(), "seq", FrameFormat::Png);
    let mut empty = scene.clone();
    empty.robots.clear();
    empty.frames = 15;
    empty.gain = LightGain::Pulse { from_s: -1.0, to_s: 1e6, gain: 0.9, ramp_s: 0.01 };
    empty.effects.vignetting = 0.25;
    let clip = write(&empty, dir.path(), "empty", FrameFormat::Png);
    let (_, scores) = locate_with_clip(&path, Some(&clip), TrainingParams::default());
    assert_every_robot_and_nothing_else(&scores);
    assert!(scores.rmse_xy_m().unwrap() <= MAX_RMSE_XY_M, "{scores:?}");
}

//! The whole pipeline (`ispace locate`) on rendered fixtures against their ground truth, and
//! on sequences with a missing frame, a frozen camera and fewer cameras.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{EMPTY_FRAMES, Preset, Scene, SceneConfig};
use formats::{FrameFormat, Sequence};
use ispace::fixture::write_fixture;
use ispace::offline::{Recording, run_locate};
use ispace_core::FrameSource;
use ispace_core::Resolution;
use pipeline::locate::LocateParams;
use std::path::PathBuf;

/// At 320x240 a pixel covers twice the floor it does at 640x480; the 640x480 figures of the
/// issue (4 mm, 1 mm/frame, 0.05 rad/s) are measured by `ispace locate` on full-size
/// fixtures, these bound the half-size ones.
const MAX_RMSE_XY_M: f64 = 0.03;
const MAX_RMSE_VELOCITY_M_PER_FRAME: f64 = 0.003;
const MAX_RMSE_YAW_RATE_RAD_S: f64 = 0.15;

fn fixture(preset: Preset, frames: usize) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let config = SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let path = write_fixture(&scene, &dir.path().join("seq"), FrameFormat::Png, &|_| {}).unwrap();
    (dir, path)
}

fn frame_file(path: &std::path::Path, camera: &str, k: usize) -> PathBuf {
    let sequence = Sequence::open(path).unwrap();
    let c = sequence.cameras().index_of(camera).unwrap();
    sequence.streams()[c].frames[k].file.clone()
}

#[test]
fn a_robot_entering_the_empty_room_is_tracked_with_its_motion() {
    let (_dir, path) = fixture(Preset::Single, 30);
    let sequence = Sequence::open(&path).unwrap();
    let run = run_locate(&Recording::new(sequence.clone()), LocateParams::default(), None, &|_| {}).unwrap();
    assert_eq!(run.trajectory.frames.len(), 30);
    for frame in &run.trajectory.frames[..EMPTY_FRAMES] {
        assert!(frame.robots.is_empty(), "robots in the empty room at {}", frame.timestamp_ns);
    }
    let scores = run.scores.as_ref().unwrap();
    assert_eq!(scores.id_switches, 0);
    assert_eq!(scores.false_positives, 0);
    // Confirmed on its second sighting, the track is reported from the frame it entered in.
    assert_eq!(scores.missed, 0, "{} missed", scores.missed);
    let xy = scores.rmse_xy_m().unwrap();
    let v = scores.rmse_velocity_m_per_frame().unwrap();
    let w = scores.rmse_yaw_rate_rad_s().unwrap();
    assert!(xy <= MAX_RMSE_XY_M, "XY RMSE {xy} m");
    assert!(v <= MAX_RMSE_VELOCITY_M_PER_FRAME, "velocity RMSE {v} m/frame");
    assert!(w <= MAX_RMSE_YAW_RATE_RAD_S, "yaw-rate RMSE {w} rad/s");
    // The last frame-set has no next one: its motion, solved against the one before, is as
    // good as the others' (it was a hull-only finite difference, 5 mm/frame off).
    let last = run.trajectory.frames.last().unwrap();
    let truth = sequence.ground_truth().unwrap().unwrap();
    let row = truth.iter().find(|r| r.timestamp_ns == last.timestamp_ns).unwrap();
    let frame_s = sequence.frame_period_ns().unwrap() as f64 * 1e-9;
    let v = last.robots[0].velocity;
    let error = ((v[0] - row.velocity_m_s[0]).hypot(v[1] - row.velocity_m_s[1])) * frame_s;
    assert!(error <= MAX_RMSE_VELOCITY_M_PER_FRAME, "last frame's velocity off by {error} m/frame");
    // The greedy loop converges within the seed's figure (5.97 on average) at this
    // resolution too, where the depths settle above any fixed tolerance (6.5 iterations with
    // one at 320x240), and its motions are not refused on a textured robot.
    let mean = run.iterations.iter().sum::<usize>() as f64 / run.iterations.len() as f64;
    assert!(mean <= 6.0, "{mean} iterations on average");
    assert!(run.refused.is_empty(), "{:?}", run.refused);
}

#[test]
fn the_full_method_beats_the_hull_tracker_on_velocity_and_yaw_rate() {
    // The baseline tracks hull centroids with finite-difference velocities, causally;
    // the full method's measurements are compared with it through the same causal filter
    // (smoothing helps the finite differences most: at this size and length the smoothed
    // hull tracker's velocities are the better ones, 1.2 against 1.5 mm/frame).
    let (_dir, path) = fixture(Preset::Single, 30);
    let sequence = Sequence::open(&path).unwrap();
    let causal = LocateParams { smooth: false, ..LocateParams::default() };
    let full = run_locate(&Recording::new(sequence.clone()), causal.clone(), None, &|_| {}).unwrap().scores.unwrap();
    let hull_only = LocateParams { hull_only: true, ..causal };
    let hull = run_locate(&Recording::new(sequence.clone()), hull_only, None, &|_| {}).unwrap().scores.unwrap();
    let (fv, hv) = (full.rmse_velocity_m_per_frame().unwrap(), hull.rmse_velocity_m_per_frame().unwrap());
    assert!(fv < hv, "velocity {fv} vs hull tracker {hv}");
    let (fw, hw) = (full.rmse_yaw_rate_rad_s().unwrap(), hull.rmse_yaw_rate_rad_s().unwrap());
    assert!(fw < hw, "yaw rate {fw} vs hull tracker {hw}");
    eprintln!("velocity {fv} vs {hv}, yaw rate {fw} vs {hw}");
}

#[test]
fn the_smoothed_tracks_are_more_accurate_than_the_causal_filter() {
    // The default offline run revises every track over the whole sequence; `--causal` keeps
    // the live filter's estimates. Same measurements, so the difference is the smoother's.
    // Over a robot's first second or so the smoother has little future to use, and the
    // causal filter's lag may happen to offset the measurements' own bias (on the 30-frame
    // sequence above: 7.7 mm smoothed, 7.4 causal): the robot is followed for 2.7 s here.
    let (_dir, path) = fixture(Preset::Single, 50);
    let sequence = Sequence::open(&path).unwrap();
    let smoothed = run_locate(&Recording::new(sequence.clone()), LocateParams::default(), None, &|_| {}).unwrap();
    let causal_params = LocateParams { smooth: false, ..LocateParams::default() };
    let causal = run_locate(&Recording::new(sequence.clone()), causal_params, None, &|_| {}).unwrap();
    let (s, c) = (smoothed.scores.as_ref().unwrap(), causal.scores.as_ref().unwrap());
    let (sxy, cxy) = (s.rmse_xy_m().unwrap(), c.rmse_xy_m().unwrap());
    assert!(sxy < cxy, "XY {sxy} m smoothed vs {cxy} m causal");
    let (sv, cv) = (s.rmse_velocity_m_per_frame().unwrap(), c.rmse_velocity_m_per_frame().unwrap());
    assert!(sv <= cv * 1.05, "velocity {sv} smoothed vs {cv} causal");
    assert_eq!((s.missed, s.false_positives, s.id_switches), (c.missed, c.false_positives, c.id_switches));
    eprintln!("XY {sxy} vs {cxy} m, velocity {sv} vs {cv} m/frame");
}

#[test]
fn a_missing_frame_and_a_frozen_camera_do_not_stop_the_tracking() {
    let (_dir, path) = fixture(Preset::Single, 24);
    // cam1 drops a frame (file and row gone), cam3 has a corrupt one, cam2 freezes on one
    // frame for the last ones.
    let frozen = std::fs::read(frame_file(&path, "cam2", 18)).unwrap();
    for k in 19..24 {
        std::fs::write(frame_file(&path, "cam2", k), &frozen).unwrap();
    }
    let dropped = frame_file(&path, "cam1", 16);
    std::fs::write(frame_file(&path, "cam3", 14), b"not a png").unwrap();
    std::fs::remove_file(&dropped).unwrap();
    let csv = path.join("cam1").join("data.csv");
    let name = dropped.file_name().unwrap().to_string_lossy().into_owned();
    let text = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, text.lines().filter(|l| !l.contains(&name)).map(|l| format!("{l}\n")).collect::<String>())
        .unwrap();
    let sequence = Sequence::open(&path).unwrap();
    let run = run_locate(&Recording::new(sequence.clone()), LocateParams::default(), None, &|_| {}).unwrap();
    assert_eq!(run.trajectory.frames.len(), 24);
    assert!(run.warnings.iter().any(|w| w.contains("frame left out")), "{:?}", run.warnings);
    let scores = run.scores.unwrap();
    assert_eq!(scores.id_switches, 0);
    assert_eq!(scores.false_positives, 0);
    assert!(scores.missed <= 1, "{} missed", scores.missed);
    assert!(scores.rmse_xy_m().unwrap() <= MAX_RMSE_XY_M, "XY RMSE {:?}", scores.rmse_xy_m());
}

#[test]
fn two_of_four_cameras_still_track_and_an_unknown_camera_is_refused() {
    let (_dir, path) = fixture(Preset::Single, 24);
    let sequence = Sequence::open(&path).unwrap();
    let two = sequence.with_cameras(&["cam0".to_owned(), "cam2".to_owned()]).unwrap();
    assert_eq!(two.cameras().len(), 2);
    let run = run_locate(&Recording::new(two.clone()), LocateParams::default(), None, &|_| {}).unwrap();
    let scores = run.scores.unwrap();
    assert_eq!(scores.id_switches, 0);
    // Two opposite cameras carve a larger phantom: coarser, but the robot is followed.
    assert!(scores.missed <= 2, "{} missed", scores.missed);
    let error = sequence.with_cameras(&["cam7".to_owned()]).unwrap_err();
    assert!(error.to_string().contains("cam7"), "{error}");
}

#[test]
fn the_locate_command_writes_the_trajectory_and_prints_the_errors() {
    let (dir, path) = fixture(Preset::Single, 20);
    let out = dir.path().join("trajectory.json");
    let debug = dir.path().join("debug");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args([
            "locate",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--debug-dir",
            debug.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("position RMSE"), "{stdout}");
    assert!(stdout.contains("id switches"), "{stdout}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 20);
    let robot = &frames[15]["robots"][0];
    assert_eq!(robot["id"], 1);
    assert_eq!(robot["position"].as_array().unwrap().len(), 3);
    assert_eq!(robot["angular_velocity"].as_array().unwrap().len(), 3);
    let written: Vec<String> = std::fs::read_dir(debug.join("cam0"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for kind in ["regions", "contours", "depth", "silhouette"] {
        assert!(written.iter().any(|f| f.ends_with(&format!("_{kind}.png"))), "no {kind} picture in {written:?}");
    }
    // A frame-set with the robot in view: its silhouette picture shows the robot (255) and,
    // under the fixture's point light, some of its cast shadow (96 or 176).
    let timestamp = frames[15]["timestamp_ns"].as_u64().unwrap();
    let silhouette = image::open(debug.join("cam0").join(format!("{timestamp}_silhouette.png"))).unwrap().to_luma8();
    let count = |v: u8| silhouette.pixels().filter(|p| p.0[0] == v).count();
    assert!(count(255) > 500, "robot silhouette of {} px", count(255));
    assert!(count(96) + count(176) > 20, "shadow of {} px", count(96) + count(176));
    assert!(silhouette.pixels().all(|p| [0, 96, 176, 255].contains(&p.0[0])));
}

/// Mean signed offset (px, image x and y) of the final regions' centroids from the true
/// masks' over the frames and cameras where a robot shows whole.
fn region_offsets(path: &std::path::Path) -> (f64, f64, usize) {
    use pipeline::locate::Locator;
    let sequence = Sequence::open(path).unwrap();
    let mut locator = Locator::for_source(&sequence, LocateParams::default()).unwrap();
    let (mut sum, mut n) = ((0.0, 0.0), 0usize);
    let mut measure = |frame: pipeline::locate::LocatedFrame| {
        for (c, state) in frame.segmentation.iter().enumerate() {
            let Some(state) = state else { continue };
            let truth =
                path.join("truth").join(format!("cam{c}")).join("mask").join(format!("{}.png", frame.timestamp_ns));
            let Ok(mask) = image::open(&truth) else { continue };
            let mask = mask.to_luma8();
            let centroid = |inside: &dyn Fn(usize) -> bool| {
                let (w, mut s, mut k) = (mask.width() as usize, (0.0, 0.0), 0usize);
                for i in 0..mask.as_raw().len() {
                    if inside(i) {
                        s = (s.0 + (i % w) as f64, s.1 + (i / w) as f64);
                        k += 1;
                    }
                }
                (k > 50).then(|| (s.0 / k as f64, s.1 / k as f64))
            };
            let labels = state.labels.as_raw();
            let (Some(r), Some(t)) = (centroid(&|i| labels[i] != 0), centroid(&|i| mask.as_raw()[i] != 0)) else {
                continue;
            };
            sum = (sum.0 + r.0 - t.0, sum.1 + r.1 - t.1);
            n += 1;
        }
    };
    for index in sequence.frame_sets() {
        let set = sequence.load_frame_set(&index).unwrap();
        if let Some(frame) = locator.push(&set) {
            measure(frame);
        }
    }
    (sum.0 / n.max(1) as f64, sum.1 / n.max(1) as f64, n)
}

#[test]
fn the_curves_leave_the_robots_cast_shadow_to_the_background() {
    // The light stands high on one side: each robot's shadow lies on the far side, and a
    // region that takes the strip of it at the robot's foot sits low in every image. Here
    // (320x240) the regions' centroids were (-0.13, +0.53) px off the true masks' before the
    // curves knew shadows, and are (-0.06, -0.14) px off with it.
    let (_dir, path) = fixture(Preset::Single, 24);
    let (dx, dy, n) = region_offsets(&path);
    eprintln!("region centroid offset from the true masks: {dx:.3}, {dy:.3} px over {n} views");
    assert!(n >= 40, "{n} views");
    assert!(dx.hypot(dy) <= 0.25, "regions off the true masks by ({dx:.3}, {dy:.3}) px");
}

/// Pipelined, a frame-set's greedy loop runs beside the next one's hull stage: the results
/// must be the sequential ones, each one push later, and none lost at the end.
#[test]
fn the_pipelined_locator_gives_the_sequential_results() {
    use pipeline::locate::{LocatedFrame, Locator};
    let (_dir, path) = fixture(Preset::TwoRobots, 24);
    let sequence = Sequence::open(&path).unwrap();
    let run = |pipelined: bool| -> (Vec<LocatedFrame>, Vec<usize>) {
        let mut locator = Locator::for_source(&sequence, LocateParams::default()).unwrap().pipelined(pipelined);
        let (mut results, mut returned_at) = (Vec::new(), Vec::new());
        for (k, index) in sequence.frame_sets().iter().enumerate() {
            let located = locator.push_with(|| sequence.load_frame_set(index).unwrap());
            if let Some(frame) = located {
                results.push(frame);
                returned_at.push(k);
            }
        }
        results.extend(locator.finish());
        (results, returned_at)
    };
    let (sequential, sequential_at) = rayon::scope(|_| run(false));
    let (pipelined, pipelined_at) = rayon::scope(|_| run(true));
    assert_eq!(sequential.len(), 24);
    assert_eq!(pipelined.len(), 24);
    assert_eq!(sequential_at.first(), Some(&1));
    assert_eq!(pipelined_at.first(), Some(&2));
    let robots = sequential.iter().map(|f| f.robots.len()).sum::<usize>();
    assert!(robots >= 20, "{robots} robot positions");
    for (s, p) in sequential.iter().zip(&pipelined) {
        assert_eq!(s.timestamp_ns, p.timestamp_ns);
        assert_eq!(s.region_ids, p.region_ids);
        assert_eq!(s.robots.len(), p.robots.len(), "at {}", s.timestamp_ns);
        // The same up to the order of rayon's sums, which follows the work stealing.
        for (a, b) in s.robots.iter().zip(&p.robots) {
            assert_eq!(a.id, b.id);
            assert!((a.position_m - b.position_m).norm() < 1e-9, "at {}: {a:?} {b:?}", s.timestamp_ns);
            assert!((a.velocity_m_s - b.velocity_m_s).norm() < 1e-9, "at {}: {a:?} {b:?}", s.timestamp_ns);
        }
    }
}

/// A pause in the feed (here 1 s between two frame-sets of a 15 Hz sequence) is not
/// linearised across: the frame-set before it is located by its hull, the others by the
/// greedy loop, and the robots keep being found on both sides.
#[test]
fn frame_sets_too_far_apart_in_time_are_located_by_their_hulls() {
    use pipeline::locate::Locator;
    let (_dir, path) = fixture(Preset::Single, 24);
    let sequence = Sequence::open(&path).unwrap();
    let mut locator = Locator::for_source(&sequence, LocateParams::default()).unwrap();
    let pause_after = 16;
    let mut results = Vec::new();
    for (k, index) in sequence.frame_sets().iter().enumerate() {
        let mut set = sequence.load_frame_set(index).unwrap();
        if k > pause_after {
            set.timestamp_ns += 1_000_000_000;
        }
        results.extend(locator.push(&set));
    }
    results.extend(locator.finish());
    assert_eq!(results.len(), 24);
    let with_robots: Vec<usize> = (0..24).filter(|&k| !results[k].robots.is_empty()).collect();
    assert!(with_robots.contains(&pause_after) && with_robots.contains(&(pause_after + 2)), "{with_robots:?}");
    for (k, frame) in results.iter().enumerate() {
        if frame.robots.is_empty() || k == 23 {
            continue;
        }
        assert_eq!(frame.greedy.is_none(), k == pause_after, "frame-set {k}");
    }
}

/// `--out traj.tum` and `--out traj.csv`: the TUM file per robot holds the CSV's poses, and
/// the `evo` package (the trajectory evaluation tool labs use; `pip install evo`, which
/// `.ci/run` does) reads it and scores it against the truth written as TUM with the figures
/// computed here: its translation APE is the 3-D position RMSE, its rotation APE the
/// heading RMSE.
#[test]
fn trajectories_for_evaluation_tools_are_read_by_evo() {
    use formats::trajectory_files::{parse_trajectory_csv, parse_tum};
    let (dir, path) = fixture(Preset::Single, 20);
    let locate = |out: &std::path::Path| {
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
            .args(["locate", path.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
        assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
        stdout
    };
    // An extension that names no format is refused before the run, with the formats.
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["locate", path.to_str().unwrap(), "--out", dir.path().join("traj.txt").to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && stderr.contains(".json, .csv, .tum or .mcap"), "{stderr}");
    let stdout = locate(&dir.path().join("traj.tum"));
    assert!(stdout.contains("traj.1.tum"), "{stdout}");
    locate(&dir.path().join("traj.csv"));
    let tum_text = std::fs::read_to_string(dir.path().join("traj.1.tum")).unwrap();
    let tum = parse_tum(&tum_text).unwrap();
    let csv = parse_trajectory_csv(&std::fs::read_to_string(dir.path().join("traj.csv")).unwrap()).unwrap();
    let robots: Vec<_> =
        csv.frames.iter().flat_map(|f| f.robots.iter().map(move |r| (f.timestamp_ns, r.clone()))).collect();
    assert_eq!(tum.len(), robots.len());
    // Two runs: equal to the last bits but for the order of parallel sums.
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
    for ((t, pose), (ts, r)) in tum.iter().zip(&robots) {
        assert_eq!(*t, *ts);
        assert!(close(&pose[..3], &r.position) && close(&pose[3..], &r.pose.orientation), "{pose:?} vs {r:?}");
    }
    // Our own figures against the truth, matched by timestamp (one robot).
    let truth = Sequence::open(&path).unwrap().ground_truth().unwrap().unwrap();
    let (mut position_sq, mut yaw_sq) = (Vec::new(), Vec::new());
    let mut truth_tum = String::from("# ground truth\n");
    for (ts, r) in &robots {
        let row = truth.iter().find(|row| row.timestamp_ns == *ts).unwrap();
        let d: f64 = (0..3).map(|i| (r.position[i] - row.position_m[i]).powi(2)).sum();
        position_sq.push(d);
        yaw_sq.push(pipeline::evaluate::angle_difference(r.pose.yaw, row.yaw_rad).powi(2));
        let [x, y, z] = row.position_m;
        let (s, c) = (0.5 * row.yaw_rad).sin_cos();
        truth_tum.push_str(&format!("{}.{:09} {x} {y} {z} 0 0 {s} {c}\n", ts / 1_000_000_000, ts % 1_000_000_000));
    }
    let rms = |v: &[f64]| (v.iter().sum::<f64>() / v.len() as f64).sqrt();
    let (position_rmse, heading_rmse_deg) = (rms(&position_sq), rms(&yaw_sq).to_degrees());
    assert!(position_rmse < 0.03 && heading_rmse_deg < 5.0, "{position_rmse} m, {heading_rmse_deg} deg");
    let truth_path = dir.path().join("truth.tum");
    std::fs::write(&truth_path, truth_tum).unwrap();
    let evo = |relation: &str| -> Option<f64> {
        let output = std::process::Command::new("evo_ape")
            .args(["tum", truth_path.to_str().unwrap(), dir.path().join("traj.1.tum").to_str().unwrap()])
            .args(["--pose_relation", relation, "--no_warnings"])
            .env("MPLBACKEND", "Agg")
            .output()
            .ok()?;
        let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
        assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
        let line = stdout.lines().find(|l| l.trim_start().starts_with("rmse")).expect("evo prints an rmse");
        Some(line.split_whitespace().nth(1).unwrap().parse().unwrap())
    };
    let Some(evo_position) = evo("trans_part") else {
        assert!(std::env::var("ISPACE_REQUIRE_EVO").is_err(), "evo_ape is not installed (pip install evo)");
        eprintln!("evo_ape is not installed (pip install evo): TUM checked against its documented layout only");
        return;
    };
    let evo_heading = evo("angle_deg").unwrap();
    eprintln!(
        "evo APE: {evo_position:.5} m, {evo_heading:.3} deg; ours {position_rmse:.5} m, {heading_rmse_deg:.3} deg"
    );
    assert!((evo_position - position_rmse).abs() < 1e-5, "evo {evo_position} m vs {position_rmse} m");
    assert!((evo_heading - heading_rmse_deg).abs() < 1e-3, "evo {evo_heading} deg vs {heading_rmse_deg} deg");
}

/// Locates `preset` rendered at 320x240 with `cameras` cameras over `frames` frames.
fn scores_with(preset: Preset, cameras: usize, frames: usize) -> pipeline::evaluate::TrajectoryScores {
    let dir = tempfile::tempdir().unwrap();
    let config =
        SceneConfig { frames, cameras, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let path = write_fixture(&scene, &dir.path().join("seq"), FrameFormat::Png, &|_| {}).unwrap();
    let run =
        run_locate(&Recording::new(Sequence::open(&path).unwrap()), LocateParams::default(), None, &|_| {}).unwrap();
    run.scores.unwrap()
}

/// Eight cameras (the four of the corners and four at the walls' middles): every robot-frame,
/// no false robot, and positions no worse than with the four corner cameras alone.
#[test]
fn eight_cameras_locate_at_least_as_well_as_four() {
    let (four, eight) = (scores_with(Preset::Single, 4, 24), scores_with(Preset::Single, 8, 24));
    assert_eq!((eight.id_switches, eight.missed, eight.false_positives), (0, 0, 0), "{eight:?}");
    let (xy4, xy8) = (four.rmse_xy_m().unwrap(), eight.rmse_xy_m().unwrap());
    assert!(xy8 <= MAX_RMSE_XY_M, "eight cameras: XY RMSE {xy8} m");
    assert!(xy8 <= 1.1 * xy4, "eight cameras {xy8} m against four {xy4} m");
}

/// Four robots crossing in two pairs at once (`four-robots`, through the crossing at two
/// thirds of 70 frames): every robot every frame, no id switch, no false robot.
#[test]
fn four_robots_crossing_in_pairs_keep_their_ids() {
    let scores = scores_with(Preset::FourRobots, 4, 52);
    assert_eq!(scores.truth_count, 4 * (52 - EMPTY_FRAMES));
    assert_eq!((scores.id_switches, scores.missed, scores.false_positives), (0, 0, 0), "{scores:?}");
    let xy = scores.rmse_xy_m().unwrap();
    assert!(xy <= MAX_RMSE_XY_M, "XY RMSE {xy} m");
}

/// `ispace bench --scaling` renders each configuration, times it in its own process and
/// prints one table row per camera and robot count, with the errors of each run.
#[test]
fn the_scaling_bench_prints_a_row_per_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = dir.path().join("fixtures");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["bench", "--scaling", "--cameras", "3,4", "--robots", "1,2", "--frames", "14", "--size", "160x120"])
        .args(["--runs", "1", "--fixtures", fixtures.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    let rows: Vec<Vec<&str>> = stdout
        .lines()
        .filter(|l| l.starts_with("| ") && l.chars().nth(2).is_some_and(|c| c.is_ascii_digit()))
        .map(|l| l.split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{stdout}");
    let configurations: Vec<(&str, &str)> = rows.iter().map(|r| (r[1], r[2])).collect();
    assert_eq!(configurations, [("3", "1"), ("4", "1"), ("3", "2"), ("4", "2")]);
    for row in &rows {
        // Every robot found, under one id, nothing false: "0 / 0 / 0".
        assert_eq!(row[10], "0 / 0 / 0", "{stdout}");
        let rmse: f64 = row[9].parse().unwrap();
        assert!(rmse < 60.0, "{rmse} mm at 160x120");
    }
    // The renders are kept for the next run.
    assert_eq!(std::fs::read_dir(&fixtures).unwrap().count(), 4);
    // A robot count without a preset is refused before anything is rendered.
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["bench", "--scaling", "--robots", "3", "--fixtures", fixtures.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("1, 2 or 4"));
}

//! The pipeline fed straight from the renderer, in memory: no image files, no temp folders.
//! Rendered frame-sets become a `MemoryFrames` source, the `Locator` trains on it as it
//! would on a recording, and its causal tracks are scored against the scene's truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::{ChromaImage, FrameSet, FrameSource, LumaImage, MemoryFrames, Resolution};
use pipeline::evaluate::TrajectoryScores;
use pipeline::live::LiveTracker;
use pipeline::locate::{Budget, LocateParams, LocatedFrame, Locator, backfill_first_frames};
use std::sync::Arc;

/// Causal RMSE (XY) allowed at 320x240; this run measures 7.3 mm.
const MAX_CAUSAL_RMSE_XY_M: f64 = 0.02;

/// BT.601 luma of an 8-bit RGB image, in [0, 1], as the decoders give it.
fn luma_of(rgb: &image::RgbImage) -> LumaImage {
    LumaImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let [r, g, b] = rgb.get_pixel(x, y).0;
        image::Luma([(0.299 * f32::from(r) + 0.587 * f32::from(g) + 0.114 * f32::from(b)) / 255.0])
    })
}

fn rendered(preset: Preset, frames: usize) -> (Scene, Vec<Arc<FrameSet>>) {
    let config = SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let renderer = Renderer::new(&scene);
    let sets = (0..scene.frames)
        .map(|k| {
            let views: Vec<_> = (0..scene.cameras.len()).map(|c| renderer.render(k, c)).collect();
            Arc::new(FrameSet {
                timestamp_ns: scene.timestamp_ns(k),
                images: views.iter().map(|v| Some(luma_of(&v.rgb))).collect(),
                chroma: views
                    .iter()
                    .map(|v| ChromaImage::from_rgb8(v.rgb.width(), v.rgb.height(), v.rgb.as_raw().clone()))
                    .collect(),
            })
        })
        .collect();
    (scene, sets)
}

fn score(scene: &Scene, located: &[LocatedFrame]) -> TrajectoryScores {
    let mut scores = TrajectoryScores::default();
    let frame_s = 1.0 / scene.rate_hz;
    for frame in located {
        let k = (0..scene.frames).find(|&k| scene.timestamp_ns(k) == frame.timestamp_ns).unwrap();
        scores.add(&frame.robots, &scene.ground_truth(k), frame_s);
    }
    scores
}

#[test]
fn a_rendered_robot_located_from_memory() {
    let (scene, sets) = rendered(Preset::Single, 30);
    let source = MemoryFrames::new(scene.cameras.clone(), sets);
    assert_eq!(source.frame_sets().len(), scene.frames);
    let mut locator = Locator::for_source(&source, LocateParams::default()).unwrap();
    let mut located: Vec<LocatedFrame> = Vec::new();
    for set in source.into_sets() {
        located.extend(locator.push(&set));
    }
    located.extend(locator.finish());
    for k in 1..located.len() {
        let (head, tail) = located.split_at_mut(k);
        backfill_first_frames(&mut head[k - 1], &tail[0]);
    }
    assert_eq!(located.len(), scene.frames);
    let scores = score(&scene, &located);
    assert_eq!((scores.id_switches, scores.missed, scores.false_positives), (0, 0, 0), "{scores:?}");
    let rmse = scores.rmse_xy_m().unwrap();
    eprintln!("in memory, causal: RMSE {:.1} mm XY over {} true robot-frames", rmse * 1e3, scores.truth_count);
    assert!(rmse <= MAX_CAUSAL_RMSE_XY_M, "causal RMSE {:.1} mm XY", rmse * 1e3);
}

/// Live frame-sets train the background exactly as a recording of the same frames does
/// (one rule, `HullStage::train_keeping_frames`, on either source): the live tracker and a
/// locator trained on the first frame-sets give the same tracks.
#[test]
fn live_training_is_the_recordings_training() {
    let (scene, sets) = rendered(Preset::TwoRobots, 24);
    let need = pipeline::live::LIVE_TRAINING_FRAME_SETS;
    let mut live = LiveTracker::new(scene.cameras.clone(), LocateParams::default());
    let mut from_live = Vec::new();
    for set in &sets {
        from_live.extend(live.push(set.as_ref().clone()).unwrap().into_iter().map(|r| r.frame));
    }
    let first = MemoryFrames::new(scene.cameras.clone(), sets[..need].to_vec());
    let stage =
        pipeline::hull::HullStage::train(&first, &LocateParams::default().background, LocateParams::default().hull)
            .unwrap();
    let mut locator = Locator::new(stage, scene.rate_hz, LocateParams::default());
    // The live tracker locates its training frame-sets in one burst, all but the last two
    // by their hulls (they are history by then): the same budgets here.
    let budget = |k: usize| if k + 2 < need { Budget::HullOnly } else { Budget::Full };
    let from_memory: Vec<LocatedFrame> =
        sets.iter().enumerate().filter_map(|(k, s)| locator.push_budgeted(s, budget(k))).collect();
    assert_eq!(from_live.len(), from_memory.len());
    assert!(from_live.iter().any(|f| f.robots.len() == 2), "both robots are tracked");
    for (a, b) in from_live.iter().zip(&from_memory) {
        assert_eq!(a.timestamp_ns, b.timestamp_ns);
        // The same to rounding: the pipeline's parallel sums may add in another order.
        let ids = |f: &LocatedFrame| f.robots.iter().map(|r| r.id).collect::<Vec<_>>();
        assert_eq!(ids(a), ids(b), "at {} ns", a.timestamp_ns);
        for (ra, rb) in a.robots.iter().zip(&b.robots) {
            assert!((ra.position_m - rb.position_m).norm() < 1e-9, "at {} ns: {ra:?} {rb:?}", a.timestamp_ns);
            assert!((ra.velocity_m_s - rb.velocity_m_s).norm() < 1e-9, "at {} ns", a.timestamp_ns);
        }
    }
}

/// Locates `sets` (a fresh locator trained on the first `need` of them), each pair with the
/// budget `budget(k)`, and scores the results.
fn locate_budgeted(
    scene: &Scene,
    sets: &[Arc<FrameSet>],
    budget: impl Fn(usize) -> Budget,
) -> (Vec<LocatedFrame>, TrajectoryScores) {
    let need = pipeline::live::LIVE_TRAINING_FRAME_SETS;
    let first = MemoryFrames::new(scene.cameras.clone(), sets[..need].to_vec());
    let params = LocateParams::default();
    let stage = pipeline::hull::HullStage::train(&first, &params.background, params.hull.clone()).unwrap();
    let mut locator = Locator::new(stage, scene.rate_hz, params);
    let located: Vec<LocatedFrame> =
        sets.iter().enumerate().filter_map(|(k, s)| locator.push_budgeted(s, budget(k))).collect();
    let scores = score(scene, &located);
    (located, scores)
}

/// A consumer that never has time for the greedy loop (frame-sets always waiting): every
/// frame-set still gets its robots from the hull and the tracker, under the same ids.
#[test]
fn with_no_time_for_the_greedy_loop_every_frame_set_still_gets_its_robots() {
    let (scene, sets) = rendered(Preset::TwoRobots, 30);
    let (located, scores) = locate_budgeted(&scene, &sets, |_| Budget::HullOnly);
    assert_eq!(located.len(), sets.len() - 1, "every frame-set but the last is answered");
    assert!(located.iter().all(|f| f.greedy.is_none()));
    // Confirmed on its second frame: only the robots' first frames are not reported.
    assert_eq!((scores.id_switches, scores.false_positives), (0, 0), "{scores:?}");
    assert!(scores.missed <= 2 + 2, "{scores:?}");
    assert!(scores.rmse_xy_m().unwrap() < 0.03, "{scores:?}");
}

/// A budget already spent when the pair starts (a slow machine, simulated): the loop runs
/// its one iteration and stops, and the results are still robots in place.
#[test]
fn a_spent_budget_stops_the_loop_after_one_iteration() {
    let (scene, sets) = rendered(Preset::Single, 30);
    let (located, scores) = locate_budgeted(&scene, &sets, |_| Budget::Until(std::time::Instant::now()));
    let iterations: Vec<usize> = located.iter().filter_map(|f| f.greedy.as_ref()).map(|g| g.iterations).collect();
    assert!(!iterations.is_empty());
    assert!(iterations.iter().all(|&i| i == 1), "{iterations:?}");
    assert_eq!((scores.id_switches, scores.false_positives), (0, 0), "{scores:?}");
    assert!(scores.rmse_xy_m().unwrap() < MAX_CAUSAL_RMSE_XY_M, "{scores:?}");
}

/// Frame-sets missing for several frame periods, and a camera missing from some frame-sets:
/// the tracks go on under their ids.
#[test]
fn a_gap_and_a_missing_camera_keep_the_ids() {
    let (scene, mut sets) = rendered(Preset::Single, 34);
    // Camera 2 sends nothing in frame-sets 20-23.
    for set in &mut sets[20..24] {
        let mut s = set.as_ref().clone();
        s.images[2] = None;
        s.chroma[2] = None;
        *set = Arc::new(s);
    }
    // Frame-sets 26-29 never arrive: a gap of five frame periods.
    sets.drain(26..30);
    let (located, scores) = locate_budgeted(&scene, &sets, |_| Budget::Full);
    assert_eq!(located.len(), sets.len() - 1);
    assert_eq!((scores.id_switches, scores.false_positives), (0, 0), "{scores:?}");
    let after_gap = located.iter().filter(|f| f.timestamp_ns >= scene.timestamp_ns(30)).count();
    assert!(after_gap >= 2 && located.iter().rev().take(after_gap).all(|f| f.robots.len() == 1));
    assert!(scores.missed <= 2, "{scores:?}");
}

/// Heading from the refined hull's footprint and the measured rotation, causal, against the
/// scenes' true yaw: once the front is known (the first frames the robot drives) no
/// robot-frame is flipped by pi, and the error is a few degrees. (The footprint of a
/// 45 x 35 cm box is symmetric; only the travel tells the front.)
#[test]
fn headings_follow_the_truth_without_flipping() {
    for (preset, max_rmse_deg) in [(Preset::Single, 4.0), (Preset::TwoRobots, 5.0), (Preset::Fast, 5.0)] {
        let (scene, sets) = rendered(preset, 30);
        let source = MemoryFrames::new(scene.cameras.clone(), sets);
        let mut locator = Locator::for_source(&source, LocateParams::default()).unwrap();
        let mut located: Vec<LocatedFrame> = Vec::new();
        for set in source.into_sets() {
            located.extend(locator.push(&set));
        }
        located.extend(locator.finish());
        let (mut unresolved, mut total) = (0, 0);
        for frame in &mut located {
            let before = frame.robots.len();
            frame.robots.retain(|r| r.heading_resolved);
            total += before;
            unresolved += before - frame.robots.len();
        }
        let scores = score(&scene, &located);
        let rmse_deg = scores.rmse_yaw_rad().unwrap().to_degrees();
        eprintln!(
            "{preset:?}: heading RMSE {rmse_deg:.2} deg over {} robot-frames with their front known, {} flipped; {unresolved} of {total} not yet known",
            scores.yaw_sq.len(),
            scores.yaw_flipped
        );
        assert_eq!(scores.yaw_flipped, 0, "{preset:?}");
        assert!(rmse_deg <= max_rmse_deg, "{preset:?}: heading RMSE {rmse_deg:.2} deg");
        assert!(unresolved * 5 <= total, "{preset:?}: {unresolved} of {total} robot-frames without a front");
    }
}

/// The per-camera unit (background model, frozen test, slow update) gives the same
/// silhouettes and statuses run alone on its camera's frames as inside the hull stage, frame
/// after frame: it reads nothing of the other cameras, so it can run beside its camera.
#[test]
fn a_camera_unit_alone_gives_what_it_gives_in_the_stage() {
    let (scene, sets) = rendered(Preset::TwoRobots, 24);
    let need = pipeline::live::LIVE_TRAINING_FRAME_SETS;
    let first = MemoryFrames::new(scene.cameras.clone(), sets[..need].to_vec());
    let params = LocateParams::default();
    let mut stage = pipeline::hull::HullStage::train(&first, &params.background, params.hull.clone()).unwrap();
    let mut alone: Vec<pipeline::hull::CameraUnit> = stage.units().to_vec();
    let mut robots_seen = 0;
    for set in &sets[need..] {
        let frame = stage.process(set);
        robots_seen += frame.candidates.len();
        for (c, unit) in alone.iter_mut().enumerate() {
            let image = set.images[c].as_ref();
            let segment = unit.segment(image, set.chroma[c].as_ref());
            unit.update(image, &segment);
            assert_eq!(segment.status, frame.status[c], "camera {c} at {} ns", set.timestamp_ns);
            // No other objects in this scene: the stage takes nothing out of the masks.
            assert!(frame.other_pixels[c].is_empty());
            assert_eq!(segment.silhouette, frame.silhouettes[c], "camera {c} at {} ns", set.timestamp_ns);
        }
    }
    assert!(robots_seen >= 2 * (sets.len() - need) - 2, "{robots_seen} candidates");
}

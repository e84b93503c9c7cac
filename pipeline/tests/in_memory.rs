//! The pipeline fed straight from the renderer, in memory: no image files, no temp folders.
//! Rendered frame-sets become a `MemoryFrames` source, the `Locator` trains on it as it
//! would on a recording, and its causal tracks are scored against the scene's truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::{ChromaImage, FrameSet, FrameSource, GroundTruthRow, LumaImage, MemoryFrames, Resolution};
use pipeline::evaluate::TrajectoryScores;
use pipeline::live::LiveTracker;
use pipeline::locate::{LocateParams, LocatedFrame, Locator, backfill_first_frames};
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

fn truth(scene: &Scene, frame: usize) -> Vec<GroundTruthRow> {
    scene
        .robot_states(frame)
        .iter()
        .map(|s| GroundTruthRow {
            timestamp_ns: scene.timestamp_ns(frame),
            robot: u32::from(s.id),
            position_m: s.centre.coords.into(),
            yaw_rad: s.yaw_rad,
            velocity_m_s: s.velocity.into(),
            angular_velocity_rad_s: s.angular_velocity.into(),
        })
        .collect()
}

fn score(scene: &Scene, located: &[LocatedFrame]) -> TrajectoryScores {
    let mut scores = TrajectoryScores::default();
    let frame_s = 1.0 / scene.rate_hz;
    for frame in located {
        let k = (0..scene.frames).find(|&k| scene.timestamp_ns(k) == frame.timestamp_ns).unwrap();
        scores.add(&frame.robots, &truth(scene, k), frame_s);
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
    let from_memory: Vec<LocatedFrame> = sets.iter().filter_map(|s| locator.push(s)).collect();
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

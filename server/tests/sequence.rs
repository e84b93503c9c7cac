//! `ispace fixture` and its writer: a rendered scene written as a sequence reads back exactly
//! (frames, truth masks and depths, ground truth), and the command refuses to overwrite. The
//! ASL reader's and writer's own tests are in `formats/tests/asl.rs`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use formats::truth::{read_truth_depth, read_truth_mask, truth_depth_path, truth_mask_path};
use formats::{FrameFormat, GroundTruthRow, Sequence, to_luma};
use image::DynamicImage;
use ispace::fixture::write_fixture;
use ispace_core::FrameSource;
use ispace_core::Resolution;
use std::path::{Path, PathBuf};

fn small_scene(preset: Preset, frames: usize, cameras: usize) -> Scene {
    let config =
        SceneConfig { frames, cameras, resolution: Resolution { width: 96, height: 72 }, ..SceneConfig::default() };
    Scene::preset(preset, &config).unwrap()
}

/// A small written sequence in a temporary folder: 3 cameras, 12 frames, PNG.
fn written(format: FrameFormat) -> (tempfile::TempDir, PathBuf, Scene) {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(Preset::TwoRobots, 12, 3);
    let path = write_fixture(&scene, &dir.path().join("seq"), format, &|_| {}).unwrap();
    (dir, path, scene)
}

mod round_trip {
    use super::*;

    #[test]
    fn a_written_fixture_reads_back_exactly() {
        let (_dir, path, scene) = written(FrameFormat::Png);
        let sequence = Sequence::open(&path).unwrap();
        assert_eq!(sequence.cameras(), &scene.cameras, "cameras survive sensor.yaml bit for bit");
        assert_eq!(sequence.frame_period_ns(), Some(66_666_667));
        let sets = sequence.frame_sets();
        assert_eq!(sets.len(), scene.frames);
        let renderer = Renderer::new(&scene);
        for (k, set) in sets.iter().enumerate() {
            assert_eq!(set.timestamp_ns, scene.timestamp_ns(k));
            assert_eq!(set.camera_count(), 3);
        }
        let set = sequence.load_frame_set(&sets[7]).unwrap();
        for (c, image) in set.images.iter().enumerate() {
            let view = renderer.render(7, c);
            assert_eq!(image.as_ref().unwrap(), &to_luma(&DynamicImage::ImageRgb8(view.rgb.clone())));
            let id = &scene.cameras.ids()[c];
            assert_eq!(read_truth_mask(&truth_mask_path(&path, id, set.timestamp_ns)).unwrap(), view.mask);
            let depth = read_truth_depth(&truth_depth_path(&path, id, set.timestamp_ns)).unwrap();
            for (a, b) in depth.pixels().zip(view.depth.pixels()) {
                // Half a 0.2 mm quantisation step, plus f32 rounding.
                assert!((a.0[0] - b.0[0]).abs() <= 1e-4 + 1e-6, "depth {} vs {}", a.0[0], b.0[0]);
            }
        }
        let truth: Vec<GroundTruthRow> = (0..scene.frames).flat_map(|k| scene.ground_truth(k)).collect();
        assert_eq!(sequence.ground_truth().unwrap().unwrap(), truth, "ground truth is bit-exact");
        assert!(path.join("truth/scene.json").is_file());
    }
}

mod command_line {
    use super::*;
    use std::process::Command;

    #[test]
    fn fixture_command_writes_a_readable_sequence_and_refuses_to_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("fast");
        let run = |out: &Path, extra: &[&str]| {
            Command::new(env!("CARGO_BIN_EXE_ispace"))
                .arg("fixture")
                .arg(out)
                .args(["--frames", "3", "--size", "64x48", "--cameras", "2"])
                .args(extra)
                .output()
                .unwrap()
        };
        let first = run(&out, &["--scene", "fast", "--format", "jpg"]);
        assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
        let sequence = Sequence::open(&out).unwrap();
        assert_eq!(sequence.cameras().len(), 2);
        assert_eq!(sequence.frame_sets().len(), 3);
        let again = run(&out, &[]);
        assert!(!again.status.success());
        assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
        let unknown = run(&dir.path().join("x"), &["--scene", "nope"]);
        assert!(String::from_utf8_lossy(&unknown.stderr).contains("two-robots"), "lists the presets");
    }
}

//! Silhouettes against the fixtures' true masks: F-measure per preset and method.
//!
//! Run at 320x240 to keep the suite fast; `ispace bench` reports the 640x480 figures.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::LumaImage;
use ispace_core::Resolution;
use segmentation::background::training_indices;
use segmentation::{BackgroundMethod, BackgroundModel, BackgroundParams};

/// F-measure floors at 320x240 (the 640x480 targets are 0.95 / 0.90 / 0.90; edge pixels weigh
/// more at half the resolution).
const SINGLE_MIN_F: f64 = 0.93;
const LIGHTING_MIN_F: f64 = 0.90;
const NO_EMPTY_START_MIN_F: f64 = 0.90;

fn luma(rgb: &image::RgbImage) -> LumaImage {
    LumaImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        image::Luma([(0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0])
    })
}

/// Pooled F-measure of every method over all robot frames and cameras of a preset.
fn f_measures(preset: Preset) -> [f64; 3] {
    let config = SceneConfig { resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let renderer = Renderer::new(&scene);
    let mut counts = [[0usize; 3]; 3]; // per method: tp, fp, fn
    for camera in 0..scene.cameras.len() {
        let views: Vec<_> = (0..scene.frames).map(|k| renderer.render(k, camera)).collect();
        let frames: Vec<LumaImage> = views.iter().map(|v| luma(&v.rgb)).collect();
        let training: Vec<&LumaImage> = training_indices(frames.len()).into_iter().map(|i| &frames[i]).collect();
        for (m, method) in BackgroundMethod::ALL.into_iter().enumerate() {
            let model = BackgroundModel::train(&training, BackgroundParams::default().with_method(method)).unwrap();
            for (k, view) in views.iter().enumerate().filter(|(k, _)| !scene.robot_states(*k).is_empty()) {
                let silhouette = model.segment(&frames[k]).unwrap();
                for (found, truth) in silhouette.mask.as_raw().iter().zip(view.mask.as_raw()) {
                    match (*found != 0, *truth != 0) {
                        (true, true) => counts[m][0] += 1,
                        (true, false) => counts[m][1] += 1,
                        (false, true) => counts[m][2] += 1,
                        _ => {}
                    }
                }
            }
        }
    }
    counts.map(|[tp, fp, fneg]| 2.0 * tp as f64 / (2.0 * tp as f64 + fp as f64 + fneg as f64))
}

#[test]
fn gpca_silhouettes_on_an_empty_start() {
    let [gpca, mean, gaussian] = f_measures(Preset::Single);
    println!("single: gpca {gpca:.3} mean-image {mean:.3} gaussian {gaussian:.3}");
    assert!(gpca >= SINGLE_MIN_F, "single: F {gpca}");
}

#[test]
fn a_gain_change_does_not_flood_gpca_but_floods_the_baselines() {
    let [gpca, mean, gaussian] = f_measures(Preset::Lighting);
    println!("lighting: gpca {gpca:.3} mean-image {mean:.3} gaussian {gaussian:.3}");
    assert!(gpca >= LIGHTING_MIN_F, "lighting: F {gpca}");
    assert!(gpca > mean + 0.2 && gpca > gaussian + 0.2, "GPCA must be the best on lighting");
}

#[test]
fn robots_present_from_the_first_frame() {
    let [gpca, mean, gaussian] = f_measures(Preset::NoEmptyStart);
    println!("no-empty-start: gpca {gpca:.3} mean-image {mean:.3} gaussian {gaussian:.3}");
    assert!(gpca >= NO_EMPTY_START_MIN_F, "no-empty-start: F {gpca}");
}

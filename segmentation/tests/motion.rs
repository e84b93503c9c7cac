//! Step 1 on rendered frames: the motion of a robot between two frames, estimated over four
//! cameras from its true mask and depth, against the renderer's true motion.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::LumaImage;
use ispace_core::Resolution;
use nalgebra::{Point3, Rotation3, Vector3};
use segmentation::constraint::{CameraGeometry, RigidMotion};
use segmentation::motion::{CameraFrames, MotionParams, PixelBox, RegionView, estimate_motion};
use segmentation::pyramid::{Pyramid, levels_for};

fn luma(rgb: &image::RgbImage) -> LumaImage {
    LumaImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        image::Luma([(0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0])
    })
}

fn motion_error(preset: Preset, frame: usize, step: usize, pyramid: bool) -> (f64, f64) {
    motion_error_from(preset, frame, step, pyramid, None)
}

/// `refine_from`: start near the true motion (off by this translation, m) with the motion's
/// coarsest level at 1, as the greedy loop's refinements do; `None`: from rest, every level.
fn motion_error_from(preset: Preset, frame: usize, step: usize, pyramid: bool, refine_from: Option<f64>) -> (f64, f64) {
    let config =
        SceneConfig { frames: 40, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(preset, &config).unwrap();
    let renderer = Renderer::new(&scene);
    let levels = if pyramid { levels_for(320, 240, 12.0) } else { 1 };
    let geometry: Vec<CameraGeometry> =
        scene.cameras.cameras().iter().map(|c| CameraGeometry::new(c, levels)).collect();
    let mut data = Vec::new();
    for c in 0..scene.cameras.len() {
        let (a, b) = (renderer.render(frame, c), renderer.render(frame + step, c));
        let labels =
            image::GrayImage::from_fn(320, 240, |x, y| image::Luma([u8::from(a.mask.get_pixel(x, y).0[0] == 1)]));
        data.push((Pyramid::new(&luma(&a.rgb), levels), Pyramid::new(&luma(&b.rgb), levels), labels, a.depth));
    }
    let views: Vec<RegionView<'_>> = data
        .iter()
        .zip(&geometry)
        .map(|((first, second, labels, depth), geometry)| RegionView {
            frames: CameraFrames { geometry, first, second, gain: 1.0, noise_sigma: scene.noise_sigma as f32 },
            labels,
            depth,
            crop: PixelBox { x0: 0, y0: 0, x1: 320, y1: 240 },
        })
        .collect();
    let (s0, s1) = (&scene.robot_states(frame)[0], &scene.robot_states(frame + step)[0]);
    let centre = Point3::from(s0.centre.coords + Vector3::new(0.01, -0.02, 0.0));
    // The true motion about `centre`: rotation by the yaw change, the box centre moved.
    let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), s1.yaw_rad - s0.yaw_rad);
    let truth = RigidMotion { centre: s0.centre, translation: s1.centre - s0.centre, rotation }.about(centre);
    let (start, params) = match refine_from {
        None => (RigidMotion::identity(centre), MotionParams::default()),
        Some(offset_m) => (
            RigidMotion { translation: truth.translation + Vector3::new(offset_m, -offset_m, 0.0), ..truth },
            MotionParams { coarsest_level: 1, ..MotionParams::default() },
        ),
    };
    let estimate = estimate_motion(&views, 1, start, &params).unwrap();
    let dt = (estimate.motion.translation - truth.translation).norm();
    let dr = ispace_core::rotation::angle(&(estimate.motion.rotation.inverse() * truth.rotation));
    (dt, dr)
}

#[test]
fn the_motion_of_a_rendered_robot_is_recovered_over_four_cameras() {
    // A pixel is about 1.6 cm on the floor at 320x240: these are tenths of a pixel.
    let (dt, dr) = motion_error(Preset::Single, 20, 1, true);
    assert!(dt < 1.5e-3, "translation error {dt} m per frame");
    assert!(dr < 5e-3, "rotation error {dr} rad per frame");
}

#[test]
fn the_pyramid_recovers_a_large_motion_that_one_level_does_not() {
    // `fast` over two frame periods (a dropped frame): about 12 px at 320x240, beyond the
    // reach of one linearisation even with re-warping.
    let (dt, _) = motion_error(Preset::Fast, 20, 2, true);
    assert!(dt < 6e-3, "with the pyramid: {dt} m of about 0.21 m");
    let (flat, _) = motion_error(Preset::Fast, 20, 2, false);
    assert!(flat > 2.0 * dt, "one level {flat} vs pyramid {dt}");
}

#[test]
fn a_refinement_from_near_the_solution_needs_only_the_two_finest_levels() {
    // The greedy loop's later iterations start from the last motion. From 4 mm off (a third
    // of a pixel at 320x240) the two finest levels find the optimum the whole pyramid finds
    // from rest.
    let (full, full_rotation) = motion_error(Preset::Fast, 20, 1, true);
    let (refined, refined_rotation) = motion_error_from(Preset::Fast, 20, 1, true, Some(0.004));
    assert!(full < 2e-3, "translation error {full} m per frame from rest");
    assert!((refined - full).abs() < 2e-4, "refined {refined} m vs {full} m from rest");
    assert!((refined_rotation - full_rotation).abs() < 1e-3, "refined {refined_rotation} vs {full_rotation} rad");
}

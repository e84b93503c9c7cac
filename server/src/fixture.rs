//! `ispace fixture`: a synthetic scene written as an ASL sequence plus its truth.
//!
//! Besides the ordinary sequence (cameras, frames, `groundtruth/data.csv`) a fixture has a
//! side folder `truth/` that no reader of real recordings needs:
//! ```text
//! <seq>/truth/scene.json            preset, seed, room, light, gain per frame, noise, robots
//! <seq>/truth/<cam>/mask/<ts>.png   8-bit: id of the robot each pixel sees, 0 for the room
//! <seq>/truth/<cam>/depth/<ts>.png  16-bit: camera-frame Z in units of 0.2 mm
//!                                   (5000 per metre, as TUM RGB-D), 0 where there is no ray
//! ```

use fixtures::{RenderedView, Renderer, Scene};
use formats::sensor_yaml::SensorConfig;
use formats::truth::{encode_depth, truth_file};
use formats::{FrameFormat, SequenceError, SequenceWriter, encode_image};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Serialize)]
struct SceneDescription<'a> {
    preset: &'a str,
    seed: u64,
    frames: usize,
    rate_hz: f64,
    room: &'a fixtures::Room,
    light: &'a fixtures::Light,
    light_gain_per_frame: Vec<f64>,
    noise_sigma: f64,
    robots: &'a [fixtures::RobotSpec],
}

/// Renders every frame of `scene` from every camera and writes the sequence to
/// `destination` (which must not exist yet, or be empty). `progress` is called with the
/// number of views finished so far (out of frames x cameras).
pub fn write_fixture(
    scene: &Scene,
    destination: &Path,
    format: FrameFormat,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<PathBuf, SequenceError> {
    let sensors: Vec<(String, SensorConfig)> = scene
        .cameras
        .iter()
        .map(|(id, camera)| {
            let comment = Some(format!("ispace fixture {} camera {id}", scene.preset));
            (
                id.to_owned(),
                SensorConfig {
                    camera: camera.clone(),
                    rate_hz: Some(scene.rate_hz),
                    comment,
                    masks: false,
                    ignored_keys: Vec::new(),
                },
            )
        })
        .collect();
    let writer = SequenceWriter::create(destination, &sensors, format)?;
    let truth = writer.staging_dir().join("truth");
    for id in scene.cameras.ids() {
        for kind in ["mask", "depth"] {
            let dir = truth.join(id).join(kind);
            std::fs::create_dir_all(&dir).map_err(SequenceError::io(&dir))?;
        }
    }
    let renderer = Renderer::new(scene);
    let done = std::sync::atomic::AtomicU64::new(0);
    let cameras = scene.cameras.len();
    (0..scene.frames * cameras).into_par_iter().try_for_each_init(
        || None::<RenderedView>,
        |view, job| {
            let (frame, camera) = (job / cameras, job % cameras);
            let resolution = scene.cameras.cameras()[camera].resolution();
            let view = view.get_or_insert_with(|| RenderedView::blank(resolution.width, resolution.height));
            if (view.rgb.width(), view.rgb.height()) != (resolution.width, resolution.height) {
                *view = RenderedView::blank(resolution.width, resolution.height);
            }
            renderer.render_into(frame, camera, view);
            let timestamp = scene.timestamp_ns(frame);
            let id = &scene.cameras.ids()[camera];
            writer.write_frame(camera, timestamp, &view.rgb)?;
            encode_image(&truth_file(&truth, id, "mask", timestamp), &view.mask, FrameFormat::Png)?;
            encode_image(&truth_file(&truth, id, "depth", timestamp), &encode_depth(&view.depth), FrameFormat::Png)?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok::<(), SequenceError>(())
        },
    )?;
    for frame in 0..scene.frames {
        writer.add_ground_truth(&scene.ground_truth(frame));
    }
    let description = SceneDescription {
        preset: scene.preset.name(),
        seed: scene.seed,
        frames: scene.frames,
        rate_hz: scene.rate_hz,
        room: &scene.room,
        light: &scene.light,
        light_gain_per_frame: (0..scene.frames).map(|k| scene.gain.at(scene.time_s(k))).collect(),
        noise_sigma: scene.noise_sigma,
        robots: &scene.robots,
    };
    let path = truth.join("scene.json");
    let json = serde_json::to_vec_pretty(&description)
        .map_err(|e| SequenceError::Encode { path: path.clone(), message: e.to_string() })?;
    std::fs::write(&path, json).map_err(SequenceError::io(&path))?;
    writer.finish()
}

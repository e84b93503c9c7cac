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

use crate::sequence::{FrameFormat, GroundTruthRow, SequenceError, SequenceWriter, encode_image};
use fixtures::{DepthMap, RenderedView, Renderer, Scene};
use image::{GrayImage, ImageBuffer, Luma};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use visualhull::sensor_yaml::SensorConfig;

/// Depth PNG units per metre (0.2 mm steps, 13.1 m range).
pub const DEPTH_UNITS_PER_M: f64 = 5000.0;

/// The truth folder inside a fixture sequence.
pub fn truth_dir(sequence: &Path) -> PathBuf {
    sequence.join("truth")
}

/// Path of the true mask of one camera and frame.
pub fn truth_mask_path(sequence: &Path, camera_id: &str, timestamp_ns: u64) -> PathBuf {
    truth_file(&truth_dir(sequence), camera_id, "mask", timestamp_ns)
}

/// Path of the true depth map of one camera and frame.
pub fn truth_depth_path(sequence: &Path, camera_id: &str, timestamp_ns: u64) -> PathBuf {
    truth_file(&truth_dir(sequence), camera_id, "depth", timestamp_ns)
}

fn truth_file(truth: &Path, camera_id: &str, kind: &str, timestamp_ns: u64) -> PathBuf {
    truth.join(camera_id).join(kind).join(format!("{timestamp_ns}.png"))
}

/// Quantises a depth map (m) to the 16-bit PNG encoding.
pub fn encode_depth(depth: &DepthMap) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    ImageBuffer::from_fn(depth.width(), depth.height(), |x, y| {
        let metres = f64::from(depth.get_pixel(x, y).0[0]);
        Luma([(metres * DEPTH_UNITS_PER_M).round().clamp(0.0, f64::from(u16::MAX)) as u16])
    })
}

/// Reads a true depth map back to metres.
pub fn read_truth_depth(path: &Path) -> Result<DepthMap, SequenceError> {
    let image = image::open(path).map_err(|e| SequenceError::Decode {
        file: path.to_owned(),
        csv: PathBuf::from("truth"),
        row: 0,
        message: e.to_string(),
    })?;
    let depth = image.into_luma16();
    Ok(ImageBuffer::from_fn(depth.width(), depth.height(), |x, y| {
        Luma([(f64::from(depth.get_pixel(x, y).0[0]) / DEPTH_UNITS_PER_M) as f32])
    }))
}

/// Reads a true robot-id mask.
pub fn read_truth_mask(path: &Path) -> Result<GrayImage, SequenceError> {
    image::open(path).map(|i| i.into_luma8()).map_err(|e| SequenceError::Decode {
        file: path.to_owned(),
        csv: PathBuf::from("truth"),
        row: 0,
        message: e.to_string(),
    })
}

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

/// The ground-truth rows of one frame.
pub fn ground_truth_rows(scene: &Scene, frame: usize) -> Vec<GroundTruthRow> {
    let timestamp_ns = scene.timestamp_ns(frame);
    scene
        .robot_states(frame)
        .iter()
        .map(|s| GroundTruthRow {
            timestamp_ns,
            robot: u32::from(s.id),
            position_m: s.centre.coords.into(),
            yaw_rad: s.yaw_rad,
            velocity_m_s: s.velocity.into(),
            angular_velocity_rad_s: s.angular_velocity.into(),
        })
        .collect()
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
            (id.to_owned(), SensorConfig { camera: camera.clone(), rate_hz: Some(scene.rate_hz), comment })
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
        writer.add_ground_truth(&ground_truth_rows(scene, frame));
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

//! The truth side folder of a fixture sequence, which no reader of real recordings needs:
//! ```text
//! <seq>/truth/scene.json            preset, seed, room, light, gain per frame, noise, robots
//! <seq>/truth/<cam>/mask/<ts>.png   8-bit: id of the robot each pixel sees, 0 for the room
//! <seq>/truth/<cam>/depth/<ts>.png  16-bit: camera-frame Z in units of 0.2 mm
//!                                   (5000 per metre, as TUM RGB-D), 0 where there is no ray
//! ```

use crate::SequenceError;
use image::{GrayImage, ImageBuffer, Luma};
use ispace_core::DepthMap;
use std::path::{Path, PathBuf};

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

/// Path of a truth file of `kind` (`mask`, `depth`) of one camera and frame under `truth`.
pub fn truth_file(truth: &Path, camera_id: &str, kind: &str, timestamp_ns: u64) -> PathBuf {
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

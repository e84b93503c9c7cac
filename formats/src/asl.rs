//! Recorded sequences in the EuRoC/ASL layout: reading (a [`FrameSource`]) and the
//! folder's rules.
//!
//! ```text
//! <seq>/camN/sensor.yaml       the camera (see crate::sensor_yaml)
//! <seq>/camN/data.csv          "#timestamp [ns],filename", one row per frame
//! <seq>/camN/data/<ts>.png     8-bit RGB or grey (PNG or JPEG)
//! <seq>/groundtruth/data.csv   optional, see GroundTruthRow
//! ```
//! A camera is any sub-folder holding a `sensor.yaml` whose `sensor_type` is `camera` (or
//! that has none); the folders of other sensors (EuRoC's `imu0`, `leica0`,
//! `state_groundtruth_estimate0`) are skipped and listed in [`Sequence::skipped_sensors`].
//! A EuRoC download's root, holding `mav0/`, opens as `mav0/`. Cameras are ordered by name
//! with numbers compared as numbers (`cam2` before `cam10`). Opening a sequence reads the YAML
//! and CSV files and checks that every frame file exists; frames are decoded only when
//! asked for.

use crate::error::SequenceError;
use crate::groundtruth::{GroundTruthRow, csv_records, read_ground_truth};
use crate::sensor_yaml::{self, SensorConfig};
use image::{DynamicImage, ImageBuffer};
use ispace_core::{
    CameraArray, ChromaImage, DecodedFrames, Frame, FrameError, FrameSet, FrameSetIndex, FrameSource, LumaImage,
    decode_frame_set,
};
use std::path::{Component, Path, PathBuf};

/// One row of a camera's `data.csv`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// Capture time (ns).
    pub timestamp_ns: u64,
    /// The frame file (the camera's `data/` folder joined with the row's file name).
    pub file: PathBuf,
    /// Line number of the row in `data.csv`, for error messages.
    pub row: u64,
}

/// One camera of a sequence: its configuration and its frames in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStream {
    /// The folder name, which is the camera's id.
    pub id: String,
    /// The camera's folder.
    pub dir: PathBuf,
    /// Its `sensor.yaml`.
    pub sensor: SensorConfig,
    /// Its frames, timestamps strictly increasing.
    pub frames: Vec<FrameRef>,
}

impl CameraStream {
    /// Path of the camera's `data.csv`.
    pub fn csv_path(&self) -> PathBuf {
        self.dir.join("data.csv")
    }
}

/// A sensor folder of a sequence that is not a camera, skipped when the sequence is opened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedSensor {
    /// The folder name (`imu0`).
    pub id: String,
    /// Its `sensor_type` (`imu`).
    pub sensor_type: String,
}

impl std::fmt::Display for SkippedSensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.id, self.sensor_type)
    }
}

/// An opened sequence.
#[derive(Debug, Clone)]
pub struct Sequence {
    root: PathBuf,
    streams: Vec<CameraStream>,
    cameras: CameraArray,
    skipped: Vec<SkippedSensor>,
}

/// Orders `cam2` before `cam10`: digit runs compare as numbers.
fn natural_key(name: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut chars = name.chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_ascii_digit() {
            let mut digits = String::new();
            while let Some(&d) = chars.peek().filter(|d| d.is_ascii_digit()) {
                digits.push(d);
                chars.next();
            }
            key.push((std::mem::take(&mut text), digits.parse().unwrap_or(u128::MAX)));
        } else {
            text.push(c);
            chars.next();
        }
    }
    key.push((text, 0));
    key
}

/// Whether a file name from `data.csv` stays inside the data folder.
fn is_plain_relative(name: &str) -> bool {
    let path = Path::new(name);
    !name.is_empty() && path.components().all(|c| matches!(c, Component::Normal(_)))
}

fn read_stream(dir: &Path, id: String) -> Result<CameraStream, SequenceError> {
    let sensor = sensor_yaml::read(&dir.join("sensor.yaml"))?;
    let csv_path = dir.join("data.csv");
    let text = std::fs::read_to_string(&csv_path).map_err(SequenceError::io(&csv_path))?;
    let data_dir = dir.join("data");
    let mut frames: Vec<FrameRef> = Vec::new();
    for (row, record) in csv_records(&text) {
        let bad = |problem: String| SequenceError::BadRow { path: csv_path.clone(), row, problem };
        if record.len() != 2 {
            return Err(bad(format!("expected 2 fields (timestamp, filename), found {}", record.len())));
        }
        let timestamp_ns = record[0].parse::<u64>().map_err(|e| bad(format!("timestamp {:?}: {e}", &record[0])))?;
        let name = record[1];
        if !is_plain_relative(name) {
            return Err(SequenceError::UnsafeFileName { csv: csv_path.clone(), row, name: name.to_owned() });
        }
        if let Some(previous) = frames.last()
            && timestamp_ns <= previous.timestamp_ns
        {
            return Err(SequenceError::TimestampOrder {
                csv: csv_path.clone(),
                row,
                timestamp_ns,
                previous_ns: previous.timestamp_ns,
            });
        }
        let file = data_dir.join(name);
        if !file.is_file() {
            return Err(SequenceError::MissingFrame { csv: csv_path.clone(), row, file });
        }
        frames.push(FrameRef { timestamp_ns, file, row });
    }
    Ok(CameraStream { id, dir: dir.to_owned(), sensor, frames })
}

/// Decodes an image file to luminance in [0, 1] and, for a colour image, its RGB for the
/// shadow test's chromaticity.
///
/// A header that claims more than [`MAX_FRAME_PIXELS`] pixels (or a side over
/// [`MAX_FRAME_SIDE`]) is refused before anything is allocated for it.
pub fn decode_frame(bytes: &[u8]) -> Result<(LumaImage, Option<ChromaImage>), String> {
    let reader = frame_reader(bytes)?;
    // JPEG codes Cb and Cr with coarser tables (and mostly at half resolution) than luma.
    let coarse_colour = reader.format() == Some(image::ImageFormat::Jpeg);
    let image = reader.decode().map_err(|e| e.to_string())?;
    let luma = to_luma(&image);
    let (w, h) = (image.width(), image.height());
    let chroma = match image {
        DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLuma16(_)
        | DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageLumaA16(_) => None,
        DynamicImage::ImageRgb8(rgb) => ChromaImage::from_rgb8(w, h, rgb.into_raw()),
        other => ChromaImage::from_rgb8(w, h, other.to_rgb8().into_raw()),
    };
    let chroma = if coarse_colour { chroma.map(ChromaImage::with_coarse_colour) } else { chroma };
    Ok((luma, chroma))
}

/// Most pixels a frame may have (40 MP: above any lab camera's, below what two cores and a
/// few hundred MB hold).
pub const MAX_FRAME_PIXELS: u64 = 40_000_000;

/// Longest side a frame may have (px).
pub const MAX_FRAME_SIDE: u32 = 16_384;

/// A reader of an image file's bytes whose decoder refuses headers over the frame limits.
fn frame_reader(bytes: &[u8]) -> Result<image::ImageReader<std::io::Cursor<&[u8]>>, String> {
    let mut reader =
        image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(|e| e.to_string())?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_FRAME_SIDE);
    limits.max_image_height = Some(MAX_FRAME_SIDE);
    // 16-bit RGBA, the widest format a camera frame comes in.
    limits.max_alloc = Some(MAX_FRAME_PIXELS * 8);
    reader.limits(limits);
    Ok(reader)
}

/// An image file's width and height from its header alone (nothing decoded).
pub fn frame_dimensions(bytes: &[u8]) -> Result<(u32, u32), String> {
    frame_reader(bytes)?.into_dimensions().map_err(|e| e.to_string())
}

/// Luminance of any decoded image: BT.601 weights on RGB, grey as it is, alpha ignored.
pub fn to_luma(image: &DynamicImage) -> LumaImage {
    const SCALE: f32 = 1.0 / 255.0;
    let (w, h) = (image.width(), image.height());
    let luma_rgb = |r: u8, g: u8, b: u8| (0.299 * f32::from(r) + 0.587 * f32::from(g) + 0.114 * f32::from(b)) * SCALE;
    let data: Vec<f32> = match image {
        DynamicImage::ImageLuma8(g) => g.as_raw().iter().map(|&v| f32::from(v) * SCALE).collect(),
        DynamicImage::ImageLuma16(g) => g.as_raw().iter().map(|&v| f32::from(v) / 65535.0).collect(),
        DynamicImage::ImageRgb8(rgb) => rgb.as_raw().chunks_exact(3).map(|p| luma_rgb(p[0], p[1], p[2])).collect(),
        DynamicImage::ImageRgba8(rgba) => rgba.as_raw().chunks_exact(4).map(|p| luma_rgb(p[0], p[1], p[2])).collect(),
        other => {
            other.to_rgb32f().as_raw().chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).collect()
        }
    };
    // The buffer has exactly w * h values by construction.
    ImageBuffer::from_raw(w, h, data).unwrap_or_else(|| ImageBuffer::new(w, h))
}

impl Sequence {
    /// Opens a sequence folder: reads every camera's `sensor.yaml` and `data.csv` and checks
    /// that the frame files exist. Frames are not decoded.
    pub fn open(root: &Path) -> Result<Self, SequenceError> {
        let entries = std::fs::read_dir(root)
            .map_err(|e| SequenceError::NotAFolder { path: root.to_owned(), reason: e.to_string() })?;
        let (mut dirs, mut skipped) = (Vec::new(), Vec::new());
        for entry in entries {
            let entry = entry.map_err(SequenceError::io(root))?;
            let path = entry.path();
            let yaml = path.join("sensor.yaml");
            if !yaml.is_file() {
                continue;
            }
            let id = entry.file_name().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&yaml).map_err(SequenceError::io(&yaml))?;
            match sensor_yaml::sensor_type(&text) {
                Some(sensor_type) if sensor_type != "camera" => skipped.push(SkippedSensor { id, sensor_type }),
                _ => dirs.push((id, path)),
            }
        }
        skipped.sort_by_cached_key(|s| natural_key(&s.id));
        if dirs.is_empty() {
            let euroc = root.join("mav0");
            if skipped.is_empty() && euroc.is_dir() {
                return Self::open(&euroc);
            }
            let skipped = skipped.iter().map(SkippedSensor::to_string).collect::<Vec<_>>().join(", ");
            return Err(SequenceError::NoCameras { path: root.to_owned(), skipped });
        }
        dirs.sort_by_cached_key(|(name, _)| natural_key(name));
        let streams = dirs.into_iter().map(|(id, dir)| read_stream(&dir, id)).collect::<Result<Vec<_>, _>>()?;
        let cameras = CameraArray::new(streams.iter().map(|s| (s.id.clone(), s.sensor.camera.clone())))
            .map_err(|source| SequenceError::Cameras { path: root.to_owned(), source })?;
        Ok(Self { root: root.to_owned(), streams, cameras, skipped })
    }

    /// The sensor folders that are not cameras (skipped), in name order.
    pub fn skipped_sensors(&self) -> &[SkippedSensor] {
        &self.skipped
    }

    /// The sequence folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The same sequence restricted to the cameras `ids` (in that order): `--cameras`.
    pub fn with_cameras(&self, ids: &[String]) -> Result<Self, SequenceError> {
        let mut streams = Vec::with_capacity(ids.len());
        for id in ids {
            let stream = self
                .streams
                .iter()
                .find(|s| &s.id == id)
                .ok_or_else(|| SequenceError::UnknownCamera { id: id.clone(), known: self.cameras.ids().join(", ") })?;
            streams.push(stream.clone());
        }
        let cameras = CameraArray::new(ids.iter().filter_map(|id| Some((id.clone(), self.cameras.get(id)?.clone()))))
            .map_err(|e| SequenceError::Cameras { path: self.root.clone(), source: e })?;
        Ok(Self { root: self.root.clone(), streams, cameras, skipped: self.skipped.clone() })
    }

    /// The `sensor.yaml` keys the format does not have (ignored), each with the cameras whose
    /// file has it: one entry per key name, for one warning each.
    pub fn ignored_sensor_keys(&self) -> std::collections::BTreeMap<String, Vec<String>> {
        let mut out: std::collections::BTreeMap<String, Vec<String>> = std::collections::BTreeMap::new();
        for stream in &self.streams {
            for key in &stream.sensor.ignored_keys {
                out.entry(key.clone()).or_default().push(stream.id.clone());
            }
        }
        out
    }

    /// The cameras, in sequence order.
    pub fn cameras(&self) -> &CameraArray {
        &self.cameras
    }

    /// The per-camera frame lists.
    pub fn streams(&self) -> &[CameraStream] {
        &self.streams
    }

    /// Decodes one frame of camera `camera` to luminance, checking its size against
    /// `sensor.yaml`.
    pub fn load(&self, camera: usize, frame: &FrameRef) -> Result<LumaImage, SequenceError> {
        Ok(self.load_colour(camera, frame)?.0)
    }

    /// [`Self::load`] with the frame's chromaticity when it is in colour.
    pub fn load_colour(
        &self,
        camera: usize,
        frame: &FrameRef,
    ) -> Result<(LumaImage, Option<ChromaImage>), SequenceError> {
        let stream =
            self.streams.get(camera).ok_or(SequenceError::NoSuchCamera { index: camera, count: self.streams.len() })?;
        let csv = stream.csv_path();
        let bytes = std::fs::read(&frame.file).map_err(SequenceError::io(&frame.file))?;
        let (image, chroma) = decode_frame(&bytes).map_err(|message| SequenceError::Decode {
            file: frame.file.clone(),
            csv: csv.clone(),
            row: frame.row,
            message,
        })?;
        let expected = stream.sensor.camera.resolution();
        if (image.width(), image.height()) != (expected.width, expected.height) {
            return Err(SequenceError::ResolutionMismatch {
                file: frame.file.clone(),
                csv,
                row: frame.row,
                width: image.width(),
                height: image.height(),
                expected_width: expected.width,
                expected_height: expected.height,
            });
        }
        Ok((image, chroma))
    }

    /// Decodes the frames of one frame-set, cameras in parallel; the first frame that cannot
    /// be read fails it (the pipeline's drivers use [`ispace_core::decode_frame_set`], which
    /// leaves such a frame out instead).
    pub fn load_frame_set(&self, set: &FrameSetIndex) -> Result<FrameSet, SequenceError> {
        let (frames, errors) = decode_frame_set(self, set, &mut DecodedFrames::default());
        match errors.into_iter().next() {
            None => Ok(frames),
            Some(error) => Err(match error.into_inner().downcast::<SequenceError>() {
                Ok(error) => *error,
                Err(other) => SequenceError::Source(other.to_string()),
            }),
        }
    }

    /// Path of the ground-truth file (which may not exist).
    pub fn ground_truth_path(&self) -> PathBuf {
        self.root.join("groundtruth").join("data.csv")
    }

    /// The ground truth, when the sequence has `groundtruth/data.csv`.
    pub fn ground_truth(&self) -> Result<Option<Vec<GroundTruthRow>>, SequenceError> {
        let path = self.ground_truth_path();
        if !path.exists() {
            return Ok(None);
        }
        read_ground_truth(&path).map(Some)
    }
}

impl FrameSource for Sequence {
    fn cameras(&self) -> &CameraArray {
        &self.cameras
    }

    fn frame_count(&self, camera: usize) -> usize {
        self.streams.get(camera).map_or(0, |s| s.frames.len())
    }

    fn timestamp_ns(&self, camera: usize, index: usize) -> Option<u64> {
        Some(self.streams.get(camera)?.frames.get(index)?.timestamp_ns)
    }

    fn frame(&self, camera: usize, index: usize) -> Result<Frame, FrameError> {
        let frame = self
            .streams
            .get(camera)
            .and_then(|s| s.frames.get(index))
            .ok_or(SequenceError::NoSuchCamera { index: camera, count: self.streams.len() })
            .map_err(FrameError::new)?;
        let (luma, chroma) = self.load_colour(camera, frame).map_err(FrameError::new)?;
        Ok(Frame { luma, chroma })
    }

    /// The nominal frame period (ns): from the fastest camera's `rate_hz`, else the median
    /// spacing of the timestamps; `None` for a sequence with at most one frame per camera
    /// and no rate.
    fn frame_period_ns(&self) -> Option<u64> {
        let from_rate = self
            .streams
            .iter()
            .filter_map(|s| s.sensor.rate_hz)
            .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
        if let Some(rate) = from_rate {
            return Some((1e9 / rate).round() as u64);
        }
        let mut gaps: Vec<u64> = self
            .streams
            .iter()
            .flat_map(|s| s.frames.windows(2).map(|w| w[1].timestamp_ns - w[0].timestamp_ns))
            .collect();
        if gaps.is_empty() {
            return None;
        }
        let middle = gaps.len() / 2;
        Some(*gaps.select_nth_unstable(middle).1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_of_camera_names() {
        let mut names = vec!["cam10", "cam2", "cam0", "left", "cam1"];
        names.sort_by_cached_key(|n| natural_key(n));
        assert_eq!(names, ["cam0", "cam1", "cam2", "cam10", "left"]);
    }

    #[test]
    fn file_names_must_stay_inside_data() {
        assert!(is_plain_relative("1403636579763555584.png"));
        assert!(is_plain_relative("sub/1.png"));
        for bad in ["../x.png", "/etc/passwd", "a/../../b", "", "./x/../../y"] {
            assert!(!is_plain_relative(bad), "{bad}");
        }
    }

    #[test]
    fn luma_uses_bt601_weights() {
        let rgb = image::RgbImage::from_raw(2, 1, vec![255, 0, 0, 0, 0, 255]).unwrap();
        let luma = to_luma(&DynamicImage::ImageRgb8(rgb));
        assert!((luma.as_raw()[0] - 0.299).abs() < 1e-6);
        assert!((luma.as_raw()[1] - 0.114).abs() < 1e-6);
    }
}

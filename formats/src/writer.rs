//! Writing a sequence: the exact inverse of reading one.
//!
//! Everything is written into a hidden staging folder beside the destination and renamed
//! into place by [`SequenceWriter::finish`], so a crash or an error never leaves a
//! half-written sequence where a reader would find it; dropping an unfinished writer
//! removes the staging folder.

use crate::SequenceError;
use crate::groundtruth::{GroundTruthRow, write_ground_truth};
use crate::sensor_yaml::{self, SensorConfig};
use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{EncodableLayout, ImageBuffer, PixelWithColorType};
use ispace_core::CameraArray;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// How frames are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameFormat {
    /// Lossless PNG (fast compression).
    #[default]
    Png,
    /// JPEG at this quality (1-100).
    Jpeg {
        /// The encoder's quality.
        quality: u8,
    },
}

impl FrameFormat {
    /// JPEG at quality 90: high enough to keep texture, low enough to show the block
    /// artefacts real recordings have.
    pub const JPEG: FrameFormat = FrameFormat::Jpeg { quality: 90 };
}

impl FrameFormat {
    /// The file extension.
    pub fn extension(self) -> &'static str {
        match self {
            FrameFormat::Png => "png",
            FrameFormat::Jpeg { .. } => "jpg",
        }
    }
}

/// Writes an ASL sequence. Frames may be written from several threads at once.
pub struct SequenceWriter {
    destination: PathBuf,
    staging: PathBuf,
    ids: Vec<String>,
    format: FrameFormat,
    rows: Vec<Mutex<Vec<(u64, String)>>>,
    ground_truth: Mutex<Vec<GroundTruthRow>>,
    finished: bool,
}

/// Encodes an image buffer to a file in the given format.
pub fn encode_image<P>(
    path: &Path,
    image: &ImageBuffer<P, Vec<P::Subpixel>>,
    format: FrameFormat,
) -> Result<(), SequenceError>
where
    P: PixelWithColorType,
    [P::Subpixel]: EncodableLayout,
{
    let file = std::fs::File::create(path).map_err(SequenceError::io(path))?;
    let mut out = BufWriter::new(file);
    let encoded = match format {
        FrameFormat::Png => image.write_with_encoder(PngEncoder::new_with_quality(
            &mut out,
            CompressionType::Fast,
            FilterType::Adaptive,
        )),
        FrameFormat::Jpeg { quality } => {
            image.write_with_encoder(JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100)))
        }
    };
    encoded.map_err(|e| SequenceError::Encode { path: path.to_owned(), message: e.to_string() })?;
    out.flush().map_err(SequenceError::io(path))
}

/// An RGB image as JPEG bytes at `quality` (1-100): the workspace's one in-memory JPEG
/// encoder (frames decoded from video for the server, rendered demo frames, the page's
/// latest images). Not generic, so it is compiled with this crate's optimisation.
pub fn encode_jpeg(rgb: &image::RgbImage, quality: u8) -> Result<Vec<u8>, image::ImageError> {
    let mut bytes = Vec::with_capacity(rgb.as_raw().len() / 8);
    JpegEncoder::new_with_quality(&mut bytes, quality.clamp(1, 100)).encode_image(rgb)?;
    Ok(bytes)
}

impl SequenceWriter {
    /// Starts a sequence at `destination` (which must not exist, or be an empty folder) with
    /// one camera folder per `(id, sensor.yaml)` pair. Ids must be valid camera ids.
    pub fn create(
        destination: &Path,
        cameras: &[(String, SensorConfig)],
        format: FrameFormat,
    ) -> Result<Self, SequenceError> {
        // Validates the ids (plain names, unique) before anything touches the disk.
        CameraArray::new(cameras.iter().map(|(id, s)| (id.clone(), s.camera.clone())))
            .map_err(|source| SequenceError::Cameras { path: destination.to_owned(), source })?;
        if destination.exists() {
            let empty = std::fs::read_dir(destination).map_err(SequenceError::io(destination))?.next().is_none();
            if !empty || !destination.is_dir() {
                return Err(SequenceError::OutputExists { path: destination.to_owned() });
            }
        }
        let name = destination.file_name().map_or_else(|| "sequence".into(), |n| n.to_string_lossy().into_owned());
        let parent = match destination.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(SequenceError::io(&parent))?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(SequenceError::io(&staging))?;
        }
        let writer = Self {
            destination: destination.to_owned(),
            staging,
            ids: cameras.iter().map(|(id, _)| id.clone()).collect(),
            format,
            rows: cameras.iter().map(|_| Mutex::new(Vec::new())).collect(),
            ground_truth: Mutex::new(Vec::new()),
            finished: false,
        };
        for (id, config) in cameras {
            let data = writer.staging.join(id).join("data");
            std::fs::create_dir_all(&data).map_err(SequenceError::io(&data))?;
            sensor_yaml::write(&writer.staging.join(id).join("sensor.yaml"), config)?;
        }
        Ok(writer)
    }

    /// The staging folder, for side files (they are moved into place with the sequence).
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    /// Writes one frame of camera `camera` (index into the array) as `data/<timestamp>.<ext>`.
    pub fn write_frame<P>(
        &self,
        camera: usize,
        timestamp_ns: u64,
        image: &ImageBuffer<P, Vec<P::Subpixel>>,
    ) -> Result<(), SequenceError>
    where
        P: PixelWithColorType,
        [P::Subpixel]: EncodableLayout,
    {
        let (Some(id), Some(rows)) = (self.ids.get(camera), self.rows.get(camera)) else {
            return Err(SequenceError::NoSuchCamera { index: camera, count: self.ids.len() });
        };
        let name = format!("{timestamp_ns}.{}", self.format.extension());
        encode_image(&self.staging.join(id).join("data").join(&name), image, self.format)?;
        rows.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push((timestamp_ns, name));
        Ok(())
    }

    /// Writes one frame of camera `camera` that is already encoded (a camera's JPEG, say) as
    /// `data/<timestamp>.<extension>`, byte for byte.
    pub fn write_encoded(
        &self,
        camera: usize,
        timestamp_ns: u64,
        bytes: &[u8],
        extension: &str,
    ) -> Result<(), SequenceError> {
        let (Some(id), Some(rows)) = (self.ids.get(camera), self.rows.get(camera)) else {
            return Err(SequenceError::NoSuchCamera { index: camera, count: self.ids.len() });
        };
        let name = format!("{timestamp_ns}.{extension}");
        let path = self.staging.join(id).join("data").join(&name);
        std::fs::write(&path, bytes).map_err(SequenceError::io(&path))?;
        rows.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push((timestamp_ns, name));
        Ok(())
    }

    /// Adds ground-truth rows (written, sorted by time and robot, by [`Self::finish`]).
    pub fn add_ground_truth(&self, rows: &[GroundTruthRow]) {
        self.ground_truth.lock().unwrap_or_else(std::sync::PoisonError::into_inner).extend_from_slice(rows);
    }

    /// Writes every `data.csv` and the ground truth, then moves the sequence into place.
    pub fn finish(mut self) -> Result<PathBuf, SequenceError> {
        for (id, rows) in self.ids.iter().zip(&self.rows) {
            let mut rows = std::mem::take(&mut *rows.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
            rows.sort();
            let mut text = String::from("#timestamp [ns],filename\n");
            for (timestamp, name) in rows {
                text.push_str(&format!("{timestamp},{name}\n"));
            }
            let path = self.staging.join(id).join("data.csv");
            std::fs::write(&path, text).map_err(SequenceError::io(&path))?;
        }
        let mut truth =
            std::mem::take(&mut *self.ground_truth.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
        if !truth.is_empty() {
            truth.sort_by_key(|r| (r.timestamp_ns, r.robot));
            let dir = self.staging.join("groundtruth");
            std::fs::create_dir_all(&dir).map_err(SequenceError::io(&dir))?;
            write_ground_truth(&dir.join("data.csv"), &truth)?;
        }
        if self.destination.exists() {
            // An empty folder was allowed at creation; rename needs it gone.
            std::fs::remove_dir(&self.destination).map_err(SequenceError::io(&self.destination))?;
        }
        std::fs::rename(&self.staging, &self.destination).map_err(SequenceError::io(&self.destination))?;
        self.finished = true;
        Ok(self.destination.clone())
    }
}

impl Drop for SequenceWriter {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

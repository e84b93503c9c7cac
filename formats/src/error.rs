//! Errors of reading and writing recorded sequences.

use crate::sensor_yaml::SensorYamlError;
use std::path::PathBuf;
use thiserror::Error;

/// Why a sequence (or a part of it) cannot be read or written. Every variant names the file,
/// and the row where a CSV row is at fault.
#[derive(Debug, Error)]
pub enum SequenceError {
    /// The sequence folder does not exist or is not a folder.
    #[error("{}: not a sequence folder ({reason})", path.display())]
    NotAFolder {
        /// The folder given.
        path: PathBuf,
        /// What the file system said.
        reason: String,
    },
    /// No sub-folder holds a camera's `sensor.yaml`.
    #[error("{}: no camera folders (a folder holding sensor.yaml, such as cam0/){}", path.display(),
        if skipped.is_empty() { String::new() } else { format!("; skipped, not cameras: {skipped}") })]
    NoCameras {
        /// The sequence folder.
        path: PathBuf,
        /// The sensor folders that are not cameras (`imu0 (imu), leica0 (position)`), or empty.
        skipped: String,
    },
    /// The camera folders do not form a valid camera array (duplicate or unusable ids).
    #[error("{}: {source}", path.display())]
    Cameras {
        /// The sequence folder.
        path: PathBuf,
        /// What is wrong with the ids.
        source: ispace_core::ArrayError,
    },
    /// A camera asked for by id is not in the sequence.
    #[error("no camera {id:?} in the sequence (it has {known})")]
    UnknownCamera {
        /// The id asked for.
        id: String,
        /// The ids the sequence has.
        known: String,
    },
    /// A frame failed for a reason that is not the sequence's own.
    #[error("{0}")]
    Source(String),
    /// A camera's `sensor.yaml` is unusable.
    #[error(transparent)]
    Sensor(#[from] SensorYamlError),
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A CSV row cannot be parsed.
    #[error("{} row {row}: {problem}", path.display())]
    BadRow {
        /// The CSV file.
        path: PathBuf,
        /// Line number in the file (1-based).
        row: u64,
        /// What is wrong.
        problem: String,
    },
    /// A `data.csv` row names a frame file that does not exist.
    #[error("{} row {row}: frame file {} does not exist", csv.display(), file.display())]
    MissingFrame {
        /// The `data.csv`.
        csv: PathBuf,
        /// Line number.
        row: u64,
        /// The missing file.
        file: PathBuf,
    },
    /// A `data.csv` row's file name leaves the camera's `data/` folder.
    #[error("{} row {row}: file name {name:?} must be a plain relative path inside data/", csv.display())]
    UnsafeFileName {
        /// The `data.csv`.
        csv: PathBuf,
        /// Line number.
        row: u64,
        /// The file name given.
        name: String,
    },
    /// Timestamps of one camera do not strictly increase.
    #[error("{} row {row}: timestamp {timestamp_ns} does not follow {previous_ns}", csv.display())]
    TimestampOrder {
        /// The `data.csv`.
        csv: PathBuf,
        /// Line number.
        row: u64,
        /// The row's timestamp.
        timestamp_ns: u64,
        /// The previous row's timestamp.
        previous_ns: u64,
    },
    /// A frame file is not a decodable PNG or JPEG.
    #[error("{} (row {row} of {}): cannot decode image: {message}", file.display(), csv.display())]
    Decode {
        /// The frame file.
        file: PathBuf,
        /// The `data.csv` naming it.
        csv: PathBuf,
        /// Line number.
        row: u64,
        /// What the decoder said.
        message: String,
    },
    /// A frame's size differs from its camera's `sensor.yaml`.
    #[error(
        "{} (row {row} of {}): image is {width}x{height} but sensor.yaml says {expected_width}x{expected_height}",
        file.display(), csv.display()
    )]
    ResolutionMismatch {
        /// The frame file.
        file: PathBuf,
        /// The `data.csv` naming it.
        csv: PathBuf,
        /// Line number.
        row: u64,
        /// Decoded width.
        width: u32,
        /// Decoded height.
        height: u32,
        /// Width from `sensor.yaml`.
        expected_width: u32,
        /// Height from `sensor.yaml`.
        expected_height: u32,
    },
    /// Writing into a folder that already has content.
    #[error("{}: already exists and is not empty; choose another folder or remove it", path.display())]
    OutputExists {
        /// The folder.
        path: PathBuf,
    },
    /// Encoding a frame for writing failed.
    #[error("{}: cannot encode image: {message}", path.display())]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// What the encoder said.
        message: String,
    },
    /// A camera index that the sequence does not have.
    #[error("no camera with index {index} (the sequence has {count})")]
    NoSuchCamera {
        /// The index asked for.
        index: usize,
        /// How many cameras there are.
        count: usize,
    },
}

impl SequenceError {
    /// Maps an I/O error on `path` to [`SequenceError::Io`] naming it.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }
}

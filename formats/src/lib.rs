//! The files ispace reads and writes: recordings, calibrations, ground truth and its JSON.
//!
//! Architecture invariant: formats turn bytes into `ispace-core` data and back; they know
//! nothing of the pipeline, the server or the fixtures' scenes.
//!
//! This crate owns
//! - [`Sequence`]: an EuRoC/ASL recording opened from disk, a [`ispace_core::FrameSource`]
//!   (frames decoded on demand, checked against `sensor.yaml`), and [`SequenceWriter`], which
//!   stages a sequence into a hidden folder and renames it on success;
//! - [`sensor_yaml`]: reading and writing a camera's `sensor.yaml`, with errors that name the
//!   file and the field;
//! - [`calibrations`]: calibrations written by other tools (Kalibr, OpenCV, ROS, EuRoC) read
//!   into cameras and rigs;
//! - [`mcap_input`]: ROS 2 recordings (MCAP, CDR `sensor_msgs` images) read into a sequence;
//! - `groundtruth/data.csv` ([`read_ground_truth`], [`write_ground_truth`]);
//! - [`truth`]: the side folder of a rendered fixture (true masks and depth maps);
//! - [`json`]: the trajectory and hull JSON;
//! - [`trajectory_files`]: trajectories for evaluation tools (TUM per robot, CSV).

mod asl;
pub mod calibrations;
mod error;
mod groundtruth;
pub mod json;
pub mod mcap_input;
pub mod sensor_yaml;
pub mod trajectory_files;
pub mod truth;
mod writer;

pub use asl::{
    CameraStream, FrameRef, MAX_FRAME_PIXELS, MAX_FRAME_SIDE, Sequence, SkippedSensor, decode_frame, frame_dimensions,
    to_luma,
};
pub use error::SequenceError;
pub use groundtruth::{
    GROUND_TRUTH_HEADER, GroundTruthRow, format_ground_truth, parse_ground_truth, read_ground_truth, write_ground_truth,
};
pub use writer::{FrameFormat, SequenceWriter, encode_image, encode_jpeg};

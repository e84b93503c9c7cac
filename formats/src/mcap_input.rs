//! ROS 2 recordings in MCAP (rosbag2's default format): the cameras' images read into an
//! ASL sequence, so that every tool that reads recordings reads them.
//!
//! Images are `sensor_msgs/msg/CompressedImage` (JPEG or PNG, written byte for byte) and
//! `sensor_msgs/msg/Image` (`mono8`, `rgb8`, `bgr8`, written as PNG), CDR-encoded as
//! `ros2 bag record` writes them; a frame's time is its header stamp, so frame-sets are
//! grouped as a recording's frames are. A topic's camera is its first namespace
//! (`/cam0/image_raw/compressed` is `cam0`) unless the caller names the topic of a camera.
//! `sensor_msgs/msg/CameraInfo` topics are checked against the calibration: a different
//! image size, camera matrix or distortion is an error, not a silent mix of two
//! calibrations. The file is read as a stream: memory holds one chunk, not the recording.

use crate::sensor_yaml::SensorConfig;
use crate::{FrameFormat, SequenceError, SequenceWriter};
use byteorder::{BigEndian, LittleEndian};
use ispace_core::DistortionModel;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// When the image was taken.
    pub stamp: Time,
    /// The camera's optical frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png` (image_transport writes e.g. `rgb8; jpeg compressed bgr8`).
    pub format: String,
    /// The encoded image.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`mono8`, `rgb8`, `bgr8`, ...).
    pub encoding: String,
    /// Byte order of multi-byte pixels.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, row by row.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether to rectify it.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and frame.
    pub header: Header,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`.
    pub distortion_model: String,
    /// Distortion coefficients (OpenCV order).
    pub d: Vec<f64>,
    /// Camera matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection matrix of the rectified image.
    pub p: [f64; 12],
    /// Binning.
    pub binning_x: u32,
    /// Binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

/// Schema names of the messages read.
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// See [`COMPRESSED_IMAGE`].
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// See [`COMPRESSED_IMAGE`].
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";

/// Why an MCAP recording cannot be read. Every variant names the file.
#[derive(Debug, Error)]
pub enum McapError {
    /// The file cannot be opened.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not MCAP, or truncated, or corrupt.
    #[error("{}: not a readable MCAP file: {message}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        message: String,
    },
    /// A message that does not decode as its schema says.
    #[error("{}: topic {topic}, message {index}: {message}", path.display())]
    Message {
        /// The file.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its index among the topic's messages (0-based).
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// A camera of the calibration that no topic feeds.
    #[error("{}: no image topic for camera {camera} (image topics: {topics}); name it with --topic {camera}=/TOPIC", path.display())]
    NoTopic {
        /// The file.
        path: PathBuf,
        /// The camera.
        camera: String,
        /// The image topics there are.
        topics: String,
    },
    /// Two image topics for one camera.
    #[error("{}: camera {camera} has two image topics ({first}, {second}); choose one with --topic {camera}=/TOPIC", path.display())]
    TwoTopics {
        /// The file.
        path: PathBuf,
        /// The camera.
        camera: String,
        /// One topic.
        first: String,
        /// The other.
        second: String,
    },
    /// A `--topic` for a camera the calibration does not have, or a topic the file lacks.
    #[error("{}: {problem}", path.display())]
    BadTopic {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A CameraInfo that disagrees with the calibration.
    #[error("{}: topic {topic}: {detail}", path.display())]
    CameraInfoMismatch {
        /// The file.
        path: PathBuf,
        /// The CameraInfo topic.
        topic: String,
        /// Which camera and field, the topic's value and the calibration's.
        detail: String,
    },
    /// Writing the sequence failed.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
}

/// What was read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct McapImport {
    /// Per camera: its topic and how many frames it gave.
    pub cameras: Vec<(String, String, usize)>,
    /// Image topics of cameras the calibration does not have (not read).
    pub skipped_topics: Vec<String>,
    /// CameraInfo messages checked against the calibration.
    pub camera_infos_checked: usize,
    /// Frames dropped because their camera already had a frame with the same stamp.
    pub duplicate_stamps: usize,
}

/// Decodes a CDR message (its 4-byte encapsulation header first: CDR little or big endian).
pub fn decode_cdr<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<T, String> {
    let (header, body) = data.split_at_checked(4).ok_or("shorter than the CDR encapsulation header")?;
    let result = match (header[0], header[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (a, b) => return Err(format!("encapsulation {a:#04x} {b:#04x} is not plain CDR")),
    };
    result.map(|(value, _)| value).map_err(|e| e.to_string())
}

/// Encodes a message as CDR little endian with its encapsulation header (as ROS 2 writes it).
pub fn encode_cdr<T: Serialize>(value: &T) -> Result<Vec<u8>, String> {
    let body = cdr_encoding::to_vec::<T, LittleEndian>(value).map_err(|e| e.to_string())?;
    let mut out = vec![0, 1, 0, 0];
    out.extend(body);
    Ok(out)
}

/// The camera a topic belongs to by default: its first namespace.
pub fn topic_camera(topic: &str) -> Option<&str> {
    topic.trim_start_matches('/').split('/').next().filter(|s| !s.is_empty())
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Compressed,
    Raw,
    Info,
}

fn stamp_ns(stamp: &Time) -> Result<u64, String> {
    let sec = u64::try_from(stamp.sec).map_err(|_| format!("negative stamp {} s", stamp.sec))?;
    if stamp.nanosec >= 1_000_000_000 {
        return Err(format!("stamp nanosec {} is not below 1e9", stamp.nanosec));
    }
    Ok(sec * 1_000_000_000 + u64::from(stamp.nanosec))
}

/// A raw image as an 8-bit buffer, its size checked.
fn raw_pixels(image: &Image) -> Result<image::DynamicImage, String> {
    let channels = match image.encoding.as_str() {
        "mono8" | "8UC1" => 1,
        "rgb8" | "bgr8" => 3,
        other => return Err(format!("encoding {other:?} is not one of mono8, rgb8, bgr8")),
    };
    let (w, h) = (image.width as usize, image.height as usize);
    let row = w * channels;
    let step = image.step as usize;
    if step < row || image.data.len() < step * h.saturating_sub(1) + row {
        return Err(format!("{} bytes for {w}x{h} {} with step {step}", image.data.len(), image.encoding));
    }
    let mut pixels = Vec::with_capacity(row * h);
    for y in 0..h {
        pixels.extend_from_slice(&image.data[y * step..y * step + row]);
    }
    let too_small = || "pixel buffer does not match its size".to_owned();
    Ok(match image.encoding.as_str() {
        "rgb8" => image::RgbImage::from_raw(image.width, image.height, pixels).ok_or_else(too_small)?.into(),
        "bgr8" => {
            for p in pixels.chunks_exact_mut(3) {
                p.swap(0, 2);
            }
            image::RgbImage::from_raw(image.width, image.height, pixels).ok_or_else(too_small)?.into()
        }
        _ => image::GrayImage::from_raw(image.width, image.height, pixels).ok_or_else(too_small)?.into(),
    })
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()) + 1e-9
}

/// Checks a CameraInfo against the camera's calibration; the first disagreement as (field,
/// found, expected).
fn check_info(info: &CameraInfo, config: &SensorConfig) -> Option<(String, String, String)> {
    let camera = &config.camera;
    let r = camera.resolution();
    if (info.width, info.height) != (r.width, r.height) {
        return Some((
            "image size".into(),
            format!("{}x{}", info.width, info.height),
            format!("{}x{}", r.width, r.height),
        ));
    }
    let i = camera.intrinsics();
    let expected_k = [i.fu, 0.0, i.cu, 0.0, i.fv, i.cv, 0.0, 0.0, 1.0];
    if !info.k.iter().zip(&expected_k).all(|(a, b)| close(*a, *b)) {
        return Some(("camera matrix K".into(), format!("{:?}", info.k), format!("{expected_k:?}")));
    }
    let d = camera.distortion();
    let (model, expected_d, model_ok) = match d.model {
        DistortionModel::RadialTangential => (
            "plumb_bob",
            vec![d.k1, d.k2, d.p1, d.p2, d.k3],
            matches!(info.distortion_model.as_str(), "plumb_bob" | "rational_polynomial" | ""),
        ),
        DistortionModel::Equidistant => {
            ("equidistant", vec![d.k1, d.k2, d.k3, d.k4], info.distortion_model == "equidistant")
        }
    };
    let given = |k: usize| info.d.get(k).copied().unwrap_or(0.0);
    let extra_zero = info.d.iter().skip(expected_d.len()).all(|x| *x == 0.0);
    if !model_ok || !extra_zero || !expected_d.iter().enumerate().all(|(k, e)| close(given(k), *e)) {
        return Some((
            "distortion".into(),
            format!("{} {:?}", info.distortion_model, info.d),
            format!("{model} {expected_d:?}"),
        ));
    }
    None
}

/// Reads the camera images of `mcap` into a new ASL sequence at `out` with the cameras of
/// `calibration`. `topics` names a camera's topic (`cam0` -> `/left/image_raw`) where the
/// first namespace does not say it.
pub fn mcap_to_sequence(
    mcap: &Path,
    calibration: &[(String, SensorConfig)],
    topics: &[(String, String)],
    out: &Path,
) -> Result<McapImport, McapError> {
    let read_error = |message: String| McapError::Read { path: mcap.to_owned(), message };
    for (camera, topic) in topics {
        if !calibration.iter().any(|(id, _)| id == camera) {
            return Err(McapError::BadTopic {
                path: mcap.to_owned(),
                problem: format!("--topic {camera}={topic}: the calibration has no camera {camera}"),
            });
        }
    }
    let file = std::fs::File::open(mcap).map_err(|source| McapError::Io { path: mcap.to_owned(), source })?;
    let writer = SequenceWriter::create(out, calibration, FrameFormat::Png)?;
    let index_of = |id: &str| calibration.iter().position(|(c, _)| c == id);
    // Per channel id: its kind and camera index (None: not read).
    let mut channels: BTreeMap<u16, Option<(Kind, usize)>> = BTreeMap::new();
    let mut image_topic: Vec<Option<String>> = vec![None; calibration.len()];
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut stamps: Vec<std::collections::BTreeSet<u64>> = vec![Default::default(); calibration.len()];
    let mut report = McapImport::default();
    let mut all_image_topics: Vec<String> = Vec::new();
    for message in mcap::io::MessageReader::new(std::io::BufReader::new(file)) {
        let message = message.map_err(|e| read_error(e.to_string()))?;
        let channel = &message.channel;
        let topic = channel.topic.as_str();
        let decision = match channels.get(&channel.id) {
            Some(decision) => *decision,
            None => {
                let schema = channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or_default();
                let kind = match schema {
                    COMPRESSED_IMAGE => Some(Kind::Compressed),
                    IMAGE => Some(Kind::Raw),
                    CAMERA_INFO => Some(Kind::Info),
                    _ => None,
                };
                if kind.is_some_and(|k| k != Kind::Info) {
                    all_image_topics.push(topic.to_owned());
                }
                let named = topics.iter().find(|(_, t)| t == topic).map(|(c, _)| c.as_str());
                // A camera whose topic is named takes only that topic's images.
                let default = topic_camera(topic).filter(|c| !topics.iter().any(|(named, _)| named == c));
                let camera = match kind {
                    Some(Kind::Info) => named.or(topic_camera(topic)),
                    Some(_) => named.or(default),
                    None => None,
                };
                let decision = match (kind, camera.and_then(index_of)) {
                    (Some(kind), Some(index)) => {
                        if channel.message_encoding != "cdr" {
                            return Err(McapError::Message {
                                path: mcap.to_owned(),
                                topic: topic.to_owned(),
                                index: 0,
                                message: format!("message encoding {:?}, not cdr", channel.message_encoding),
                            });
                        }
                        if kind != Kind::Info {
                            if let Some(first) = &image_topic[index] {
                                return Err(McapError::TwoTopics {
                                    path: mcap.to_owned(),
                                    camera: calibration[index].0.clone(),
                                    first: first.clone(),
                                    second: topic.to_owned(),
                                });
                            }
                            image_topic[index] = Some(topic.to_owned());
                        }
                        Some((kind, index))
                    }
                    (Some(Kind::Info), None) => None,
                    (Some(_), None) => {
                        report.skipped_topics.push(topic.to_owned());
                        None
                    }
                    (None, _) => None,
                };
                channels.insert(channel.id, decision);
                decision
            }
        };
        let Some((kind, camera)) = decision else { continue };
        let count = counts.entry(topic.to_owned()).or_default();
        let index = *count;
        *count += 1;
        let bad =
            |message: String| McapError::Message { path: mcap.to_owned(), topic: topic.to_owned(), index, message };
        let config = &calibration[camera].1;
        let expected = config.camera.resolution();
        match kind {
            Kind::Info => {
                let info: CameraInfo = decode_cdr(&message.data).map_err(bad)?;
                if let Some((field, found, expected)) = check_info(&info, config) {
                    let id = &calibration[camera].0;
                    return Err(McapError::CameraInfoMismatch {
                        path: mcap.to_owned(),
                        topic: topic.to_owned(),
                        detail: format!("camera {id}'s {field} is {found}, the calibration says {expected}"),
                    });
                }
                report.camera_infos_checked += 1;
            }
            Kind::Compressed => {
                let image: CompressedImage = decode_cdr(&message.data).map_err(bad)?;
                let t = stamp_ns(&image.header.stamp).map_err(bad)?;
                let extension = if image.data.starts_with(&[0xff, 0xd8]) {
                    "jpg"
                } else if image.data.starts_with(b"\x89PNG") {
                    "png"
                } else {
                    return Err(bad(format!("format {:?}: the data is neither JPEG nor PNG", image.format)));
                };
                if !stamps[camera].insert(t) {
                    report.duplicate_stamps += 1;
                    continue;
                }
                writer.write_encoded(camera, t, &image.data, extension)?;
            }
            Kind::Raw => {
                let image: Image = decode_cdr(&message.data).map_err(bad)?;
                let t = stamp_ns(&image.header.stamp).map_err(bad)?;
                if (image.width, image.height) != (expected.width, expected.height) {
                    return Err(bad(format!(
                        "image is {}x{}, camera {} is {}x{}",
                        image.width, image.height, calibration[camera].0, expected.width, expected.height
                    )));
                }
                let pixels = raw_pixels(&image).map_err(bad)?;
                if !stamps[camera].insert(t) {
                    report.duplicate_stamps += 1;
                    continue;
                }
                let mut png = Vec::new();
                pixels
                    .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .map_err(|e| bad(format!("encoding it as PNG: {e}")))?;
                writer.write_encoded(camera, t, &png, "png")?;
            }
        }
    }
    for (index, (camera, _)) in calibration.iter().enumerate() {
        let Some(topic) = &image_topic[index] else {
            return Err(McapError::NoTopic {
                path: mcap.to_owned(),
                camera: camera.clone(),
                topics: if all_image_topics.is_empty() { "none".into() } else { all_image_topics.join(", ") },
            });
        };
        report.cameras.push((camera.clone(), topic.clone(), stamps[index].len()));
    }
    for (camera, topic) in topics {
        if !all_image_topics.contains(topic) {
            return Err(McapError::BadTopic {
                path: mcap.to_owned(),
                problem: format!("--topic {camera}={topic}: the file has no image topic {topic}"),
            });
        }
    }
    writer.finish()?;
    Ok(report)
}

const HEADER_DEFINITIONS: &str = "================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// The `ros2msg` definition of a schema, as rosbag2 stores it.
fn schema_text(name: &str) -> String {
    let own = match name {
        COMPRESSED_IMAGE => "std_msgs/Header header\nstring format\nuint8[] data\n",
        IMAGE => {
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"
        }
        _ => {
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n================================================================================\nMSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
        }
    };
    format!("{own}{HEADER_DEFINITIONS}")
}

/// How [`sequence_to_mcap`] writes a camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageMessage {
    /// `/<id>/image_raw/compressed`: the frame file's bytes (JPEG or PNG).
    Compressed,
    /// `/<id>/image_raw`: the decoded pixels as `rgb8` (`mono8` for grey frames).
    Raw,
}

/// Writes an ASL sequence as a ROS 2 MCAP recording (chunked, zstd, indexed): per camera its
/// images (`image(id)` says which message) and a `/<id>/camera_info` per frame, stamped
/// with the frames' timestamps. The inverse of [`mcap_to_sequence`] up to the file names.
pub fn sequence_to_mcap(
    sequence: &crate::Sequence,
    out: &Path,
    image: &dyn Fn(&str) -> ImageMessage,
) -> Result<(), McapError> {
    let io = |source: std::io::Error| McapError::Io { path: out.to_owned(), source };
    let write_error = |e: mcap::McapError| McapError::Read { path: out.to_owned(), message: e.to_string() };
    let temporary = out.with_extension("mcap.partial");
    let file = std::fs::File::create(&temporary).map_err(io)?;
    let mut writer =
        mcap::WriteOptions::new().profile("ros2").create(std::io::BufWriter::new(file)).map_err(write_error)?;
    let mut schema = |name: &str| writer.add_schema(name, "ros2msg", schema_text(name).as_bytes());
    let (compressed, raw, info) = (
        schema(COMPRESSED_IMAGE).map_err(write_error)?,
        schema(IMAGE).map_err(write_error)?,
        schema(CAMERA_INFO).map_err(write_error)?,
    );
    let metadata = BTreeMap::new();
    let mut messages: Vec<(u64, u16, Vec<u8>)> = Vec::new();
    for stream in sequence.streams() {
        let kind = image(&stream.id);
        let (topic, schema_id) = match kind {
            ImageMessage::Compressed => (format!("/{}/image_raw/compressed", stream.id), compressed),
            ImageMessage::Raw => (format!("/{}/image_raw", stream.id), raw),
        };
        let image_channel = writer.add_channel(schema_id, &topic, "cdr", &metadata).map_err(write_error)?;
        let info_channel =
            writer.add_channel(info, &format!("/{}/camera_info", stream.id), "cdr", &metadata).map_err(write_error)?;
        let camera = &stream.sensor.camera;
        for frame in &stream.frames {
            let t = frame.timestamp_ns;
            let header = Header {
                stamp: Time {
                    sec: i32::try_from(t / 1_000_000_000).unwrap_or(i32::MAX),
                    nanosec: (t % 1_000_000_000) as u32,
                },
                frame_id: format!("{}_optical_frame", stream.id),
            };
            let bytes =
                std::fs::read(&frame.file).map_err(|source| McapError::Io { path: frame.file.clone(), source })?;
            let encoded = match kind {
                ImageMessage::Compressed => {
                    let format = if bytes.starts_with(&[0xff, 0xd8]) { "jpeg" } else { "png" };
                    encode_cdr(&CompressedImage { header: header.clone(), format: format.into(), data: bytes })
                }
                ImageMessage::Raw => {
                    let decoded = image::load_from_memory(&bytes).map_err(|e| McapError::Message {
                        path: frame.file.clone(),
                        topic: topic.clone(),
                        index: 0,
                        message: e.to_string(),
                    })?;
                    let (w, h) = (decoded.width(), decoded.height());
                    let (encoding, step, data) = if decoded.color().has_color() {
                        ("rgb8", 3 * w, decoded.to_rgb8().into_raw())
                    } else {
                        ("mono8", w, decoded.to_luma8().into_raw())
                    };
                    encode_cdr(&Image {
                        header: header.clone(),
                        height: h,
                        width: w,
                        encoding: encoding.into(),
                        is_bigendian: 0,
                        step,
                        data,
                    })
                }
            }
            .map_err(|message| McapError::Message {
                path: out.to_owned(),
                topic: topic.clone(),
                index: 0,
                message,
            })?;
            messages.push((t, image_channel, encoded));
            let (i, d, r) = (camera.intrinsics(), camera.distortion(), camera.resolution());
            let k = [i.fu, 0.0, i.cu, 0.0, i.fv, i.cv, 0.0, 0.0, 1.0];
            let camera_info = CameraInfo {
                header,
                height: r.height,
                width: r.width,
                distortion_model: match d.model {
                    DistortionModel::RadialTangential => "plumb_bob".into(),
                    DistortionModel::Equidistant => "equidistant".into(),
                },
                d: match d.model {
                    DistortionModel::RadialTangential => vec![d.k1, d.k2, d.p1, d.p2, d.k3],
                    DistortionModel::Equidistant => vec![d.k1, d.k2, d.k3, d.k4],
                },
                k,
                r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: [i.fu, 0.0, i.cu, 0.0, 0.0, i.fv, i.cv, 0.0, 0.0, 0.0, 1.0, 0.0],
                binning_x: 0,
                binning_y: 0,
                roi: RegionOfInterest { x_offset: 0, y_offset: 0, height: 0, width: 0, do_rectify: false },
            };
            let encoded = encode_cdr(&camera_info).map_err(|message| McapError::Message {
                path: out.to_owned(),
                topic: topic.clone(),
                index: 0,
                message,
            })?;
            messages.push((t, info_channel, encoded));
        }
    }
    // In time order, as a recorder logs them.
    messages.sort_by_key(|(t, channel, _)| (*t, *channel));
    for (sequence_number, (t, channel_id, data)) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: *channel_id,
            sequence: u32::try_from(sequence_number).unwrap_or(u32::MAX),
            log_time: *t,
            publish_time: *t,
        };
        writer.write_to_known_channel(&header, data).map_err(write_error)?;
    }
    writer.finish().map_err(write_error)?;
    drop(writer);
    std::fs::rename(&temporary, out).map_err(io)
}

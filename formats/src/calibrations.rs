//! Camera calibrations written by other tools, read into ispace's camera model: Kalibr
//! camchains, OpenCV FileStorage (YAML and XML), ROS `camera_info` YAML and EuRoC
//! `sensor.yaml`.
//!
//! Each file gives the lenses (intrinsics, radial-tangential distortion, resolution) and,
//! where the tool knows it, where the cameras sit relative to each other (a *rig*: Kalibr's
//! chain of `T_cn_cnm1`, composed from `cam0`; EuRoC's `T_BS`, the body frame). None of them
//! knows the room: the caller places each rig in the world (a given camera pose or
//! landmarks). Lenses are radial-tangential or equidistant (fisheye: Kalibr's and ROS's
//! `equidistant`, OpenCV's `fisheye_model: 1`). What the camera model cannot represent
//! (omnidirectional models, rational or thin-prism coefficients, skew, a rolling shutter) is
//! refused naming the file and the key, never turned silently into a different camera. Keys a format has and ispace does not
//! use are known; any other key is listed in [`ImportedFile::ignored_keys`].

use crate::sensor_yaml;
use ispace_core::{Camera, CameraError, Distortion, Intrinsics, Resolution, pose_from_matrix};
use nalgebra::{IsometryMatrix3, Matrix4};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The tool that wrote a calibration file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationFormat {
    /// Kalibr's `camchain.yaml` (or `camchain-imucam.yaml`).
    Kalibr,
    /// OpenCV's FileStorage, YAML or XML (`camera_matrix`, `distortion_coefficients`).
    OpenCv,
    /// ROS `camera_info` YAML (`camera_calibration_parsers`).
    Ros,
    /// A EuRoC/ASL `sensor.yaml`.
    Euroc,
}

impl CalibrationFormat {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Kalibr => "kalibr",
            Self::OpenCv => "opencv",
            Self::Ros => "ros",
            Self::Euroc => "euroc",
        }
    }
}

/// One camera of an imported file.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedCamera {
    /// The camera's id (Kalibr's `camN`, else the one the caller gave).
    pub id: String,
    /// The lens, posed in its rig's frame (`world_from_camera` is `rig_from_camera`), or at
    /// the identity when the file relates it to no other camera.
    pub camera: Camera,
    /// The rig the camera belongs to (a name unique to the file's frame), when the file
    /// gives its pose relative to other cameras.
    pub rig: Option<String>,
    /// Frame rate (Hz), when the file gives one.
    pub rate_hz: Option<f64>,
}

/// What one file gave.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedFile {
    /// The format it was read as.
    pub format: CalibrationFormat,
    /// Its cameras, in the file's order.
    pub cameras: Vec<ImportedCamera>,
    /// Keys the format does not have (ignored), as `cam1.some_key`.
    pub ignored_keys: Vec<String>,
}

/// Why a calibration file cannot be imported. Every variant names the file.
#[derive(Debug, Error)]
pub enum ImportError {
    /// The file cannot be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the file system said.
        source: std::io::Error,
    },
    /// Not YAML or XML.
    #[error("{}: not a calibration file: {message}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// Not recognisably any supported tool's file.
    #[error(
        "{}: cannot tell which tool wrote this file (no Kalibr cam0, OpenCV camera_matrix, ROS camera_info or EuRoC T_BS keys); give --format",
        path.display()
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// A key the format requires is absent.
    #[error("{}: key `{key}` is missing", path.display())]
    Missing {
        /// The file.
        path: PathBuf,
        /// The key (`cam1.intrinsics`).
        key: String,
    },
    /// A value has the wrong type, shape or contents.
    #[error("{}: key `{key}`: {problem}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// A model ispace's camera cannot represent.
    #[error("{}: key `{key}`: {value} is not supported ({reason})", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// The value found.
        value: String,
        /// Why, and what is supported.
        reason: String,
    },
    /// The values do not make a valid camera (NaN, a non-positive focal length, a rotation
    /// that is not orthonormal, ...).
    #[error("{}: {key}: {source}", path.display())]
    Camera {
        /// The file.
        path: PathBuf,
        /// The camera or key at fault.
        key: String,
        /// What the camera model said.
        source: CameraError,
    },
    /// A EuRoC `sensor.yaml` the reader refused.
    #[error(transparent)]
    Euroc(#[from] sensor_yaml::SensorYamlError),
}

/// A value of a calibration file, whatever its syntax: YAML and XML both become this.
#[derive(Debug, Clone, PartialEq)]
enum Node {
    Number(f64),
    Text(String),
    /// A matrix (an OpenCV or ROS `rows`/`cols`/`data` block, a list of numbers as one row,
    /// or a list of equally long lists of numbers as rows).
    Matrix {
        rows: usize,
        cols: usize,
        data: Vec<f64>,
    },
    /// A mapping, in the file's order.
    Map(Vec<(String, Node)>),
    /// Anything else (a boolean, null, a mixed list).
    Other,
}

fn yaml_node(value: &yaml_serde::Value) -> Node {
    use yaml_serde::Value;
    match value {
        Value::Number(n) => n.as_f64().map_or(Node::Other, Node::Number),
        Value::String(s) => Node::Text(s.clone()),
        Value::Tagged(tagged) => yaml_node(&tagged.value),
        Value::Sequence(items) => {
            let numbers: Option<Vec<f64>> = items.iter().map(Value::as_f64).collect();
            if let Some(data) = numbers {
                return Node::Matrix { rows: 1, cols: data.len(), data };
            }
            let rows: Option<Vec<Vec<f64>>> =
                items.iter().map(|row| row.as_sequence()?.iter().map(Value::as_f64).collect()).collect();
            match rows {
                Some(rows) if !rows.is_empty() && rows.iter().all(|r| r.len() == rows[0].len()) => {
                    Node::Matrix { rows: rows.len(), cols: rows[0].len(), data: rows.concat() }
                }
                _ => Node::Other,
            }
        }
        Value::Mapping(map) => {
            let entries: Vec<(String, Node)> =
                map.iter().filter_map(|(k, v)| Some((k.as_str()?.to_owned(), yaml_node(v)))).collect();
            matrix_block(&entries).unwrap_or(Node::Map(entries))
        }
        Value::Null | Value::Bool(_) => Node::Other,
    }
}

/// A `rows`, `cols`, `data` block (OpenCV's `!!opencv-matrix`, ROS's matrices) as a matrix;
/// `dt` (OpenCV's element type) may be beside them.
fn matrix_block(entries: &[(String, Node)]) -> Option<Node> {
    let get = |name: &str| entries.iter().find(|(k, _)| k == name).map(|(_, v)| v);
    let known = entries.iter().all(|(k, _)| matches!(k.as_str(), "rows" | "cols" | "data" | "dt"));
    match (get("rows")?, get("cols")?, get("data")?) {
        (Node::Number(rows), Node::Number(cols), Node::Matrix { data, .. }) if known => {
            Some(Node::Matrix { rows: *rows as usize, cols: *cols as usize, data: data.clone() })
        }
        // An empty `data: []` is an empty matrix.
        (Node::Number(rows), Node::Number(cols), Node::Other) if known => {
            Some(Node::Matrix { rows: *rows as usize, cols: *cols as usize, data: Vec::new() })
        }
        _ => None,
    }
}

fn xml_node(element: roxmltree::Node<'_, '_>) -> Node {
    let children: Vec<roxmltree::Node<'_, '_>> = element.children().filter(roxmltree::Node::is_element).collect();
    if children.is_empty() {
        let text = element.text().unwrap_or("").trim();
        if let Ok(number) = text.parse::<f64>() {
            return Node::Number(number);
        }
        let numbers: Option<Vec<f64>> = text.split_whitespace().map(|t| t.parse().ok()).collect();
        return match numbers {
            Some(data) if !data.is_empty() => Node::Matrix { rows: 1, cols: data.len(), data },
            _ => Node::Text(text.trim_matches('"').to_owned()),
        };
    }
    let entries: Vec<(String, Node)> =
        children.iter().map(|c| (c.tag_name().name().to_owned(), xml_node(*c))).collect();
    matrix_block(&entries).unwrap_or(Node::Map(entries))
}

/// Parses YAML (with or without OpenCV's `%YAML:1.0` line) or XML into the top-level map.
fn parse_tree(text: &str, path: &Path) -> Result<Vec<(String, Node)>, ImportError> {
    let syntax = |message: String| ImportError::Syntax { path: path.to_owned(), message };
    let trimmed = text.trim_start_matches('\u{feff}').trim_start();
    let node = if trimmed.starts_with('<') {
        let document = roxmltree::Document::parse(trimmed).map_err(|e| syntax(e.to_string()))?;
        xml_node(document.root_element())
    } else {
        let text = trimmed.strip_prefix("%YAML:1.0").unwrap_or(trimmed);
        let value: yaml_serde::Value = yaml_serde::from_str(text).map_err(|e| syntax(e.to_string()))?;
        yaml_node(&value)
    };
    match node {
        Node::Map(entries) => Ok(entries),
        _ => Err(syntax("the top level is not a mapping of keys".into())),
    }
}

/// The keys of one mapping, read with errors that name the key's full path.
struct Fields<'a> {
    path: &'a Path,
    prefix: String,
    entries: &'a [(String, Node)],
}

impl<'a> Fields<'a> {
    fn key(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }

    fn get(&self, name: &str) -> Option<&'a Node> {
        self.entries.iter().find(|(k, _)| k == name).map(|(_, v)| v)
    }

    fn invalid(&self, name: &str, problem: impl Into<String>) -> ImportError {
        ImportError::Invalid { path: self.path.to_owned(), key: self.key(name), problem: problem.into() }
    }

    fn unsupported(&self, name: &str, value: impl Into<String>, reason: impl Into<String>) -> ImportError {
        ImportError::Unsupported {
            path: self.path.to_owned(),
            key: self.key(name),
            value: value.into(),
            reason: reason.into(),
        }
    }

    fn required(&self, name: &str) -> Result<&'a Node, ImportError> {
        self.get(name).ok_or_else(|| ImportError::Missing { path: self.path.to_owned(), key: self.key(name) })
    }

    fn number(&self, name: &str) -> Result<f64, ImportError> {
        match self.required(name)? {
            Node::Number(x) if x.is_finite() => Ok(*x),
            Node::Number(x) => Err(self.invalid(name, format!("not finite ({x})"))),
            _ => Err(self.invalid(name, "not a number")),
        }
    }

    fn pixels(&self, name: &str) -> Result<u32, ImportError> {
        let x = self.number(name)?;
        if x.fract() != 0.0 || x < 1.0 || x > f64::from(u32::MAX) {
            return Err(self.invalid(name, format!("{x} is not a positive whole number of pixels")));
        }
        Ok(x as u32)
    }

    fn text(&self, name: &str) -> Result<&'a str, ImportError> {
        match self.required(name)? {
            Node::Text(t) => Ok(t),
            _ => Err(self.invalid(name, "not text")),
        }
    }

    /// A matrix of `rows` x `cols` values, row-major; every value finite.
    fn matrix(&self, name: &str, rows: usize, cols: usize) -> Result<Vec<f64>, ImportError> {
        let (r, c, data) = self.any_matrix(name)?;
        if (r, c) != (rows, cols) || data.len() != rows * cols {
            return Err(
                self.invalid(name, format!("expected a {rows}x{cols} matrix, got {r}x{c} with {} values", data.len()))
            );
        }
        Ok(data)
    }

    /// A row or column of values; every value finite.
    fn vector(&self, name: &str) -> Result<Vec<f64>, ImportError> {
        let (r, c, data) = self.any_matrix(name)?;
        if (r > 1 && c > 1) || data.len() != r * c {
            return Err(self.invalid(name, format!("expected a list of values, got a {r}x{c} matrix")));
        }
        Ok(data)
    }

    fn any_matrix(&self, name: &str) -> Result<(usize, usize, Vec<f64>), ImportError> {
        let Node::Matrix { rows, cols, data } = self.required(name)? else {
            return Err(self.invalid(name, "not a list or matrix of numbers"));
        };
        // Sizes come from the file: a product that overflows is as wrong as one that differs.
        if rows.checked_mul(*cols) != Some(data.len()) {
            return Err(self.invalid(name, format!("says {rows}x{cols} but has {} values", data.len())));
        }
        if let Some(bad) = data.iter().find(|x| !x.is_finite()) {
            return Err(self.invalid(name, format!("has a value that is not finite ({bad})")));
        }
        Ok((*rows, *cols, data.clone()))
    }

    /// The keys not in `known`, with their full path.
    fn unknown(&self, known: &[&str]) -> Vec<String> {
        self.entries.iter().filter(|(k, _)| !known.contains(&k.as_str())).map(|(k, _)| self.key(k)).collect()
    }

    fn camera_error(&self, source: CameraError) -> ImportError {
        let key =
            if self.prefix.is_empty() { "camera".to_owned() } else { self.prefix.trim_end_matches('.').to_owned() };
        ImportError::Camera { path: self.path.to_owned(), key, source }
    }
}

/// Guesses the tool from the keys: Kalibr nests cameras (`cam0: {camera_model, intrinsics}`),
/// OpenCV tags its matrices or writes `%YAML:1.0` or XML, ROS names a `distortion_model`
/// beside `camera_matrix`, EuRoC has `T_BS` and `intrinsics`.
fn detect(text: &str, entries: &[(String, Node)]) -> Option<CalibrationFormat> {
    let has = |name: &str| entries.iter().any(|(k, _)| k == name);
    let nested_camera = entries.iter().any(|(_, v)| {
        matches!(v, Node::Map(inner) if inner.iter().any(|(k, _)| k == "intrinsics")
            && inner.iter().any(|(k, _)| k == "camera_model"))
    });
    let trimmed = text.trim_start_matches('\u{feff}').trim_start();
    if nested_camera {
        Some(CalibrationFormat::Kalibr)
    } else if has("T_BS") && has("intrinsics") {
        Some(CalibrationFormat::Euroc)
    } else if has("camera_matrix")
        && (trimmed.starts_with('<') || trimmed.starts_with("%YAML:1.0") || text.contains("!!opencv-matrix"))
    {
        Some(CalibrationFormat::OpenCv)
    } else if has("camera_matrix") && (has("distortion_model") || has("projection_matrix")) {
        Some(CalibrationFormat::Ros)
    } else if has("camera_matrix") {
        Some(CalibrationFormat::OpenCv)
    } else {
        None
    }
}

/// Reads a calibration file. `format` `None` guesses it from the keys; `id` names the camera
/// of a file that holds one and does not name it (OpenCV, ROS, EuRoC).
pub fn read(path: &Path, format: Option<CalibrationFormat>, id: &str) -> Result<ImportedFile, ImportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ImportError::Io { path: path.to_owned(), source })?;
    parse(&text, path, format, id)
}

/// [`read`] on the file's text; `path` names the file in errors and rig names.
pub fn parse(
    text: &str,
    path: &Path,
    format: Option<CalibrationFormat>,
    id: &str,
) -> Result<ImportedFile, ImportError> {
    let entries = parse_tree(text, path)?;
    let format = match format {
        Some(format) => format,
        None => detect(text, &entries).ok_or_else(|| ImportError::UnknownFormat { path: path.to_owned() })?,
    };
    let fields = Fields { path, prefix: String::new(), entries: &entries };
    match format {
        CalibrationFormat::Kalibr => kalibr(&fields),
        CalibrationFormat::OpenCv => opencv(&fields, id),
        CalibrationFormat::Ros => ros(&fields, id),
        CalibrationFormat::Euroc => euroc(text, path, id),
    }
}

fn lens(
    fields: &Fields<'_>,
    intrinsics: Intrinsics,
    distortion: Distortion,
    resolution: Resolution,
    rig_from_camera: IsometryMatrix3<f64>,
) -> Result<Camera, ImportError> {
    Camera::new(intrinsics, distortion, resolution, rig_from_camera).map_err(|e| fields.camera_error(e))
}

/// A 4x4 homogeneous transform, validated (finite, rigid, orthonormal rotation).
fn transform(fields: &Fields<'_>, name: &str) -> Result<IsometryMatrix3<f64>, ImportError> {
    let data = fields.matrix(name, 4, 4)?;
    pose_from_matrix(&Matrix4::from_row_slice(&data)).map_err(|source| ImportError::Camera {
        path: fields.path.to_owned(),
        key: fields.key(name),
        source,
    })
}

const KALIBR_KEYS: [&str; 11] = [
    "camera_model",
    "intrinsics",
    "distortion_model",
    "distortion_coeffs",
    "resolution",
    "T_cn_cnm1",
    "T_cam_imu",
    "cam_overlaps",
    "rostopic",
    "timeshift_cam_imu",
    "line_delay",
];

/// Kalibr: `camN` blocks, pinhole with `radtan` (`[k1, k2, r1, r2]`) or `none`; `cam0` is
/// the rig's origin and `T_cn_cnm1` takes camera n-1's coordinates to camera n's. Without
/// that chain, `T_cam_imu` on every camera puts them on the IMU's rig.
fn kalibr(top: &Fields<'_>) -> Result<ImportedFile, ImportError> {
    let blocks: Vec<(&String, &Vec<(String, Node)>)> = top
        .entries
        .iter()
        .filter_map(|(k, v)| match v {
            Node::Map(inner) => Some((k, inner)),
            _ => None,
        })
        .collect();
    if blocks.is_empty() {
        return Err(ImportError::Missing { path: top.path.to_owned(), key: "cam0".into() });
    }
    let mut ignored: Vec<String> =
        top.entries.iter().filter(|(_, v)| !matches!(v, Node::Map(_))).map(|(k, _)| k.clone()).collect();
    let fields: Vec<Fields<'_>> = blocks
        .iter()
        .map(|(name, inner)| Fields { path: top.path, prefix: format!("{name}."), entries: inner })
        .collect();
    let chain = fields.iter().skip(1).all(|f| f.get("T_cn_cnm1").is_some());
    let imu = fields.iter().all(|f| f.get("T_cam_imu").is_some());
    let rig_name = |frame: &str| format!("{} ({frame})", top.path.display());
    let mut cameras = Vec::with_capacity(blocks.len());
    // cam_{n-1} from cam0, along the chain.
    let mut previous_from_origin = IsometryMatrix3::identity();
    for (index, ((name, _), f)) in blocks.iter().zip(&fields).enumerate() {
        ignored.extend(f.unknown(&KALIBR_KEYS));
        let model = f.text("camera_model")?;
        if model != "pinhole" {
            return Err(f.unsupported("camera_model", model, "ispace's camera is pinhole only"));
        }
        let &[fu, fv, cu, cv] = f.vector("intrinsics")?.as_slice() else {
            return Err(f.invalid("intrinsics", "expected [fu, fv, pu, pv]"));
        };
        let model = f.text("distortion_model")?;
        let distortion = match model {
            "radtan" => match *f.vector("distortion_coeffs")?.as_slice() {
                [k1, k2, p1, p2] => Distortion { k1, k2, p1, p2, ..Distortion::none() },
                ref other => {
                    return Err(f.invalid("distortion_coeffs", format!("radtan has 4 values, got {}", other.len())));
                }
            },
            "equidistant" => match *f.vector("distortion_coeffs")?.as_slice() {
                [k1, k2, k3, k4] => Distortion::equidistant(k1, k2, k3, k4),
                ref other => {
                    return Err(
                        f.invalid("distortion_coeffs", format!("equidistant has 4 values, got {}", other.len()))
                    );
                }
            },
            "none" => Distortion::none(),
            other => {
                return Err(f.unsupported(
                    "distortion_model",
                    other,
                    "ispace's camera has radial-tangential (radtan), equidistant or no distortion",
                ));
            }
        };
        let &[width, height] = f.vector("resolution")?.as_slice() else {
            return Err(f.invalid("resolution", "expected [width, height]"));
        };
        let resolution = resolution_of(f, "resolution", width, height)?;
        if let Some(Node::Number(delay)) = f.get("line_delay")
            && *delay != 0.0
        {
            return Err(f.unsupported(
                "line_delay",
                delay.to_string(),
                "a rolling shutter; ispace's camera is global-shutter",
            ));
        }
        let (rig, rig_from_camera) = if chain {
            let camera_from_origin = if index == 0 {
                IsometryMatrix3::identity()
            } else {
                transform(f, "T_cn_cnm1")? * previous_from_origin
            };
            previous_from_origin = camera_from_origin;
            (Some(rig_name("Kalibr chain from its first camera")), camera_from_origin.inverse())
        } else if imu {
            (Some(rig_name("Kalibr IMU frame")), transform(f, "T_cam_imu")?.inverse())
        } else {
            (None, IsometryMatrix3::identity())
        };
        let camera = lens(f, Intrinsics { fu, fv, cu, cv }, distortion, resolution, rig_from_camera)?;
        cameras.push(ImportedCamera { id: (*name).clone(), camera, rig, rate_hz: None });
    }
    Ok(ImportedFile { format: CalibrationFormat::Kalibr, cameras, ignored_keys: ignored })
}

fn resolution_of(f: &Fields<'_>, name: &str, width: f64, height: f64) -> Result<Resolution, ImportError> {
    let whole = |x: f64| x.fract() == 0.0 && x >= 1.0 && x <= f64::from(u32::MAX);
    if !whole(width) || !whole(height) {
        return Err(f.invalid(name, format!("[{width}, {height}] is not a positive whole number of pixels")));
    }
    Ok(Resolution { width: width as u32, height: height as u32 })
}

/// A 3x3 camera matrix `[fx s cx; 0 fy cy; 0 0 1]` as intrinsics: skew is refused (the
/// camera model has none), and so is anything that is not of that shape.
fn camera_matrix(f: &Fields<'_>, name: &str) -> Result<Intrinsics, ImportError> {
    let k = f.matrix(name, 3, 3)?;
    if k[1] != 0.0 {
        return Err(f.unsupported(name, format!("skew {}", k[1]), "ispace's camera has no skew"));
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(f.invalid(name, format!("not a camera matrix [fx 0 cx; 0 fy cy; 0 0 1]: {k:?}")));
    }
    Ok(Intrinsics { fu: k[0], fv: k[4], cu: k[2], cv: k[5] })
}

/// OpenCV's coefficient order `k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]`: the
/// camera model has the first five; longer lists are accepted when the rest are zero.
fn opencv_distortion(f: &Fields<'_>, name: &str, values: &[f64]) -> Result<Distortion, ImportError> {
    if !matches!(values.len(), 0 | 4 | 5 | 8 | 12 | 14) {
        return Err(f.invalid(name, format!("{} coefficients; OpenCV writes 4, 5, 8, 12 or 14", values.len())));
    }
    if let Some(extra) = values.get(5..).filter(|rest| rest.iter().any(|&x| x != 0.0)) {
        return Err(f.unsupported(
            name,
            format!("coefficients beyond k3 {extra:?}"),
            "the rational (k4-k6), thin-prism (s1-s4) and tilted (tx, ty) models are not in ispace's camera, which has k1, k2, p1, p2, k3",
        ));
    }
    let at = |i: usize| values.get(i).copied().unwrap_or(0.0);
    Ok(Distortion { k1: at(0), k2: at(1), p1: at(2), p2: at(3), k3: at(4), ..Distortion::none() })
}

/// `cv::fisheye`'s four coefficients `k1, k2, k3, k4` (the equidistant model).
fn fisheye_distortion(f: &Fields<'_>, name: &str, values: &[f64]) -> Result<Distortion, ImportError> {
    match *values {
        [k1, k2, k3, k4] => Ok(Distortion::equidistant(k1, k2, k3, k4)),
        ref other => Err(f.invalid(name, format!("the fisheye model has 4 coefficients, got {}", other.len()))),
    }
}

const OPENCV_KEYS: [&str; 21] = [
    "calibration_time",
    "calibration_Time",
    "nframes",
    "nr_of_frames",
    "image_width",
    "image_height",
    "board_width",
    "board_height",
    "square_size",
    "aspectRatio",
    "fix_aspect_ratio",
    "flags",
    "fisheye_model",
    "camera_matrix",
    "distortion_coefficients",
    "avg_reprojection_error",
    "per_view_reprojection_errors",
    "extrinsic_parameters",
    "image_points",
    "grid_points",
    "board_size",
];

/// OpenCV FileStorage, as `calibrateCamera`'s samples write it: `image_width`,
/// `image_height`, `camera_matrix`, `distortion_coefficients` (`!!opencv-matrix` in YAML,
/// `type_id="opencv-matrix"` in XML); with `fisheye_model: 1` the four coefficients are
/// `cv::fisheye`'s.
fn opencv(f: &Fields<'_>, id: &str) -> Result<ImportedFile, ImportError> {
    let fisheye = matches!(f.get("fisheye_model"), Some(Node::Number(x)) if *x != 0.0);
    let resolution = Resolution { width: f.pixels("image_width")?, height: f.pixels("image_height")? };
    let intrinsics = camera_matrix(f, "camera_matrix")?;
    let coefficients = match f.get("distortion_coefficients") {
        Some(_) => f.vector("distortion_coefficients")?,
        None => Vec::new(),
    };
    let distortion = if fisheye {
        fisheye_distortion(f, "distortion_coefficients", &coefficients)?
    } else {
        opencv_distortion(f, "distortion_coefficients", &coefficients)?
    };
    let camera = lens(f, intrinsics, distortion, resolution, IsometryMatrix3::identity())?;
    Ok(ImportedFile {
        format: CalibrationFormat::OpenCv,
        cameras: vec![ImportedCamera { id: id.to_owned(), camera, rig: None, rate_hz: None }],
        ignored_keys: f.unknown(&OPENCV_KEYS),
    })
}

const ROS_KEYS: [&str; 8] = [
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
];

/// ROS `camera_info` YAML: the raw image's `camera_matrix` and `distortion_coefficients`
/// under `plumb_bob` (k1, k2, t1, t2, k3), `rational_polynomial` (8, the last three zero)
/// or `equidistant` (k1-k4, OpenCV's fisheye). The rectification and projection matrices describe the
/// rectified image, which ispace does not use.
fn ros(f: &Fields<'_>, id: &str) -> Result<ImportedFile, ImportError> {
    let resolution = Resolution { width: f.pixels("image_width")?, height: f.pixels("image_height")? };
    let intrinsics = camera_matrix(f, "camera_matrix")?;
    let model = f.text("distortion_model")?;
    let coefficients = f.vector("distortion_coefficients")?;
    let distortion = match model {
        "plumb_bob" | "rational_polynomial" => opencv_distortion(f, "distortion_coefficients", &coefficients)?,
        "equidistant" => fisheye_distortion(f, "distortion_coefficients", &coefficients)?,
        other => {
            return Err(f.unsupported(
                "distortion_model",
                other,
                "ispace's camera has plumb_bob, rational_polynomial with k4-k6 zero, or equidistant",
            ));
        }
    };
    if model == "plumb_bob" && !matches!(coefficients.len(), 0 | 4 | 5) {
        return Err(f.invalid("distortion_coefficients", format!("plumb_bob has 5 values, got {}", coefficients.len())));
    }
    let camera = lens(f, intrinsics, distortion, resolution, IsometryMatrix3::identity())?;
    Ok(ImportedFile {
        format: CalibrationFormat::Ros,
        cameras: vec![ImportedCamera { id: id.to_owned(), camera, rig: None, rate_hz: None }],
        ignored_keys: f.unknown(&ROS_KEYS),
    })
}

/// A EuRoC `sensor.yaml`: `T_BS` places the camera in the body frame, which all EuRoC files
/// share (in ispace's own sequences that frame is the world).
fn euroc(text: &str, path: &Path, id: &str) -> Result<ImportedFile, ImportError> {
    let config = sensor_yaml::parse(text, path)?;
    Ok(ImportedFile {
        format: CalibrationFormat::Euroc,
        cameras: vec![ImportedCamera {
            id: id.to_owned(),
            camera: config.camera,
            rig: Some(EUROC_BODY.to_owned()),
            rate_hz: config.rate_hz,
        }],
        ignored_keys: config.ignored_keys,
    })
}

/// The rig of every EuRoC `sensor.yaml`: their common body frame.
pub const EUROC_BODY: &str = "EuRoC body frame (T_BS)";

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(text: &str) -> Vec<(String, Node)> {
        parse_tree(text, Path::new("x.yaml")).unwrap()
    }

    /// OpenCV's YAML: the `%YAML:1.0` line, `!!opencv-matrix` tags, `0.` and three-digit
    /// exponents.
    #[test]
    fn opencv_yaml_matrices() {
        let entries = tree(
            "%YAML:1.0\n---\nimage_width: 640\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 6.5746697944293521e+002, 0., 3.1950000000000000e+002, 0.,\n       6.5746697944293521e+002, 2.3950000000000000e+002, 0., 0., 1. ]\n",
        );
        assert_eq!(entries[0], ("image_width".to_owned(), Node::Number(640.0)));
        let Node::Matrix { rows: 3, cols: 3, data } = &entries[1].1 else { panic!("{:?}", entries[1]) };
        assert_eq!(data[0], 657.466_979_442_935_2);
        assert_eq!(data[1], 0.0);
        assert_eq!(data[8], 1.0);
    }

    #[test]
    fn xml_matrices_and_numbers() {
        let entries = tree(
            "<?xml version=\"1.0\"?>\n<opencv_storage>\n<calibration_time>\"Thu 24 Dec 2026\"</calibration_time>\n<image_width>640</image_width>\n<distortion_coefficients type_id=\"opencv-matrix\">\n  <rows>5</rows>\n  <cols>1</cols>\n  <dt>d</dt>\n  <data>\n    -2.8e-01 7.3e-02 1.9e-04\n    1.7e-05 0.</data></distortion_coefficients>\n</opencv_storage>\n",
        );
        assert_eq!(entries[0].1, Node::Text("Thu 24 Dec 2026".into()));
        assert_eq!(entries[1].1, Node::Number(640.0));
        assert_eq!(entries[2].1, Node::Matrix { rows: 5, cols: 1, data: vec![-0.28, 0.073, 1.9e-4, 1.7e-5, 0.0] });
    }

    #[test]
    fn lists_of_lists_are_matrices() {
        let entries = tree("T:\n- [1.0, 0.0]\n- [0.0, 1.0]\nbad:\n- [1.0]\n- [0.0, 1.0]\n");
        assert_eq!(entries[0].1, Node::Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] });
        assert_eq!(entries[1].1, Node::Other);
    }

    #[test]
    fn not_a_mapping_or_not_parsable() {
        assert!(matches!(parse_tree("[1, 2]", Path::new("x")), Err(ImportError::Syntax { .. })));
        assert!(matches!(parse_tree("<a><b></a>", Path::new("x")), Err(ImportError::Syntax { .. })));
        assert!(matches!(parse_tree("a: [unclosed", Path::new("x")), Err(ImportError::Syntax { .. })));
        let err = parse("foo: 1\n", Path::new("x.yaml"), None, "cam0").unwrap_err();
        assert!(matches!(err, ImportError::UnknownFormat { .. }), "{err}");
    }
}

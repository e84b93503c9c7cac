//! EuRoC/ASL `sensor.yaml` for a camera: reading with validation, and writing.
//!
//! Keys follow EuRoC: `T_BS` (4x4 row-major; in this project the camera pose in the world,
//! `X_world = T_BS X_cam`), `resolution [w, h]`, `camera_model: pinhole`,
//! `intrinsics [fu, fv, cu, cv]`, `distortion_model: radial-tangential` (Kalibr's `radtan`
//! is accepted too) with `distortion_coefficients [k1, k2, p1, p2(, k3)]`, or
//! `equidistant` (fisheye) with `[k1, k2, k3, k4]`, `rate_hz`. Keys the
//! format does not have are ignored and listed in [`SensorConfig::ignored_keys`], for the
//! caller to warn about (once per key name) or to refuse in strict mode. Writing then
//! reading gives back the same camera bit for bit.

use ispace_core::{Camera, CameraError, Distortion, DistortionModel, Intrinsics, Resolution, pose_from_matrix};
use nalgebra::Matrix4;
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A camera's `sensor.yaml`: the camera and the sensor facts that are not geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorConfig {
    /// The calibrated camera.
    pub camera: Camera,
    /// Nominal frame rate (Hz), when the file gives one.
    pub rate_hz: Option<f64>,
    /// Free text (`comment`).
    pub comment: Option<String>,
    /// `input: masks` (ispace's key): the camera's frames are binary silhouettes from another
    /// segmenter, not images; `input: frames` or no key, images.
    pub masks: bool,
    /// Keys of the file the format does not have (`T_BS.` before those inside `T_BS`),
    /// sorted: ignored, not read.
    pub ignored_keys: Vec<String>,
}

/// The keys `sensor.yaml` has, at the top level and inside `T_BS`.
const KNOWN_KEYS: [&str; 10] = [
    "sensor_type",
    "comment",
    "T_BS",
    "rate_hz",
    "resolution",
    "camera_model",
    "intrinsics",
    "distortion_model",
    "distortion_coefficients",
    "input",
];
const KNOWN_MATRIX_KEYS: [&str; 3] = ["rows", "cols", "data"];

/// The keys of a parsed `sensor.yaml` that the format does not have.
fn unknown_keys(value: &yaml_serde::Value) -> Vec<String> {
    let mut out = Vec::new();
    let Some(map) = value.as_mapping() else { return out };
    for (key, inner) in map {
        let Some(key) = key.as_str() else { continue };
        if !KNOWN_KEYS.contains(&key) {
            out.push(key.to_owned());
        } else if key == "T_BS"
            && let Some(matrix) = inner.as_mapping()
        {
            for name in matrix.keys().filter_map(|k| k.as_str()) {
                if !KNOWN_MATRIX_KEYS.contains(&name) {
                    out.push(format!("T_BS.{name}"));
                }
            }
        }
    }
    out.sort();
    out
}

/// Why a `sensor.yaml` could not be used. Every variant names the file.
#[derive(Debug, Error)]
pub enum SensorYamlError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Not YAML, or a key has the wrong type.
    #[error("{}: not a valid camera sensor.yaml: {message}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// What the YAML parser said, with its line and column.
        message: String,
    },
    /// The YAML is well formed but a value is not acceptable.
    #[error("{}: {source}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and what is wrong with it.
        source: CameraError,
    },
}

#[derive(Deserialize)]
struct RawMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(Deserialize)]
struct RawSensor {
    sensor_type: Option<String>,
    comment: Option<String>,
    #[serde(rename = "T_BS")]
    t_bs: RawMatrix,
    rate_hz: Option<f64>,
    resolution: Vec<i64>,
    camera_model: String,
    intrinsics: Vec<f64>,
    distortion_model: String,
    distortion_coefficients: Vec<f64>,
    input: Option<String>,
}

/// The `sensor_type` of a `sensor.yaml` of any EuRoC sensor (`camera`, `imu`, `position`,
/// `visual-inertial`, ...), read without looking at any other key; `None` when the file has
/// no such key or is not YAML (then it is read as a camera, and its errors say why not).
pub fn sensor_type(text: &str) -> Option<String> {
    let text = text.strip_prefix("%YAML:1.0").unwrap_or(text);
    let value: yaml_serde::Value = yaml_serde::from_str(text).ok()?;
    Some(value.as_mapping()?.get("sensor_type")?.as_str()?.to_owned())
}

/// Reads and validates a camera `sensor.yaml`.
pub fn read(path: &Path) -> Result<SensorConfig, SensorYamlError> {
    let text = std::fs::read_to_string(path).map_err(|source| SensorYamlError::Io { path: path.to_owned(), source })?;
    parse(&text, path)
}

/// Parses the text of a `sensor.yaml`; `path` only names the file in errors.
pub fn parse(text: &str, path: &Path) -> Result<SensorConfig, SensorYamlError> {
    // OpenCV's FileStorage writes a `%YAML:1.0` directive that YAML 1.2 parsers refuse.
    let text = text.strip_prefix("%YAML:1.0").unwrap_or(text);
    let syntax = |e: yaml_serde::Error| SensorYamlError::Syntax { path: path.to_owned(), message: e.to_string() };
    let value: yaml_serde::Value = yaml_serde::from_str(text).map_err(syntax)?;
    let raw: RawSensor = yaml_serde::from_value(value.clone()).map_err(syntax)?;
    let mut config = from_raw(raw).map_err(|source| SensorYamlError::Invalid { path: path.to_owned(), source })?;
    config.ignored_keys = unknown_keys(&value);
    Ok(config)
}

fn wrong_length(field: &str, expected: &str, found: usize) -> CameraError {
    CameraError::WrongLength { field: field.to_owned(), expected: expected.to_owned(), found }
}

fn from_raw(raw: RawSensor) -> Result<SensorConfig, CameraError> {
    if let Some(kind) = &raw.sensor_type
        && kind != "camera"
    {
        return Err(CameraError::Unsupported {
            field: "sensor_type".into(),
            value: kind.clone(),
            supported: "camera".into(),
        });
    }
    if raw.camera_model != "pinhole" {
        return Err(CameraError::Unsupported {
            field: "camera_model".into(),
            value: raw.camera_model,
            supported: "pinhole".into(),
        });
    }
    let equidistant = match raw.distortion_model.as_str() {
        "radial-tangential" | "radtan" => false,
        "equidistant" => true,
        _ => {
            return Err(CameraError::Unsupported {
                field: "distortion_model".into(),
                value: raw.distortion_model,
                supported: "radial-tangential (or radtan), equidistant".into(),
            });
        }
    };
    if raw.t_bs.rows != 4 || raw.t_bs.cols != 4 || raw.t_bs.data.len() != 16 {
        return Err(wrong_length("T_BS.data (4x4)", "16", raw.t_bs.data.len()));
    }
    let pose = pose_from_matrix(&Matrix4::from_row_slice(&raw.t_bs.data))?;
    let &[width, height] = raw.resolution.as_slice() else {
        return Err(wrong_length("resolution", "2", raw.resolution.len()));
    };
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(CameraError::ZeroResolution { width, height });
    };
    let &[fu, fv, cu, cv] = raw.intrinsics.as_slice() else {
        return Err(wrong_length("intrinsics", "4", raw.intrinsics.len()));
    };
    let distortion = match (equidistant, raw.distortion_coefficients.as_slice()) {
        (true, &[k1, k2, k3, k4]) => Distortion::equidistant(k1, k2, k3, k4),
        (true, other) => return Err(wrong_length("distortion_coefficients (equidistant)", "4", other.len())),
        (false, &[k1, k2, p1, p2]) => Distortion { k1, k2, p1, p2, ..Distortion::none() },
        (false, &[k1, k2, p1, p2, k3]) => Distortion { k1, k2, p1, p2, k3, ..Distortion::none() },
        (false, other) => return Err(wrong_length("distortion_coefficients", "4 or 5", other.len())),
    };
    if let Some(rate) = raw.rate_hz {
        if !rate.is_finite() {
            return Err(CameraError::NonFinite { field: "rate_hz".into(), value: rate });
        }
        if rate <= 0.0 {
            return Err(CameraError::NonPositive { field: "rate_hz".into(), value: rate });
        }
    }
    let camera = Camera::new(Intrinsics { fu, fv, cu, cv }, distortion, Resolution { width: w, height: h }, pose)?;
    let masks = match raw.input.as_deref() {
        None | Some("frames") => false,
        Some("masks") => true,
        Some(other) => {
            return Err(CameraError::Unsupported {
                field: "input".into(),
                value: other.to_owned(),
                supported: "frames, masks".into(),
            });
        }
    };
    Ok(SensorConfig { camera, rate_hz: raw.rate_hz, comment: raw.comment, masks, ignored_keys: Vec::new() })
}

/// Formats a number so that parsing it gives back the same `f64` (Rust's shortest
/// round-trip form; exponents for very small or large magnitudes).
fn number(x: f64) -> String {
    format!("{x:?}")
}

fn list(values: &[f64]) -> String {
    values.iter().map(|&v| number(v)).collect::<Vec<_>>().join(", ")
}

/// The `distortion_coefficients` of a model, in the order `sensor.yaml` lists them:
/// `[k1, k2, p1, p2]` (with `k3` when it is not zero) or, equidistant, `[k1, k2, k3, k4]`.
pub fn distortion_coefficients(d: &Distortion) -> Vec<f64> {
    match d.model {
        DistortionModel::Equidistant => vec![d.k1, d.k2, d.k3, d.k4],
        DistortionModel::RadialTangential if d.k3 == 0.0 => vec![d.k1, d.k2, d.p1, d.p2],
        DistortionModel::RadialTangential => vec![d.k1, d.k2, d.p1, d.p2, d.k3],
    }
}

/// Renders a `sensor.yaml` in EuRoC's layout.
pub fn to_string(config: &SensorConfig) -> String {
    let camera = &config.camera;
    let pose = camera.world_from_camera().to_homogeneous();
    let rows: Vec<String> = (0..4).map(|r| list(&[pose[(r, 0)], pose[(r, 1)], pose[(r, 2)], pose[(r, 3)]])).collect();
    let i = camera.intrinsics();
    let d = camera.distortion();
    let coefficients = distortion_coefficients(d);
    let resolution = camera.resolution();
    let mut out = String::new();
    out.push_str("# General sensor definitions.\nsensor_type: camera\n");
    if let Some(comment) = &config.comment {
        // A double-quoted YAML scalar with the escapes YAML and JSON share.
        let escaped: String = comment
            .chars()
            .filter(|c| !c.is_control())
            .flat_map(|c| match c {
                '"' => vec!['\\', '"'],
                '\\' => vec!['\\', '\\'],
                c => vec![c],
            })
            .collect();
        let _ = writeln!(out, "comment: \"{escaped}\"");
    }
    out.push_str("\n# Camera pose in the world: X_world = T_BS X_cam (row-major).\nT_BS:\n  cols: 4\n  rows: 4\n");
    let _ = writeln!(out, "  data: [{},\n         {},\n         {},\n         {}]", rows[0], rows[1], rows[2], rows[3]);
    out.push_str("\n# Camera specific definitions.\n");
    if let Some(rate) = config.rate_hz {
        let _ = writeln!(out, "rate_hz: {}", number(rate));
    }
    let _ = writeln!(out, "resolution: [{}, {}]", resolution.width, resolution.height);
    out.push_str("camera_model: pinhole\n");
    let _ = writeln!(out, "intrinsics: [{}] # fu, fv, cu, cv", list(&[i.fu, i.fv, i.cu, i.cv]));
    let _ = writeln!(out, "distortion_model: {}", d.model.name());
    let names = match d.model {
        DistortionModel::RadialTangential => "k1, k2, p1, p2[, k3]",
        DistortionModel::Equidistant => "k1, k2, k3, k4",
    };
    let _ = writeln!(out, "distortion_coefficients: [{}] # {names}", list(&coefficients));
    if config.masks {
        out.push_str("input: masks # the frames are binary silhouettes (ispace)\n");
    }
    out
}

/// Writes a `sensor.yaml` (through a temporary file and a rename, so a reader never sees
/// half a file).
pub fn write(path: &Path, config: &SensorConfig) -> Result<(), SensorYamlError> {
    let io = |source| SensorYamlError::Io { path: path.to_owned(), source };
    let temporary = path.with_extension("yaml.tmp");
    std::fs::write(&temporary, to_string(config)).map_err(io)?;
    std::fs::rename(&temporary, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ispace_core::look_at;
    use nalgebra::{Point3, Vector3};

    /// EuRoC MH_01 cam0 as shipped (the pose there is the body-frame extrinsic).
    const EUROC_CAM0: &str = r#"# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"#;

    fn parse_str(text: &str) -> Result<SensorConfig, SensorYamlError> {
        parse(text, Path::new("cam0/sensor.yaml"))
    }

    fn invalid(text: &str) -> CameraError {
        match parse_str(text) {
            Err(SensorYamlError::Invalid { source, path }) => {
                assert_eq!(path, Path::new("cam0/sensor.yaml"));
                source
            }
            other => panic!("expected a validation error, got {other:?}"),
        }
    }

    #[test]
    fn reads_the_euroc_file() {
        let config = parse_str(EUROC_CAM0).unwrap();
        assert_eq!(config.rate_hz, Some(20.0));
        assert_eq!(config.camera.resolution(), Resolution { width: 752, height: 480 });
        assert_eq!(config.camera.intrinsics().cv, 248.375);
        assert_eq!(config.camera.distortion().p2, 1.76187114e-05);
        assert_eq!(config.camera.world_from_camera().translation.vector.y, -0.064676986768);
    }

    #[test]
    fn write_then_read_is_exact() {
        let original = parse_str(EUROC_CAM0).unwrap();
        let again = parse_str(&to_string(&original)).unwrap();
        assert_eq!(original, again);

        let pose = look_at(&Point3::new(2.9, -2.9, 2.8), &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
        let camera = Camera::new(
            Intrinsics { fu: 1.0 / 3.0, fv: 1e-7, cu: 1e300, cv: -0.0 },
            Distortion { k1: -0.3, k2: 0.07, p1: 1e-12, p2: 0.0, k3: 2.5e-3, ..Distortion::none() },
            Resolution { width: 1, height: 7 },
            pose,
        )
        .unwrap();
        let config = SensorConfig {
            camera,
            rate_hz: Some(14.999),
            comment: Some("a \"quoted\" \\ name".into()),
            masks: true,
            ignored_keys: Vec::new(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sensor.yaml");
        write(&path, &config).unwrap();
        assert_eq!(read(&path).unwrap(), config);
    }

    /// A fisheye camera (EuRoC's and Kalibr's `equidistant`) reads and writes back exactly.
    #[test]
    fn an_equidistant_camera_round_trips() {
        let text = EUROC_CAM0
            .replace("radial-tangential", "equidistant")
            .replace("[-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]", "[-0.0137, 0.0041, -0.0011, 0.00012]");
        let config = parse_str(&text).unwrap();
        assert_eq!(*config.camera.distortion(), Distortion::equidistant(-0.0137, 0.0041, -0.0011, 0.00012));
        let written = to_string(&config);
        assert!(written.contains("distortion_model: equidistant"), "{written}");
        assert_eq!(parse_str(&written).unwrap(), config);
    }

    /// `input` says what the frames are; anything but `frames` or `masks` is named.
    #[test]
    fn the_input_key_says_masks_or_frames() {
        assert!(!parse_str(EUROC_CAM0).unwrap().masks);
        assert!(parse_str(&format!("{EUROC_CAM0}\ninput: masks\n")).unwrap().masks);
        assert!(!parse_str(&format!("{EUROC_CAM0}\ninput: frames\n")).unwrap().masks);
        let error = parse_str(&format!("{EUROC_CAM0}\ninput: depth\n")).unwrap_err().to_string();
        assert!(error.contains("input") && error.contains("depth"), "{error}");
    }

    /// Keys written by other tools are read past and named, at the top level and in `T_BS`;
    /// the EuRoC file itself has none.
    #[test]
    fn unknown_keys_are_ignored_and_named() {
        assert!(parse_str(EUROC_CAM0).unwrap().ignored_keys.is_empty());
        let text = EUROC_CAM0.replace("  cols: 4\n", "  cols: 4\n  dt: d\n");
        let config = parse_str(&format!("{text}\ncamera_name: left\ntimeshift_cam_imu: 0.01\n")).unwrap();
        assert_eq!(config.ignored_keys, ["T_BS.dt", "camera_name", "timeshift_cam_imu"]);
        assert_eq!(config.camera, parse_str(EUROC_CAM0).unwrap().camera);
    }

    /// The sensor type is read from any sensor's file, whatever its other keys.
    #[test]
    fn sensor_type_of_any_sensor() {
        assert_eq!(sensor_type(EUROC_CAM0).as_deref(), Some("camera"));
        let imu = "sensor_type: imu\nrate_hz: 200\ngyroscope_noise_density: 1.6968e-04\n";
        assert_eq!(sensor_type(imu).as_deref(), Some("imu"));
        assert_eq!(sensor_type("comment: no type\n"), None);
        assert_eq!(sensor_type("T_BS: [unclosed"), None);
    }

    #[test]
    fn opencv_directive_is_skipped() {
        let text = format!("%YAML:1.0\n---\n{EUROC_CAM0}");
        assert!(parse_str(&text).is_ok());
    }

    #[test]
    fn nan_is_refused_naming_the_field() {
        let err = invalid(&EUROC_CAM0.replace("458.654", ".nan"));
        assert!(matches!(err, CameraError::NonFinite { ref field, .. } if field == "intrinsics[0] (fu)"), "{err}");
        let err = invalid(&EUROC_CAM0.replace("0.00981073058949", ".inf"));
        assert!(matches!(err, CameraError::NonFinite { ref field, .. } if field == "T_BS"), "{err}");
    }

    #[test]
    fn non_positive_focal_length_is_refused() {
        let err = invalid(&EUROC_CAM0.replace("457.296", "-457.296"));
        assert!(matches!(err, CameraError::NonPositive { ref field, .. } if field == "intrinsics[1] (fv)"), "{err}");
    }

    #[test]
    fn non_orthonormal_rotation_is_refused_not_fixed() {
        let err = invalid(&EUROC_CAM0.replace("0.999557249008", "0.9995"));
        assert!(matches!(err, CameraError::NotOrthonormal { deviation } if deviation > 1e-6), "{err}");
        assert!(err.to_string().contains("T_BS"));
    }

    #[test]
    fn zero_resolution_is_refused() {
        let err = invalid(&EUROC_CAM0.replace("[752, 480]", "[752, 0]"));
        assert!(matches!(err, CameraError::ZeroResolution { width: 752, height: 0 }), "{err}");
        let err = invalid(&EUROC_CAM0.replace("[752, 480]", "[-752, 480]"));
        assert!(matches!(err, CameraError::ZeroResolution { .. }), "{err}");
    }

    #[test]
    fn wrong_models_and_lengths_are_refused() {
        let err = invalid(&EUROC_CAM0.replace("pinhole", "omni"));
        assert!(matches!(err, CameraError::Unsupported { ref field, .. } if field == "camera_model"));
        let err = invalid(&EUROC_CAM0.replace("radial-tangential", "omni"));
        assert!(matches!(err, CameraError::Unsupported { ref field, .. } if field == "distortion_model"));
        let err = invalid(&EUROC_CAM0.replace("radial-tangential", "equidistant").replace(", 1.76187114e-05]", "]"));
        assert!(matches!(err, CameraError::WrongLength { found: 3, .. }), "{err}");
        let err = invalid(&EUROC_CAM0.replace(", 248.375]", "]"));
        assert!(matches!(err, CameraError::WrongLength { ref field, found: 3, .. } if field == "intrinsics"));
        let err = invalid(&EUROC_CAM0.replace("rate_hz: 20", "rate_hz: 0"));
        assert!(matches!(err, CameraError::NonPositive { ref field, .. } if field == "rate_hz"));
    }

    #[test]
    fn syntax_errors_name_the_file() {
        let err = parse_str("T_BS: [unclosed").unwrap_err();
        assert!(matches!(err, SensorYamlError::Syntax { .. }));
        assert!(err.to_string().starts_with("cam0/sensor.yaml: "), "{err}");
        let err = parse_str(&EUROC_CAM0.replace("intrinsics:", "intrinsic:")).unwrap_err();
        assert!(err.to_string().contains("intrinsics"), "{err}");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let err = read(Path::new("/nonexistent/cam9/sensor.yaml")).unwrap_err();
        assert!(matches!(err, SensorYamlError::Io { .. }));
        assert!(err.to_string().contains("/nonexistent/cam9/sensor.yaml"));
    }
}

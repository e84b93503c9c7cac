//! The manipulator input and output JSON of the design README, and their conversion to the
//! solver's types.
//!
//! Cameras come in two models: `pinhole` (the project's calibrated camera, pose
//! `T_world_camera`) and `simplified`, the paper's `x/(L+y) = h_x/f`, `z/(L+y) = h_z/f`
//! (optical axis along world +Y, the camera at distance `L` before the world origin, one scale
//! factor `f` in pixels). The simplified camera *is* a pinhole camera: fu = fv = f, no
//! distortion, centre `(0, -L, 0)`, camera x = world X, camera y = world -Z. It is converted to
//! one, with `h_x = u - cu` and `h_z = cv - v` (pixel rows grow downwards, z upwards).

use std::collections::BTreeMap;

use ispace_core::{Camera, Distortion, Intrinsics, Resolution};
use nalgebra::{Isometry3, IsometryMatrix3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::ManipulatorError;
use super::arm::{Arm, DhRow, Marker};
use super::detect::{RgbRange, default_thresholds};

/// One D-H row as written in JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DhRowJson {
    /// Twist (rad).
    pub alpha: f64,
    /// Length (m).
    pub a: f64,
    /// Offset (m).
    pub d: f64,
    /// Joint offset (rad).
    #[serde(default)]
    pub theta_offset: f64,
    /// Joint limits [min, max] (rad); default [-pi, pi].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<[f64; 2]>,
}

/// One marker as written in JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerJson {
    /// Name used by the observations.
    pub name: String,
    /// Link frame (0 = base).
    pub link: usize,
    /// Position in the link frame (m), gripper closed.
    pub offset: [f64; 3],
    /// Unit direction of the gap in the link frame, for a finger marker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_axis: Option<[f64; 3]>,
    /// Sticker radius (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Unit normal of the sticker's disc in the link frame (the side it is seen from).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
}

/// The arm description.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema), schema(as = ManipulatorArmJson))]
pub struct RobotJson {
    /// D-H rows, joint 1 first.
    pub dh: Vec<DhRowJson>,
    /// Markers.
    pub markers: Vec<MarkerJson>,
    /// Gripper gap range [min, max] (m); default [0, 0.1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_range: Option<[f64; 2]>,
}

/// A camera that sees the arm.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema), schema(as = ManipulatorCameraJson))]
#[serde(tag = "camera_model", rename_all = "lowercase")]
pub enum CameraJson {
    /// The calibrated pinhole camera with radial-tangential distortion.
    Pinhole {
        /// [fu, fv, cu, cv] (px).
        intrinsics: [f64; 4],
        /// [width, height] (px).
        resolution: [u32; 2],
        /// Must be "radial-tangential" when coefficients are given.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        distortion_model: Option<String>,
        /// [k1, k2, p1, p2] or with k3.
        #[serde(default)]
        distortion_coefficients: Vec<f64>,
        /// Camera pose in the world, 4x4 row-major (`X_world = T X_camera`).
        #[serde(rename = "T_world_camera")]
        t_world_camera: Vec<f64>,
    },
    /// The paper's simplified camera.
    Simplified {
        /// Scale factor (px).
        f: f64,
        /// Distance from the camera to the world origin along the optical axis (m).
        #[serde(rename = "L")]
        l: f64,
        /// [width, height] (px).
        resolution: [u32; 2],
        /// Principal point [cu, cv] (px); default the image centre.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        principal_point: Option<[f64; 2]>,
    },
}

/// Marker pixels of one frame: `{"B": [u, v]}` for one camera, `{"0": {"B": [u, v]}}` keyed
/// by camera index for several.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum MarkersJson {
    /// One camera.
    Single(BTreeMap<String, [f64; 2]>),
    /// Camera index -> marker pixels.
    PerCamera(BTreeMap<String, BTreeMap<String, [f64; 2]>>),
}

/// One observation frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameJson {
    /// Time stamp (ns).
    pub timestamp_ns: i64,
    /// Marker pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub markers: Option<MarkersJson>,
    /// An image of camera 0 to run marker detection on (path relative to the input file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// Images keyed by camera index, for several cameras.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub images: Option<BTreeMap<String, String>>,
}

/// What every manipulator file starts with: the arm, its base, the cameras, detection
/// thresholds and the pixel noise.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SetupJson {
    /// The arm.
    pub robot: RobotJson,
    /// Base pose in the world, 4x4 row-major; default identity.
    #[serde(rename = "T_world_base", default, skip_serializing_if = "Option::is_none")]
    pub t_world_base: Option<Vec<f64>>,
    /// The camera, or ...
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraJson>,
    /// ... several cameras.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<CameraJson>>,
    /// Per-marker colour thresholds; default the paper's Table 3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_thresholds_rgb: Option<BTreeMap<String, RgbRange>>,
    /// Standard deviation of a marker pixel (px); default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_sigma: Option<f64>,
}

/// The self-contained manipulator file of `ispace manipulator solve`: the setup and the
/// observation frames. (Keys the format does not have are ignored here; the readers name them
/// or refuse them, see the server's `lenient` module.)
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ManipulatorJson {
    /// Arm, base, cameras.
    #[serde(flatten)]
    pub setup: SetupJson,
    /// Observations.
    #[serde(default)]
    pub frames: Vec<FrameJson>,
}

/// Everything but the frames, checked and converted.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The arm with its base pose.
    pub arm: Arm,
    /// The cameras, by index.
    pub cameras: Vec<Camera>,
    /// Colour thresholds per marker name.
    pub thresholds: BTreeMap<String, RgbRange>,
    /// Marker pixel standard deviation (px).
    pub pixel_sigma: f64,
}

/// Marker pixels of one frame per camera: `(camera index, marker index, [u, v])`.
pub type MarkerPixels = Vec<(usize, usize, [f64; 2])>;

fn bad(what: String) -> ManipulatorError {
    ManipulatorError::BadDescription(what)
}

fn isometry_from_row_major(field: &str, values: &[f64]) -> Result<Isometry3<f64>, ManipulatorError> {
    if values.len() != 16 {
        return Err(bad(format!("{field} must have 16 numbers (4x4 row-major), got {}", values.len())));
    }
    let pose = ispace_core::pose_from_matrix(&Matrix4::from_row_slice(values))
        .map_err(|e| bad(format!("{field}: {}", e.to_string().replace("field `T_BS`: ", ""))))?;
    Ok(Isometry3::from_parts(pose.translation, UnitQuaternion::from_rotation_matrix(&pose.rotation)))
}

/// The 16 row-major numbers of a homogeneous pose matrix, as `T_world_camera` and
/// `T_world_base` are written.
pub fn row_major(m: &Matrix4<f64>) -> Vec<f64> {
    (0..4).flat_map(|r| (0..4).map(move |c| m[(r, c)])).collect()
}

impl CameraJson {
    /// The camera as a calibrated pinhole camera.
    pub fn to_camera(&self) -> Result<Camera, ManipulatorError> {
        match self {
            CameraJson::Pinhole {
                intrinsics,
                resolution,
                distortion_model,
                distortion_coefficients,
                t_world_camera,
            } => {
                if let Some(model) = distortion_model
                    && model != "radial-tangential"
                    && model != "radtan"
                {
                    return Err(bad(format!("distortion_model {model:?}: only radial-tangential is supported")));
                }
                let d = distortion_coefficients;
                if !(d.is_empty() || d.len() == 4 || d.len() == 5) {
                    return Err(bad(format!("distortion_coefficients must have 4 or 5 numbers, got {}", d.len())));
                }
                let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
                let distortion =
                    Distortion { k1: at(0), k2: at(1), p1: at(2), p2: at(3), k3: at(4), ..Distortion::none() };
                let pose = isometry_from_row_major("T_world_camera", t_world_camera)?;
                let [fu, fv, cu, cv] = *intrinsics;
                Ok(Camera::new(
                    Intrinsics { fu, fv, cu, cv },
                    distortion,
                    Resolution { width: resolution[0], height: resolution[1] },
                    IsometryMatrix3::from_parts(pose.translation, pose.rotation.to_rotation_matrix()),
                )?)
            }
            CameraJson::Simplified { f, l, resolution, principal_point } => {
                if !(l.is_finite() && *l > 0.0) {
                    return Err(bad(format!("simplified camera: L must be positive, got {l}")));
                }
                let [w, h] = *resolution;
                let [cu, cv] = principal_point.unwrap_or([(f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0]);
                Ok(Camera::new(
                    Intrinsics { fu: *f, fv: *f, cu, cv },
                    Distortion::none(),
                    Resolution { width: w, height: h },
                    simplified_world_from_camera(*l),
                )?)
            }
        }
    }
}

/// The pose of the paper's camera: at `(0, -L, 0)`, optical axis +Y, image x = +X, image
/// rows down = -Z.
pub fn simplified_world_from_camera(l_m: f64) -> IsometryMatrix3<f64> {
    // Columns: camera x, y, z axes in the world.
    let r = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    IsometryMatrix3::from_parts(Translation3::new(0.0, -l_m, 0.0), Rotation3::from_matrix_unchecked(r))
}

impl RobotJson {
    /// The arm at base pose `world_from_base`.
    pub fn to_arm(&self, world_from_base: Isometry3<f64>) -> Result<Arm, ManipulatorError> {
        let arm = Arm {
            dh: self
                .dh
                .iter()
                .map(|r| DhRow {
                    alpha_rad: r.alpha,
                    a_m: r.a,
                    d_m: r.d,
                    theta_offset_rad: r.theta_offset,
                    limits_rad: r.limits.unwrap_or([-std::f64::consts::PI, std::f64::consts::PI]),
                })
                .collect(),
            markers: self
                .markers
                .iter()
                .map(|m| Marker {
                    name: m.name.clone(),
                    link: m.link,
                    offset_m: m.offset.into(),
                    gap_axis: m.gap_axis.map(Into::into),
                    radius_m: m.radius.unwrap_or(0.0),
                    normal: m.normal.map(Into::into),
                })
                .collect(),
            gap_range_m: self.gap_range.unwrap_or([0.0, 0.1]),
            world_from_base,
        };
        arm.validate()?;
        Ok(arm)
    }

    /// The JSON form of an arm.
    pub fn from_arm(arm: &Arm) -> Self {
        Self {
            dh: arm
                .dh
                .iter()
                .map(|r| DhRowJson {
                    alpha: r.alpha_rad,
                    a: r.a_m,
                    d: r.d_m,
                    theta_offset: r.theta_offset_rad,
                    limits: Some(r.limits_rad),
                })
                .collect(),
            markers: arm
                .markers
                .iter()
                .map(|m| MarkerJson {
                    name: m.name.clone(),
                    link: m.link,
                    offset: m.offset_m.into(),
                    gap_axis: m.gap_axis.map(Into::into),
                    radius: (m.radius_m > 0.0).then_some(m.radius_m),
                    normal: m.normal.map(Into::into),
                })
                .collect(),
            gap_range: Some(arm.gap_range_m),
        }
    }
}

impl SetupJson {
    /// The setup of one camera and the shipped Scorbot or any arm, with defaults elsewhere.
    pub fn new(robot: RobotJson, cameras: Vec<CameraJson>) -> Self {
        let (camera, cameras) = match <[CameraJson; 1]>::try_from(cameras) {
            Ok([one]) => (Some(one), None),
            Err(many) => (None, Some(many)),
        };
        Self { robot, t_world_base: None, camera, cameras, color_thresholds_rgb: None, pixel_sigma: None }
    }

    /// Checks and converts everything but the frames.
    pub fn setup(&self) -> Result<Setup, ManipulatorError> {
        let world_from_base = match &self.t_world_base {
            Some(values) => isometry_from_row_major("T_world_base", values)?,
            None => Isometry3::identity(),
        };
        let arm = self.robot.to_arm(world_from_base)?;
        let cameras = match (&self.camera, &self.cameras) {
            (Some(_), Some(_)) => return Err(bad("give either `camera` or `cameras`, not both".into())),
            (Some(c), None) => vec![c.to_camera()?],
            (None, Some(list)) if !list.is_empty() => {
                list.iter().map(CameraJson::to_camera).collect::<Result<_, _>>()?
            }
            _ => return Err(ManipulatorError::NoCamera),
        };
        let mut thresholds = default_thresholds();
        if let Some(given) = &self.color_thresholds_rgb {
            for (name, range) in given {
                range.validate(name)?;
                thresholds.insert(name.clone(), *range);
            }
        }
        let pixel_sigma = self.pixel_sigma.unwrap_or(1.0);
        if !(pixel_sigma.is_finite() && pixel_sigma > 0.0) {
            return Err(bad(format!("pixel_sigma must be positive, got {pixel_sigma}")));
        }
        Ok(Setup { arm, cameras, thresholds, pixel_sigma })
    }
}

impl Setup {
    /// The marker pixels of a frame as (camera, marker, pixel), checking names, camera
    /// indices and numbers.
    pub fn marker_pixels(&self, markers: &MarkersJson) -> Result<MarkerPixels, ManipulatorError> {
        let mut out = Vec::new();
        let mut add = |camera: usize, set: &BTreeMap<String, [f64; 2]>| -> Result<(), ManipulatorError> {
            for (name, px) in set {
                let index = self.arm.marker_index(name).ok_or_else(|| ManipulatorError::UnknownMarker(name.clone()))?;
                if !(px[0].is_finite() && px[1].is_finite()) {
                    return Err(bad(format!("marker {name}: non-finite pixel {px:?}")));
                }
                out.push((camera, index, *px));
            }
            Ok(())
        };
        match markers {
            MarkersJson::Single(set) => {
                if self.cameras.len() != 1 {
                    return Err(bad(format!(
                        "{} cameras are configured: key the frame's markers by camera index",
                        self.cameras.len()
                    )));
                }
                add(0, set)?;
            }
            MarkersJson::PerCamera(per) => {
                for (key, set) in per {
                    let camera = key
                        .parse::<usize>()
                        .ok()
                        .filter(|c| *c < self.cameras.len())
                        .ok_or_else(|| ManipulatorError::CameraIndex(key.clone()))?;
                    add(camera, set)?;
                }
            }
        }
        Ok(out)
    }
}

/// One frame's result as written to `joints.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JointsFrameJson {
    /// Time stamp (ns).
    pub timestamp_ns: i64,
    /// Joint angles (rad); a variable the markers do not determine keeps its previous value
    /// and has `std` null.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub theta: Option<Vec<f64>>,
    /// Gripper gap (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gap: Option<f64>,
    /// Standard deviation of theta_1..theta_n (rad) then the gap (m); null = not determined.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std: Option<Vec<Option<f64>>>,
    /// RMS reprojection residual (px).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub residual_px: Option<f64>,
    /// The optimiser met its tolerances.
    pub converged: bool,
    /// The residual is what the pixel noise explains (chi-square test).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub consistent: Option<bool>,
    /// Another pose (the elbow-flipped one) fits the markers as well.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ambiguous: Option<bool>,
    /// Names of the variables the markers do not determine in this frame.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unobservable: Vec<String>,
    /// Markers used (or found in the image).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub markers_used: Vec<String>,
    /// Why there is no pose, or what detection reported.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn the_simplified_camera_is_equation_21() {
        let (f, l) = (5067.32, 1.355);
        let camera =
            CameraJson::Simplified { f, l, resolution: [3664, 2748], principal_point: None }.to_camera().unwrap();
        let (cu, cv) = (1831.5, 1373.5);
        for p in [Point3::new(0.06, 0.10, 0.06), Point3::new(-0.2, 0.3, 0.25), Point3::new(0.0, -0.5, 0.0)] {
            let px = camera.project(&p).unwrap();
            let (h_x, h_z) = (px.x - cu, cv - px.y);
            assert!((h_x - f * p.x / (l + p.y)).abs() < 1e-9);
            assert!((h_z - f * p.z / (l + p.y)).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_files_get_named_errors() {
        let robot = RobotJson::from_arm(&super::super::arm::scorbot());
        let camera = CameraJson::Simplified { f: 1000.0, l: 1.0, resolution: [100, 100], principal_point: None };
        let mut input = SetupJson::new(robot, vec![camera.clone()]);
        assert!(input.setup().is_ok());
        input.t_world_base = Some(vec![1.0; 15]);
        assert!(matches!(input.setup(), Err(ManipulatorError::BadDescription(m)) if m.contains("16 numbers")));
        input.t_world_base = Some(vec![f64::NAN; 16]);
        assert!(input.setup().is_err());
        input.t_world_base = None;
        input.cameras = Some(vec![camera]);
        assert!(matches!(input.setup(), Err(ManipulatorError::BadDescription(m)) if m.contains("either")));
        input.camera = None;
        input.cameras = Some(vec![]);
        assert!(matches!(input.setup(), Err(ManipulatorError::NoCamera)));
        // Unknown keys are the reader's to name or refuse (the server's `lenient` module).
        let text = r#"{"robot": {"dh": [{"alpha": 0, "a": 1, "d": 0, "bogus": 1}], "markers": []}, "frames": []}"#;
        assert!(serde_json::from_str::<ManipulatorJson>(text).is_ok());
    }

    #[test]
    fn marker_keys_are_checked() {
        let robot = RobotJson::from_arm(&super::super::arm::scorbot());
        let camera = CameraJson::Simplified { f: 1000.0, l: 1.0, resolution: [100, 100], principal_point: None };
        let input = SetupJson::new(robot, vec![camera]);
        let setup = input.setup().unwrap();
        let single: MarkersJson = serde_json::from_str(r#"{"B": [1, 2], "S": [3, 4]}"#).unwrap();
        assert_eq!(setup.marker_pixels(&single).unwrap(), vec![(0, 0, [1.0, 2.0]), (0, 3, [3.0, 4.0])]);
        let unknown: MarkersJson = serde_json::from_str(r#"{"Q": [1, 2]}"#).unwrap();
        assert!(matches!(setup.marker_pixels(&unknown), Err(ManipulatorError::UnknownMarker(n)) if n == "Q"));
        let per: MarkersJson = serde_json::from_str(r#"{"3": {"B": [1, 2]}}"#).unwrap();
        assert!(matches!(setup.marker_pixels(&per), Err(ManipulatorError::CameraIndex(k)) if k == "3"));
    }
}

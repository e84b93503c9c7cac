//! `ispace cameras import`: calibrations from other tools placed in the world.
//!
//! The files (see [`formats::calibrations`]) give lenses and, per rig, the cameras' poses
//! relative to each other. Each rig (or camera on its own) is placed in the world by one of,
//! in this order: a pose given for one of its cameras (`--world-from-camera`), landmarks
//! with known world positions seen by its cameras (the rig pose by least squares over all of
//! them, started from the linear solution of the camera that sees the most), or, for EuRoC
//! files, their `T_BS` as it is (ispace's own sequences give the world pose there). Every
//! camera then reports the landmarks' reprojection RMS and where its optical axis meets the
//! floor, the two figures that show a wrong calibration at a glance.

use crate::calibrate::LandmarksJson;
use formats::calibrations::{CalibrationFormat, EUROC_BODY, ImportError, ImportedCamera, ImportedFile};
use formats::sensor_yaml::SensorConfig;
use ispace_core::Camera;
use ispace_core::calibration::{Landmark, RigCamera, RigObservation, estimate_rig_pose};
use nalgebra::{IsometryMatrix3, Point2, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why an import failed.
#[derive(Debug, Error)]
pub enum CameraImportError {
    /// A file could not be read or its calibration is not usable.
    #[error(transparent)]
    File(#[from] ImportError),
    /// Two cameras have the same id.
    #[error("camera id {id:?} is given twice ({first} and {second}); name single-camera files with --id")]
    DuplicateId {
        /// The id.
        id: String,
        /// The first file.
        first: String,
        /// The second file.
        second: String,
    },
    /// More `--id` than single-camera files.
    #[error("{ids} --id given but only {files} single-camera files (Kalibr files name their cameras)")]
    TooManyIds {
        /// How many ids.
        ids: usize,
        /// How many files take one.
        files: usize,
    },
    /// A pose or landmark names a camera no file has.
    #[error("{what} names camera {id:?}, which no file has (cameras: {known})")]
    UnknownCamera {
        /// What names it.
        what: String,
        /// The id.
        id: String,
        /// The ids there are.
        known: String,
    },
    /// A `--world-from-camera` value that is not a pose.
    #[error("--world-from-camera {id}: {problem}")]
    BadPose {
        /// The camera.
        id: String,
        /// What is wrong.
        problem: String,
    },
    /// Two given poses for one rig.
    #[error("cameras {first} and {second} are on one rig ({rig}): give --world-from-camera for one of them")]
    TwoPoses {
        /// One camera.
        first: String,
        /// The other.
        second: String,
        /// The rig.
        rig: String,
    },
    /// A landmark that does not say which camera saw it.
    #[error("landmark {name}: give its \"camera\" (several cameras are imported)")]
    LandmarkCamera {
        /// The landmark.
        name: String,
    },
    /// A camera (and its rig) with no way into the world.
    #[error(
        "camera {id} has no world pose: give --world-from-camera {id} \"tx ty tz qx qy qz qw\", or landmarks (with their \"camera\") seen by it{}",
        if rig.is_empty() { String::new() } else { format!(" or by a camera on its rig ({rig})") }
    )]
    Unplaced {
        /// The camera.
        id: String,
        /// Its rig, or empty.
        rig: String,
    },
    /// The landmark solve failed.
    #[error("landmarks of {cameras}: {problem}")]
    Landmarks {
        /// The cameras whose landmarks were used.
        cameras: String,
        /// What the solver said, with the landmarks named.
        problem: String,
    },
    /// A placed camera is not a valid camera.
    #[error("camera {id}: {source}")]
    Camera {
        /// The camera.
        id: String,
        /// What the model said.
        source: ispace_core::CameraError,
    },
    /// `--strict` and keys the format does not have.
    #[error("unknown keys (--strict): {}", keys.join(", "))]
    Strict {
        /// The keys, with their files.
        keys: Vec<String>,
    },
}

/// What to import.
#[derive(Debug, Clone, Default)]
pub struct ImportRequest {
    /// The calibration files, in order.
    pub files: Vec<PathBuf>,
    /// Their format; `None` guesses it per file.
    pub format: Option<CalibrationFormat>,
    /// Ids of the single-camera files' cameras, in order.
    pub ids: Vec<String>,
    /// Given world poses (`world_from_camera`) by camera id.
    pub poses: Vec<(String, IsometryMatrix3<f64>)>,
    /// Landmarks with known world positions and their pixels.
    pub landmarks: Option<LandmarksJson>,
    /// Refuse keys the formats do not have.
    pub strict: bool,
}

/// How a camera got into the world, and the figures that check it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraReport {
    /// The camera.
    pub id: String,
    /// The file it came from.
    pub file: PathBuf,
    /// The format it was read as.
    pub format: CalibrationFormat,
    /// How its world pose was found.
    pub placed_by: String,
    /// Landmarks it sees.
    pub landmarks: usize,
    /// Their reprojection RMS (px), when it sees any.
    pub rms_px: Option<f64>,
    /// Where its optical axis meets the floor (m), `None` when it looks above the horizon.
    pub floor_point_m: Option<[f64; 2]>,
}

/// The result: the cameras as `sensor.yaml` configurations, their reports and the warnings
/// (one per ignored key).
#[derive(Debug, Clone)]
pub struct ImportResult {
    /// Id and configuration per camera, in the files' order.
    pub cameras: Vec<(String, SensorConfig)>,
    /// One report per camera.
    pub reports: Vec<CameraReport>,
    /// One per key the formats do not have.
    pub warnings: Vec<String>,
}

/// `"tx ty tz qx qy qz qw"` (spaces or commas) as `world_from_camera`; the quaternion
/// (Hamilton, `w` last) is normalised when it is within 1e-3 of unit length (rounded digits),
/// refused otherwise.
pub fn parse_pose(text: &str) -> Result<IsometryMatrix3<f64>, String> {
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().map_err(|e| format!("{t:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let &[tx, ty, tz, qx, qy, qz, qw] = values.as_slice() else {
        return Err(format!("expected 7 numbers \"tx ty tz qx qy qz qw\", got {}", values.len()));
    };
    if values.iter().any(|v| !v.is_finite()) {
        return Err("a value is not finite".into());
    }
    let q = Quaternion::new(qw, qx, qy, qz);
    if (q.norm() - 1.0).abs() > 1e-3 {
        return Err(format!("the quaternion has length {:.6}, not 1", q.norm()));
    }
    let rotation = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Ok(IsometryMatrix3::from_parts(Translation3::new(tx, ty, tz), rotation))
}

/// Where the optical axis meets the floor z = 0, if it points down.
pub fn floor_point(camera: &Camera) -> Option<[f64; 2]> {
    let centre = camera.centre_in_world();
    let axis = camera.world_from_camera().rotation * Vector3::z();
    if axis.z >= -1e-9 {
        return None;
    }
    let t = -centre.z / axis.z;
    (t > 0.0).then(|| [centre.x + t * axis.x, centre.y + t * axis.y])
}

struct Loaded {
    file: PathBuf,
    format: CalibrationFormat,
    camera: ImportedCamera,
}

/// The default id of the `index`-th single-camera file: a EuRoC `camN/sensor.yaml` is named
/// by its folder, others `cam<index>`.
fn default_id(path: &Path, format: Option<CalibrationFormat>, index: usize) -> String {
    let euroc_folder = path
        .file_name()
        .is_some_and(|n| n == "sensor.yaml")
        .then(|| path.parent().and_then(Path::file_name).map(|n| n.to_string_lossy().into_owned()))
        .flatten()
        .filter(|_| format.is_none_or(|f| f == CalibrationFormat::Euroc));
    euroc_folder.unwrap_or_else(|| format!("cam{index}"))
}

/// Reads the files, places every rig in the world and checks each camera.
pub fn import_cameras(request: &ImportRequest) -> Result<ImportResult, CameraImportError> {
    let mut loaded: Vec<Loaded> = Vec::new();
    let mut ignored = Vec::new();
    let mut single = 0;
    for path in &request.files {
        let id = match request.ids.get(single) {
            Some(id) => id.clone(),
            None => default_id(path, request.format, single),
        };
        let file: ImportedFile = formats::calibrations::read(path, request.format, &id)?;
        if file.format != CalibrationFormat::Kalibr {
            single += 1;
        }
        ignored.extend(file.ignored_keys.iter().map(|k| format!("{k} ({})", path.display())));
        for camera in file.cameras {
            if let Some(other) = loaded.iter().find(|l| l.camera.id == camera.id) {
                return Err(CameraImportError::DuplicateId {
                    id: camera.id,
                    first: other.file.display().to_string(),
                    second: path.display().to_string(),
                });
            }
            loaded.push(Loaded { file: path.clone(), format: file.format, camera });
        }
    }
    if request.ids.len() > single {
        return Err(CameraImportError::TooManyIds { ids: request.ids.len(), files: single });
    }
    if request.strict && !ignored.is_empty() {
        return Err(CameraImportError::Strict { keys: ignored });
    }
    let warnings: Vec<String> = ignored.iter().map(|k| format!("unknown key `{k}` ignored")).collect();
    let known = loaded.iter().map(|l| l.camera.id.clone()).collect::<Vec<_>>().join(", ");
    let index_of = |id: &str| loaded.iter().position(|l| l.camera.id == id);
    for (id, _) in &request.poses {
        if index_of(id).is_none() {
            return Err(CameraImportError::UnknownCamera {
                what: "--world-from-camera".into(),
                id: id.clone(),
                known: known.clone(),
            });
        }
    }
    // Landmarks by camera index.
    let mut seen: Vec<Vec<(String, Landmark)>> = vec![Vec::new(); loaded.len()];
    for (k, l) in request.landmarks.iter().flat_map(|set| set.landmarks.iter()).enumerate() {
        let name = l.name.clone().unwrap_or_else(|| format!("#{k}"));
        let index = match (&l.camera, loaded.len()) {
            (Some(id), _) => index_of(id).ok_or_else(|| CameraImportError::UnknownCamera {
                what: format!("landmark {name}"),
                id: id.clone(),
                known: known.clone(),
            })?,
            (None, 1) => 0,
            (None, _) => return Err(CameraImportError::LandmarkCamera { name }),
        };
        seen[index].push((name, Landmark { world: l.world.into(), pixel: Point2::from(l.pixel) }));
    }
    // Rigs: the file's rig name, or the camera alone.
    let rig_of = |i: usize| loaded[i].camera.rig.clone().unwrap_or_else(|| format!("camera {}", loaded[i].camera.id));
    let mut rigs: Vec<String> = Vec::new();
    for i in 0..loaded.len() {
        if !rigs.contains(&rig_of(i)) {
            rigs.push(rig_of(i));
        }
    }
    let mut world_from_rig: Vec<Option<(IsometryMatrix3<f64>, String)>> = vec![None; loaded.len()];
    for rig in &rigs {
        let members: Vec<usize> = (0..loaded.len()).filter(|&i| rig_of(i) == *rig).collect();
        let given: Vec<(usize, &IsometryMatrix3<f64>)> = request
            .poses
            .iter()
            .filter_map(|(id, pose)| Some((index_of(id)?, pose)))
            .filter(|(i, _)| members.contains(i))
            .collect();
        let placed = match given.as_slice() {
            [(i, _), (j, _), ..] => {
                return Err(CameraImportError::TwoPoses {
                    first: loaded[*i].camera.id.clone(),
                    second: loaded[*j].camera.id.clone(),
                    rig: rig.clone(),
                });
            }
            [(i, pose)] => {
                let rig_from_camera = loaded[*i].camera.camera.world_from_camera();
                Some((*pose * rig_from_camera.inverse(), format!("given pose of {}", loaded[*i].camera.id)))
            }
            [] if members.iter().any(|&i| !seen[i].is_empty()) => Some(place_by_landmarks(&loaded, &members, &seen)?),
            [] if loaded[members[0]].camera.rig.as_deref() == Some(EUROC_BODY) => {
                Some((IsometryMatrix3::identity(), "T_BS as the world pose".to_owned()))
            }
            [] => None,
        };
        let Some(placed) = placed else {
            let i = members[0];
            let rig = if members.len() > 1 { loaded[i].camera.rig.clone().unwrap_or_default() } else { String::new() };
            return Err(CameraImportError::Unplaced { id: loaded[i].camera.id.clone(), rig });
        };
        for &i in &members {
            world_from_rig[i] = Some(placed.clone());
        }
    }
    let mut cameras = Vec::with_capacity(loaded.len());
    let mut reports = Vec::with_capacity(loaded.len());
    for (i, l) in loaded.iter().enumerate() {
        let Some((pose, placed_by)) = &world_from_rig[i] else {
            return Err(CameraImportError::Unplaced { id: l.camera.id.clone(), rig: String::new() });
        };
        let lens = &l.camera.camera;
        let camera =
            Camera::new(*lens.intrinsics(), *lens.distortion(), lens.resolution(), pose * lens.world_from_camera())
                .map_err(|source| CameraImportError::Camera { id: l.camera.id.clone(), source })?;
        let rms_px = rms(&camera, &seen[i]);
        reports.push(CameraReport {
            id: l.camera.id.clone(),
            file: l.file.clone(),
            format: l.format,
            placed_by: placed_by.clone(),
            landmarks: seen[i].len(),
            rms_px,
            floor_point_m: floor_point(&camera),
        });
        let comment = format!("imported from {} ({})", l.file.display(), l.format.name());
        cameras.push((
            l.camera.id.clone(),
            SensorConfig {
                camera,
                rate_hz: l.camera.rate_hz,
                comment: Some(comment),
                masks: false,
                ignored_keys: Vec::new(),
            },
        ));
    }
    Ok(ImportResult { cameras, reports, warnings })
}

/// RMS reprojection error (px) of landmarks; a landmark that does not project counts as
/// infinitely far off.
fn rms(camera: &Camera, landmarks: &[(String, Landmark)]) -> Option<f64> {
    if landmarks.is_empty() {
        return None;
    }
    let sum: f64 = landmarks
        .iter()
        .map(|(_, l)| camera.project(&l.world).map_or(f64::INFINITY, |p| (p - l.pixel).norm_squared()))
        .sum();
    Some((sum / landmarks.len() as f64).sqrt())
}

/// A rig's world pose from the landmarks its cameras see.
fn place_by_landmarks(
    loaded: &[Loaded],
    members: &[usize],
    seen: &[Vec<(String, Landmark)>],
) -> Result<(IsometryMatrix3<f64>, String), CameraImportError> {
    let rig_cameras: Vec<RigCamera<'_>> = members
        .iter()
        .map(|&i| RigCamera {
            camera: &loaded[i].camera.camera,
            camera_from_rig: *loaded[i].camera.camera.camera_from_world(),
        })
        .collect();
    let mut observations = Vec::new();
    let mut names = Vec::new();
    for (c, &i) in members.iter().enumerate() {
        for (name, landmark) in &seen[i] {
            observations.push(RigObservation { camera: c, landmark: *landmark });
            names.push(format!("{name} ({})", loaded[i].camera.id));
        }
    }
    let with: Vec<String> =
        members.iter().filter(|&&i| !seen[i].is_empty()).map(|&i| loaded[i].camera.id.clone()).collect();
    let estimate = estimate_rig_pose(&rig_cameras, &observations).map_err(|e| {
        let detail = match &e {
            ispace_core::calibration::CalibrationError::BehindCamera { indices } => {
                format!(" ({})", indices.iter().filter_map(|&k| names.get(k).cloned()).collect::<Vec<_>>().join(", "))
            }
            ispace_core::calibration::CalibrationError::NonFinite { index }
            | ispace_core::calibration::CalibrationError::Unprojectable { index } => {
                format!(" ({})", names.get(*index).cloned().unwrap_or_default())
            }
            _ => String::new(),
        };
        CameraImportError::Landmarks { cameras: with.join(", "), problem: format!("{e}{detail}") }
    })?;
    let how = format!(
        "landmarks: {} of {} ({}), RMS {:.3} px",
        observations.len(),
        if with.len() == 1 { "one camera".to_owned() } else { format!("{} cameras", with.len()) },
        with.join(", "),
        estimate.rms_px
    );
    Ok((estimate.world_from_rig, how))
}

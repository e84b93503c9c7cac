//! `ispace manipulator`: joint angles of arms watched by the fixed cameras (seed 002), around
//! `pose::manipulator`. A [`ManipulatorSession`] turns frames (marker pixels, or images run
//! through sticker detection) into joint estimates, each from the previous one; the CLI runs
//! one over a file, the server keeps one per registered arm. [`fixture`] writes seed 002's
//! fixtures in the input formats; [`bench`] is `ispace manipulator bench`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use fixtures::manipulator::{self as fx, Example};
use image::RgbImage;
use pose::manipulator::detect::{MarkerDetection, detect_markers};
use pose::manipulator::format::{
    CameraJson, FrameJson, JointsFrameJson, ManipulatorJson, MarkersJson, RobotJson, Setup, SetupJson, row_major,
};
use pose::manipulator::identify::{IdentifyJson, StaticPoseJson, scorbot_parameters};
use pose::manipulator::scale::{ScaleInput, ScalePoint};
use pose::manipulator::solve::project_markers;
use pose::manipulator::solve::solve_reacquiring;
use pose::manipulator::{Joints, ManipulatorError, MarkerObservation, SolveParams, scorbot};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub mod bench;
pub mod fixture;

pub use fixture::{ManipulatorScene, TruthFrameJson, TruthJson, example_input, identification_json, write_fixture};

/// Why a manipulator file or frame cannot be used.
#[derive(Debug, Error)]
pub enum ManipulatorFileError {
    /// Not JSON of the expected shape.
    #[error("not a manipulator file: {0}")]
    Syntax(#[from] serde_json::Error),
    /// The description, cameras or observations are invalid.
    #[error(transparent)]
    Manipulator(#[from] ManipulatorError),
    /// An image could not be read or decoded.
    #[error("image {path}: {reason}")]
    Image {
        /// Where.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A frame gives neither markers nor an image.
    #[error("frame {index} (t={timestamp_ns} ns) gives neither markers nor an image")]
    EmptyFrame {
        /// Index in the file.
        index: usize,
        /// Its time.
        timestamp_ns: i64,
    },
}

/// The output file of `ispace manipulator solve`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointsJson {
    /// Variable names, in the order of `theta` then `gap` (and of `std`).
    pub variables: Vec<String>,
    /// One entry per input frame.
    pub frames: Vec<JointsFrameJson>,
}

/// One arm's running estimate.
pub struct ManipulatorSession {
    setup: Setup,
    params: SolveParams,
    previous: Option<Joints>,
    /// Which variables of `previous` its frame did not determine (held, not estimated).
    held: Vec<bool>,
}

/// Names of the variables of an arm: theta1..thetaN, gap.
pub fn variable_names(joints: usize) -> Vec<String> {
    (1..=joints).map(|i| format!("theta{i}")).chain(std::iter::once("gap".to_owned())).collect()
}

impl ManipulatorSession {
    /// A session for a checked setup.
    pub fn new(setup: Setup) -> Self {
        let params = SolveParams { pixel_sigma: setup.pixel_sigma, ..SolveParams::default() };
        Self { setup, params, previous: None, held: Vec::new() }
    }

    /// The setup.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// Solves one frame of marker pixels.
    pub fn markers(&mut self, timestamp_ns: i64, markers: &MarkersJson) -> Result<JointsFrameJson, ManipulatorError> {
        let pixels = self.setup.marker_pixels(markers)?;
        let observations: Vec<MarkerObservation> = pixels
            .into_iter()
            .map(|(camera, marker, pixel)| MarkerObservation { camera, marker, pixel, sigma_px: None })
            .collect();
        Ok(self.observations(timestamp_ns, &observations, Vec::new(), false))
    }

    /// Detects the stickers in one image per camera (`(camera index, image)`), then solves.
    pub fn images(
        &mut self,
        timestamp_ns: i64,
        images: &[(usize, RgbImage)],
    ) -> Result<JointsFrameJson, ManipulatorError> {
        let (observations, notes) = self.detect(images)?;
        Ok(self.centroids(timestamp_ns, &observations, notes))
    }

    /// Solves one frame of sticker centroids as [`detect`](Self::detect) measures them: the
    /// markers are predicted at their projected discs' centroids.
    pub fn centroids(
        &mut self,
        timestamp_ns: i64,
        observations: &[MarkerObservation],
        notes: Vec<String>,
    ) -> JointsFrameJson {
        self.observations(timestamp_ns, observations, notes, true)
    }

    /// Sticker detection in each camera's image: the expected sticker size from the marker's
    /// radius and its distance to the camera (at the last estimate, else at the base), and an
    /// ambiguity settled by the last estimate's projection when it is clear.
    pub fn detect(
        &self,
        images: &[(usize, RgbImage)],
    ) -> Result<(Vec<MarkerObservation>, Vec<String>), ManipulatorError> {
        let arm = &self.setup.arm;
        let names: Vec<String> = arm.markers.iter().map(|m| m.name.clone()).collect();
        let predicted = self.previous.as_ref().map(|j| project_markers(arm, &self.setup.cameras, j));
        let frames = self.previous.as_ref().map(|j| arm.link_frames(&j.theta_rad));
        let mut observations = Vec::new();
        let mut notes = Vec::new();
        for (camera_index, image) in images {
            let camera = self
                .setup
                .cameras
                .get(*camera_index)
                .ok_or_else(|| ManipulatorError::CameraIndex(camera_index.to_string()))?;
            let resolution = camera.resolution();
            if (image.width(), image.height()) != (resolution.width, resolution.height) {
                return Err(ManipulatorError::BadDescription(format!(
                    "camera {camera_index}: image is {}x{}, the camera {}x{}",
                    image.width(),
                    image.height(),
                    resolution.width,
                    resolution.height
                )));
            }
            let radii: Vec<Option<f64>> = arm
                .markers
                .iter()
                .enumerate()
                .map(|(m, marker)| {
                    (marker.radius_m > 0.0).then(|| {
                        let at = frames
                            .as_ref()
                            .zip(self.previous.as_ref())
                            .and_then(|(f, j)| arm.marker_position(f, m, j.gap_m))
                            .unwrap_or_else(|| nalgebra::Point3::from(arm.world_from_base.translation.vector));
                        camera.intrinsics().fu * marker.radius_m / (camera.centre_in_world() - at).norm().max(1e-3)
                    })
                })
                .collect();
            let found = detect_markers(image, &self.setup.thresholds, &names, &radii);
            for (m, name) in names.iter().enumerate() {
                let detection = &found[name];
                let guess =
                    predicted.as_ref().and_then(|p| p.get(*camera_index)).and_then(|p| p.get(m)).copied().flatten();
                let gate = radii[m].map_or(40.0, |r| 4.0 * r + 10.0);
                let blob = match (detection, guess) {
                    (MarkerDetection::Found { blob }, _) => Some(*blob),
                    (MarkerDetection::Ambiguous { .. }, Some(g)) => detection.resolve(g, gate),
                    _ => None,
                };
                match (blob, detection) {
                    (Some(blob), _) => observations.push(MarkerObservation {
                        camera: *camera_index,
                        marker: m,
                        pixel: blob.centroid,
                        sigma_px: Some(blob.centroid_sigma_px),
                    }),
                    (None, MarkerDetection::Ambiguous { candidates }) => {
                        notes.push(format!(
                            "camera {camera_index}: {name} ambiguous ({} sticker-like regions)",
                            candidates.len()
                        ));
                    }
                    (None, MarkerDetection::Missing { reason, .. }) => {
                        notes.push(format!("camera {camera_index}: {name} missing ({reason})"))
                    }
                    (None, MarkerDetection::Found { .. }) => {}
                }
            }
        }
        Ok((observations, notes))
    }

    /// Solves one frame; `disc_centroids`: the pixels are blob centroids (see
    /// [`SolveParams::disc_centroids`]).
    fn observations(
        &mut self,
        timestamp_ns: i64,
        observations: &[MarkerObservation],
        notes: Vec<String>,
        disc_centroids: bool,
    ) -> JointsFrameJson {
        let params = SolveParams { disc_centroids, ..self.params };
        let arm = &self.setup.arm;
        // Each marker once, in the description's order, however many cameras saw it.
        let used: Vec<String> = arm
            .markers
            .iter()
            .enumerate()
            .filter(|(m, _)| observations.iter().any(|o| o.marker == *m))
            .map(|(_, marker)| marker.name.clone())
            .collect();
        let names = variable_names(arm.joint_count());
        match solve_reacquiring(arm, &self.setup.cameras, observations, self.previous.as_ref(), &self.held, &params) {
            Ok(sol) => {
                let unobservable =
                    sol.std.iter().zip(&names).filter(|(s, _)| s.is_none()).map(|(_, n)| n.clone()).collect();
                let frame = JointsFrameJson {
                    timestamp_ns,
                    theta: Some(sol.joints.theta_rad.clone()),
                    gap: Some(sol.joints.gap_m),
                    std: Some(sol.std.clone()),
                    residual_px: Some(sol.residual_rms_px),
                    converged: sol.converged,
                    consistent: Some(sol.consistent),
                    ambiguous: Some(sol.ambiguous),
                    unobservable,
                    markers_used: used,
                    error: (!notes.is_empty()).then(|| notes.join("; ")),
                };
                // An inconsistent fit (markers no pose explains) does not seed the next frame.
                if sol.consistent {
                    self.held = sol.std.iter().map(Option::is_none).collect();
                    self.previous = Some(sol.joints);
                }
                frame
            }
            Err(e) => JointsFrameJson {
                timestamp_ns,
                theta: None,
                gap: None,
                std: None,
                residual_px: None,
                converged: false,
                consistent: None,
                ambiguous: None,
                unobservable: Vec::new(),
                markers_used: used,
                error: Some(notes.into_iter().chain(std::iter::once(e.to_string())).collect::<Vec<_>>().join("; ")),
            },
        }
    }
}

/// Reads an image for camera `camera` from a path relative to the input file's folder.
fn read_image(base: &Path, relative: &str) -> Result<RgbImage, ManipulatorFileError> {
    let path = base.join(relative);
    let image =
        image::open(&path).map_err(|e| ManipulatorFileError::Image { path: path.clone(), reason: e.to_string() })?;
    Ok(image.to_rgb8())
}

/// The images of a frame as (camera index, path).
fn frame_images(frame: &FrameJson, cameras: usize) -> Result<Vec<(usize, String)>, ManipulatorError> {
    let mut out = Vec::new();
    if let Some(path) = &frame.image {
        out.push((0, path.clone()));
    }
    if let Some(map) = &frame.images {
        for (key, path) in map {
            let camera = key
                .parse::<usize>()
                .ok()
                .filter(|c| *c < cameras)
                .ok_or_else(|| ManipulatorError::CameraIndex(key.clone()))?;
            out.push((camera, path.clone()));
        }
    }
    Ok(out)
}

/// Runs `ispace manipulator solve` on a parsed file whose images are relative to `base`.
/// A frame that cannot be solved (too few markers, ...) is reported in its entry, not fatal;
/// an unreadable image or a malformed frame is.
pub fn solve_file(
    input: &ManipulatorJson,
    base: &Path,
    progress: &dyn Fn(usize),
) -> Result<JointsJson, ManipulatorFileError> {
    let setup = input.setup.setup()?;
    let joints = setup.arm.joint_count();
    let cameras = setup.cameras.len();
    let mut session = ManipulatorSession::new(setup);
    let mut frames = Vec::with_capacity(input.frames.len());
    for (index, frame) in input.frames.iter().enumerate() {
        let images = frame_images(frame, cameras)?;
        let result = match (&frame.markers, images.is_empty()) {
            (Some(markers), _) => session.markers(frame.timestamp_ns, markers)?,
            (None, false) => {
                let decoded = images
                    .iter()
                    .map(|(c, p)| Ok((*c, read_image(base, p)?)))
                    .collect::<Result<Vec<_>, ManipulatorFileError>>()?;
                session.images(frame.timestamp_ns, &decoded)?
            }
            (None, true) => return Err(ManipulatorFileError::EmptyFrame { index, timestamp_ns: frame.timestamp_ns }),
        };
        frames.push(result);
        progress(index + 1);
    }
    Ok(JointsJson { variables: variable_names(joints), frames })
}

/// What `ispace manipulator detect` prints per frame.
#[derive(Debug, Clone, Serialize)]
pub struct DetectionFrameJson {
    /// Time (ns).
    pub timestamp_ns: i64,
    /// Camera index -> marker name -> detection.
    pub cameras: BTreeMap<String, BTreeMap<String, MarkerDetection>>,
}

/// Runs sticker detection on every frame image of a file (no solving, no predictions).
pub fn detect_file(input: &ManipulatorJson, base: &Path) -> Result<Vec<DetectionFrameJson>, ManipulatorFileError> {
    let setup = input.setup.setup()?;
    let names: Vec<String> = setup.arm.markers.iter().map(|m| m.name.clone()).collect();
    let base_point = nalgebra::Point3::from(setup.arm.world_from_base.translation.vector);
    let mut out = Vec::new();
    for frame in &input.frames {
        let mut cameras = BTreeMap::new();
        for (c, path) in frame_images(frame, setup.cameras.len())? {
            let image = read_image(base, &path)?;
            let camera = &setup.cameras[c];
            let distance = (camera.centre_in_world() - base_point).norm().max(1e-3);
            let radii: Vec<Option<f64>> = setup
                .arm
                .markers
                .iter()
                .map(|m| (m.radius_m > 0.0).then(|| camera.intrinsics().fu * m.radius_m / distance))
                .collect();
            cameras.insert(c.to_string(), detect_markers(&image, &setup.thresholds, &names, &radii));
        }
        out.push(DetectionFrameJson { timestamp_ns: frame.timestamp_ns, cameras });
    }
    Ok(out)
}

//! `ispace manipulator`: joint angles of arms watched by the fixed cameras (seed 002), around
//! `pose::manipulator`. A [`ManipulatorSession`] turns frames (marker pixels, or images run
//! through sticker detection) into joint estimates, each from the previous one; the CLI runs
//! one over a file, the server keeps one per registered arm. Also writes seed 002's fixtures
//! in the input formats.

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
use pose::manipulator::{Joints, ManipulatorError, MarkerObservation, SolveParams, scorbot, solve};
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
}

/// Names of the variables of an arm: theta1..thetaN, gap.
pub fn variable_names(joints: usize) -> Vec<String> {
    (1..=joints).map(|i| format!("theta{i}")).chain(std::iter::once("gap".to_owned())).collect()
}

impl ManipulatorSession {
    /// A session for a checked setup.
    pub fn new(setup: Setup) -> Self {
        let params = SolveParams { pixel_sigma: setup.pixel_sigma, ..SolveParams::default() };
        Self { setup, params, previous: None }
    }

    /// The setup.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// Solves one frame of marker pixels.
    pub fn markers(&mut self, timestamp_ns: i64, markers: &MarkersJson) -> Result<JointsFrameJson, ManipulatorError> {
        let pixels = self.setup.marker_pixels(markers)?;
        let observations: Vec<MarkerObservation> =
            pixels.into_iter().map(|(camera, marker, pixel)| MarkerObservation { camera, marker, pixel }).collect();
        Ok(self.observations(timestamp_ns, &observations, Vec::new()))
    }

    /// Detects the stickers in one image per camera (`(camera index, image)`), then solves.
    pub fn images(
        &mut self,
        timestamp_ns: i64,
        images: &[(usize, RgbImage)],
    ) -> Result<JointsFrameJson, ManipulatorError> {
        let (observations, notes) = self.detect(images)?;
        Ok(self.observations(timestamp_ns, &observations, notes))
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
                let centre = match (detection, guess) {
                    (MarkerDetection::Found { blob }, _) => Some(blob.centroid),
                    (MarkerDetection::Ambiguous { .. }, Some(g)) => detection.resolve(g, gate),
                    _ => None,
                };
                match (centre, detection) {
                    (Some(pixel), _) => {
                        observations.push(MarkerObservation { camera: *camera_index, marker: m, pixel })
                    }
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

    fn observations(
        &mut self,
        timestamp_ns: i64,
        observations: &[MarkerObservation],
        notes: Vec<String>,
    ) -> JointsFrameJson {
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
        match solve(arm, &self.setup.cameras, observations, self.previous.as_ref(), &self.params) {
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

/// Seed 002's fixtures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManipulatorScene {
    /// Example 1 as marker pixels (`input.json`, `truth.json`).
    Example(Example),
    /// An example as rendered images (`input.json` with `image` frames, `images/`).
    Images(Example),
    /// The 90-pose identification set (`identify.json`, `truth.json`).
    Identify,
    /// The 30-point scale-factor set (`points.json`, `truth.json`).
    Scale,
}

impl std::str::FromStr for ManipulatorScene {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "manipulator-ex1" => Self::Example(Example::One),
            "manipulator-ex2" => Self::Example(Example::Two),
            "manipulator-ex1-images" => Self::Images(Example::One),
            "manipulator-ex2-images" => Self::Images(Example::Two),
            "manipulator-identify" => Self::Identify,
            "manipulator-scale" => Self::Scale,
            other => {
                return Err(format!(
                    "unknown manipulator scene {other:?}: manipulator-ex1, manipulator-ex2, manipulator-ex1-images, manipulator-ex2-images, manipulator-identify, manipulator-scale"
                ));
            }
        })
    }
}

/// A camera as written in the input file: the paper's camera in its simplified form, any
/// other as a calibrated pinhole.
fn camera_json(camera: &ispace_core::Camera, simplified: bool) -> CameraJson {
    let k = camera.intrinsics();
    let r = camera.resolution();
    if simplified {
        return CameraJson::Simplified {
            f: k.fu,
            l: fx::PAPER_L_M,
            resolution: [r.width, r.height],
            principal_point: Some([k.cu, k.cv]),
        };
    }
    let d = camera.distortion();
    CameraJson::Pinhole {
        intrinsics: [k.fu, k.fv, k.cu, k.cv],
        resolution: [r.width, r.height],
        distortion_model: Some("radial-tangential".into()),
        distortion_coefficients: vec![d.k1, d.k2, d.p1, d.p2],
        t_world_camera: row_major(&camera.world_from_camera().to_homogeneous()),
    }
}

/// The true joints of a fixture, per frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TruthJson {
    /// Per frame: time, theta (rad), gap (m).
    pub frames: Vec<TruthFrameJson>,
}

/// One true pose.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TruthFrameJson {
    /// Time (ns).
    pub timestamp_ns: i64,
    /// Joint angles (rad).
    pub theta: Vec<f64>,
    /// Gap (m).
    pub gap: f64,
}

fn markers_json(pixels: &[Option<nalgebra::Point2<f64>>; 4]) -> BTreeMap<String, [f64; 2]> {
    fx::MARKERS.iter().zip(pixels).filter_map(|(n, p)| p.map(|p| ((*n).to_owned(), [p.x, p.y]))).collect()
}

/// Writes a seed-002 fixture into a new folder (through a staging folder: all or nothing).
/// `cameras` is 1 (the paper's camera) or 2 (plus a calibrated side camera with distortion);
/// `frames` caps the rendered images.
pub fn write_fixture(
    scene: ManipulatorScene,
    out_dir: &Path,
    cameras: usize,
    frames: usize,
    seed: u64,
) -> std::io::Result<String> {
    let staging = out_dir.with_extension("partial");
    std::fs::create_dir_all(&staging)?;
    let summary = match scene {
        ManipulatorScene::Example(which) => {
            let (input, truth) = example_input(which, cameras, seed);
            std::fs::write(staging.join("input.json"), pretty(&input)?)?;
            std::fs::write(staging.join("truth.json"), pretty(&truth)?)?;
            format!(
                "{} frames at 7.5 fps, {} camera(s), 1 px marker noise",
                input.frames.len(),
                input.setup.cameras.as_ref().map_or(1, Vec::len)
            )
        }
        ManipulatorScene::Images(which) => {
            let camera = fx::paper_camera(0.25);
            let g = fx::ScorbotGeometry::paper_estimate();
            let count = (fx::duration_s(which) * fx::FRAME_RATE_HZ + 1e-9).floor() as usize + 1;
            let step = count.div_ceil(frames.max(1));
            std::fs::create_dir_all(staging.join("images"))?;
            let mut input_frames = Vec::new();
            let mut truth = Vec::new();
            for k in (0..count).step_by(step) {
                let t = k as f64 / fx::FRAME_RATE_HZ;
                let Some((theta, gap)) = fx::commanded_joints(&g, which, t) else { continue };
                let view = fx::render(&camera, &g, &theta, gap, seed, k as u64);
                let timestamp_ns = (t * 1e9).round() as i64;
                let name = format!("images/{timestamp_ns}.png");
                view.image.save(staging.join(&name)).map_err(std::io::Error::other)?;
                input_frames.push(FrameJson { timestamp_ns, markers: None, image: Some(name), images: None });
                truth.push(TruthFrameJson { timestamp_ns, theta: theta.to_vec(), gap });
            }
            let mut setup = SetupJson::new(RobotJson::from_arm(&scorbot()), vec![camera_json(&camera, true)]);
            // The detector's centroids scatter by about 0.15-0.2 px on these images (the bench).
            setup.pixel_sigma = Some(0.3);
            let input = ManipulatorJson { setup, frames: input_frames };
            std::fs::write(staging.join("input.json"), pretty(&input)?)?;
            std::fs::write(staging.join("truth.json"), pretty(&TruthJson { frames: truth })?)?;
            format!(
                "{} images of {}x{} with stickers and distractors",
                input.frames.len(),
                camera.resolution().width,
                camera.resolution().height
            )
        }
        ManipulatorScene::Identify => {
            let set = fx::identification_set(90, seed);
            let input = identification_json(&set);
            std::fs::write(staging.join("identify.json"), pretty(&input)?)?;
            let truth: BTreeMap<&str, f64> =
                ["a2", "d1", "dB", "dP", "a3", "dR", "d5", "d6"].into_iter().zip(set.truth.paper_order()).collect();
            std::fs::write(staging.join("truth.json"), pretty(&truth)?)?;
            format!(
                "{} static poses, 1 px marker noise, joint readings with {:.2} deg noise",
                set.poses.len(),
                set.joint_sigma_rad.to_degrees()
            )
        }
        ManipulatorScene::Scale => {
            let set = fx::scale_set(seed);
            let input = ScaleInput {
                l: set.l_m,
                points: set.points.iter().map(|(x, h)| ScalePoint { x: *x, h_x: *h }).collect(),
            };
            std::fs::write(staging.join("points.json"), pretty(&input)?)?;
            std::fs::write(
                staging.join("truth.json"),
                pretty(&serde_json::json!({"f": set.f_px, "noise_px": set.noise_px}))?,
            )?;
            format!("{} points, L = {} m, {} px noise", input.points.len(), set.l_m, set.noise_px)
        }
    };
    std::fs::rename(&staging, out_dir)?;
    Ok(summary)
}

/// One of the paper's examples in the input format (the paper's camera, plus a calibrated
/// side camera when `cameras >= 2`) with its truth.
pub fn example_input(which: Example, cameras: usize, seed: u64) -> (ManipulatorJson, TruthJson) {
    let mut list = vec![fx::paper_camera(1.0)];
    if cameras >= 2 {
        list.push(fx::side_camera());
    }
    let seq = fx::example(which, list, 1.0, seed);
    let cams: Vec<CameraJson> = seq.cameras.iter().enumerate().map(|(i, c)| camera_json(c, i == 0)).collect();
    let mut setup = SetupJson::new(RobotJson::from_arm(&scorbot()), cams);
    setup.pixel_sigma = Some(seq.pixel_sigma);
    let several = seq.cameras.len() > 1;
    let frames = seq
        .frames
        .iter()
        .map(|f| FrameJson {
            timestamp_ns: f.timestamp_ns,
            markers: Some(if several {
                MarkersJson::PerCamera(
                    f.pixels.iter().enumerate().map(|(c, p)| (c.to_string(), markers_json(p))).collect(),
                )
            } else {
                MarkersJson::Single(markers_json(&f.pixels[0]))
            }),
            image: None,
            images: None,
        })
        .collect();
    let truth = TruthJson {
        frames: seq
            .frames
            .iter()
            .map(|f| TruthFrameJson { timestamp_ns: f.timestamp_ns, theta: f.theta.to_vec(), gap: f.gap })
            .collect(),
    };
    (ManipulatorJson { setup, frames }, truth)
}

/// The identification input of a fixture set, starting from the ruler (nominal) lengths.
pub fn identification_json(set: &fx::IdentificationSet) -> IdentifyJson {
    let mut nominal = scorbot();
    let arm = nominal.clone();
    for (p, v) in scorbot_parameters().iter().zip(set.nominal.paper_order()) {
        if let Ok(parameter) = pose::manipulator::identify::Parameter::parse(&arm, p) {
            parameter.set(&mut nominal, v);
        }
    }
    let mut setup = SetupJson::new(RobotJson::from_arm(&nominal), vec![camera_json(&set.camera, true)]);
    setup.pixel_sigma = Some(set.pixel_sigma);
    IdentifyJson {
        setup,
        joint_sigma_rad: Some(set.joint_sigma_rad),
        gap_sigma_m: Some(set.gap_sigma_m),
        parameters: scorbot_parameters(),
        poses: set
            .poses
            .iter()
            .map(|p| StaticPoseJson {
                theta: p.theta_reading.to_vec(),
                gap: p.gap_reading,
                markers: MarkersJson::Single(markers_json(&p.pixels)),
            })
            .collect(),
    }
}

/// Pretty JSON, as an I/O result for the fixture writer.
fn pretty<T: Serialize>(value: &T) -> std::io::Result<Vec<u8>> {
    serde_json::to_vec_pretty(value).map_err(std::io::Error::other)
}

/// `ispace manipulator bench`: every seed-002 figure on the fixtures, as a printable report.
pub mod bench {
    use super::*;
    use pose::manipulator::evaluate::{SequenceReport, TruthFrame, evaluate};
    use pose::manipulator::identify::{identify, identify_errors_in_variables};
    use pose::manipulator::scale::fit_scale;
    use std::fmt::Write as _;
    use std::time::Instant;

    /// The paper's Tables 4 and 5, "Estimate" rows (MAD, RMSE, MAPE %; theta in degrees, A_S
    /// as printed).
    const PAPER: [[[f64; 6]; 3]; 2] = [
        [
            [1.83, 2.19, 2.07, 0.50, 0.26, 0.36],
            [2.54, 2.63, 2.41, 0.58, 3.20, 0.43],
            [2.43, 3.48, 3.13, 1.02, 0.53, 0.76],
        ],
        [
            [0.83, 1.02, 0.92, 1.14, 0.81, 0.09],
            [0.93, 1.28, 1.15, 1.36, 0.95, 0.12],
            [1.75, 4.39, 1.59, 1.68, 2.98, 3.46],
        ],
    ];

    fn truth_frames(seq: &fx::ArmSequence) -> Vec<TruthFrame> {
        seq.frames
            .iter()
            .map(|f| TruthFrame {
                timestamp_ns: f.timestamp_ns,
                truth: Joints { theta_rad: f.theta.to_vec(), gap_m: f.gap },
                observations: MarkerObservation::from_pixels(&f.pixels),
            })
            .collect()
    }

    fn example_table(out: &mut String, name: &str, paper: &[[f64; 6]; 3], r: &SequenceReport) {
        let _ = writeln!(
            out,
            "\n{name}: {} frames, {} refused, {} ambiguous, {} on the mirror, {} inconsistent (chi-square 99.9 %)",
            r.frames, r.failed, r.ambiguous, r.on_mirror, r.inconsistent
        );
        let _ = writeln!(
            out,
            "variable  frames  unobs.   RMSE    CRB  RMSE/CRB    MAD   MAPE %  | paper: MAD  RMSE  MAPE %"
        );
        for (v, row) in r.variables.iter().enumerate() {
            let unit = if row.name == "gap" { "mm " } else { "deg" };
            let (mad, rmse, mape) = row.stats.map_or((f64::NAN, f64::NAN, None), |s| (s.mad, s.rmse, s.mape_percent));
            let _ = writeln!(
                out,
                "{:<8}  {:>6}  {:>6}  {:>6.3}  {:>5.3}  {:>8.2}  {:>5.3}  {:>7}  | {:>9.2} {:>5.2} {:>7.2}   ({unit})",
                row.name,
                row.frames,
                row.unobservable_frames,
                rmse,
                row.crb_rmse.unwrap_or(f64::NAN),
                row.ratio.unwrap_or(f64::NAN),
                mad,
                mape.map_or("-".to_owned(), |m| format!("{m:.2}")),
                paper[0][v],
                paper[1][v],
                paper[2][v],
            );
        }
        if let Some(c) = r.closed_gap {
            let _ = writeln!(
                out,
                "gap while closed (< 20 mm; bounded at 0, outside the bound): RMSE {:.3} mm, MAD {:.3} mm over {} frames",
                c.rmse, c.mad, c.n
            );
        }
        let _ = writeln!(
            out,
            "solve time: mean {:.0} µs, slowest {:.0} µs per frame (warm start; the first frame starts cold)",
            r.mean_solve_us, r.max_solve_us
        );
    }

    /// Runs everything and returns the report.
    pub fn run_report(seed: u64, cameras: usize) -> Result<String, ManipulatorError> {
        let mut out = String::new();
        let arm = scorbot();
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let _ = writeln!(
            out,
            "seed 002 bench: seed {seed}, {cameras} camera(s), {threads} cores; theta_5 and the gap scored while the gap >= 20 mm"
        );
        for (k, which) in [Example::One, Example::Two].into_iter().enumerate() {
            let mut list = vec![fx::paper_camera(1.0)];
            if cameras >= 2 {
                list.push(fx::side_camera());
            }
            let seq = fx::example(which, list, 1.0, seed);
            let report = evaluate(&arm, &seq.cameras, &truth_frames(&seq), &SolveParams::default(), 0.02);
            example_table(&mut out, &format!("example {}", k + 1), &PAPER[k], &report);
        }
        // Identification.
        let set = fx::identification_set(90, seed);
        let problem = identification_json(&set).problem()?;
        let started = Instant::now();
        let plain = identify(&problem)?;
        let t_plain = started.elapsed().as_secs_f64();
        let started = Instant::now();
        let eiv = identify_errors_in_variables(&problem)?;
        let t_eiv = started.elapsed().as_secs_f64();
        let _ = writeln!(
            out,
            "\nidentification: {} poses, joint readings with {:.2} deg noise, 1 px markers",
            set.poses.len(),
            set.joint_sigma_rad.to_degrees()
        );
        let _ = writeln!(
            out,
            "parameter  truth mm  nominal  | least squares  err    std  | errors-in-variables  err    std"
        );
        for (i, t) in set.truth.paper_order().iter().enumerate() {
            let (a, b) = (&plain.parameters[i], &eiv.parameters[i]);
            let _ = writeln!(
                out,
                "{:<9}  {:>8.3}  {:>7.2}  | {:>13.3} {:>+6.3} {:>6.3} | {:>19.3} {:>+6.3} {:>6.3}",
                a.name,
                t * 1e3,
                a.nominal * 1e3,
                a.estimate * 1e3,
                (a.estimate - t) * 1e3,
                a.variance.sqrt() * 1e3,
                b.estimate * 1e3,
                (b.estimate - t) * 1e3,
                b.variance.sqrt() * 1e3
            );
        }
        let _ = writeln!(
            out,
            "MSE: least squares {:.3} px² ({t_plain:.2} s), errors-in-variables {:.3} px² ({t_eiv:.2} s); the paper: 11.7458",
            plain.mse_px2, eiv.mse_px2
        );
        // Scale factor.
        let s = fx::scale_set(seed);
        let fit = fit_scale(&ScaleInput {
            l: s.l_m,
            points: s.points.iter().map(|(x, h)| ScalePoint { x: *x, h_x: *h }).collect(),
        })?;
        let _ = writeln!(
            out,
            "\nscale factor: f = {:.2} px (truth {:.2}, error {:+.4} %), R² = {:.7}, e_rms = {:.3} px (injected {:.1} px, {:+.1} %)",
            fit.f_px,
            s.f_px,
            100.0 * (fit.f_px - s.f_px) / s.f_px,
            fit.r_squared,
            fit.e_rms_px,
            s.noise_px,
            100.0 * (fit.e_rms_px - s.noise_px) / s.noise_px
        );
        let _ = writeln!(
            out,
            "  the paper's R² = 0.9994 with e_rms = 3.06 px cannot both hold over x = 36-1258 mm: h_x then spans ~4500 px, so 3 px of error gives R² ~ 0.999995 (R² = 0.9994 needs e_rms ~ 33 px); and x = 1258 mm at L = 1355 mm images at h_x ~ 4700 px, outside a 3664 px wide sensor."
        );
        // Detection and the image path.
        let g = fx::ScorbotGeometry::paper_estimate();
        for scale in [0.25, 0.5] {
            let camera = fx::paper_camera(scale);
            let setup = SetupJson::new(RobotJson::from_arm(&arm), vec![camera_json(&camera, true)]);
            let mut session = ManipulatorSession::new(setup.setup()?);
            let (mut worst, mut sum, mut n, mut missing, mut wrong) = (0.0f64, 0.0, 0, 0, 0);
            let mut joint_sq = [0.0; 3];
            let mut solved = 0;
            let mut detect_s = 0.0;
            for which in [Example::One, Example::Two] {
                for k in (0..(fx::duration_s(which) * fx::FRAME_RATE_HZ) as u64).step_by(10) {
                    let t = k as f64 / fx::FRAME_RATE_HZ;
                    let Some((theta, gap)) = fx::commanded_joints(&g, which, t) else { continue };
                    let view = fx::render(&camera, &g, &theta, gap, seed, k);
                    let started = Instant::now();
                    let (obs, _) = session.detect(&[(0, view.image.clone())])?;
                    detect_s += started.elapsed().as_secs_f64();
                    for (m, truth) in view.centres.iter().enumerate() {
                        let Some(truth) = truth else { continue };
                        match obs.iter().find(|o| o.marker == m) {
                            Some(o) => {
                                let e = (o.pixel[0] - truth.x).hypot(o.pixel[1] - truth.y);
                                if e > 3.0 {
                                    wrong += 1;
                                } else {
                                    worst = worst.max(e);
                                    sum += e;
                                    n += 1;
                                }
                            }
                            None => missing += 1,
                        }
                    }
                    let frame = session.images((t * 1e9) as i64, &[(0, view.image)])?;
                    if let Some(est) = frame.theta {
                        solved += 1;
                        for j in 0..3 {
                            joint_sq[j] += (est[j] - theta[j]).powi(2);
                        }
                    }
                }
            }
            let rms = |v: f64| (v / f64::from(solved.max(1))).sqrt().to_degrees();
            let res = camera.resolution();
            let _ = writeln!(
                out,
                "\ndetection at {}x{}: {n} stickers found, centroid error mean {:.3} px, worst {:.3} px; {missing} missed, {wrong} taken from a distractor; {:.0} ms per image",
                res.width,
                res.height,
                sum / f64::from(n.max(1)),
                worst,
                1e3 * detect_s / f64::from(solved.max(1))
            );
            let _ = writeln!(
                out,
                "  images -> joints: {solved} frames, RMSE theta1 {:.3}, theta2 {:.3}, theta3 {:.3} deg",
                rms(joint_sq[0]),
                rms(joint_sq[1]),
                rms(joint_sq[2])
            );
        }
        Ok(out)
    }
}

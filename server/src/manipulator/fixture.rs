//! Seed 002's fixtures written in the input formats (`ispace fixture --scene manipulator-*`).

use super::*;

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
pub(super) fn camera_json(camera: &ispace_core::Camera, simplified: bool) -> CameraJson {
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
            let mut list = vec![fx::paper_camera(0.25)];
            if cameras >= 2 {
                list.push(fx::side_camera());
            }
            let camera = &list[0];
            let g = fx::ScorbotGeometry::paper_estimate();
            let count = (fx::duration_s(which) * fx::FRAME_RATE_HZ + 1e-9).floor() as usize + 1;
            let step = count.div_ceil(frames.max(1));
            std::fs::create_dir_all(staging.join("images"))?;
            let mut input_frames = Vec::new();
            let mut truth = Vec::new();
            for k in (0..count).step_by(step) {
                let t = k as f64 / fx::FRAME_RATE_HZ;
                let Some((theta, gap)) = fx::commanded_joints(&g, which, t) else { continue };
                let timestamp_ns = (t * 1e9).round() as i64;
                let mut names = BTreeMap::new();
                for (c, camera) in list.iter().enumerate() {
                    let view = fx::render(camera, &g, &theta, gap, seed + c as u64, k as u64);
                    let name = if c == 0 {
                        format!("images/{timestamp_ns}.png")
                    } else {
                        format!("images/{timestamp_ns}_{c}.png")
                    };
                    view.image.save(staging.join(&name)).map_err(std::io::Error::other)?;
                    names.insert(c.to_string(), name);
                }
                let frame = if list.len() == 1 {
                    FrameJson { timestamp_ns, markers: None, image: names.remove("0"), images: None }
                } else {
                    FrameJson { timestamp_ns, markers: None, image: None, images: Some(names) }
                };
                input_frames.push(frame);
                truth.push(TruthFrameJson { timestamp_ns, theta: theta.to_vec(), gap });
            }
            let cameras_json = list.iter().enumerate().map(|(c, camera)| camera_json(camera, c == 0)).collect();
            let mut setup = SetupJson::new(RobotJson::from_arm(&scorbot()), cameras_json);
            // The detector is within 0.015 px of the stickers' discs on these clean renders
            // (`ispace manipulator bench --images`); a real camera's blur and compression cost
            // more, and this floor keeps the reported deviations and ambiguity tests on the
            // safe side of them.
            setup.pixel_sigma = Some(0.3);
            let input = ManipulatorJson { setup, frames: input_frames };
            std::fs::write(staging.join("input.json"), pretty(&input)?)?;
            std::fs::write(staging.join("truth.json"), pretty(&TruthJson { frames: truth })?)?;
            format!(
                "{} frames of {} camera(s) ({}x{} first) with stickers and distractors",
                input.frames.len(),
                list.len(),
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

//! `ispace cameras`: camera arrays from other tools' calibrations.

use crate::*;
use formats::calibrations::CalibrationFormat;

#[derive(Subcommand)]
pub(crate) enum CamerasCommand {
    /// Import calibrations written by Kalibr, OpenCV, ROS or EuRoC, place them in the world
    /// and write the camera array (`PUT /api/v1/cameras`'s JSON, or sensor.yaml folders).
    Import(ImportArgs),
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum FormatArg {
    /// Kalibr camchain.yaml (cameras cam0, cam1, ... with T_cn_cnm1).
    Kalibr,
    /// OpenCV FileStorage YAML or XML (camera_matrix, distortion_coefficients).
    Opencv,
    /// ROS camera_info YAML (plumb_bob).
    Ros,
    /// EuRoC/ASL sensor.yaml.
    Euroc,
}

impl From<FormatArg> for CalibrationFormat {
    fn from(format: FormatArg) -> Self {
        match format {
            FormatArg::Kalibr => Self::Kalibr,
            FormatArg::Opencv => Self::OpenCv,
            FormatArg::Ros => Self::Ros,
            FormatArg::Euroc => Self::Euroc,
        }
    }
}

#[derive(clap::Args)]
pub(crate) struct ImportArgs {
    /// Calibration files, in order.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// The files' format (default: guessed from each file's keys).
    #[arg(long, value_enum)]
    format: Option<FormatArg>,
    /// Id of a single-camera file's camera (OpenCV, ROS, EuRoC), repeated for several files
    /// in order (default: cam0, cam1, ...; a EuRoC camN/sensor.yaml its folder's name).
    #[arg(long = "id")]
    ids: Vec<String>,
    /// A camera's pose in the world, `world_from_camera` as "tx ty tz qx qy qz qw" (m,
    /// Hamilton quaternion); places its whole rig. Repeat for cameras on other rigs.
    #[arg(long = "world-from-camera", num_args = 2, value_names = ["ID", "POSE"], allow_hyphen_values = true)]
    world_from_camera: Vec<String>,
    /// Landmarks with known world positions: {"landmarks": [{"name", "world": [x, y, z],
    /// "pixel": [u, v], "camera": "cam0"}]} (the camera may be left out when one is imported).
    #[arg(long)]
    landmarks: Option<PathBuf>,
    /// Write the camera array as PUT /api/v1/cameras takes it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write one <ID>/sensor.yaml per camera under this folder.
    #[arg(long)]
    asl: Option<PathBuf>,
}

pub(crate) fn cameras(command: CamerasCommand, strict: bool) -> Result<()> {
    match command {
        CamerasCommand::Import(args) => import(args, strict),
    }
}

fn import(args: ImportArgs, strict: bool) -> Result<()> {
    use ispace::import::{ImportRequest, import_cameras, parse_pose};
    if args.out.is_none() && args.asl.is_none() {
        bail!("give --out cameras.json, --asl DIR or both");
    }
    let poses = args
        .world_from_camera
        .chunks(2)
        .map(|pair| match pair {
            [id, pose] => parse_pose(pose)
                .map(|p| (id.clone(), p))
                .map_err(|problem| anyhow::anyhow!("--world-from-camera {id}: {problem}")),
            _ => Err(anyhow::anyhow!("--world-from-camera takes an id and a pose")),
        })
        .collect::<Result<Vec<_>>>()?;
    let landmarks = match &args.landmarks {
        Some(path) => {
            Some(read_json(path, strict).with_context(|| format!("{}: not a landmarks file", path.display()))?)
        }
        None => None,
    };
    let request = ImportRequest {
        files: args.files,
        format: args.format.map(Into::into),
        ids: args.ids,
        poses,
        landmarks,
        strict,
    };
    let result = import_cameras(&request)?;
    for warning in &result.warnings {
        eprintln!("warning: {warning}");
    }
    for r in &result.reports {
        let rms = match r.rms_px {
            Some(rms) => format!("{} landmarks, RMS {rms:.3} px", r.landmarks),
            None => "no landmarks".to_owned(),
        };
        let floor = match r.floor_point_m {
            Some([x, y]) => format!("optical axis meets the floor at ({x:.3}, {y:.3}) m"),
            None => "optical axis does not meet the floor (it looks up or level)".to_owned(),
        };
        println!("{}: {} ({}); placed by {}; {rms}; {floor}", r.id, r.file.display(), r.format.name(), r.placed_by);
    }
    if let Some(out) = &args.out {
        let json = ispace::api::CamerasJson {
            cameras: result
                .cameras
                .iter()
                .map(|(id, config)| ispace::api::CameraJson::from_sensor(id, config))
                .collect(),
        };
        let text = serde_json::to_string_pretty(&json)?;
        write_atomically(out, text.as_bytes())?;
        println!("wrote {} ({} cameras)", out.display(), result.cameras.len());
    }
    if let Some(dir) = &args.asl {
        for (id, config) in &result.cameras {
            let folder = dir.join(id);
            std::fs::create_dir_all(&folder).with_context(|| format!("creating {}", folder.display()))?;
            formats::sensor_yaml::write(&folder.join("sensor.yaml"), config)?;
        }
        println!("wrote {} sensor.yaml files under {}", result.cameras.len(), dir.display());
    }
    Ok(())
}

//! `ispace calibrate`: a fixed camera's pose from landmarks.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct CalibrateArgs {
    /// Landmarks: {"landmarks": [{"name": "L0", "world": [x, y, z], "pixel": [u, v]}]} (m, px).
    landmarks: PathBuf,
    /// The camera's sensor.yaml, for its intrinsics and distortion.
    #[arg(long)]
    camera: PathBuf,
    /// Where to write the sensor.yaml with the calibrated T_BS (may be the input file).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn calibrate(args: CalibrateArgs, strict: bool) -> Result<()> {
    use ispace::calibrate::{LandmarksJson, calibrate, summary};
    let input: LandmarksJson = read_json(&args.landmarks, strict)
        .with_context(|| format!("{}: not a landmarks file", args.landmarks.display()))?;
    let mut sensor = formats::sensor_yaml::read(&args.camera)?;
    let keys = sensor.ignored_keys.iter().map(|k| (k.clone(), vec![args.camera.display().to_string()])).collect();
    for warning in ispace::lenient::sensor_key_warnings(&keys, strict)? {
        eprintln!("warning: {warning}");
    }
    let (camera, estimate) =
        calibrate(&sensor.camera, &input).map_err(|e| anyhow::anyhow!("{}: {e}", args.landmarks.display()))?;
    sensor.camera = camera;
    formats::sensor_yaml::write(&args.out, &sensor)?;
    let s = summary(&estimate, input.landmarks.len());
    let f = |v: &serde_json::Value, i: usize, scale: f64| v[i].as_f64().unwrap_or(f64::NAN) * scale;
    println!(
        "{} landmarks: RMS reprojection error {:.3} px; camera centre ({:.4}, {:.4}, {:.4}) m +/- ({:.1}, {:.1}, {:.1}) mm, rotation +/- {:.2} mrad -> {}",
        input.landmarks.len(),
        estimate.rms_px,
        f(&s["centre_m"], 0, 1.0),
        f(&s["centre_m"], 1, 1.0),
        f(&s["centre_m"], 2, 1.0),
        f(&s["centre_std_m"], 0, 1e3),
        f(&s["centre_std_m"], 1, 1e3),
        f(&s["centre_std_m"], 2, 1e3),
        s["rotation_std_rad"].as_f64().unwrap_or(f64::NAN) * 1e3,
        args.out.display()
    );
    Ok(())
}

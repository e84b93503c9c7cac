//! `ispace locate`: the whole pipeline over a recording, with its figures.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct LocateArgs {
    /// The ASL sequence folder, or a ROS 2 MCAP recording (with --calibration).
    sequence: PathBuf,
    #[command(flatten)]
    mcap: McapArgs,
    #[command(flatten)]
    training: TrainingArgs,
    /// Where to write the trajectory, in the format of its extension: `.json` (the trajectory
    /// JSON), `.csv` (one row per robot and frame-set), `.tum` (TUM, one file per robot:
    /// `traj.tum` writes `traj.1.tum`, `traj.2.tum`, ...) or `.mcap` (Foxglove's channels:
    /// cameras, robots, poses and the camera images).
    #[arg(long, default_value = "trajectory.json")]
    out: PathBuf,
    /// Write per-camera final regions, contours and depth maps as PNG here.
    #[arg(long)]
    debug_dir: Option<PathBuf>,
    /// Use only these cameras (comma-separated ids, e.g. cam0,cam2).
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<String>>,
    /// Ablation: positions from the hull centroids only, velocities by the tracker's finite
    /// differences (the simple tracker the full method is compared with).
    #[arg(long)]
    hull_only: bool,
    /// Ablation: no coarse-to-fine pyramid (the paper's single linearisation).
    #[arg(long)]
    no_pyramid: bool,
    /// Report the causal filter's estimates, as a live run would, instead of the tracks
    /// smoothed over the whole sequence.
    #[arg(long)]
    causal: bool,
}

pub(crate) fn locate(args: LocateArgs, strict: bool) -> Result<()> {
    use ispace::offline::{Recording, run_locate};
    use pipeline::locate::LocateParams;
    let started = Instant::now();
    // Refused before hours of work, not after.
    let format = TrajectoryFormat::of(&args.out)?;
    let input = crate::open_input(&args.sequence, &args.mcap, strict)?;
    let mut sequence = input.sequence;
    if let Some(ids) = &args.cameras {
        sequence = sequence.with_cameras(ids)?;
    }
    let params = LocateParams {
        hull_only: args.hull_only,
        pyramid: !args.no_pyramid,
        smooth: !args.causal,
        training: args.training.params(),
        hull: args.training.hull(),
        ..LocateParams::default()
    };
    let recording = Recording::with_clip(sequence, args.training.background.as_deref())?;
    let total = recording.sequence.frame_sets().len();
    let bar = progress_bar(total as u64, "locate");
    let run = run_locate(&recording, params, args.debug_dir.as_deref(), &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    for warning in &run.warnings {
        eprintln!("warning: {warning}");
    }
    let written = format.write(&args.out, &run.trajectory, &recording.sequence)?;
    let elapsed = started.elapsed();
    let robots: usize = run.trajectory.frames.iter().map(|f| f.robots.len()).sum();
    println!(
        "{} frame-sets, {robots} robot positions -> {} ({:.1} s, {:.1} frame-sets/s end to end)",
        run.trajectory.frames.len(),
        written,
        elapsed.as_secs_f64(),
        run.trajectory.frames.len() as f64 / elapsed.as_secs_f64().max(1e-9)
    );
    if !run.iterations.is_empty() {
        println!(
            "greedy loop: {:.2} iterations on average, converged in {}/{} frame pairs; pyramid of {} levels",
            run.iterations.iter().sum::<usize>() as f64 / run.iterations.len() as f64,
            run.converged,
            run.iterations.len(),
            run.levels
        );
    }
    for refused in run.refused.iter().take(5) {
        println!("  motion refused: {refused}");
    }
    if run.refused.len() > 5 {
        println!("  ... {} refusals in all", run.refused.len());
    }
    let mean = |f: &dyn Fn(&pipeline::locate::LocateTimes) -> Duration| {
        run.times.iter().map(|(_, t)| f(t).as_secs_f64()).sum::<f64>() / run.times.len().max(1) as f64 * 1e3
    };
    let decode = run.times.iter().map(|(d, _)| d.as_secs_f64()).sum::<f64>() / run.times.len().max(1) as f64 * 1e3;
    println!(
        "time per frame-set (ms, each stage's wall time; a frame-set's greedy loop and tracking run beside a later one's decoding, hull stage and pyramids, so they add up to more than the run): decode {decode:.1}, hull stage {:.1}, pyramids {:.1}, greedy {:.1}, tracking {:.1}; setup {:.2} s",
        mean(&|t| t.hull),
        mean(&|t| t.pyramids),
        mean(&|t| t.greedy),
        mean(&|t| t.tracking),
        run.setup.as_secs_f64()
    );
    if let Some(scores) = &run.scores {
        let mm = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{:.1}", v * 1e3));
        println!(
            "against ground truth: position RMSE {} mm XY, {} mm 3D; velocity RMSE {} mm/frame; yaw-rate RMSE {} rad/s; heading RMSE {} deg ({} robot-frames flipped)",
            mm(scores.rmse_xy_m()),
            mm(scores.rmse_xyz_m()),
            mm(scores.rmse_velocity_m_per_frame()),
            scores.rmse_yaw_rate_rad_s().map_or("-".to_owned(), |v| format!("{v:.3}")),
            scores.rmse_yaw_rad().map_or("-".to_owned(), |v| format!("{:.1}", v.to_degrees())),
            scores.yaw_flipped
        );
        println!(
            "  {} id switches, {} missed and {} false robots (of {} true robot-frames)",
            scores.id_switches, scores.missed, scores.false_positives, scores.truth_count
        );
    }
    Ok(())
}

/// The trajectory files `--out` writes, by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TrajectoryFormat {
    Json,
    Csv,
    Tum,
    Mcap,
}

impl TrajectoryFormat {
    fn of(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("json") => Ok(Self::Json),
            Some("csv") => Ok(Self::Csv),
            Some("tum") => Ok(Self::Tum),
            Some("mcap") => Ok(Self::Mcap),
            _ => bail!("{}: the extension names the format: .json, .csv, .tum or .mcap", path.display()),
        }
    }

    /// Writes the trajectory (each file whole or not at all); what was written, for the report.
    fn write(self, path: &Path, trajectory: &formats::json::TrajectoryJson, sequence: &Sequence) -> Result<String> {
        use formats::trajectory_files::{robot_ids, trajectory_csv, tum};
        match self {
            Self::Mcap => write_mcap(path, trajectory, sequence)?,
            Self::Json => write_atomically(path, &serde_json::to_vec_pretty(trajectory)?)?,
            Self::Csv => write_atomically(path, trajectory_csv(trajectory).as_bytes())?,
            Self::Tum => {
                let ids = robot_ids(trajectory);
                let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                let files: Vec<PathBuf> =
                    ids.iter().map(|id| path.with_file_name(format!("{stem}.{id}.tum"))).collect();
                for (id, file) in ids.iter().zip(&files) {
                    write_atomically(file, tum(trajectory, *id).as_bytes())?;
                }
                return Ok(match files.as_slice() {
                    [] => "no robots, no TUM file".to_owned(),
                    [one] => one.display().to_string(),
                    [first, .., last] => format!("{} .. {} ({} files)", first.display(), last.display(), files.len()),
                });
            }
        }
        Ok(path.display().to_string())
    }
}

/// The run as MCAP with Foxglove's channels ([`ispace::viewer`]): per frame-set the robots
/// and every camera's image file as it was recorded, the cameras once. Written to a
/// `.partial` file and renamed, so a failed run leaves no half-written recording.
fn write_mcap(path: &Path, trajectory: &formats::json::TrajectoryJson, sequence: &Sequence) -> Result<()> {
    let temporary = path.with_extension("partial");
    let context = foxglove::Context::new();
    let writer = context
        .mcap_writer()
        .create_new_buffered_file(&temporary)
        .with_context(|| format!("writing {}", temporary.display()))?;
    let scene = ispace::viewer::SceneChannels::new(&context, sequence.cameras());
    let sets: std::collections::HashMap<u64, Vec<Option<usize>>> =
        sequence.frame_sets().into_iter().map(|s| (s.timestamp_ns, s.frames)).collect();
    for (k, frame) in trajectory.frames.iter().enumerate() {
        if k == 0 {
            scene.log_cameras(frame.timestamp_ns);
        }
        scene.log_robots(frame.timestamp_ns, &frame.robots);
        let Some(members) = sets.get(&frame.timestamp_ns) else { continue };
        for (c, index) in members.iter().enumerate() {
            let Some(file) = index.and_then(|i| sequence.streams().get(c)?.frames.get(i)).map(|f| &f.file) else {
                continue;
            };
            let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
            scene.log_image(c, frame.timestamp_ns, &bytes);
        }
    }
    writer.close().with_context(|| format!("writing {}", temporary.display()))?;
    std::fs::rename(&temporary, path).with_context(|| format!("writing {}", path.display()))
}

//! `ispace hull`, and the training flags `hull`, `locate` and `bench` share.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct HullArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    #[command(flatten)]
    training: TrainingArgs,
    /// Where to write the candidates (JSON).
    #[arg(long, default_value = "hull.json")]
    out: PathBuf,
    /// Write per-camera silhouettes, candidate labels and depth maps as PNG here.
    #[arg(long)]
    debug_dir: Option<PathBuf>,
}

/// What the frames are, what the background model learns from and what counts as a robot
/// (`hull`, `locate`, `bench`).
#[derive(clap::Args)]
pub(crate) struct TrainingArgs {
    /// What the frames are: camera images, or binary masks from another segmenter
    /// (foreground bright), which skip the background model.
    #[arg(long, value_enum, default_value = "frames")]
    pub(crate) input: InputArg,
    /// These cameras' frames are binary masks while the others' are images (a segmenter
    /// that runs on some cameras only), comma-separated ids.
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub(crate) mask_cameras: Vec<String>,
    /// The frames up to this timestamp (ns) show the empty room: learn the background from
    /// them instead of detecting an empty start.
    #[arg(long, value_name = "TIMESTAMP_NS", conflicts_with = "background")]
    pub(crate) empty_until: Option<u64>,
    /// A recording of the empty room (an ASL folder with the same cameras) to learn the
    /// background from.
    #[arg(long, value_name = "DIR")]
    pub(crate) background: Option<PathBuf>,
    /// Objects whose hull reaches higher than this (m) are reported as `other`, not robots;
    /// the hull's phantom roof adds about half a robot's height (raise it for tall robots,
    /// up to the carved space's 1 m).
    #[arg(
        long,
        value_name = "M",
        default_value_t = visualhull::HullParams::default().max_robot_height_m,
        value_parser = parse_height
    )]
    pub(crate) max_robot_height: f64,
}

impl TrainingArgs {
    pub(crate) fn hull(&self) -> visualhull::HullParams {
        visualhull::HullParams { max_robot_height_m: self.max_robot_height, ..Default::default() }
    }

    pub(crate) fn params(&self) -> pipeline::hull::TrainingParams {
        pipeline::hull::TrainingParams {
            masks: matches!(self.input, InputArg::Masks),
            mask_cameras: self.mask_cameras.clone(),
            empty_until_ns: self.empty_until,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum InputArg {
    /// Camera images.
    Frames,
    /// Binary silhouettes.
    Masks,
}

pub(crate) fn parse_height(text: &str) -> Result<f64, String> {
    let height: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if height.is_finite() && height > 0.0 { Ok(height) } else { Err(format!("{text:?}: a height in metres above 0")) }
}

/// Runs the hull stage with a progress bar.
pub(crate) fn hull_run(
    sequence_dir: &Path,
    training: &TrainingArgs,
    debug_dir: Option<&Path>,
    strict: bool,
) -> Result<(Sequence, HullRun)> {
    let recording = Recording::with_clip(crate::open_sequence(sequence_dir, strict)?, training.background.as_deref())?;
    let total = recording.sequence.frame_sets().len();
    let bar = progress_bar(total as u64, "hull");
    let run =
        run_hull(&recording, &training.params(), &training.hull(), debug_dir, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    for warning in &run.warnings {
        eprintln!("warning: {warning}");
    }
    Ok((recording.sequence, run))
}

pub(crate) fn print_training(sequence: &Sequence, run: &HullRun) {
    for (id, mode) in sequence.cameras().ids().iter().zip(&run.training) {
        let how = match mode {
            None => {
                println!("  {id}: silhouettes are the mask frames themselves (no background model)");
                continue;
            }
            Some(segmentation::TrainingMode::EmptyFrames(n)) => format!("{n} frames of the empty space"),
            Some(segmentation::TrainingMode::Robust(n)) => {
                format!("{n} frames, robust (robots present from the start)")
            }
        };
        println!("  {id}: background trained on {how}");
    }
}

/// The figures against ground truth, when the sequence has it.
pub(crate) fn print_scores(run: &HullRun) {
    if let Some(scores) = &run.scores {
        println!("against ground truth: {}", scores.summary());
    }
    if let Some(median) = run.depth_errors.median_m() {
        let floor = run
            .depth_floor_errors
            .median_m()
            .map_or_else(String::new, |f| format!(" (the hull of the true masks: {:.1} mm)", f * 1e3));
        println!("depth initialisation: median |error| {:.1} mm inside the true masks{floor}", median * 1e3);
    }
    if let Some(f) = run.silhouette_f_measure() {
        println!("silhouettes: F-measure {f:.3} against the true masks");
    }
}

pub(crate) fn hull(args: HullArgs, strict: bool) -> Result<()> {
    let (sequence, run) = hull_run(&args.sequence, &args.training, args.debug_dir.as_deref(), strict)?;
    let json = serde_json::to_vec_pretty(&HullJson { frames: run.frames.clone() })?;
    write_atomically(&args.out, &json)?;
    let found: usize = run.frames.iter().map(|f| f.candidates.len()).sum();
    println!("{} frame-sets, {found} candidates -> {}", run.frames.len(), args.out.display());
    print_training(&sequence, &run);
    print_scores(&run);
    Ok(())
}

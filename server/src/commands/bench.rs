//! `ispace bench`: per-stage times of the hull stage or the whole pipeline on a recording,
//! and `--scaling`, the same figures over camera and robot counts.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct BenchArgs {
    /// The ASL sequence folder (not with --scaling).
    #[arg(required_unless_present = "scaling")]
    sequence: Option<PathBuf>,
    #[command(flatten)]
    training: TrainingArgs,
    /// Time the whole pipeline (`ispace locate`'s run) instead of the hull stage alone.
    #[arg(long)]
    locate: bool,
    /// Print the figures as one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Render fixtures for every camera and robot count and time the whole pipeline on each
    /// in a fresh process: set-up, per-stage times, frame-sets/s, peak memory, accuracy.
    #[arg(long, conflicts_with = "sequence")]
    scaling: bool,
    /// Camera counts of --scaling.
    #[arg(long, value_delimiter = ',', default_value = "4,8,16")]
    cameras: Vec<usize>,
    /// Robot counts of --scaling: 1 (the `single` preset), 2 (`two-robots`), 4 (`four-robots`).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    robots: Vec<usize>,
    /// Frames per fixture of --scaling.
    #[arg(long, default_value_t = 40)]
    frames: usize,
    /// Image size of --scaling, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    size: Resolution,
    /// Runs per configuration of --scaling: the run of median time per frame-set is shown,
    /// with the spread of all (a shared or virtual machine's speed drifts between runs).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=20))]
    runs: u32,
    /// Keep --scaling's rendered fixtures in this folder and reuse those already there
    /// (default: a temporary folder, removed afterwards).
    #[arg(long, value_name = "DIR")]
    fixtures: Option<PathBuf>,
}

/// One configuration's figures: what `ispace bench SEQ --locate --json` prints.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct PipelineFigures {
    cameras: usize,
    frame_sets: usize,
    width: u32,
    height: u32,
    /// Training and tables (s).
    setup_s: f64,
    /// From the command's start to the last frame-set (s).
    wall_s: f64,
    /// Mean per frame-set (ms): decode, hull stage, pyramids, greedy loop, tracking.
    decode_ms: f64,
    hull_ms: f64,
    pyramids_ms: f64,
    greedy_ms: f64,
    tracking_ms: f64,
    /// The voxel grid and its tables.
    grid: String,
    /// Peak resident memory (MB), where the system tells.
    peak_mb: Option<f64>,
    truth_robot_frames: Option<usize>,
    rmse_xy_mm: Option<f64>,
    id_switches: Option<usize>,
    missed: Option<usize>,
    false_robots: Option<usize>,
}

impl PipelineFigures {
    /// Wall time per frame-set after the set-up (ms).
    fn per_frame_set_ms(&self) -> f64 {
        (self.wall_s - self.setup_s) / self.frame_sets.max(1) as f64 * 1e3
    }
}

/// The process's peak resident memory (MB): `VmHWM` of `/proc/self/status` (Linux).
fn peak_resident_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub(crate) fn bench(args: BenchArgs, strict: bool) -> Result<()> {
    if args.scaling {
        return scaling(&args);
    }
    let Some(sequence) = &args.sequence else { bail!("a sequence folder is needed (or --scaling)") };
    if args.locate { bench_locate(sequence, &args, strict) } else { bench_hull(sequence, &args, strict) }
}

fn bench_hull(sequence: &Path, args: &BenchArgs, strict: bool) -> Result<()> {
    let (sequence, run) = hull_run(sequence, &args.training, None, strict)?;
    // Pipeline work only: set-up, decoding and processing, not the scoring against truth.
    let wall = run.setup + run.processing;
    let n = run.times.len().max(1) as f64;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let mean = |f: &dyn Fn(&(Duration, pipeline::hull::StageTimes)) -> Duration| {
        run.times.iter().map(|t| ms(f(t))).sum::<f64>() / n
    };
    let (decode, background, hull, depth) =
        (mean(&|t| t.0), mean(&|t| t.1.background), mean(&|t| t.1.hull), mean(&|t| t.1.depth));
    let camera = &sequence.cameras().cameras()[0];
    println!(
        "{} frame-sets x {} cameras at {}x{} on {} cores",
        run.times.len(),
        sequence.cameras().len(),
        camera.resolution().width,
        camera.resolution().height,
        std::thread::available_parallelism().map_or(1, |p| p.get())
    );
    println!("set-up (training + voxel tables): {:.0} ms", ms(run.setup));
    if let Some(grid) = &run.grid {
        println!("voxel grid: {grid}");
    }
    println!(
        "per frame-set, mean: decode {decode:.2} ms, background {background:.2} ms, hull {hull:.2} ms, depth init {depth:.2} ms"
    );
    println!(
        "background + hull + depth init: {:.2} ms per frame-set; set-up, decode and processing {:.1} frame-sets/s ({:.2} s)",
        background + hull + depth,
        n / wall.as_secs_f64(),
        wall.as_secs_f64()
    );
    print_scores(&run);
    Ok(())
}

fn bench_locate(sequence_dir: &Path, args: &BenchArgs, strict: bool) -> Result<()> {
    use ispace::offline::run_locate;
    use pipeline::locate::LocateParams;
    let started = Instant::now();
    let recording = Recording::with_clip(open_sequence(sequence_dir, strict)?, args.training.background.as_deref())?;
    let params =
        LocateParams { training: args.training.params(), hull: args.training.hull(), ..LocateParams::default() };
    let run = run_locate(&recording, params, None, &|_| {})?;
    let wall_s = started.elapsed().as_secs_f64();
    let n = run.times.len().max(1) as f64;
    let mean = |f: &dyn Fn(&(Duration, pipeline::locate::LocateTimes)) -> Duration| {
        run.times.iter().map(|t| f(t).as_secs_f64()).sum::<f64>() / n * 1e3
    };
    let cameras = recording.sequence.cameras();
    let resolution = cameras.cameras().first().map(|c| c.resolution()).unwrap_or(Resolution { width: 0, height: 0 });
    let scores = run.scores.as_ref();
    let figures = PipelineFigures {
        cameras: cameras.len(),
        frame_sets: run.times.len(),
        width: resolution.width,
        height: resolution.height,
        setup_s: run.setup.as_secs_f64(),
        wall_s,
        decode_ms: mean(&|t| t.0),
        hull_ms: mean(&|t| t.1.hull),
        pyramids_ms: mean(&|t| t.1.pyramids),
        greedy_ms: mean(&|t| t.1.greedy),
        tracking_ms: mean(&|t| t.1.tracking),
        grid: run.grid.clone(),
        peak_mb: peak_resident_mb(),
        truth_robot_frames: scores.map(|s| s.truth_count),
        rmse_xy_mm: scores.and_then(|s| s.rmse_xy_m()).map(|m| m * 1e3),
        id_switches: scores.map(|s| s.id_switches),
        missed: scores.map(|s| s.missed),
        false_robots: scores.map(|s| s.false_positives),
    };
    if args.json {
        println!("{}", serde_json::to_string(&figures)?);
        return Ok(());
    }
    let f = &figures;
    println!(
        "{} frame-sets x {} cameras at {}x{} on {} cores",
        f.frame_sets,
        f.cameras,
        f.width,
        f.height,
        std::thread::available_parallelism().map_or(1, |p| p.get())
    );
    println!("set-up (training + voxel tables): {:.2} s", f.setup_s);
    println!("voxel grid: {}", f.grid);
    println!(
        "per frame-set, mean wall time of each stage (ms; a frame-set's greedy loop and tracking run beside a later one's decoding, hull stage and pyramids): decode {:.1}, hull stage {:.1}, pyramids {:.1}, greedy {:.1}, tracking {:.1}",
        f.decode_ms, f.hull_ms, f.pyramids_ms, f.greedy_ms, f.tracking_ms
    );
    println!(
        "{:.1} ms per frame-set after the set-up; {:.1} frame-sets/s end to end ({:.2} s); peak memory {}",
        f.per_frame_set_ms(),
        f.frame_sets as f64 / f.wall_s.max(1e-9),
        f.wall_s,
        f.peak_mb.map_or("-".to_owned(), |m| format!("{m:.0} MB"))
    );
    if let (Some(rmse), Some(switches), Some(missed), Some(false_robots)) =
        (f.rmse_xy_mm, f.id_switches, f.missed, f.false_robots)
    {
        println!(
            "against ground truth: XY RMSE {rmse:.1} mm, {switches} id switches, {missed} missed, {false_robots} false"
        );
    }
    Ok(())
}

/// The preset with `robots` robots.
fn robots_preset(robots: usize) -> Result<Preset> {
    Ok(match robots {
        1 => Preset::Single,
        2 => Preset::TwoRobots,
        4 => Preset::FourRobots,
        other => bail!("--robots {other}: the scaling presets have 1, 2 or 4 robots"),
    })
}

fn scaling(args: &BenchArgs) -> Result<()> {
    let presets: Vec<(usize, Preset)> =
        args.robots.iter().map(|&r| robots_preset(r).map(|p| (r, p))).collect::<Result<_>>()?;
    if args.cameras.is_empty() || args.cameras.iter().any(|&n| n == 0 || n > 64) {
        bail!("--cameras: counts from 1 to 64");
    }
    match &args.fixtures {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            scaling_in(args, &presets, dir)
        }
        None => {
            // Gigabytes of frames: removed whatever the outcome, when `dir` is dropped.
            let dir = tempfile::Builder::new().prefix("ispace-scaling-").tempdir()?;
            scaling_in(args, &presets, dir.path())
        }
    }
}

fn scaling_in(args: &BenchArgs, presets: &[(usize, Preset)], root: &Path) -> Result<()> {
    let exe = std::env::current_exe().context("finding this program to time each configuration in")?;
    let mut rows: Vec<ScalingRow> = Vec::new();
    for &(robots, preset) in presets {
        for &cameras in &args.cameras {
            let dir =
                root.join(format!("{preset}-{cameras}cams-{}f-{}x{}", args.frames, args.size.width, args.size.height));
            if !dir.join("mav0").exists() && !dir.join("cam0").exists() {
                let config =
                    SceneConfig { frames: args.frames, resolution: args.size, cameras, ..SceneConfig::default() };
                let scene = Scene::preset(preset, &config)?;
                let started = Instant::now();
                let _ = std::fs::remove_dir_all(&dir);
                write_fixture(&scene, &dir, FrameFormat::Jpeg { quality: 90 }, &|_| {})
                    .with_context(|| format!("rendering {}", dir.display()))?;
                eprintln!("rendered {} in {:.1} s", dir.display(), started.elapsed().as_secs_f64());
            }
            // A fresh process per run: set-up from cold and its own peak memory.
            let mut runs = Vec::new();
            for _ in 0..args.runs {
                let output = std::process::Command::new(&exe)
                    .arg("bench")
                    .arg(&dir)
                    .args(["--locate", "--json"])
                    .stderr(std::process::Stdio::null())
                    .output()
                    .with_context(|| format!("running {} bench", exe.display()))?;
                if !output.status.success() {
                    bail!("{preset} with {cameras} cameras: the run failed ({})", output.status);
                }
                let text = String::from_utf8_lossy(&output.stdout);
                let line = text.lines().rev().find(|l| l.starts_with('{')).unwrap_or_default();
                let figures: PipelineFigures = serde_json::from_str(line)
                    .with_context(|| format!("{preset} with {cameras} cameras: unreadable figures {line:?}"))?;
                runs.push(figures);
            }
            runs.sort_by(|a, b| a.per_frame_set_ms().total_cmp(&b.per_frame_set_ms()));
            let spread = (runs[0].per_frame_set_ms(), runs[runs.len() - 1].per_frame_set_ms());
            let figures = runs.swap_remove(runs.len() / 2);
            eprintln!(
                "{preset}, {cameras} cameras: {:.1} ms per frame-set ({:.1}-{:.1} over {} runs), set-up {:.2} s",
                figures.per_frame_set_ms(),
                spread.0,
                spread.1,
                args.runs,
                figures.setup_s
            );
            rows.push((robots, figures, spread));
        }
    }
    print!("{}", scaling_table(&rows));
    Ok(())
}

/// Robots, the median run's figures, and the fastest and slowest runs' ms per frame-set.
type ScalingRow = (usize, PipelineFigures, (f64, f64));

/// The scaling figures as a Markdown table, each time also as a multiple of the row with the
/// fewest cameras and the same robots.
fn scaling_table(rows: &[ScalingRow]) -> String {
    use std::fmt::Write;
    let mut out = String::from(
        "| cameras | robots | ms per frame-set (x fewest cameras) | runs' spread ms | set-up s (x) | decode / hull / pyramids / greedy / tracking ms | frame-sets/s end to end | peak MB | XY RMSE mm | id switches / missed / false |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (robots, f, spread) in rows {
        let base =
            rows.iter().filter(|(r, _, _)| r == robots).min_by_key(|(_, b, _)| b.cameras).map_or(f, |(_, b, _)| b);
        let ratio = |a: f64, b: f64| if b > 0.0 { format!("{:.2}", a / b) } else { "-".to_owned() };
        let opt = |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
        let _ = writeln!(
            out,
            "| {} | {robots} | {:.1} ({}) | {:.1}-{:.1} | {:.2} ({}) | {:.1} / {:.1} / {:.1} / {:.1} / {:.1} | {:.1} | {} | {} | {} / {} / {} |",
            f.cameras,
            f.per_frame_set_ms(),
            ratio(f.per_frame_set_ms(), base.per_frame_set_ms()),
            spread.0,
            spread.1,
            f.setup_s,
            ratio(f.setup_s, base.setup_s),
            f.decode_ms,
            f.hull_ms,
            f.pyramids_ms,
            f.greedy_ms,
            f.tracking_ms,
            f.frame_sets as f64 / f.wall_s.max(1e-9),
            opt(f.peak_mb, 0),
            opt(f.rmse_xy_mm, 1),
            f.id_switches.map_or("-".to_owned(), |v| v.to_string()),
            f.missed.map_or("-".to_owned(), |v| v.to_string()),
            f.false_robots.map_or("-".to_owned(), |v| v.to_string()),
        );
    }
    out
}

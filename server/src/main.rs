//! `ispace`: the intelligent-space command-line tool and server.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use fixtures::{Preset, Scene, SceneConfig};
use formats::json::HullJson;
use formats::{FrameFormat, Sequence};
use indicatif::{ProgressBar, ProgressStyle};
use ispace::fixture::write_fixture;
use ispace::offline::{HullRun, Recording, run_hull};
use ispace_core::FrameSource;
use ispace_core::Resolution;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "ispace", version, about = "Localise robots in a space watched by fixed calibrated cameras")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a synthetic scene with known ground truth as an ASL sequence.
    Fixture(FixtureArgs),
    /// Find robot candidates per frame-set: background models, silhouettes, visual hull.
    Hull(HullArgs),
    /// Localise and track the robots of a recorded sequence (the whole pipeline).
    Locate(LocateArgs),
    /// Render a fixture, serve it live at its real rate, looping: open the printed address.
    Demo(DemoArgs),
    /// Serve the HTTP API (jobs, trajectories, robots, live events).
    Serve(ServeArgs),
    /// Upload a sequence to a server, follow its job and print the result.
    Post(PostArgs),
    /// Load a server: clients polling /robots and /events subscribers while a sequence is
    /// processed; prints requests/s, latencies, errors and the processing slowdown.
    Load(LoadArgs),
    /// Time the pipeline stages on a sequence and print figures.
    Bench(BenchArgs),
    /// Compute a fixed camera's pose from landmarks with known world positions.
    Calibrate(CalibrateArgs),
    /// Track a robot's own camera from landmark sightings and odometry.
    Onboard(OnboardArgs),
    /// Seed 000's three experiments: errors of each method against the batch optimum.
    OnboardBench(OnboardBenchArgs),
    /// Joint angles of a manipulator from coloured markers (seed 002).
    #[command(subcommand)]
    Manipulator(ManipulatorCommand),
}

#[derive(Subcommand)]
enum ManipulatorCommand {
    /// Joint angles per frame from marker pixels or images (input format in the README).
    Solve(ManipulatorSolveArgs),
    /// D-H parameters from static poses with known joint readings (format in the README).
    Identify(ManipulatorIdentifyArgs),
    /// The camera scale factor f from {"L": m, "points": [{"x": m, "h_x": px}]}.
    Scale(ManipulatorFileArg),
    /// Print the sticker centres found in each frame's image.
    Detect(ManipulatorFileArg),
    /// Examples 1 and 2, identification, scale and detection on the fixtures: figures
    /// against the Cramer-Rao bound and beside the paper's tables.
    Bench(ManipulatorBenchArgs),
}

#[derive(clap::Args)]
struct ManipulatorSolveArgs {
    /// The manipulator file.
    input: PathBuf,
    /// Where to write the joints (JSON).
    #[arg(long, default_value = "joints.json")]
    out: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
enum IdentifyMethod {
    /// The paper's: joint readings exact.
    LeastSquares,
    /// Joint readings are measurements too (uses joint_sigma_rad, gap_sigma_m).
    ErrorsInVariables,
}

#[derive(clap::Args)]
struct ManipulatorIdentifyArgs {
    /// The identification file.
    input: PathBuf,
    /// The estimator.
    #[arg(long, value_enum, default_value = "errors-in-variables")]
    method: IdentifyMethod,
    /// Also write the identified description (the input's robot with the estimates) here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ManipulatorFileArg {
    /// The input file.
    input: PathBuf,
}

#[derive(clap::Args)]
struct ManipulatorBenchArgs {
    /// Seed of the fixtures' noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera count for the examples (1: the paper's camera; 2: plus a side camera).
    #[arg(long, default_value_t = 1)]
    cameras: usize,
}

#[derive(clap::Args)]
struct OnboardBenchArgs {
    /// Seed of the experiments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Clone, Copy, ValueEnum)]
enum OnboardMethod {
    /// Iterated EKF on the 6-DOF pose, odometry noise estimated from the data, with a
    /// backward (RTS) pass over the file unless --causal.
    Ekf,
    /// The paper's recursive filtration on the 11-vector g, as published (causal).
    Furtak,
}

#[derive(clap::Args)]
struct OnboardArgs {
    /// Input: camera, landmarks and steps (format in the README).
    input: PathBuf,
    /// The filter.
    #[arg(long, value_enum, default_value = "ekf")]
    method: OnboardMethod,
    /// Where to write the poses (JSON).
    #[arg(long, default_value = "poses.json")]
    out: PathBuf,
    /// Each pose from the steps up to it only, as a live tracker would report it (default:
    /// smoothed over the whole file).
    #[arg(long)]
    causal: bool,
}

#[derive(clap::Args)]
struct CalibrateArgs {
    /// Landmarks: {"landmarks": [{"name": "L0", "world": [x, y, z], "pixel": [u, v]}]} (m, px).
    landmarks: PathBuf,
    /// The camera's sensor.yaml, for its intrinsics and distortion.
    #[arg(long)]
    camera: PathBuf,
    /// Where to write the sensor.yaml with the calibrated T_BS (may be the input file).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct HullArgs {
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

#[derive(clap::Args)]
struct DemoArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: std::net::SocketAddr,
    /// Scene preset.
    #[arg(long, default_value = "two-robots")]
    scene: String,
    /// Frames per loop.
    #[arg(long, default_value_t = 120)]
    frames: usize,
    /// Image size, WIDTHxHEIGHT: small enough that two cores keep up with 15 Hz.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    size: Resolution,
    /// Number of cameras.
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Stop after this many loops (default: run until Ctrl-C).
    #[arg(long)]
    loops: Option<usize>,
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Address to listen on (a non-loopback address needs a token).
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: std::net::SocketAddr,
    /// Data directory (database, uploads, sequences).
    #[arg(long, default_value = "ispace-data")]
    data: PathBuf,
    /// Bearer token required by every mutating request.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Largest sequence upload (MiB).
    #[arg(long, default_value_t = 4096)]
    max_sequence_mib: u64,
    /// Largest other request body, such as a frame-set (MiB).
    #[arg(long, default_value_t = 64)]
    max_body_mib: usize,
}

#[derive(clap::Args)]
struct LoadArgs {
    /// A sequence to process during the load (and once without, for the slowdown).
    sequence: PathBuf,
    /// The server.
    #[arg(long)]
    server: String,
    /// Clients polling GET /robots back to back.
    #[arg(long, default_value_t = 100)]
    clients: usize,
    /// Subscribers of /events.
    #[arg(long, default_value_t = 20)]
    subscribers: usize,
    /// Each client's polling period (ms); 0 polls back to back.
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

#[derive(clap::Args)]
struct PostArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

#[derive(clap::Args)]
struct LocateArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    #[command(flatten)]
    training: TrainingArgs,
    /// Where to write the trajectory (JSON).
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

#[derive(clap::Args)]
struct BenchArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    #[command(flatten)]
    training: TrainingArgs,
}

/// What the frames are, what the background model learns from and what counts as a robot
/// (`hull`, `locate`, `bench`).
#[derive(clap::Args)]
struct TrainingArgs {
    /// What the frames are: camera images, or binary masks from another segmenter
    /// (foreground bright), which skip the background model.
    #[arg(long, value_enum, default_value = "frames")]
    input: InputArg,
    /// The frames up to this timestamp (ns) show the empty room: learn the background from
    /// them instead of detecting an empty start.
    #[arg(long, value_name = "TIMESTAMP_NS", conflicts_with = "background")]
    empty_until: Option<u64>,
    /// A recording of the empty room (an ASL folder with the same cameras) to learn the
    /// background from.
    #[arg(long, value_name = "DIR")]
    background: Option<PathBuf>,
    /// Objects whose hull reaches higher than this (m) are reported as `other`, not robots;
    /// the hull's phantom roof adds about half a robot's height (raise it for tall robots,
    /// up to the carved space's 1 m).
    #[arg(
        long,
        value_name = "M",
        default_value_t = visualhull::HullParams::default().max_robot_height_m,
        value_parser = parse_height
    )]
    max_robot_height: f64,
}

impl TrainingArgs {
    fn hull(&self) -> visualhull::HullParams {
        visualhull::HullParams { max_robot_height_m: self.max_robot_height, ..Default::default() }
    }

    fn params(&self) -> pipeline::hull::TrainingParams {
        pipeline::hull::TrainingParams {
            masks: matches!(self.input, InputArg::Masks),
            empty_until_ns: self.empty_until,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum InputArg {
    /// Camera images.
    Frames,
    /// Binary silhouettes.
    Masks,
}

#[derive(Clone, Copy, ValueEnum)]
enum FormatArg {
    Png,
    Jpg,
}

#[derive(clap::Args)]
struct FixtureArgs {
    /// Folder to create (must not exist, or be empty).
    out_dir: PathBuf,
    /// Scene preset: single, two-robots, lighting, no-empty-start, fast, distorted,
    /// real-camera, robot-stops; or
    /// onboard-exp1, onboard-exp2, onboard-exp3 (seed 000's experiments as input.json and
    /// truth.json); or manipulator-ex1, manipulator-ex2 (marker pixels, --cameras 1 or 2),
    /// manipulator-ex1-images, manipulator-ex2-images (at most --frames rendered images),
    /// manipulator-identify, manipulator-scale (seed 002).
    #[arg(long, default_value = "single")]
    scene: String,
    /// Number of frames.
    #[arg(long, default_value_t = 70)]
    frames: usize,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    size: Resolution,
    /// Number of cameras (default 4 for the room scenes, 1 for the manipulator ones).
    #[arg(long)]
    cameras: Option<usize>,
    /// Seed of textures, noise and calibration jitter.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frame rate (Hz).
    #[arg(long, default_value_t = 15.0)]
    rate: f64,
    /// Frame image format.
    #[arg(long, value_enum, default_value = "png")]
    format: FormatArg,
    /// JPEG quality (1-100) with `--format jpg`; 50-70 shows a cheap camera's artefacts.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
    /// Also write a clip of the empty room (the scene without robots, 10 % darker, as auto
    /// exposure leaves a recording made before the run) here, for `--background`.
    #[arg(long, value_name = "DIR")]
    background_clip: Option<PathBuf>,
}

fn parse_height(text: &str) -> Result<f64, String> {
    let height: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if height.is_finite() && height > 0.0 { Ok(height) } else { Err(format!("{text:?}: a height in metres above 0")) }
}

fn parse_size(text: &str) -> Result<Resolution, String> {
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(|| format!("{text:?} is not WIDTHxHEIGHT, e.g. 640x480"))?;
    let parse = |s: &str| s.trim().parse::<u32>().map_err(|e| format!("{s:?} in {text:?}: {e}"));
    Ok(Resolution { width: parse(w)?, height: parse(h)? })
}

/// A progress bar on stderr, hidden when stderr is not a terminal (indicatif's default).
fn progress_bar(total: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    let style = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta} left)")
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_owned());
    bar
}

/// Writes one of seed 000's experiments as `input.json` (the onboard input format) and
/// `truth.json` (the true poses, in the output format) into a new folder.
fn onboard_fixture(args: &FixtureArgs, number: &str) -> Result<()> {
    use fixtures::onboard::{Experiment, experiment};
    let which = match number {
        "1" => Experiment::Accurate,
        "2" => Experiment::Sparse,
        "3" => Experiment::DistortedOdometry,
        other => bail!("unknown onboard experiment {other:?}: onboard-exp1, onboard-exp2 or onboard-exp3"),
    };
    if args.out_dir.exists() {
        bail!("{}: already exists; choose another folder or remove it", args.out_dir.display());
    }
    let (input, truth) = ispace::onboard::scenario_json(&experiment(which, args.seed));
    let staging = args.out_dir.with_extension("partial");
    std::fs::create_dir_all(&staging)?;
    std::fs::write(staging.join("input.json"), serde_json::to_vec_pretty(&input)?)?;
    std::fs::write(staging.join("truth.json"), serde_json::to_vec_pretty(&truth)?)?;
    std::fs::rename(&staging, &args.out_dir)?;
    println!(
        "wrote {} (onboard experiment {number}: {} steps, {} landmarks)",
        args.out_dir.display(),
        input.steps.len(),
        input.landmarks.len()
    );
    Ok(())
}

fn onboard(args: OnboardArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let (camera, steps) = ispace::onboard::parse_input(&text).with_context(|| format!("{}", args.input.display()))?;
    let poses = match args.method {
        OnboardMethod::Ekf => {
            let params = pose::onboard::EkfParams::default();
            let track = if args.causal { pose::onboard::track_ekf } else { pose::onboard::track_ekf_smoothed };
            track(&camera, &steps, &params).with_context(|| format!("{}", args.input.display()))?
        }
        OnboardMethod::Furtak => {
            pose::furtak::track_furtak(&camera, &steps).with_context(|| format!("{}", args.input.display()))?
        }
    };
    write_atomically(&args.out, &serde_json::to_vec_pretty(&ispace::onboard::poses_json(&poses))?)?;
    let without = poses.iter().filter(|p| p.landmarks_used == 0).count();
    let plural = if without == 1 { "" } else { "s" };
    println!("{} poses ({without} step{plural} without landmarks) -> {}", poses.len(), args.out.display());
    Ok(())
}

fn onboard_bench(args: OnboardBenchArgs) -> Result<()> {
    use fixtures::onboard::{Experiment, experiment, with_odometry_noise};
    use pose::onboard::{EkfParams, batch_optimum, one_frame_poses, track_ekf, track_ekf_smoothed};
    println!("experiment       method          steps  mean mm  mean mrad  final mm  final mrad");
    let exp1 = experiment(Experiment::Accurate, args.seed);
    // Beside the paper's exact odometry, a real robot's: 0.5 mm and 0.5 mrad per axis and move.
    let exp1_noisy = with_odometry_noise(&exp1, args.seed, 5e-4, 5e-4);
    for (name, s) in [
        ("exp1 accurate", exp1),
        ("exp1 +odo noise", exp1_noisy),
        ("exp2 sparse", experiment(Experiment::Sparse, args.seed)),
        ("exp3 distorted", experiment(Experiment::DistortedOdometry, args.seed)),
    ] {
        let (camera, steps) = ispace::onboard::scenario_steps(&s);
        let params = EkfParams::default();
        let smoothed: Vec<_> =
            track_ekf_smoothed(&camera, &steps, &params)?.iter().map(|p| Some(p.world_from_camera)).collect();
        let causal: Vec<_> = track_ekf(&camera, &steps, &params)?.iter().map(|p| Some(p.world_from_camera)).collect();
        let estimates: Vec<_> = smoothed.iter().flatten().copied().collect();
        let batch: Vec<_> = batch_optimum(&camera, &steps, &params, &estimates)?.into_iter().map(Some).collect();
        let furtak: Vec<_> =
            pose::furtak::track_furtak(&camera, &steps)?.iter().map(|p| Some(p.world_from_camera)).collect();
        // Per-frame PnP: only the steps with enough landmarks have a pose.
        let one_frame: Vec<_> =
            one_frame_poses(&camera, &steps)?.iter().map(|p| p.as_ref().map(|p| p.world_from_camera)).collect();
        for (method, poses) in [
            ("ekf", &smoothed),
            ("ekf --causal", &causal),
            ("furtak", &furtak),
            ("one-frame PnP", &one_frame),
            ("batch optimum", &batch),
        ] {
            // Position (m) and rotation (rad) error of a pose, where there is one.
            let error = |p: &Option<nalgebra::IsometryMatrix3<f64>>, t: &nalgebra::IsometryMatrix3<f64>| {
                p.as_ref().map(|p| {
                    (
                        (p.translation.vector - t.translation.vector).norm(),
                        ispace_core::rotation::angle(&p.rotation.rotation_to(&t.rotation)),
                    )
                })
            };
            let errors: Vec<(f64, f64)> = poses.iter().zip(&s.truth).filter_map(|(p, t)| error(p, t)).collect();
            let n = errors.len().max(1) as f64;
            let (mean_p, mean_r) =
                (errors.iter().map(|e| e.0).sum::<f64>() / n, errors.iter().map(|e| e.1).sum::<f64>() / n);
            let last = poses.last().zip(s.truth.last()).and_then(|(p, t)| error(p, t));
            let (last_p, last_r) = last.unwrap_or((f64::NAN, f64::NAN));
            println!(
                "{name:<16} {method:<14} {:>3}/{:<3} {:>7.2}  {:>9.3}  {:>8.2}  {:>10.3}",
                errors.len(),
                poses.len(),
                mean_p * 1e3,
                mean_r * 1e3,
                last_p * 1e3,
                last_r * 1e3
            );
        }
    }
    Ok(())
}

fn fixture(args: FixtureArgs) -> Result<()> {
    if let Some(number) = args.scene.strip_prefix("onboard-exp") {
        return onboard_fixture(&args, number);
    }
    if args.scene.starts_with("manipulator") {
        let scene: ispace::manipulator::ManipulatorScene = args.scene.parse().map_err(anyhow::Error::msg)?;
        if args.out_dir.exists() {
            bail!("{}: already exists; choose another folder or remove it", args.out_dir.display());
        }
        let cameras = args.cameras.unwrap_or(1);
        let summary = ispace::manipulator::write_fixture(scene, &args.out_dir, cameras, args.frames, args.seed)
            .with_context(|| format!("writing {}", args.out_dir.display()))?;
        println!("wrote {} ({}: {summary})", args.out_dir.display(), args.scene);
        return Ok(());
    }
    let preset: Preset = args.scene.parse()?;
    let config = SceneConfig {
        frames: args.frames,
        resolution: args.size,
        cameras: args.cameras.unwrap_or(4),
        seed: args.seed,
        rate_hz: args.rate,
    };
    let scene = Scene::preset(preset, &config)?;
    let format = match args.format {
        FormatArg::Png => FrameFormat::Png,
        FormatArg::Jpg => FrameFormat::Jpeg { quality: args.jpeg_quality },
    };
    if let Some(clip_dir) = &args.background_clip {
        let mut empty = scene.clone();
        empty.robots.clear();
        empty.frames = fixtures::EMPTY_FRAMES.max(15).min(scene.frames.max(2));
        empty.gain = fixtures::LightGain::Pulse { from_s: -1.0, to_s: 1e9, gain: 0.9, ramp_s: 0.01 };
        write_fixture(&empty, clip_dir, format, &|_| {})
            .with_context(|| format!("writing the empty-room clip to {}", clip_dir.display()))?;
        println!("wrote {} (the empty room, {} frames, 10 % darker)", clip_dir.display(), empty.frames);
    }
    // An existing, non-empty folder is refused by the sequence writer, before any rendering.
    let started = Instant::now();
    let views = (scene.frames * scene.cameras.len()) as u64;
    let bar = progress_bar(views, &format!("rendering {preset}"));
    let path = write_fixture(&scene, &args.out_dir, format, &|done| bar.set_position(done))
        .with_context(|| format!("writing the fixture to {}", args.out_dir.display()))?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "wrote {} ({preset}: {} frames x {} cameras at {}x{}, {} robots) in {seconds:.1} s",
        path.display(),
        scene.frames,
        scene.cameras.len(),
        config.resolution.width,
        config.resolution.height,
        scene.robots.len(),
    );
    Ok(())
}

/// Runs the hull stage with a progress bar.
fn hull_run(sequence_dir: &Path, training: &TrainingArgs, debug_dir: Option<&Path>) -> Result<(Sequence, HullRun)> {
    let recording = Recording::with_clip(Sequence::open(sequence_dir)?, training.background.as_deref())?;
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

/// Writes a file through a temporary sibling and a rename: never half a result.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let temporary = path.with_extension("partial");
    std::fs::write(&temporary, bytes).with_context(|| format!("writing {}", temporary.display()))?;
    std::fs::rename(&temporary, path).with_context(|| format!("writing {}", path.display()))
}

fn print_training(sequence: &Sequence, run: &HullRun) {
    if run.training.is_empty() {
        println!("  silhouettes: the mask frames themselves (no background model)");
    }
    for (id, mode) in sequence.cameras().ids().iter().zip(&run.training) {
        let how = match mode {
            segmentation::TrainingMode::EmptyFrames(n) => format!("{n} frames of the empty space"),
            segmentation::TrainingMode::Robust(n) => format!("{n} frames, robust (robots present from the start)"),
        };
        println!("  {id}: background trained on {how}");
    }
}

/// The figures against ground truth, when the sequence has it.
fn print_scores(run: &HullRun) {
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

fn demo(args: DemoArgs) -> Result<()> {
    let preset: Preset = args.scene.parse()?;
    let scene = Scene::preset(
        preset,
        &SceneConfig { frames: args.frames, resolution: args.size, cameras: args.cameras, ..SceneConfig::default() },
    )?;
    let data = std::env::temp_dir().join(format!("ispace-demo-{}", std::process::id()));
    let config = ispace::api::ServerConfig::new(data.clone());
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    let listener = runtime.block_on(ispace::api::bind_checked(args.bind, &config))?;
    let address = listener.local_addr()?;
    let server = runtime.spawn(ispace::api::serve_on(listener, config));
    println!("open http://{address}/ (Ctrl-C to stop)");
    let client = ispace::client::Client::new(&format!("http://{address}"), None);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feeding = {
        let stop = stop.clone();
        std::thread::spawn(move || ispace::demo::run_feed(&client, &scene, args.loops, &stop))
    };
    let result = runtime.block_on(async {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => Ok(()),
            done = tokio::task::spawn_blocking(move || feeding.join()) => match done {
                Ok(Ok(result)) => result.map(drop).map_err(anyhow::Error::from),
                _ => Err(anyhow::anyhow!("the feed stopped")),
            },
        }
    });
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    server.abort();
    let _ = std::fs::remove_dir_all(&data);
    result
}

fn serve(args: ServeArgs) -> Result<()> {
    let mut config = ispace::api::ServerConfig::new(args.data);
    config.token = args.token.filter(|t| !t.is_empty());
    config.sequence_limit_bytes = args.max_sequence_mib << 20;
    config.body_limit_bytes = args.max_body_mib << 20;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    runtime.block_on(ispace::api::serve(args.bind, config))?;
    Ok(())
}

fn load(args: LoadArgs) -> Result<()> {
    use ispace::client::Client;
    let client = Client::new(&args.server, args.token.clone());
    let sequence = args.sequence.clone();
    let process = move |client: &Client| -> Result<f64> {
        let started = Instant::now();
        let id = client.post_sequence(&sequence, &|_| {})?["id"].as_str().context("no job id")?.to_owned();
        loop {
            let job = client.get(&format!("/sequences/{id}"))?;
            match job["state"].as_str() {
                Some("done") => return Ok(started.elapsed().as_secs_f64()),
                Some("failed") => bail!("job {id} failed: {}", job["error"]),
                _ => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    };
    let quiet = process(&client)?;
    println!("sequence alone: {quiet:.2} s");
    let (report, loaded) = ispace::client::load(
        &args.server,
        args.clients,
        args.subscribers,
        Duration::from_millis(args.interval_ms),
        || process(&client),
    );
    let loaded = loaded?;
    println!(
        "{} clients on /robots every {} ms, {} on /events: {:.0} requests/s, p50 {:.2} ms, p99 {:.2} ms, {} errors of {}; {} events received",
        args.clients,
        args.interval_ms,
        args.subscribers,
        report.requests_per_s,
        report.p50_s * 1e3,
        report.p99_s * 1e3,
        report.errors,
        report.requests,
        report.events
    );
    println!("sequence under load: {loaded:.2} s ({:+.0} %)", (loaded / quiet - 1.0) * 100.0);
    Ok(())
}

fn post(args: PostArgs) -> Result<()> {
    use ispace::client::Client;
    // Refuse a folder that is not a sequence before sending anything.
    let sequence = Sequence::open(&args.sequence)?;
    let total: u64 = sequence
        .streams()
        .iter()
        .flat_map(|s| s.frames.iter())
        .filter_map(|f| std::fs::metadata(&f.file).ok())
        .map(|m| m.len())
        .sum();
    let client = Client::new(&args.server, args.token);
    let bar = progress_bar(total, "upload");
    let posted = client.post_sequence(&args.sequence, &|sent| bar.set_position(sent.min(total)))?;
    bar.finish_and_clear();
    let id = posted["id"].as_str().context("the server's answer has no job id")?.to_owned();
    println!("posted as job {id}");
    let bar = progress_bar(0, "processing");
    let job = loop {
        let job = client.get(&format!("/sequences/{id}"))?;
        bar.set_length(job["frames_total"].as_u64().unwrap_or(0));
        bar.set_position(job["frames_done"].as_u64().unwrap_or(0));
        match job["state"].as_str() {
            Some("done") | Some("failed") => break job,
            _ => std::thread::sleep(Duration::from_millis(250)),
        }
    };
    bar.finish_and_clear();
    if job["state"] == "failed" {
        bail!("job {id} failed: {}", job["error"].as_str().unwrap_or("unknown error"));
    }
    let summary = &job["summary"];
    println!("job {id} done: {} frame-sets", summary["frame_sets"]);
    if let Some(truth) = summary.get("ground_truth") {
        let mm = |v: &serde_json::Value| v.as_f64().map_or("-".to_owned(), |v| format!("{:.1}", v * 1e3));
        println!(
            "against ground truth: position RMSE {} mm XY, {} mm 3D; velocity RMSE {} mm/frame; yaw-rate RMSE {} rad/s; {} id switches, {} missed, {} false",
            mm(&truth["position_rmse_xy_m"]),
            mm(&truth["position_rmse_3d_m"]),
            mm(&truth["velocity_rmse_m_per_frame"]),
            truth["yaw_rate_rmse_rad_s"].as_f64().map_or("-".to_owned(), |v| format!("{v:.3}")),
            truth["id_switches"],
            truth["missed"],
            truth["false_robots"]
        );
    }
    println!("trajectory: {}/api/v1/sequences/{id}/trajectory", args.server.trim_end_matches('/'));
    Ok(())
}

fn locate(args: LocateArgs) -> Result<()> {
    use ispace::offline::{Recording, run_locate};
    use pipeline::locate::LocateParams;
    let started = Instant::now();
    let mut sequence = Sequence::open(&args.sequence)?;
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
    write_atomically(&args.out, &serde_json::to_vec_pretty(&run.trajectory)?)?;
    let elapsed = started.elapsed();
    let robots: usize = run.trajectory.frames.iter().map(|f| f.robots.len()).sum();
    println!(
        "{} frame-sets, {robots} robot positions -> {} ({:.1} s, {:.1} frame-sets/s end to end)",
        run.trajectory.frames.len(),
        args.out.display(),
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
            "against ground truth: position RMSE {} mm XY, {} mm 3D; velocity RMSE {} mm/frame; yaw-rate RMSE {} rad/s",
            mm(scores.rmse_xy_m()),
            mm(scores.rmse_xyz_m()),
            mm(scores.rmse_velocity_m_per_frame()),
            scores.rmse_yaw_rate_rad_s().map_or("-".to_owned(), |v| format!("{v:.3}"))
        );
        println!(
            "  {} id switches, {} missed and {} false robots (of {} true robot-frames)",
            scores.id_switches, scores.missed, scores.false_positives, scores.truth_count
        );
    }
    Ok(())
}

fn hull(args: HullArgs) -> Result<()> {
    let (sequence, run) = hull_run(&args.sequence, &args.training, args.debug_dir.as_deref())?;
    let json = serde_json::to_vec_pretty(&HullJson { frames: run.frames.clone() })?;
    write_atomically(&args.out, &json)?;
    let found: usize = run.frames.iter().map(|f| f.candidates.len()).sum();
    println!("{} frame-sets, {found} candidates -> {}", run.frames.len(), args.out.display());
    print_training(&sequence, &run);
    print_scores(&run);
    Ok(())
}

fn bench(args: BenchArgs) -> Result<()> {
    let (sequence, run) = hull_run(&args.sequence, &args.training, None)?;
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

fn calibrate(args: CalibrateArgs) -> Result<()> {
    use ispace::calibrate::{LandmarksJson, calibrate, summary};
    let text =
        std::fs::read_to_string(&args.landmarks).with_context(|| format!("reading {}", args.landmarks.display()))?;
    let input: LandmarksJson =
        serde_json::from_str(&text).with_context(|| format!("{}: not a landmarks file", args.landmarks.display()))?;
    let mut sensor = formats::sensor_yaml::read(&args.camera)?;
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

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}", path.display()))
}

fn manipulator(command: ManipulatorCommand) -> Result<()> {
    use ispace::manipulator as m;
    match command {
        ManipulatorCommand::Solve(args) => {
            let input: pose::manipulator::format::ManipulatorJson = read_json(&args.input)?;
            let base = args.input.parent().unwrap_or(Path::new("."));
            let bar = progress_bar(input.frames.len() as u64, "solving");
            let joints = m::solve_file(&input, base, &|done| bar.set_position(done as u64))
                .with_context(|| format!("{}", args.input.display()))?;
            bar.finish_and_clear();
            write_atomically(&args.out, &serde_json::to_vec_pretty(&joints)?)?;
            let failed = joints.frames.iter().filter(|f| f.theta.is_none()).count();
            let unobservable = joints.frames.iter().filter(|f| !f.unobservable.is_empty()).count();
            let ambiguous = joints.frames.iter().filter(|f| f.ambiguous == Some(true)).count();
            let inconsistent = joints.frames.iter().filter(|f| f.consistent == Some(false)).count();
            println!(
                "{} frames -> {} ({failed} without a pose, {unobservable} with a variable the markers do not determine, {ambiguous} ambiguous, {inconsistent} inconsistent)",
                joints.frames.len(),
                args.out.display()
            );
            Ok(())
        }
        ManipulatorCommand::Identify(args) => {
            let input: pose::manipulator::identify::IdentifyJson = read_json(&args.input)?;
            let problem = input.problem().with_context(|| format!("{}", args.input.display()))?;
            let report = match args.method {
                IdentifyMethod::LeastSquares => pose::manipulator::identify::identify(&problem)?,
                IdentifyMethod::ErrorsInVariables => {
                    pose::manipulator::identify::identify_errors_in_variables(&problem)?
                }
            };
            println!("{} over {} poses, {} iterations", report.method, report.poses, report.iterations);
            println!("parameter  nominal mm  estimate mm  std mm   diag(Cov) mm²");
            for p in &report.parameters {
                println!(
                    "{:<9}  {:>10.3}  {:>11.3}  {:>6.3}  {:>13.5}",
                    p.name,
                    p.nominal * 1e3,
                    p.estimate * 1e3,
                    p.variance.sqrt() * 1e3,
                    p.variance * 1e6
                );
            }
            println!("MSE {:.4} px², RMS residual {:.3} px", report.mse_px2, report.rms_px);
            if let Some(out) = args.out {
                let mut arm = problem.setup.arm.clone();
                for (p, r) in problem.parameters.iter().zip(&report.parameters) {
                    p.set(&mut arm, r.estimate);
                }
                let mut setup = input.setup.clone();
                setup.robot = pose::manipulator::format::RobotJson::from_arm(&arm);
                write_atomically(&out, &serde_json::to_vec_pretty(&setup)?)?;
                println!("identified description -> {}", out.display());
            }
            Ok(())
        }
        ManipulatorCommand::Scale(args) => {
            let input: pose::manipulator::scale::ScaleInput = read_json(&args.input)?;
            let fit = pose::manipulator::scale::fit_scale(&input)?;
            println!(
                "f = {:.2} px (std {:.2}), R² = {:.6}, e_rms = {:.3} px over {} points",
                fit.f_px, fit.f_std_px, fit.r_squared, fit.e_rms_px, fit.n
            );
            Ok(())
        }
        ManipulatorCommand::Detect(args) => {
            let input: pose::manipulator::format::ManipulatorJson = read_json(&args.input)?;
            let base = args.input.parent().unwrap_or(Path::new("."));
            let frames = m::detect_file(&input, base).with_context(|| format!("{}", args.input.display()))?;
            println!("{}", serde_json::to_string_pretty(&frames)?);
            Ok(())
        }
        ManipulatorCommand::Bench(args) => {
            print!("{}", ispace::manipulator::bench::run_report(args.seed, args.cameras)?);
            Ok(())
        }
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fixture(args) => fixture(args),
        Command::Hull(args) => hull(args),
        Command::Locate(args) => locate(args),
        Command::Serve(args) => serve(args),
        Command::Demo(args) => demo(args),
        Command::Post(args) => post(args),
        Command::Load(args) => load(args),
        Command::Bench(args) => bench(args),
        Command::Calibrate(args) => calibrate(args),
        Command::Onboard(args) => onboard(args),
        Command::OnboardBench(args) => onboard_bench(args),
        Command::Manipulator(command) => manipulator(command),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

//! `ispace fixture`: a rendered scene written as an ASL sequence (or seed 000's and 002's
//! fixtures as JSON).

use crate::*;

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum FormatArg {
    Png,
    Jpg,
}

#[derive(clap::Args)]
pub(crate) struct FixtureArgs {
    /// Folder to create (must not exist, or be empty).
    out_dir: PathBuf,
    /// Scene preset: single, two-robots, lighting, no-empty-start, fast, distorted,
    /// real-camera, robot-stops, people, four-robots; or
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

/// Writes one of seed 000's experiments as `input.json` (the onboard input format) and
/// `truth.json` (the true poses, in the output format) into a new folder.
pub(crate) fn onboard_fixture(args: &FixtureArgs, number: &str) -> Result<()> {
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

pub(crate) fn fixture(args: FixtureArgs) -> Result<()> {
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

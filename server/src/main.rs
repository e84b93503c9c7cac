//! `ispace`: the intelligent-space command-line tool and server.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use fixtures::{Preset, Scene, SceneConfig};
use indicatif::{ProgressBar, ProgressStyle};
use ispace::fixture::write_fixture;
use ispace::sequence::FrameFormat;
use std::path::PathBuf;
use std::time::Instant;
use visualhull::Resolution;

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
    /// Scene preset: single, two-robots, lighting, no-empty-start, fast, distorted.
    #[arg(long, default_value = "single")]
    scene: String,
    /// Number of frames.
    #[arg(long, default_value_t = 70)]
    frames: usize,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    size: Resolution,
    /// Number of cameras.
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Seed of textures, noise and calibration jitter.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frame rate (Hz).
    #[arg(long, default_value_t = 15.0)]
    rate: f64,
    /// Frame image format.
    #[arg(long, value_enum, default_value = "png")]
    format: FormatArg,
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

fn fixture(args: FixtureArgs) -> Result<()> {
    let preset: Preset = args.scene.parse()?;
    let config = SceneConfig {
        frames: args.frames,
        resolution: args.size,
        cameras: args.cameras,
        seed: args.seed,
        rate_hz: args.rate,
    };
    let scene = Scene::preset(preset, &config)?;
    let format = match args.format {
        FormatArg::Png => FrameFormat::Png,
        FormatArg::Jpg => FrameFormat::Jpeg,
    };
    if args.out_dir.exists() && std::fs::read_dir(&args.out_dir).map(|mut d| d.next().is_some()).unwrap_or(true) {
        bail!("{}: already exists and is not empty; choose another folder or remove it", args.out_dir.display());
    }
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

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fixture(args) => fixture(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

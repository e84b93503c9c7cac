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

mod commands;

use commands::{
    bench::*, calibrate::*, cameras::*, fixture::*, hull::*, locate::*, manipulator::*, onboard::*, serve::*,
};

#[derive(Parser)]
#[command(name = "ispace", version, about = "Localise robots in a space watched by fixed calibrated cameras")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Refuse inputs written by others (manipulator, onboard and landmark JSON; camera
    /// sensor.yaml files) with fields their format does not have, instead of ignoring them
    /// with one warning per field name.
    #[arg(long, global = true)]
    strict: bool,
    /// Log lines on stderr: human (default) or json, one object per line. `RUST_LOG` filters
    /// them (default `info`).
    #[arg(long, global = true, env = "ISPACE_LOG_FORMAT", value_enum)]
    log_format: Option<ispace::logging::LogFormat>,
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
    /// Post cameras' frames to a server as they come: HTTP MJPEG streams, recordings.
    Feed(FeedArgs),
    /// Load a server: clients polling /robots and /events subscribers while a sequence is
    /// processed; prints requests/s, latencies, errors and the processing slowdown.
    Load(LoadArgs),
    /// Post a recorded sequence to a server's live path at its recorded rate and print what
    /// the server answered: frame-sets located, robots, latency, and the live errors.
    Replay(ReplayArgs),
    /// Time the pipeline stages on a sequence and print figures.
    Bench(BenchArgs),
    /// Compute a fixed camera's pose from landmarks with known world positions.
    Calibrate(CalibrateArgs),
    /// Camera arrays from other tools' calibrations (Kalibr, OpenCV, ROS, EuRoC).
    #[command(subcommand)]
    Cameras(CamerasCommand),
    /// Track a robot's own camera from landmark sightings and odometry.
    Onboard(OnboardArgs),
    /// Seed 000's three experiments: errors of each method against the batch optimum.
    OnboardBench(OnboardBenchArgs),
    /// Joint angles of a manipulator from coloured markers (seed 002).
    #[command(subcommand)]
    Manipulator(ManipulatorCommand),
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

/// Writes a file through a temporary sibling and a rename: never half a result.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let temporary = path.with_extension("partial");
    std::fs::write(&temporary, bytes).with_context(|| format!("writing {}", temporary.display()))?;
    std::fs::rename(&temporary, path).with_context(|| format!("writing {}", path.display()))
}

/// Reads a JSON input written by others: unknown fields are ignored with one warning per
/// field name, or refused with `--strict`.
fn read_json<T: serde::de::DeserializeOwned + serde::Serialize>(path: &Path, strict: bool) -> Result<T> {
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (value, ignored) = ispace::lenient::from_json(&text, strict).with_context(|| format!("{}", path.display()))?;
    warn_ignored(path, &ignored);
    Ok(value)
}

/// Opens a sequence folder; `sensor.yaml` keys the format does not have are ignored with one
/// warning per key name, or refused with `--strict`.
pub(crate) fn open_sequence(path: &Path, strict: bool) -> Result<Sequence> {
    let sequence = Sequence::open(path)?;
    let warnings = ispace::lenient::sensor_key_warnings(&sequence.ignored_sensor_keys(), strict)
        .with_context(|| format!("{}", path.display()))?;
    for warning in warnings {
        eprintln!("warning: {}: {warning}", path.display());
    }
    if !sequence.skipped_sensors().is_empty() {
        let skipped: Vec<String> = sequence.skipped_sensors().iter().map(ToString::to_string).collect();
        eprintln!("note: {}: skipped sensor folders that are not cameras: {}", path.display(), skipped.join(", "));
    }
    Ok(sequence)
}

/// A ROS 2 recording's camera array and topics.
#[derive(clap::Args, Default)]
pub(crate) struct McapArgs {
    /// For an MCAP recording: the camera array (the JSON `PUT /api/v1/cameras` takes, as
    /// `ispace cameras import --out` writes it).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// For an MCAP recording: a camera's image topic, CAMERA=/TOPIC (default: the topic
    /// whose first namespace is the camera id, /cam0/image_raw/compressed for cam0).
    #[arg(long = "topic", value_name = "CAMERA=/TOPIC")]
    topics: Vec<String>,
}

/// An opened recording; an MCAP one lives in a temporary sequence removed with this.
pub(crate) struct Input {
    pub(crate) sequence: Sequence,
    _temporary: Option<tempfile::TempDir>,
}

/// Opens a sequence folder, or reads a ROS 2 MCAP recording (`--calibration`, `--topic`)
/// into a temporary sequence.
pub(crate) fn open_input(path: &Path, mcap: &McapArgs, strict: bool) -> Result<Input> {
    let is_mcap = path.is_file() && path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    if !is_mcap {
        if mcap.calibration.is_some() || !mcap.topics.is_empty() {
            bail!("--calibration and --topic are for MCAP recordings; {} is a sequence folder", path.display());
        }
        return Ok(Input { sequence: open_sequence(path, strict)?, _temporary: None });
    }
    let Some(calibration) = &mcap.calibration else {
        bail!(
            "{}: an MCAP recording needs the cameras: --calibration cameras.json (see `ispace cameras import`)",
            path.display()
        );
    };
    let cameras: ispace::api::CamerasJson =
        read_json(calibration, strict).with_context(|| format!("{}: not a camera array", calibration.display()))?;
    let configs = cameras.sensor_configs().map_err(|e| anyhow::anyhow!("{}: {e}", calibration.display()))?;
    let topics = mcap
        .topics
        .iter()
        .map(|t| match t.split_once('=') {
            Some((camera, topic)) if !camera.is_empty() && topic.starts_with('/') => {
                Ok((camera.to_owned(), topic.to_owned()))
            }
            _ => Err(anyhow::anyhow!("--topic {t:?}: expected CAMERA=/TOPIC, e.g. cam0=/left/image_raw")),
        })
        .collect::<Result<Vec<_>>>()?;
    let temporary = tempfile::Builder::new().prefix("ispace-mcap-").tempdir().context("creating a temporary folder")?;
    let folder = temporary.path().join("sequence");
    let report = formats::mcap_input::mcap_to_sequence(path, &configs, &topics, &folder)?;
    for (camera, topic, frames) in &report.cameras {
        eprintln!("note: {}: camera {camera} from {topic} ({frames} frames)", path.display());
    }
    if !report.skipped_topics.is_empty() {
        eprintln!(
            "note: {}: image topics of no calibrated camera, not read: {}",
            path.display(),
            report.skipped_topics.join(", ")
        );
    }
    if report.duplicate_stamps > 0 {
        eprintln!(
            "warning: {}: {} frames repeat a stamp of their camera and were dropped",
            path.display(),
            report.duplicate_stamps
        );
    }
    Ok(Input { sequence: Sequence::open(&folder)?, _temporary: Some(temporary) })
}

fn warn_ignored(path: &Path, ignored: &ispace::lenient::IgnoredFields) {
    for warning in ignored.warnings() {
        eprintln!("warning: {}: {warning}", path.display());
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // `serve` installs its own, once its config file is read (it may set the format).
    if !matches!(cli.command, Command::Serve(_)) {
        ispace::logging::init(cli.log_format.unwrap_or_default(), None);
    }
    let result = match cli.command {
        Command::Fixture(args) => fixture(args),
        Command::Hull(args) => hull(args, cli.strict),
        Command::Locate(args) => locate(args, cli.strict),
        Command::Serve(args) => serve(args, cli.log_format),
        Command::Demo(args) => demo(args),
        Command::Post(args) => post(args, cli.strict),
        Command::Feed(args) => feed(args),
        Command::Load(args) => load(args),
        Command::Replay(args) => replay(args, cli.strict),
        Command::Bench(args) => bench(args, cli.strict),
        Command::Calibrate(args) => calibrate(args, cli.strict),
        Command::Cameras(command) => cameras(command, cli.strict),
        Command::Onboard(args) => onboard(args, cli.strict),
        Command::OnboardBench(args) => onboard_bench(args),
        Command::Manipulator(command) => manipulator(command, cli.strict),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

//! `ispace manipulator` (seed 002).

use crate::*;

#[derive(Subcommand)]
pub(crate) enum ManipulatorCommand {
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
pub(crate) struct ManipulatorSolveArgs {
    /// The manipulator file.
    input: PathBuf,
    /// Where to write the joints (JSON).
    #[arg(long, default_value = "joints.json")]
    out: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum IdentifyMethod {
    /// The paper's: joint readings exact.
    LeastSquares,
    /// Joint readings are measurements too (uses joint_sigma_rad, gap_sigma_m).
    ErrorsInVariables,
}

#[derive(clap::Args)]
pub(crate) struct ManipulatorIdentifyArgs {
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
pub(crate) struct ManipulatorFileArg {
    /// The input file.
    input: PathBuf,
}

#[derive(clap::Args)]
pub(crate) struct ManipulatorBenchArgs {
    /// Seed of the fixtures' noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera count for the examples (1: the paper's camera; 2: plus a side camera).
    #[arg(long, default_value_t = 1)]
    cameras: usize,
    /// Instead: both examples rendered as images (every frame, every 10th and 17th; one
    /// camera and two), the image path against marker pixels with the detector's scatter.
    #[arg(long)]
    images: bool,
}

pub(crate) fn manipulator(command: ManipulatorCommand, strict: bool) -> Result<()> {
    use ispace::manipulator as m;
    match command {
        ManipulatorCommand::Solve(args) => {
            let input: pose::manipulator::format::ManipulatorJson = read_json(&args.input, strict)?;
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
            let input: pose::manipulator::identify::IdentifyJson = read_json(&args.input, strict)?;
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
            let input: pose::manipulator::scale::ScaleInput = read_json(&args.input, strict)?;
            let fit = pose::manipulator::scale::fit_scale(&input)?;
            println!(
                "f = {:.2} px (std {:.2}), R² = {:.6}, e_rms = {:.3} px over {} points",
                fit.f_px, fit.f_std_px, fit.r_squared, fit.e_rms_px, fit.n
            );
            Ok(())
        }
        ManipulatorCommand::Detect(args) => {
            let input: pose::manipulator::format::ManipulatorJson = read_json(&args.input, strict)?;
            let base = args.input.parent().unwrap_or(Path::new("."));
            let frames = m::detect_file(&input, base).with_context(|| format!("{}", args.input.display()))?;
            println!("{}", serde_json::to_string_pretty(&frames)?);
            Ok(())
        }
        ManipulatorCommand::Bench(args) => {
            if args.images {
                print!("{}", ispace::manipulator::bench::image_report(args.seed)?);
            } else {
                print!("{}", ispace::manipulator::bench::run_report(args.seed, args.cameras)?);
            }
            Ok(())
        }
    }
}

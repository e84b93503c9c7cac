//! `ispace onboard` and `ispace onboard-bench` (seed 000).

use crate::*;

#[derive(clap::Args)]
pub(crate) struct OnboardBenchArgs {
    /// Seed of the experiments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum OnboardMethod {
    /// Iterated EKF on the 6-DOF pose, odometry noise estimated from the data, with a
    /// backward (RTS) pass over the file unless --causal.
    Ekf,
    /// The paper's recursive filtration on the 11-vector g, as published (causal).
    Furtak,
}

#[derive(clap::Args)]
pub(crate) struct OnboardArgs {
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

pub(crate) fn onboard(args: OnboardArgs, strict: bool) -> Result<()> {
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let (camera, steps, ignored) =
        ispace::onboard::parse_input(&text, strict).with_context(|| format!("{}", args.input.display()))?;
    warn_ignored(&args.input, &ignored);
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

pub(crate) fn onboard_bench(args: OnboardBenchArgs) -> Result<()> {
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

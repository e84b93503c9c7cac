//! `ispace onboard` and `ispace onboard-bench` (seed 000).

use crate::*;

#[derive(clap::Args)]
pub(crate) struct OnboardBenchArgs {
    /// Seed of the experiments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The sweep: pixel noise {0.2, 0.5, 1, 2} px by odometry noise {0, 0.5, 1.5, 5} mm (and
    /// mrad) per axis and step on exp1-, exp2- and exp3-shaped paths, the smoothed EKF
    /// (noise estimated) against the batch optimum given the true noise.
    #[arg(long)]
    sweep: bool,
    /// Seeds per sweep cell (from --seed on).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum OnboardMethod {
    /// Iterated EKF on the 6-DOF pose, its noise levels estimated from the data by maximum
    /// likelihood (unless given), with a backward (RTS) pass over the file unless --causal.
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
    /// The landmark pixel noise (px, per axis), instead of estimating it.
    #[arg(long, value_name = "PX")]
    pixel_sigma: Option<f64>,
    /// The odometry's translation noise per step and axis (m), instead of estimating it.
    #[arg(long, value_name = "M")]
    odometry_sigma_m: Option<f64>,
    /// The odometry's rotation noise per step and axis (rad), instead of estimating it.
    #[arg(long, value_name = "RAD")]
    odometry_sigma_rad: Option<f64>,
}

/// The EKF's parameters: a given sigma is used as it is, the others estimated.
fn ekf_params(args: &OnboardArgs) -> Result<pose::onboard::EkfParams> {
    let mut params = pose::onboard::EkfParams::default();
    for (flag, value) in [
        ("--pixel-sigma", args.pixel_sigma),
        ("--odometry-sigma-m", args.odometry_sigma_m),
        ("--odometry-sigma-rad", args.odometry_sigma_rad),
    ] {
        if value.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
            bail!("{flag}: must be a positive number");
        }
    }
    if let Some(v) = args.pixel_sigma {
        (params.pixel_sigma_px, params.estimate.pixel) = (v, false);
    }
    if let Some(v) = args.odometry_sigma_m {
        (params.odometry_sigma_m, params.estimate.odometry_m) = (v, false);
    }
    if let Some(v) = args.odometry_sigma_rad {
        (params.odometry_sigma_rad, params.estimate.odometry_rad) = (v, false);
    }
    Ok(params)
}

/// One line per noise level: the value, its standard error, or why it is not estimated.
fn print_noise(estimate: &pose::onboard::NoiseEstimate, params: &pose::onboard::EkfParams) {
    let floor = Some(pose::onboard::ODOMETRY_SIGMA_FLOOR);
    // Per level: its name, estimate, display unit and scale, whether it was estimated, and
    // the search's floor where one means "no such noise".
    for (name, e, unit, scale, estimated, floor) in [
        ("pixel noise", estimate.pixel_sigma_px, "px", 1.0, params.estimate.pixel, None),
        ("odometry translation noise", estimate.odometry_sigma_m, "mm", 1e3, params.estimate.odometry_m, floor),
        ("odometry rotation noise", estimate.odometry_sigma_rad, "mrad", 1e3, params.estimate.odometry_rad, floor),
    ] {
        let how = match (estimated, e.determined, e.standard_error) {
            (false, _, _) => "given".to_owned(),
            (true, true, Some(se)) => format!("+- {:.3} {unit}, maximum likelihood", se * scale),
            (true, _, _) if floor.is_some_and(|f| e.value <= 1.001 * f) => {
                "at the search's floor: the data show no such noise (exact odometry)".to_owned()
            }
            (true, _, _) => "not determined by the data: the likelihood is flat there".to_owned(),
        };
        println!("{name}: {:.4} {unit} ({how})", e.value * scale);
    }
}

pub(crate) fn onboard(args: OnboardArgs, strict: bool) -> Result<()> {
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let (camera, steps, ignored) =
        ispace::onboard::parse_input(&text, strict).with_context(|| format!("{}", args.input.display()))?;
    warn_ignored(&args.input, &ignored);
    let poses = match args.method {
        OnboardMethod::Ekf => {
            let params = ekf_params(&args)?;
            // What each filter uses: the whole recording's marginal likelihood for the
            // smoothed one; the causal one starts from the innovation likelihood's.
            let estimate = if args.causal {
                pose::onboard::estimate_noise(&camera, &steps, &params)
            } else {
                pose::onboard::estimate_noise_offline(&camera, &steps, &params)
            }
            .with_context(|| format!("{}", args.input.display()))?;
            print_noise(&estimate, &params);
            if args.causal {
                println!("(the causal filter re-estimates them from the steps so far as it goes)");
            }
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
    if args.sweep {
        return onboard_sweep(&args);
    }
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

/// `ispace onboard-bench --sweep`: the table of the smoothed EKF against the batch optimum
/// that knows the true noise, per experiment, pixel noise and odometry noise.
fn onboard_sweep(args: &OnboardBenchArgs) -> Result<()> {
    use fixtures::onboard::Experiment;
    let seeds: Vec<u64> = (args.seed..args.seed + args.seeds.max(1)).collect();
    println!(
        "| path | pixel px | odometry mm, mrad | EKF mm / mrad | batch (true noise) mm / mrad | ratio | estimated pixel px, odometry mm, mrad |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut worst: f64 = 0.0;
    for (name, which) in
        [("exp1", Experiment::Accurate), ("exp2", Experiment::Sparse), ("exp3", Experiment::DistortedOdometry)]
    {
        for pixel in [0.2, 0.5, 1.0, 2.0] {
            for odometry_mm in [0.0, 0.5, 1.5, 5.0] {
                let cell = ispace::onboard::sweep_cell(which, pixel, odometry_mm * 1e-3, &seeds)?;
                let ratio = (cell.ekf_m / cell.batch_m).max(cell.ekf_rad / cell.batch_rad);
                worst = worst.max(ratio);
                let mean = |f: &dyn Fn(&pose::onboard::NoiseEstimate) -> pose::onboard::SigmaEstimate, scale: f64| {
                    let values: Vec<_> = cell.estimates.iter().map(f).collect();
                    let value = values.iter().map(|e| e.value).sum::<f64>() / values.len() as f64 * scale;
                    let determined = values.iter().filter(|e| e.determined).count();
                    if determined == values.len() {
                        format!("{value:.3}")
                    } else {
                        format!("{value:.3} ({determined}/{} det.)", values.len())
                    }
                };
                println!(
                    "| {name} | {pixel} | {odometry_mm} | {:.3} / {:.3} | {:.3} / {:.3} | {ratio:.3} | {}, {}, {} |",
                    cell.ekf_m * 1e3,
                    cell.ekf_rad * 1e3,
                    cell.batch_m * 1e3,
                    cell.batch_rad * 1e3,
                    mean(&|e| e.pixel_sigma_px, 1.0),
                    mean(&|e| e.odometry_sigma_m, 1e3),
                    mean(&|e| e.odometry_sigma_rad, 1e3),
                );
            }
        }
    }
    println!("worst ratio (EKF over batch, position or rotation): {worst:.3} over {} seeds per cell", seeds.len());
    Ok(())
}

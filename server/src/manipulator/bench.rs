//! `ispace manipulator bench`: every seed-002 figure on the fixtures, as a printable report
//! (kept out of the arm sessions the server runs).

use super::fixture::*;
use super::*;
use pose::manipulator::evaluate::{SequenceReport, TruthFrame, evaluate};
use pose::manipulator::identify::{identify, identify_errors_in_variables};
use pose::manipulator::scale::fit_scale;
use std::fmt::Write as _;
use std::time::Instant;

/// The paper's Tables 4 and 5, "Estimate" rows (MAD, RMSE, MAPE %; theta in degrees, A_S
/// as printed).
const PAPER: [[[f64; 6]; 3]; 2] = [
    [[1.83, 2.19, 2.07, 0.50, 0.26, 0.36], [2.54, 2.63, 2.41, 0.58, 3.20, 0.43], [2.43, 3.48, 3.13, 1.02, 0.53, 0.76]],
    [[0.83, 1.02, 0.92, 1.14, 0.81, 0.09], [0.93, 1.28, 1.15, 1.36, 0.95, 0.12], [1.75, 4.39, 1.59, 1.68, 2.98, 3.46]],
];

fn truth_frames(seq: &fx::ArmSequence) -> Vec<TruthFrame> {
    seq.frames
        .iter()
        .map(|f| TruthFrame {
            timestamp_ns: f.timestamp_ns,
            truth: Joints { theta_rad: f.theta.to_vec(), gap_m: f.gap },
            observations: MarkerObservation::from_pixels(&f.pixels),
        })
        .collect()
}

fn example_table(out: &mut String, name: &str, paper: &[[f64; 6]; 3], r: &SequenceReport) {
    let _ = writeln!(
        out,
        "\n{name}: {} frames, {} refused, {} ambiguous, {} on the mirror, {} inconsistent (chi-square 99.9 %)",
        r.frames, r.failed, r.ambiguous, r.on_mirror, r.inconsistent
    );
    let _ =
        writeln!(out, "variable  frames  unobs.   RMSE    CRB  RMSE/CRB    MAD   MAPE %  | paper: MAD  RMSE  MAPE %");
    for (v, row) in r.variables.iter().enumerate() {
        let unit = if row.name == "gap" { "mm " } else { "deg" };
        let (mad, rmse, mape) = row.stats.map_or((f64::NAN, f64::NAN, None), |s| (s.mad, s.rmse, s.mape_percent));
        let _ = writeln!(
            out,
            "{:<8}  {:>6}  {:>6}  {:>6.3}  {:>5.3}  {:>8.2}  {:>5.3}  {:>7}  | {:>9.2} {:>5.2} {:>7.2}   ({unit})",
            row.name,
            row.frames,
            row.unobservable_frames,
            rmse,
            row.crb_rmse.unwrap_or(f64::NAN),
            row.ratio.unwrap_or(f64::NAN),
            mad,
            mape.map_or("-".to_owned(), |m| format!("{m:.2}")),
            paper[0][v],
            paper[1][v],
            paper[2][v],
        );
    }
    if let Some(c) = r.closed_gap {
        let _ = writeln!(
            out,
            "gap while closed (< 20 mm; bounded at 0, outside the bound): RMSE {:.3} mm, MAD {:.3} mm over {} frames",
            c.rmse, c.mad, c.n
        );
    }
    let _ = writeln!(
        out,
        "solve time: mean {:.0} µs, slowest {:.0} µs per frame (warm start; the first frame starts cold)",
        r.mean_solve_us, r.max_solve_us
    );
}

/// Runs everything and returns the report.
pub fn run_report(seed: u64, cameras: usize) -> Result<String, ManipulatorError> {
    let mut out = String::new();
    let arm = scorbot();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let _ = writeln!(
        out,
        "seed 002 bench: seed {seed}, {cameras} camera(s), {threads} cores; theta_5 and the gap scored while the gap >= 20 mm"
    );
    for (k, which) in [Example::One, Example::Two].into_iter().enumerate() {
        let mut list = vec![fx::paper_camera(1.0)];
        if cameras >= 2 {
            list.push(fx::side_camera());
        }
        let seq = fx::example(which, list, 1.0, seed);
        let report = evaluate(&arm, &seq.cameras, &truth_frames(&seq), &SolveParams::default(), 0.02);
        example_table(&mut out, &format!("example {}", k + 1), &PAPER[k], &report);
    }
    // Identification.
    let set = fx::identification_set(90, seed);
    let problem = identification_json(&set).problem()?;
    let started = Instant::now();
    let plain = identify(&problem)?;
    let t_plain = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let eiv = identify_errors_in_variables(&problem)?;
    let t_eiv = started.elapsed().as_secs_f64();
    let _ = writeln!(
        out,
        "\nidentification: {} poses, joint readings with {:.2} deg noise, 1 px markers",
        set.poses.len(),
        set.joint_sigma_rad.to_degrees()
    );
    let _ =
        writeln!(out, "parameter  truth mm  nominal  | least squares  err    std  | errors-in-variables  err    std");
    for (i, t) in set.truth.paper_order().iter().enumerate() {
        let (a, b) = (&plain.parameters[i], &eiv.parameters[i]);
        let _ = writeln!(
            out,
            "{:<9}  {:>8.3}  {:>7.2}  | {:>13.3} {:>+6.3} {:>6.3} | {:>19.3} {:>+6.3} {:>6.3}",
            a.name,
            t * 1e3,
            a.nominal * 1e3,
            a.estimate * 1e3,
            (a.estimate - t) * 1e3,
            a.variance.sqrt() * 1e3,
            b.estimate * 1e3,
            (b.estimate - t) * 1e3,
            b.variance.sqrt() * 1e3
        );
    }
    let _ = writeln!(
        out,
        "MSE: least squares {:.3} px² ({t_plain:.2} s), errors-in-variables {:.3} px² ({t_eiv:.2} s); the paper: 11.7458",
        plain.mse_px2, eiv.mse_px2
    );
    // Scale factor.
    let s = fx::scale_set(seed);
    let fit = fit_scale(&ScaleInput {
        l: s.l_m,
        points: s.points.iter().map(|(x, h)| ScalePoint { x: *x, h_x: *h }).collect(),
    })?;
    let _ = writeln!(
        out,
        "\nscale factor: f = {:.2} px (truth {:.2}, error {:+.4} %), R² = {:.7}, e_rms = {:.3} px (injected {:.1} px, {:+.1} %)",
        fit.f_px,
        s.f_px,
        100.0 * (fit.f_px - s.f_px) / s.f_px,
        fit.r_squared,
        fit.e_rms_px,
        s.noise_px,
        100.0 * (fit.e_rms_px - s.noise_px) / s.noise_px
    );
    let _ = writeln!(
        out,
        "  the paper's R² = 0.9994 with e_rms = 3.06 px cannot both hold over x = 36-1258 mm: h_x then spans ~4500 px, so 3 px of error gives R² ~ 0.999995 (R² = 0.9994 needs e_rms ~ 33 px); and x = 1258 mm at L = 1355 mm images at h_x ~ 4700 px, outside a 3664 px wide sensor."
    );
    // Detection and the image path.
    let g = fx::ScorbotGeometry::paper_estimate();
    for scale in [0.25, 0.5] {
        let camera = fx::paper_camera(scale);
        let setup = SetupJson::new(RobotJson::from_arm(&arm), vec![camera_json(&camera, true)]);
        let mut session = ManipulatorSession::new(setup.setup()?);
        let (mut worst, mut sum, mut n, mut missing, mut wrong) = (0.0f64, 0.0, 0, 0, 0);
        let mut joint_sq = [0.0; 3];
        let mut solved = 0;
        let mut detect_s = 0.0;
        for which in [Example::One, Example::Two] {
            for k in (0..(fx::duration_s(which) * fx::FRAME_RATE_HZ) as u64).step_by(10) {
                let t = k as f64 / fx::FRAME_RATE_HZ;
                let Some((theta, gap)) = fx::commanded_joints(&g, which, t) else { continue };
                let view = fx::render(&camera, &g, &theta, gap, seed, k);
                let started = Instant::now();
                let (obs, _) = session.detect(&[(0, view.image.clone())])?;
                detect_s += started.elapsed().as_secs_f64();
                for (m, truth) in view.centres.iter().enumerate() {
                    let Some(truth) = truth else { continue };
                    match obs.iter().find(|o| o.marker == m) {
                        Some(o) => {
                            let e = (o.pixel[0] - truth.x).hypot(o.pixel[1] - truth.y);
                            if e > 3.0 {
                                wrong += 1;
                            } else {
                                worst = worst.max(e);
                                sum += e;
                                n += 1;
                            }
                        }
                        None => missing += 1,
                    }
                }
                let frame = session.images((t * 1e9) as i64, &[(0, view.image)])?;
                if let Some(est) = frame.theta {
                    solved += 1;
                    for j in 0..3 {
                        joint_sq[j] += (est[j] - theta[j]).powi(2);
                    }
                }
            }
        }
        let rms = |v: f64| (v / f64::from(solved.max(1))).sqrt().to_degrees();
        let res = camera.resolution();
        let _ = writeln!(
            out,
            "\ndetection at {}x{}: {n} stickers found, centroid error mean {:.3} px, worst {:.3} px; {missing} missed, {wrong} taken from a distractor; {:.0} ms per image",
            res.width,
            res.height,
            sum / f64::from(n.max(1)),
            worst,
            1e3 * detect_s / f64::from(solved.max(1))
        );
        let _ = writeln!(
            out,
            "  images -> joints: {solved} frames, RMSE theta1 {:.3}, theta2 {:.3}, theta3 {:.3} deg",
            rms(joint_sq[0]),
            rms(joint_sq[1]),
            rms(joint_sq[2])
        );
    }
    Ok(out)
}

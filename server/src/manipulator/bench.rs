//! `ispace manipulator bench`: every seed-002 figure on the fixtures, as a printable report
//! (kept out of the arm sessions the server runs).

use super::fixture::*;
use super::*;
use pose::manipulator::evaluate::{SequenceReport, TruthFrame, evaluate};
use pose::manipulator::identify::{identify, identify_errors_in_variables};
use pose::manipulator::scale::fit_scale;
use pose::manipulator::solve::projected_disc_centroid;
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

/// One rendered image sequence through the image path, and the same frames through the
/// marker-pixel path with the detector's own scatter (per camera and marker): per variable
/// the two RMSEs, the largest error in reported standard deviations, the ambiguous frames.
struct ImageRun {
    frames: usize,
    solved: usize,
    /// Per variable (theta1..theta5, gap): RMSE from images, from marker pixels over
    /// [`MARKER_DRAWS`] noise draws (rad, m).
    rmse: Vec<(f64, f64)>,
    /// The largest |error| / reported std (rescaled to the noisiest sticker's measured
    /// scatter) over the determined variables of the image frames.
    worst_z: f64,
    ambiguous: usize,
    /// Detected centroids against the stickers' projected discs' centroids at the true pose
    /// (what the solver predicts), per axis, pooled over the markers (px).
    scatter_px: f64,
    /// Stickers in view that the detector did not find (or took from a distractor).
    missed: usize,
}

/// The pixel noise the image runs are solved with (the image fixture's).
const IMAGE_PIXEL_SIGMA: f64 = 0.3;

/// Noise draws of the marker-pixel path per frame: its RMSE is then the expected one on those
/// frames, not one draw's.
const MARKER_DRAWS: u64 = 8;

/// Phases of a sparse run (starting frames): beyond a few, they add run time, not
/// information (a warm-started solve lands on the same optimum).
const MAX_PHASES: usize = 3;

/// One frame of an image run: its time, the truth, the rendered centres of the stickers the
/// detector found (per camera; the others `None`) and the image path's answer.
struct ImageFrame {
    timestamp_ns: i64,
    theta: [f64; 5],
    gap: f64,
    found: Vec<[Option<nalgebra::Point2<f64>>; 4]>,
    answer: JointsFrameJson,
}

/// Runs example `which` rendered in `cameras`, every `step`-th frame, from the first
/// [`MAX_PHASES`] phases in turn (a fresh session each, as a camera that starts at another
/// frame): each frame solved `step` frames after the one before it.
fn image_run(
    which: Example,
    cameras: &[ispace_core::Camera],
    step: usize,
    seed: u64,
) -> Result<ImageRun, ManipulatorError> {
    let g = fx::ScorbotGeometry::paper_estimate();
    let arm = scorbot();
    let step = step.max(1);
    let mut setup = SetupJson::new(
        RobotJson::from_arm(&arm),
        cameras.iter().enumerate().map(|(k, c)| camera_json(c, k == 0)).collect(),
    );
    // As the image fixture states it; the reported deviations are rescaled to the measured
    // scatter below (they are proportional to the pixel noise).
    setup.pixel_sigma = Some(IMAGE_PIXEL_SIGMA);
    let count = (fx::duration_s(which) * fx::FRAME_RATE_HZ + 1e-9).floor() as usize + 1;
    // Per (camera, marker, axis): the detector's squared error against the rendered
    // sticker's centroid, and the count.
    let markers_per_camera = arm.markers.len();
    let mut scatter = vec![[(0.0, 0usize); 2]; cameras.len() * markers_per_camera];
    let mut phases: Vec<Vec<ImageFrame>> = Vec::with_capacity(step);
    let mut missed = 0;
    for phase in 0..step.min(MAX_PHASES) {
        let mut images = ManipulatorSession::new(setup.setup()?);
        let mut frames = Vec::new();
        for k in (phase..count).step_by(step) {
            let t = k as f64 / fx::FRAME_RATE_HZ;
            let Some((theta, gap)) = fx::commanded_joints(&g, which, t) else { continue };
            let views: Vec<fx::RenderedArm> = cameras
                .iter()
                .enumerate()
                .map(|(c, camera)| fx::render(camera, &g, &theta, gap, seed + c as u64, k as u64))
                .collect();
            let timestamp_ns = (t * 1e9).round() as i64;
            let centres: Vec<_> = views.iter().map(|v| v.centres).collect();
            // What the solver predicts for a sticker (the projected disc's centroid), at the
            // true pose: the image path's error is the detected centroid's distance from it.
            let discs = fx::sticker_discs(&g, &theta, gap);
            let measurable: Vec<Vec<Option<nalgebra::Point2<f64>>>> = cameras
                .iter()
                .zip(&centres)
                .map(|(camera, seen)| {
                    discs
                        .iter()
                        .zip(seen)
                        .map(|((c, n), seen)| {
                            seen.and_then(|_| projected_disc_centroid(camera, c, n, fx::STICKER_RADIUS_M))
                        })
                        .collect()
                })
                .collect();
            let pairs: Vec<(usize, RgbImage)> = views.into_iter().map(|v| v.image).enumerate().collect();
            let (observations, notes) = images.detect(&pairs)?;
            let mut found = vec![[None; 4]; cameras.len()];
            for o in &observations {
                if let Some(Some(centroid)) = measurable.get(o.camera).and_then(|v| v.get(o.marker).copied()) {
                    let error = [o.pixel[0] - centroid.x, o.pixel[1] - centroid.y];
                    // A centroid taken from a distractor is the detector's failure, not scatter.
                    if error[0].hypot(error[1]) < 3.0
                        && let Some(cell) = scatter.get_mut(o.camera * markers_per_camera + o.marker)
                    {
                        for (axis, e) in cell.iter_mut().zip(error) {
                            axis.0 += e * e;
                            axis.1 += 1;
                        }
                        found[o.camera][o.marker] = centres[o.camera][o.marker];
                    }
                }
            }
            missed += centres.iter().flatten().flatten().count() - found.iter().flatten().flatten().count();
            let answer = images.centroids(timestamp_ns, &observations, notes);
            frames.push(ImageFrame { timestamp_ns, theta, gap, found, answer });
        }
        phases.push(frames);
    }
    let (total_sq, total_n) = scatter.iter().flatten().fold((0.0, 0), |(s, n), c| (s + c.0, n + c.1));
    let scatter_px = (total_sq / total_n.max(1) as f64).sqrt();
    // A marker the detector never measured gets the pooled figure.
    let marker_scatter: Vec<[f64; 2]> = scatter
        .iter()
        .map(|cell| cell.map(|(sq, n)| if n > 0 { (sq / n as f64).sqrt() } else { scatter_px }))
        .collect();
    // The reported deviations are for the stated pixel noise; the z-scores rescale them to
    // the noisiest sticker's measured scatter (the pooled figure would hold every sticker to
    // the best-measured ones).
    let noisiest_px = marker_scatter.iter().flatten().copied().fold(scatter_px, f64::max);
    let variables = arm.joint_count() + 1;
    let value = |f: &JointsFrameJson, v: usize| -> Option<f64> {
        let std = f.std.as_ref()?.get(v).copied().flatten()?;
        let x = if v + 1 == variables { f.gap? } else { *f.theta.as_ref()?.get(v)? };
        Some(x).filter(|_| std.is_finite())
    };
    // theta5 and the gap only where the gripper is open enough to show them (the report's
    // rule for every other table).
    let scored = |v: usize, gap: f64| v + 2 < variables || gap >= 0.02;
    let truth_of = |f: &ImageFrame, v: usize| if v + 1 == variables { f.gap } else { f.theta[v] };
    // The marker-pixel path on the same frames and stickers (those the detector found: one
    // lying on a poster of its own colour is not there to be measured): the rendered centres
    // with Gaussian noise of the detector's measured scatter on that marker in that camera
    // along that axis (a sticker on clutter is measured less well than one on a plain face,
    // and pooling would credit the marker path with the better one).
    let mut marker_sums = vec![(0.0, 0usize); variables];
    for draw in 0..MARKER_DRAWS {
        for frames in &phases {
            let mut markers = ManipulatorSession::new(setup.setup()?);
            for f in frames {
                let mut observations = Vec::new();
                let frame_key = (f.timestamp_ns as u64) ^ (draw << 48);
                for (camera, seen) in f.found.iter().enumerate() {
                    for (marker, centre) in seen.iter().enumerate() {
                        let Some(centre) = centre else { continue };
                        let (nu, nv) =
                            fixtures::noise::gaussian_pair(seed ^ 0x5eed, frame_key, camera as u64, marker as u64, 2);
                        let sigma = marker_scatter
                            .get(camera * markers_per_camera + marker)
                            .copied()
                            .unwrap_or([scatter_px; 2]);
                        let pixel = [centre.x + sigma[0] * f64::from(nu), centre.y + sigma[1] * f64::from(nv)];
                        observations.push(MarkerObservation { camera, marker, pixel, sigma_px: None });
                    }
                }
                let answer = markers.observations(f.timestamp_ns, &observations, Vec::new(), false);
                for (v, sum) in marker_sums.iter_mut().enumerate() {
                    if let Some(b) = value(&answer, v).filter(|_| scored(v, f.gap)) {
                        sum.0 += (b - truth_of(f, v)).powi(2);
                        sum.1 += 1;
                    }
                }
            }
        }
    }
    let mut image_sums = vec![(0.0, 0usize); variables];
    let mut worst_z = 0.0f64;
    for f in phases.iter().flatten() {
        for v in (0..variables).filter(|&v| scored(v, f.gap)) {
            let Some(a) = value(&f.answer, v) else { continue };
            let error = a - truth_of(f, v);
            image_sums[v].0 += error * error;
            image_sums[v].1 += 1;
            if let Some(Some(std)) = f.answer.std.as_ref().map(|s| s[v]) {
                let std = std * noisiest_px / IMAGE_PIXEL_SIGMA;
                worst_z = worst_z.max(error.abs() / std.max(1e-12));
            }
        }
    }
    let rms = |(sq, n): (f64, usize)| (sq / n.max(1) as f64).sqrt();
    Ok(ImageRun {
        frames: phases.iter().map(Vec::len).sum(),
        solved: phases.iter().flatten().filter(|f| f.answer.theta.is_some()).count(),
        rmse: image_sums.iter().zip(&marker_sums).map(|(&a, &b)| (rms(a), rms(b))).collect(),
        worst_z,
        ambiguous: phases.iter().flatten().filter(|f| f.answer.ambiguous == Some(true)).count(),
        scatter_px,
        missed,
    })
}

/// `ispace manipulator bench --images`: both examples rendered, sampled densely and sparsely, in
/// one camera and in two; the image path against the marker-pixel path at the detector's
/// scatter.
pub fn image_report(seed: u64) -> Result<String, ManipulatorError> {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "images -> joints against marker pixels with the detector's scatter per camera, marker and axis (RMSE deg, gap mm; ratio images / markers, the markers' RMSE over {MARKER_DRAWS} noise draws); the marker path gets the stickers the detector found (missed: in view, not found); every frame scored once, solved `step` frames after the one before; theta5 and the gap scored while the gap >= 20 mm; scatter: the detected centroids against the projected discs' centroids at the true pose (what the solver predicts)"
    );
    let _ = writeln!(
        out,
        "example cams step frames solved scatter missed |  theta1        theta2        theta3        theta4        theta5        gap          | worst z  ambiguous"
    );
    let one = [fx::paper_camera(0.25)];
    let two = [fx::paper_camera(0.25), fx::side_camera()];
    for (k, which) in [Example::One, Example::Two].into_iter().enumerate() {
        for (cameras, step) in [(&one[..], 1usize), (&one[..], 10), (&one[..], 17), (&two[..], 10)] {
            let started = Instant::now();
            let run = image_run(which, cameras, step, seed)?;
            let cells: Vec<String> = run
                .rmse
                .iter()
                .enumerate()
                .map(|(v, &(a, b))| {
                    let scale = if v + 1 == run.rmse.len() { 1e3 } else { 180.0 / std::f64::consts::PI };
                    format!("{:.3}/{:.3} {:.2}", a * scale, b * scale, a / b.max(1e-15))
                })
                .collect();
            let _ = writeln!(
                out,
                "{:>7} {:>4} {:>4} {:>6} {:>6} {:>5.3}px {:>6} | {} | {:>7.1}  {:>9}   ({:.1} s)",
                k + 1,
                cameras.len(),
                step,
                run.frames,
                run.solved,
                run.scatter_px,
                run.missed,
                cells.join("  "),
                run.worst_z,
                run.ambiguous,
                started.elapsed().as_secs_f64()
            );
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 26's figure on rendered images sampled sparsely (every 10th frame of example 1,
    /// 36 of example 2's, one camera): every joint, theta5 on the open-gripper frames and the
    /// gap within 1.2x of the marker-pixel path at the image path's own pixel error, every
    /// frame solved, none ambiguous, none more than 5 reported deviations off.
    #[test]
    fn images_reach_the_marker_pixels_accuracy() {
        for which in [Example::One, Example::Two] {
            let run = image_run(which, &[fx::paper_camera(0.25)], 10, 1).expect("image run");
            assert_eq!(run.solved, run.frames, "{which:?}: every frame solved");
            assert_eq!((run.ambiguous, run.missed), (0, 0), "{which:?}");
            assert!(run.worst_z < 5.0, "{which:?}: a frame {:.1} deviations off", run.worst_z);
            assert!(run.scatter_px < 0.05, "{which:?}: detector {:.3} px", run.scatter_px);
            for (v, &(images, markers)) in run.rmse.iter().enumerate() {
                assert!(
                    images <= 1.2 * markers,
                    "{which:?} variable {v}: {images:.2e} from images, {markers:.2e} from markers"
                );
            }
        }
    }
}

//! The manipulator solver (seed 002) against the fixtures' independent closed-form Scorbot:
//! kinematics, the paper's examples at 1 px against the Cramer-Rao bound, identification,
//! the scale factor and sticker detection.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::manipulator::{self as fx, Example};
use nalgebra::Point3;
use pose::manipulator::evaluate::{SequenceReport, TruthFrame, evaluate};
use pose::manipulator::{Joints, MarkerObservation, SolveParams, scorbot};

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

fn report(which: Example, cameras: Vec<ispace_core::Camera>, seed: u64) -> SequenceReport {
    let seq = fx::example(which, cameras, 1.0, seed);
    evaluate(&scorbot(), &seq.cameras, &truth_frames(&seq), &SolveParams::default(), 0.02)
}

#[test]
fn the_chain_reproduces_the_closed_form_markers() {
    let arm = scorbot();
    let g = fx::ScorbotGeometry::paper_estimate();
    for k in 0..50u64 {
        let t = |j: u64| ((k * 7 + j * 13) % 17) as f64 / 17.0 * 3.0 - 1.5;
        let theta = [t(0), t(1), t(2), t(3), t(4)];
        let gap = 0.001 * (k % 40) as f64;
        let frames = arm.link_frames(&theta);
        let closed = fx::marker_positions(&g, &theta, gap);
        for (m, closed) in closed.iter().enumerate() {
            let chain = arm.marker_position(&frames, m, gap).unwrap();
            assert!((chain - closed).norm() < 1e-12, "marker {m} at {theta:?}: {chain} vs {closed}");
        }
        let tool: Point3<f64> = frames.frames[5].translation.vector.into();
        assert!((tool - fx::tool_point(&g, &theta)).norm() < 1e-12);
    }
}

#[test]
fn cold_starts_find_poses_anywhere_in_the_workspace() {
    // Every pose of the identification set, noiseless, with no previous frame.
    let set = fx::identification_set(60, 5);
    let arm = scorbot();
    let cameras = [fx::paper_camera(1.0)];
    let mut ambiguous = 0;
    for (k, p) in set.poses.iter().enumerate() {
        let truth = Joints { theta_rad: p.theta.to_vec(), gap_m: p.gap };
        let px = pose::manipulator::solve::project_markers(&arm, &cameras, &truth);
        let obs = MarkerObservation::from_pixels(&px);
        let sol = pose::manipulator::solve(&arm, &cameras, &obs, None, &SolveParams::default()).unwrap();
        // Converged to the truth, up to a small fraction of each joint's standard deviation
        // (a poorly determined joint ends its flat valley slowly), or flagged ambiguous.
        for (j, (est, tru)) in sol.joints.theta_rad.iter().zip(&p.theta).enumerate() {
            let Some(std) = sol.std[j] else { continue };
            let tolerance = (0.05 * std).max(1e-5);
            assert!(
                (est - tru).abs() < tolerance || sol.ambiguous,
                "pose {k} theta{}: {est} vs {tru} (std {std}), chi2 {} consistent {}, {:?} vs {:?}",
                j + 1,
                sol.chi2,
                sol.consistent,
                sol.joints,
                p.theta
            );
        }
        ambiguous += usize::from(sol.ambiguous);
    }
    // From one camera some poses have a second pose that fits within the noise: flagged,
    // and few.
    println!("{ambiguous} of {} cold solves ambiguous", set.poses.len());
    assert!(ambiguous * 5 <= set.poses.len(), "{ambiguous} ambiguous");
}

#[test]
fn planned_paths_and_numeric_ik_match_the_closed_form() {
    use pose::manipulator::path::{Approach, ToolPath, ToolTarget, inverse_kinematics};
    let arm = scorbot();
    let g = fx::ScorbotGeometry::paper_estimate();
    let cm = |x: f64, y: f64, z: f64| Point3::new(x / 100.0, y / 100.0, z / 100.0);
    // Example 1's tool path through its waypoints, by the general 6x6 quintic.
    let path =
        ToolPath::new(&[(0.0, cm(6.0, 10.0, 6.0)), (8.0, cm(8.0, 13.0, 3.0)), (14.0, cm(9.0, 14.0, 3.0))]).unwrap();
    let mut start = vec![1.0, -1.9, 2.5, -1.4, 0.0];
    for k in 0..=40 {
        let t = f64::from(k) * 0.5;
        let (tool, _, _) = fx::command(Example::One, t);
        assert!((path.at(t) - tool).norm() < 1e-12, "path at {t} s");
        let target = ToolTarget { position: tool, approach: Approach::BelowHorizontal(-fx::TOOL_PITCH_RAD) };
        let theta = inverse_kinematics(&arm, &target, &start).unwrap();
        let closed = fx::inverse_kinematics(&g, &tool, fx::TOOL_PITCH_RAD).unwrap();
        for j in 0..4 {
            assert!((theta[j] - closed[j]).abs() < 1e-6, "{t} s joint {}: {} vs {}", j + 1, theta[j], closed[j]);
        }
        start = theta;
    }
}

#[test]
fn the_shipped_scorbot_description_is_the_built_in_one() {
    let text = include_str!("../../examples/manipulator/scorbot.json");
    let setup: pose::manipulator::format::SetupJson = serde_json::from_str(text).unwrap();
    let checked = setup.setup().unwrap();
    assert_eq!(checked.arm, scorbot());
    assert_eq!(checked.cameras.len(), 1);
}

#[test]
fn examples_reach_the_cramer_rao_bound() {
    for which in [Example::One, Example::Two] {
        let r = report(which, vec![fx::paper_camera(1.0)], 7);
        println!("{which:?}: {r:#?}");
        assert_eq!((r.failed, r.on_mirror, r.ambiguous), (0, 0, 0), "{which:?}");
        // The chi-square test at 99.9 % fails by chance in about 1 frame of 1000.
        assert!(r.inconsistent <= 2, "{which:?}: {} inconsistent frames", r.inconsistent);
        for v in &r.variables {
            let ratio = v.ratio.unwrap_or(f64::NAN);
            // 1.2 is the bench's figure over the whole sequence; a sequence has 113-151 frames,
            // so the RMSE of a single noise draw scatters by about 1/sqrt(2n) ~ 6 %.
            assert!(v.frames > 0 && ratio < 1.3, "{which:?} {}: RMSE / CRB = {ratio:.2}", v.name);
        }
    }
}

mod identification {
    use super::*;
    use pose::manipulator::format::{CameraJson, MarkersJson, RobotJson, SetupJson};
    use pose::manipulator::identify::{
        IdentifyJson, StaticPoseJson, identify, identify_errors_in_variables, scorbot_parameters,
    };
    use std::collections::BTreeMap;

    fn input(count: usize, seed: u64) -> (IdentifyJson, [f64; 8]) {
        let set = fx::identification_set(count, seed);
        let mut nominal = scorbot();
        let params = scorbot_parameters();
        let problem_arm = nominal.clone();
        for (p, v) in params.iter().zip(set.nominal.paper_order()) {
            pose::manipulator::identify::Parameter::parse(&problem_arm, p).unwrap().set(&mut nominal, v);
        }
        let poses = set
            .poses
            .iter()
            .map(|p| StaticPoseJson {
                theta: p.theta_reading.to_vec(),
                gap: p.gap_reading,
                markers: MarkersJson::Single(
                    fx::MARKERS
                        .iter()
                        .zip(&p.pixels)
                        .filter_map(|(n, px)| px.map(|px| ((*n).to_owned(), [px.x, px.y])))
                        .collect::<BTreeMap<_, _>>(),
                ),
            })
            .collect();
        let mut setup = SetupJson::new(
            RobotJson::from_arm(&nominal),
            vec![CameraJson::Simplified {
                f: 5067.32,
                l: fx::PAPER_L_M,
                resolution: [3664, 2748],
                principal_point: None,
            }],
        );
        setup.pixel_sigma = Some(set.pixel_sigma);
        let json = IdentifyJson {
            setup,
            joint_sigma_rad: Some(set.joint_sigma_rad),
            gap_sigma_m: Some(set.gap_sigma_m),
            parameters: params,
            poses,
        };
        (json, set.truth.paper_order())
    }

    #[test]
    fn ninety_poses_identify_every_parameter_within_a_millimetre() {
        let (json, truth) = input(90, 11);
        let problem = json.problem().unwrap();
        let plain = identify(&problem).unwrap();
        let eiv = identify_errors_in_variables(&problem).unwrap();
        let mut sq = [0.0, 0.0];
        for (k, t) in truth.iter().enumerate() {
            let (a, b) = (plain.parameters[k].estimate, eiv.parameters[k].estimate);
            println!(
                "{}: truth {:.2} mm, least squares {:.2}, errors-in-variables {:.2} (nominal {:.1})",
                plain.parameters[k].name,
                t * 1e3,
                a * 1e3,
                b * 1e3,
                plain.parameters[k].nominal * 1e3
            );
            assert!((a - t).abs() < 1e-3 && (b - t).abs() < 1e-3, "{}", plain.parameters[k].name);
            sq[0] += (a - t).powi(2);
            sq[1] += (b - t).powi(2);
        }
        assert!(
            sq[1] < sq[0],
            "errors-in-variables {:.3} mm RMS vs least squares {:.3}",
            (sq[1] / 8.0).sqrt() * 1e3,
            (sq[0] / 8.0).sqrt() * 1e3
        );
        // The readings' noise shows up in the plain fit's residual, not in the EIV's.
        assert!(plain.rms_px > eiv.rms_px, "{} vs {}", plain.rms_px, eiv.rms_px);
    }

    #[test]
    fn too_few_poses_and_unidentifiable_sets_are_refused() {
        let (mut json, _) = input(90, 11);
        json.poses.truncate(1);
        assert!(json.problem().is_err(), "8 equations for 8 parameters");
        let (mut json, _) = input(90, 11);
        // d5 and d6 together, with R not seen: only their sum acts on S.
        json.parameters.retain(|p| p.name == "d5" || p.name == "d6");
        json.parameters[0].targets = vec!["dh.5.d".into()];
        for pose in &mut json.poses {
            if let MarkersJson::Single(m) = &mut pose.markers {
                m.remove("R");
            }
        }
        let problem = json.problem().unwrap();
        for err in [identify(&problem).unwrap_err(), identify_errors_in_variables(&problem).unwrap_err()] {
            assert!(err.to_string().contains("do not determine"), "{err}");
        }
    }
}

mod scale_factor {
    use super::*;
    use pose::manipulator::scale::{ScaleInput, ScalePoint, fit_scale};

    #[test]
    fn thirty_points_give_f_within_a_tenth_of_a_percent() {
        let set = fx::scale_set(3);
        let fit = fit_scale(&ScaleInput {
            l: set.l_m,
            points: set.points.iter().map(|(x, h)| ScalePoint { x: *x, h_x: *h }).collect(),
        })
        .unwrap();
        assert!((fit.f_px - set.f_px).abs() / set.f_px < 1e-3, "{fit:?}");
        assert!((fit.e_rms_px - set.noise_px).abs() / set.noise_px < 0.25, "{fit:?}");
        // With the paper's x range, 3 px of noise cannot give R² = 0.9994: it gives 0.99999+.
        assert!(fit.r_squared > 0.99999, "{fit:?}");
    }
}

mod detection {
    use super::*;
    use pose::manipulator::detect::{default_thresholds, detect_markers};

    #[test]
    fn stickers_are_found_within_half_a_pixel_and_no_distractor_is_taken() {
        let camera = fx::paper_camera(0.5);
        let g = fx::ScorbotGeometry::paper_estimate();
        let names: Vec<String> = fx::MARKERS.iter().map(|s| (*s).to_owned()).collect();
        let r_px = camera.intrinsics().fu * fx::STICKER_RADIUS_M / fx::PAPER_L_M;
        let mut worst: f64 = 0.0;
        for (which, t) in [(Example::One, 2.0), (Example::One, 15.0), (Example::Two, 6.0)] {
            let (theta, gap) = fx::commanded_joints(&g, which, t).unwrap();
            let view = fx::render(&camera, &g, &theta, gap, 9, (t * 10.0) as u64);
            let found = detect_markers(&view.image, &default_thresholds(), &names, &[Some(r_px); 4]);
            for (m, name) in names.iter().enumerate() {
                let truth = view.centres[m].unwrap();
                let c = found[name].centre().unwrap_or_else(|| panic!("{which:?} {t} s, {name}: {:?}", found[name]));
                let e = (c[0] - truth.x).hypot(c[1] - truth.y);
                worst = worst.max(e);
            }
        }
        assert!(worst <= 0.5, "worst centroid error {worst:.2} px");
    }
}

/// Whatever the input, the parsers and the solver answer with a value or an error, never a
/// panic, and a returned pose is finite and within the joint limits.
mod never_panics {
    use super::*;
    use pose::manipulator::format::{ManipulatorJson, MarkersJson};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn arbitrary_marker_pixels(pixels in proptest::collection::vec((0usize..4, -5000.0f64..9000.0, -5000.0f64..9000.0), 0..8),
                                   start in proptest::option::of(proptest::collection::vec(-4.0f64..4.0, 6))) {
            let arm = scorbot();
            let cameras = [fx::paper_camera(0.25)];
            let observations: Vec<MarkerObservation> =
                pixels.iter().map(|(m, u, v)| MarkerObservation { camera: 0, marker: *m, pixel: [*u, *v], sigma_px: None }).collect();
            let start = start.map(|s| Joints { theta_rad: s[..5].to_vec(), gap_m: s[5] });
            if let Ok(sol) = pose::manipulator::solve(&arm, &cameras, &observations, start.as_ref(), &SolveParams::default()) {
                let (lo, hi) = arm.bounds();
                let mut x = sol.joints.theta_rad.clone();
                x.push(sol.joints.gap_m);
                for (v, value) in x.iter().enumerate() {
                    prop_assert!(value.is_finite());
                    // A held (undetermined) variable keeps the start, which may lie anywhere.
                    if sol.std[v].is_some() {
                        prop_assert!(*value >= lo[v] - 1e-9 && *value <= hi[v] + 1e-9, "variable {v} = {value}");
                    }
                }
                prop_assert!(sol.residual_rms_px.is_finite());
            }
        }

        #[test]
        fn arbitrary_json_documents(text in "\\PC{0,200}") {
            let _ = serde_json::from_str::<ManipulatorJson>(&text).map(|m| m.setup.setup());
            let _ = serde_json::from_str::<MarkersJson>(&text);
        }

        #[test]
        fn mutated_descriptions(row in 0usize..5, value in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -1e6f64..1e6]) {
            let mut json = serde_json::to_value(pose::manipulator::format::RobotJson::from_arm(&scorbot())).unwrap();
            json["dh"][row]["a"] = serde_json::json!(value);
            json["dh"][row]["limits"] = serde_json::json!([value, 0.5]);
            if let Ok(robot) = serde_json::from_value::<pose::manipulator::format::RobotJson>(json) {
                let _ = robot.to_arm(nalgebra::Isometry3::identity());
            }
        }
    }
}

/// Example 1 sampled sparsely (every 5th to 20th frame: a slow camera, a dropped stream):
/// the gripper closes and opens again between samples. theta_5 is undetermined while it is
/// closed; its held value must not be the start of the next solve as if it were an
/// estimate, or the first open frames stay at it. Solved as the session solves (the held
/// variables re-acquired from spread starts), every determined theta_5 lies within 5
/// standard deviations of the truth, or the frame says it is ambiguous; the plain warm start
/// fails that on some of these samplings.
#[test]
fn theta_5_is_reacquired_when_the_gripper_opens_between_sparse_frames() {
    use pose::manipulator::solve::{solve, solve_reacquiring};
    let arm = scorbot();
    let params = SolveParams::default();
    let (mut reopened, mut wrong_before) = (0, 0);
    for which in [Example::One, Example::Two] {
        let seq = fx::example(which, vec![fx::paper_camera(1.0)], 1.0, 1);
        for step in 5..=20 {
            let frames: Vec<TruthFrame> = truth_frames(&seq).into_iter().step_by(step).collect();
            let mut reacquiring: (Option<Joints>, Vec<bool>) = (None, Vec::new());
            let mut plain: Option<Joints> = None;
            let mut was_undetermined = false;
            for frame in &frames {
                let (start, held) = (reacquiring.0.as_ref(), &reacquiring.1);
                let sol = solve_reacquiring(&arm, &seq.cameras, &frame.observations, start, held, &params).unwrap();
                let old = solve(&arm, &seq.cameras, &frame.observations, plain.as_ref(), &params).unwrap();
                let truth = frame.truth.theta_rad[4];
                let off = |a: f64| {
                    ((a - truth + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI)
                        .abs()
                };
                if let Some(std) = sol.std[4] {
                    if was_undetermined {
                        reopened += 1;
                        wrong_before += usize::from(old.std[4].is_some_and(|s| off(old.joints.theta_rad[4]) > 5.0 * s));
                    }
                    assert!(
                        off(sol.joints.theta_rad[4]) <= 5.0 * std || sol.ambiguous,
                        "{which:?} every {step}th frame, t={} ns: theta_5 {:.1} deg, truth {:.1} deg, std {:.2} deg",
                        frame.timestamp_ns,
                        sol.joints.theta_rad[4].to_degrees(),
                        truth.to_degrees(),
                        std.to_degrees()
                    );
                }
                was_undetermined = sol.std[4].is_none();
                reacquiring = (Some(sol.joints.clone()), sol.std.iter().map(Option::is_none).collect());
                plain = Some(old.joints);
            }
        }
    }
    eprintln!("{reopened} re-opened frames; the plain warm start was more than 5 sigma off on {wrong_before}");
    assert!(reopened >= 16, "the samplings have frames where the gripper opens again");
}

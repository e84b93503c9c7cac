//! `ispace onboard` on seed 000's experiments written by `ispace fixture`, and its errors.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

mod common;

use ispace::onboard::{OnboardInputJson, PosesJson};
use std::path::Path;
use std::process::{Command, Output};

fn ispace(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ispace")).args(args).output().unwrap()
}

fn read<T: serde::de::DeserializeOwned>(path: &Path) -> T {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Writes onboard experiment `n` with `ispace fixture` into `dir/expN` and returns the folder.
fn write_experiment(dir: &Path, n: u32) -> std::path::PathBuf {
    let exp = dir.join(format!("exp{n}"));
    let scene = format!("onboard-exp{n}");
    let out = ispace(&["fixture".as_ref(), exp.as_os_str(), "--scene".as_ref(), scene.as_ref()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    exp
}

/// Mean distance (m) between the positions of two pose files.
fn mean_position_error(estimated: &Path, truth: &Path) -> f64 {
    let (estimated, truth): (PosesJson, PosesJson) = (read(estimated), read(truth));
    assert_eq!(estimated.poses.len(), truth.poses.len());
    estimated
        .poses
        .iter()
        .zip(&truth.poses)
        .map(|(e, t)| (0..3).map(|i| (e.position[i] - t.position[i]).powi(2)).sum::<f64>().sqrt())
        .sum::<f64>()
        / truth.poses.len() as f64
}

#[test]
fn tracks_experiment_1_to_the_papers_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), 1);
    let poses = dir.path().join("poses.json");
    let out = ispace(&["onboard".as_ref(), exp.join("input.json").as_os_str(), "--out".as_ref(), poses.as_os_str()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mean = mean_position_error(&poses, &exp.join("truth.json"));
    assert!(mean <= 0.002, "mean position error {mean} m");
}

#[test]
fn the_papers_filter_runs_as_a_method() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), 1);
    let poses = dir.path().join("furtak.json");
    let out = ispace(&[
        "onboard".as_ref(),
        exp.join("input.json").as_os_str(),
        "--method".as_ref(),
        "furtak".as_ref(),
        "--out".as_ref(),
        poses.as_os_str(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mean = mean_position_error(&poses, &exp.join("truth.json"));
    // The paper reports about 2 mm on this experiment; this reproduction gives 3.3 mm.
    assert!(mean <= 0.005, "mean position error {mean} m");
}

#[test]
fn bad_inputs_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), 2);
    let mut input: OnboardInputJson = read(&exp.join("input.json"));
    input.steps[4].observations[0].landmark = "nowhere".into();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, serde_json::to_vec(&input).unwrap()).unwrap();
    let out = ispace(&["onboard".as_ref(), bad.as_os_str(), "--out".as_ref(), dir.path().join("p.json").as_os_str()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("step 4") && stderr.contains("nowhere"), "{stderr}");
    assert!(!dir.path().join("p.json").exists());

    let mut input: OnboardInputJson = read(&exp.join("input.json"));
    input.steps[0].observations.truncate(4);
    std::fs::write(&bad, serde_json::to_vec(&input).unwrap()).unwrap();
    let out = ispace(&["onboard".as_ref(), bad.as_os_str()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 6"), "{}", String::from_utf8_lossy(&out.stderr));

    std::fs::write(&bad, "{\"camera\": 3}").unwrap();
    let out = ispace(&["onboard".as_ref(), bad.as_os_str()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an onboard input file"));

    // An exporter's extra field on every step: one warning, or refused with --strict.
    let mut input: serde_json::Value = read(&exp.join("input.json"));
    for step in input["steps"].as_array_mut().unwrap() {
        step["exposure_us"] = serde_json::json!(800);
    }
    std::fs::write(&bad, input.to_string()).unwrap();
    let poses = dir.path().join("lenient.json");
    let out = ispace(&["onboard".as_ref(), bad.as_os_str(), "--out".as_ref(), poses.as_os_str()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && poses.exists(), "{stderr}");
    assert_eq!(
        stderr.matches("unknown field `exposure_us` ignored (at steps.0.exposure_us and").count(),
        1,
        "{stderr}"
    );
    let out = ispace(&["onboard".as_ref(), "--strict".as_ref(), bad.as_os_str()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("steps.0.exposure_us"));
}

#[test]
fn onboard_bench_prints_every_experiment_and_method() {
    let out = ispace(&["onboard-bench".as_ref()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    for exp in ["exp1", "exp2", "exp3"] {
        for method in ["ekf ", "ekf --causal", "furtak", "batch optimum"] {
            assert!(table.lines().any(|l| l.starts_with(exp) && l.contains(method)), "{exp} {method}:\n{table}");
        }
    }
}

/// The sweep's cells on a small grid: the smoothed EKF, learning its noise levels, within
/// 1.15x of the batch optimum that is given the true ones (1.05x where odometry is exact),
/// and the estimated levels within 25 % of the truth wherever the data determine them.
#[test]
fn the_sweep_cells_reach_the_batch_optimum_with_learnt_noise() {
    use fixtures::onboard::Experiment;
    for (which, pixel, odometry) in [
        (Experiment::Accurate, 1.0, 1.5e-3),
        (Experiment::Sparse, 0.5, 0.0),
        (Experiment::DistortedOdometry, 2.0, 5e-3),
    ] {
        let cell = ispace::onboard::sweep_cell(which, pixel, odometry, &[1]).unwrap();
        let bound = if odometry == 0.0 { 1.05 } else { 1.15 };
        println!(
            "{which:?} px {pixel} odometry {odometry}: EKF {:.3} mm {:.3} mrad, batch {:.3} mm {:.3} mrad",
            cell.ekf_m * 1e3,
            cell.ekf_rad * 1e3,
            cell.batch_m * 1e3,
            cell.batch_rad * 1e3
        );
        assert!(cell.ekf_m <= bound * cell.batch_m && cell.ekf_rad <= bound * cell.batch_rad, "{which:?}: {cell:?}");
        let estimate = &cell.estimates[0];
        for (name, e, truth) in [
            ("pixel", estimate.pixel_sigma_px, pixel),
            ("translation", estimate.odometry_sigma_m, odometry),
            ("rotation", estimate.odometry_sigma_rad, odometry),
        ] {
            if e.determined {
                assert!((e.value - truth).abs() <= 0.25 * truth, "{which:?} {name}: {e:?}, truth {truth}");
            } else {
                // Undetermined only where the truth gives nothing to find: exact odometry.
                assert!(truth == 0.0 && e.value < 1e-3, "{which:?} {name}: {e:?}, truth {truth}");
            }
        }
    }
}

/// An onboard robot through the server: its map put, its steps posted one by one and
/// answered with the causal filter's poses (as `ispace onboard --causal` gives them), listed
/// in /robots as `kind: onboard`; bad steps are 4xx and change nothing.
#[test]
fn onboard_robots_are_tracked_by_the_server() {
    use fixtures::onboard::{Experiment, experiment, with_odometry_noise};
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("recorded");
    let mut server = common::Server::start(&dir.path().join("data"), &["--record", record.to_str().unwrap()]);
    let client = server.client(None);
    let scenario = with_odometry_noise(&experiment(Experiment::Accurate, 2), 2, 1e-3, 1e-3);
    let (input, _) = ispace::onboard::scenario_json(&scenario);
    let (camera, steps) = ispace::onboard::scenario_steps(&scenario);
    let expected = pose::onboard::track_ekf(&camera, &steps, &pose::onboard::EkfParams::default()).unwrap();
    let setup = serde_json::json!({"camera": input.camera, "landmarks": input.landmarks, "colour": "red"});
    let answer = client.put_json("/onboard/scout", &setup).unwrap();
    assert_eq!(answer["landmarks"], input.landmarks.len());
    assert!(answer["warnings"][0].as_str().unwrap().contains("colour"), "{answer}");
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    let post = |path: &str, body: &str| -> (u16, serde_json::Value) {
        let response = agent
            .post(&format!("{}/api/v1{path}", server.url))
            .header("Content-Type", "application/json")
            .send(body)
            .unwrap();
        let status = response.status().as_u16();
        (status, serde_json::from_str(&response.into_body().read_to_string().unwrap()).unwrap())
    };
    for (k, (step, truth)) in input.steps.iter().zip(&expected).enumerate() {
        let (status, pose) = post("/onboard/scout/steps", &serde_json::to_string(step).unwrap());
        assert_eq!(status, 200, "step {k}: {pose}");
        let c = truth.world_from_camera.translation.vector;
        for (i, v) in [c.x, c.y, c.z].iter().enumerate() {
            assert!((pose["position"][i].as_f64().unwrap() - v).abs() < 1e-9, "step {k}: {pose} against {c:?}");
        }
        assert_eq!(pose["kind"], "onboard");
        if k == 5 {
            // Bad steps: 4xx, and the next good step is as if they had not come.
            let mut unknown = step.clone();
            unknown.timestamp_ns += 1;
            unknown.observations[0].landmark = "nowhere".into();
            let (status, problem) = post("/onboard/scout/steps", &serde_json::to_string(&unknown).unwrap());
            assert!(status == 422 && problem["detail"].as_str().unwrap().contains("nowhere"), "{problem}");
            let nan = format!(
                "{{\"timestamp_ns\": {}, \"odometry\": null, \"observations\": [{{\"landmark\": \"L1\", \"pixel\": [NaN, 3]}}]}}",
                step.timestamp_ns + 1
            );
            assert_eq!(post("/onboard/scout/steps", &nan).0, 400);
            let huge = nan.replace("NaN", "1e999");
            assert_eq!(post("/onboard/scout/steps", &huge).0, 400);
            let (status, problem) = post("/onboard/scout/steps", &serde_json::to_string(step).unwrap());
            assert!(status == 422 && problem["detail"].as_str().unwrap().contains("not after"), "{problem}");
            assert_eq!(post("/onboard/nobody/steps", &serde_json::to_string(step).unwrap()).0, 404);
        }
    }
    let listed = client.get("/onboard").unwrap();
    assert_eq!(listed[0]["steps"], input.steps.len(), "{listed}");
    let robots = client.get("/robots").unwrap();
    let entry =
        robots.as_array().unwrap().iter().find(|r| r["kind"] == "onboard").expect("an onboard robot in /robots");
    assert_eq!(entry["id"], "scout");
    assert!(entry["yaw_sigma"].as_f64().unwrap() < 0.01, "{entry}");
    let since = input.steps[30].timestamp_ns;
    let poses = client.get(&format!("/onboard/scout/poses?since={since}")).unwrap();
    assert_eq!(poses.as_array().unwrap().len(), input.steps.len() - 31);
    // Its heading is the optical axis's on the floor: against the truth's.
    let truth = scenario.truth.last().unwrap().rotation.matrix().column(2).into_owned();
    let yaw = poses.as_array().unwrap().last().unwrap()["yaw"].as_f64().unwrap();
    assert!((yaw - truth.y.atan2(truth.x)).abs() < 0.01, "{yaw}");
    // The server keeps at most 64 onboard robots: a 65th is refused, a known one put again.
    for n in 1..64 {
        client.put_json(&format!("/onboard/extra{n}"), &setup).unwrap();
    }
    let refused = client.put_json("/onboard/one-too-many", &setup).unwrap_err().to_string();
    assert!(refused.contains("at most 64"), "{refused}");
    client.put_json("/onboard/extra1", &setup).unwrap();
    // DELETE forgets one (its map too), which makes room; a second DELETE is a 404.
    let delete = |path: &str| {
        let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
        agent.delete(&format!("{}/api/v1{path}", server.url)).call().unwrap().status().as_u16()
    };
    assert_eq!(delete("/onboard/extra2"), 204);
    assert_eq!(delete("/onboard/extra2"), 404);
    let missing = client.get("/onboard/extra2/poses").unwrap_err().to_string();
    assert!(missing.contains("no onboard robot"), "{missing}");
    client.put_json("/onboard/one-more", &setup).unwrap();
    // `--record`: every pose on the robot's Foxglove channel, the last one the API's.
    assert!(server.interrupt().success());
    let files: Vec<_> = std::fs::read_dir(&record).unwrap().map(|e| e.unwrap().path()).collect();
    let bytes = std::fs::read(&files[0]).unwrap();
    let mut last = None;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == "/onboard/scout/pose" {
            assert_eq!(message.channel.schema.as_ref().unwrap().name, "foxglove.PoseInFrame");
            last = Some(message.data.into_owned());
        }
    }
    use prost::Message as _;
    let pose = foxglove::messages::PoseInFrame::decode(last.expect("onboard poses recorded").as_slice()).unwrap();
    let position = pose.pose.unwrap().position.unwrap();
    let latest = &poses.as_array().unwrap().last().unwrap()["position"];
    assert!((position.x - latest[0].as_f64().unwrap()).abs() < 1e-12, "{position:?} against {latest}");
}

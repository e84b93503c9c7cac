//! `ispace calibrate`: a fixed camera's pose from landmarks, written into its sensor.yaml.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{Preset, Scene, SceneConfig};
use formats::sensor_yaml::{self, SensorConfig};
use ispace_core::Camera;
use nalgebra::{IsometryMatrix3, Point3, Translation3};
use std::process::Command;

fn run(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ispace")).arg("calibrate").args(args).output().unwrap()
}

/// Landmarks JSON of a camera's true projections, with a deterministic +-0.3 px offset.
fn landmarks_json(camera: &Camera, count: usize) -> String {
    let points: Vec<String> = (0..count)
        .map(|k| {
            let t = k as f64;
            let world = Point3::new(1.2 * (1.7 * t).sin(), 1.2 * (2.3 * t + 0.5).cos(), 0.1 + 0.12 * t);
            let pixel = camera.project(&world).unwrap();
            let offset = 0.3 * if k % 2 == 0 { 1.0 } else { -1.0 };
            format!(
                r#"{{"name": "L{k}", "world": [{}, {}, {}], "pixel": [{}, {}]}}"#,
                world.x,
                world.y,
                world.z,
                pixel.x + offset,
                pixel.y - offset
            )
        })
        .collect();
    format!(r#"{{"landmarks": [{}]}}"#, points.join(", "))
}

#[test]
fn calibrates_a_fixture_camera_from_a_wrong_starting_file() {
    let scene = Scene::preset(Preset::Single, &SceneConfig::default()).unwrap();
    let truth = scene.cameras.cameras()[1].clone();
    let dir = tempfile::tempdir().unwrap();
    // The input file carries the right intrinsics but a pose 30 cm and some degrees off.
    let wrong = IsometryMatrix3::from_parts(
        Translation3::from(truth.world_from_camera().translation.vector + nalgebra::Vector3::new(0.3, -0.2, 0.1)),
        nalgebra::Rotation3::new(nalgebra::Vector3::new(0.05, 0.02, -0.04)) * truth.world_from_camera().rotation,
    );
    let input = SensorConfig {
        camera: Camera::new(*truth.intrinsics(), *truth.distortion(), truth.resolution(), wrong).unwrap(),
        rate_hz: Some(15.0),
        comment: Some("cam1".into()),
        masks: false,
        ignored_keys: Vec::new(),
    };
    let yaml = dir.path().join("sensor.yaml");
    sensor_yaml::write(&yaml, &input).unwrap();
    let json = dir.path().join("landmarks.json");
    std::fs::write(&json, landmarks_json(&truth, 12)).unwrap();
    let out = dir.path().join("calibrated.yaml");
    let output = run(&[json.as_os_str(), "--camera".as_ref(), yaml.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    assert!(String::from_utf8_lossy(&output.stdout).contains("RMS reprojection error"));
    let calibrated = sensor_yaml::read(&out).unwrap();
    let error = (calibrated.camera.centre_in_world() - truth.centre_in_world()).norm();
    assert!(error < 0.005, "camera centre off by {error} m");
    assert_eq!(calibrated.camera.intrinsics(), truth.intrinsics());
    assert_eq!(calibrated.rate_hz, Some(15.0));
}

/// A sensor.yaml written by another tool (Kalibr's `camera_name`, a `timeshift_cam_imu`)
/// loads with one warning per key it does not know; `--strict` refuses it, naming them.
#[test]
fn unknown_sensor_keys_are_warned_about_or_refused() {
    let scene = Scene::preset(Preset::Single, &SceneConfig::default()).unwrap();
    let truth = scene.cameras.cameras()[0].clone();
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("sensor.yaml");
    let config =
        SensorConfig { camera: truth.clone(), rate_hz: None, comment: None, masks: false, ignored_keys: Vec::new() };
    let text = format!("{}camera_name: left\ntimeshift_cam_imu: 0.002\n", sensor_yaml::to_string(&config));
    std::fs::write(&yaml, text).unwrap();
    let json = dir.path().join("landmarks.json");
    std::fs::write(&json, landmarks_json(&truth, 12)).unwrap();
    let out = dir.path().join("calibrated.yaml");
    let args = [json.as_os_str(), "--camera".as_ref(), yaml.as_os_str(), "--out".as_ref(), out.as_os_str()];
    let output = run(&args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    for key in ["camera_name", "timeshift_cam_imu"] {
        assert_eq!(stderr.matches(&format!("unknown key `{key}` ignored")).count(), 1, "{stderr}");
    }
    // What is written is the format's own keys only.
    assert!(sensor_yaml::read(&out).unwrap().ignored_keys.is_empty());
    std::fs::remove_file(&out).unwrap();
    let strict =
        Command::new(env!("CARGO_BIN_EXE_ispace")).args(["--strict", "calibrate"]).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&strict.stderr);
    assert!(!strict.status.success() && stderr.contains("camera_name") && stderr.contains("strict"), "{stderr}");
    assert!(!out.exists(), "nothing written when refused");
}

#[test]
fn bad_landmark_files_are_errors_naming_the_file() {
    let scene = Scene::preset(Preset::Single, &SceneConfig::default()).unwrap();
    let truth = scene.cameras.cameras()[0].clone();
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("sensor.yaml");
    sensor_yaml::write(
        &yaml,
        &SensorConfig { camera: truth.clone(), rate_hz: None, comment: None, masks: false, ignored_keys: Vec::new() },
    )
    .unwrap();
    let out = dir.path().join("out.yaml");
    let json = dir.path().join("few.json");
    std::fs::write(&json, landmarks_json(&truth, 5)).unwrap();
    let output = run(&[json.as_os_str(), "--camera".as_ref(), yaml.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("at least 6") && stderr.contains("few.json"), "{stderr}");
    assert!(!out.exists(), "nothing written on error");
    std::fs::write(&json, "{\"landmarks\": [").unwrap();
    let output = run(&[json.as_os_str(), "--camera".as_ref(), yaml.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert!(String::from_utf8_lossy(&output.stderr).contains("not a landmarks file"));
}

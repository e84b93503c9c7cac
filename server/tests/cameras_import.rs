//! `ispace cameras import`: a fixture's cameras written as Kalibr, OpenCV, ROS and EuRoC
//! files, imported and placed in the world (by landmarks, by a given pose, by T_BS), and the
//! resulting cameras checked against the fixture's own to 1e-6 px; the array then served by
//! a real `ispace serve`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

mod common;

use fixtures::{Preset, Scene, SceneConfig};
use ispace_core::Camera;
use nalgebra::{Point2, Point3, UnitQuaternion};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ispace")).args(["cameras", "import"]).args(args).output().unwrap()
}

fn ok(output: &Output) -> String {
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn failure(output: &Output) -> String {
    assert!(!output.status.success(), "expected a failure: {}", String::from_utf8_lossy(&output.stdout));
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn scene() -> Scene {
    Scene::preset(Preset::Single, &SceneConfig::default()).unwrap()
}

fn list(values: &[f64]) -> String {
    values.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(", ")
}

/// The cameras as a Kalibr camchain: each one's `T_cn_cnm1` from the fixture's poses.
fn kalibr(cameras: &[&Camera]) -> String {
    let mut text = String::new();
    for (n, camera) in cameras.iter().enumerate() {
        text.push_str(&format!("cam{n}:\n"));
        if n > 0 {
            let t = (camera.camera_from_world() * cameras[n - 1].world_from_camera()).to_homogeneous();
            text.push_str("  T_cn_cnm1:\n");
            for r in 0..4 {
                text.push_str(&format!("  - [{}]\n", list(&[t[(r, 0)], t[(r, 1)], t[(r, 2)], t[(r, 3)]])));
            }
        }
        let (k, d, res) = (camera.intrinsics(), camera.distortion(), camera.resolution());
        assert_eq!(d.k3, 0.0, "Kalibr's radtan has no k3");
        text.push_str(&format!(
            "  cam_overlaps: []\n  camera_model: pinhole\n  distortion_coeffs: [{}]\n  distortion_model: radtan\n  intrinsics: [{}]\n  resolution: [{}, {}]\n  rostopic: /cam{n}/image_raw\n",
            list(&[d.k1, d.k2, d.p1, d.p2]),
            list(&[k.fu, k.fv, k.cu, k.cv]),
            res.width,
            res.height
        ));
    }
    text
}

fn opencv(camera: &Camera) -> String {
    let (k, d, res) = (camera.intrinsics(), camera.distortion(), camera.resolution());
    format!(
        "%YAML:1.0\n---\ncalibration_time: \"Thu 24 Dec 2026\"\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {:e}, 0., {:e}, 0., {:e}, {:e}, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ {:e}, {:e}, {:e}, {:e}, {:e} ]\n",
        res.width, res.height, k.fu, k.cu, k.fv, k.cv, d.k1, d.k2, d.p1, d.p2, d.k3
    )
}

fn ros(camera: &Camera) -> String {
    let (k, d, res) = (camera.intrinsics(), camera.distortion(), camera.resolution());
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{:?}, 0, {:?}, 0, {:?}, {:?}, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [{:?}, 0, {:?}, 0, 0, {:?}, {:?}, 0, 0, 0, 1, 0]\n",
        res.width,
        res.height,
        k.fu,
        k.cu,
        k.fv,
        k.cv,
        list(&[d.k1, d.k2, d.p1, d.p2, d.k3]),
        k.fu,
        k.cu,
        k.fv,
        k.cv
    )
}

/// Landmarks on the floor and on stands in the room, each listed for every camera among
/// `cameras` that sees it, at its true pixel.
fn landmarks(cameras: &[(&str, &Camera)]) -> String {
    noisy_landmarks(cameras, 0.0)
}

/// [`landmarks`] with each pixel moved by a deterministic +-`offset_px` in both axes.
fn noisy_landmarks(cameras: &[(&str, &Camera)], offset_px: f64) -> String {
    let mut items = Vec::new();
    for k in 0..14 {
        let t = f64::from(k);
        let world = Point3::new(
            1.3 * (1.7 * t).sin(),
            1.3 * (2.3 * t + 0.5).cos(),
            if k % 3 == 0 { 0.0 } else { 0.15 + 0.09 * t },
        );
        for (id, camera) in cameras {
            let Some(pixel) = camera.project(&world).filter(|p| camera.contains(p)) else { continue };
            let sign = if (k + items.len() as i32) % 2 == 0 { 1.0 } else { -1.0 };
            let pixel = Point2::new(pixel.x + sign * offset_px, pixel.y - sign * offset_px * 0.7);
            items.push(format!(
                r#"{{"name": "L{k}", "world": [{:?}, {:?}, {:?}], "pixel": [{:?}, {:?}], "camera": "{id}"}}"#,
                world.x, world.y, world.z, pixel.x, pixel.y
            ));
        }
    }
    format!(r#"{{"landmarks": [{}]}}"#, items.join(",\n"))
}

/// Largest pixel difference between two cameras over points spread in the room.
fn max_difference_px(a: &Camera, b: &Camera) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..9 {
        for j in 0..9 {
            for z in [0.0, 0.4, 1.0] {
                let p = Point3::new(-1.6 + 0.4 * f64::from(i), -1.6 + 0.4 * f64::from(j), z);
                if let (Some(pa), Some(pb)) = (a.project(&p), b.project(&p)) {
                    worst = worst.max((pa - pb).norm());
                }
            }
        }
    }
    worst
}

fn imported(path: &Path) -> Vec<(String, Camera)> {
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    json["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let id = c["id"].as_str().unwrap().to_owned();
            let config = formats::sensor_yaml::parse(&c.to_string(), Path::new(&id)).unwrap();
            (id, config.camera)
        })
        .collect()
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A Kalibr rig placed by landmarks that only some of its cameras see: every camera lands
/// on the fixture's, the report gives each one's RMS and floor point, the sensor.yaml
/// folders hold the same cameras, and a real server takes the array.
#[test]
fn a_kalibr_rig_placed_by_landmarks() {
    let scene = scene();
    let truth: Vec<&Camera> = scene.cameras.cameras().iter().collect();
    let dir = tempfile::tempdir().unwrap();
    let camchain = write(dir.path(), "camchain.yaml", &kalibr(&truth));
    // Landmarks seen by cam0 and cam2 only: cam1 and cam3 are placed by the chain.
    let lm = write(dir.path(), "landmarks.json", &landmarks(&[("cam0", truth[0]), ("cam2", truth[2])]));
    let out = dir.path().join("cameras.json");
    let asl = dir.path().join("asl");
    let stdout = ok(&run(&[
        camchain.to_str().unwrap(),
        "--landmarks",
        lm.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--asl",
        asl.to_str().unwrap(),
    ]));
    println!("{stdout}");
    let cameras = imported(&out);
    assert_eq!(cameras.len(), truth.len());
    for ((id, camera), truth) in cameras.iter().zip(&truth) {
        let error = max_difference_px(camera, truth);
        assert!(error < 1e-6, "{id}: {error:e} px from the fixture's camera");
        let yaml = formats::sensor_yaml::read(&asl.join(id).join("sensor.yaml")).unwrap();
        assert_eq!(&yaml.camera, camera, "{id}: the sensor.yaml and the JSON agree");
        let line = stdout.lines().find(|l| l.starts_with(&format!("{id}:"))).expect(&stdout);
        assert!(line.contains("placed by landmarks") && line.contains("2 cameras (cam0, cam2)"), "{line}");
        let floor = ispace::import::floor_point(truth).unwrap();
        assert!(line.contains(&format!("meets the floor at ({:.3}, {:.3}) m", floor[0], floor[1])), "{line}");
        if id == "cam0" || id == "cam2" {
            assert!(line.contains("RMS 0.000 px"), "{line}");
        } else {
            assert!(line.contains("no landmarks"), "{line}");
        }
    }

    // Landmark pixels 0.3 px off: the rig lands within millimetres, the cameras the chain
    // places included.
    let noisy = write(dir.path(), "noisy.json", &noisy_landmarks(&[("cam0", truth[0]), ("cam2", truth[2])], 0.3));
    let stdout =
        ok(&run(&[camchain.to_str().unwrap(), "--landmarks", noisy.to_str().unwrap(), "--out", out.to_str().unwrap()]));
    for ((id, camera), truth) in imported(&out).iter().zip(&truth) {
        let centre_mm = (camera.centre_in_world() - truth.centre_in_world()).norm() * 1e3;
        let px = max_difference_px(camera, truth);
        println!(
            "{id}: centre {centre_mm:.2} mm, reprojection {px:.3} px from the fixture's camera (0.3 px landmark noise)"
        );
        assert!(centre_mm < 5.0 && px < 0.5, "{id}: {centre_mm} mm, {px} px\n{stdout}");
    }

    let server = common::Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let body: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let answer = client.put_json("/cameras", &body).unwrap();
    assert!(answer.get("warnings").is_none(), "{answer}");
    assert_eq!(client.get("/cameras").unwrap()["cameras"].as_array().unwrap().len(), truth.len());
}

/// Single-camera OpenCV and ROS files named with --id and placed by given poses (one of
/// them a quaternion rounded to 6 digits, as people type them).
#[test]
fn opencv_and_ros_files_with_given_poses() {
    let scene = scene();
    let truth = scene.cameras.cameras();
    let dir = tempfile::tempdir().unwrap();
    let a = write(dir.path(), "left.yml", &opencv(&truth[1]));
    let b = write(dir.path(), "right.yaml", &ros(&truth[3]));
    let pose = |camera: &Camera, digits: usize| {
        let t = camera.world_from_camera().translation.vector;
        let q = UnitQuaternion::from_rotation_matrix(&camera.world_from_camera().rotation);
        let q = q.quaternion();
        [t.x, t.y, t.z, q.i, q.j, q.k, q.w].iter().map(|v| format!("{v:.digits$}")).collect::<Vec<_>>().join(" ")
    };
    let out = dir.path().join("cameras.json");
    let (pose_a, pose_b) = (pose(&truth[1], 17), pose(&truth[3], 6));
    let stdout = ok(&run(&[
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--id",
        "left",
        "--id",
        "right",
        "--world-from-camera",
        "left",
        &pose_a,
        "--world-from-camera",
        "right",
        &pose_b,
        "--out",
        out.to_str().unwrap(),
    ]));
    let cameras = imported(&out);
    assert_eq!(cameras.iter().map(|(id, _)| id.as_str()).collect::<Vec<_>>(), ["left", "right"]);
    let exact = max_difference_px(&cameras[0].1, &truth[1]);
    assert!(exact < 1e-6, "left: {exact:e} px");
    let rounded = max_difference_px(&cameras[1].1, &truth[3]);
    assert!(rounded < 0.05, "right, from a pose rounded to 6 digits: {rounded} px");
    assert!(stdout.contains("left: ") && stdout.contains("(opencv); placed by given pose of left"), "{stdout}");
    assert!(stdout.contains("(ros); placed by given pose of right"), "{stdout}");
}

/// An ispace sequence's own sensor.yaml files (EuRoC) come back as the same cameras, named by
/// their folders, their T_BS taken as the world pose.
#[test]
fn euroc_sensor_files_round_trip() {
    let scene = scene();
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for (id, camera) in scene.cameras.iter() {
        let folder = dir.path().join(id);
        std::fs::create_dir(&folder).unwrap();
        let config = formats::sensor_yaml::SensorConfig {
            camera: camera.clone(),
            rate_hz: Some(15.0),
            comment: None,
            masks: false,
            ignored_keys: Vec::new(),
        };
        formats::sensor_yaml::write(&folder.join("sensor.yaml"), &config).unwrap();
        files.push(folder.join("sensor.yaml").to_str().unwrap().to_owned());
    }
    let out = dir.path().join("cameras.json");
    let mut args: Vec<&str> = files.iter().map(String::as_str).collect();
    args.extend(["--out", out.to_str().unwrap()]);
    let stdout = ok(&run(&args));
    assert!(stdout.contains("placed by T_BS as the world pose"), "{stdout}");
    let cameras = imported(&out);
    for ((id, camera), (truth_id, truth)) in cameras.iter().zip(scene.cameras.iter()) {
        assert_eq!(id, truth_id);
        assert_eq!(camera, truth);
    }
}

#[test]
fn bad_requests_are_clear_errors() {
    let scene = scene();
    let truth: Vec<&Camera> = scene.cameras.cameras().iter().collect();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cameras.json");
    let out = out.to_str().unwrap();
    let camchain = write(dir.path(), "camchain.yaml", &kalibr(&truth));
    let camchain = camchain.to_str().unwrap();
    let single = write(dir.path(), "left.yml", &opencv(truth[0]));
    let single = single.to_str().unwrap();

    let err = failure(&run(&[camchain, "--out", out]));
    assert!(err.contains("camera cam0 has no world pose") && err.contains("--world-from-camera cam0"), "{err}");
    let pose = "0 0 2 0 0 0 1";
    let err = failure(&run(&[camchain, "--world-from-camera", "cam9", pose, "--out", out]));
    assert!(err.contains("cam9") && err.contains("cam0, cam1, cam2, cam3"), "{err}");
    let err = failure(&run(&[
        camchain,
        "--world-from-camera",
        "cam0",
        pose,
        "--world-from-camera",
        "cam2",
        pose,
        "--out",
        out,
    ]));
    assert!(err.contains("cam0 and cam2 are on one rig"), "{err}");
    let err = failure(&run(&[camchain, "--world-from-camera", "cam0", "0 0 2 0 0 0.5 0.5", "--out", out]));
    assert!(err.contains("quaternion has length"), "{err}");
    let err = failure(&run(&[camchain, "--world-from-camera", "cam0", "0 0 2 0 0 1", "--out", out]));
    assert!(err.contains("expected 7 numbers"), "{err}");
    // A camchain and a single-camera file both naming cam0.
    let err = failure(&run(&[camchain, single, "--world-from-camera", "cam0", pose, "--out", out]));
    assert!(err.contains("cam0") && err.contains("twice"), "{err}");
    let err = failure(&run(&[single, "--id", "a", "--id", "b", "--world-from-camera", "a", pose, "--out", out]));
    assert!(err.contains("2 --id given"), "{err}");
    let err = failure(&run(&[camchain, "--world-from-camera", "cam0", pose]));
    assert!(err.contains("--out"), "{err}");
    // Landmarks of several cameras must say which camera saw them.
    let lm = write(dir.path(), "lm.json", &landmarks(&[("cam0", truth[0])]).replace(r#", "camera": "cam0""#, ""));
    let err = failure(&run(&[camchain, single, "--id", "left", "--landmarks", lm.to_str().unwrap(), "--out", out]));
    assert!(err.contains("give its \"camera\""), "{err}");
    // Too few landmarks for a linear solution.
    let few = landmarks(&[("cam0", truth[0])]);
    let value: serde_json::Value = serde_json::from_str(&few).unwrap();
    let three = serde_json::json!({"landmarks": value["landmarks"].as_array().unwrap()[..3]});
    let lm = write(dir.path(), "three.json", &three.to_string());
    let err = failure(&run(&[camchain, "--landmarks", lm.to_str().unwrap(), "--out", out]));
    assert!(err.contains("landmarks of cam0") && err.contains("at least 6"), "{err}");
    // A NaN in the file.
    let nan = write(
        dir.path(),
        "nan.yml",
        &opencv(truth[0]).replacen("data: [ ", "data: [ .NaN, ", 1).replacen(", 0., ", ", ", 1),
    );
    let err = failure(&run(&[nan.to_str().unwrap(), "--world-from-camera", "cam0", pose, "--out", out]));
    assert!(err.contains("nan.yml") && err.contains("camera_matrix"), "{err}");
    assert!(!Path::new(out).exists(), "nothing written on an error");
    // Unknown keys: a warning, or refused with --strict.
    let extra = write(dir.path(), "extra.yml", &format!("{}my_rig_note: 4\n", opencv(truth[0])));
    let output = run(&[extra.to_str().unwrap(), "--world-from-camera", "cam0", pose, "--out", out]);
    ok(&output);
    assert!(String::from_utf8_lossy(&output.stderr).contains("unknown key `my_rig_note ("));
    let output = Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args([
            "--strict",
            "cameras",
            "import",
            extra.to_str().unwrap(),
            "--world-from-camera",
            "cam0",
            pose,
            "--out",
            out,
        ])
        .output()
        .unwrap();
    assert!(failure(&output).contains("my_rig_note"));
}

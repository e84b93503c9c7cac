//! Calibrations written the way Kalibr, OpenCV and ROS write them (their documented layouts,
//! header lines and tags), imported, and the cameras' projections checked against the source
//! parameters through OpenCV's own projection formula, to 1e-9 px; then one test per input
//! the camera model cannot take.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use formats::calibrations::{CalibrationFormat, EUROC_BODY, ImportError, ImportedFile, parse};
use ispace_core::Camera;
use nalgebra::{IsometryMatrix3, Point3, Rotation3, Translation3, Vector3};
use std::path::Path;

/// Source parameters of one camera: fx, fy, cx, cy, [k1, k2, p1, p2, k3], width, height.
struct Lens {
    k: [f64; 4],
    d: [f64; 5],
    size: [u32; 2],
}

const LENSES: [Lens; 3] = [
    Lens {
        k: [461.6304569781372, 460.1536845761209, 362.68036867114334, 246.04979368317297],
        d: [-0.2847798195057627, 0.08245106866660869, -1.0267893662129564e-05, 3.0717285209004644e-06, 0.0],
        size: [752, 480],
    },
    Lens {
        k: [460.28579839227685, 458.69519492749635, 365.4677418708646, 249.0036839117385],
        d: [-0.27367780951030985, 0.07190587542864064, 2.7004416545968546e-05, 6.36224429386006e-05, 0.0],
        size: [752, 480],
    },
    Lens { k: [612.5, 611.25, 318.75, 242.125], d: [0.0, 0.0, 0.0, 0.0, 0.0], size: [640, 480] },
];

/// OpenCV's `projectPoints` for a point in the camera's frame, written out independently
/// of ispace's camera model.
fn opencv_project(lens: &Lens, p: &Point3<f64>) -> [f64; 2] {
    let (x, y) = (p.x / p.z, p.y / p.z);
    let [k1, k2, p1, p2, k3] = lens.d;
    let r2 = x * x + y * y;
    let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    [lens.k[0] * xd + lens.k[2], lens.k[1] * yd + lens.k[3]]
}

/// Points in front of a camera, spread over most of its view.
fn points_in_front() -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for i in 0..7 {
        for j in 0..5 {
            let z = 1.0 + 0.7 * f64::from((i + j) % 4);
            out.push(Point3::new((f64::from(i) - 3.0) * 0.22 * z, (f64::from(j) - 2.0) * 0.2 * z, z));
        }
    }
    out
}

/// Largest pixel difference between the imported camera (projecting points given in the
/// frame `frame_from_camera` is expressed in) and OpenCV's formula on the source lens.
fn max_error_px(camera: &Camera, lens: &Lens, frame_from_camera: &IsometryMatrix3<f64>) -> f64 {
    points_in_front()
        .iter()
        .map(|p_camera| {
            let expected = opencv_project(lens, p_camera);
            let got = camera.project(&(frame_from_camera * p_camera)).expect("in view");
            (got.x - expected[0]).abs().max((got.y - expected[1]).abs())
        })
        .fold(0.0, f64::max)
}

fn list(values: &[f64]) -> String {
    values.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(", ")
}

fn import(text: &str, name: &str, format: Option<CalibrationFormat>) -> Result<ImportedFile, ImportError> {
    parse(text, Path::new(name), format, "left")
}

/// The relative poses of the chain: camera n from camera n-1.
fn chain() -> [IsometryMatrix3<f64>; 2] {
    [
        IsometryMatrix3::from_parts(
            Translation3::new(-0.110073808127187, 0.000399121547014, -0.000853702503357),
            Rotation3::from_euler_angles(0.0140904, 0.000360, -0.0023146),
        ),
        IsometryMatrix3::from_parts(
            Translation3::new(0.45, -0.02, 0.31),
            Rotation3::from_euler_angles(-0.2, 0.9, 0.15),
        ),
    ]
}

fn kalibr_matrix(t: &IsometryMatrix3<f64>) -> String {
    let m = t.to_homogeneous();
    (0..4).map(|r| format!("  - [{}]\n", list(&[m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]]))).collect()
}

/// EuRoC's `cam0/sensor.yaml` (MH_01_easy).
const EUROC_SENSOR_YAML: &str = "sensor_type: camera\ncomment: VI-Sensor cam0 (MT9M034)\nT_BS:\n  cols: 4\n  rows: 4\n  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,\n         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,\n        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,\n         0.0, 0.0, 0.0, 1.0]\nrate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\nintrinsics: [458.654, 457.296, 367.215, 248.375]\ndistortion_model: radial-tangential\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n";

/// A Kalibr `camchain.yaml` as `kalibr_calibrate_cameras` writes it (keys in its order).
fn kalibr_camchain() -> String {
    let mut text = String::new();
    for (n, lens) in LENSES.iter().enumerate() {
        text.push_str(&format!("cam{n}:\n"));
        if n > 0 {
            text.push_str("  T_cn_cnm1:\n");
            text.push_str(&kalibr_matrix(&chain()[n - 1]));
        }
        let overlaps: Vec<String> = (0..LENSES.len()).filter(|&o| o != n).map(|o| o.to_string()).collect();
        text.push_str(&format!("  cam_overlaps: [{}]\n  camera_model: pinhole\n", overlaps.join(", ")));
        text.push_str(&format!("  distortion_coeffs: [{}]\n  distortion_model: radtan\n", list(&lens.d[..4])));
        text.push_str(&format!("  intrinsics: [{}]\n", list(&lens.k)));
        text.push_str(&format!("  resolution: [{}, {}]\n  rostopic: /cam{n}/image_raw\n", lens.size[0], lens.size[1]));
    }
    text
}

#[test]
fn a_kalibr_camchain_composes_its_chain() {
    let file = import(&kalibr_camchain(), "camchain.yaml", None).unwrap();
    assert_eq!(file.format, CalibrationFormat::Kalibr);
    assert!(file.ignored_keys.is_empty(), "{:?}", file.ignored_keys);
    let ids: Vec<&str> = file.cameras.iter().map(|c| c.id.as_str()).collect();
    assert_eq!(ids, ["cam0", "cam1", "cam2"]);
    let rig = file.cameras[0].rig.clone().unwrap();
    assert!(file.cameras.iter().all(|c| c.rig.as_ref() == Some(&rig)));
    // Points given in cam0's frame (the rig's): camera n sees them through the chain.
    let [c1_from_c0, c2_from_c1] = chain();
    let cn_from_c0 = [IsometryMatrix3::identity(), c1_from_c0, c2_from_c1 * c1_from_c0];
    for (n, camera) in file.cameras.iter().enumerate() {
        let error = max_error_px(&camera.camera, &LENSES[n], &cn_from_c0[n].inverse());
        assert!(error < 1e-9, "cam{n}: {error:e} px");
        assert_eq!(camera.camera.resolution().width, LENSES[n].size[0]);
    }
}

/// `camchain-imucam.yaml` adds `T_cam_imu` and `timeshift_cam_imu`: the chain still places
/// the cameras; without the chain the IMU frame does.
#[test]
fn a_kalibr_imu_camchain() {
    let imu_from_cam0 = IsometryMatrix3::from_parts(
        Translation3::new(-0.0216, -0.0647, 0.0098),
        Rotation3::from_euler_angles(0.0, 0.0, 1.5),
    );
    let [c1_from_c0, c2_from_c1] = chain();
    let cn_from_c0 = [IsometryMatrix3::identity(), c1_from_c0, c2_from_c1 * c1_from_c0];
    let mut text = String::new();
    let camchain = kalibr_camchain();
    // Each camera's block, its `camN:` line first.
    for (n, block) in camchain.split("\ncam").enumerate() {
        let t_cam_imu = cn_from_c0[n] * imu_from_cam0.inverse();
        let without_chain: String = block
            .lines()
            .skip(1)
            .filter(|l| !l.starts_with("  T_cn_cnm1") && !l.starts_with("  - ["))
            .map(|l| format!("{l}\n"))
            .collect();
        text.push_str(&format!(
            "cam{n}:\n  T_cam_imu:\n{}{without_chain}  timeshift_cam_imu: 0.0021\n",
            kalibr_matrix(&t_cam_imu)
        ));
    }
    let file = import(&text, "camchain-imucam.yaml", Some(CalibrationFormat::Kalibr)).unwrap();
    assert!(file.ignored_keys.is_empty(), "{:?}", file.ignored_keys);
    for (n, camera) in file.cameras.iter().enumerate() {
        assert!(camera.rig.as_ref().unwrap().contains("IMU"));
        let imu_from_camera = imu_from_cam0 * cn_from_c0[n].inverse();
        let error = max_error_px(&camera.camera, &LENSES[n], &imu_from_camera);
        assert!(error < 1e-9, "cam{n}: {error:e} px");
    }
}

/// OpenCV's calibration sample's output (`camera_calibration.cpp`), in YAML and in XML.
fn opencv_yaml(lens: &Lens, coefficients: &[f64], extra: &str) -> String {
    let [fx, fy, cx, cy] = lens.k;
    format!(
        "%YAML:1.0\n---\ncalibration_time: \"Thu 24 Dec 2026 09:55:12 AM UTC\"\nnr_of_frames: 25\nimage_width: {}\nimage_height: {}\nboard_width: 9\nboard_height: 6\nsquare_size: 25.\nfix_aspect_ratio: 1.\n# flags:  +fix_aspectRatio +fix_principal_point +zero_tangent_dist\nflags: 14\nfisheye_model: 0\n{extra}camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {fx:e}, 0., {cx:e}, 0., {fy:e},\n       {cy:e}, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: {}\n   cols: 1\n   dt: d\n   data: [ {} ]\navg_reprojection_error: 3.9237582385022719e-01\n",
        lens.size[0],
        lens.size[1],
        coefficients.len(),
        coefficients.iter().map(|c| format!("{c:e}")).collect::<Vec<_>>().join(", ")
    )
}

fn opencv_xml(lens: &Lens, coefficients: &[f64]) -> String {
    let [fx, fy, cx, cy] = lens.k;
    format!(
        "<?xml version=\"1.0\"?>\n<opencv_storage>\n<calibration_time>\"Thu 24 Dec 2026 09:55:12 AM UTC\"</calibration_time>\n<nr_of_frames>25</nr_of_frames>\n<image_width>{}</image_width>\n<image_height>{}</image_height>\n<board_width>9</board_width>\n<board_height>6</board_height>\n<square_size>25.</square_size>\n<flags>0</flags>\n<fisheye_model>0</fisheye_model>\n<camera_matrix type_id=\"opencv-matrix\">\n  <rows>3</rows>\n  <cols>3</cols>\n  <dt>d</dt>\n  <data>\n    {fx:e} 0. {cx:e} 0. {fy:e}\n    {cy:e} 0. 0. 1.</data></camera_matrix>\n<distortion_coefficients type_id=\"opencv-matrix\">\n  <rows>{}</rows>\n  <cols>1</cols>\n  <dt>d</dt>\n  <data>\n    {}</data></distortion_coefficients>\n<avg_reprojection_error>3.9237582385022719e-01</avg_reprojection_error>\n</opencv_storage>\n",
        lens.size[0],
        lens.size[1],
        coefficients.len(),
        coefficients.iter().map(|c| format!("{c:e}")).collect::<Vec<_>>().join(" ")
    )
}

#[test]
fn opencv_files_in_yaml_and_xml() {
    let lens = Lens { k: LENSES[0].k, d: [-0.28, 0.082, 1.2e-4, -3.1e-5, 0.012], size: LENSES[0].size };
    let mut eight = lens.d.to_vec();
    eight.extend([0.0, 0.0, 0.0]);
    for (text, name) in [
        (opencv_yaml(&lens, &lens.d, ""), "out_camera_data.yml"),
        (opencv_xml(&lens, &lens.d), "out_camera_data.xml"),
        (opencv_yaml(&lens, &eight, ""), "eight.yml"),
        (opencv_xml(&lens, &eight), "eight.xml"),
    ] {
        let file = import(&text, name, None).unwrap();
        assert_eq!(file.format, CalibrationFormat::OpenCv, "{name}");
        assert!(file.ignored_keys.is_empty(), "{name}: {:?}", file.ignored_keys);
        assert_eq!(file.cameras.len(), 1);
        assert_eq!(file.cameras[0].id, "left");
        assert_eq!(file.cameras[0].rig, None);
        assert_eq!(file.cameras[0].camera.distortion().k3, 0.012);
        let error = max_error_px(&file.cameras[0].camera, &lens, &IsometryMatrix3::identity());
        assert!(error < 1e-9, "{name}: {error:e} px");
    }
    // Four coefficients (k3 absent) are the same lens with k3 = 0.
    let four = Lens { d: [lens.d[0], lens.d[1], lens.d[2], lens.d[3], 0.0], ..lens };
    let file = import(&opencv_yaml(&four, &four.d[..4], ""), "four.yml", None).unwrap();
    assert!(max_error_px(&file.cameras[0].camera, &four, &IsometryMatrix3::identity()) < 1e-9);
    // A key the sample does not write is named, not fatal.
    let file = import(&opencv_yaml(&lens, &lens.d, "my_note: 3\n"), "note.yml", None).unwrap();
    assert_eq!(file.ignored_keys, ["my_note"]);
}

/// A ROS `camera_info` YAML as `camera_calibration_parsers` writes it.
fn ros_yaml(lens: &Lens, model: &str, coefficients: &[f64]) -> String {
    let [fx, fy, cx, cy] = lens.k;
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: narrow_stereo\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{fx:?}, 0, {cx:?}, 0, {fy:?}, {cy:?}, 0, 0, 1]\ndistortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n  cols: {}\n  data: [{}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [{:?}, 0, {:?}, 0, 0, {:?}, {:?}, 0, 0, 0, 1, 0]\n",
        lens.size[0],
        lens.size[1],
        coefficients.len(),
        list(coefficients),
        fx * 0.98,
        cx + 2.0,
        fy * 0.98,
        cy - 1.0
    )
}

#[test]
fn a_ros_camera_info() {
    let lens = Lens { k: LENSES[2].k, d: [-0.31, 0.09, 4e-4, -2e-4, -0.011], size: LENSES[2].size };
    let file = import(&ros_yaml(&lens, "plumb_bob", &lens.d), "left.yaml", None).unwrap();
    assert_eq!(file.format, CalibrationFormat::Ros);
    assert!(file.ignored_keys.is_empty(), "{:?}", file.ignored_keys);
    // The raw image's camera, not the rectified projection matrix.
    let error = max_error_px(&file.cameras[0].camera, &lens, &IsometryMatrix3::identity());
    assert!(error < 1e-9, "{error:e} px");
    let mut eight = lens.d.to_vec();
    eight.extend([0.0; 3]);
    let file = import(&ros_yaml(&lens, "rational_polynomial", &eight), "left.yaml", None).unwrap();
    assert!(max_error_px(&file.cameras[0].camera, &lens, &IsometryMatrix3::identity()) < 1e-9);
}

#[test]
fn a_euroc_sensor_yaml_is_on_the_body_rig() {
    let text = EUROC_SENSOR_YAML;
    let file = import(text, "cam0/sensor.yaml", None).unwrap();
    assert_eq!(file.format, CalibrationFormat::Euroc);
    let camera = &file.cameras[0];
    assert_eq!(camera.rig.as_deref(), Some(EUROC_BODY));
    assert_eq!(camera.rate_hz, Some(20.0));
    assert_eq!(
        camera.camera.world_from_camera().translation.vector,
        Vector3::new(-0.0216401454975, -0.064676986768, 0.00981073058949)
    );
}

/// `cv::fisheye::projectPoints` for a point in the camera's frame (the equidistant model of
/// Kannala and Brandt as OpenCV and Kalibr write it), independently of ispace's camera.
fn fisheye_project(k: [f64; 4], d: [f64; 4], p: &Point3<f64>) -> [f64; 2] {
    let (a, b) = (p.x / p.z, p.y / p.z);
    let r = (a * a + b * b).sqrt();
    let theta = r.atan();
    let t2 = theta * theta;
    let theta_d = theta * (1.0 + d[0] * t2 + d[1] * t2 * t2 + d[2] * t2.powi(3) + d[3] * t2.powi(4));
    let scale = if r > 1e-12 { theta_d / r } else { 1.0 };
    [k[0] * a * scale + k[2], k[1] * b * scale + k[3]]
}

fn max_fisheye_error_px(camera: &Camera, k: [f64; 4], d: [f64; 4], frame_from_camera: &IsometryMatrix3<f64>) -> f64 {
    points_in_front()
        .iter()
        .map(|p_camera| {
            let expected = fisheye_project(k, d, p_camera);
            let got = camera.project(&(frame_from_camera * p_camera)).expect("in view");
            (got.x - expected[0]).abs().max((got.y - expected[1]).abs())
        })
        .fold(0.0, f64::max)
}

/// A fisheye lens as the three tools write it: Kalibr's `equidistant`, OpenCV's
/// `fisheye_model: 1` (YAML and XML) and ROS's `equidistant`, each checked against
/// `cv::fisheye`'s projection.
#[test]
fn fisheye_lenses_in_every_format() {
    // A T265-like lens: wide, strong equidistant terms.
    let k = [286.18, 286.39, 421.46, 399.65];
    let d = [-0.0114, 0.0517, -0.0494, 0.0095];
    let lens = Lens { k, d: [0.0; 5], size: [848, 800] };
    let kalibr = kalibr_camchain()
        .replacen("distortion_model: radtan", "distortion_model: equidistant", 3)
        .replacen(
            &format!("distortion_coeffs: [{}]", list(&LENSES[0].d[..4])),
            &format!("distortion_coeffs: [{}]", list(&d)),
            1,
        )
        .replacen(&format!("intrinsics: [{}]", list(&LENSES[0].k)), &format!("intrinsics: [{}]", list(&k)), 1);
    let file = import(&kalibr, "camchain.yaml", None).unwrap();
    let cam0 = &file.cameras[0].camera;
    assert_eq!(cam0.distortion().model, ispace_core::DistortionModel::Equidistant);
    let error = max_fisheye_error_px(cam0, k, d, &IsometryMatrix3::identity());
    assert!(error < 1e-9, "kalibr: {error:e} px");

    let opencv = opencv_yaml(&lens, &d, "").replace("fisheye_model: 0", "fisheye_model: 1");
    let xml = opencv_xml(&lens, &d).replace("<fisheye_model>0<", "<fisheye_model>1<");
    let ros = ros_yaml(&lens, "equidistant", &d);
    for (text, name) in [(opencv, "fisheye.yml"), (xml, "fisheye.xml"), (ros, "fisheye_ros.yaml")] {
        let file = import(&text, name, None).unwrap();
        assert!(file.ignored_keys.is_empty(), "{name}: {:?}", file.ignored_keys);
        let camera = &file.cameras[0].camera;
        assert_eq!(camera.distortion().model, ispace_core::DistortionModel::Equidistant, "{name}");
        let error = max_fisheye_error_px(camera, k, d, &IsometryMatrix3::identity());
        assert!(error < 1e-9, "{name}: {error:e} px");
    }
}

mod refused {
    use super::*;

    fn error(text: &str, name: &str) -> String {
        let err = import(text, name, None).unwrap_err().to_string();
        assert!(err.starts_with(name), "the error names the file: {err}");
        err
    }

    #[test]
    fn models_the_camera_cannot_represent() {
        let camchain = kalibr_camchain();
        let err = error(&camchain.replacen("camera_model: pinhole", "camera_model: omni", 1), "omni.yaml");
        assert!(err.contains("cam0.camera_model") && err.contains("omni"), "{err}");
        let rolling = camchain.replacen(
            "  rostopic: /cam1/image_raw\n",
            "  rostopic: /cam1/image_raw\n  line_delay: 3.1e-05\n",
            1,
        );
        let err = error(&rolling, "rolling.yaml");
        assert!(err.contains("cam1.line_delay") && err.contains("rolling shutter"), "{err}");

        let lens = &LENSES[0];
        let rational = [-0.28, 0.08, 0.0, 0.0, 0.01, 0.002, 0.0, 0.0];
        let err = error(&opencv_yaml(lens, &rational, ""), "rational.yml");
        assert!(err.contains("distortion_coefficients") && err.contains("rational"), "{err}");
        let fisheye_five = opencv_yaml(lens, &lens.d, "").replace("fisheye_model: 0", "fisheye_model: 1");
        let err = error(&fisheye_five, "fish.yml");
        assert!(err.contains("distortion_coefficients") && err.contains("fisheye model has 4"), "{err}");
        let skewed = opencv_xml(lens, &lens.d).replacen(" 0. ", " 0.5 ", 1);
        let err = error(&skewed, "skew.xml");
        assert!(err.contains("camera_matrix") && err.contains("skew"), "{err}");
        let err = error(&ros_yaml(lens, "equidistant", &[0.1, 0.01, 0.0]), "fish_ros.yaml");
        assert!(err.contains("distortion_coefficients") && err.contains("got 3"), "{err}");
        let err = error(&ros_yaml(lens, "fov", &[0.9]), "fov.yaml");
        assert!(err.contains("distortion_model") && err.contains("fov"), "{err}");
    }

    #[test]
    fn nan_and_bad_numbers_name_the_key() {
        let camchain = kalibr_camchain();
        let second = camchain.match_indices("intrinsics: [").nth(1).unwrap().0;
        let mut nan = camchain.clone();
        nan.insert_str(second + "intrinsics: [".len(), ".nan, ");
        let nan = nan.replacen(&format!("{:?}, ", LENSES[1].k[0]), "", 1);
        let err = error(&nan, "nan.yaml");
        assert!(err.contains("cam1.intrinsics") && err.contains("not finite"), "{err}");
        let err =
            error(&opencv_yaml(&LENSES[0], &LENSES[0].d, "").replace("image_width: 752", "image_width: 75.2"), "w.yml");
        assert!(err.contains("image_width"), "{err}");
        let err = error(
            &opencv_xml(&LENSES[0], &LENSES[0].d).replace("<data>\n    4.616", "<data>\n    .Nan 4.616"),
            "n.xml",
        );
        assert!(err.contains("camera_matrix"), "{err}");
        let negative = ros_yaml(&LENSES[2], "plumb_bob", &LENSES[2].d).replacen("data: [612.5", "data: [-612.5", 1);
        let err = error(&negative, "negative.yaml");
        assert!(err.contains("fu") && err.contains("positive"), "{err}");
    }

    #[test]
    fn a_chain_rotation_that_is_not_orthonormal() {
        let camchain = kalibr_camchain();
        let start = camchain.find("  T_cn_cnm1:\n  - [").unwrap() + "  T_cn_cnm1:\n  - [".len();
        let end = start + camchain[start..].find(',').unwrap();
        let mut bad = camchain.clone();
        bad.replace_range(start..end, "0.95");
        let err = error(&bad, "bent.yaml");
        assert!(err.contains("cam1.T_cn_cnm1") && err.contains("orthonormal"), "{err}");
    }

    #[test]
    fn missing_keys_and_wrong_shapes() {
        let camchain = kalibr_camchain();
        let err = error(&camchain.replacen("  resolution: [752, 480]\n", "", 1), "nores.yaml");
        assert!(err.contains("cam0.resolution") && err.contains("missing"), "{err}");
        let err = error(&camchain.replacen("intrinsics: [461.6304569781372, ", "intrinsics: [", 1), "three.yaml");
        assert!(err.contains("cam0.intrinsics"), "{err}");
        let ros = ros_yaml(&LENSES[2], "plumb_bob", &LENSES[2].d)
            .replace("rows: 3\n  cols: 3\n  data: [612.5", "rows: 2\n  cols: 3\n  data: [612.5");
        let err = error(&ros, "shape.yaml");
        assert!(err.contains("camera_matrix"), "{err}");
        let err = error("image_width: 640\nimage_height: 480\n", "nothing.yaml");
        assert!(err.contains("cannot tell which tool"), "{err}");
    }
}

/// A matrix whose declared size overflows (found by the fuzzer: the product panicked in
/// debug builds and wrapped in release ones) is refused with its name.
#[test]
fn a_matrix_size_that_overflows_is_refused() {
    let lens = &LENSES[0];
    let text = opencv_yaml(lens, &lens.d, "").replacen(
        "rows: 3\n   cols: 3",
        "rows: 4294967297\n   cols: 18446744073709551615",
        1,
    );
    let error = import(&text, "out_camera_data.yml", None).unwrap_err().to_string();
    assert!(error.contains("camera_matrix") && error.contains("values"), "{error}");
}

/// Every number of a camera read from a file is finite (a NaN in a calibration is refused).
fn finite(camera: &Camera) -> bool {
    let k = camera.intrinsics();
    let d = camera.distortion();
    let pose = camera.world_from_camera().to_homogeneous();
    [k.fu, k.fv, k.cu, k.cv, d.k1, d.k2, d.p1, d.p2, d.k3, d.k4].iter().all(|v| v.is_finite())
        && pose.iter().all(|v| v.is_finite())
}

/// Mutated calibrations of every format are read or refused with an error; none panics, and
/// none read has a number that is not finite. `ISPACE_FUZZ_SECONDS` lengthens the run.
#[test]
fn fuzzed_calibrations_are_read_or_refused() {
    let lens = &LENSES[0];
    let seeds: Vec<Vec<u8>> = [
        kalibr_camchain(),
        opencv_yaml(lens, &lens.d, ""),
        opencv_xml(lens, &lens.d),
        ros_yaml(lens, "plumb_bob", &lens.d),
        EUROC_SENSOR_YAML.to_owned(),
    ]
    .into_iter()
    .map(String::into_bytes)
    .collect();
    let names = ["camchain.yaml", "out_camera_data.xml", "left.yaml", "sensor.yaml"];
    let budget = fixtures::fuzz::budget(std::time::Duration::from_secs(2));
    let report = fixtures::fuzz::fuzz("calibrations", &seeds, budget, |input| {
        let text = String::from_utf8_lossy(input);
        let name = names[input.len() % names.len()];
        match import(&text, name, None) {
            Ok(file) => match file.cameras.iter().find(|c| !finite(&c.camera)) {
                Some(c) => Err(format!("camera {} read with a number that is not finite", c.id)),
                None => Ok(true),
            },
            Err(e) if e.to_string().is_empty() => Err("an error without a message".into()),
            Err(_) => Ok(false),
        }
    });
    eprintln!("{report}");
    assert!(report.accepted > 0, "{report}");
}

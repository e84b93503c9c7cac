//! The ASL reader and writer against sequences written here: write -> read exactness,
//! frame-set grouping on disk, and one test per bad input. The frames are rendered by the
//! fixtures crate and written with `SequenceWriter` (the `ispace fixture` command's own
//! tests are in `server/tests/sequence.rs`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use formats::sensor_yaml::{SensorConfig, SensorYamlError};
use formats::{FrameFormat, Sequence, SequenceError, SequenceWriter};
use image::{GrayImage, RgbImage};
use ispace_core::{FrameSource, Resolution};
use std::path::{Path, PathBuf};

fn small_scene(preset: Preset, frames: usize, cameras: usize) -> Scene {
    let config =
        SceneConfig { frames, cameras, resolution: Resolution { width: 96, height: 72 }, ..SceneConfig::default() };
    Scene::preset(preset, &config).unwrap()
}

fn sensors(scene: &Scene) -> Vec<(String, SensorConfig)> {
    scene
        .cameras
        .iter()
        .map(|(id, c)| {
            (
                id.to_owned(),
                SensorConfig {
                    camera: c.clone(),
                    rate_hz: Some(scene.rate_hz),
                    comment: None,
                    masks: false,
                    ignored_keys: Vec::new(),
                },
            )
        })
        .collect()
}

/// A small written sequence in a temporary folder: 3 cameras, 12 frames, with ground truth.
fn written(format: FrameFormat) -> (tempfile::TempDir, PathBuf, Scene) {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(Preset::TwoRobots, 12, 3);
    let writer = SequenceWriter::create(&dir.path().join("seq"), &sensors(&scene), format).unwrap();
    let renderer = Renderer::new(&scene);
    for frame in 0..scene.frames {
        for camera in 0..scene.cameras.len() {
            writer.write_frame(camera, scene.timestamp_ns(frame), &renderer.render(frame, camera).rgb).unwrap();
        }
        writer.add_ground_truth(&scene.ground_truth(frame));
    }
    let path = writer.finish().unwrap();
    (dir, path, scene)
}

mod round_trip {
    use super::*;

    #[test]
    fn writing_what_was_read_gives_the_same_sequence() {
        let (dir, path, _) = written(FrameFormat::Png);
        let first = Sequence::open(&path).unwrap();
        let sensors: Vec<(String, SensorConfig)> =
            first.streams().iter().map(|s| (s.id.clone(), s.sensor.clone())).collect();
        let copy = dir.path().join("copy");
        let writer = SequenceWriter::create(&copy, &sensors, FrameFormat::Png).unwrap();
        for (c, stream) in first.streams().iter().enumerate() {
            for frame in &stream.frames {
                let rgb = image::open(&frame.file).unwrap().into_rgb8();
                writer.write_frame(c, frame.timestamp_ns, &rgb).unwrap();
            }
        }
        writer.add_ground_truth(&first.ground_truth().unwrap().unwrap());
        writer.finish().unwrap();
        let second = Sequence::open(&copy).unwrap();
        assert_eq!(first.cameras(), second.cameras());
        for (a, b) in first.streams().iter().zip(second.streams()) {
            assert_eq!(a.sensor, b.sensor);
            let times = |s: &formats::CameraStream| s.frames.iter().map(|f| f.timestamp_ns).collect::<Vec<_>>();
            assert_eq!(times(a), times(b));
        }
        assert_eq!(first.ground_truth().unwrap(), second.ground_truth().unwrap());
        let (sa, sb) = (first.frame_sets(), second.frame_sets());
        assert_eq!(first.load_frame_set(&sa[3]).unwrap(), second.load_frame_set(&sb[3]).unwrap());
    }

    #[test]
    fn jpeg_and_grey_frames_decode() {
        let (_dir, path, _) = written(FrameFormat::JPEG);
        let sequence = Sequence::open(&path).unwrap();
        assert!(sequence.streams()[0].frames[0].file.extension().is_some_and(|e| e == "jpg"));
        let set = sequence.load_frame_set(&sequence.frame_sets()[5]).unwrap();
        assert!(set.images.iter().all(Option::is_some));
        // JPEG's colour differences are coded coarsely, PNG's are not (the shadow test
        // allows for the former).
        let bytes = std::fs::read(&sequence.streams()[0].frames[5].file).unwrap();
        assert!(formats::decode_frame(&bytes).unwrap().1.unwrap().coarse_colour());
        let (_png_dir, png, _) = written(FrameFormat::Png);
        let png = Sequence::open(&png).unwrap();
        let bytes = std::fs::read(&png.streams()[0].frames[5].file).unwrap();
        assert!(!formats::decode_frame(&bytes).unwrap().1.unwrap().coarse_colour());

        let dir = tempfile::tempdir().unwrap();
        let scene = small_scene(Preset::Single, 1, 1);
        let writer = SequenceWriter::create(&dir.path().join("grey"), &sensors(&scene), FrameFormat::Png).unwrap();
        writer.write_frame(0, 5, &GrayImage::from_pixel(96, 72, image::Luma([51]))).unwrap();
        let grey = Sequence::open(&writer.finish().unwrap()).unwrap();
        let image = grey.load(0, &grey.streams()[0].frames[0]).unwrap();
        assert!(image.pixels().all(|p| (p.0[0] - 0.2).abs() < 1e-6));
    }

    #[test]
    fn an_unfinished_writer_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let scene = small_scene(Preset::Single, 1, 2);
        let destination = dir.path().join("never");
        {
            let writer = SequenceWriter::create(&destination, &sensors(&scene), FrameFormat::Png).unwrap();
            writer.write_frame(1, 7, &RgbImage::new(96, 72)).unwrap();
        }
        assert!(!destination.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "staging folder removed");
    }
}

mod frame_sets {
    use super::*;

    #[test]
    fn jittered_timestamps_and_a_dropped_frame() {
        let dir = tempfile::tempdir().unwrap();
        let scene = small_scene(Preset::Single, 1, 3);
        let writer = SequenceWriter::create(&dir.path().join("jitter"), &sensors(&scene), FrameFormat::Png).unwrap();
        let period = 66_666_667u64;
        let image = RgbImage::new(96, 72);
        for k in 0..10u64 {
            let nominal = 1_000_000_000 + k * period;
            writer.write_frame(0, nominal, &image).unwrap();
            // cam1 runs up to 12 ms early or late; cam2 drops frame 4.
            let jitter = [-12i64, 7, 3, -9, 11, 0, -4, 12, -12, 5][k as usize] * 1_000_000;
            writer.write_frame(1, (nominal as i64 + jitter) as u64, &image).unwrap();
            if k != 4 {
                writer.write_frame(2, nominal + 2_000_000, &image).unwrap();
            }
        }
        let sequence = Sequence::open(&writer.finish().unwrap()).unwrap();
        assert_eq!(sequence.default_tolerance_ns(), period / 2);
        let sets = sequence.frame_sets();
        assert_eq!(sets.len(), 10);
        for (k, set) in sets.iter().enumerate() {
            let expected_cameras = if k == 4 { 2 } else { 3 };
            assert_eq!(set.camera_count(), expected_cameras, "frame-set {k}");
            assert_eq!(set.frames[0], Some(k));
            assert!(set.timestamp_ns.abs_diff(1_000_000_000 + k as u64 * period) < 10_000_000);
        }
        // The frame-set without cam2 decodes to a missing image, not an error.
        let set = sequence.load_frame_set(&sets[4]).unwrap();
        assert!(set.images[2].is_none() && set.images[1].is_some());
    }
}

mod bad_input {
    use super::*;

    fn rewrite(path: &Path, edit: impl FnOnce(String) -> String) {
        let text = std::fs::read_to_string(path).unwrap();
        std::fs::write(path, edit(text)).unwrap();
    }

    fn open_err(path: &Path) -> SequenceError {
        Sequence::open(path).unwrap_err()
    }

    #[test]
    fn a_row_naming_a_missing_file() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let victim = path.join("cam1/data/1200000000.png");
        std::fs::remove_file(&victim).unwrap();
        let err = open_err(&path);
        assert!(matches!(&err, SequenceError::MissingFrame { row: 5, file, .. } if *file == victim), "{err}");
        assert!(err.to_string().contains("cam1/data.csv row 5"), "{err}");
    }

    #[test]
    fn an_unreadable_image() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let victim = path.join("cam2/data/1133333333.png");
        let bytes = std::fs::read(&victim).unwrap();
        std::fs::write(&victim, &bytes[..bytes.len() / 3]).unwrap(); // truncated PNG
        let sequence = Sequence::open(&path).unwrap();
        let sets = sequence.frame_sets();
        let err = sequence.load_frame_set(&sets[2]).unwrap_err();
        assert!(matches!(&err, SequenceError::Decode { row: 4, file, .. } if *file == victim), "{err}");
        std::fs::write(&victim, b"not an image at all").unwrap();
        assert!(matches!(sequence.load_frame_set(&sets[2]), Err(SequenceError::Decode { .. })));
        // Other frame-sets still load.
        assert!(sequence.load_frame_set(&sets[3]).is_ok());
    }

    #[test]
    fn a_frame_of_another_resolution() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let victim = path.join("cam0/data/1066666667.png");
        RgbImage::new(95, 72).save(&victim).unwrap();
        let sequence = Sequence::open(&path).unwrap();
        let err = sequence.load_frame_set(&sequence.frame_sets()[1]).unwrap_err();
        assert!(
            matches!(&err, SequenceError::ResolutionMismatch { row: 3, width: 95, expected_width: 96, file, .. } if *file == victim),
            "{err}"
        );
    }

    #[test]
    fn malformed_rows() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let csv = path.join("cam0/data.csv");
        rewrite(&csv, |t| t.replacen("1066666667,", "10666x6667,", 1));
        assert!(matches!(open_err(&path), SequenceError::BadRow { row: 3, .. }));
        rewrite(&csv, |t| {
            t.replacen("10666x6667,", "1066666667,", 1).replacen("1133333333,1133333333.png", "1133333333", 1)
        });
        assert!(matches!(open_err(&path), SequenceError::BadRow { row: 4, .. }));
    }

    #[test]
    fn a_file_name_escaping_the_data_folder() {
        let (_dir, path, _) = written(FrameFormat::Png);
        rewrite(&path.join("cam0/data.csv"), |t| t.replacen("1000000000.png", "../sensor.yaml", 1));
        let err = open_err(&path);
        assert!(matches!(err, SequenceError::UnsafeFileName { row: 2, .. }), "{err}");
        rewrite(&path.join("cam0/data.csv"), |t| t.replacen("../sensor.yaml", "/etc/passwd", 1));
        assert!(matches!(open_err(&path), SequenceError::UnsafeFileName { .. }));
    }

    #[test]
    fn timestamps_out_of_order() {
        let (_dir, path, _) = written(FrameFormat::Png);
        rewrite(&path.join("cam1/data.csv"), |t| {
            t.replacen("1066666667,1066666667.png", "900000000,1066666667.png", 1)
        });
        assert!(matches!(open_err(&path), SequenceError::TimestampOrder { row: 3, timestamp_ns: 900_000_000, .. }));
    }

    #[test]
    fn an_invalid_camera_file() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let yaml = path.join("cam2/sensor.yaml");
        rewrite(&yaml, |t| t.replacen("resolution: [96, 72]", "resolution: [96, 0]", 1));
        let err = open_err(&path);
        assert!(matches!(&err, SequenceError::Sensor(SensorYamlError::Invalid { path: p, .. }) if *p == yaml), "{err}");
    }

    #[test]
    fn a_camera_folder_that_is_no_valid_id() {
        let (_dir, path, scene) = written(FrameFormat::Png);
        std::fs::rename(path.join("cam2"), path.join("cam.2")).unwrap();
        let err = open_err(&path);
        assert!(matches!(err, SequenceError::Cameras { .. }), "{err}");
        assert!(err.to_string().contains("cam.2"), "{err}");
        let mut bad = sensors(&scene);
        bad[0].0 = "../up".into();
        let err = SequenceWriter::create(&path.join("copy"), &bad, FrameFormat::Png).err().unwrap();
        assert!(matches!(err, SequenceError::Cameras { .. }), "{err}");
    }

    /// EuRoC's other sensors, as the dataset ships them (keys, comments and CSV headers).
    const EUROC_IMU: &str = "#Default imu sensor yaml file\nsensor_type: imu\ncomment: VI-Sensor IMU (ADIS16448)\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\nrate_hz: 200\n\n# inertial sensor noise model parameters (static)\ngyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]   ( gyro \"white noise\" )\ngyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )\naccelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]   ( accel \"white noise\" )\naccelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )\n";
    const EUROC_LEICA: &str = "sensor_type: position\ncomment: Leica Nova MS50\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0,  7.48903e-02,\n         0.0, 1.0, 0.0, -1.84772e-02,\n         0.0, 0.0, 1.0, -1.20209e-01,\n         0.0, 0.0, 0.0,  1.0]\n";
    const EUROC_STATE: &str = "# Sensor extrinsics wrt. the body-frame.\nsensor_type: visual-inertial\ncomment: The nonlinear least-squares batch solution over the Vicon pose and IMU measurements including time offset estimation. The orientation is only partly observable.\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\n";

    /// A EuRoC `mav0/`: the cameras beside `imu0`, `leica0` and
    /// `state_groundtruth_estimate0` (each with its own `sensor.yaml` and `data.csv`), and
    /// the download's root holding `mav0/` opens too.
    #[test]
    fn a_euroc_folder_with_other_sensors() {
        let (dir, path, scene) = written(FrameFormat::Png);
        let mav0 = dir.path().join("MH_01_easy").join("mav0");
        std::fs::create_dir_all(mav0.parent().unwrap()).unwrap();
        std::fs::rename(&path, &mav0).unwrap();
        let other = [
            (
                "imu0",
                EUROC_IMU,
                "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n1403636579758555392,-0.099134701513277898,0.14032447186034408,0.02792526803190927,8.1476917083333333,-0.37592158333333331,-2.4026292499999999\n",
            ),
            (
                "leica0",
                EUROC_LEICA,
                "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m]\n1403636580013555456,4.6882,-1.7869,0.78382\n",
            ),
            (
                "state_groundtruth_estimate0",
                EUROC_STATE,
                "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n1403636580838555648,4.688319,-1.786938,0.783338,0.534108,-0.153029,-0.827383,-0.082152\n",
            ),
        ];
        for (name, yaml, csv) in other {
            std::fs::create_dir(mav0.join(name)).unwrap();
            std::fs::write(mav0.join(name).join("sensor.yaml"), yaml).unwrap();
            std::fs::write(mav0.join(name).join("data.csv"), csv).unwrap();
        }
        std::fs::write(mav0.join("body.yaml"), "comment: 'Body frame of the MAV'\n").unwrap();
        for root in [mav0.clone(), mav0.parent().unwrap().to_owned()] {
            let sequence = Sequence::open(&root).unwrap();
            assert_eq!(sequence.root(), mav0);
            assert_eq!(sequence.cameras().ids(), scene.cameras.ids());
            let skipped: Vec<String> = sequence.skipped_sensors().iter().map(ToString::to_string).collect();
            assert_eq!(skipped, ["imu0 (imu)", "leica0 (position)", "state_groundtruth_estimate0 (visual-inertial)"]);
            assert!(sequence.ignored_sensor_keys().is_empty(), "the other sensors' keys are not looked at");
            assert_eq!(sequence.frame_count(0), scene.frames);
        }
        // Only other sensors: the error names them.
        for camera in scene.cameras.iter().map(|(id, _)| id) {
            std::fs::remove_dir_all(mav0.join(camera)).unwrap();
        }
        let err = open_err(&mav0);
        assert!(matches!(err, SequenceError::NoCameras { .. }), "{err}");
        assert!(err.to_string().contains("imu0 (imu), leica0 (position)"), "{err}");
    }

    #[test]
    fn no_cameras_or_no_folder() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(open_err(dir.path()), SequenceError::NoCameras { .. }));
        assert!(matches!(open_err(&dir.path().join("absent")), SequenceError::NotAFolder { .. }));
    }

    #[test]
    fn ground_truth_with_nan_or_missing_fields() {
        let (_dir, path, _) = written(FrameFormat::Png);
        let gt = path.join("groundtruth/data.csv");
        rewrite(&gt, |t| {
            let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
            lines[2] = lines[2].replacen(",0.0,", ",NaN,", 1);
            lines.join("\n")
        });
        let sequence = Sequence::open(&path).unwrap();
        let err = sequence.ground_truth().unwrap_err();
        assert!(matches!(err, SequenceError::BadRow { row: 3, .. }), "{err}");
        rewrite(&gt, |t| t.replacen(",NaN,", ",", 1));
        assert!(matches!(sequence.ground_truth(), Err(SequenceError::BadRow { row: 3, .. })));
    }

    #[test]
    fn writing_over_an_existing_sequence() {
        let (_dir, path, scene) = written(FrameFormat::Png);
        let err = SequenceWriter::create(&path, &sensors(&scene), FrameFormat::Png).err().unwrap();
        assert!(matches!(err, SequenceError::OutputExists { .. }));
        assert!(Sequence::open(&path).is_ok(), "the existing sequence is untouched");
    }
}

/// Mutated `sensor.yaml` files are read or refused with an error, never a panic; what is read
/// writes back to a file that reads the same.
#[test]
fn fuzzed_sensor_yaml_is_read_or_refused() {
    let scene = small_scene(Preset::Distorted, 1, 2);
    let seeds: Vec<Vec<u8>> =
        sensors(&scene).iter().map(|(_, c)| formats::sensor_yaml::to_string(c).into_bytes()).collect();
    let budget = fixtures::fuzz::budget(std::time::Duration::from_secs(2));
    let path = Path::new("cam0/sensor.yaml");
    let report = fixtures::fuzz::fuzz("sensor_yaml", &seeds, budget, |input| {
        let Ok(config) = formats::sensor_yaml::parse(&String::from_utf8_lossy(input), path) else { return Ok(false) };
        let again = formats::sensor_yaml::parse(&formats::sensor_yaml::to_string(&config), path)
            .map_err(|e| format!("read, but its own writing is refused: {e}"))?;
        if again.camera != config.camera {
            return Err("read, but its own writing reads as another camera".into());
        }
        Ok(true)
    });
    eprintln!("{report}");
    assert!(report.accepted > 0, "{report}");
}

/// Mutated PNG and JPEG frames decode or give an error; none panics, and none allocates for
/// more pixels than its header admits to within a bound.
#[test]
fn fuzzed_frames_decode_or_are_refused() {
    let scene = small_scene(Preset::Single, 1, 1);
    let view = Renderer::new(&scene).render(0, 0);
    let seeds = vec![formats::encode_jpeg(&view.rgb, 80).unwrap(), {
        let mut png = Vec::new();
        view.rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        png
    }];
    let budget = fixtures::fuzz::budget(std::time::Duration::from_secs(2));
    let report = fixtures::fuzz::fuzz("frames", &seeds, budget, |input| match formats::decode_frame(input) {
        Ok((luma, _)) if u64::from(luma.width()) * u64::from(luma.height()) > formats::MAX_FRAME_PIXELS => {
            Err(format!("decoded a {}x{} frame", luma.width(), luma.height()))
        }
        Ok(_) => Ok(true),
        Err(e) if e.is_empty() => Err("an error without a message".into()),
        Err(_) => Ok(false),
    });
    eprintln!("{report}");
    assert!(report.accepted > 0, "{report}");
}

//! `ispace locate FILE.mcap --calibration cameras.json`: a fixture written as a ROS 2
//! recording (the `mcap` crate's writer, CDR `sensor_msgs/msg/CompressedImage` and
//! `CameraInfo` messages) gives the trajectory its ASL copy gives, bit for bit, and bad
//! invocations say what is missing. (Raw `Image` topics are read to the same pixels:
//! `formats/tests/mcap.rs`.)

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{Preset, Scene, SceneConfig};
use formats::mcap_input::{ImageMessage, sequence_to_mcap};
use formats::{FrameFormat, Sequence};
use ispace::fixture::write_fixture;
use ispace_core::Resolution;
use std::path::Path;
use std::process::{Command, Output};

fn locate(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ispace")).arg("locate").args(args).output().unwrap()
}

#[test]
fn an_mcap_recording_is_located_as_its_asl_copy() {
    let dir = tempfile::tempdir().unwrap();
    let config =
        SceneConfig { frames: 24, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    let seq = write_fixture(&scene, &dir.path().join("seq"), FrameFormat::JPEG, &|_| {}).unwrap();
    let sequence = Sequence::open(&seq).unwrap();
    let mcap = dir.path().join("run.mcap");
    sequence_to_mcap(&sequence, &mcap, &|_| ImageMessage::Compressed).unwrap();
    let calibration = dir.path().join("cameras.json");
    std::fs::write(&calibration, ispace::replay::cameras_json(&sequence).to_string()).unwrap();

    let from_asl = dir.path().join("asl.json");
    let output = locate(&[seq.as_os_str(), "--out".as_ref(), from_asl.as_os_str()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let from_mcap = dir.path().join("mcap.json");
    let output = locate(&[
        mcap.as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        from_mcap.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(stderr.contains("camera cam2 from /cam2/image_raw/compressed (24 frames)"), "{stderr}");
    let read = |p: &Path| -> serde_json::Value { serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap() };
    let (a, b) = (read(&from_asl), read(&from_mcap));
    assert_eq!(a["frames"].as_array().unwrap().len(), 24);
    assert!(a["frames"].as_array().unwrap().iter().any(|f| !f["robots"].as_array().unwrap().is_empty()));
    // The same trajectory: timestamps and ids equal, every number to 1e-9 (a run's parallel
    // sums may round in another order).
    assert_eq!(a["frames"].as_array().unwrap().len(), b["frames"].as_array().unwrap().len());
    for (fa, fb) in a["frames"].as_array().unwrap().iter().zip(b["frames"].as_array().unwrap()) {
        assert_eq!(fa["timestamp_ns"], fb["timestamp_ns"]);
        let (ra, rb) = (fa["robots"].as_array().unwrap(), fb["robots"].as_array().unwrap());
        assert_eq!(ra.len(), rb.len(), "{fa} vs {fb}");
        for (x, y) in ra.iter().zip(rb) {
            assert_eq!(x["id"], y["id"]);
            for key in ["position", "velocity", "angular_velocity"] {
                for k in 0..3 {
                    let (u, v) = (x[key][k].as_f64().unwrap(), y[key][k].as_f64().unwrap());
                    assert!((u - v).abs() < 1e-9, "{key}[{k}]: {u} from the folder, {v} from the MCAP");
                }
            }
        }
    }

    // Without the cameras, with a bad topic, or --calibration on a folder: clear errors.
    let output = locate(&[mcap.as_os_str(), "--out".as_ref(), from_mcap.as_os_str()]);
    assert!(String::from_utf8_lossy(&output.stderr).contains("needs the cameras: --calibration"));
    let output = locate(&[
        mcap.as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--topic".as_ref(),
        "cam0:/x".as_ref(),
    ]);
    assert!(String::from_utf8_lossy(&output.stderr).contains("expected CAMERA=/TOPIC"));
    let output = locate(&[seq.as_os_str(), "--calibration".as_ref(), calibration.as_os_str()]);
    assert!(String::from_utf8_lossy(&output.stderr).contains("are for MCAP recordings"));
}

/// `ispace locate SEQ --out run.mcap`: Foxglove's channels, read back with the `mcap` crate:
/// indexed, compressed chunks; the schemas and topics the viewer documents; one robot
/// message per frame-set and one image per camera and frame-set; and the robot's pose in
/// `/robots/poses` the trajectory JSON's, as the SDK's protobuf decodes it.
#[test]
fn a_run_written_as_mcap_holds_foxglove_channels_with_the_trajectory() {
    use foxglove::messages::{CompressedImage, PosesInFrame};
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let config =
        SceneConfig { frames: 20, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    let seq = write_fixture(&scene, &dir.path().join("seq"), FrameFormat::JPEG, &|_| {}).unwrap();
    let (json, run) = (dir.path().join("run.json"), dir.path().join("run.mcap"));
    for out in [&json, &run] {
        let output = locate(&[seq.as_os_str(), "--out".as_ref(), out.as_os_str()]);
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    }
    assert!(!dir.path().join("run.partial").exists());
    let trajectory: formats::json::TrajectoryJson = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let bytes = std::fs::read(&run).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    assert!(!summary.chunk_indexes.is_empty() && summary.chunk_indexes.iter().all(|c| c.compression == "zstd"));
    let mut topics: Vec<(String, String)> = summary
        .channels
        .values()
        .map(|c| (c.topic.clone(), c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default()))
        .collect();
    topics.sort();
    let mut expected = vec![
        ("/robots".to_owned(), "foxglove.SceneUpdate".to_owned()),
        ("/robots/poses".to_owned(), "foxglove.PosesInFrame".to_owned()),
        ("/tf".to_owned(), "foxglove.FrameTransforms".to_owned()),
    ];
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        expected.push((format!("/{camera}/calibration"), "foxglove.CameraCalibration".to_owned()));
        expected.push((format!("/{camera}/image"), "foxglove.CompressedImage".to_owned()));
    }
    expected.sort();
    assert_eq!(topics, expected);
    let (mut poses, mut images) = (Vec::new(), 0);
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        assert_eq!(message.channel.message_encoding, "protobuf");
        match message.channel.topic.as_str() {
            "/robots/poses" => poses.push((message.log_time, PosesInFrame::decode(&message.data[..]).unwrap())),
            "/cam2/image" => {
                let image = CompressedImage::decode(&message.data[..]).unwrap();
                assert_eq!((image.format.as_str(), image.frame_id.as_str()), ("jpeg", "cam2"));
                assert_eq!(image::load_from_memory(&image.data).unwrap().width(), 320);
                images += 1;
            }
            _ => {}
        }
    }
    assert_eq!(poses.len(), trajectory.frames.len());
    assert_eq!(images, trajectory.frames.len());
    let (frame, (log_time, message)) =
        trajectory.frames.iter().zip(&poses).find(|(f, _)| !f.robots.is_empty()).unwrap();
    assert_eq!(*log_time, frame.timestamp_ns);
    assert_eq!(message.frame_id, "world");
    // Two runs: equal to the last bits but for the order of parallel sums.
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
    let pose = &message.poses[0];
    let position = pose.position.as_ref().unwrap();
    assert!(close(&[position.x, position.y, position.z], &frame.robots[0].position), "{position:?}");
    let q = pose.orientation.as_ref().unwrap();
    assert!(close(&[q.x, q.y, q.z, q.w], &frame.robots[0].pose.orientation), "{q:?}");
}

//! MCAP recordings with ROS 2 schemas, written by the `mcap` crate's writer from a rendered
//! fixture, read back into a sequence: the same frames (JPEG bytes identical, raw pixels
//! identical), the same frame-sets; then one test per bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fixtures::{Preset, Renderer, Scene, SceneConfig};
use formats::mcap_input::{
    CAMERA_INFO, COMPRESSED_IMAGE, CompressedImage, Header, ImageMessage, McapError, Time, decode_cdr, encode_cdr,
    mcap_to_sequence, sequence_to_mcap,
};
use formats::sensor_yaml::SensorConfig;
use formats::{FrameFormat, Sequence, SequenceWriter};
use ispace_core::{FrameSource, Resolution};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A small JPEG sequence: 3 cameras, 10 frames.
fn written(dir: &Path) -> (PathBuf, Vec<(String, SensorConfig)>) {
    let config = SceneConfig {
        frames: 10,
        cameras: 3,
        resolution: Resolution { width: 96, height: 72 },
        ..SceneConfig::default()
    };
    let scene = Scene::preset(Preset::TwoRobots, &config).unwrap();
    let sensors: Vec<(String, SensorConfig)> = scene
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
        .collect();
    let writer = SequenceWriter::create(&dir.join("seq"), &sensors, FrameFormat::JPEG).unwrap();
    let renderer = Renderer::new(&scene);
    for frame in 0..scene.frames {
        for camera in 0..scene.cameras.len() {
            writer.write_frame(camera, scene.timestamp_ns(frame), &renderer.render(frame, camera).rgb).unwrap();
        }
    }
    (writer.finish().unwrap(), sensors)
}

fn raw_for_cam1(id: &str) -> ImageMessage {
    if id == "cam1" { ImageMessage::Raw } else { ImageMessage::Compressed }
}

#[test]
fn a_ros2_recording_reads_back_as_its_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, sensors) = written(dir.path());
    let asl = Sequence::open(&seq).unwrap();
    let mcap = dir.path().join("run.mcap");
    sequence_to_mcap(&asl, &mcap, &raw_for_cam1).unwrap();
    // The file as the mcap crate reads it: ROS 2 schemas, CDR channels.
    let bytes = std::fs::read(&mcap).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let schemas: Vec<String> = summary.schemas.values().map(|s| s.name.clone()).collect();
    assert!(schemas.contains(&COMPRESSED_IMAGE.to_owned()) && schemas.contains(&CAMERA_INFO.to_owned()), "{schemas:?}");
    assert!(summary.channels.values().all(|c| c.message_encoding == "cdr"));
    assert_eq!(summary.stats.unwrap().message_count, 60);

    let out = dir.path().join("from-mcap");
    let report = mcap_to_sequence(&mcap, &sensors, &[], &out).unwrap();
    assert_eq!(report.camera_infos_checked, 30);
    assert_eq!(
        report.cameras,
        [
            ("cam0".to_owned(), "/cam0/image_raw/compressed".to_owned(), 10),
            ("cam1".to_owned(), "/cam1/image_raw".to_owned(), 10),
            ("cam2".to_owned(), "/cam2/image_raw/compressed".to_owned(), 10)
        ]
    );
    let back = Sequence::open(&out).unwrap();
    assert_eq!(back.cameras(), asl.cameras());
    assert_eq!(back.frame_sets(), asl.frame_sets());
    for c in 0..3 {
        for (a, b) in asl.streams()[c].frames.iter().zip(&back.streams()[c].frames) {
            assert_eq!(a.timestamp_ns, b.timestamp_ns);
            if c == 1 {
                // Raw pixels: the decoded images are the same.
                assert_eq!(asl.load(c, a).unwrap(), back.load(c, b).unwrap());
            } else {
                assert_eq!(std::fs::read(&a.file).unwrap(), std::fs::read(&b.file).unwrap(), "JPEG bytes kept");
            }
        }
    }
    // Topics named explicitly: cam0 from another namespace.
    let out = dir.path().join("named");
    let renamed: Vec<(String, SensorConfig)> =
        sensors.iter().map(|(id, s)| (if id == "cam0" { "left".to_owned() } else { id.clone() }, s.clone())).collect();
    let report =
        mcap_to_sequence(&mcap, &renamed, &[("left".into(), "/cam0/image_raw/compressed".into())], &out).unwrap();
    assert_eq!(report.cameras[0], ("left".to_owned(), "/cam0/image_raw/compressed".to_owned(), 10));
}

/// A CDR message round trip, byte layout included (the header's alignment, the sequence
/// length).
/// A fisheye calibration travels as `equidistant` CameraInfo and is accepted back.
#[test]
fn a_fisheye_camera_info_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, sensors) = written(dir.path());
    let fisheye: Vec<(String, SensorConfig)> = sensors
        .iter()
        .map(|(id, s)| {
            let c = &s.camera;
            let d = ispace_core::Distortion::equidistant(-0.011, 0.05, -0.049, 0.0095);
            let camera = ispace_core::Camera::new(*c.intrinsics(), d, c.resolution(), *c.world_from_camera()).unwrap();
            (id.clone(), SensorConfig { camera, ..s.clone() })
        })
        .collect();
    // The same recording with fisheye lenses in its sensor.yaml files.
    for (id, config) in &fisheye {
        formats::sensor_yaml::write(&seq.join(id).join("sensor.yaml"), config).unwrap();
    }
    let fisheye_seq = Sequence::open(&seq).unwrap();
    let mcap = dir.path().join("fisheye.mcap");
    sequence_to_mcap(&fisheye_seq, &mcap, &raw_for_cam1).unwrap();
    let back = mcap_to_sequence(&mcap, &fisheye, &[], &dir.path().join("back")).unwrap();
    assert_eq!(back.cameras.len(), 3);
    assert_eq!(back.camera_infos_checked, 30);
    // The radial-tangential calibration does not take the fisheye CameraInfo.
    let err = mcap_to_sequence(&mcap, &sensors, &[], &dir.path().join("back2")).unwrap_err().to_string();
    assert!(err.contains("distortion") && err.contains("equidistant"), "{err}");
}

#[test]
fn cdr_messages_round_trip() {
    let image = CompressedImage {
        header: Header { stamp: Time { sec: 1_700_000_000, nanosec: 66_666_667 }, frame_id: "cam0".into() },
        format: "jpeg".into(),
        data: vec![0xff, 0xd8, 1, 2, 3],
    };
    let bytes = encode_cdr(&image).unwrap();
    assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
    // sec, nanosec, then the frame_id string: length 5 (with its NUL), "cam0\0".
    assert_eq!(&bytes[4..8], &1_700_000_000i32.to_le_bytes());
    assert_eq!(&bytes[8..12], &66_666_667u32.to_le_bytes());
    assert_eq!(&bytes[12..21], &[5, 0, 0, 0, b'c', b'a', b'm', b'0', 0]);
    assert_eq!(decode_cdr::<CompressedImage>(&bytes).unwrap(), image);
    assert!(decode_cdr::<CompressedImage>(&bytes[..bytes.len() - 2]).is_err());
    assert!(decode_cdr::<CompressedImage>(&[0, 1]).is_err());
    assert!(decode_cdr::<CompressedImage>(&[0, 7, 0, 0, 1]).unwrap_err().contains("not plain CDR"));
}

mod refused {
    use super::*;

    fn setup() -> (tempfile::TempDir, PathBuf, Vec<(String, SensorConfig)>, Sequence) {
        let dir = tempfile::tempdir().unwrap();
        let (seq, sensors) = written(dir.path());
        let asl = Sequence::open(&seq).unwrap();
        let mcap = dir.path().join("run.mcap");
        sequence_to_mcap(&asl, &mcap, &raw_for_cam1).unwrap();
        (dir, mcap, sensors, asl)
    }

    fn error(mcap: &Path, sensors: &[(String, SensorConfig)], topics: &[(String, String)]) -> String {
        let out = mcap.with_extension("out");
        let err = mcap_to_sequence(mcap, sensors, topics, &out).unwrap_err();
        assert!(!out.exists(), "nothing is left behind on an error");
        let text = err.to_string();
        assert!(text.contains(&mcap.display().to_string()), "the error names the file: {text}");
        text
    }

    #[test]
    fn a_calibration_that_disagrees_with_camera_info() {
        let (_dir, mcap, mut sensors, _) = setup();
        let c = &sensors[2].1.camera;
        let mut intrinsics = *c.intrinsics();
        intrinsics.fu *= 1.01;
        sensors[2].1.camera =
            ispace_core::Camera::new(intrinsics, *c.distortion(), c.resolution(), *c.world_from_camera()).unwrap();
        let err = error(&mcap, &sensors, &[]);
        assert!(err.contains("/cam2/camera_info") && err.contains("camera matrix K"), "{err}");
        // The same numbers under the other lens model are a different camera.
        let (_dir, mcap, mut sensors, _) = setup();
        let c = &sensors[1].1.camera;
        let fisheye = ispace_core::Distortion::equidistant(0.01, -0.002, 0.0, 0.0);
        sensors[1].1.camera =
            ispace_core::Camera::new(*c.intrinsics(), fisheye, c.resolution(), *c.world_from_camera()).unwrap();
        let err = error(&mcap, &sensors, &[]);
        assert!(err.contains("/cam1/camera_info") && err.contains("equidistant [0.01"), "{err}");
    }

    #[test]
    fn a_raw_image_of_the_wrong_size() {
        let (_dir, mcap, mut sensors, _) = setup();
        let c = &sensors[1].1.camera;
        sensors[1].1.camera = ispace_core::Camera::new(
            *c.intrinsics(),
            *c.distortion(),
            Resolution { width: 100, height: 72 },
            *c.world_from_camera(),
        )
        .unwrap();
        let err = error(&mcap, &sensors, &[]);
        // The camera_info of cam1 comes first in the file and already disagrees.
        assert!(err.contains("cam1") && (err.contains("image size") || err.contains("96x72")), "{err}");
    }

    #[test]
    fn missing_ambiguous_and_wrongly_named_topics() {
        let (_dir, mcap, sensors, _) = setup();
        let mut more = sensors.clone();
        more.push(("cam7".into(), sensors[0].1.clone()));
        let err = error(&mcap, &more, &[]);
        assert!(err.contains("no image topic for camera cam7") && err.contains("/cam1/image_raw"), "{err}");
        let err = error(&mcap, &sensors, &[("cam9".into(), "/x".into())]);
        assert!(err.contains("no camera cam9"), "{err}");
        let err = error(&mcap, &sensors, &[("cam0".into(), "/nothing/here".into())]);
        assert!(
            err.contains("no image topic for camera cam0") || err.contains("no image topic /nothing/here"),
            "{err}"
        );
        // cam0 named to cam2's topic: cam2's own namespace still gives cam2 that topic too?
        // No: a named topic belongs to the named camera only, and cam2 then has none.
        let err = error(&mcap, &sensors, &[("cam0".into(), "/cam2/image_raw/compressed".into())]);
        assert!(err.contains("no image topic for camera cam2"), "{err}");
    }

    #[test]
    fn two_image_topics_for_one_camera() {
        let (dir, _, sensors, asl) = setup();
        // A second recording with both the raw and the compressed topic of cam1.
        let mcap = dir.path().join("both.mcap");
        let file = std::fs::File::create(&mcap).unwrap();
        let mut writer = mcap::WriteOptions::new().profile("ros2").create(std::io::BufWriter::new(file)).unwrap();
        let schema = writer
            .add_schema(COMPRESSED_IMAGE, "ros2msg", b"std_msgs/Header header\nstring format\nuint8[] data\n")
            .unwrap();
        let metadata = BTreeMap::new();
        for topic in ["/cam1/image_raw/compressed", "/cam1/image/compressed"] {
            let channel = writer.add_channel(schema, topic, "cdr", &metadata).unwrap();
            let bytes = std::fs::read(&asl.streams()[1].frames[0].file).unwrap();
            let message = CompressedImage {
                header: Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: String::new() },
                format: "jpeg".into(),
                data: bytes,
            };
            let header =
                mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 1, publish_time: 1 };
            writer.write_to_known_channel(&header, &encode_cdr(&message).unwrap()).unwrap();
        }
        writer.finish().unwrap();
        drop(writer);
        let err = error(&mcap, &sensors[1..2], &[]);
        assert!(err.contains("camera cam1 has two image topics") && err.contains("--topic cam1="), "{err}");
    }

    #[test]
    fn a_truncated_or_foreign_file() {
        let (dir, mcap, sensors, _) = setup();
        let bytes = std::fs::read(&mcap).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = error(&cut, &sensors, &[]);
        assert!(err.contains("not a readable MCAP file"), "{err}");
        let text = dir.path().join("text.mcap");
        std::fs::write(&text, "not an mcap at all").unwrap();
        assert!(error(&text, &sensors, &[]).contains("not a readable MCAP file"));
        let err = mcap_to_sequence(&dir.path().join("absent.mcap"), &sensors, &[], &dir.path().join("o")).unwrap_err();
        assert!(matches!(err, McapError::Io { .. }), "{err}");
    }

    #[test]
    fn a_message_that_is_not_its_schema() {
        let (dir, _, sensors, _) = setup();
        let mcap = dir.path().join("garbage.mcap");
        let file = std::fs::File::create(&mcap).unwrap();
        let mut writer = mcap::WriteOptions::new().profile("ros2").create(std::io::BufWriter::new(file)).unwrap();
        let schema = writer.add_schema(COMPRESSED_IMAGE, "ros2msg", b"").unwrap();
        let channel = writer.add_channel(schema, "/cam0/image_raw/compressed", "cdr", &BTreeMap::new()).unwrap();
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 1, publish_time: 1 };
        writer.write_to_known_channel(&header, &[0, 1, 0, 0, 9, 9]).unwrap();
        writer.finish().unwrap();
        drop(writer);
        let err = error(&mcap, &sensors[..1], &[]);
        assert!(err.contains("topic /cam0/image_raw/compressed, message 0"), "{err}");
    }
}

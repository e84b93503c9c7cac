//! The HTTP API against a real server process on an ephemeral loopback port, with a real
//! HTTP client: a posted fixture processed and compared with its ground truth, every error
//! case answered with a problem, hostile archives refused, the token enforced, and a job
//! that survives `kill -9`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use fixtures::{EMPTY_FRAMES, Preset, Scene, SceneConfig};
use formats::FrameFormat;
use ispace::client::{Client, ClientError};
use ispace::fixture::write_fixture;
use ispace_core::FrameSource;
use ispace_core::Resolution;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::Server;

fn fixture(dir: &Path, frames: usize) -> PathBuf {
    let config = SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    write_fixture(&scene, &dir.join("seq"), FrameFormat::Png, &|_| {}).unwrap()
}

fn wait_for(client: &Client, id: &str, until: &dyn Fn(&serde_json::Value) -> bool) -> serde_json::Value {
    let started = Instant::now();
    loop {
        let job = client.get(&format!("/sequences/{id}")).unwrap();
        if until(&job) {
            return job;
        }
        assert!(started.elapsed() < Duration::from_secs(300), "job {id} stuck: {job}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Posts every frame-set of `sequence`, in order and at the recording's rate, as a live feed
/// would send them, waiting after the training frame-sets until the training is done (as a
/// live feed's first second would; a loaded test machine is slower than 15 Hz).
fn feed_live(client: &Client, sequence: &formats::Sequence) {
    let period = Duration::from_nanos(sequence.frame_period_ns().unwrap());
    for (k, index) in sequence.frame_sets().iter().enumerate() {
        std::thread::sleep(period);
        if k == pipeline::live::LIVE_TRAINING_FRAME_SETS {
            let started = Instant::now();
            while client.get("/live").unwrap()["state"] != "tracking" {
                assert!(started.elapsed() < Duration::from_secs(60), "training never finished");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        let files: Vec<(String, Vec<u8>)> = index
            .frames
            .iter()
            .enumerate()
            .filter_map(|(c, f)| {
                let stream = &sequence.streams()[c];
                Some((stream.id.clone(), std::fs::read(&stream.frames[(*f)?].file).unwrap()))
            })
            .collect();
        let parts: Vec<(&str, &[u8])> = files.iter().map(|(id, data)| (id.as_str(), data.as_slice())).collect();
        client.post_frameset(index.timestamp_ns, &parts).unwrap();
    }
}

/// The live robots under `/robots` whose timestamp passes `wanted`, once there are some
/// (within two minutes, else the test fails with `missing`).
fn wait_for_live_robots(client: &Client, wanted: &dyn Fn(u64) -> bool, missing: &str) -> Vec<serde_json::Value> {
    let started = Instant::now();
    loop {
        let robots = client.get("/robots").unwrap();
        let live: Vec<serde_json::Value> = robots
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["source"] == "live" && r["timestamp_ns"].as_u64().is_some_and(wanted))
            .cloned()
            .collect();
        if !live.is_empty() {
            return live;
        }
        assert!(started.elapsed() < Duration::from_secs(120), "{missing}: {robots}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn status_of(result: Result<serde_json::Value, ClientError>) -> u16 {
    match result {
        Err(ClientError::Status { status, .. }) => status,
        other => panic!("expected an error status, got {other:?}"),
    }
}

#[test]
fn a_posted_sequence_is_processed_and_matches_its_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 24);
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    assert_eq!(client.get("/health").unwrap()["status"], "ok");
    // A key another tool wrote into one camera's sensor.yaml: named in the answer, ignored.
    let yaml = seq.join("cam1").join("sensor.yaml");
    let text = std::fs::read_to_string(&yaml).unwrap();
    std::fs::write(&yaml, format!("{text}timeshift_cam_imu: 0.002\n")).unwrap();
    // A EuRoC IMU folder beside the cameras: skipped, and said so.
    std::fs::create_dir(seq.join("imu0")).unwrap();
    std::fs::write(seq.join("imu0/sensor.yaml"), "sensor_type: imu\nrate_hz: 200\ngyroscope_noise_density: 1.7e-4\n")
        .unwrap();
    std::fs::write(seq.join("imu0/data.csv"), "#timestamp [ns],w_RS_S_x [rad s^-1]\n1,0.1\n").unwrap();
    let posted = client.post_sequence(&seq, &|_| {}).unwrap();
    let warnings: Vec<&str> = posted["warnings"].as_array().unwrap().iter().filter_map(|w| w.as_str()).collect();
    assert_eq!(warnings.len(), 2, "{posted}");
    assert!(warnings[0].contains("`timeshift_cam_imu`") && warnings[0].contains("cam1"), "{posted}");
    assert!(warnings[1].contains("imu0 (imu)") && warnings[1].contains("not a camera"), "{posted}");
    let id = posted["id"].as_str().unwrap().to_owned();
    let job = wait_for(&client, &id, &|j| j["state"] == "done" || j["state"] == "failed");
    assert_eq!(job["state"], "done", "{job}");
    assert_eq!(job["frames_done"], 24);
    let truth = &job["summary"]["ground_truth"];
    assert_eq!(truth["id_switches"], 0, "{job}");
    assert!(truth["position_rmse_xy_m"].as_f64().unwrap() < 0.04, "{job}");
    let trajectory = client.get(&format!("/sequences/{id}/trajectory")).unwrap();
    assert_eq!(trajectory["frames"].as_array().unwrap().len(), 24);
    // The same as CSV and as one robot's TUM, for evaluation tools.
    let typed: formats::json::TrajectoryJson = serde_json::from_value(trajectory.clone()).unwrap();
    let csv = client.get_text(&format!("/sequences/{id}/trajectory?format=csv")).unwrap();
    let from_csv = formats::trajectory_files::parse_trajectory_csv(&csv).unwrap();
    assert_eq!(
        from_csv.frames.iter().map(|f| f.robots.len()).sum::<usize>(),
        typed.frames.iter().map(|f| f.robots.len()).sum::<usize>()
    );
    let tum = client.get_text(&format!("/sequences/{id}/trajectory?format=tum&robot=1")).unwrap();
    assert_eq!(tum, formats::trajectory_files::tum(&typed, 1));
    assert!(!formats::trajectory_files::parse_tum(&tum).unwrap().is_empty());
    let refused = client.get_text(&format!("/sequences/{id}/trajectory?format=tum")).unwrap_err().to_string();
    assert!(refused.contains("400") && refused.contains("robots: 1"), "{refused}");
    assert_eq!(status_of(client.get(&format!("/sequences/{id}/trajectory?format=tum&robot=9"))), 404);
    assert_eq!(status_of(client.get(&format!("/sequences/{id}/trajectory?format=xml"))), 400);
    // A recording's robots are not in the space now: /robots is the live tracker's.
    assert!(client.get("/robots").unwrap().as_array().unwrap().is_empty());
    assert_eq!(client.get("/sequences").unwrap().as_array().unwrap().len(), 1);
}

#[test]
fn bad_requests_get_problems_and_the_server_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, &[]);
    let client = server.client(None);
    assert_eq!(status_of(client.get("/sequences/nope")), 404);
    assert_eq!(status_of(client.get("/sequences/nope/trajectory")), 404);
    assert_eq!(status_of(client.get("/robots/7")), 404);
    assert_eq!(status_of(client.get("/no/such/endpoint")), 404);
    assert_eq!(status_of(client.get("/cameras")), 404);
    // Problems are application/problem+json.
    let response = ureq::get(&format!("{}/api/v1/sequences/nope", server.url))
        .config()
        .http_status_as_error(false)
        .build()
        .call()
        .unwrap();
    assert_eq!(response.headers()["content-type"], "application/problem+json");

    // Camera arrays: malformed JSON, a NaN, then a valid one.
    let put = |body: &str| -> u16 {
        ureq::put(&format!("{}/api/v1/cameras", server.url))
            .config()
            .http_status_as_error(false)
            .build()
            .header("Content-Type", "application/json")
            .send(body)
            .unwrap()
            .status()
            .as_u16()
    };
    assert_eq!(put("{not json"), 400);
    let camera = |fu: &str, r00: &str| {
        format!(
            r#"{{"cameras": [{{"id": "cam0", "T_BS": {{"cols": 4, "rows": 4, "data": [{r00},0,0,0, 0,1,0,0, 0,0,1,2, 0,0,0,1]}},
            "resolution": [640, 480], "camera_model": "pinhole", "intrinsics": [{fu}, 500, 320, 240],
            "distortion_model": "radial-tangential", "distortion_coefficients": [0, 0, 0, 0]}}]}}"#
        )
    };
    // JSON has no NaN: a non-finite number is a malformed body; a scaled rotation and a
    // negative focal length are refused by the camera model.
    assert_eq!(put(&camera("1e999", "1")), 400);
    assert_eq!(put(&camera("500", "2")), 422);
    assert_eq!(put(&camera("-5", "1")), 422);
    assert_eq!(put(&camera("500", "1")), 200);
    assert_eq!(client.get("/cameras").unwrap()["cameras"][0]["id"], "cam0");
    // Keys another tool wrote are kept, ignored, and named once each in the answer.
    let extra =
        camera("500", "1").replace(r#""id": "cam0","#, r#""id": "cam0", "camera_name": "left", "rostopic": "/cam0","#);
    let answer: serde_json::Value = ureq::put(&format!("{}/api/v1/cameras", server.url))
        .header("Content-Type", "application/json")
        .send(extra.as_str())
        .unwrap()
        .body_mut()
        .read_json()
        .unwrap();
    let warnings: Vec<&str> = answer["warnings"].as_array().unwrap().iter().filter_map(|w| w.as_str()).collect();
    assert_eq!(warnings.len(), 2, "{answer}");
    assert!(warnings.iter().any(|w| w.contains("`camera_name`") && w.contains("cam0")), "{answer}");
    assert_eq!(answer["cameras"][0]["id"], "cam0");

    // Hostile and broken archives.
    let raw_tar = |name: &str, kind: tar::EntryType, data: &[u8]| -> Vec<u8> {
        let mut builder = tar::Builder::new(Vec::new());
        let mut header = tar::Header::new_gnu();
        header.set_size(data.len() as u64);
        header.set_entry_type(kind);
        header.set_mode(0o644);
        header.as_old_mut().name[..name.len()].copy_from_slice(name.as_bytes());
        if kind == tar::EntryType::Symlink {
            header.set_link_name("/etc/passwd").unwrap();
        }
        header.set_cksum();
        builder.append(&header, data).unwrap();
        builder.into_inner().unwrap()
    };
    let whole = raw_tar("seq/cam0/data.csv", tar::EntryType::Regular, &[b'x'; 2000]);
    for (what, body) in [
        ("dot-dot", raw_tar("../escape.txt", tar::EntryType::Regular, b"x")),
        ("absolute", raw_tar("/tmp/escape.txt", tar::EntryType::Regular, b"x")),
        ("symlink", raw_tar("seq/link", tar::EntryType::Symlink, b"")),
        ("truncated", whole[..1200].to_vec()),
        ("not a sequence", whole.clone()),
        ("not a tar", b"hello".to_vec()),
    ] {
        let status = status_of(client.post_stream("/sequences", "application/x-tar", &mut body.as_slice()));
        assert!((400..500).contains(&status), "{what}: {status}");
    }
    assert!(!dir.path().join("escape.txt").exists() && !data.join("escape.txt").exists());
    assert!(!Path::new("/tmp/escape.txt").exists());
    // Nothing was queued and no staging folder is left.
    assert!(client.get("/sequences").unwrap().as_array().unwrap().is_empty());
    assert_eq!(std::fs::read_dir(data.join("jobs")).unwrap().count(), 0);
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 0);
    assert_eq!(client.get("/health").unwrap()["status"], "ok");
}

#[test]
fn oversized_bodies_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--max-sequence-mib", "1", "--max-body-mib", "1"]);
    // Far more than the socket buffers hold, so the client is still sending when the server
    // refuses: it must get the 413, not a broken pipe. Chunked (the limit is found while
    // streaming) and with a length (refused before reading).
    let big = vec![0u8; 24 << 20];
    for _ in 0..3 {
        let client = server.client(None);
        assert_eq!(status_of(client.post_stream("/sequences", "application/x-tar", &mut big.as_slice())), 413);
        assert_eq!(status_of(client.post_bytes("/sequences", "application/x-tar", &big)), 413);
        assert_eq!(status_of(client.post_bytes("/framesets", "application/json", &big)), 413);
    }
    assert_eq!(server.client(None).get("/health").unwrap()["status"], "ok");
}

#[test]
fn requests_need_the_token_and_open_binds_need_one() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--token", "s3cret"]);
    let anonymous = server.client(None);
    assert_eq!(anonymous.get("/health").unwrap()["status"], "ok");
    assert_eq!(status_of(anonymous.get("/robots")), 401);
    assert_eq!(server.client(Some("s3cret")).get("/robots").unwrap().as_array().map(Vec::len), Some(0));
    assert_eq!(status_of(anonymous.post_stream("/sequences", "application/x-tar", &mut &b"x"[..])), 401);
    assert_eq!(
        status_of(server.client(Some("wrong")).post_stream("/sequences", "application/x-tar", &mut &b"x"[..])),
        401
    );
    // With the token the request reaches the handler (and fails there: not a tar).
    assert_eq!(
        status_of(server.client(Some("s3cret")).post_stream("/sequences", "application/x-tar", &mut &b"x"[..])),
        400
    );

    let output = Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["serve", "--bind", "0.0.0.0:0", "--data", dir.path().join("open").to_str().unwrap()])
        .env_remove("ISPACE_TOKEN")
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("token"), "{}", String::from_utf8_lossy(&output.stderr));
}

#[test]
fn a_job_killed_mid_way_finishes_after_a_restart_and_earlier_results_stay() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let short = fixture(&dir.path().join("a"), 14);
    let long = fixture(&dir.path().join("b"), 40);
    let first_id;
    let second_id;
    {
        let mut server = Server::start(&data, &[]);
        let client = server.client(None);
        first_id = client.post_sequence(&short, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
        wait_for(&client, &first_id, &|j| j["state"] == "done");
        second_id = client.post_sequence(&long, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
        wait_for(&client, &second_id, &|j| j["state"] == "running" && j["frames_done"].as_u64().unwrap() >= 3);
        // SIGKILL: no chance to clean up.
        server.kill();
    }
    let server = Server::start(&data, &[]);
    let client = server.client(None);
    let job = wait_for(&client, &second_id, &|j| j["state"] == "done" || j["state"] == "failed");
    assert_eq!(job["state"], "done", "{job}");
    assert_eq!(
        client.get(&format!("/sequences/{second_id}/trajectory")).unwrap()["frames"].as_array().unwrap().len(),
        40
    );
    let first = client.get(&format!("/sequences/{first_id}")).unwrap();
    assert_eq!(first["state"], "done");
    assert_eq!(
        client.get(&format!("/sequences/{first_id}/trajectory")).unwrap()["frames"].as_array().unwrap().len(),
        14
    );
}

/// Binary silhouettes posted as a recording (black while the room is empty: constant frames,
/// which used to panic the job worker and leave every later upload refused), then a good
/// recording: each job ends, the worker goes on.
#[test]
fn a_sequence_of_constant_frames_does_not_stop_the_worker() {
    let dir = tempfile::tempdir().unwrap();
    let good = fixture(&dir.path().join("a"), 16);
    let masks = common::masks_sequence(&good, &dir.path().join("masks"));
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let first = client.post_sequence(&masks, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
    let job = wait_for(&client, &first, &|j| j["state"] == "done" || j["state"] == "failed");
    assert!(job["state"] == "done" || job["error"].as_str().is_some_and(|e| !e.is_empty()), "{job}");
    let second = client.post_sequence(&good, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
    let job = wait_for(&client, &second, &|j| j["state"] == "done" || j["state"] == "failed");
    assert_eq!(job["state"], "done", "{job}");
    assert_eq!(job["summary"]["ground_truth"]["false_robots"], 0, "{job}");
    // The same masks, said to be masks: silhouettes as they are, the robot found throughout.
    let third =
        client.post_sequence_to("/sequences?input=masks", &masks, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
    let job = wait_for(&client, &third, &|j| j["state"] == "done" || j["state"] == "failed");
    assert_eq!(job["state"], "done", "{job}");
    let truth = &job["summary"]["ground_truth"];
    assert_eq!((truth["missed"].as_u64(), truth["false_robots"].as_u64()), (Some(0), Some(0)), "{job}");
    let error = client.post_sequence_to("/sequences?input=depth", &masks, &|_| {}).unwrap_err();
    assert!(matches!(error, ClientError::Status { status: 400, .. }), "{error:?}");
}

/// A job that the server keeps dying in (killed twice while running it) is failed with that
/// reason at the next start instead of being run again at every start.
#[test]
fn a_job_that_keeps_killing_the_server_is_not_run_forever() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let long = fixture(&dir.path().join("b"), 40);
    let id;
    {
        let mut server = Server::start(&data, &[]);
        let client = server.client(None);
        id = client.post_sequence(&long, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
        wait_for(&client, &id, &|j| j["state"] == "running" && j["frames_done"].as_u64().unwrap() >= 2);
        server.kill();
    }
    {
        // Forgiven once: it runs again.
        let mut server = Server::start(&data, &[]);
        let client = server.client(None);
        wait_for(&client, &id, &|j| j["state"] == "running" && j["frames_done"].as_u64().unwrap() >= 2);
        server.kill();
    }
    let server = Server::start(&data, &[]);
    let client = server.client(None);
    let job = client.get(&format!("/sequences/{id}")).unwrap();
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("not run again"), "{job}");
}

#[test]
fn live_frame_sets_are_tracked_and_bad_ones_refused() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 30);
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let sequence = formats::Sequence::open(&seq).unwrap();
    let one_frame = std::fs::read(&sequence.streams()[0].frames[0].file).unwrap();
    // No camera array yet.
    assert_eq!(status_of(client.post_frameset(1, &[("cam0", &one_frame)])), 409);
    assert_eq!(status_of(client.post_bytes("/background", "application/json", b"")), 409);
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    // The user says the room is empty now: the first ten frame-sets (the fixture's empty
    // room) are the background, trained on as such. Bad requests first.
    for bad in [&b"{\"frame_sets\": 1}"[..], b"{\"frame_sets\": 100000}", b"{\"frames\": 10}", b"[1"] {
        assert_eq!(status_of(client.post_bytes("/background", "application/json", bad)), 400);
    }
    let answer = client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();
    assert_eq!(answer["frame_sets"], EMPTY_FRAMES);
    let started = Instant::now();
    while client.get("/live").unwrap()["need"] != EMPTY_FRAMES {
        assert!(started.elapsed() < Duration::from_secs(10), "{}", client.get("/live").unwrap());
        std::thread::sleep(Duration::from_millis(20));
    }
    // Wrong camera name, wrong size, not an image, no timestamp.
    assert_eq!(status_of(client.post_frameset(1, &[("cam9", &one_frame)])), 422);
    let small = {
        let mut bytes = Vec::new();
        image::GrayImage::new(16, 16).write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).unwrap();
        bytes
    };
    assert_eq!(status_of(client.post_frameset(1, &[("cam0", &small)])), 422);
    assert_eq!(status_of(client.post_frameset(1, &[("cam0", b"not an image")])), 422);
    feed_live(&client, &sequence);
    let truth = sequence.ground_truth().unwrap().unwrap();
    // Frame-sets posted faster than they are processed are skipped (real time), so wait for
    // a recent one rather than a particular one.
    let recent = sequence.frame_sets()[18].timestamp_ns;
    let robots = wait_for_live_robots(&client, &|t| t >= recent, "no recent live robots");
    let robot = &robots[0];
    let row = truth.iter().find(|r| Some(r.timestamp_ns) == robot["timestamp_ns"].as_u64()).unwrap();
    let error = ((robot["position"][0].as_f64().unwrap() - row.position_m[0]).powi(2)
        + (robot["position"][1].as_f64().unwrap() - row.position_m[1]).powi(2))
    .sqrt();
    assert!(error < 0.05, "live position {} m off", error);
    assert_eq!(client.get("/live").unwrap()["state"], "tracking");
    // The occupancy grid's floor projection holds the robot's footprint.
    let occupancy = client.get("/occupancy").unwrap();
    let cell = occupancy["cell_m"].as_f64().unwrap();
    let cells = occupancy["cells"].as_array().unwrap();
    let area = cells.len() as f64 * cell * cell;
    assert!((0.1..0.6).contains(&area), "floor area {area} m^2 for a 0.45 x 0.35 m robot");
    let id = robot["id"].as_u64().unwrap();
    assert_eq!(client.get(&format!("/robots/{id}")).unwrap()["id"], id);
    let history = client.get(&format!("/robots/{id}/trajectory?since=0")).unwrap();
    assert!(history.as_array().unwrap().len() >= 3, "{history}");
    let since = history[1]["timestamp_ns"].as_u64().unwrap();
    let later = client.get(&format!("/robots/{id}/trajectory?since={since}")).unwrap();
    // The points after `since`: those of the first answer from its third on, then any the
    // live tracker has added since (it keeps processing between the two requests).
    let (history, later) = (history.as_array().unwrap(), later.as_array().unwrap());
    let times = |points: &[serde_json::Value]| -> Vec<u64> {
        points.iter().map(|p| p["timestamp_ns"].as_u64().unwrap()).collect()
    };
    let (expected, got) = (times(&history[2..]), times(later));
    assert!(got.len() >= expected.len(), "{got:?} after {since}, expected {expected:?} first");
    assert_eq!(&got[..expected.len()], &expected[..]);
    assert!(got.iter().all(|t| *t > since));
}

/// Frames posted camera by camera, as cameras on their own machines would send them: in a
/// different camera order every frame-set, cam2 dropping a frame, cam1 late past the
/// deadline once. The server groups them into the recording's frame-sets, tracks the robot
/// as from whole frame-sets, and `GET /live` counts the late and missing frames. The
/// deadline is 400 ms (`--sync-deadline-ms`), not 1.5 periods: beside this binary's other
/// servers on a loaded test machine, a frame's decoding was starved past 100 ms.
#[test]
fn live_frames_posted_camera_by_camera_are_synchronised() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 30);
    let deadline = Duration::from_millis(400);
    let server = Server::start(&dir.path().join("data"), &["--sync-deadline-ms", "400"]);
    let client = server.client(None);
    let sequence = formats::Sequence::open(&seq).unwrap();
    let frame = |c: usize, k: usize| std::fs::read(&sequence.streams()[c].frames[k].file).unwrap();
    let t = |k: usize| sequence.streams()[0].frames[k].timestamp_ns;
    assert_eq!(status_of(client.post_camera_frame("cam0", t(0), &frame(0, 0))), 409, "no cameras yet");
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();
    assert_eq!(status_of(client.post_camera_frame("cam9", t(0), &frame(0, 0))), 404);
    assert_eq!(status_of(client.post_camera_frame("cam0", t(0), b"not an image")), 422);
    assert_eq!(status_of(client.post_bytes("/cameras/cam0/frames", "image/png", &frame(0, 0))), 400, "no timestamp");
    let small = {
        let mut bytes = Vec::new();
        image::GrayImage::new(16, 16).write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).unwrap();
        bytes
    };
    assert_eq!(status_of(client.post_camera_frame("cam0", t(0), &small)), 422);
    let cameras = sequence.streams().len();
    let period = Duration::from_nanos(sequence.frame_period_ns().unwrap());
    let (dropped, late) = ((2, 15), (1, 20));
    for k in 0..sequence.frame_count(0) {
        std::thread::sleep(period);
        if k == EMPTY_FRAMES {
            let started = Instant::now();
            while client.get("/live").unwrap()["state"] != "tracking" {
                assert!(started.elapsed() < Duration::from_secs(60), "training never finished");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        // The cameras post at once, each from its own thread as cameras on their own
        // machines do (one after the other, a loaded test machine's decoding of the first
        // frames can take the last past the deadline).
        let answers: Vec<serde_json::Value> = std::thread::scope(|scope| {
            let posts: Vec<_> = (0..cameras)
                .filter(|&c| (c, k) != dropped && (c, k) != late)
                .map(|c| {
                    let (client, id, bytes) = (&client, &sequence.streams()[c].id, frame(c, k));
                    scope.spawn(move || client.post_camera_frame(id, t(k), &bytes).unwrap())
                })
                .collect();
            posts.into_iter().map(|p| p.join().unwrap()).collect()
        });
        for answer in answers {
            assert_eq!(answer["late"], false, "{answer}");
        }
        if k == late.1 {
            // Past the deadline: its frame-set has gone without it.
            std::thread::sleep(deadline * 2);
            let answer = client.post_camera_frame(&sequence.streams()[late.0].id, t(k), &frame(late.0, k)).unwrap();
            assert_eq!(answer["late"], true, "{answer}");
        }
    }
    // A camera's timestamps must increase.
    assert_eq!(status_of(client.post_camera_frame("cam0", t(3), &frame(0, 3))), 409);
    let truth = sequence.ground_truth().unwrap().unwrap();
    let last = t(sequence.frame_count(0) - 1);
    let robots = wait_for_live_robots(&client, &|ts| ts >= last, "the last frame-set was never located");
    let robot = &robots[0];
    let row = truth
        .iter()
        .find(|r| Some(r.timestamp_ns) == robot["timestamp_ns"].as_u64())
        .expect("a recorded frame-set's time");
    let error = ((robot["position"][0].as_f64().unwrap() - row.position_m[0]).powi(2)
        + (robot["position"][1].as_f64().unwrap() - row.position_m[1]).powi(2))
    .sqrt();
    assert!(error < 0.05, "live position {error} m off");
    let live = client.get("/live").unwrap();
    let sync = &live["sync"];
    assert_eq!(sync["deadline_ms"], 400.0, "{live}");
    assert_eq!(sync["cameras"]["cam1"]["late"], 1, "{live}");
    assert!(sync["cameras"]["cam1"]["missing"].as_u64().unwrap() >= 1, "{live}");
    assert!(sync["cameras"]["cam2"]["missing"].as_u64().unwrap() >= 1, "{live}");
    assert_eq!(sync["cameras"]["cam0"]["missing"], 0, "{live}");
    assert_eq!(sync["cameras"]["cam0"]["received"], sequence.frame_count(0), "{live}");
    assert!((sync["period_ms"].as_f64().unwrap() - 66.667).abs() < 0.01, "{live}");
    assert_eq!(sync["spread_ms"]["max"], 0.0, "the fixture's cameras are synchronised: {live}");
    assert_eq!(live["stats"]["received"], sequence.frame_count(0), "one frame-set per recorded instant: {live}");
}

/// A ROS 2 MCAP recording posted as a job takes the server's cameras; without them it is
/// a 409, and a truncated one a 422 that names no server path.
#[test]
fn a_posted_mcap_recording_is_processed_with_the_servers_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 24);
    let sequence = formats::Sequence::open(&seq).unwrap();
    let mcap = dir.path().join("run.mcap");
    formats::mcap_input::sequence_to_mcap(&sequence, &mcap, &|_| formats::mcap_input::ImageMessage::Compressed)
        .unwrap();
    let bytes = std::fs::read(&mcap).unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    assert_eq!(status_of(client.post_bytes("/sequences", "application/octet-stream", &bytes)), 409);
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    let err = client.post_bytes("/sequences", "application/octet-stream", &bytes[..bytes.len() / 2]).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("422") && text.contains("the upload") && !text.contains("uploads/"), "{text}");
    let posted = client.post_bytes("/sequences", "application/octet-stream", &bytes).unwrap();
    let id = posted["id"].as_str().unwrap().to_owned();
    let job = wait_for(&client, &id, &|j| j["state"] == "done" || j["state"] == "failed");
    assert_eq!(job["state"], "done", "{job}");
    let trajectory = client.get(&format!("/sequences/{id}/trajectory")).unwrap();
    let frames = trajectory["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 24);
    assert!(frames.iter().any(|f| !f["robots"].as_array().unwrap().is_empty()), "{trajectory}");
}

#[test]
fn every_documented_endpoint_is_routed() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let document = server.client(None).get("/openapi.json").unwrap();
    assert_eq!(document["openapi"], "3.1.0");
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    let operations = ispace::api::operations();
    assert!(operations.len() >= 27, "{operations:?}");
    for (method, path) in &operations {
        let operation = &document["paths"][path.as_str()][method.to_lowercase().as_str()];
        assert!(operation["responses"].is_object(), "{method} {path}");
        // Schemas, not just names: every JSON answer of a 2xx refers to one or is one.
        if path == "/api/v1/events" {
            continue; // a stream that does not end
        }
        let url = format!("{}{}", server.url, path.replace("{id}", "x"));
        let response = match method.as_str() {
            "GET" => agent.get(&url).call(),
            "DELETE" => agent.delete(&url).call(),
            "PUT" => agent.put(&url).send("{}"),
            _ => agent.post(&url).send("{}"),
        }
        .unwrap();
        let status = response.status().as_u16();
        let body = response.into_body().read_to_string().unwrap();
        assert!(!body.contains("no such endpoint") && status != 405, "{method} {path} is not routed: {status}");
    }
    // The types' schemas are in it, with their fields.
    let schemas = &document["components"]["schemas"];
    for (schema, field) in [
        ("RobotStatus", "position"),
        ("JobRecord", "frames_done"),
        ("TrajectoryJson", "frames"),
        ("ProblemJson", "detail"),
    ] {
        assert!(
            schemas[schema]["properties"][field].is_object() || schemas[schema]["allOf"].is_array(),
            "{schema}: {}",
            schemas[schema]
        );
    }
    let robot = &document["paths"]["/api/v1/robots/{id}"]["get"];
    assert_eq!(
        robot["responses"]["200"]["content"]["application/json"]["schema"]["$ref"],
        "#/components/schemas/RobotStatus"
    );
    assert_eq!(robot["security"][0]["bearer"], serde_json::json!([]));
    assert!(document["paths"]["/api/v1/health"]["get"]["security"].is_null());
    // A document a client generator takes: checked by the OpenAPI project's validator
    // (PyPI's openapi-spec-validator; `.ci/run` installs it and requires the check).
    let file = dir.path().join("openapi.json");
    std::fs::write(&file, document.to_string()).unwrap();
    match Command::new("python3").args(["-m", "openapi_spec_validator"]).arg(&file).output() {
        Ok(out) if out.status.success() => {}
        Ok(out) if String::from_utf8_lossy(&out.stderr).contains("No module named") => {
            assert!(
                std::env::var_os("ISPACE_REQUIRE_OPENAPI_VALIDATOR").is_none(),
                "openapi-spec-validator is missing"
            );
            eprintln!("skipped: openapi-spec-validator is not installed (pip install openapi-spec-validator)");
        }
        Ok(out) => panic!(
            "the document is not valid OpenAPI: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => eprintln!("skipped: no python3 ({e})"),
    }
}

/// With a token, every endpoint of the table but `/health` and `/login` refuses a request
/// with no credentials or a wrong token (401); the read-only token reads (GET) and is
/// refused anything else (403); the full token passes. Wrong tokens past ten a minute from
/// one address are answered 429, the right one included, and `/health` stays open.
#[test]
fn every_endpoint_needs_the_token_and_the_read_only_token_only_reads() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--token", "full-token", "--read-token", "read-token"]);
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into();
    let call = |method: &str, path: &str, token: Option<&str>| -> u16 {
        let url = format!("{}{}", server.url, path.replace("{id}", "x"));
        let auth = token.map(|t| format!("Bearer {t}"));
        let response = match method {
            "get" => {
                let mut request = agent.get(&url);
                if let Some(auth) = &auth {
                    request = request.header("Authorization", auth);
                }
                request.call()
            }
            other => {
                let mut request = match other {
                    "delete" => agent.delete(&url).force_send_body(),
                    "put" => agent.put(&url),
                    _ => agent.post(&url),
                };
                if let Some(auth) = &auth {
                    request = request.header("Authorization", auth);
                }
                request.send("{}")
            }
        }
        .unwrap();
        // The event stream does not end: its status is enough.
        response.status().as_u16()
    };
    let mut wrong_tokens = 0;
    for (method, path) in ispace::api::operations() {
        let method = method.to_lowercase();
        let (method, path) = (method.as_str(), path.as_str());
        if path == "/api/v1/health" || path == "/api/v1/login" {
            assert_ne!(call(method, path, None), 401, "{method} {path} is open");
            continue;
        }
        assert_eq!(call(method, path, None), 401, "{method} {path} without a token");
        if wrong_tokens < 8 {
            assert_eq!(call(method, path, Some("full-tokeN")), 401, "{method} {path} with a wrong token");
            wrong_tokens += 1;
        }
        let read = call(method, path, Some("read-token"));
        if method == "get" {
            assert!(![401, 403].contains(&read), "{method} {path} with the read-only token: {read}");
        } else {
            assert_eq!(read, 403, "{method} {path} with the read-only token");
        }
        let full = call(method, path, Some("full-token"));
        assert!(![401, 403].contains(&full), "{method} {path} with the token: {full}");
    }
    // The login gives the page a session cookie of the token's role.
    let login = agent.post(&format!("{}/api/v1/login", server.url)).send(r#"{"token": "read-token"}"#).unwrap();
    assert_eq!(login.status().as_u16(), 200);
    let cookie = login.headers().get("set-cookie").unwrap().to_str().unwrap().to_owned();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
    let session = cookie.split(';').next().unwrap().to_owned();
    let with_cookie = |method: &str| {
        let url = format!("{}/api/v1/robots", server.url);
        let response = match method {
            "get" => agent.get(&url).header("Cookie", &session).call(),
            _ => agent.post(&format!("{}/api/v1/framesets", server.url)).header("Cookie", &session).send("{}"),
        };
        response.unwrap().status().as_u16()
    };
    assert_eq!(with_cookie("get"), 200);
    assert_eq!(with_cookie("post"), 403, "a read-only session cannot post");
    // Past ten refused tokens a minute, the address is answered 429, the right token too.
    for _ in wrong_tokens..10 {
        assert_eq!(call("get", "/api/v1/robots", Some("guess")), 401);
    }
    assert_eq!(call("get", "/api/v1/robots", Some("guess")), 429);
    assert_eq!(call("get", "/api/v1/robots", Some("full-token")), 429);
    assert_eq!(call("get", "/api/v1/health", None), 200);
}

/// SIGTERM (what systemd and Docker send) while a job runs and a subscriber follows the
/// events: the server ends the event stream, stops within seconds with status 0, and the
/// next start finishes the interrupted job with the earlier results intact.
#[test]
fn sigterm_during_a_job_stops_cleanly_and_the_restart_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let short = fixture(&dir.path().join("a"), 14);
    let long = fixture(&dir.path().join("b"), 40);
    let (first_id, second_id);
    {
        let mut server = Server::start(&data, &["--token", "t"]);
        let client = server.client(Some("t"));
        first_id = client.post_sequence(&short, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
        wait_for(&client, &first_id, &|j| j["state"] == "done");
        // A subscriber that never leaves by itself.
        let events = ureq::Agent::config_builder()
            .timeout_global(None)
            .build()
            .new_agent()
            .get(&format!("{}/api/v1/events", server.url))
            .header("Authorization", "Bearer t")
            .call()
            .unwrap();
        second_id = client.post_sequence(&long, &|_| {}).unwrap()["id"].as_str().unwrap().to_owned();
        wait_for(&client, &second_id, &|j| j["state"] == "running" && j["frames_done"].as_u64().unwrap() >= 3);
        let started = Instant::now();
        let status = server.signal("TERM");
        assert!(status.success(), "{status:?}");
        assert!(started.elapsed() < Duration::from_secs(15), "stopped after {:?}", started.elapsed());
        // The stream was ended by the server, not cut: reading it reaches its end.
        let mut rest = String::new();
        let _ = std::io::Read::read_to_string(&mut events.into_body().into_reader(), &mut rest);
    }
    let server = Server::start(&data, &["--token", "t"]);
    let client = server.client(Some("t"));
    wait_for(&client, &second_id, &|j| j["state"] == "done");
    assert_eq!(client.get(&format!("/sequences/{first_id}")).unwrap()["state"], "done");
    let trajectory = client.get(&format!("/sequences/{second_id}/trajectory")).unwrap();
    assert_eq!(trajectory["frames"].as_array().unwrap().len(), 40);
}

/// SIGTERM while frames stream in: the server stops within its bound with status 0, and the
/// restarted one has the cameras, answers, and tracks again from a fresh training.
#[test]
fn sigterm_during_live_tracking_stops_cleanly_and_the_restart_tracks_again() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let config =
        SceneConfig { frames: 60, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    {
        let mut server = Server::start(&data, &[]);
        let client = server.client(None);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let feeding = {
            let (client, scene, stop) = (client.clone(), scene.clone(), stop.clone());
            std::thread::spawn(move || ispace::demo::run_feed(&client, &scene, None, &stop))
        };
        let started = Instant::now();
        while client.get("/live").unwrap()["state"] != "tracking" {
            assert!(started.elapsed() < Duration::from_secs(60), "never tracking");
            std::thread::sleep(Duration::from_millis(100));
        }
        let stopping = Instant::now();
        let status = server.signal("TERM");
        assert!(status.success(), "{status:?}");
        assert!(stopping.elapsed() < Duration::from_secs(15), "stopped after {:?}", stopping.elapsed());
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        // The feed sees the server go (a refused or cut request), not a hang.
        assert!(feeding.join().unwrap().is_err());
    }
    let server = Server::start(&data, &[]);
    let client = server.client(None);
    let cameras = client.get("/cameras").unwrap();
    assert_eq!(cameras["cameras"].as_array().unwrap().len(), scene.cameras.len(), "{cameras}");
    assert_eq!(client.get("/live").unwrap()["state"], "training");
    let stop = std::sync::atomic::AtomicBool::new(false);
    ispace::demo::run_feed(&client, &scene, Some(1), &stop).unwrap();
    wait_for_live_robots(&client, &|_| true, "the restarted server tracks the robot");
}

#[test]
fn a_camera_is_calibrated_from_landmarks_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 2);
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let sequence = formats::Sequence::open(&seq).unwrap();
    let truth = sequence.cameras().cameras()[1].clone();
    let mut cameras = ispace::replay::cameras_json(&sequence);
    // cam1 starts 20 cm off.
    let data = cameras["cameras"][1]["T_BS"]["data"].as_array_mut().unwrap();
    data[3] = serde_json::json!(data[3].as_f64().unwrap() + 0.2);
    client.put_json("/cameras", &cameras).unwrap();
    // Landmarks on the floor and on two walls' heights, seen by the true camera.
    let landmarks: Vec<serde_json::Value> = (0..10)
        .filter_map(|i| {
            let world = nalgebra::Point3::new(-1.0 + 0.7 * (i % 3) as f64, -0.8 + 0.5 * (i / 3) as f64, 0.15 * ((i * 7) % 4) as f64);
            let pixel = truth.project(&world)?;
            Some(serde_json::json!({"name": format!("L{i}"), "world": [world.x, world.y, world.z], "pixel": [pixel.x, pixel.y]}))
        })
        .collect();
    assert!(landmarks.len() >= 8);
    let url = format!("{}/api/v1/cameras/cam1/calibrate", server.url);
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    let post = |path: &str, body: serde_json::Value| {
        let response = agent.post(path).header("Content-Type", "application/json").send(body.to_string()).unwrap();
        let status = response.status().as_u16();
        (status, serde_json::from_str::<serde_json::Value>(&response.into_body().read_to_string().unwrap()).unwrap())
    };
    let (status, answer) = post(&url, serde_json::json!({ "landmarks": landmarks }));
    assert_eq!(status, 200, "{answer}");
    assert!(answer["rms_px"].as_f64().unwrap() < 1e-3, "{answer}");
    let centre = truth.centre_in_world();
    let found = &answer["centre_m"];
    let error = ((found[0].as_f64().unwrap() - centre.x).powi(2)
        + (found[1].as_f64().unwrap() - centre.y).powi(2)
        + (found[2].as_f64().unwrap() - centre.z).powi(2))
    .sqrt();
    assert!(error < 1e-4, "centre {error} m off");
    let stored = client.get("/cameras").unwrap();
    let x = stored["cameras"][1]["T_BS"]["data"][3].as_f64().unwrap();
    assert!((x - centre.x).abs() < 1e-4, "stored x {x} vs {}", centre.x);
    // Too few landmarks, an unknown camera.
    let (status, _) = post(&url, serde_json::json!({ "landmarks": landmarks[..5] }));
    assert_eq!(status, 422);
    let (status, _) =
        post(&format!("{}/api/v1/cameras/cam9/calibrate", server.url), serde_json::json!({ "landmarks": landmarks }));
    assert_eq!(status, 404);
}

#[test]
fn the_demo_feed_shows_robots_on_the_live_path() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let config =
        SceneConfig { frames: 30, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::TwoRobots, &config).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let sent = ispace::demo::run_feed(&client, &scene, Some(1), &stop).unwrap();
    assert_eq!(sent, 30);
    let started = Instant::now();
    loop {
        let robots = client.get("/robots").unwrap();
        let kinds: Vec<&str> = robots.as_array().unwrap().iter().map(|r| r["kind"].as_str().unwrap()).collect();
        // The two mobile robots, and the demo's arm.
        if kinds.iter().filter(|k| **k == "mobile").count() == 2 && kinds.contains(&"manipulator") {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "{robots}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // The page and its files are served.
    let page = ureq::get(&format!("{}/", server.url)).call().unwrap().into_body().read_to_string().unwrap();
    assert!(page.contains("<canvas id=\"map\""));
    let script = ureq::get(&format!("{}/app.js", server.url)).call().unwrap().into_body().read_to_string().unwrap();
    assert!(script.contains("EventSource"));
}

/// The demo loops its scene, the robots jumping back to their starts: every lap's robots get
/// new ids, and none carries an id over from the lap before.
#[test]
fn every_lap_of_the_demo_gets_new_ids() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let config =
        SceneConfig { frames: 45, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::TwoRobots, &config).unwrap();
    let lap_ns = (45.0 * 1e9 / scene.rate_hz) as u64;
    let feed = {
        let client = server.client(None);
        std::thread::spawn(move || {
            let stop = std::sync::atomic::AtomicBool::new(false);
            ispace::demo::run_feed(&client, &scene, Some(2), &stop).unwrap()
        })
    };
    let client = server.client(None);
    let mut ids_by_lap: [std::collections::BTreeSet<u64>; 2] = Default::default();
    let started = Instant::now();
    while !feed.is_finished() || started.elapsed() < Duration::from_secs(2) {
        for robot in client.get("/robots").unwrap().as_array().unwrap() {
            if robot["kind"] != "mobile" {
                continue;
            }
            let t = robot["timestamp_ns"].as_u64().unwrap();
            let lap = usize::from(t >= ispace::demo::FIRST_TIMESTAMP_NS + lap_ns + ispace::demo::LAP_GAP_NS / 2);
            ids_by_lap[lap].insert(robot["id"].as_u64().unwrap());
        }
        assert!(started.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(feed.join().unwrap(), 90);
    let [first, second] = ids_by_lap;
    assert_eq!(first.len(), 2, "first lap: {first:?}");
    assert_eq!(second.len(), 2, "second lap: {second:?}");
    assert!(first.is_disjoint(&second), "ids carried over: {first:?} then {second:?}");
}

#[test]
fn the_post_command_uploads_follows_the_job_and_prints_the_errors() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 16);
    let server = Server::start(&dir.path().join("data"), &["--token", "t0k"]);
    let run = |token: &str| {
        Command::new(env!("CARGO_BIN_EXE_ispace"))
            .args(["post", seq.to_str().unwrap(), "--server", &server.url, "--token", token])
            .output()
            .unwrap()
    };
    let refused = run("wrong");
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("401"), "{}", String::from_utf8_lossy(&refused.stderr));
    let output = run("t0k");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("done: 16 frame-sets"), "{stdout}");
    assert!(stdout.contains("position RMSE"), "{stdout}");
    // A folder that is not a sequence is refused before anything is sent.
    let output = Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["post", dir.path().to_str().unwrap(), "--server", &server.url])
        .output()
        .unwrap();
    assert!(!output.status.success());
    // A sensor.yaml key another tool wrote: `--strict` refuses the folder before sending,
    // naming the key and the camera.
    let yaml = seq.join("cam0").join("sensor.yaml");
    let text = std::fs::read_to_string(&yaml).unwrap();
    std::fs::write(&yaml, format!("{text}camera_name: left\n")).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["--strict", "post", seq.to_str().unwrap(), "--server", &server.url, "--token", "t0k"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("camera_name") && stderr.contains("cam0"), "{stderr}");
    assert_eq!(server.client(Some("t0k")).get("/sequences").unwrap().as_array().unwrap().len(), 1);
}

/// A recording whose robot is there from the start, posted with a clip of the empty room in
/// the same archive, and with the empty start said by time: each job learns from the empty
/// room; queries that cannot be run are refused before anything is stored.
#[test]
fn a_posted_job_learns_the_background_from_a_clip_or_an_empty_start() {
    let dir = tempfile::tempdir().unwrap();
    let config =
        SceneConfig { frames: 24, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::NoEmptyStart, &config).unwrap();
    let sequence = write_fixture(&scene, &dir.path().join("seq"), FrameFormat::Png, &|_| {}).unwrap();
    let mut empty = scene.clone();
    empty.robots.clear();
    empty.frames = 12;
    let clip = write_fixture(&empty, &dir.path().join("clip"), FrameFormat::Png, &|_| {}).unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let run = |posted: serde_json::Value| {
        let id = posted["id"].as_str().unwrap().to_owned();
        wait_for(&client, &id, &|j| j["state"] == "done" || j["state"] == "failed")
    };
    let modes = |job: &serde_json::Value| -> Vec<String> {
        job["summary"]["training"].as_array().unwrap().iter().map(|t| t["mode"].as_str().unwrap().to_owned()).collect()
    };
    let plain = run(client.post_sequence(&sequence, &|_| {}).unwrap());
    assert_eq!(plain["state"], "done", "{plain}");
    assert!(modes(&plain).iter().all(|m| m == "robust"), "{plain}");
    let with_clip = run(client.post_sequence_with_clip(&sequence, &clip, &|_| {}).unwrap());
    assert_eq!(with_clip["state"], "done", "{with_clip}");
    assert_eq!(modes(&with_clip), vec!["empty"; 4], "{with_clip}");
    let truth = &with_clip["summary"]["ground_truth"];
    assert_eq!((truth["missed"].as_u64(), truth["false_robots"].as_u64()), (Some(0), Some(0)), "{with_clip}");
    // The clip's empty room, as the start of a recording said to be empty up to its end.
    let last_empty_ns = formats::Sequence::open(&clip).unwrap().timestamp_ns(0, 11).unwrap();
    let clip_as_start =
        run(client.post_sequence_to(&format!("/sequences?empty_until_ns={last_empty_ns}"), &clip, &|_| {}).unwrap());
    assert_eq!(clip_as_start["state"], "done", "{clip_as_start}");
    assert_eq!(modes(&clip_as_start), vec!["empty"; 4], "{clip_as_start}");
    // Refused: masks have no background; both sources at once; a clip folder the archive
    // does not hold; a name that is not one folder.
    for query in [
        "/sequences?input=masks&empty_until_ns=5",
        "/sequences?empty_until_ns=5&background=background",
        "/sequences?background=../x",
    ] {
        let error = client.post_sequence_to(query, &sequence, &|_| {}).unwrap_err();
        assert!(matches!(error, ClientError::Status { status: 400, .. }), "{query}: {error:?}");
    }
    let error = client.post_sequence_to("/sequences?background=background", &sequence, &|_| {}).unwrap_err();
    assert!(matches!(error, ClientError::Status { status: 422, .. }), "{error:?}");
    let listed = client.get("/sequences").unwrap();
    assert_eq!(listed.as_array().map(Vec::len), Some(3), "{listed}");
}

/// Live, two cameras send masks (`"input": "masks"` in their entries) and two send images:
/// the tracker trains the image cameras' backgrounds only and tracks the robot.
#[test]
fn live_cameras_of_masks_beside_cameras_of_images() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 30);
    let mixed = common::mixed_sequence(&seq, &dir.path().join("mixed"), &["cam1", "cam3"], true);
    let sequence = formats::Sequence::open(&mixed).unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    let stored = client.get("/cameras").unwrap();
    let inputs: Vec<&str> =
        stored["cameras"].as_array().unwrap().iter().map(|c| c["input"].as_str().unwrap_or("frames")).collect();
    assert_eq!(inputs, ["frames", "masks", "frames", "masks"], "{stored}");
    feed_live(&client, &sequence);
    let truth = sequence.ground_truth().unwrap().unwrap();
    let last = sequence.frame_sets().last().unwrap().timestamp_ns;
    let robots = wait_for_live_robots(&client, &|t| t == last, "the last frame-set's robot never came");
    assert_eq!(robots.len(), 1, "{robots:?}");
    // Trained on the two cameras of images only.
    assert_eq!(client.get("/live").unwrap()["mask_cameras"], 2);
    let row = truth.iter().find(|r| r.timestamp_ns == last).unwrap();
    let error = (robots[0]["position"][0].as_f64().unwrap() - row.position_m[0])
        .hypot(robots[0]["position"][1].as_f64().unwrap() - row.position_m[1]);
    assert!(error < 0.03, "live position {error} m off");
}

/// `ispace serve --foxglove`: a real WebSocket client speaking the Foxglove protocol
/// (`foxglove.sdk.v1`, the SDK's name for `foxglove.websocket.v1`: the subprotocol header,
/// the server's `serverInfo` and `advertise`, a `subscribe`, binary message data) gets
/// the live robots' poses as the SDK's protobuf `foxglove.PosesInFrame`, the same as
/// `/robots` serves, and the cameras' transforms.
#[test]
fn foxglove_viewers_get_the_live_robots_over_websocket() {
    use foxglove::messages::{FrameTransforms, PosesInFrame};
    use prost::Message as _;
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 30);
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("127.0.0.1:{port}");
    let record = dir.path().join("recorded");
    let mut server =
        Server::start(&dir.path().join("data"), &["--foxglove", &address, "--record", record.to_str().unwrap()]);
    let client = server.client(None);
    let sequence = formats::Sequence::open(&seq).unwrap();
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();

    let mut request = format!("ws://{address}").into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let stream = std::net::TcpStream::connect(&address).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let (mut socket, response) = tungstenite::client(request, stream).unwrap();
    assert_eq!(response.headers()["sec-websocket-protocol"], "foxglove.sdk.v1");
    let mut channels: Vec<serde_json::Value> = Vec::new();
    let mut server_info = None;
    while channels.iter().all(|c| c["topic"] != "/robots/poses") {
        if let Message::Text(text) = socket.read().unwrap() {
            let message: serde_json::Value = serde_json::from_str(&text).unwrap();
            match message["op"].as_str() {
                Some("serverInfo") => server_info = Some(message),
                Some("advertise") => channels.extend(message["channels"].as_array().unwrap().iter().cloned()),
                _ => {}
            }
        }
    }
    assert_eq!(server_info.unwrap()["name"], "ispace");
    let channel = |topic: &str| channels.iter().find(|c| c["topic"] == topic).unwrap().clone();
    let (poses, tf) = (channel("/robots/poses"), channel("/tf"));
    assert_eq!(
        (poses["schemaName"].as_str(), poses["encoding"].as_str()),
        (Some("foxglove.PosesInFrame"), Some("protobuf"))
    );
    for topic in ["/robots", "/cam0/image", "/cam3/calibration", "/occupancy"] {
        channel(topic);
    }
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 1, "channelId": poses["id"]}, {"id": 2, "channelId": tf["id"]}]});
    socket.send(Message::Text(subscribe.to_string().into())).unwrap();

    let feeder = std::thread::spawn({
        let client = server.client(None);
        let sequence = sequence.clone();
        move || feed_live(&client, &sequence)
    });
    // Binary message data: opcode 1, subscription id (u32), log time (u64), payload.
    let mut received: Vec<(u64, PosesInFrame)> = Vec::new();
    let mut camera_frames = std::collections::BTreeSet::new();
    let started = Instant::now();
    while received.iter().filter(|(_, p)| !p.poses.is_empty()).count() < 5 {
        assert!(started.elapsed() < Duration::from_secs(120), "{} pose messages", received.len());
        let Message::Binary(data) = socket.read().unwrap() else { continue };
        assert_eq!(data[0], 1, "message data");
        let subscription = u32::from_le_bytes(data[1..5].try_into().unwrap());
        let log_time = u64::from_le_bytes(data[5..13].try_into().unwrap());
        match subscription {
            1 => received.push((log_time, PosesInFrame::decode(&data[13..]).unwrap())),
            2 => camera_frames
                .extend(FrameTransforms::decode(&data[13..]).unwrap().transforms.into_iter().map(|t| t.child_frame_id)),
            other => panic!("subscription {other}"),
        }
    }
    feeder.join().unwrap();
    assert!(["cam0", "cam1", "cam2", "cam3", "robot1"].iter().all(|f| camera_frames.contains(*f)), "{camera_frames:?}");
    // The same robot states as /robots keeps, at the same times.
    let history = client.get("/robots/1/trajectory").unwrap();
    let states = history.as_array().unwrap();
    let mut compared = 0;
    for (log_time, message) in received.iter().filter(|(_, p)| !p.poses.is_empty()) {
        assert_eq!(message.frame_id, "world");
        let Some(state) = states.iter().find(|s| s["timestamp_ns"].as_u64() == Some(*log_time)) else { continue };
        let p = message.poses[0].position.as_ref().unwrap();
        let q = message.poses[0].orientation.as_ref().unwrap();
        let (x, y, qz) = (
            state["position"][0].as_f64().unwrap(),
            state["position"][1].as_f64().unwrap(),
            state["orientation"][2].as_f64().unwrap(),
        );
        assert!(
            (p.x - x).abs() < 1e-12 && (p.y - y).abs() < 1e-12 && (q.z - qz).abs() < 1e-12,
            "{p:?} {q:?} vs {state}"
        );
        compared += 1;
    }
    assert!(compared >= 3, "{compared} poses compared with /robots");
    // `--record`: the same channels in an MCAP file, indexed once the server stops.
    assert!(server.interrupt().success());
    let files: Vec<_> = std::fs::read_dir(&record).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let bytes = std::fs::read(&files[0]).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("an indexed recording");
    let stats = summary.stats.unwrap();
    let count = |topic: &str| {
        let id = summary.channels.values().find(|c| c.topic == topic).map(|c| c.id).unwrap();
        stats.channel_message_counts.get(&id).copied().unwrap_or(0)
    };
    assert!(count("/robots/poses") >= received.len() as u64, "{} of {}", count("/robots/poses"), received.len());
    assert!(count("/cam0/image") >= 5 && count("/occupancy") >= 5);
}

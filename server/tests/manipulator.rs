//! `ispace manipulator` end to end on seed 002's fixtures written by `ispace fixture`, its
//! errors, and the manipulator endpoints of the server.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

mod common;
use common::Server;

use ispace::client::{Client, ClientError};
use ispace::manipulator::{JointsJson, TruthJson};
use std::path::Path;
use std::process::Command;

fn ispace(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ispace")).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = ispace(args);
    assert!(out.status.success(), "ispace {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let out = ispace(args);
    assert!(!out.status.success(), "ispace {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// RMS joint error (deg) over frames where the variable was determined.
fn rms_deg(joints: &JointsJson, truth: &TruthJson, variable: usize) -> f64 {
    let mut sq = Vec::new();
    for (j, t) in joints.frames.iter().zip(&truth.frames) {
        assert_eq!(j.timestamp_ns, t.timestamp_ns);
        if let (Some(theta), Some(std)) = (&j.theta, &j.std)
            && std[variable].is_some()
        {
            sq.push((theta[variable] - t.theta[variable]).powi(2));
        }
    }
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt().to_degrees()
}

#[test]
fn solve_identify_scale_and_detect_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["fixture", path(&d.join("ex1")), "--scene", "manipulator-ex1"]);
    ok(&["fixture", path(&d.join("ex2")), "--scene", "manipulator-ex2", "--cameras", "2"]);
    let printed =
        ok(&["manipulator", "solve", path(&d.join("ex1/input.json")), "--out", path(&d.join("ex1/joints.json"))]);
    assert!(printed.contains("151 frames"), "{printed}");
    for ex in ["ex1", "ex2"] {
        if ex == "ex2" {
            ok(&["manipulator", "solve", path(&d.join("ex2/input.json")), "--out", path(&d.join("ex2/joints.json"))]);
        }
        let joints: JointsJson =
            serde_json::from_slice(&std::fs::read(d.join(ex).join("joints.json")).unwrap()).unwrap();
        let truth: TruthJson = serde_json::from_slice(&std::fs::read(d.join(ex).join("truth.json")).unwrap()).unwrap();
        assert_eq!(joints.variables, ["theta1", "theta2", "theta3", "theta4", "theta5", "gap"]);
        for v in 0..3 {
            let e = rms_deg(&joints, &truth, v);
            assert!(e < 0.3, "{ex} theta{}: {e:.3} deg", v + 1);
        }
    }
    // Example 1 opens the gripper at 10 s: before, theta_5 is reported undetermined.
    let joints: JointsJson = serde_json::from_slice(&std::fs::read(d.join("ex1/joints.json")).unwrap()).unwrap();
    let early = &joints.frames[10];
    assert_eq!(early.std.as_ref().unwrap()[4], None, "{early:?}");
    assert_eq!(early.unobservable, ["theta5"]);
    let late = joints.frames.last().unwrap();
    assert!(late.std.as_ref().unwrap()[4].is_some() && late.unobservable.is_empty(), "{late:?}");

    ok(&["fixture", path(&d.join("id")), "--scene", "manipulator-identify"]);
    let out_arm = d.join("identified.json");
    let printed = ok(&["manipulator", "identify", path(&d.join("id/identify.json")), "--out", path(&out_arm)]);
    assert!(printed.contains("errors-in-variables") && printed.contains("a2"), "{printed}");
    let truth: std::collections::BTreeMap<String, f64> =
        serde_json::from_slice(&std::fs::read(d.join("id/truth.json")).unwrap()).unwrap();
    // The printed estimates (mm) within 1 mm of the truth.
    for line in printed.lines().filter(|l| truth.keys().any(|k| l.starts_with(&format!("{k} ")))) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        let estimate: f64 = cols[2].parse().unwrap();
        assert!((estimate - truth[cols[0]] * 1e3).abs() < 1.0, "{line}");
    }
    assert!(out_arm.exists());

    ok(&["fixture", path(&d.join("sc")), "--scene", "manipulator-scale"]);
    let printed = ok(&["manipulator", "scale", path(&d.join("sc/points.json"))]);
    let f: f64 = printed.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!((f - 5067.32).abs() / 5067.32 < 1e-3, "{printed}");

    ok(&["fixture", path(&d.join("img")), "--scene", "manipulator-ex2-images", "--frames", "3"]);
    let printed = ok(&["manipulator", "detect", path(&d.join("img/input.json"))]);
    let frames: serde_json::Value = serde_json::from_str(&printed).unwrap();
    assert_eq!(frames.as_array().unwrap().len(), 3);
    for f in frames.as_array().unwrap() {
        for m in ["B", "P", "R", "S"] {
            assert_eq!(f["cameras"]["0"][m]["status"], "found", "{f}");
        }
    }
    ok(&["manipulator", "solve", path(&d.join("img/input.json")), "--out", path(&d.join("img/joints.json"))]);
    let joints: JointsJson = serde_json::from_slice(&std::fs::read(d.join("img/joints.json")).unwrap()).unwrap();
    let truth: TruthJson = serde_json::from_slice(&std::fs::read(d.join("img/truth.json")).unwrap()).unwrap();
    assert!(rms_deg(&joints, &truth, 1) < 0.5, "images -> theta2 {:.3} deg", rms_deg(&joints, &truth, 1));
}

#[test]
fn bad_inputs_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(fails(&["manipulator", "solve", path(&d.join("nope.json"))]).contains("reading"));
    std::fs::write(d.join("bad.json"), "{not json").unwrap();
    assert!(fails(&["manipulator", "solve", path(&d.join("bad.json"))]).contains("bad.json"));
    ok(&["fixture", path(&d.join("ex")), "--scene", "manipulator-ex1"]);
    let mut input: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ex/input.json")).unwrap()).unwrap();
    // A marker the description lacks.
    input["frames"][0]["markers"]["Q"] = serde_json::json!([1.0, 2.0]);
    std::fs::write(d.join("unknown.json"), input.to_string()).unwrap();
    assert!(fails(&["manipulator", "solve", path(&d.join("unknown.json"))]).contains("unknown marker \"Q\""));
    // Too few markers in one frame: that frame is reported, the others solved.
    let mut input: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ex/input.json")).unwrap()).unwrap();
    input["frames"][3]["markers"] = serde_json::json!({"P": [2000.0, 1000.0]});
    std::fs::write(d.join("few.json"), input.to_string()).unwrap();
    let out = d.join("few-joints.json");
    let printed = ok(&["manipulator", "solve", path(&d.join("few.json")), "--out", path(&out)]);
    assert!(printed.contains("1 without a pose"), "{printed}");
    let joints: JointsJson = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert!(joints.frames[3].theta.is_none() && joints.frames[3].error.as_ref().unwrap().contains("too few markers"));
    assert!(joints.frames[4].theta.is_some());
    // A NaN in the base pose; an image that is not there.
    let mut input: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ex/input.json")).unwrap()).unwrap();
    input["T_world_base"] = serde_json::json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2]);
    std::fs::write(d.join("base.json"), input.to_string()).unwrap();
    assert!(fails(&["manipulator", "solve", path(&d.join("base.json"))]).contains("T_world_base"));
    let mut input: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ex/input.json")).unwrap()).unwrap();
    input["frames"] = serde_json::json!([{"timestamp_ns": 0, "image": "missing.png"}]);
    std::fs::write(d.join("img.json"), input.to_string()).unwrap();
    assert!(fails(&["manipulator", "solve", path(&d.join("img.json"))]).contains("missing.png"));
    assert!(!d.join("joints.json").exists(), "nothing half-written");
    std::fs::write(d.join("pts.json"), r#"{"L": 1.0, "points": [{"x": 0.1, "h_x": 5.0}]}"#).unwrap();
    assert!(fails(&["manipulator", "scale", path(&d.join("pts.json"))]).contains("at least 2 points"));
    assert!(
        fails(&["fixture", path(&d.join("x")), "--scene", "manipulator-ex9"]).contains("unknown manipulator scene")
    );
}

/// Two cameras' images per frame (`images` keyed by camera index) through detection and the
/// joint fit; theta5 reported undetermined while the gripper is closed and solved once open.
#[test]
fn images_of_two_cameras_are_solved() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let printed =
        ok(&["fixture", path(&d.join("im")), "--scene", "manipulator-ex1-images", "--frames", "6", "--cameras", "2"]);
    assert!(printed.contains("2 camera(s)"), "{printed}");
    let input: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("im/input.json")).unwrap()).unwrap();
    assert_eq!(input["frames"][0]["images"].as_object().unwrap().len(), 2);
    ok(&["manipulator", "solve", path(&d.join("im/input.json")), "--out", path(&d.join("im/joints.json"))]);
    let joints: JointsJson = serde_json::from_slice(&std::fs::read(d.join("im/joints.json")).unwrap()).unwrap();
    let truth: TruthJson = serde_json::from_slice(&std::fs::read(d.join("im/truth.json")).unwrap()).unwrap();
    assert_eq!(joints.frames.len(), truth.frames.len());
    let mut open = 0;
    for (j, t) in joints.frames.iter().zip(&truth.frames) {
        let (theta, std) = (j.theta.as_ref().unwrap(), j.std.as_ref().unwrap());
        for (v, (estimate, truth)) in theta.iter().zip(&t.theta).take(4).enumerate() {
            let e = (estimate - truth).abs().to_degrees();
            assert!(e < 0.5, "theta{} off by {e:.3} deg at {}", v + 1, j.timestamp_ns);
        }
        if t.gap >= 0.02 {
            open += 1;
            let e = (theta[4] - t.theta[4]).abs().to_degrees();
            assert!(std[4].is_some() && e < 1.0, "theta5 off by {e:.3} deg at {} (std {:?})", j.timestamp_ns, std[4]);
        } else if t.gap < 0.002 {
            assert_eq!(std[4], None, "theta5 claimed while the gripper is closed: {j:?}");
        }
    }
    assert!(open >= 2, "{open} open-gripper frames");
}

/// Sparse image observations posted to the server while the gripper closes over theta5 and
/// then opens: theta5 is reported undetermined while closed, and on the first open frame it
/// is solved afresh (re-acquired), not carried over from the held value.
#[test]
fn the_server_reacquires_theta5_from_images() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["fixture", path(&d.join("im")), "--scene", "manipulator-ex1-images", "--frames", "8"]);
    let input: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("im/input.json")).unwrap()).unwrap();
    let truth: TruthJson = serde_json::from_slice(&std::fs::read(d.join("im/truth.json")).unwrap()).unwrap();
    let mut setup = input.clone();
    setup.as_object_mut().unwrap().remove("frames");
    let server = Server::start(&d.join("data"), &[]);
    let client = Client::new(&server.url, None);
    client.put_json("/manipulators/arm", &setup).unwrap();
    let mut first_open = None;
    for (frame, t) in input["frames"].as_array().unwrap().iter().zip(&truth.frames) {
        let png = std::fs::read(d.join("im").join(frame["image"].as_str().unwrap())).unwrap();
        let url = format!("/manipulators/arm/observations?timestamp_ns={}", t.timestamp_ns);
        let joints = client.post_bytes(&url, "image/png", &png).unwrap();
        let theta5 = joints["theta"][4].as_f64().unwrap();
        if t.gap < 0.002 {
            assert!(joints["std"][4].is_null(), "theta5 claimed with the gripper closed: {joints}");
        } else if t.gap >= 0.02 {
            let e = (theta5 - t.theta[4]).abs().to_degrees();
            assert!(!joints["std"][4].is_null() && e < 1.0, "theta5 off by {e:.2} deg at {}: {joints}", t.timestamp_ns);
            first_open.get_or_insert(t.timestamp_ns);
        }
    }
    assert!(first_open.is_some(), "no open-gripper frame");
}

/// Fields the format does not have (a tool's `frame_index` on every frame): ignored with one
/// warning per field name, refused with `--strict`; the project's own files raise none.
#[test]
fn unknown_fields_are_ignored_with_one_warning_each_or_refused_when_strict() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["fixture", path(&d.join("ex")), "--scene", "manipulator-ex1"]);
    let clean = ispace(&["manipulator", "solve", path(&d.join("ex/input.json")), "--out", path(&d.join("a.json"))]);
    assert!(clean.status.success());
    assert!(!String::from_utf8_lossy(&clean.stderr).contains("warning"), "{}", String::from_utf8_lossy(&clean.stderr));
    let mut input: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ex/input.json")).unwrap()).unwrap();
    for (k, frame) in input["frames"].as_array_mut().unwrap().iter_mut().enumerate() {
        frame["frame_index"] = serde_json::json!(k);
    }
    input["robot"]["dh"][0]["note"] = serde_json::json!("base joint");
    let extra = d.join("extra.json");
    std::fs::write(&extra, input.to_string()).unwrap();
    let out = ispace(&["manipulator", "solve", path(&extra), "--out", path(&d.join("b.json"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning")).collect();
    assert_eq!(warnings.len(), 2, "{stderr}");
    assert!(
        warnings.iter().any(|w| w.contains("`frame_index`") && w.contains("frames.0.frame_index and 150 more")),
        "{stderr}"
    );
    assert!(warnings.iter().any(|w| w.contains("`note`") && w.contains("robot.dh.0.note")), "{stderr}");
    // The same joints as without the extra fields.
    assert_eq!(std::fs::read(d.join("a.json")).unwrap(), std::fs::read(d.join("b.json")).unwrap());
    let refused = fails(&["manipulator", "solve", path(&extra), "--strict", "--out", path(&d.join("c.json"))]);
    assert!(refused.contains("frames.0.frame_index") && refused.contains("strict"), "{refused}");
    assert!(!d.join("c.json").exists(), "nothing written when refused");
}

fn status(result: Result<serde_json::Value, ClientError>) -> u16 {
    match result {
        Err(ClientError::Status { status, .. }) => status,
        other => panic!("expected an error status, got {other:?}"),
    }
}

#[test]
fn the_server_registers_arms_and_serves_their_joints() {
    let dir = tempfile::tempdir().unwrap();
    let (input, truth) = ispace::manipulator::example_input(fixtures::manipulator::Example::Two, 1, 3);
    let data = dir.path().join("data");
    {
        let server = Server::start(&data, &[]);
        let client = Client::new(&server.url, None);
        let setup = serde_json::to_value(&input.setup).unwrap();
        assert_eq!(status(client.post_json("/manipulators/arm1/observations", &serde_json::json!({}))), 404);
        assert_eq!(status(client.put_json("/manipulators/bad%20id", &setup)), 400);
        assert_eq!(status(client.put_json("/manipulators/arm1", &serde_json::json!({"robot": 1}))), 400);
        let mut broken = setup.clone();
        broken["robot"]["markers"][0]["link"] = serde_json::json!(9);
        assert_eq!(status(client.put_json("/manipulators/arm1", &broken)), 422);
        let answer = client.put_json("/manipulators/arm1", &setup).unwrap();
        assert_eq!(answer["joints"], 5);
        assert!(answer.get("warnings").is_none(), "{answer}");
        // Fields the format does not have are ignored and named in the answer.
        let mut annotated = setup.clone();
        annotated["operator"] = serde_json::json!("lab A");
        let answer = client.put_json("/manipulators/arm1", &annotated).unwrap();
        assert_eq!(
            answer["warnings"],
            serde_json::json!(["unknown field `operator` ignored (at operator)"]),
            "{answer}"
        );
        for (k, f) in input.frames.iter().take(20).enumerate() {
            let body = serde_json::json!({"timestamp_ns": f.timestamp_ns, "markers": f.markers, "frame_index": k});
            let joints = client.post_json("/manipulators/arm1/observations", &body).unwrap();
            assert!(joints["warnings"][0].as_str().unwrap().contains("`frame_index`"), "{joints}");
            let k = truth.frames.iter().position(|t| t.timestamp_ns == f.timestamp_ns).unwrap();
            let e = (joints["theta"][1].as_f64().unwrap() - truth.frames[k].theta[1]).abs().to_degrees();
            assert!(e < 1.0, "theta2 off by {e} deg: {joints}");
        }
        let few = serde_json::json!({"timestamp_ns": 9_000_000_000i64, "markers": {"P": [1.0, 2.0]}});
        assert_eq!(status(client.post_json("/manipulators/arm1/observations", &few)), 422);
        assert_eq!(status(client.post_bytes("/manipulators/arm1/observations", "text/plain", b"hi")), 415);
        assert_eq!(
            status(client.post_bytes("/manipulators/arm1/observations?timestamp_ns=1", "image/png", b"not a png")),
            422
        );
        let robots = client.get("/robots").unwrap();
        let arm = robots.as_array().unwrap().iter().find(|r| r["kind"] == "manipulator").unwrap();
        assert_eq!(arm["id"], "arm1");
        assert_eq!(arm["theta"].as_array().unwrap().len(), 5);
        let history = client.get("/manipulators/arm1/joints").unwrap();
        assert_eq!(history.as_array().unwrap().len(), 20);
        let since = input.frames[9].timestamp_ns;
        assert_eq!(
            client.get(&format!("/manipulators/arm1/joints?since={since}")).unwrap().as_array().unwrap().len(),
            10
        );
        // An image observation, run through sticker detection.
        let camera = fixtures::manipulator::paper_camera(0.25);
        let g = fixtures::manipulator::ScorbotGeometry::paper_estimate();
        let (theta, gap) =
            fixtures::manipulator::commanded_joints(&g, fixtures::manipulator::Example::Two, 3.0).unwrap();
        let view = fixtures::manipulator::render(&camera, &g, &theta, gap, 4, 0);
        let mut png = Vec::new();
        view.image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let mut small = input.setup.clone();
        small.camera = Some(pose::manipulator::format::CameraJson::Simplified {
            f: camera.intrinsics().fu,
            l: fixtures::manipulator::PAPER_L_M,
            resolution: [camera.resolution().width, camera.resolution().height],
            principal_point: None,
        });
        client.put_json("/manipulators/seen", &serde_json::to_value(&small).unwrap()).unwrap();
        let joints =
            client.post_bytes("/manipulators/seen/observations?timestamp_ns=3000000000", "image/png", &png).unwrap();
        assert_eq!(joints["markers_used"].as_array().unwrap().len(), 4, "{joints}");
        assert!((joints["theta"][0].as_f64().unwrap() - theta[0]).abs().to_degrees() < 1.0, "{joints}");
        let openapi = client.get("/openapi.json").unwrap();
        assert!(openapi["paths"]["/api/v1/manipulators/{id}/observations"]["post"].is_object());
    }
    // The registration survives a restart (the history does not).
    let server = Server::start(&data, &[]);
    let list = Client::new(&server.url, None).get("/manipulators").unwrap();
    let ids: Vec<&str> = list.as_array().unwrap().iter().map(|a| a["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["arm1", "seen"]);
    // DELETE forgets an arm, in the database too: gone after the next restart.
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    let delete = |path: &str| agent.delete(&format!("{}/api/v1{path}", server.url)).call().unwrap().status().as_u16();
    assert_eq!(delete("/manipulators/seen"), 204);
    assert_eq!(delete("/manipulators/seen"), 404);
    drop(server);
    let server = Server::start(&data, &[]);
    let client = Client::new(&server.url, None);
    let list = client.get("/manipulators").unwrap();
    let ids: Vec<&str> = list.as_array().unwrap().iter().map(|a| a["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["arm1"]);
    // At most 64 arms: a new id past them is refused, a known one put again is not, and a
    // DELETE frees a place.
    let setup = serde_json::to_value(&input.setup).unwrap();
    for n in 1..64 {
        client.put_json(&format!("/manipulators/extra{n}"), &setup).unwrap();
    }
    let refused = client.put_json("/manipulators/one-too-many", &setup).unwrap_err().to_string();
    assert!(refused.contains("at most 64"), "{refused}");
    client.put_json("/manipulators/extra1", &setup).unwrap();
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    assert_eq!(agent.delete(&format!("{}/api/v1/manipulators/extra2", server.url)).call().unwrap().status(), 204);
    client.put_json("/manipulators/one-too-many", &setup).unwrap();
}

/// With `--foxglove`, an arm's joints go to `/manipulators/<id>/joints` (JSON with its JSON
/// schema), advertised when the arm first reports: a real WebSocket client subscribed to it
/// gets the joints the observation's answer gave.
#[test]
fn a_manipulators_joints_reach_a_foxglove_viewer() {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["fixture", path(&d.join("im")), "--scene", "manipulator-ex1-images", "--frames", "4"]);
    let input: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("im/input.json")).unwrap()).unwrap();
    let truth: TruthJson = serde_json::from_slice(&std::fs::read(d.join("im/truth.json")).unwrap()).unwrap();
    let mut setup = input.clone();
    setup.as_object_mut().unwrap().remove("frames");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("127.0.0.1:{port}");
    let server = Server::start(&d.join("data"), &["--foxglove", &address]);
    let client = Client::new(&server.url, None);
    client.put_json("/manipulators/arm", &setup).unwrap();
    let frames: Vec<_> = input["frames"].as_array().unwrap().iter().zip(&truth.frames).collect();
    let post = |k: usize| {
        let (frame, t) = frames[k];
        let png = std::fs::read(d.join("im").join(frame["image"].as_str().unwrap())).unwrap();
        client
            .post_bytes(&format!("/manipulators/arm/observations?timestamp_ns={}", t.timestamp_ns), "image/png", &png)
            .unwrap()
    };
    let mut request = format!("ws://{address}").into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let stream = std::net::TcpStream::connect(&address).unwrap();
    stream.set_read_timeout(Some(std::time::Duration::from_secs(60))).unwrap();
    let (mut socket, _) = tungstenite::client(request, stream).unwrap();
    post(0);
    let channel = loop {
        if let Message::Text(text) = socket.read().unwrap() {
            let message: serde_json::Value = serde_json::from_str(&text).unwrap();
            if message["op"] == "advertise"
                && let Some(c) =
                    message["channels"].as_array().unwrap().iter().find(|c| c["topic"] == "/manipulators/arm/joints")
            {
                break c.clone();
            }
        }
    };
    assert_eq!((channel["encoding"].as_str(), channel["schemaEncoding"].as_str()), (Some("json"), Some("jsonschema")));
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]});
    socket.send(Message::Text(subscribe.to_string().into())).unwrap();
    // Subscribed before the next observation is posted (the server handles the subscribe
    // before it reads the post's joints, give it a moment).
    std::thread::sleep(std::time::Duration::from_millis(300));
    let answer = post(1);
    let data = loop {
        if let Message::Binary(data) = socket.read().unwrap() {
            break data;
        }
    };
    assert_eq!((data[0], u32::from_le_bytes(data[1..5].try_into().unwrap())), (1, 7));
    let joints: serde_json::Value = serde_json::from_slice(&data[13..]).unwrap();
    assert_eq!(joints["theta"], answer["theta"], "{joints} vs {answer}");
    assert_eq!(u64::from_le_bytes(data[5..13].try_into().unwrap()), frames[1].1.timestamp_ns as u64);
}

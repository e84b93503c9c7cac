//! `ispace feed` against real peers: MJPEG streams served by Python's HTTP server (one with
//! Content-Length on every part, one without, one that drops the connection mid-stream),
//! RTSP streams (H.264 and MJPEG) served by GStreamer's RTSP server
//! (`tests/peers/rtsp_server.py`, Debian's gst-rtsp-server through python3-gi), and
//! recordings played at their rate, and (with the `gstreamer` feature) GStreamer pipelines;
//! the server synchronises the cameras and tracks.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

mod common;

use common::Server;
use fixtures::{EMPTY_FRAMES, Preset, Scene, SceneConfig};
use formats::FrameFormat;
use ispace::fixture::write_fixture;
use ispace_core::Resolution;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Serves `/<camera>` as `multipart/x-mixed-replace` from a folder of JPEG files at 15 Hz:
/// `?length=0` leaves Content-Length out, `?drop=N` closes the connection after N frames
/// (without the closing boundary) on the first request only.
const MJPEG_SERVER: &str = r#"
import http.server, os, sys, time, threading
from urllib.parse import urlparse, parse_qs
root = sys.argv[1]
dropped = set()
lock = threading.Lock()
class Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.0"
    def log_message(self, *args):
        pass
    def do_GET(self):
        url = urlparse(self.path)
        camera = url.path.strip("/")
        query = parse_qs(url.query)
        folder = os.path.join(root, camera, "data")
        if not os.path.isdir(folder):
            self.send_error(404)
            return
        files = sorted(os.listdir(folder))
        with lock:
            drop = int(query.get("drop", ["0"])[0]) if camera not in dropped else 0
            dropped.add(camera)
        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=ispaceframe")
        self.end_headers()
        for k, name in enumerate(files):
            if drop and k == drop:
                self.wfile.flush()
                self.connection.shutdown(2)
                return
            data = open(os.path.join(folder, name), "rb").read()
            head = "--ispaceframe\r\nContent-Type: image/jpeg\r\n"
            if query.get("length", ["1"])[0] != "0":
                head += "Content-Length: %d\r\n" % len(data)
            self.wfile.write((head + "\r\n").encode() + data + b"\r\n")
            self.wfile.flush()
            time.sleep(1 / 15)
        self.wfile.write(b"--ispaceframe--\r\n")
server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
print(server.server_address[1], flush=True)
server.serve_forever()
"#;

struct Python(Child);

impl Drop for Python {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn mjpeg_server(dir: &Path, sequence: &Path) -> (Python, u16) {
    let script = dir.join("mjpeg.py");
    std::fs::write(&script, MJPEG_SERVER).unwrap();
    let mut child = Command::new("python3")
        .arg(&script)
        .arg(sequence)
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 serves the MJPEG streams");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let port = line.trim().parse().expect("the port");
    (Python(child), port)
}

/// The RTSP server script and the Python that has Debian's GStreamer bindings (a pyenv or
/// venv `python3` first on the PATH does not).
const RTSP_SERVER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/rtsp_server.py");

fn system_python() -> &'static str {
    if Path::new("/usr/bin/python3").exists() { "/usr/bin/python3" } else { "python3" }
}

/// Whether Debian's GStreamer RTSP server can run here. Without it the RTSP test says so
/// and passes, unless `ISPACE_REQUIRE_RTSP=1` (set by `.ci/run`, which installs it).
fn rtsp_server_available() -> bool {
    let probe = "import gi; gi.require_version('GstRtspServer', '1.0'); from gi.repository import GstRtspServer";
    let ok = Command::new(system_python()).args(["-c", probe]).output().is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("ISPACE_REQUIRE_RTSP").is_err(),
            "GStreamer's RTSP server is not installed (apt-get install python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good gstreamer1.0-plugins-ugly)"
        );
        eprintln!("RTSP test not run: install python3-gi, gir1.2-gst-rtsp-server-1.0, gstreamer1.0-plugins-good/-ugly");
    }
    ok
}

/// Serves the sequence's cameras over RTSP; its port, and the reader of its stdout (which
/// says T0, the wall time of the sequence's frame 0, once a client has connected).
fn rtsp_server(sequence: &Path, preroll_s: f64) -> (Python, u16, BufReader<std::process::ChildStdout>) {
    let mut child = Command::new(system_python())
        .arg(RTSP_SERVER)
        .arg(sequence)
        .args(["--preroll", &preroll_s.to_string(), "--empty", &EMPTY_FRAMES.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 serves the RTSP streams");
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    let port = line.trim().parse().unwrap_or_else(|_| panic!("the RTSP server's port, got {line:?}"));
    (Python(child), port, out)
}

fn fixture(dir: &Path) -> PathBuf {
    let config =
        SceneConfig { frames: 30, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    write_fixture(&scene, &dir.join("seq"), FrameFormat::JPEG, &|_| {}).unwrap()
}

fn feed(server: &Server, args: &[&str]) -> (String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_ispace"))
        .args(["feed", "--server", &server.url])
        .args(args)
        .env_remove("ISPACE_TOKEN")
        .output()
        .unwrap();
    let (stdout, stderr) =
        (String::from_utf8_lossy(&output.stdout).into_owned(), String::from_utf8_lossy(&output.stderr).into_owned());
    assert!(output.status.success(), "{stdout}{stderr}");
    (stdout, stderr)
}

/// A fixture and a server whose cameras are the fixture's.
fn served_fixture(dir: &Path) -> (PathBuf, Server, ispace::client::Client) {
    let seq = fixture(dir);
    let sequence = formats::Sequence::open(&seq).unwrap();
    let server = Server::start(&dir.join("data"), &[]);
    let client = server.client(None);
    client.put_json("/cameras", &ispace::replay::cameras_json(&sequence)).unwrap();
    (seq, server, client)
}

/// The server's robots once the live tracker has reported some.
fn wait_for_robots(client: &ispace::client::Client) -> Vec<serde_json::Value> {
    let started = Instant::now();
    loop {
        let robots = client.get("/robots").unwrap().as_array().unwrap().clone();
        if !robots.is_empty() {
            return robots;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no live robots: {}", client.get("/live").unwrap());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `GET /live` once the live path has received `n` frame-sets (or a minute has gone).
fn wait_for_frame_sets(client: &ispace::client::Client, n: u64) -> serde_json::Value {
    let waiting = Instant::now();
    loop {
        let live = client.get("/live").unwrap();
        if live["stats"]["received"] == n || waiting.elapsed() > Duration::from_secs(60) {
            return live;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn mjpeg_streams_are_fed_synchronised_and_tracked() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, server, client) = served_fixture(dir.path());
    client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();
    let (_python, port) = mjpeg_server(dir.path(), &seq);
    let url = |camera: &str, query: &str| format!("{camera}=http://127.0.0.1:{port}/{camera}{query}");
    let (cam0, cam1, cam2, cam3) = (url("cam0", ""), url("cam1", "?length=0"), url("cam2", ""), url("cam3", "?drop=8"));
    let (stdout, stderr) = feed(&server, &["--frames", "30", &cam0, &cam1, &cam2, &cam3]);
    assert!(stdout.contains("120 frames posted from 4 cameras"), "{stdout}{stderr}");
    assert!(stderr.contains("cam3: http://") && stderr.contains("reopening in 0.5 s"), "{stderr}");
    let live = client.get("/live").unwrap();
    let sync = &live["sync"];
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        assert_eq!(sync["cameras"][camera]["received"], 30, "{live}");
    }
    assert_eq!(sync["cameras"]["cam0"]["timestamps"], "arrival", "{live}");
    // Arrival-stamped: the streams' frames of one instant land within a period (67 ms) of
    // each other, on a loaded test machine too (an idle one: a few ms).
    let spread = sync["spread_ms"]["p50"].as_f64().unwrap();
    eprintln!("timestamp spread within frame-sets: p50 {spread:.1} ms, max {} ms", sync["spread_ms"]["max"]);
    assert!(spread < 67.0, "{live}");
    let robots = wait_for_robots(&client);
    assert!(robots[0]["position"][2].as_f64().unwrap() > 0.05, "{robots:?}");
}

/// Four RTSP cameras, two H.264 and two MJPEG, on one clock: every frame stamped with the
/// camera's wall clock from its RTCP sender reports, on the stream's frame grid, frame-sets
/// grouped within a few milliseconds, and the robot located where the truth has it at the
/// frame its timestamp names.
#[test]
fn rtsp_streams_h264_and_mjpeg_are_fed_on_the_cameras_clock() {
    if !rtsp_server_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (seq, server, client) = served_fixture(dir.path());
    client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();
    // Three seconds of empty room, then the 30 frames, the last one held: 70 frames per
    // camera end after the robot's last move (a few frames are lost before the first
    // sender report).
    let (_python, port, mut out) = rtsp_server(&seq, 3.0);
    let cameras: Vec<String> = ["cam0", "cam1", "cam2", "cam3"]
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{c}=rtsp://127.0.0.1:{port}/{c}/{}", if i % 2 == 0 { "h264" } else { "mjpeg" }))
        .collect();
    let mut args = vec!["--frames", "70"];
    args.extend(cameras.iter().map(String::as_str));
    let (stdout, stderr) = feed(&server, &args);
    assert!(stdout.contains("280 frames posted from 4 cameras"), "{stdout}{stderr}");
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    let t0_s: f64 = line.trim().strip_prefix("T0 ").and_then(|t| t.parse().ok()).expect("T0");

    let live = client.get("/live").unwrap();
    let sync = &live["sync"];
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        assert_eq!(sync["cameras"][camera]["timestamps"], "rtcp", "{live}");
        assert_eq!(sync["cameras"][camera]["received"], 70, "{live}");
    }
    // One sender clock: the cameras' frames of one instant carry the same time, to the
    // jitter of the test server's pushes (about 1 ms on a loaded machine), whatever each
    // stream's own delay (H.264 ~20 ms more than MJPEG here).
    let spread = sync["spread_ms"]["p50"].as_f64().unwrap();
    eprintln!("RTSP timestamp spread within frame-sets: p50 {spread:.3} ms, max {} ms", sync["spread_ms"]["max"]);
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        let c = &sync["cameras"][camera];
        eprintln!(
            "{camera}: arrival minus timestamp {} ms, late {}, missing {}",
            c["clock_offset_ms"], c["late"], c["missing"]
        );
    }
    assert!(spread < 8.0, "{live}");

    let sequence = formats::Sequence::open(&seq).unwrap();
    let truth = sequence.ground_truth().unwrap().unwrap();
    let frame_times: Vec<u64> = sequence.streams()[0].frames.iter().map(|f| f.timestamp_ns).collect();
    let started = Instant::now();
    let (error_mm, k) = loop {
        let robots = wait_for_robots(&client);
        let robot = &robots[0];
        let at_s = robot["timestamp_ns"].as_u64().unwrap() as f64 / 1e9;
        // The frame a sender timestamp names: T0 + k / 15 s.
        let k = ((at_s - t0_s) * 15.0).round();
        let offset_ms = ((at_s - t0_s) * 15.0 - k).abs() / 15.0 * 1e3;
        assert!(offset_ms < 8.0, "timestamps {offset_ms:.1} ms off the frame grid: {robot}");
        // A second into the track (the robot enters at frame 10), where the live path has
        // settled; frames past the end hold the last one.
        if k >= 25.0 || started.elapsed() > Duration::from_secs(60) {
            let at = frame_times[(k.max(0.0) as usize).min(frame_times.len() - 1)];
            let row = truth.iter().find(|r| r.timestamp_ns == at).expect("the robot is in the room at frame k");
            let p: Vec<f64> = (0..2).map(|i| robot["position"][i].as_f64().unwrap()).collect();
            let error = ((p[0] - row.position_m[0]).powi(2) + (p[1] - row.position_m[1]).powi(2)).sqrt();
            break (error * 1e3, k);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    eprintln!("robot at frame {k}: {error_mm:.1} mm from the truth");
    // On a loaded machine the live path reports hull-stage estimates, 10-30 mm off at
    // 320x240; frames of instants two periods apart put the robot 50 mm off.
    assert!(error_mm < 50.0, "frame {k}: {error_mm:.1} mm");
}

/// A peer that is not an RTSP server, and one that does not answer: reported and retried
/// with a backoff, never fatal, nothing posted.
#[test]
fn rtsp_peers_that_fail_are_retried() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, server, client) = served_fixture(dir.path());
    let (_python, http_port) = mjpeg_server(dir.path(), &seq);
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let cameras = vec![
        ispace::feed::parse_camera_source(&format!("cam0=rtsp://127.0.0.1:{http_port}/cam0")).unwrap(),
        ispace::feed::parse_camera_source(&format!("cam1=rtsp://{}/cam1", silent.local_addr().unwrap())).unwrap(),
        ispace::feed::parse_camera_source("cam2=rtsp://127.0.0.1:1/cam2").unwrap(),
    ];
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopper = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(3));
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
    };
    let stats = ispace::feed::run_feed(&client, &cameras, None, &stop, Duration::from_secs(60), &|_| {}).unwrap();
    stopper.join().unwrap();
    for s in &stats {
        assert_eq!(s.posted, 0, "{s:?}");
        assert!(s.finished, "{s:?}");
    }
    let error = |i: usize| stats[i].last_error.clone().unwrap_or_default();
    assert!(stats[0].reconnects >= 2 && error(0).contains("DESCRIBE"), "{:?}", stats[0]);
    assert!(stats[2].reconnects >= 2 && error(2).contains("DESCRIBE"), "{:?}", stats[2]);
    // The silent peer holds the first DESCRIBE past the stop.
    assert!(stats[1].reconnects <= 1, "{:?}", stats[1]);
    drop(server);
}

/// Recordings played at their rate keep their relative timestamps: one frame-set per
/// recorded instant.
#[test]
fn recordings_are_fed_at_their_rate() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, server, client) = served_fixture(dir.path());
    let folder = |camera: &str| format!("{camera}={}", seq.join(camera).display());
    let whole = format!("cam3={}", seq.display());
    let started = Instant::now();
    let (stdout, _) = feed(&server, &[&folder("cam0"), &folder("cam1"), &folder("cam2"), &whole]);
    assert!(stdout.contains("120 frames posted from 4 cameras"), "{stdout}");
    assert!(started.elapsed() >= Duration::from_millis(29 * 66), "played at the recorded rate");
    // The last frame-sets wait out their deadline, then queue behind the training on a
    // loaded machine: wait until the live path has them all.
    let live = wait_for_frame_sets(&client, 30);
    assert_eq!(live["sync"]["spread_ms"]["max"], 0.0, "{live}");
    assert_eq!(live["sync"]["cameras"]["cam1"]["timestamps"], "sender", "{live}");
    assert_eq!(live["stats"]["received"], 30, "{live}");
    // Every frame reached the server (a post delayed past the deadline by a loaded machine
    // would be late, not mis-grouped: the spread stays 0).
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        assert_eq!(live["sync"]["cameras"][camera]["received"], 30, "{live}");
    }
    wait_for_robots(&client);
}

/// Four GStreamer pipelines (cargo feature `gstreamer`) playing the fixture's JPEG files at
/// 15 Hz: decoded to RGB, with the appsink appended, JPEG passed through, and grey. Every
/// frame reaches the server stamped with the pipeline clock, the frame-sets group within
/// a few milliseconds, and the robot is tracked.
#[cfg(feature = "gstreamer")]
#[test]
fn gstreamer_pipelines_are_fed_on_their_clock() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, server, client) = served_fixture(dir.path());
    client.post_json("/background", &serde_json::json!({"frame_sets": EMPTY_FRAMES})).unwrap();
    // multifilesrc reads numbered files: the ASL folders are named by timestamp.
    let numbered = |camera: &str| {
        let folder = dir.path().join("numbered").join(camera);
        std::fs::create_dir_all(&folder).unwrap();
        let mut files: Vec<PathBuf> =
            std::fs::read_dir(seq.join(camera).join("data")).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        for (k, file) in files.iter().enumerate() {
            std::fs::copy(file, folder.join(format!("{k:03}.jpg"))).unwrap();
        }
        format!(
            "multifilesrc location={}/%03d.jpg index=0 stop-index=29 caps=image/jpeg,framerate=15/1",
            folder.display()
        )
    };
    let cam0 = format!("cam0=gst:{} ! jpegdec ! videoconvert ! appsink", numbered("cam0"));
    let cam1 = format!("cam1=gst:{} ! jpegdec", numbered("cam1"));
    // JPEG passed through: re-encoded, as a multifilesrc carries no frame times.
    let cam2 = format!("cam2=gst:{} ! jpegdec ! jpegenc ! appsink", numbered("cam2"));
    let cam3 = format!("cam3=gst:{} ! jpegdec ! videoconvert ! video/x-raw,format=GRAY8 ! appsink", numbered("cam3"));
    let (stdout, stderr) = feed(&server, &[&cam0, &cam1, &cam2, &cam3]);
    assert!(stdout.contains("120 frames posted from 4 cameras"), "{stdout}{stderr}");
    assert!(stderr.contains("cam0: the pipeline reached its end"), "{stderr}");
    let live = wait_for_frame_sets(&client, 30);
    let sync = &live["sync"];
    for camera in ["cam0", "cam1", "cam2", "cam3"] {
        assert_eq!(sync["cameras"][camera]["received"], 30, "{live}");
        assert_eq!(sync["cameras"][camera]["timestamps"], "pipeline", "{live}");
    }
    // The pipelines start within milliseconds of each other, each on its own frame grid.
    let spread = sync["spread_ms"]["p50"].as_f64().unwrap();
    eprintln!("timestamp spread within frame-sets: p50 {spread:.1} ms, max {} ms", sync["spread_ms"]["max"]);
    assert!(spread < 20.0, "{live}");
    assert_eq!(live["stats"]["received"], 30, "{live}");
    let robots = wait_for_robots(&client);
    assert!(robots[0]["position"][2].as_f64().unwrap() > 0.05, "{robots:?}");
}

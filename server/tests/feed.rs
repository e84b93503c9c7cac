//! `ispace feed` against real peers: MJPEG streams served by Python's HTTP server (one with
//! Content-Length on every part, one without, one that drops the connection mid-stream),
//! and recordings played at their rate; the server synchronises the cameras and tracks.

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
    let live = client.get("/live").unwrap();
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

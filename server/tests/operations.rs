//! The server as a lab runs it: `/metrics` read by a Prometheus text parser, the settings'
//! precedence (flag, variable, file, default) and JSON log lines.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly

mod common;

use common::Server;
use fixtures::{Preset, Scene, SceneConfig};
use ispace_core::Resolution;
use prometheus_parse::{Scrape, Value};
use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn scrape(url: &str, token: Option<&str>) -> (Scrape, String) {
    let response = ispace::client::with_token(ureq::get(&format!("{url}/metrics")), token).call().unwrap();
    let content_type = response.headers().get("content-type").unwrap().to_str().unwrap().to_owned();
    assert!(content_type.starts_with("application/openmetrics-text"), "{content_type}");
    let text = response.into_body().read_to_string().unwrap();
    assert!(text.ends_with("# EOF\n"), "{text}");
    (Scrape::parse(text.lines().map(|l| Ok(l.to_owned()))).unwrap(), text)
}

/// The value of the sample `name` whose labels include `labels`.
fn value(scrape: &Scrape, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    scrape
        .samples
        .iter()
        .find(|s| s.metric == name && labels.iter().all(|(k, v)| s.labels.get(k) == Some(*v)))
        .and_then(|s| match &s.value {
            Value::Counter(v) | Value::Gauge(v) | Value::Untyped(v) => Some(*v),
            _ => None,
        })
}

#[test]
fn metrics_count_requests_frames_and_stages_and_need_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--token", "full", "--read-token", "reader"]);
    let client = server.client(Some("full"));
    // A scrape needs a credential like every endpoint; the read-only one is enough.
    let refused = ureq::get(&format!("{}/metrics", server.url)).call().unwrap_err();
    assert!(matches!(refused, ureq::Error::StatusCode(401)), "{refused}");
    let config =
        SceneConfig { frames: 24, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    assert_eq!(ispace::demo::run_feed(&client, &scene, Some(1), &stop).unwrap(), 24);
    for _ in 0..3 {
        client.get("/robots").unwrap();
    }
    assert!(client.get("/robots/999").is_err());
    assert!(client.get("/no/such/thing").is_err());
    // An event stream open while scraping.
    let address = server.url.strip_prefix("http://").unwrap();
    let mut events = std::net::TcpStream::connect(address).unwrap();
    write!(events, "GET /api/v1/events HTTP/1.1\r\nHost: {address}\r\nAuthorization: Bearer reader\r\n\r\n").unwrap();
    let mut head = [0u8; 12];
    events.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
    let started = Instant::now();
    let (metrics, text) = loop {
        let (metrics, text) = scrape(&server.url, Some("reader"));
        let located: f64 = ["measured", "hull_only"]
            .iter()
            .filter_map(|how| value(&metrics, "ispace_live_framesets_located_total", &[("how", how)]))
            .sum();
        if value(&metrics, "ispace_live_framesets_received_total", &[]) == Some(24.0) && located >= 20.0 {
            break (metrics, text);
        }
        assert!(started.elapsed() < Duration::from_secs(90), "{:?}", metrics.samples);
        std::thread::sleep(Duration::from_millis(200));
    };
    let robots = [("route", "/api/v1/robots"), ("method", "GET"), ("status", "200")];
    assert_eq!(value(&metrics, "ispace_http_requests_total", &robots), Some(3.0));
    // (The parser does not read braces inside label values: this line is matched as text.)
    let one = "ispace_http_requests_total{route=\"/api/v1/robots/{id}\",method=\"GET\",status=\"404\"} 1\n";
    assert!(text.contains(one), "{text}");
    // A path no route matches counts under `other`, never under its own name.
    let other = [("route", "other"), ("method", "GET"), ("status", "404")];
    assert_eq!(value(&metrics, "ispace_http_requests_total", &other), Some(1.0));
    let refused = [("route", "other"), ("method", "GET"), ("status", "401")];
    assert_eq!(value(&metrics, "ispace_http_requests_total", &refused), Some(1.0));
    assert!(!metrics.samples.iter().any(|s| s.labels.get("route").is_some_and(|r| r.contains("no/such"))));
    for camera in scene.cameras.ids() {
        assert_eq!(value(&metrics, "ispace_camera_frames_total", &[("camera", camera)]), Some(24.0), "{camera}");
        assert_eq!(value(&metrics, "ispace_camera_frames_late_total", &[("camera", camera)]), Some(0.0));
        let rate = value(&metrics, "ispace_camera_frame_rate_hertz", &[("camera", camera)]).unwrap();
        assert!((rate - 15.0).abs() < 3.0, "{camera}: {rate} Hz");
    }
    // Every frame decoded once, every located frame-set's stages timed.
    let decoded = value(&metrics, "ispace_stage_duration_seconds_count", &[("stage", "decode")]).unwrap();
    assert_eq!(decoded, 24.0 * scene.cameras.len() as f64);
    let hull = metrics
        .samples
        .iter()
        .find(|s| s.metric == "ispace_stage_duration_seconds" && s.labels.get("stage") == Some("hull"))
        .unwrap();
    let Value::Histogram(buckets) = &hull.value else { panic!("{hull:?}") };
    assert!(buckets.len() > 10 && buckets.windows(2).all(|w| w[0].count <= w[1].count), "{buckets:?}");
    assert_eq!(value(&metrics, "ispace_jobs", &[("state", "queued")]), Some(0.0));
    assert_eq!(value(&metrics, "ispace_event_subscribers", &[]), Some(1.0));
    drop(events);
}

fn print_config(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_ispace"));
    command.arg("serve").args(args).arg("--print-config");
    for key in ["ISPACE_TOKEN", "ISPACE_BIND", "ISPACE_DATA", "ISPACE_MAX_BODY_MIB", "ISPACE_CAMERAS", "ISPACE_CONFIG"]
    {
        command.env_remove(key);
    }
    command.envs(env.iter().copied()).output().unwrap()
}

#[test]
fn a_flag_beats_its_variable_which_beats_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("ispace.toml");
    std::fs::write(
        &file,
        "bind = \"127.0.0.1:9001\"\ndata = \"/from/file\"\nmax_body_mib = 8\ntoken = \"file-token\"\n\
         [cameras]\ncam0 = \"http://10.0.0.5:81/stream\"\n",
    )
    .unwrap();
    let path = file.to_str().unwrap();
    let output = print_config(
        &["--config", path, "--data", "/from/flag"],
        &[("ISPACE_DATA", "/from/env"), ("ISPACE_MAX_BODY_MIB", "16")],
    );
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let printed = String::from_utf8(output.stdout).unwrap();
    let settings: toml::Table = toml::from_str(&printed).unwrap();
    assert_eq!(settings["data"].as_str(), Some("/from/flag"), "{printed}");
    assert_eq!(settings["max_body_mib"].as_integer(), Some(16), "{printed}");
    assert_eq!(settings["bind"].as_str(), Some("127.0.0.1:9001"), "{printed}");
    assert_eq!(settings["max_sequence_mib"].as_integer(), Some(4096), "{printed}");
    assert_eq!(settings["cameras"]["cam0"].as_str(), Some("http://10.0.0.5:81/stream"), "{printed}");
    assert!(printed.contains("# token: set (not shown)") && !printed.contains("file-token"), "{printed}");
    // Cameras from the variable replace the file's.
    let output =
        print_config(&["--config", path], &[("ISPACE_CAMERAS", "cam1=http://10.0.0.6/s,cam2=http://10.0.0.7/s")]);
    let settings: toml::Table = toml::from_str(&String::from_utf8(output.stdout).unwrap()).unwrap();
    let cameras = settings["cameras"].as_table().unwrap();
    assert_eq!(cameras.keys().collect::<Vec<_>>(), ["cam1", "cam2"]);
    // The printed settings are a file that gives the same settings.
    let printed_file = dir.path().join("printed.toml");
    let first = print_config(&["--config", path], &[]);
    std::fs::write(&printed_file, &first.stdout).unwrap();
    let again = print_config(&["--config", printed_file.to_str().unwrap()], &[]);
    // (Without the token, which is not printed.)
    let strip = |o: &[u8]| {
        String::from_utf8_lossy(o).lines().filter(|l| !l.starts_with("# token")).collect::<Vec<_>>().join("\n")
    };
    assert_eq!(strip(&again.stdout), strip(&first.stdout));
    // A key the file format does not have is named, not ignored.
    std::fs::write(&file, "max_body_mb = 8\n").unwrap();
    let typo = print_config(&["--config", path], &[]);
    assert!(!typo.status.success());
    let stderr = String::from_utf8_lossy(&typo.stderr);
    assert!(stderr.contains("max_body_mb") && stderr.contains("ispace.toml"), "{stderr}");
}

#[test]
fn json_logs_are_one_object_per_line() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = Server::start_with(
        &dir.path().join("data"),
        &["--log-format", "json", "--token", "right"],
        &[("RUST_LOG", "info")],
        Stdio::piped(),
    );
    let url = server.url.clone();
    let refused = ispace::client::with_token(ureq::get(&format!("{url}/api/v1/robots")), Some("wrong")).call();
    assert!(matches!(refused, Err(ureq::Error::StatusCode(401))));
    let mut log = server.take_stderr().unwrap();
    let status = server.signal("TERM");
    assert!(status.success(), "{status}");
    let mut stderr = String::new();
    log.read_to_string(&mut stderr).unwrap();
    let lines: Vec<serde_json::Value> =
        stderr.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}"))).collect();
    let listening = lines.iter().find(|l| l["message"] == "listening").expect(&stderr);
    assert_eq!(listening["level"], "INFO");
    assert_eq!(format!("http://{}", listening["address"].as_str().unwrap()), url);
    let warning = lines.iter().find(|l| l["message"] == "refused credentials").expect(&stderr);
    assert_eq!(warning["level"], "WARN");
    assert_eq!(warning["path"], "/api/v1/robots");
    assert!(warning["client"].as_str().unwrap().starts_with("127.0.0.1"), "{warning}");
}

fn repository() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_owned()
}

#[test]
fn the_deployment_files_are_valid() {
    let deploy = repository().join("deploy");
    // The example settings file is one `--config` reads, with its documented defaults.
    let output = print_config(&["--config", deploy.join("ispace.toml").to_str().unwrap()], &[]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let settings: toml::Table = toml::from_str(&String::from_utf8(output.stdout).unwrap()).unwrap();
    assert_eq!(settings["bind"].as_str(), Some("127.0.0.1:8080"));
    // The systemd unit, where systemd's analyser is installed (it checks every directive and
    // that the ExecStart binary exists: this test's one stands in for /usr/local/bin's).
    let unit = std::fs::read_to_string(deploy.join("ispace.service")).unwrap();
    for directive in ["DynamicUser=yes", "StateDirectory=ispace", "KillSignal=SIGTERM", "NoNewPrivileges=yes"] {
        assert!(unit.contains(directive), "{directive}");
    }
    let analyse = Command::new("systemd-analyze").arg("--version").output();
    if analyse.is_ok_and(|o| o.status.success()) {
        let dir = tempfile::tempdir().unwrap();
        let local = dir.path().join("ispace.service");
        std::fs::write(&local, unit.replace("/usr/local/bin/ispace", env!("CARGO_BIN_EXE_ispace"))).unwrap();
        let verified = Command::new("systemd-analyze").arg("verify").arg(&local).output().unwrap();
        let stderr = String::from_utf8_lossy(&verified.stderr);
        assert!(verified.status.success() && !stderr.contains("ispace.service:"), "{stderr}");
    } else {
        eprintln!("skipped: systemd-analyze is not installed; the unit's directives were not verified");
    }
    let dockerfile = std::fs::read_to_string(deploy.join("Dockerfile")).unwrap();
    for part in ["AS build", "USER ispace", "VOLUME", "HEALTHCHECK", "/api/v1/health"] {
        assert!(dockerfile.contains(part), "{part}");
    }
}

/// Builds the image and waits for its health check, where a Docker daemon answers.
#[test]
fn the_docker_image_builds_and_becomes_healthy() {
    let daemon = Command::new("docker").args(["info", "--format", "{{.ServerVersion}}"]).output();
    if !daemon.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: no Docker daemon answers (`docker info` failed)");
        return;
    }
    let tag = format!("ispace-test:{}", std::process::id());
    let built = Command::new("docker")
        .args(["build", "-q", "-f", "deploy/Dockerfile", "-t", &tag, "."])
        .current_dir(repository())
        .status()
        .unwrap();
    assert!(built.success(), "docker build failed");
    let name = format!("ispace-test-{}", std::process::id());
    let run = Command::new("docker")
        .args(["run", "-d", "--rm", "--name", &name, "-e", "ISPACE_TOKEN=test-token", &tag])
        .status()
        .unwrap();
    assert!(run.success());
    let started = Instant::now();
    let health = loop {
        let status =
            Command::new("docker").args(["inspect", "--format", "{{.State.Health.Status}}", &name]).output().unwrap();
        let status = String::from_utf8_lossy(&status.stdout).trim().to_owned();
        if status != "starting" || started.elapsed() > Duration::from_secs(90) {
            break status;
        }
        std::thread::sleep(Duration::from_secs(1));
    };
    let _ = Command::new("docker").args(["stop", &name]).status();
    let _ = Command::new("docker").args(["rmi", &tag]).status();
    assert_eq!(health, "healthy");
}

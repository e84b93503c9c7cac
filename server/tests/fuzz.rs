//! Fuzzing what arrives from outside: uploaded archives (tar, tar.gz) through the extractor,
//! and request bodies (multipart frame-sets, JSON) through a real server. Every rejection
//! must be a 4xx with a problem document; nothing may panic, answer 5xx or stop the server.
//! Each target runs for a fixed budget (2 s; `ISPACE_FUZZ_SECONDS` for a longer run).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly

mod common;

use common::Server;
use fixtures::fuzz::{budget, fuzz};
use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace::archive::{ArchiveLimits, extract};
use ispace_core::Resolution;
use std::path::Path;
use std::time::Duration;

fn small_scene() -> Scene {
    let config = SceneConfig {
        frames: 3,
        cameras: 2,
        resolution: Resolution { width: 64, height: 48 },
        ..SceneConfig::default()
    };
    Scene::preset(Preset::Single, &config).unwrap()
}

/// Every file under `dir` (no links: the extractor writes regular files only).
fn files_under(dir: &Path) -> Result<(usize, u64), String> {
    let (mut files, mut bytes) = (0, 0);
    for entry in std::fs::read_dir(dir).map_err(|e| e.to_string())? {
        let entry = entry.map_err(|e| e.to_string())?;
        let kind = entry.file_type().map_err(|e| e.to_string())?;
        if kind.is_symlink() {
            return Err(format!("a link was written: {}", entry.path().display()));
        } else if kind.is_dir() {
            let (f, b) = files_under(&entry.path())?;
            files += f;
            bytes += b;
        } else {
            files += 1;
            bytes += entry.metadata().map_err(|e| e.to_string())?.len();
        }
    }
    Ok((files, bytes))
}

#[test]
fn fuzzed_archives_extract_within_their_limits_or_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let sequence = dir.path().join("seq");
    ispace::fixture::write_fixture(&small_scene(), &sequence, formats::FrameFormat::Png, &|_| {}).unwrap();
    let mut tar = tar::Builder::new(Vec::new());
    tar.append_dir_all("seq", &sequence).unwrap();
    let tar = tar.into_inner().unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &tar).unwrap();
    let seeds = vec![tar.clone(), gz.finish().unwrap()];
    let limits = ArchiveLimits { max_entries: 64, max_entry_bytes: 256 << 10, max_total_bytes: 2 << 20 };
    let report = fuzz("archives", &seeds, budget(Duration::from_secs(2)), |input| {
        let dest = tempfile::tempdir().map_err(|e| e.to_string())?;
        let result = extract(input, dest.path(), &limits);
        let (files, bytes) = files_under(dest.path())?;
        if files > limits.max_entries || bytes > limits.max_total_bytes {
            return Err(format!("{files} files, {bytes} bytes written past the limits"));
        }
        match result {
            Ok(extracted) if extracted.files != files => {
                Err(format!("reported {} files, wrote {files}", extracted.files))
            }
            Ok(_) => Ok(true),
            Err(e) if e.to_string().is_empty() => Err("an error without a message".into()),
            Err(_) => Ok(false),
        }
    });
    eprintln!("{report}");
    assert!(report.accepted > 0, "{report}");
}

/// Sends `body` and checks the answer: 2xx (accepted), or a 4xx problem document.
fn answered(agent: &ureq::Agent, method: &str, url: &str, content_type: &str, body: &[u8]) -> Result<bool, String> {
    let request = match method {
        "PUT" => agent.put(url),
        _ => agent.post(url),
    };
    let response = request.header("Content-Type", content_type).send(body).map_err(|e| format!("transport: {e}"))?;
    let status = response.status().as_u16();
    let problem = response.headers().get("content-type").is_some_and(|t| t.as_bytes() == b"application/problem+json");
    let text = response.into_body().read_to_string().map_err(|e| format!("reading the answer: {e}"))?;
    match status {
        200..=299 => Ok(true),
        400..=499
            if problem && serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|v| v["status"] == status) =>
        {
            Ok(false)
        }
        _ => Err(format!("{method} {url}: {status} {text}")),
    }
}

#[test]
fn fuzzed_request_bodies_get_a_2xx_or_a_4xx_problem() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &[]);
    let client = server.client(None);
    let scene = small_scene();
    let cameras = ispace::demo::cameras_json(&scene);
    client.put_json("/cameras", &cameras).unwrap();
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into();
    let api = format!("{}/api/v1", server.url);
    let fuzz_budget = budget(Duration::from_secs(2));

    // Multipart frame-sets: the boundary, the parts' headers, the images and the timestamp.
    const BOUNDARY: &str = "fuzz-boundary-91c2";
    let renderer = Renderer::new(&scene);
    let frameset = |k: usize| {
        let mut body = Vec::new();
        let mut part = |name: &str, data: &[u8]| {
            body.extend_from_slice(
                format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n").as_bytes(),
            );
            body.extend_from_slice(data);
            body.extend_from_slice(b"\r\n");
        };
        part("timestamp_ns", (1_000_000_000 + k as u64 * 66_666_667).to_string().as_bytes());
        for (c, id) in scene.cameras.ids().iter().enumerate() {
            part(id, &formats::encode_jpeg(&renderer.render(k, c).rgb, 80).unwrap());
        }
        body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
        body
    };
    let seeds: Vec<Vec<u8>> = (0..3).map(frameset).collect();
    let content_type = format!("multipart/form-data; boundary={BOUNDARY}");
    let report = fuzz("framesets", &seeds, fuzz_budget, |body| {
        answered(&agent, "POST", &format!("{api}/framesets"), &content_type, body)
    });
    eprintln!("{report}");
    assert!(report.accepted > 0, "{report}");

    // JSON bodies of every endpoint that takes one.
    let (arm, _) = ispace::manipulator::example_input(fixtures::manipulator::Example::One, 1, 1);
    let setup = serde_json::to_value(&arm.setup).unwrap();
    client.put_json("/manipulators/fz", &setup).unwrap();
    let markers = arm.frames.iter().find_map(|f| f.markers.clone()).unwrap();
    let observation = serde_json::json!({"timestamp_ns": 5_000_000_000u64, "markers": markers});
    // Landmarks on the floor and at two heights, where cam0 sees them.
    let cam0 = scene.cameras.cameras()[0].clone();
    let landmarks: Vec<serde_json::Value> = (0..10)
        .filter_map(|i| {
            let world =
                nalgebra::Point3::new(-1.0 + 0.7 * (i % 3) as f64, -0.8 + 0.5 * (i / 3) as f64, 0.15 * ((i * 7) % 4) as f64);
            let pixel = cam0.project(&world)?;
            Some(serde_json::json!({"name": format!("L{i}"), "world": [world.x, world.y, world.z], "pixel": [pixel.x, pixel.y]}))
        })
        .collect();
    let landmarks = serde_json::json!({ "landmarks": landmarks });
    let targets: [(&str, &str, &str, serde_json::Value); 6] = [
        ("cameras", "PUT", "/cameras", cameras.clone()),
        ("manipulator", "PUT", "/manipulators/fz", setup),
        ("observations", "POST", "/manipulators/fz/observations", observation),
        ("calibrate", "POST", "/cameras/cam0/calibrate", landmarks),
        ("background", "POST", "/background", serde_json::json!({"frame_sets": 20})),
        ("login", "POST", "/login", serde_json::json!({"token": "not-configured"})),
    ];
    for (name, method, path, seed) in targets {
        let seeds = vec![serde_json::to_vec_pretty(&seed).unwrap()];
        let url = format!("{api}{path}");
        let report = fuzz(name, &seeds, fuzz_budget, |body| answered(&agent, method, &url, "application/json", body));
        eprintln!("{report}");
    }
    // Still serving, with the cameras it was given last.
    assert_eq!(client.get("/health").unwrap()["status"], "ok");
}

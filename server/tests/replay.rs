//! `ispace replay` against a real server process: a rendered recording posted to the live
//! path on its schedule, the server's answers followed on `/events` and scored. Counts, ids
//! and errors are asserted, never times.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::Server;
use fixtures::{Preset, Scene, SceneConfig};
use formats::{FrameFormat, Sequence};
use ispace::fixture::write_fixture;
use ispace::replay::Feed;
use ispace_core::Resolution;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn fixture(dir: &Path, frames: usize) -> PathBuf {
    let config = SceneConfig { frames, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).unwrap();
    write_fixture(&scene, &dir.join("seq"), FrameFormat::Jpeg { quality: 90 }, &|_| {}).unwrap()
}

/// Replays `frames` rendered frame-sets at `speed` times their rate into a fresh server.
fn replayed(frames: usize, speed: f64, feed: Feed) -> ispace::replay::ReplayReport {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), frames);
    let server = Server::start(&dir.path().join("data"), &[]);
    let sequence = Sequence::open(&seq).unwrap();
    let client = server.client(None);
    let report =
        ispace::replay::replay(&client, &server.url, &sequence, speed, feed, Duration::from_secs(3), &|_| {}).unwrap();
    eprintln!("at {speed}x, {feed:?}:\n{}", report.summary());
    report
}

/// The server answers every frame-set but the last (whose motion waits for the next one),
/// at the recorded rate and when frame-sets come four times faster than that (a consumer
/// that cannot keep up refines fewer of them, it does not drop them), with the same ids;
/// and the same when each camera posts its own frames and the server synchronises them.
#[test]
fn every_frame_set_is_answered_at_any_speed() {
    for (speed, feed) in [(1.0, Feed::FrameSets), (4.0, Feed::FrameSets), (1.0, Feed::PerCamera)] {
        let report = replayed(40, speed, feed);
        assert_eq!((report.posted, report.refused), (40, 0), "{}", report.summary());
        assert_eq!(report.located, 39, "{}", report.summary());
        let scores = report.scores.as_ref().unwrap();
        assert_eq!((scores.id_switches, scores.false_positives), (0, 0), "{}", report.summary());
        // The last frame-set's robot is not answered yet; every other robot-frame is, its
        // first frame one frame-set late.
        assert!(scores.missed <= 1, "{}", report.summary());
        assert!(scores.rmse_xy_m().unwrap() < 0.03, "{}", report.summary());
        // One measured event per reported robot-frame, besides the early estimates.
        let measured = report.robots_per_frame_set.iter().map(|(n, k)| n * k).sum::<usize>();
        assert_eq!(report.robot_events, measured + report.predicted_events, "{}", report.summary());
        assert!(report.predicted_events > 0, "{}", report.summary());
        // Latencies are times: only their sanity is asserted (a loaded machine may end the
        // training after the short recording's first second has passed, leaving none).
        assert!(report.latencies_s.iter().all(|l| l.is_finite() && *l >= 0.0), "{}", report.summary());
    }
}

/// The command prints the same report; a bad speed and an unreachable server are errors that
/// say so.
#[test]
fn the_replay_command() {
    let dir = tempfile::tempdir().unwrap();
    let seq = fixture(dir.path(), 12);
    let server = Server::start(&dir.path().join("data"), &[]);
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_ispace"))
            .arg("replay")
            .arg(&seq)
            .args(args)
            .env_remove("ISPACE_TOKEN")
            .output()
            .unwrap()
    };
    let output = run(&["--server", &server.url, "--speed", "4", "--settle", "1"]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("12 frame-sets posted"), "{stdout}");
    assert!(stdout.contains("against ground truth"), "{stdout}");
    let output = run(&["--server", &server.url, "--speed", "0"]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("speed 0"), "{}", String::from_utf8_lossy(&output.stderr));
    let output = run(&["--server", "http://127.0.0.1:9", "--settle", "0"]);
    assert!(!output.status.success());
    assert!(
        String::from_utf8_lossy(&output.stderr).contains("127.0.0.1:9"),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

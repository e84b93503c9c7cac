//! Shared by the test binaries: one `ispace serve` process on an ephemeral loopback port,
//! killed when dropped, and inputs made from fixtures.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // not every binary uses all; tests fail loudly

use ispace::client::Client;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// A running `ispace serve`.
pub struct Server {
    child: Child,
    /// Its base address (`http://127.0.0.1:PORT`).
    pub url: String,
}

impl Server {
    /// Starts a server on `data` with extra arguments, once it prints its address.
    pub fn start(data: &Path, extra: &[&str]) -> Self {
        Self::start_with(data, extra, &[], Stdio::inherit())
    }

    /// [`Server::start`] with environment variables and where its stderr (the log) goes.
    pub fn start_with(data: &Path, extra: &[&str], env: &[(&str, &str)], stderr: Stdio) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ispace"))
            .args(["serve", "--bind", "127.0.0.1:0", "--data", data.to_str().unwrap()])
            .args(extra)
            .env_remove("ISPACE_TOKEN")
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let url = line.trim().strip_prefix("listening on ").expect(&line).to_owned();
        Self { child, url }
    }

    /// Its stderr, when started with a pipe there.
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.child.stderr.take()
    }

    /// SIGKILL and reap: no chance to clean up.
    pub fn kill(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    /// SIGINT (Ctrl-C), and wait up to 30 s for it to stop on its own.
    pub fn interrupt(&mut self) -> std::process::ExitStatus {
        self.signal("INT")
    }

    /// Sends signal `name` (`INT`, `TERM`), and waits up to 30 s for it to stop on its own.
    #[allow(dead_code)] // not every test binary sends SIGTERM
    pub fn signal(&mut self, name: &str) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        assert!(Command::new("kill").args([&format!("-{name}"), &pid]).status().unwrap().success());
        let started = std::time::Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(started.elapsed() < std::time::Duration::from_secs(30), "the server did not stop on SIG{name}");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// A client of it.
    pub fn client(&self, token: Option<&str>) -> Client {
        Client::new(&self.url, token.map(str::to_owned))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The fixture's true masks written as a sequence of binary silhouettes (what another
/// segmenter would give), with the fixture's cameras and ground truth.
pub fn masks_sequence(fixture: &Path, out: &Path) -> PathBuf {
    use formats::truth::{read_truth_mask, truth_mask_path};
    use formats::{FrameFormat, Sequence, SequenceWriter};
    let sequence = Sequence::open(fixture).unwrap();
    let sensors: Vec<_> = sequence.streams().iter().map(|s| (s.id.clone(), s.sensor.clone())).collect();
    let writer = SequenceWriter::create(out, &sensors, FrameFormat::Png).unwrap();
    for (c, stream) in sequence.streams().iter().enumerate() {
        for frame in &stream.frames {
            let ids = read_truth_mask(&truth_mask_path(fixture, &stream.id, frame.timestamp_ns)).unwrap();
            let mask = image::GrayImage::from_fn(ids.width(), ids.height(), |x, y| {
                image::Luma([if ids.get_pixel(x, y).0[0] != 0 { 255 } else { 0 }])
            });
            writer.write_frame(c, frame.timestamp_ns, &mask).unwrap();
        }
    }
    writer.add_ground_truth(&sequence.ground_truth().unwrap().unwrap());
    writer.finish().unwrap()
}

/// A copy of the PNG fixture at `fixture` in which the cameras `masks` send their true
/// silhouettes instead of images (said so in their `sensor.yaml` when `marked`).
pub fn mixed_sequence(fixture: &Path, out: &Path, masks: &[&str], marked: bool) -> PathBuf {
    let silhouettes = masks_sequence(fixture, &out.with_extension("masks"));
    copy_tree(fixture, out);
    let frame_files = |path: &Path, camera: &str| -> Vec<PathBuf> {
        let sequence = formats::Sequence::open(path).unwrap();
        let c = sequence.cameras().index_of(camera).unwrap();
        sequence.streams()[c].frames.iter().map(|f| f.file.clone()).collect()
    };
    for camera in masks {
        for (from, to) in frame_files(&silhouettes, camera).iter().zip(frame_files(out, camera)) {
            std::fs::copy(from, to).unwrap();
        }
        if marked {
            let yaml = out.join(camera).join("sensor.yaml");
            let mut config = formats::sensor_yaml::read(&yaml).unwrap();
            config.masks = true;
            formats::sensor_yaml::write(&yaml, &config).unwrap();
        }
    }
    out.to_owned()
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

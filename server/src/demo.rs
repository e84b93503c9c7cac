//! `ispace demo`: a rendered fixture fed to the server's live path at its real frame rate,
//! looping, so that the status page shows robots moving (with seed 002's arm and seed 000's
//! robot carrying its own camera beside them).

use crate::client::{Client, ClientError};
use fixtures::{Renderer, Scene};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The camera array of a scene as `PUT /cameras` takes it.
pub fn cameras_json(scene: &Scene) -> serde_json::Value {
    let cameras: Vec<serde_json::Value> = scene
        .cameras
        .iter()
        .map(|(id, camera)| {
            let config = formats::sensor_yaml::SensorConfig {
                camera: camera.clone(),
                rate_hz: Some(scene.rate_hz),
                comment: None,
                masks: false,
                ignored_keys: Vec::new(),
            };
            serde_json::to_value(crate::api::CameraJson::from_sensor(id, &config)).unwrap_or_default()
        })
        .collect();
    serde_json::json!({ "cameras": cameras })
}

/// Renders frame `k` of every camera (in parallel) as JPEG (quality 90, as a network camera
/// would send it).
pub fn render_frame(renderer: &Renderer<'_>, k: usize) -> Result<Vec<(String, Vec<u8>)>, image::ImageError> {
    let ids = renderer.scene().cameras.ids();
    (0..ids.len())
        .into_par_iter()
        .map(|c| {
            let view = renderer.render(k, c);
            Ok((ids[c].clone(), formats::encode_jpeg(&view.rgb, 90)?))
        })
        .collect()
}

/// Why the demo feed stopped.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The server refused or was unreachable.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// A frame could not be encoded.
    #[error("encoding a frame: {0}")]
    Encode(#[from] image::ImageError),
    /// The arm's setup could not be written as JSON.
    #[error("encoding the manipulator setup: {0}")]
    Json(#[from] serde_json::Error),
}

/// The demo feed's first timestamp (ns).
pub const FIRST_TIMESTAMP_NS: u64 = 1_000_000_000;

/// The time between two laps of the demo (ns): its robots restart, with new ids.
pub const LAP_GAP_NS: u64 = 2_000_000_000;

/// Configures the cameras and posts the scene's frames camera by camera at their real rate, rendering the
/// first loop as it goes (rendering keeps up with 15 Hz on two cores) and replaying it
/// afterwards, until `stop` or `loops` loops. Timestamps keep increasing across loops, with
/// a gap of [`LAP_GAP_NS`] between them.
/// Returns the frame-sets sent.
pub fn run_feed(client: &Client, scene: &Scene, loops: Option<usize>, stop: &AtomicBool) -> Result<usize, DemoError> {
    client.put_json("/cameras", &cameras_json(scene))?;
    // Beside the mobile robots, the paper's arm (seed 002, example 1) at 7.5 fps: one marker
    // observation every other frame-set.
    let (arm, _) = crate::manipulator::example_input(fixtures::manipulator::Example::One, 1, 1);
    let setup = serde_json::to_value(&arm.setup)?;
    client.put_json("/manipulators/scorbot", &setup)?;
    // And a robot carrying its own camera (seed 000, experiment 1) at 7.5 Hz: its map put
    // again at each lap (its track starts over), one step every other frame-set.
    let scout = fixtures::onboard::experiment(fixtures::onboard::Experiment::Accurate, 1);
    let (scout_input, _) = crate::onboard::scenario_json(&scout);
    let scout_setup = serde_json::json!({"camera": scout_input.camera, "landmarks": scout_input.landmarks});
    let renderer = Renderer::new(scene);
    let period_ns = (1e9 / scene.rate_hz) as u64;
    let mut frames: Vec<Vec<(String, Vec<u8>)>> = Vec::with_capacity(scene.frames);
    let started = Instant::now();
    let mut sent = 0usize;
    for lap in 0.. {
        if loops.is_some_and(|n| lap >= n) {
            break;
        }
        client.put_json("/onboard/scout", &scout_setup)?;
        for k in 0..scene.frames {
            if stop.load(Ordering::Relaxed) {
                return Ok(sent);
            }
            if frames.len() <= k {
                frames.push(render_frame(&renderer, k)?);
            }
            let due = Duration::from_nanos(sent as u64 * period_ns);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
            // Each lap starts LAP_GAP_NS after the last one ended, longer than the tracker
            // keeps an unseen track: the robots jump back to their starts, and a continuous
            // clock would let a track carry its id over to whichever robot restarts nearby.
            let timestamp_ns = FIRST_TIMESTAMP_NS + sent as u64 * period_ns + lap as u64 * LAP_GAP_NS;
            // Camera by camera, as cameras on their own machines send them: the server groups
            // the frames into frame-sets.
            for (id, data) in &frames[k] {
                client.post_camera_frame(id, timestamp_ns, data)?;
            }
            if sent.is_multiple_of(2)
                && let Some(markers) =
                    arm.frames.get((sent / 2) % arm.frames.len().max(1)).and_then(|f| f.markers.as_ref())
            {
                let body = serde_json::json!({"timestamp_ns": timestamp_ns, "markers": markers});
                client.post_json("/manipulators/scorbot/observations", &body)?;
            }
            if k % 2 == 1
                && let Some(step) = scout_input.steps.get(k / 2)
            {
                let step = crate::onboard::StepJson { timestamp_ns, ..step.clone() };
                client.post_json("/onboard/scout/steps", &serde_json::to_value(&step)?)?;
            }
            sent += 1;
        }
    }
    Ok(sent)
}

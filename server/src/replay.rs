//! `ispace replay`: a recorded sequence posted to a server's live path at its recorded rate
//! (or faster, or slower), with the server's answers followed on `/events`: how many
//! frame-sets were located, how many robots each reported, the latency from a frame-set's
//! POST to its robot events, and, with ground truth, the live errors. A user checks a
//! deployment with it; it is also the live benchmark.
//!
//! The frames are posted as their files' bytes (no re-encoding), one multipart request per
//! frame-set, each at `start + (t - t0) / speed`; a POST that is late does not delay the
//! schedule of the next. [`Feed::PerCamera`] posts each camera's frames from a thread of its
//! own instead (`POST /cameras/{id}/frames`), as cameras on their own machines do, and the
//! server synchronises them.

use crate::api::{Estimate, RobotStatus};
use crate::client::{Client, ClientError};
use formats::{Sequence, SequenceError};
use ispace_core::FrameSource;
use pipeline::evaluate::TrajectoryScores;
use pipeline::track::TrackState;
use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Why a replay stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The server refused or could not be reached.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The sequence could not be read.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    /// `/events` could not be followed.
    #[error("{url}: cannot follow the events: {reason}")]
    Events {
        /// The events URL.
        url: String,
        /// Why.
        reason: String,
    },
    /// The speed is not a positive number.
    #[error("speed {0}: must be a positive number")]
    Speed(f64),
}

/// How the frames are sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Feed {
    /// One multipart POST per frame-set (`POST /framesets`).
    #[default]
    FrameSets,
    /// Each camera's frames on their own, one thread per camera (`POST /cameras/{id}/frames`).
    PerCamera,
}

/// What a replay measured.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Frame-sets posted.
    pub posted: usize,
    /// Frame-sets whose POST the server refused (with the first refusal's message).
    pub refused: usize,
    /// The first refusal.
    pub first_refusal: Option<String>,
    /// Frame-sets the server reported located (a `frame` event).
    pub located: usize,
    /// Robot events received (an early `predicted` one and the `measured` one per robot and
    /// frame-set when the server publishes early estimates).
    pub robot_events: usize,
    /// Of those, early estimates (`estimate: predicted`).
    pub predicted_events: usize,
    /// Located frame-sets by how many robots each reported.
    pub robots_per_frame_set: BTreeMap<usize, usize>,
    /// Seconds from a frame-set's POST to each of its robots' first event (early or
    /// measured), over frame-sets posted at least a second after the first one was located
    /// (the background training's burst is not a latency), sorted.
    pub latencies_s: Vec<f64>,
    /// The same to each robot's measured event, sorted.
    pub measured_latencies_s: Vec<f64>,
    /// Scores of the measured robot events against the ground truth, when the sequence has
    /// it.
    pub scores: Option<TrajectoryScores>,
    /// Scores of the early estimates alone (when the server published any).
    pub early_scores: Option<TrajectoryScores>,
    /// Wall time of the posting (s).
    pub posting_s: f64,
}

impl ReplayReport {
    /// The `q`-quantile of the latencies to the first event (s).
    pub fn latency_quantile_s(&self, q: f64) -> Option<f64> {
        quantile(&self.latencies_s, q)
    }

    /// The report as a person reads it.
    pub fn summary(&self) -> String {
        let mut lines = vec![format!(
            "{} frame-sets posted in {:.1} s ({} refused), {} located by the server ({} dropped or not yet answered)",
            self.posted,
            self.posting_s,
            self.refused,
            self.located,
            self.posted.saturating_sub(self.refused + self.located)
        )];
        if let Some(refusal) = &self.first_refusal {
            lines.push(format!("  first refusal: {refusal}"));
        }
        let histogram: Vec<String> = self.robots_per_frame_set.iter().map(|(n, k)| format!("{n}: {k}")).collect();
        lines.push(format!(
            "robots per located frame-set: {} ({} robot events, {} of them early estimates)",
            histogram.join(", "),
            self.robot_events,
            self.predicted_events
        ));
        let latency = |name: &str, sorted: &[f64]| match (quantile(sorted, 0.5), quantile(sorted, 0.95), sorted.last())
        {
            (Some(p50), Some(p95), Some(max)) => format!(
                "latency, POST to {name} (after the first second): p50 {:.0} ms, p95 {:.0} ms, max {:.0} ms over {} robot-frames",
                p50 * 1e3,
                p95 * 1e3,
                max * 1e3,
                sorted.len()
            ),
            _ => format!("latency to {name}: no robot event after the first second"),
        };
        lines.push(latency("a robot's first event", &self.latencies_s));
        if self.predicted_events > 0 {
            lines.push(latency("its measured event", &self.measured_latencies_s));
        }
        if let Some(s) = &self.scores {
            let found = s.truth_count.saturating_sub(s.missed);
            lines.push(format!(
                "against ground truth: {found} of {} true robot-frames reported ({:.1} %), XY RMSE {}, {} id switches, {} false robots",
                s.truth_count,
                100.0 * found as f64 / s.truth_count.max(1) as f64,
                s.rmse_xy_m().map_or("-".to_owned(), |r| format!("{:.1} mm", r * 1e3)),
                s.id_switches,
                s.false_positives
            ));
        }
        if let Some(s) = &self.early_scores {
            lines.push(format!(
                "  the early estimates alone: XY RMSE {}, {} id switches, {} false robots",
                s.rmse_xy_m().map_or("-".to_owned(), |r| format!("{:.1} mm", r * 1e3)),
                s.id_switches,
                s.false_positives
            ));
        }
        lines.join("\n")
    }
}

/// The `q`-quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    (n > 0).then(|| sorted[(((n - 1) as f64) * q.clamp(0.0, 1.0)).round() as usize])
}

/// One server-sent event as the replay keeps it.
enum Heard {
    /// The events stream is open.
    Connected,
    /// A robot's state, when it arrived.
    Robot(Box<RobotStatus>, Instant),
    /// A frame-set located.
    Frame(u64),
}

/// Follows `/events` on a thread of its own (detached: it blocks on the stream and ends with
/// the process or the server).
fn follow_events(url: String, token: Option<String>, out: mpsc::Sender<Heard>) {
    std::thread::spawn(move || {
        let agent: ureq::Agent = ureq::Agent::config_builder().timeout_global(None).build().into();
        let Ok(response) = crate::client::with_token(agent.get(&url), token.as_deref()).call() else { return };
        if out.send(Heard::Connected).is_err() {
            return;
        }
        let mut reader = std::io::BufReader::new(response.into_body().into_reader());
        let (mut line, mut kind) = (String::new(), String::new());
        loop {
            line.clear();
            match std::io::BufRead::read_line(&mut reader, &mut line) {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
            let text = line.trim_end();
            if let Some(name) = text.strip_prefix("event:") {
                kind = name.trim().to_owned();
            } else if let Some(data) = text.strip_prefix("data:") {
                let heard = match kind.as_str() {
                    "robot" => serde_json::from_str::<RobotStatus>(data.trim())
                        .ok()
                        .filter(|r| r.kind == "mobile")
                        .map(|r| Heard::Robot(Box::new(r), Instant::now())),
                    "frame" => serde_json::from_str::<serde_json::Value>(data.trim())
                        .ok()
                        .and_then(|v| v["timestamp_ns"].as_u64())
                        .map(Heard::Frame),
                    _ => None,
                };
                if let Some(heard) = heard
                    && out.send(heard).is_err()
                {
                    return;
                }
            }
        }
    });
}

/// The camera array of a sequence as `PUT /cameras` takes it.
pub fn cameras_json(sequence: &Sequence) -> serde_json::Value {
    let cameras: Vec<serde_json::Value> = sequence
        .streams()
        .iter()
        .map(|s| serde_json::to_value(crate::api::CameraJson::from_sensor(&s.id, &s.sensor)).unwrap_or_default())
        .collect();
    serde_json::json!({ "cameras": cameras })
}

/// Replays `sequence` into the live path of the server `base` at `speed` times its recorded
/// rate: sets the server's cameras to the sequence's (which starts the live tracker over),
/// posts every frame-set on schedule, waits `settle` after the last for the answers, and
/// scores what `/events` said. `progress` gets the frame-sets posted so far.
pub fn replay(
    client: &Client,
    base: &str,
    sequence: &Sequence,
    speed: f64,
    feed: Feed,
    settle: Duration,
    progress: &dyn Fn(usize),
) -> Result<ReplayReport, ReplayError> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(ReplayError::Speed(speed));
    }
    let truth = sequence.ground_truth()?;
    let sets = sequence.frame_sets();
    let (heard_tx, heard) = mpsc::channel();
    let url = format!("{}/api/v1/events", base.trim_end_matches('/'));
    follow_events(url.clone(), client.token().map(str::to_owned), heard_tx);
    match heard.recv_timeout(Duration::from_secs(10)) {
        Ok(Heard::Connected) => {}
        _ => return Err(ReplayError::Events { url, reason: "no answer within 10 s".to_owned() }),
    }
    client.put_json("/cameras", &cameras_json(sequence))?;
    let mut report = ReplayReport::default();
    let mut posted_at: BTreeMap<u64, Instant> = BTreeMap::new();
    let (mut robots, mut located): (Vec<(RobotStatus, Instant)>, BTreeMap<u64, Instant>) =
        (Vec::new(), BTreeMap::new());
    let drain = |robots: &mut Vec<(RobotStatus, Instant)>, located: &mut BTreeMap<u64, Instant>| {
        while let Ok(h) = heard.try_recv() {
            match h {
                Heard::Robot(r, at) => robots.push((*r, at)),
                Heard::Frame(t) => {
                    located.entry(t).or_insert_with(Instant::now);
                }
                Heard::Connected => {}
            }
        }
    };
    let first_ns = sets.first().map_or(0, |s| s.timestamp_ns);
    let started = Instant::now();
    let due = |timestamp_ns: u64| Duration::from_secs_f64(timestamp_ns.saturating_sub(first_ns) as f64 * 1e-9 / speed);
    if feed == Feed::PerCamera {
        // The cameras post on their own; a frame-set's latency counts from its schedule.
        for set in &sets {
            posted_at.insert(set.timestamp_ns, started + due(set.timestamp_ns));
        }
        let refusals: std::sync::Mutex<(usize, Option<String>)> = std::sync::Mutex::new((0, None));
        std::thread::scope(|scope| {
            let cameras: Vec<_> = sequence
                .streams()
                .iter()
                .map(|stream| {
                    let (client, refusals) = (client.clone(), &refusals);
                    scope.spawn(move || {
                        for frame in &stream.frames {
                            if let Some(wait) = due(frame.timestamp_ns).checked_sub(started.elapsed()) {
                                std::thread::sleep(wait);
                            }
                            let result = std::fs::read(&frame.file)
                                .map_err(|e| format!("{}: {e}", frame.file.display()))
                                .and_then(|bytes| {
                                    client
                                        .post_camera_frame(&stream.id, frame.timestamp_ns, &bytes)
                                        .map_err(|e| e.to_string())
                                });
                            if let (Err(e), Ok(mut r)) = (result, refusals.lock()) {
                                r.0 += 1;
                                r.1.get_or_insert(e);
                            }
                        }
                    })
                })
                .collect();
            while !cameras.iter().all(std::thread::ScopedJoinHandle::is_finished) {
                std::thread::sleep(Duration::from_millis(50));
                drain(&mut robots, &mut located);
                progress(sets.iter().filter(|s| due(s.timestamp_ns) <= started.elapsed()).count());
            }
        });
        let (refused, first) = refusals.into_inner().unwrap_or_default();
        report.refused = refused;
        report.first_refusal = first;
        report.posted = sets.len();
    }
    for (k, set) in sets.iter().enumerate().filter(|_| feed == Feed::FrameSets) {
        if let Some(wait) = due(set.timestamp_ns).checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        let mut images: Vec<(String, Vec<u8>)> = Vec::new();
        for (c, index) in set.frames.iter().enumerate() {
            let (Some(i), Some(stream)) = (index, sequence.streams().get(c)) else { continue };
            let Some(frame) = stream.frames.get(*i) else { continue };
            let bytes = std::fs::read(&frame.file).map_err(SequenceError::io(&frame.file))?;
            images.push((stream.id.clone(), bytes));
        }
        let parts: Vec<(&str, &[u8])> = images.iter().map(|(id, b)| (id.as_str(), b.as_slice())).collect();
        posted_at.insert(set.timestamp_ns, Instant::now());
        if let Err(e) = client.post_frameset(set.timestamp_ns, &parts) {
            report.refused += 1;
            report.first_refusal.get_or_insert_with(|| e.to_string());
        }
        report.posted += 1;
        drain(&mut robots, &mut located);
        progress(k + 1);
    }
    report.posting_s = started.elapsed().as_secs_f64();
    // The answers of the last frame-sets: wait until the events stop for `settle`.
    let mut quiet_since = Instant::now();
    let mut seen = robots.len() + located.len();
    while quiet_since.elapsed() < settle {
        std::thread::sleep(Duration::from_millis(50));
        drain(&mut robots, &mut located);
        if robots.len() + located.len() != seen {
            seen = robots.len() + located.len();
            quiet_since = Instant::now();
        }
    }
    report.located = located.keys().filter(|t| posted_at.contains_key(t)).count();
    report.robot_events = robots.len();
    report.predicted_events = robots.iter().filter(|(r, _)| r.estimate == Estimate::Predicted).count();
    // Per frame-set and robot: its first event's arrival, its measured state and arrival.
    type Answer<'a> = (Instant, Option<(&'a RobotStatus, Instant)>);
    let mut early: BTreeMap<u64, Vec<&RobotStatus>> = BTreeMap::new();
    for (robot, _) in robots.iter().filter(|(r, _)| r.estimate == Estimate::Predicted) {
        early.entry(robot.timestamp_ns).or_default().push(robot);
    }
    let mut by_frame: BTreeMap<u64, BTreeMap<u32, Answer<'_>>> = BTreeMap::new();
    for (robot, at) in &robots {
        let entry = by_frame.entry(robot.timestamp_ns).or_default().entry(robot.id).or_insert((*at, None));
        if robot.estimate == Estimate::Measured {
            entry.1 = Some((robot, *at));
        }
    }
    // Latency from the frame-sets posted a second after the first was located.
    let steady_from = located.values().min().map(|&first| first + Duration::from_secs(1));
    for (t, robots) in &by_frame {
        let (Some(&posted), Some(steady)) = (posted_at.get(t), steady_from) else { continue };
        if posted < steady {
            continue;
        }
        for (first, measured) in robots.values() {
            report.latencies_s.push(first.saturating_duration_since(posted).as_secs_f64());
            if let Some((_, at)) = measured {
                report.measured_latencies_s.push(at.saturating_duration_since(posted).as_secs_f64());
            }
        }
    }
    report.latencies_s.sort_by(f64::total_cmp);
    report.measured_latencies_s.sort_by(f64::total_cmp);
    let measured_of = |t: &u64| -> Vec<&RobotStatus> {
        by_frame.get(t).map(|m| m.values().filter_map(|(_, r)| r.map(|(r, _)| r)).collect()).unwrap_or_default()
    };
    for t in located.keys().filter(|t| posted_at.contains_key(t)) {
        *report.robots_per_frame_set.entry(measured_of(t).len()).or_insert(0) += 1;
    }
    if let Some(truth) = truth {
        let tolerance = sequence.default_tolerance_ns();
        let frame_s = sequence.frame_period_ns().map_or(1.0 / 15.0, |p| p as f64 * 1e-9);
        let (mut scores, mut early_scores) = (TrajectoryScores::default(), TrajectoryScores::default());
        for set in &sets {
            let rows: Vec<_> =
                truth.iter().filter(|r| r.timestamp_ns.abs_diff(set.timestamp_ns) <= tolerance).copied().collect();
            let states: Vec<TrackState> = measured_of(&set.timestamp_ns).into_iter().map(track_state).collect();
            scores.add(&states, &rows, frame_s);
            if let Some(predicted) = early.get(&set.timestamp_ns) {
                let states: Vec<TrackState> = predicted.iter().map(|r| track_state(r)).collect();
                early_scores.add(&states, &rows, frame_s);
            }
        }
        report.scores = Some(scores);
        report.early_scores = (report.predicted_events > 0).then_some(early_scores);
    }
    Ok(report)
}

/// A robot event as the scores take it.
fn track_state(r: &RobotStatus) -> TrackState {
    TrackState {
        id: r.id,
        position_m: r.position.into(),
        velocity_m_s: r.velocity.into(),
        angular_velocity_rad_s: r.angular_velocity.into(),
        position_sigma_m: nalgebra::Vector3::new(
            r.pose.position_covariance[0].sqrt(),
            r.pose.position_covariance[4].sqrt(),
            r.pose.position_covariance[8].sqrt(),
        ),
        yaw_rad: r.pose.yaw,
        yaw_sigma_rad: r.pose.yaw_sigma,
        heading_resolved: r.pose.heading_resolved,
    }
}

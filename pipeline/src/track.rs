//! Robot tracks with persistent ids: gated association of each frame-set's measurements to
//! the predicted tracks, and a constant-velocity Kalman filter per track that fuses the
//! measured positions with the measured velocities (seed 001's motion `rho_k`).
//!
//! Per axis the state is `(p, v)` with white-acceleration process noise; a measurement is a
//! position, optionally with a velocity. The heading has a filter of the same shape,
//! `(yaw, yaw rate)`, fed the measured yaw rates and the footprint's long axis, and the
//! prediction turns the floor-plane velocity at that rate (a coordinated turn).
//!
//! **Heading.** A box's footprint gives its long axis only up to pi (front and back look
//! alike from above); each axis measurement is unwrapped to the branch nearest the track's
//! yaw, so the heading stays continuous. Which end is the front is the direction of travel:
//! the first time the track moves clearly (speed above three standard deviations and
//! 5 cm/s) along its axis (within 60 degrees), the heading is turned by pi if it points
//! backwards, its past steps with it, and is never flipped again (a robot that later
//! reverses keeps its heading). Until then it is reported with its ambiguity, and a robot
//! whose footprint has no long axis (a square, a cylinder) has a heading from its rates
//! alone, starting with the standard deviation of pi. A
//! measurement no track claims starts a tentative track, confirmed on its second hit (one
//! spurious blob never gets an id); a track unmatched for [`TrackerParams::max_missed_s`] is
//! dropped, so a robot that leaves and comes back later gets a new id.
//!
//! Offline ([`Tracker::with_history`]) every track keeps its filter's predictions and
//! estimates, and [`Tracker::smoothed`] runs the Rauch-Tung-Striebel smoother over them:
//! each estimate then uses the measurements after it as well as before. A causal filter that
//! fuses a biased velocity (a motion that underestimates a turn) carries the position ahead by
//! the bias times its memory; the backward pass carries it back by as much, so the smoothed
//! track keeps the positions' accuracy and the velocities' smoothness without the lag.

use nalgebra::{Matrix2, Point3, Vector2, Vector3};
use std::collections::HashMap;
use std::f64::consts::PI;

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Association gate in the floor plane (m).
    pub gate_m: f64,
    /// White-acceleration density of the motion model (m/s^2 per sqrt(Hz)).
    pub acceleration_m_s2: f64,
    /// Yaw-acceleration density (rad/s^2 per sqrt(Hz)).
    pub yaw_acceleration_rad_s2: f64,
    /// A track unmatched for this long is dropped (s).
    pub max_missed_s: f64,
    /// Hits before a track is reported.
    pub confirm_hits: usize,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self { gate_m: 0.3, acceleration_m_s2: 1.0, yaw_acceleration_rad_s2: 2.0, max_missed_s: 1.0, confirm_hits: 2 }
    }
}

/// One frame-set's evidence of one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Position (m, world).
    pub position_m: Point3<f64>,
    /// Standard deviation of each position coordinate (m).
    pub position_sigma_m: f64,
    /// Velocity of that point and its per-axis standard deviation (m/s), when measured.
    pub velocity: Option<(Vector3<f64>, f64)>,
    /// Yaw rate and its standard deviation (rad/s), when measured.
    pub yaw_rate: Option<(f64, f64)>,
    /// The footprint's long axis about z (rad, modulo pi) and its standard deviation.
    pub long_axis: Option<(f64, f64)>,
    /// Full angular velocity (rad/s), when measured.
    pub angular_velocity: Option<Vector3<f64>>,
}

/// A track's state as reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Persistent id (from 1).
    pub id: u32,
    /// Filtered position (m).
    pub position_m: Point3<f64>,
    /// Filtered velocity (m/s).
    pub velocity_m_s: Vector3<f64>,
    /// Angular velocity (rad/s): the filtered yaw rate about z, plus any measured tilt rates.
    pub angular_velocity_rad_s: Vector3<f64>,
    /// Standard deviation of the position, per axis (m): the axes are filtered apart, so
    /// the position covariance is diagonal.
    pub position_sigma_m: Vector3<f64>,
    /// Heading about world z (rad, continuous: not wrapped to a turn, 0 along +x).
    pub yaw_rad: f64,
    /// Its standard deviation (rad); pi while only its rates are known.
    pub yaw_sigma_rad: f64,
    /// Whether the front is known (the track has moved along its axis); before, the
    /// heading may be off by pi.
    pub heading_resolved: bool,
}

#[derive(Debug, Clone)]
struct Axis {
    x: Vector2<f64>,
    p: Matrix2<f64>,
}

impl Axis {
    fn new(position: f64, sigma: f64, velocity: Option<(f64, f64)>) -> Self {
        let (v, sv) = velocity.unwrap_or((0.0, 1.0));
        Self { x: Vector2::new(position, v), p: Matrix2::new(sigma * sigma, 0.0, 0.0, sv * sv) }
    }

    fn predict(&mut self, dt: f64, q: f64) {
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        let noise = Matrix2::new(dt3 / 3.0, dt2 / 2.0, dt2 / 2.0, dt) * (q * q);
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + noise;
    }

    fn update(&mut self, row: Vector2<f64>, z: f64, sigma: f64) {
        let s = (row.transpose() * self.p * row)[0] + sigma * sigma;
        let k = self.p * row / s;
        self.x += k * (z - row.dot(&self.x));
        self.p = (Matrix2::identity() - k * row.transpose()) * self.p;
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: u32,
    axes: [Axis; 3],
    /// `(yaw, yaw rate)` and their covariance.
    heading: Axis,
    heading_resolved: bool,
    tilt: Vector3<f64>,
    hits: usize,
    last_seen_ns: u64,
    time_ns: u64,
    /// Offline only: the filter's steps, oldest first.
    history: Vec<Step>,
    /// Offline only, within one update: the interval (s) and the prediction this update
    /// advanced the track by, before any measurement.
    predicted: Option<(f64, FilterState)>,
}

/// A track's filter state as the smoother needs it: per axis, and the heading.
type FilterState = ([Axis; 3], Axis);

/// One filter step of one track, as the smoother needs it.
#[derive(Debug, Clone)]
struct Step {
    time_ns: u64,
    /// Time since the previous step (s); 0 for the first.
    dt_s: f64,
    /// Per axis and the heading, the prediction into this step (the estimate itself for the
    /// first step).
    predicted: FilterState,
    /// The same after this step's measurement (the prediction when there was none).
    estimated: FilterState,
    /// Whether a measurement was applied (only those steps are reported).
    measured: bool,
    tilt: Vector3<f64>,
    heading_resolved: bool,
}

impl Track {
    fn position(&self) -> Point3<f64> {
        position_of(&self.axes)
    }
}

/// All tracks.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u32,
    /// Whether tracks keep their steps for [`Self::smoothed`].
    keep_history: bool,
    /// Dropped tracks' histories (offline only).
    finished: Vec<(u32, Vec<Step>)>,
}

impl Tracker {
    /// An empty tracker.
    pub fn new(params: TrackerParams) -> Self {
        Self { params, tracks: Vec::new(), next_id: 1, keep_history: false, finished: Vec::new() }
    }

    /// A tracker for a recorded sequence: it keeps every track's steps, so that
    /// [`Self::smoothed`] can revise them once the whole sequence is in (memory grows with
    /// the sequence; a live tracker must not keep them).
    pub fn with_history(params: TrackerParams) -> Self {
        Self { keep_history: true, ..Self::new(params) }
    }

    /// The smoothed state of every track at every step it was measured, by (id, time):
    /// the Rauch-Tung-Striebel backward pass over each track's filter steps (see the module
    /// documentation). Empty without [`Self::with_history`].
    pub fn smoothed(&self) -> HashMap<(u32, u64), TrackState> {
        let mut out = HashMap::new();
        let histories =
            self.finished.iter().map(|(id, h)| (*id, h)).chain(self.tracks.iter().map(|t| (t.id, &t.history)));
        for (id, history) in histories {
            for (step, (axes, heading)) in history.iter().zip(smooth(history)) {
                if step.measured {
                    out.insert((id, step.time_ns), state_from(id, &axes, &heading, step.tilt, step.heading_resolved));
                }
            }
        }
        out
    }

    /// The tracks started or updated at `timestamp_ns` that are not confirmed yet: what an
    /// offline run reports for a robot's first frame once its track is confirmed.
    pub fn tentative(&self, timestamp_ns: u64) -> Vec<TrackState> {
        self.tracks
            .iter()
            .filter(|t| t.hits < self.params.confirm_hits && t.last_seen_ns == timestamp_ns)
            .map(state_of)
            .collect()
    }

    /// Predicted states of the confirmed tracks at `timestamp_ns` (does not change them).
    pub fn predict(&self, timestamp_ns: u64) -> Vec<TrackState> {
        self.tracks
            .iter()
            .filter(|t| t.hits >= self.params.confirm_hits)
            .map(|t| {
                let mut t = t.clone();
                self.advance(&mut t, timestamp_ns);
                state_of(&t)
            })
            .collect()
    }

    fn advance(&self, track: &mut Track, timestamp_ns: u64) {
        if timestamp_ns <= track.time_ns {
            return;
        }
        let dt = (timestamp_ns - track.time_ns) as f64 * 1e-9;
        let v = Vector2::new(track.axes[0].x[1], track.axes[1].x[1]);
        for axis in &mut track.axes {
            axis.predict(dt, self.params.acceleration_m_s2);
        }
        // The floor-plane velocity turns at the filtered yaw rate over the interval (a
        // coordinated turn): the step is the arc's chord, not the tangent, which runs outside
        // a curve by theta / 2 of the step (2.5 mm per frame for `fast`, 0.1 rad per frame).
        let (step, turned) = turn(v, track.heading.x[1] * dt, dt);
        for (i, axis) in track.axes.iter_mut().take(2).enumerate() {
            axis.x[0] += step[i] - v[i] * dt;
            axis.x[1] = turned[i];
        }
        track.heading.predict(dt, self.params.yaw_acceleration_rad_s2);
        track.time_ns = timestamp_ns;
    }

    /// Takes one frame-set's measurements; returns, per measurement, the id of the track it
    /// was given to (tentative tracks included; 0 for a fragment of a tracked robot, which is
    /// dropped), and the states of the confirmed tracks seen.
    pub fn update(&mut self, timestamp_ns: u64, measurements: &[Measurement]) -> (Vec<u32>, Vec<TrackState>) {
        let tracks = std::mem::take(&mut self.tracks);
        let (mut tracks, dropped): (Vec<Track>, Vec<Track>) = tracks
            .into_iter()
            .partition(|t| (timestamp_ns.saturating_sub(t.last_seen_ns)) as f64 * 1e-9 <= self.params.max_missed_s);
        if self.keep_history {
            self.finished.extend(dropped.into_iter().map(|t| (t.id, t.history)));
        }
        for t in &mut tracks {
            let previous_ns = t.time_ns;
            self.advance(t, timestamp_ns);
            if self.keep_history {
                let dt_s = timestamp_ns.saturating_sub(previous_ns) as f64 * 1e-9;
                t.predicted = Some((dt_s, (t.axes.clone(), t.heading.clone())));
            }
        }
        // Gated nearest-neighbour association, closest pairs first.
        let mut pairs = Vec::new();
        for (m, measurement) in measurements.iter().enumerate() {
            for (t, track) in tracks.iter().enumerate() {
                let d = (measurement.position_m.xy() - track.position().xy()).norm();
                // The longer a track went unseen (dropped frames, occlusion), the farther the
                // robot may have gone from its prediction.
                let unseen_s = timestamp_ns.saturating_sub(track.last_seen_ns) as f64 * 1e-9;
                if d <= self.params.gate_m + self.params.acceleration_m_s2 * unseen_s {
                    // Confirmed tracks win ties against tentative ones.
                    let rank = if track.hits >= self.params.confirm_hits { 0 } else { 1 };
                    pairs.push((rank, d, m, t));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let mut assigned = vec![None; measurements.len()];
        let mut taken = vec![false; tracks.len()];
        for (_, _, m, t) in pairs {
            if assigned[m].is_some() || taken[t] {
                continue;
            }
            assigned[m] = Some(t);
            taken[t] = true;
        }
        let mut ids = Vec::with_capacity(measurements.len());
        let mut seen = Vec::new();
        for (m, measurement) in measurements.iter().enumerate() {
            let index = match assigned[m] {
                Some(t) => {
                    apply(&mut tracks[t], measurement);
                    t
                }
                // A fragment of a robot already tracked (a hull split in two, a shadow) does
                // not start a track of its own.
                None if tracks
                    .iter()
                    .any(|t| (t.position().xy() - measurement.position_m.xy()).norm() <= self.params.gate_m) =>
                {
                    ids.push(0);
                    continue;
                }
                None => {
                    tracks.push(start(self.next_id, timestamp_ns, measurement));
                    self.next_id += 1;
                    tracks.len() - 1
                }
            };
            let track = &mut tracks[index];
            track.hits += 1;
            track.last_seen_ns = timestamp_ns;
            ids.push(track.id);
            if track.hits >= self.params.confirm_hits {
                seen.push(state_of(track));
            }
        }
        if self.keep_history {
            for track in &mut tracks {
                let prediction = track.predicted.take();
                if track.history.last().is_some_and(|last| last.time_ns == timestamp_ns) {
                    continue;
                }
                let measured = track.last_seen_ns == timestamp_ns;
                let estimated = (track.axes.clone(), track.heading.clone());
                // A track started now: its first estimate is its own prediction.
                let (dt_s, predicted) =
                    prediction.filter(|_| !track.history.is_empty()).unwrap_or((0.0, estimated.clone()));
                track.history.push(Step {
                    time_ns: timestamp_ns,
                    dt_s,
                    predicted,
                    estimated,
                    measured,
                    tilt: track.tilt,
                    heading_resolved: track.heading_resolved,
                });
            }
        }
        self.tracks = tracks;
        (ids, seen)
    }
}

/// Over `dt`, a floor-plane velocity `v` turning by `theta` at a constant rate: the step
/// (the chord of the arc) and the final velocity. The step is `dt J(theta) v` with
/// `J = [[sin t / t, -(1 - cos t) / t], [(1 - cos t) / t, sin t / t]]`.
fn turn(v: Vector2<f64>, theta: f64, dt: f64) -> (Vector2<f64>, Vector2<f64>) {
    let (sin, cos) = theta.sin_cos();
    let (a, b) =
        if theta.abs() < 1e-6 { (1.0 - theta * theta / 6.0, theta / 2.0) } else { (sin / theta, (1.0 - cos) / theta) };
    let step = Vector2::new(a * v.x - b * v.y, b * v.x + a * v.y) * dt;
    (step, Vector2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y))
}

fn start(id: u32, timestamp_ns: u64, m: &Measurement) -> Track {
    let axis = |i: usize| Axis::new(m.position_m[i], m.position_sigma_m, m.velocity.map(|(v, s)| (v[i], s)));
    Track {
        id,
        axes: [axis(0), axis(1), axis(2)],
        heading: {
            let (rate, rate_sigma) = m.yaw_rate.unwrap_or((0.0, 1.0));
            let mut heading = Axis::new(0.0, std::f64::consts::PI, Some((rate, rate_sigma)));
            if let Some((axis, sigma)) = m.long_axis {
                heading.update(Vector2::new(1.0, 0.0), axis, sigma);
            }
            heading
        },
        heading_resolved: false,
        tilt: m.angular_velocity.map_or(Vector3::zeros(), |w| Vector3::new(w.x, w.y, 0.0)),
        hits: 0,
        last_seen_ns: timestamp_ns,
        time_ns: timestamp_ns,
        history: Vec::new(),
        predicted: None,
    }
}

fn apply(track: &mut Track, m: &Measurement) {
    for (i, axis) in track.axes.iter_mut().enumerate() {
        axis.update(Vector2::new(1.0, 0.0), m.position_m[i], m.position_sigma_m);
        if let Some((v, sigma)) = m.velocity {
            axis.update(Vector2::new(0.0, 1.0), v[i], sigma);
        }
    }
    if let Some((rate, sigma)) = m.yaw_rate {
        track.heading.update(Vector2::new(0.0, 1.0), rate, sigma);
    }
    if let Some((axis, sigma)) = m.long_axis {
        // The branch of the axis nearest the heading (the footprint's symmetry).
        let yaw = track.heading.x[0];
        let z = axis + PI * ((yaw - axis) / PI).round();
        track.heading.update(Vector2::new(1.0, 0.0), z, sigma);
    }
    if let Some(w) = m.angular_velocity {
        track.tilt = Vector3::new(w.x, w.y, 0.0);
    }
    resolve_front(track);
}

/// Turns the heading to the direction of travel the first time the track moves clearly
/// along its axis (see the module documentation), its past steps with it.
fn resolve_front(track: &mut Track) {
    /// Slowest travel that tells the front (m/s).
    const MIN_SPEED_M_S: f64 = 0.05;
    if track.heading_resolved || track.heading.p[(0, 0)] > 0.5f64.powi(2) {
        return;
    }
    let v = Vector2::new(track.axes[0].x[1], track.axes[1].x[1]);
    let sigma_v = (track.axes[0].p[(1, 1)] + track.axes[1].p[(1, 1)]).sqrt();
    if v.norm() < MIN_SPEED_M_S.max(3.0 * sigma_v) {
        return;
    }
    let along = (v.y.atan2(v.x) - track.heading.x[0]).cos();
    if along.abs() < 0.5 {
        // Sideways (a holonomic base): the travel says nothing of the front.
        return;
    }
    if along < 0.0 {
        track.heading.x[0] += PI;
        for step in &mut track.history {
            step.predicted.1.x[0] += PI;
            step.estimated.1.x[0] += PI;
        }
        if let Some((_, (_, heading))) = &mut track.predicted {
            heading.x[0] += PI;
        }
    }
    track.heading_resolved = true;
}

/// Rauch-Tung-Striebel over one track's steps: per axis and for the heading
/// `C = P_k F^T P_{k+1|k}^-1`, `x_k|N = x_k + C (x_{k+1|N} - x_{k+1|k})` with the
/// constant-velocity (constant-rate) `F`. The predictions are the filter's own (its
/// coordinated turn included).
fn smooth(history: &[Step]) -> Vec<FilterState> {
    let mut out: Vec<FilterState> = history.iter().map(|s| s.estimated.clone()).collect();
    for k in (0..history.len().saturating_sub(1)).rev() {
        let next = &history[k + 1];
        let f = Matrix2::new(1.0, next.dt_s, 0.0, 1.0);
        let (later_axes, later_heading) = out[k + 1].clone();
        let (axes, heading) = &mut out[k];
        let pairs = axes.iter_mut().zip(&next.predicted.0).zip(&later_axes);
        for ((axis, predicted), later) in pairs.chain([((heading, &next.predicted.1), &later_heading)]) {
            let Some(inverse) = predicted.p.try_inverse() else { continue };
            let gain = axis.p * f.transpose() * inverse;
            axis.x += gain * (later.x - predicted.x);
            axis.p += gain * (later.p - predicted.p) * gain.transpose();
        }
    }
    out
}

fn state_of(t: &Track) -> TrackState {
    state_from(t.id, &t.axes, &t.heading, t.tilt, t.heading_resolved)
}

fn position_of(axes: &[Axis; 3]) -> Point3<f64> {
    Point3::new(axes[0].x[0], axes[1].x[0], axes[2].x[0])
}

/// The reported state of track `id` from its per-axis filters, heading and tilt rates.
fn state_from(id: u32, axes: &[Axis; 3], heading: &Axis, tilt: Vector3<f64>, heading_resolved: bool) -> TrackState {
    TrackState {
        id,
        position_m: position_of(axes),
        velocity_m_s: Vector3::new(axes[0].x[1], axes[1].x[1], axes[2].x[1]),
        angular_velocity_rad_s: tilt + Vector3::new(0.0, 0.0, heading.x[1]),
        position_sigma_m: Vector3::new(axes[0].p[(0, 0)].sqrt(), axes[1].p[(0, 0)].sqrt(), axes[2].p[(0, 0)].sqrt()),
        yaw_rad: heading.x[0],
        yaw_sigma_rad: heading.p[(0, 0)].max(0.0).sqrt(),
        heading_resolved,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64) -> Measurement {
        Measurement {
            position_m: Point3::new(x, y, 0.15),
            position_sigma_m: 0.01,
            velocity: None,
            yaw_rate: None,
            long_axis: None,
            angular_velocity: None,
        }
    }

    #[test]
    fn two_crossing_robots_keep_their_ids() {
        let mut tracker = Tracker::new(TrackerParams::default());
        let dt_ns = 66_666_667u64;
        let mut first_ids = None;
        for k in 0..40u64 {
            let t = k as f64 * dt_ns as f64 * 1e-9;
            // Robot a moves +x, robot b -x, 0.2 m apart in y: they pass at t = 1 s.
            let a = at(-0.5 + 0.5 * t, 0.1);
            let b = at(0.5 - 0.5 * t, -0.1);
            let mut with_velocity = [a, b];
            with_velocity[0].velocity = Some((Vector3::new(0.5, 0.0, 0.0), 0.01));
            with_velocity[1].velocity = Some((Vector3::new(-0.5, 0.0, 0.0), 0.01));
            let (ids, _) = tracker.update(k * dt_ns, &with_velocity);
            match first_ids {
                None => first_ids = Some(ids),
                Some(ref f) => assert_eq!(&ids, f, "frame {k}"),
            }
        }
    }

    #[test]
    fn a_single_blob_is_not_reported_and_a_lost_track_is_dropped() {
        let mut tracker = Tracker::new(TrackerParams::default());
        let (_, seen) = tracker.update(0, &[at(0.0, 0.0)]);
        assert!(seen.is_empty(), "tentative tracks are not reported");
        let (ids, seen) = tracker.update(66_000_000, &[at(0.01, 0.0)]);
        assert_eq!(seen.len(), 1);
        // Gone for 2 s, back elsewhere: a new id.
        let (later, _) = tracker.update(2_066_000_000, &[at(1.0, 1.0)]);
        assert_ne!(later, ids);
    }

    #[test]
    fn velocity_measurements_smooth_the_position() {
        let mut tracker = Tracker::new(TrackerParams::default());
        let mut errors = Vec::new();
        for k in 0..60u64 {
            let t = k as f64 / 15.0;
            // Position noise of +-10 mm (deterministic), exact velocity 0.3 m/s.
            let noise = 0.01 * if k % 2 == 0 { 1.0 } else { -1.0 };
            let mut m = at(0.3 * t + noise, 0.0);
            m.velocity = Some((Vector3::new(0.3, 0.0, 0.0), 0.002));
            let (_, seen) = tracker.update((t * 1e9) as u64, &[m]);
            if k > 20 {
                errors.push((seen[0].position_m.x - 0.3 * t).abs());
            }
        }
        let worst = errors.iter().cloned().fold(0.0, f64::max);
        assert!(worst < 0.004, "worst {worst}");
    }

    #[test]
    fn a_turning_robot_is_predicted_along_its_arc() {
        // 0.75 m/s on a circle of 0.5 m (1.5 rad/s, 0.1 rad per frame at 15 Hz), measured
        // exactly: the prediction one frame ahead lands on the circle. Along the tangent it
        // would be 2.5 mm outside.
        let (radius, rate, dt) = (0.5f64, 1.5f64, 1.0 / 15.0);
        let point = |t: f64| Point3::new(radius * (rate * t).cos(), radius * (rate * t).sin(), 0.15);
        let velocity = |t: f64| Vector3::new(-radius * rate * (rate * t).sin(), radius * rate * (rate * t).cos(), 0.0);
        let mut tracker = Tracker::new(TrackerParams::default());
        let mut worst = 0.0f64;
        for k in 0..30u64 {
            let t = k as f64 * dt;
            if k > 5 {
                let predicted = tracker.predict((t * 1e9).round() as u64);
                worst = worst.max((predicted[0].position_m - point(t)).norm());
            }
            let mut m = at(point(t).x, point(t).y);
            m.velocity = Some((velocity(t), 1e-4));
            m.yaw_rate = Some((rate, 1e-4));
            tracker.update((t * 1e9).round() as u64, &[m]);
        }
        assert!(worst < 5e-4, "worst prediction error {worst} m");
    }

    #[test]
    fn the_smoother_removes_the_lag_a_biased_velocity_causes() {
        // Along x at 0.3 m/s with +-4 mm of position noise; the measured velocity leans 10 %
        // to +y (a motion that underestimates a turn). The causal filter carries the position
        // towards +y by the bias times its memory; the smoothed track does not.
        let run = |tracker: &mut Tracker| {
            let mut causal = Vec::new();
            for k in 0..90u64 {
                let t = k as f64 / 15.0;
                let noise = 0.004 * if k % 2 == 0 { 1.0 } else { -1.0 };
                let mut m = at(0.3 * t, noise);
                m.velocity = Some((Vector3::new(0.3, 0.03, 0.0), 0.03));
                let (_, seen) = tracker.update((t * 1e9).round() as u64, &[m]);
                if let Some(state) = seen.first() {
                    causal.push(((t * 1e9).round() as u64, state.id, state.position_m.y));
                }
            }
            causal
        };
        let mut tracker = Tracker::with_history(TrackerParams::default());
        let causal = run(&mut tracker);
        let smoothed = tracker.smoothed();
        let middle = &causal[20..70];
        let mean = |values: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = values.collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let causal_bias = mean(&mut middle.iter().map(|(_, _, y)| *y));
        let smoothed_bias = mean(&mut middle.iter().map(|(t, id, _)| smoothed[&(*id, *t)].position_m.y));
        assert!(causal_bias > 0.002, "the causal filter leans {causal_bias} m");
        assert!(smoothed_bias.abs() < 0.25 * causal_bias, "smoothed {smoothed_bias} m vs causal {causal_bias} m");
        // Every reported step has a smoothed state, and a tracker without history has none.
        assert_eq!(smoothed.len(), causal.len() + 1, "the tentative first step is smoothed too");
        let mut live = Tracker::new(TrackerParams::default());
        run(&mut live);
        assert!(live.smoothed().is_empty());
    }

    #[test]
    fn smoothing_exact_measurements_changes_nothing() {
        let mut tracker = Tracker::with_history(TrackerParams::default());
        let mut reported = Vec::new();
        for k in 0..30u64 {
            let t = k as f64 / 15.0;
            let mut m = at(0.2 * t, -0.1 * t);
            m.velocity = Some((Vector3::new(0.2, -0.1, 0.0), 1e-4));
            let (_, seen) = tracker.update((t * 1e9).round() as u64, &[m]);
            reported.extend(seen.iter().map(|s| ((t * 1e9).round() as u64, s.id, t)));
        }
        let smoothed = tracker.smoothed();
        for (time, id, t) in reported {
            let s = smoothed[&(id, time)];
            assert!(
                (s.position_m - Point3::new(0.2 * t, -0.1 * t, 0.15)).norm() < 1e-6,
                "at {t} s: {:?}",
                s.position_m
            );
            assert!((s.velocity_m_s - Vector3::new(0.2, -0.1, 0.0)).norm() < 1e-4);
        }
    }

    #[test]
    fn a_dropped_track_keeps_its_smoothed_steps() {
        // A robot seen for 1 s, gone for 2 s (its track dropped), then another elsewhere:
        // both tracks' measured steps are smoothed, under their own ids.
        let mut tracker = Tracker::with_history(TrackerParams::default());
        let mut reported = Vec::new();
        for k in 0..45u64 {
            let t = k as f64 / 15.0;
            let m = match k {
                0..15 => vec![at(0.1 * t, 0.0)],
                15..40 => vec![],
                _ => vec![at(1.0, 1.0 + 0.1 * t)],
            };
            let (_, seen) = tracker.update((t * 1e9).round() as u64, &m);
            reported.extend(seen.iter().map(|s| (s.id, (t * 1e9).round() as u64)));
        }
        let ids: std::collections::BTreeSet<u32> = reported.iter().map(|(id, _)| *id).collect();
        assert_eq!(ids.len(), 2, "{ids:?}");
        let smoothed = tracker.smoothed();
        for key in &reported {
            assert!(smoothed.contains_key(key), "{key:?} not smoothed");
        }
        // Unmeasured (predicted-only) steps of the first track are not reported.
        assert!(smoothed.keys().all(|(_, t)| *t < 1_000_000_000 || *t >= 2_600_000_000));
    }

    use std::f64::consts::FRAC_PI_2;

    /// Deterministic noise in [-1, 1] (a fixed sequence, no seed to manage).
    fn wobble(k: u64) -> f64 {
        ((k as f64 * 12.9898).sin() * 43758.5453).fract()
    }

    /// A robot driving a circle at 1.5 rad/s for two turns, its footprint axis measured to
    /// +-0.05 rad (given modulo pi, on either branch) and its yaw rate to 0.05 rad/s: the
    /// heading stays continuous through the turns (no wrap, no flip) and on the truth.
    #[test]
    fn the_heading_follows_a_turning_robot_through_whole_turns() {
        let (radius, rate, dt) = (0.5f64, 1.5f64, 1.0 / 15.0);
        let mut tracker = Tracker::new(TrackerParams::default());
        let mut worst = 0.0f64;
        for k in 0..130u64 {
            let t = k as f64 * dt;
            let angle = rate * t;
            let mut m = at(radius * angle.cos(), radius * angle.sin());
            // Driving forward along the tangent: the heading is the angle plus a quarter turn.
            let yaw = angle + FRAC_PI_2;
            m.velocity = Some((Vector3::new(-radius * rate * angle.sin(), radius * rate * angle.cos(), 0.0), 0.01));
            m.yaw_rate = Some((rate + 0.05 * wobble(k), 0.05));
            let axis = (yaw + 0.05 * wobble(k + 1000)).rem_euclid(PI) - if k % 2 == 0 { 0.0 } else { PI };
            m.long_axis = Some((axis, 0.05));
            let (_, seen) = tracker.update((t * 1e9).round() as u64, &[m]);
            if let Some(state) = seen.first()
                && k > 3
            {
                assert!(state.heading_resolved);
                // Continuous: the reported yaw itself, not wrapped, follows the truth.
                worst = worst.max((state.yaw_rad - yaw).abs());
            }
        }
        assert!(worst < 0.06, "worst heading error {worst} rad");
    }

    /// Driving towards -x, the footprint's axis says 0 or pi; the tracker starts on 0 and,
    /// once the robot has moved, turns the heading to pi, its past (smoothed) steps with it.
    #[test]
    fn the_direction_of_travel_tells_the_front_for_the_past_steps_too() {
        let mut tracker = Tracker::with_history(TrackerParams::default());
        let mut causal = Vec::new();
        for k in 0..30u64 {
            let t = k as f64 / 15.0;
            let mut m = at(1.0 - 0.3 * t, 0.2);
            m.velocity = Some((Vector3::new(-0.3, 0.0, 0.0), 0.01));
            m.yaw_rate = Some((0.0, 0.05));
            m.long_axis = Some((0.02 * wobble(k), 0.05));
            let (_, seen) = tracker.update((t * 1e9).round() as u64, &[m]);
            causal.extend(seen);
        }
        assert!(causal.iter().all(|s| s.heading_resolved && (s.yaw_rad - PI).abs() < 0.05), "{causal:?}");
        let smoothed = tracker.smoothed();
        assert_eq!(smoothed.len(), 30);
        for state in smoothed.values() {
            assert!((state.yaw_rad - PI).abs() < 0.05, "{state:?}");
        }
    }

    /// A holonomic base sliding sideways: the travel is across its axis and says nothing of
    /// its front, which stays unknown (its heading is reported with the ambiguity flag).
    #[test]
    fn sideways_travel_leaves_the_front_unknown() {
        let mut tracker = Tracker::new(TrackerParams::default());
        let mut last = None;
        for k in 0..20u64 {
            let t = k as f64 / 15.0;
            let mut m = at(0.0, 0.3 * t);
            m.velocity = Some((Vector3::new(0.0, 0.3, 0.0), 0.01));
            m.long_axis = Some((0.0, 0.05));
            let (_, seen) = tracker.update((t * 1e9).round() as u64, &[m]);
            last = seen.first().copied().or(last);
        }
        let last = last.unwrap();
        assert!(!last.heading_resolved);
        assert!(last.yaw_rad.abs() < 0.05 && last.yaw_sigma_rad < 0.05, "{last:?}");
    }
}

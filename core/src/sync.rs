//! Live frame-sets from cameras that send their frames one by one: the synchroniser.
//!
//! Frames are grouped as [`crate::group_frame_sets`] groups a recording: a frame-set's
//! frames lie within the tolerance (half a frame period) of each other, one per camera.
//! Live, frames arrive out of order across cameras and some never arrive, so a frame-set is
//! released as soon as no more frames can join it:
//! - every camera is in it, or has already sent a later frame that is past its window, or
//!   has sent nothing for [`INACTIVE_AFTER_PERIODS`] periods (a camera that stopped);
//! - or its deadline has passed (its first frame arrived that long ago): the cameras still
//!   missing are missing from it, and their frames arriving later are *late* and dropped.
//!
//! Frame-sets are released in time order (a released one takes every older pending one
//! with it), so the tracker downstream sees increasing timestamps. Fed the frames of a
//! recording in time order with no deadline passing, it gives exactly the recording's
//! grouping (property-tested). The clock is passed in (`now`), so the logic is a pure
//! function of its inputs.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// A camera that has sent nothing for this many frame periods counts as stopped: frame-sets
/// no longer wait for it.
pub const INACTIVE_AFTER_PERIODS: u32 = 20;

/// Frame period assumed until the cameras' timestamps show theirs (10 Hz).
const PROVISIONAL_PERIOD_NS: u64 = 100_000_000;

/// Recent values kept per camera for its figures.
const WINDOW: usize = 64;

/// How the synchroniser groups frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SyncParams {
    /// The cameras' frame period (ns); `None` estimates it from the timestamps (the median
    /// gap of the fastest camera).
    pub period_ns: Option<u64>,
    /// How long a frame-set waits for its missing cameras after its first frame arrived;
    /// `None` is 1.5 frame periods.
    pub deadline: Option<Duration>,
}

/// Why a frame-set was released.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Release {
    /// No camera could still join it.
    Complete,
    /// Its deadline passed, or a newer frame-set was released.
    Deadline,
}

/// A released frame-set.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncedFrameSet<T> {
    /// The rounded mean of its frames' timestamps (ns), strictly increasing from one
    /// released set to the next.
    pub timestamp_ns: u64,
    /// Per camera, its frame and that frame's own timestamp.
    pub frames: Vec<Option<(u64, T)>>,
    /// Latest minus earliest frame timestamp (ns).
    pub spread_ns: u64,
    /// Why it was released.
    pub release: Release,
}

/// What happened to a pushed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    /// Waiting in a frame-set (or released with it).
    Accepted,
    /// Its frame-set had already been released: dropped.
    Late,
}

/// Why a frame was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SyncError {
    /// The camera index is not in the array.
    #[error("camera {camera} is not in the array of {cameras}")]
    NoSuchCamera {
        /// The index given.
        camera: usize,
        /// How many cameras there are.
        cameras: usize,
    },
    /// The camera's timestamps went backwards (or repeated).
    #[error("timestamp {timestamp_ns} ns is not after this camera's previous frame ({previous_ns} ns)")]
    NotIncreasing {
        /// The frame's timestamp.
        timestamp_ns: u64,
        /// The camera's previous one.
        previous_ns: u64,
    },
}

/// One camera's figures over its recent frames.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraSyncStats {
    /// Frames received.
    pub received: u64,
    /// Frames dropped because their frame-set had been released.
    pub late: u64,
    /// Frame-sets released without this camera while it was sending.
    pub missing: u64,
    /// Arrival rate over the recent frames (Hz), when there are two.
    pub arrival_hz: Option<f64>,
    /// Median of (arrival wall clock - frame timestamp) (ms): the camera's clock offset from
    /// the server's plus its transport delay. Comparable across cameras.
    pub clock_offset_ms: Option<f64>,
    /// The frame period its timestamps show (ms), when it has sent a few frames.
    pub period_ms: Option<f64>,
}

#[derive(Debug, Clone, Default)]
struct CameraState {
    last_timestamp_ns: Option<u64>,
    last_arrival: Option<Instant>,
    timestamps: VecDeque<u64>,
    arrivals: VecDeque<Instant>,
    offsets_ns: VecDeque<i128>,
    received: u64,
    late: u64,
    missing: u64,
}

#[derive(Debug, Clone)]
struct Group<T> {
    frames: Vec<Option<(u64, T)>>,
    min_ns: u64,
    max_ns: u64,
    first_arrival: Instant,
}

/// Groups frames sent camera by camera into frame-sets (see the module doc).
#[derive(Debug, Clone)]
pub struct FrameSynchroniser<T> {
    params: SyncParams,
    cameras: Vec<CameraState>,
    /// Pending frame-sets, ordered by their earliest timestamp.
    pending: Vec<Group<T>>,
    /// The last released set: its earliest timestamp and which cameras it had.
    released: Option<(u64, Vec<bool>)>,
    last_timestamp_ns: Option<u64>,
    spreads_ns: VecDeque<u64>,
    /// When the first frame arrived: cameras that have sent nothing are waited for until
    /// they have been silent as long as a stopped camera.
    started: Option<Instant>,
}

fn median<V: Copy + PartialOrd>(values: impl Iterator<Item = V>) -> Option<V> {
    let mut sorted: Vec<V> = values.collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    Some(sorted[sorted.len() / 2])
}

impl<T> FrameSynchroniser<T> {
    /// A synchroniser for `cameras` cameras.
    pub fn new(cameras: usize, params: SyncParams) -> Self {
        Self {
            params,
            cameras: vec![CameraState::default(); cameras],
            pending: Vec::new(),
            released: None,
            last_timestamp_ns: None,
            spreads_ns: VecDeque::new(),
            started: None,
        }
    }

    /// The frame period in use (ns): given, else the shortest median gap of the cameras'
    /// recent timestamps, else 100 ms until a camera has sent three frames.
    pub fn period_ns(&self) -> u64 {
        if let Some(period) = self.params.period_ns {
            return period.max(1);
        }
        self.cameras
            .iter()
            .filter_map(|c| median(c.timestamps.iter().zip(c.timestamps.iter().skip(1)).map(|(a, b)| b - a)))
            .filter(|&p| p > 0)
            .min()
            .unwrap_or(PROVISIONAL_PERIOD_NS)
    }

    /// Frames of one frame-set lie within this of each other: half a period.
    pub fn tolerance_ns(&self) -> u64 {
        self.period_ns() / 2
    }

    /// How long a frame-set waits for missing cameras.
    pub fn deadline(&self) -> Duration {
        self.params.deadline.unwrap_or_else(|| Duration::from_nanos(self.period_ns().saturating_mul(3) / 2))
    }

    /// When the oldest pending frame-set's deadline passes, if one is pending.
    pub fn next_deadline(&self) -> Option<Instant> {
        let deadline = self.deadline();
        self.pending.iter().map(|g| g.first_arrival + deadline).min()
    }

    /// Frame-sets waiting for frames.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Adds camera `camera`'s frame taken at `timestamp_ns`, arrived at `now` (`wall_ns` on
    /// the server's wall clock, for the clock offset); returns what happened to it and the
    /// frame-sets released by it, oldest first.
    pub fn push(
        &mut self,
        camera: usize,
        timestamp_ns: u64,
        frame: T,
        now: Instant,
        wall_ns: u64,
    ) -> Result<(Pushed, Vec<SyncedFrameSet<T>>), SyncError> {
        let count = self.cameras.len();
        let state = self.cameras.get_mut(camera).ok_or(SyncError::NoSuchCamera { camera, cameras: count })?;
        if let Some(previous_ns) = state.last_timestamp_ns
            && timestamp_ns <= previous_ns
        {
            return Err(SyncError::NotIncreasing { timestamp_ns, previous_ns });
        }
        state.last_timestamp_ns = Some(timestamp_ns);
        state.last_arrival = Some(now);
        self.started.get_or_insert(now);
        state.received += 1;
        push_window(&mut state.timestamps, timestamp_ns);
        push_window(&mut state.arrivals, now);
        push_window(&mut state.offsets_ns, i128::from(wall_ns) - i128::from(timestamp_ns));
        let tolerance = self.tolerance_ns();
        let late = match &self.released {
            Some((earliest, had)) => {
                timestamp_ns <= *earliest || (timestamp_ns <= earliest + tolerance && !had[camera])
            }
            None => false,
        };
        if late {
            self.cameras[camera].late += 1;
            return Ok((Pushed::Late, self.release_ready(now)));
        }
        let joins = self.pending.iter().position(|g| {
            g.frames[camera].is_none() && g.max_ns.max(timestamp_ns) - g.min_ns.min(timestamp_ns) <= tolerance
        });
        match joins {
            Some(k) => {
                let group = &mut self.pending[k];
                group.frames[camera] = Some((timestamp_ns, frame));
                group.min_ns = group.min_ns.min(timestamp_ns);
                group.max_ns = group.max_ns.max(timestamp_ns);
                // A frame earlier than the set's first keeps the order by earliest time.
                self.pending.sort_by_key(|g| g.min_ns);
            }
            None => {
                let mut frames: Vec<Option<(u64, T)>> = (0..count).map(|_| None).collect();
                frames[camera] = Some((timestamp_ns, frame));
                let group = Group { frames, min_ns: timestamp_ns, max_ns: timestamp_ns, first_arrival: now };
                let at = self.pending.partition_point(|g| g.min_ns <= timestamp_ns);
                self.pending.insert(at, group);
            }
        }
        Ok((Pushed::Accepted, self.release_ready(now)))
    }

    /// Releases the frame-sets whose deadline has passed (and any that are complete).
    pub fn poll(&mut self, now: Instant) -> Vec<SyncedFrameSet<T>> {
        self.release_ready(now)
    }

    /// Whether camera `c` is sending: it sent a frame (or, never having sent one, the first
    /// camera did) within the last [`INACTIVE_AFTER_PERIODS`] periods.
    fn is_sending(&self, c: usize, now: Instant) -> bool {
        let inactive = Duration::from_nanos(self.period_ns().saturating_mul(u64::from(INACTIVE_AFTER_PERIODS)));
        self.cameras[c].last_arrival.or(self.started).is_some_and(|a| now.saturating_duration_since(a) <= inactive)
    }

    /// Whether camera `c` can still add a frame to `group` at `now`.
    fn could_join(&self, group: &Group<T>, c: usize, now: Instant) -> bool {
        if group.frames[c].is_some() || !self.is_sending(c, now) {
            return false;
        }
        // Its next frame comes after its last one; the set's window ends at min + tolerance.
        self.cameras[c].last_timestamp_ns.is_none_or(|last_ns| last_ns < group.min_ns + self.tolerance_ns())
    }

    fn release_ready(&mut self, now: Instant) -> Vec<SyncedFrameSet<T>> {
        let deadline = self.deadline();
        // The newest pending set that is complete or overdue: it and every older one go.
        let last = self.pending.iter().rposition(|g| {
            now.saturating_duration_since(g.first_arrival) >= deadline
                || (0..self.cameras.len()).all(|c| !self.could_join(g, c, now))
        });
        let Some(last) = last else { return Vec::new() };
        let complete: Vec<bool> = self.pending[..=last]
            .iter()
            .map(|g| (0..self.cameras.len()).all(|c| !self.could_join(g, c, now)))
            .collect();
        let groups: Vec<Group<T>> = self.pending.drain(..=last).collect();
        let mut out = Vec::with_capacity(groups.len());
        for (group, complete) in groups.into_iter().zip(complete) {
            for c in 0..self.cameras.len() {
                if group.frames[c].is_none() && self.cameras[c].last_arrival.is_some() && self.is_sending(c, now) {
                    self.cameras[c].missing += 1;
                }
            }
            let (sum, n) =
                group.frames.iter().flatten().fold((0u128, 0u128), |(s, n), (t, _)| (s + u128::from(*t), n + 1));
            let mean = u64::try_from((sum + n / 2) / n.max(1)).unwrap_or(u64::MAX);
            let timestamp_ns = match self.last_timestamp_ns {
                Some(previous) if mean <= previous => previous + 1,
                _ => mean,
            };
            self.last_timestamp_ns = Some(timestamp_ns);
            self.released = Some((group.min_ns, group.frames.iter().map(Option::is_some).collect()));
            let spread_ns = group.max_ns - group.min_ns;
            push_window(&mut self.spreads_ns, spread_ns);
            out.push(SyncedFrameSet {
                timestamp_ns,
                frames: group.frames,
                spread_ns,
                release: if complete { Release::Complete } else { Release::Deadline },
            });
        }
        out
    }

    /// Per camera, its figures.
    pub fn camera_stats(&self) -> Vec<CameraSyncStats> {
        self.cameras
            .iter()
            .map(|c| {
                let arrival_hz = match (c.arrivals.front(), c.arrivals.back()) {
                    (Some(a), Some(b)) if c.arrivals.len() > 1 => {
                        let span = b.saturating_duration_since(*a).as_secs_f64();
                        (span > 0.0).then(|| (c.arrivals.len() - 1) as f64 / span)
                    }
                    _ => None,
                };
                CameraSyncStats {
                    received: c.received,
                    late: c.late,
                    missing: c.missing,
                    arrival_hz,
                    clock_offset_ms: median(c.offsets_ns.iter().copied()).map(|o| o as f64 / 1e6),
                    period_ms: median(c.timestamps.iter().zip(c.timestamps.iter().skip(1)).map(|(a, b)| b - a))
                        .map(|p| p as f64 / 1e6),
                }
            })
            .collect()
    }

    /// Median and largest timestamp spread within the recent released frame-sets (ns).
    pub fn spread_ns(&self) -> Option<(u64, u64)> {
        Some((median(self.spreads_ns.iter().copied())?, self.spreads_ns.iter().copied().max()?))
    }
}

fn push_window<V>(window: &mut VecDeque<V>, value: V) {
    window.push_back(value);
    if window.len() > WINDOW {
        window.pop_front();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::group_frame_sets;
    use proptest::prelude::*;

    const PERIOD: u64 = 66_666_667;

    fn at(start: Instant, ms: u64) -> Instant {
        start + Duration::from_millis(ms)
    }

    /// Three cameras at 15 Hz, cam1's frames arriving 30 ms after the others', cam2 dropping
    /// frame 2: every frame-set is released as soon as it can be, frame 2's without cam2
    /// once cam2's frame 3 shows it will not come.
    #[test]
    fn out_of_order_arrivals_and_a_dropped_frame() {
        let start = Instant::now();
        let mut sync = FrameSynchroniser::new(3, SyncParams { period_ns: Some(PERIOD), deadline: None });
        let mut released = Vec::new();
        for k in 0..5u64 {
            let t = k * PERIOD;
            let arrival = at(start, k * 67);
            for (c, jitter) in [(0usize, 1_000_000u64), (2, 3_000_000)] {
                if c == 2 && k == 2 {
                    continue;
                }
                let (pushed, sets) = sync.push(c, t + jitter, k, arrival, t).unwrap();
                assert_eq!(pushed, Pushed::Accepted);
                released.extend(sets);
            }
            let (_, sets) = sync.push(1, t + 2_000_000, k, arrival + Duration::from_millis(30), t).unwrap();
            released.extend(sets);
        }
        assert_eq!(released.len(), 5);
        assert!(released.iter().all(|s| s.release == Release::Complete));
        assert!(released[2].frames[2].is_none());
        assert_eq!(released[3].frames[2].as_ref().map(|f| f.1), Some(3));
        assert_eq!(sync.camera_stats()[2].missing, 1);
        assert_eq!(released[1].timestamp_ns, PERIOD + 2_000_000);
        assert_eq!(released[1].spread_ns, 2_000_000);
    }

    /// A camera that is late past the deadline is missing from that frame-set, and its frame
    /// arriving afterwards is late and dropped; a camera that stops no longer holds anything
    /// up once it has been silent for the inactivity time.
    #[test]
    fn deadlines_late_frames_and_a_camera_that_stops() {
        let start = Instant::now();
        let mut sync = FrameSynchroniser::new(2, SyncParams { period_ns: Some(PERIOD), deadline: None });
        assert!(sync.push(0, 0, "a0", start, 0).unwrap().1.is_empty());
        assert!(sync.push(1, 1_000, "b0", at(start, 5), 0).unwrap().1.len() == 1);
        assert!(sync.push(0, PERIOD, "a1", at(start, 67), 0).unwrap().1.is_empty());
        assert_eq!(sync.next_deadline(), Some(at(start, 67) + sync.deadline()));
        assert!(sync.poll(at(start, 100)).is_empty());
        let sets = sync.poll(at(start, 67 + 101));
        assert_eq!(sets.len(), 1);
        assert_eq!(sets[0].release, Release::Deadline);
        assert!(sets[0].frames[1].is_none());
        let (pushed, sets) = sync.push(1, PERIOD + 3_000_000, "b1", at(start, 180), 0).unwrap();
        assert_eq!(pushed, Pushed::Late);
        assert!(sets.is_empty());
        let stats = sync.camera_stats();
        assert_eq!((stats[1].late, stats[1].missing, stats[1].received), (1, 1, 2));
        // cam1 goes silent: after 20 periods cam0's frame-sets are released on arrival.
        let quiet = 67 * 25;
        let (_, sets) = sync.push(0, 30 * PERIOD, "a30", at(start, quiet), 0).unwrap();
        assert_eq!(sets.len(), 1, "released at once");
        assert_eq!(sets[0].release, Release::Complete);
        assert_eq!(
            sync.push(1, PERIOD, "b", at(start, quiet), 0).unwrap_err(),
            SyncError::NotIncreasing { timestamp_ns: PERIOD, previous_ns: PERIOD + 3_000_000 }
        );
        assert!(matches!(sync.push(2, 0, "c", start, 0), Err(SyncError::NoSuchCamera { camera: 2, cameras: 2 })));
    }

    #[test]
    fn the_period_is_learned_from_the_timestamps() {
        let start = Instant::now();
        let mut sync = FrameSynchroniser::new(2, SyncParams::default());
        assert_eq!(sync.period_ns(), PROVISIONAL_PERIOD_NS);
        for k in 0..4 {
            sync.push(0, k * 33_000_000, (), at(start, k * 33), 5_000_000 + k * 33_000_000).unwrap();
            sync.push(1, k * 50_000_000, (), at(start, k * 50), k * 50_000_000).unwrap();
        }
        assert_eq!(sync.period_ns(), 33_000_000);
        let stats = sync.camera_stats();
        assert_eq!(stats[0].period_ms, Some(33.0));
        assert_eq!(stats[0].clock_offset_ms, Some(5.0));
        assert!((stats[1].arrival_hz.unwrap() - 20.0).abs() < 0.5);
    }

    proptest! {
        /// Fed a recording's frames in time order with no deadline passing, the synchroniser
        /// gives the recording's grouping exactly (frames and timestamps).
        #[test]
        fn in_time_order_it_is_the_recordings_grouping(
            gaps in proptest::collection::vec(proptest::collection::vec(0u64..200, 1..25), 1..5),
            tolerance in 1u64..100,
        ) {
            // Per camera, frames at least two tolerances apart (as a real camera's are).
            let timestamps: Vec<Vec<u64>> = gaps
                .iter()
                .map(|g| g.iter().scan(0u64, |t, d| { *t += 2 * tolerance + 1 + d; Some(*t) }).collect())
                .collect();
            let expected = group_frame_sets(&timestamps, tolerance);
            let mut frames: Vec<(u64, usize, usize)> = timestamps
                .iter()
                .enumerate()
                .flat_map(|(c, s)| s.iter().enumerate().map(move |(i, &t)| (t, c, i)))
                .collect();
            frames.sort();
            let start = Instant::now();
            let mut sync = FrameSynchroniser::new(
                timestamps.len(),
                SyncParams { period_ns: Some(2 * tolerance), deadline: Some(Duration::from_secs(3600)) },
            );
            let mut released = Vec::new();
            for &(t, c, i) in &frames {
                let (pushed, sets) = sync.push(c, t, i, start, t).unwrap();
                prop_assert_eq!(pushed, Pushed::Accepted);
                released.extend(sets);
            }
            released.extend(sync.poll(start + Duration::from_secs(7200)));
            prop_assert_eq!(released.len(), expected.len());
            for (got, want) in released.iter().zip(&expected) {
                let members: Vec<Option<usize>> = got.frames.iter().map(|f| f.as_ref().map(|(_, i)| *i)).collect();
                prop_assert_eq!(&members, &want.frames);
                prop_assert_eq!(got.timestamp_ns, want.timestamp_ns);
            }
        }
    }
}

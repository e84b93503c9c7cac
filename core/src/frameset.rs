//! Frame-sets: the frames of N cameras at one instant, and grouping per-camera timestamps
//! into them.

use crate::{ChromaImage, LumaImage};

/// The decoded images of one frame-set; `images[c]` is `None` for a camera without a frame
/// at this instant.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSet {
    /// The frame-set's time (ns).
    pub timestamp_ns: u64,
    /// Per camera, its luminance image.
    pub images: Vec<Option<LumaImage>>,
    /// Per camera, its chromaticity when the frame is in colour (for the shadow test).
    pub chroma: Vec<Option<ChromaImage>>,
}

/// Which frame of each camera belongs to one instant. `frames[c]` is the index into camera
/// `c`'s frame list, or `None` when that camera has no frame at this instant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameSetIndex {
    /// The frame-set's time: the rounded mean of its members' timestamps (ns).
    pub timestamp_ns: u64,
    /// Per camera, the member frame's index in that camera's stream.
    pub frames: Vec<Option<usize>>,
}

impl FrameSetIndex {
    /// How many cameras contribute a frame.
    pub fn camera_count(&self) -> usize {
        self.frames.iter().flatten().count()
    }
}

/// Groups per-camera timestamp lists (each strictly increasing) into frame-sets.
///
/// All frames are merged in time order; a frame-set starts at its earliest frame (the
/// anchor) and takes, from each other camera, the next frame that lies within
/// `tolerance_ns` of the anchor. A camera without such a frame is simply absent from that
/// set, so a dropped frame never shifts the pairing of later ones. Every frame belongs to
/// exactly one frame-set.
pub fn group_frame_sets(timestamps: &[Vec<u64>], tolerance_ns: u64) -> Vec<FrameSetIndex> {
    let cameras = timestamps.len();
    let mut cursor = vec![0usize; cameras];
    let mut sets = Vec::new();
    // The anchor is the earliest frame not yet grouped.
    while let Some(anchor) = (0..cameras).filter_map(|c| timestamps[c].get(cursor[c]).copied()).min() {
        let mut frames = vec![None; cameras];
        let (mut sum, mut count) = (0u128, 0u128);
        for c in 0..cameras {
            if let Some(&t) = timestamps[c].get(cursor[c])
                && t - anchor <= tolerance_ns
            {
                frames[c] = Some(cursor[c]);
                cursor[c] += 1;
                sum += u128::from(t);
                count += 1;
            }
        }
        let mean = (sum + count / 2) / count;
        sets.push(FrameSetIndex { timestamp_ns: u64::try_from(mean).unwrap_or(u64::MAX), frames });
    }
    sets
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const PERIOD: u64 = 66_666_667;

    #[test]
    fn jitter_and_a_dropped_frame() {
        // cam0 perfect; cam1 jittered by up to ±5 ms; cam2 drops frame 2.
        let cam0: Vec<u64> = (0..5).map(|k| k * PERIOD).collect();
        let jitter = [3_000_000i64, -5_000_000, 4_000_000, -1_000_000, 2_000_000];
        let cam1: Vec<u64> =
            (0..5).map(|k| (k as i64 * PERIOD as i64 + jitter[k as usize] + 10_000_000) as u64).collect();
        let cam2: Vec<u64> = [0, 1, 3, 4].iter().map(|k| k * PERIOD + 1).collect();
        let sets = group_frame_sets(&[cam0, cam1, cam2], PERIOD / 2);
        assert_eq!(sets.len(), 5);
        assert_eq!(sets[2].frames, vec![Some(2), Some(2), None]);
        assert_eq!(sets[3].frames, vec![Some(3), Some(3), Some(2)]);
        assert!(sets.iter().enumerate().all(|(k, s)| s.timestamp_ns.abs_diff(k as u64 * PERIOD) < PERIOD / 4));
    }

    #[test]
    fn a_camera_starting_late_and_an_empty_camera() {
        let cam0: Vec<u64> = (0..4).map(|k| k * PERIOD).collect();
        let cam1: Vec<u64> = (2..4).map(|k| k * PERIOD).collect();
        let sets = group_frame_sets(&[cam0, cam1, Vec::new()], PERIOD / 2);
        assert_eq!(sets.len(), 4);
        assert_eq!(sets[0].frames, vec![Some(0), None, None]);
        assert_eq!(sets[2].frames, vec![Some(2), Some(0), None]);
        assert!(group_frame_sets(&[Vec::new()], 10).is_empty());
    }

    proptest! {
        #[test]
        fn every_frame_lands_in_exactly_one_set_within_tolerance(
            gaps in proptest::collection::vec(proptest::collection::vec(1u64..200, 0..30), 1..5),
            tolerance in 0u64..150,
        ) {
            let timestamps: Vec<Vec<u64>> = gaps
                .iter()
                .map(|g| g.iter().scan(0u64, |t, d| { *t += d; Some(*t) }).collect())
                .collect();
            let sets = group_frame_sets(&timestamps, tolerance);
            for (c, stream) in timestamps.iter().enumerate() {
                let members: Vec<usize> = sets.iter().filter_map(|s| s.frames[c]).collect();
                prop_assert_eq!(members, (0..stream.len()).collect::<Vec<_>>());
            }
            for set in &sets {
                let times: Vec<u64> = set.frames.iter().enumerate().filter_map(|(c, f)| f.map(|i| timestamps[c][i])).collect();
                prop_assert!(!times.is_empty());
                let (lo, hi) = (times.iter().min().unwrap(), times.iter().max().unwrap());
                prop_assert!(hi - lo <= tolerance);
            }
        }
    }
}

//! The frame-source seam: whatever holds the cameras' frames (a recording on disk, frames
//! kept in memory by the live path) offers them decoded, by camera and frame index, so the
//! pipeline never opens a file.

use crate::frameset::{FrameSet, FrameSetIndex, group_frame_sets};
use crate::{CameraArray, ChromaImage, LumaImage};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;

/// One decoded frame: its luminance and, for a colour frame, its 8-bit RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Luminance in [0, 1].
    pub luma: LumaImage,
    /// The colour, when the frame has one.
    pub chroma: Option<ChromaImage>,
}

/// A frame that could not be had; its message is the source's own (file, row, reason).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct FrameError(Box<dyn std::error::Error + Send + Sync>);

impl FrameError {
    /// Wraps the source's error.
    pub fn new(error: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        Self(error.into())
    }

    /// The source's error, to downcast to its own type.
    pub fn into_inner(self) -> Box<dyn std::error::Error + Send + Sync> {
        self.0
    }
}

/// Frames by camera and index, decoded on demand. Camera `c` is `cameras().cameras()[c]`;
/// its frames are numbered `0..frame_count(c)` in increasing time.
pub trait FrameSource: Sync {
    /// The cameras, in order.
    fn cameras(&self) -> &CameraArray;

    /// How many frames camera `camera` has (0 for an unknown camera).
    fn frame_count(&self, camera: usize) -> usize;

    /// The capture time (ns) of camera `camera`'s frame `index`.
    fn timestamp_ns(&self, camera: usize, index: usize) -> Option<u64>;

    /// Camera `camera`'s frame `index`, decoded; its size is the camera's resolution.
    fn frame(&self, camera: usize, index: usize) -> Result<Frame, FrameError>;

    /// The nominal frame period (ns): by default the median spacing of the timestamps;
    /// `None` with at most one frame per camera.
    fn frame_period_ns(&self) -> Option<u64> {
        let mut gaps: Vec<u64> = (0..self.cameras().len())
            .flat_map(|c| {
                let times: Vec<u64> = self.timestamps_of(c);
                times.windows(2).map(|w| w[1].saturating_sub(w[0])).collect::<Vec<_>>()
            })
            .collect();
        if gaps.is_empty() {
            return None;
        }
        let middle = gaps.len() / 2;
        Some(*gaps.select_nth_unstable(middle).1)
    }

    /// Every timestamp of camera `camera`, in order.
    fn timestamps_of(&self, camera: usize) -> Vec<u64> {
        (0..self.frame_count(camera)).filter_map(|i| self.timestamp_ns(camera, i)).collect()
    }

    /// The grouping tolerance: half the frame period (0 when unknown: exact timestamps only).
    fn default_tolerance_ns(&self) -> u64 {
        self.frame_period_ns().map_or(0, |p| p / 2)
    }

    /// The frame-sets, grouped with [`Self::default_tolerance_ns`].
    fn frame_sets(&self) -> Vec<FrameSetIndex> {
        self.frame_sets_with_tolerance(self.default_tolerance_ns())
    }

    /// Frame-sets grouping frames whose timestamps lie within `tolerance_ns` of each other.
    fn frame_sets_with_tolerance(&self, tolerance_ns: u64) -> Vec<FrameSetIndex> {
        let timestamps: Vec<Vec<u64>> = (0..self.cameras().len()).map(|c| self.timestamps_of(c)).collect();
        group_frame_sets(&timestamps, tolerance_ns)
    }
}

/// Frames already decoded (the background training's), by camera and frame index, handed
/// over once to the frame-set that holds them instead of being decoded again.
#[derive(Debug, Default)]
pub struct DecodedFrames {
    frames: HashMap<(usize, usize), Frame>,
}

impl DecodedFrames {
    /// Keeps camera `camera`'s frame `index`.
    pub fn insert(&mut self, camera: usize, index: usize, frame: Frame) {
        self.frames.insert((camera, index), frame);
    }

    /// Takes camera `camera`'s frame `index` out, if kept.
    pub fn take(&mut self, camera: usize, index: usize) -> Option<Frame> {
        self.frames.remove(&(camera, index))
    }

    /// Frames kept.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether none is kept.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// Decodes the frames of one frame-set, cameras in parallel, taking those `decoded` holds out
/// of it instead of decoding them again. A frame that cannot be had is left out and its error
/// returned, so one corrupt file costs one camera's view of one instant rather than the run.
pub fn decode_frame_set(
    source: &dyn FrameSource,
    set: &FrameSetIndex,
    decoded: &mut DecodedFrames,
) -> (FrameSet, Vec<FrameError>) {
    let kept: Vec<Option<Frame>> =
        set.frames.iter().enumerate().map(|(camera, index)| index.and_then(|i| decoded.take(camera, i))).collect();
    let results: Vec<Result<Option<Frame>, FrameError>> = set
        .frames
        .par_iter()
        .zip(kept.into_par_iter())
        .enumerate()
        .map(|(camera, (index, kept))| match (index, kept) {
            (_, Some(frame)) => Ok(Some(frame)),
            (Some(i), None) => source.frame(camera, *i).map(Some),
            (None, None) => Ok(None),
        })
        .collect();
    let mut errors = Vec::new();
    let (images, chroma) = results
        .into_iter()
        .map(|r| {
            r.unwrap_or_else(|e| {
                errors.push(e);
                None
            })
        })
        .map(|f| match f {
            Some(Frame { luma, chroma }) => (Some(luma), chroma),
            None => (None, None),
        })
        .unzip();
    (FrameSet { timestamp_ns: set.timestamp_ns, images, chroma }, errors)
}

/// Frame-sets held in memory (the live path's training buffer) as a [`FrameSource`]:
/// camera `c`'s frames are the sets that have one for it, in order.
pub struct MemoryFrames {
    cameras: CameraArray,
    sets: Vec<Arc<FrameSet>>,
    /// Per camera, `(set, timestamp)` of each of its frames.
    index: Vec<Vec<(usize, u64)>>,
}

impl MemoryFrames {
    /// The frame-sets `sets` of `cameras` (images in camera order).
    pub fn new(cameras: CameraArray, sets: Vec<Arc<FrameSet>>) -> Self {
        let index = (0..cameras.len())
            .map(|c| {
                sets.iter()
                    .enumerate()
                    .filter(|(_, s)| s.images.get(c).is_some_and(Option::is_some))
                    .map(|(k, s)| (k, s.timestamp_ns))
                    .collect()
            })
            .collect();
        Self { cameras, sets, index }
    }

    /// The frame-sets, given back.
    pub fn into_sets(self) -> Vec<Arc<FrameSet>> {
        self.sets
    }
}

/// Asked for a frame a [`MemoryFrames`] does not hold.
#[derive(Debug, thiserror::Error)]
#[error("camera {camera} has no frame {index} in memory")]
struct NotHeld {
    camera: usize,
    index: usize,
}

impl FrameSource for MemoryFrames {
    fn cameras(&self) -> &CameraArray {
        &self.cameras
    }

    fn frame_count(&self, camera: usize) -> usize {
        self.index.get(camera).map_or(0, Vec::len)
    }

    fn timestamp_ns(&self, camera: usize, index: usize) -> Option<u64> {
        Some(self.index.get(camera)?.get(index)?.1)
    }

    fn frame(&self, camera: usize, index: usize) -> Result<Frame, FrameError> {
        let not_held = || FrameError::new(NotHeld { camera, index });
        let (k, _) = *self.index.get(camera).and_then(|i| i.get(index)).ok_or_else(not_held)?;
        let set = &self.sets[k];
        let luma = set.images.get(camera).and_then(Clone::clone).ok_or_else(not_held)?;
        Ok(Frame { luma, chroma: set.chroma.get(camera).and_then(Clone::clone) })
    }
}

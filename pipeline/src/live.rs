//! Live tracking from frame-sets as they arrive (`POST /framesets`): the first frame-sets
//! train the background models exactly as a recording's first frames do
//! ([`HullStage::train_keeping_frames`] on them as a [`MemoryFrames`] source: the room must be
//! empty or the robots moving), then every frame-set goes through the [`Locator`].

use crate::hull::{HullError, HullStage, TrainingParams};
use crate::locate::{Budget, LocateParams, LocatedFrame, Locator};
use crate::track::TrackState;
use ispace_core::{CameraArray, FrameSet, MemoryFrames};
use std::sync::Arc;

/// Frame-sets collected before tracking starts: 1 s at 15 Hz.
pub const LIVE_TRAINING_FRAME_SETS: usize = 15;

/// Where the live tracker is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "state", rename_all = "lowercase")]
pub enum LiveState {
    /// Collecting frame-sets to learn the background from.
    Training {
        /// Collected.
        have: usize,
        /// Needed.
        need: usize,
    },
    /// Tracking.
    Tracking {
        /// Cameras whose frames are taken as masks (no background model).
        mask_cameras: usize,
    },
}

/// The live pipeline of one camera array.
pub struct LiveTracker {
    cameras: CameraArray,
    params: LocateParams,
    /// Frame-sets to collect before tracking starts.
    need: usize,
    /// The user said the room is empty while they arrive (`POST /background`): trained on
    /// as the empty room, no detection.
    empty_room: bool,
    training: Vec<Arc<FrameSet>>,
    locator: Option<Locator>,
    /// The frame-set the locator holds until the next one arrives.
    pending: Option<Arc<FrameSet>>,
    /// The last result's tentative tracks, with its time.
    tentative: Option<(u64, Vec<TrackState>)>,
}

/// A frame-set's result with its images (for the camera tiles of the status page).
pub struct LiveResult {
    /// The result.
    pub frame: LocatedFrame,
    /// The images it was computed from.
    pub images: Arc<FrameSet>,
    /// Tracks confirmed in this frame-set as they were in the previous one, where they
    /// started (its time, their states): a robot's first frame, reported one frame-set late
    /// as the offline run backfills it, instead of not at all.
    pub first_frames: Option<(u64, Vec<TrackState>)>,
    /// Early estimates of the frame-set just pushed (see [`Locator::preview`]): its robots
    /// now, predicted, before its measured result comes with the next frame-set.
    pub preview: Option<(u64, Vec<TrackState>)>,
}

impl LiveTracker {
    /// A tracker for `cameras` that has seen nothing yet.
    pub fn new(cameras: CameraArray, params: LocateParams) -> Self {
        Self {
            cameras,
            params,
            need: LIVE_TRAINING_FRAME_SETS,
            empty_room: false,
            training: Vec::new(),
            locator: None,
            pending: None,
            tentative: None,
        }
    }

    /// A tracker that learns the background from the next `frame_sets` frame-sets as the
    /// empty room (the user says the room is empty now), then tracks.
    pub fn learning_empty_room(cameras: CameraArray, params: LocateParams, frame_sets: usize) -> Self {
        Self { need: frame_sets.max(2), empty_room: true, ..Self::new(cameras, params) }
    }

    /// The cameras.
    pub fn cameras(&self) -> &CameraArray {
        &self.cameras
    }

    /// Training or tracking.
    pub fn state(&self) -> LiveState {
        if let Some(locator) = &self.locator {
            let stage = locator.stage();
            let mask_cameras = (0..self.cameras.len()).filter(|&c| stage.takes_masks_from(c)).count();
            LiveState::Tracking { mask_cameras }
        } else {
            LiveState::Training { have: self.training.len(), need: self.need }
        }
    }

    /// Takes one frame-set (images in camera order); returns the frame-sets whose result is
    /// now known (none while training; the training frame-sets themselves once it is done).
    pub fn push(&mut self, set: FrameSet) -> Result<Vec<LiveResult>, HullError> {
        self.push_budgeted(set, Budget::Full)
    }

    /// [`Self::push`] with what the frame-set pair it completes may spend (see [`Budget`]).
    /// The training frame-sets, located in one burst when the training is done, are history
    /// by then: all but the last two are located by their hulls, so the burst does not hold
    /// up the frame-sets arriving meanwhile.
    pub fn push_budgeted(&mut self, set: FrameSet, budget: Budget) -> Result<Vec<LiveResult>, HullError> {
        let set = Arc::new(set);
        if self.locator.is_some() {
            return Ok(self.locate(set, budget).into_iter().collect());
        }
        self.training.push(set);
        if self.training.len() < self.need {
            return Ok(Vec::new());
        }
        // Trained as a recording is: the collected frame-sets are its frames.
        let buffer = MemoryFrames::new(self.cameras.clone(), std::mem::take(&mut self.training));
        let training = TrainingParams {
            // Told the room is empty: every collected frame is the empty room.
            empty_until_ns: self.empty_room.then_some(u64::MAX),
            ..self.params.training.clone()
        };
        let trained = HullStage::train_keeping_frames(
            &buffer,
            None,
            &training,
            &self.params.background,
            self.params.hull.clone(),
        );
        self.training = buffer.into_sets();
        let (stage, _) = trained?;
        let mut gaps: Vec<u64> =
            self.training.windows(2).map(|w| w[1].timestamp_ns.saturating_sub(w[0].timestamp_ns)).collect();
        gaps.sort_unstable();
        let period = gaps.get(gaps.len() / 2).copied().filter(|p| *p > 0).unwrap_or(66_666_667);
        self.locator = Some(Locator::new(stage, 1e9 / period as f64, self.params.clone()));
        let mut out = Vec::new();
        let sets = std::mem::take(&mut self.training);
        let count = sets.len();
        for (k, set) in sets.into_iter().enumerate() {
            out.extend(self.locate(set, if k + 2 >= count { budget } else { Budget::HullOnly }));
        }
        Ok(out)
    }

    fn locate(&mut self, set: Arc<FrameSet>, budget: Budget) -> Option<LiveResult> {
        // On rayon's pool, as `run_locate` does (see there why).
        let locator = self.locator.as_mut()?;
        let frame = rayon::scope(|_| locator.push_budgeted(&set, budget));
        let images = self.pending.replace(set);
        let frame = frame?;
        let first_frames = self.tentative.take().and_then(|(timestamp_ns, tentative)| {
            let confirmed: Vec<TrackState> = tentative
                .iter()
                .filter_map(|t| {
                    let confirmed = frame.robots.iter().find(|r| r.id == t.id)?;
                    Some(crate::locate::first_frame_state(t, confirmed))
                })
                .collect();
            (!confirmed.is_empty()).then_some((timestamp_ns, confirmed))
        });
        self.tentative = Some((frame.timestamp_ns, frame.tentative.clone()));
        let preview = locator.preview();
        Some(LiveResult { frame, images: images?, first_frames, preview })
    }
}

//! The localisation pipeline: frame-sets in, tracked robots out.
//!
//! Architecture invariant: the pipeline gets frame-sets and an `ispace_core::FrameSource`,
//! never a file; it depends on no file format, async runtime, HTTP or database crate, and
//! never touches `std::fs`.
//!
//! This crate owns
//! - [`hull`]: the initialisation stage ([`hull::HullStage`]): background models trained
//!   from a frame source (one rule for recordings and live frame-sets: the empty-start test,
//!   the training indices, the chroma learning), silhouettes, the visual hull, robot
//!   candidates and the other objects, initial masks and depth, per frame-set;
//! - [`locate`]: [`locate::Locator`], the whole pipeline per frame-set pair: hull stage, the
//!   greedy minimisation of seed 001, fused-hull splitting, positions, tracking;
//! - [`position`]: each robot's position from its final segmentation;
//! - [`track`]: persistent robot ids, the constant-velocity filter, the offline smoother;
//! - [`live`]: [`live::LiveTracker`], frame-sets as they arrive;
//! - [`evaluate`]: scores of tracker states against ground truth.

pub mod evaluate;
pub mod hull;
pub mod live;
pub mod locate;
pub mod position;
pub mod track;

//! Per-camera image analysis of the intelligent space (seed 001).
//!
//! This crate owns the background model and the silhouettes it produces; later the image
//! derivatives and pyramids, the multi-camera 3D brightness constraint, motion least
//! squares, depth descent, level-set curve evolution and the greedy minimiser. It depends on
//! `visualhull` for the camera geometry and is used by `server`.
//!
//! - [`glram`]: generalised PCA of image matrices (the GPCA of the seed).
//! - [`background`]: [`BackgroundModel`] (GPCA with gain compensation, and the mean-image and
//!   per-pixel Gaussian baselines), its training from empty or busy frames, and
//!   [`Silhouette`] extraction with shadow suppression and morphological clean-up.

pub mod background;
pub mod constraint;
pub mod depth;
pub mod glram;
pub mod greedy;
pub mod levelset;
pub mod motion;
pub mod pyramid;

pub use background::{BackgroundMethod, BackgroundModel, BackgroundParams, SegmentScratch, Silhouette, TrainingMode};

/// A grey image with intensities in [0, 1].
pub type LumaImage = image::ImageBuffer<image::Luma<f32>, Vec<f32>>;

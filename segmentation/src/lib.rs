//! Per-camera image analysis of the intelligent space (seed 001).
//!
//! Architecture invariant: images and camera tables in, arrays out; no file system, no file
//! format, nothing of the pipeline's orchestration (that is `pipeline`).
//!
//! This crate owns the per-camera image analysis and the greedy minimisation of seed 001's
//! energy. It depends on `ispace-core` for the camera geometry and image types and is used by `server`.
//!
//! - [`glram`]: generalised PCA of image matrices (the GPCA of the seed).
//! - [`background`]: [`BackgroundModel`] (GPCA with gain compensation, and the mean-image and
//!   per-pixel Gaussian baselines), its training from empty or busy frames, and
//!   [`Silhouette`] extraction with shadow suppression and morphological clean-up.
//! - [`morphology`]: square dilation, erosion, opening and closing of binary masks.
//! - [`pyramid`]: smoothed pyramids and their derivatives.
//! - [`constraint`]: the multi-camera 3D brightness constraint (equation (1)), rigid motions,
//!   and per-camera ray and Jacobian tables.
//! - [`motion`]: step 1, a region's motion by least squares over all cameras
//!   (coarse-to-fine direct alignment with IRLS).
//! - [`depth`]: step 2, the depth of a region per camera.
//! - [`levelset`]: step 3, multi-region level-set curves.
//! - [`greedy`]: the loop over the three steps.

pub mod background;
pub mod constraint;
pub mod depth;
pub mod glram;
pub mod greedy;
pub mod levelset;
pub mod morphology;
pub mod motion;
pub mod pyramid;

pub use background::{BackgroundMethod, BackgroundModel, BackgroundParams, SegmentScratch, Silhouette, TrainingMode};

//! Per-camera image analysis of the intelligent space (seed 001).
//!
//! This crate will own the background model (GPCA), image derivatives and pyramids, the
//! multi-camera 3D brightness constraint, motion least squares, depth descent, level-set
//! curve evolution and the greedy minimiser that ties them together. It depends on
//! `visualhull` for the camera geometry and is used by `server`.
//!
//! Nothing is implemented here yet: the stages arrive with the background-model and
//! greedy-minimisation issues. The crate exists now so that the workspace layout, the
//! dependency direction `server -> segmentation -> visualhull` and the build profile are
//! fixed from the first commit.

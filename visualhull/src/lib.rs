//! The visual hull of the fixed camera array: carving a voxel occupancy grid from the
//! cameras' silhouettes, its robot candidates, and depth initialisation from them.
//!
//! Architecture invariant: numbers in, numbers out, on `ispace-core`'s camera model; no file
//! system, no file format, no other ispace crate.
//!
//! This crate owns the voxel grid over the covered floor ([`GridSpec`]), the voxel-to-pixel
//! tables precomputed once per camera array ([`VoxelTables`]), carving the [`OccupancyGrid`],
//! its 26-connected robot candidates ([`RobotCandidate`]), and depth initialisation by exact
//! voxel traversal of the candidates into each camera ([`CandidateProjection`]).

mod hull;

pub use hull::*;

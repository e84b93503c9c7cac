//! The `ispace` server and command-line tool: everything between files or HTTP and the
//! numeric crates.
//!
//! This crate owns
//! - [`sequence`]: recorded sequences in the EuRoC/ASL layout (reading, frame-set grouping,
//!   ground truth, writing);
//! - [`fixture`]: writing a synthetic [`fixtures::Scene`] as a sequence with its truth side
//!   folder (`ispace fixture`);
//! - [`hull`]: the initialisation stage (background models, silhouettes, visual hull, robot
//!   candidates, initial masks and depth) over frame-sets (`ispace hull`);
//! - [`locate`]: the whole pipeline over frame-sets: hull stage, the greedy minimisation per
//!   frame-set pair, refined positions, tracking (`ispace locate`);
//! - [`track`]: persistent robot ids and the constant-velocity filter;
//! - [`evaluate`]: scores against ground truth;
//! - [`onboard`]: the JSON formats of onboard-camera tracking (`ispace onboard`);
//! - the command line (`src/main.rs`).
//!
//! Storage and the HTTP API arrive here with their issue; the numerics stay in
//! `segmentation` and `visualhull`.

pub mod api;
pub mod archive;
pub mod calibrate;
pub mod client;
pub mod evaluate;
pub mod fixture;
pub mod hull;
pub mod live;
pub mod locate;
pub mod onboard;
pub mod sequence;
pub mod store;
pub mod track;

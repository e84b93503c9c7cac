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
//! - [`evaluate`]: scores against ground truth;
//! - [`onboard`]: the JSON formats of onboard-camera tracking (`ispace onboard`);
//! - the command line (`src/main.rs`).
//!
//! Pipeline orchestration, the tracker, storage and the HTTP API arrive here with their
//! issues; the numerics stay in `segmentation` and `visualhull`.

pub mod evaluate;
pub mod fixture;
pub mod hull;
pub mod locate;
pub mod onboard;
pub mod sequence;
pub mod track;

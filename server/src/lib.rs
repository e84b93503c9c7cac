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
//! - [`api`]: the HTTP API (`ispace serve`) with its [`store`] (SQLite), safe [`archive`]
//!   extraction, [`live`] tracking of posted frame-sets, and the [`client`] of `ispace post`;
//! - [`demo`]: a rendered fixture fed to the live path (`ispace demo`);
//! - [`calibrate`]: landmark calibration of a fixed camera (CLI and API);
//! - [`onboard`]: the JSON formats of onboard-camera tracking (`ispace onboard`);
//! - the command line (`src/main.rs`).
//!
//! The numerics stay in `segmentation`, `visualhull` and `pose`.

pub mod api;
pub mod archive;
pub mod calibrate;
pub mod client;
pub mod demo;
pub mod evaluate;
pub mod fixture;
pub mod hull;
pub mod live;
pub mod locate;
pub mod manipulator;
pub mod onboard;
pub mod position;
pub mod sequence;
pub mod store;
pub mod track;

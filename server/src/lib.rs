//! The `ispace` server and command-line tool: everything between files or HTTP and the
//! pipeline.
//!
//! Architecture invariant: this crate is the only one that runs an async runtime, serves
//! HTTP, keeps a database or drives the pipeline over files; the numerics and the formats
//! live in their own crates.
//!
//! This crate owns
//! - [`offline`]: the one offline driver of `ispace hull`, `ispace locate` and posted jobs
//!   (a recording through the pipeline: decoding, warnings, scoring, debug pictures);
//! - [`fixture`]: writing a synthetic [`fixtures::Scene`] as a sequence with its truth side
//!   folder (`ispace fixture`);
//! - [`api`]: the HTTP API (`ispace serve`) with its [`store`] (SQLite), safe [`archive`]
//!   extraction, live tracking of posted frame-sets, and the [`client`] of `ispace post`;
//! - [`demo`]: a rendered fixture fed to the live path (`ispace demo`);
//! - [`feed`]: camera sources (HTTP MJPEG streams, recordings) posting each camera's
//!   frames to a server (`ispace feed`, `ispace serve --camera`);
//! - [`replay`]: a recording posted to the live path at its rate, the answers scored
//!   (`ispace replay`, the live benchmark);
//! - [`calibrate`]: landmark calibration of a fixed camera (CLI and API);
//! - [`import`]: calibrations from other tools placed in the world (`ispace cameras import`);
//! - [`onboard`]: the JSON formats of onboard-camera tracking (`ispace onboard`);
//! - [`manipulator`]: the arm sessions, fixture writer and bench of seed 002;
//! - [`viewer`]: the space on Foxglove's channels (`serve --foxglove`, MCAP recordings);
//! - [`lenient`]: JSON written by others, read with its unknown fields ignored and named
//!   (refused in strict mode);
//! - [`config`]: `ispace serve`'s settings (flags, `ISPACE_*` variables, a TOML file);
//! - [`logging`]: the log subscriber (`RUST_LOG`, human or JSON lines);
//! - the command line (`src/main.rs`).

pub mod api;
pub mod archive;
pub mod calibrate;
pub mod client;
pub mod config;
pub mod demo;
pub mod feed;
pub mod fixture;
pub mod import;
pub mod lenient;
pub mod logging;
pub mod manipulator;
pub mod offline;
pub mod onboard;
pub mod replay;
pub mod store;
pub mod viewer;

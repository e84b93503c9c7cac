//! Joint angles of a manipulator from coloured markers seen by the fixed cameras (seed 002).
//!
//! - [`arm`]: the arm as a description (D-H rows, markers fixed in link frames, the gripper
//!   gap) and forward kinematics with exact marker Jacobians; [`arm::scorbot`] is the paper's
//!   modified Scorbot;
//! - [`solve`]: Levenberg-Marquardt on reprojection residuals over any number of cameras,
//!   with joint limits, warm starts, per-variable standard deviations (unobservable variables
//!   reported as such), a chi-square consistency test and the elbow-flip check;
//! - [`identify`]: D-H parameter identification from static poses with known joint readings,
//!   plain and errors-in-variables; [`scale`]: the paper's camera scale-factor regression;
//! - [`detect`]: sticker detection by colour thresholds and region tests;
//! - [`path`]: quintic test motions and numeric inverse kinematics; [`metrics`]: MAD, RMSE,
//!   MAPE per variable;
//! - [`format`]: the input and output JSON of the design README.

pub mod arm;
pub mod detect;
pub mod evaluate;
pub mod format;
pub mod identify;
pub mod metrics;
pub mod path;
pub mod scale;
pub mod solve;

pub use arm::{Arm, DhRow, Joints, Marker, scorbot};
pub use solve::{MarkerObservation, Solution, SolveParams, solve};

/// Everything that can go wrong with a manipulator description, its observations or a fit.
#[derive(Debug, thiserror::Error)]
pub enum ManipulatorError {
    /// The arm, camera or input file is malformed; the message names the field.
    #[error("bad manipulator description: {0}")]
    BadDescription(String),
    /// A camera's numbers are invalid.
    #[error("bad camera: {0}")]
    Camera(#[from] ispace_core::CameraError),
    /// Neither `camera` nor `cameras` was given.
    #[error("no camera: give `camera` or a non-empty `cameras` list")]
    NoCamera,
    /// An observation names a camera that is not configured.
    #[error("observation for camera {0:?}, which is not configured")]
    CameraIndex(String),
    /// An observation names a marker the description does not have.
    #[error("unknown marker {0:?}")]
    UnknownMarker(String),
    /// Fewer equations than variables to determine: the frame is reported, not guessed.
    #[error("too few markers: {equations} equations for {needed} variables (missing: {})", missing.join(", "))]
    TooFewMarkers {
        /// Equations available (2 per marker and camera).
        equations: usize,
        /// Variables those markers depend on.
        needed: usize,
        /// Markers not seen.
        missing: Vec<String>,
    },
    /// No pose could be evaluated (for instance markers behind every camera).
    #[error("no pose: {0}")]
    NoPose(String),
    /// Inverse kinematics found no pose reaching the target.
    #[error("unreachable target: {0}")]
    Unreachable(String),
    /// Identification input is unusable.
    #[error("identification: {0}")]
    Identification(String),
    /// Scale regression input is unusable.
    #[error("scale factor: {0}")]
    Scale(String),
}

//! The intelligent space's shared vocabulary: what every stage, format and tool speaks.
//!
//! Architecture invariant: this crate depends on no other ispace crate and never touches the
//! file system, the network or a file format; everything here is plain data and arithmetic.
//!
//! This crate owns
//! - [`Camera`]: the OpenCV pinhole model with radial-tangential distortion
//!   (`[k1, k2, p1, p2]`, optional `k3`), its pose in the world, projection with its Jacobian
//!   and iterative unprojection; [`CameraArray`]: the cameras of the space by id;
//! - [`calibration`]: a camera's pose from landmarks in one frame (seed 000: the Ito-Ishii
//!   linear solution, projected onto SO(3), refined by Levenberg-Marquardt with a covariance);
//! - [`lm`]: the small dense Levenberg-Marquardt solver, with the shared central-difference
//!   Jacobian check; [`rotation`]: the SO(3) logarithm and angle, finite and accurate down to
//!   identical rotations (nalgebra's are NaN there);
//! - the image types [`LumaImage`], [`ChromaImage`], [`DepthMap`];
//! - [`FrameSet`] and the grouping of per-camera timestamps into frame-sets
//!   ([`group_frame_sets`]); [`sync`]: the same grouping live, for cameras that send their
//!   frames one by one (deadlines, late frames, per-camera figures); [`GroundTruthRow`];
//! - [`FrameSource`]: frames by camera and index, decoded, whoever holds them (an ASL
//!   recording in `formats`, frame-sets in memory: [`MemoryFrames`]).
//!
//! Conventions (see `shared/design/README.md`): SI units, world Z up with the floor at z = 0,
//! camera axes x right, y down, z forward; a pixel coordinate is measured from the centre of
//! the top-left pixel (OpenCV), so pixel `(u, v)` covers `[u - 0.5, u + 0.5)`.
//!
//! ```
//! use nalgebra::{Point3, Vector3};
//! use ispace_core::{Camera, Distortion, Intrinsics, Resolution, look_at};
//!
//! // A camera 3 m above the origin looking straight down, image "up" towards world +y.
//! let world_from_camera =
//!     look_at(&Point3::new(0.0, 0.0, 3.0), &Point3::origin(), &Vector3::y()).unwrap();
//! let camera = Camera::new(
//!     Intrinsics { fu: 500.0, fv: 500.0, cu: 319.5, cv: 239.5 },
//!     Distortion::none(),
//!     Resolution { width: 640, height: 480 },
//!     world_from_camera,
//! ).unwrap();
//! let pixel = camera.project(&Point3::origin()).unwrap();
//! assert!((pixel.x - 319.5).abs() < 1e-9 && (pixel.y - 239.5).abs() < 1e-9);
//! ```

mod array;
pub mod calibration;
mod camera;
mod frameset;
mod images;
pub mod lm;
pub mod rotation;
mod source;
pub mod sync;
mod truth;

pub use array::{ArrayError, CameraArray};
pub use camera::{Camera, CameraError, Distortion, DistortionModel, Intrinsics, Resolution, look_at, pose_from_matrix};
pub use frameset::{FrameSet, FrameSetIndex, group_frame_sets};
pub use images::{ChromaImage, DepthMap, LumaImage, chromaticity};
pub use source::{DecodedFrames, Frame, FrameError, FrameSource, MemoryFrames, decode_frame_set};
pub use truth::GroundTruthRow;

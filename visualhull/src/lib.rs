//! Geometry of the fixed camera array: everything that maps between the world and the
//! cameras' pixels.
//!
//! This crate owns
//! - [`Camera`]: the OpenCV pinhole model with radial-tangential distortion
//!   (`[k1, k2, p1, p2]`, optional `k3`), its pose in the world, projection with its Jacobian
//!   and iterative unprojection;
//! - [`CameraArray`]: the cameras of the space, addressed by id (`cam0`, `cam1`, ...);
//! - [`sensor_yaml`]: reading and writing EuRoC/ASL `sensor.yaml`, with validation errors that
//!   name the file and the field.
//!
//! - [`hull`]: the voxel grid over the covered floor ([`hull::GridSpec`]), the voxel-to-pixel
//!   tables precomputed once per camera array ([`hull::VoxelTables`]), carving the
//!   [`hull::OccupancyGrid`], its 26-connected robot candidates, and depth initialisation
//!   by z-buffering the candidates into each camera.
//!
//! - [`calibration`]: a camera's pose from landmarks in one frame (seed 000: the Ito-Ishii
//!   linear solution, projected onto SO(3), refined by Levenberg-Marquardt with a covariance);
//! - [`lm`]: the small dense Levenberg-Marquardt solver it uses, with the shared
//!   central-difference Jacobian check;
//! - [`rotation`]: the SO(3) logarithm and angle, finite and accurate down to identical
//!   rotations (nalgebra's are NaN there).
//!
//! Conventions (see `shared/design/README.md`): SI units, world Z up with the floor at z = 0,
//! camera axes x right, y down, z forward; a pixel coordinate is measured from the centre of
//! the top-left pixel (OpenCV), so pixel `(u, v)` covers `[u - 0.5, u + 0.5)`.
//!
//! ```
//! use nalgebra::{Point3, Vector3};
//! use visualhull::{Camera, Distortion, Intrinsics, Resolution, look_at};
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
pub mod hull;
pub mod lm;
pub mod rotation;
pub mod sensor_yaml;

pub use array::{ArrayError, CameraArray};
pub use camera::{Camera, CameraError, Distortion, Intrinsics, Resolution, look_at, pose_from_matrix};

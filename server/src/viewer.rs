//! The space as Foxglove shows it: the cameras, the robots and the images on `foxglove.*`
//! channels (the Foxglove SDK's protobuf schemas), for a live viewer (`ispace serve
//! --foxglove`: the SDK's `foxglove.sdk.v1` protocol, `foxglove.websocket.v1` renamed) and
//! for MCAP recordings (`ispace locate --out run.mcap`, `ispace serve --record`), the same
//! channels in both.
//!
//! Channels (frame ids: `world`, the camera ids, `robot<ID>`):
//! - `/tf` (`foxglove.FrameTransforms`): world -> each camera (its optical frame: x right,
//!   y down, z forward) and world -> each robot (position and heading);
//! - `/robots` (`foxglove.SceneUpdate`): a box per robot with its id, replaced each frame-set,
//!   deleted when the robot is gone;
//! - `/robots/poses` (`foxglove.PosesInFrame`): every robot's pose in `world`;
//! - `/<camera>/image` (`foxglove.CompressedImage`, JPEG or PNG) and `/<camera>/calibration`
//!   (`foxglove.CameraCalibration`: `plumb_bob` or `kannala_brandt`);
//! - `/occupancy` (`foxglove.Grid`): the occupancy grid's floor cells, one byte each;
//! - `/manipulators/<id>/joints` (JSON, schema `ispace.ManipulatorJoints`): an arm's joint
//!   angles, gap and standard deviations, as `GET /manipulators/{id}/joints` serves them;
//! - `/onboard/<id>/pose` (`foxglove.PoseInFrame`): a robot carrying its own camera, its
//!   camera's full pose in `world` (OpenCV optical axes), as `POST /onboard/{id}/steps`
//!   answers it.

use formats::json::RobotJson;
use foxglove::messages::{
    CameraCalibration, Color, CompressedImage, CubePrimitive, FrameTransform, FrameTransforms, Grid,
    PackedElementField, Pose, PoseInFrame, PosesInFrame, Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate,
    TextPrimitive, Timestamp, Vector3, packed_element_field::NumericType, scene_entity_deletion,
};
use foxglove::{Channel, Context};
use ispace_core::{CameraArray, DistortionModel};
use nalgebra::UnitQuaternion;
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

/// The frame every pose is in.
pub const WORLD_FRAME: &str = "world";

/// A robot's own frame.
pub fn robot_frame(id: u32) -> String {
    format!("robot{id}")
}

/// Nanoseconds as a protobuf timestamp.
fn stamp(timestamp_ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(timestamp_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (timestamp_ns % 1_000_000_000) as u32))
}

fn vector(v: [f64; 3]) -> Option<Vector3> {
    Some(Vector3 { x: v[0], y: v[1], z: v[2] })
}

fn quaternion(q: [f64; 4]) -> Option<Quaternion> {
    Some(Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] })
}

/// Robot colours of the status page (the same list as `web/app.js`).
pub const PAGE_COLOURS: [[u8; 3]; 10] = [
    [0xf0, 0x88, 0x3e],
    [0x58, 0xa6, 0xff],
    [0x3f, 0xb9, 0x50],
    [0xd2, 0xa8, 0xff],
    [0xf7, 0x78, 0xba],
    [0xe3, 0xb3, 0x41],
    [0x56, 0xd4, 0xdd],
    [0xff, 0x7b, 0x72],
    [0xa5, 0xd6, 0xff],
    [0x7e, 0xe7, 0x87],
];

/// A robot's colour in the viewer: the page's.
fn robot_colour(id: u32) -> Option<Color> {
    let [r, g, b] = PAGE_COLOURS[(id.max(1) as usize - 1) % PAGE_COLOURS.len()].map(|c| f64::from(c) / 255.0);
    Some(Color { r, g, b, a: 0.8 })
}

/// The channels of one space, bound to one Foxglove context (its sinks: an MCAP file, a
/// WebSocket server, or both).
pub struct SceneChannels {
    camera_ids: Vec<String>,
    /// World -> each camera, and each camera's calibration: fixed, made once (their
    /// timestamps set when sent).
    camera_transforms: Vec<FrameTransform>,
    camera_calibrations: Vec<CameraCalibration>,
    transforms: Channel<FrameTransforms>,
    robots: Channel<SceneUpdate>,
    poses: Channel<PosesInFrame>,
    images: Vec<Channel<CompressedImage>>,
    calibrations: Vec<Channel<CameraCalibration>>,
    occupancy: Channel<Grid>,
    /// Robots in the last scene update, to delete those that are gone.
    shown: Mutex<BTreeSet<u32>>,
}

/// The manipulators' joints channels (an arm needs no camera array configured).
pub struct JointChannels {
    context: Arc<Context>,
    /// Per manipulator id its joints channel, opened when it first reports.
    arms: Mutex<std::collections::BTreeMap<String, Option<Arc<foxglove::RawChannel>>>>,
}

/// The JSON schema of a manipulator's joints message (`pose`'s `JointsFrameJson`).
const JOINTS_SCHEMA: &str = r#"{"type": "object", "title": "ispace.ManipulatorJoints", "properties": {
"timestamp_ns": {"type": "integer", "description": "time (ns)"},
"theta": {"type": "array", "items": {"type": "number"}, "description": "joint angles (rad)"},
"gap": {"type": "number", "description": "gripper gap (m)"},
"std": {"type": "array", "items": {"type": ["number", "null"]}, "description": "standard deviations of theta (rad) then the gap (m); null: not determined"}}}"#;

/// A camera's pose in the world (its optical frame) and its calibration, as Foxglove has
/// them, without timestamps.
fn camera_messages(camera: &ispace_core::Camera, id: &str) -> (FrameTransform, CameraCalibration) {
    let pose = camera.world_from_camera();
    let rotation = UnitQuaternion::from_rotation_matrix(&pose.rotation);
    let t = pose.translation.vector;
    let transform = FrameTransform {
        timestamp: None,
        parent_frame_id: WORLD_FRAME.to_owned(),
        child_frame_id: id.to_owned(),
        translation: vector([t.x, t.y, t.z]),
        rotation: quaternion([rotation.i, rotation.j, rotation.k, rotation.w]),
    };
    let k = camera.intrinsics();
    let d = camera.distortion();
    let (model, coefficients) = match d.model {
        DistortionModel::RadialTangential => ("plumb_bob", vec![d.k1, d.k2, d.p1, d.p2, d.k3]),
        DistortionModel::Equidistant => ("kannala_brandt", vec![d.k1, d.k2, d.k3, d.k4]),
    };
    let resolution = camera.resolution();
    let calibration = CameraCalibration {
        timestamp: None,
        frame_id: id.to_owned(),
        width: resolution.width,
        height: resolution.height,
        distortion_model: model.to_owned(),
        d: coefficients,
        k: vec![k.fu, 0.0, k.cu, 0.0, k.fv, k.cv, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![k.fu, 0.0, k.cu, 0.0, 0.0, k.fv, k.cv, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    (transform, calibration)
}

impl SceneChannels {
    /// The channels of `cameras`' space on `context`.
    pub fn new(context: &Arc<Context>, cameras: &CameraArray) -> Self {
        let channel = |topic: &str| context.channel_builder(topic);
        let (camera_transforms, camera_calibrations) =
            cameras.cameras().iter().zip(cameras.ids()).map(|(camera, id)| camera_messages(camera, id)).unzip();
        Self {
            camera_ids: cameras.ids().to_vec(),
            camera_transforms,
            camera_calibrations,
            transforms: channel("/tf").build(),
            robots: channel("/robots").build(),
            poses: channel("/robots/poses").build(),
            images: cameras.ids().iter().map(|id| channel(&format!("/{id}/image")).build()).collect(),
            calibrations: cameras.ids().iter().map(|id| channel(&format!("/{id}/calibration")).build()).collect(),
            occupancy: channel("/occupancy").build(),
            shown: Mutex::new(BTreeSet::new()),
        }
    }

    /// The cameras' poses and calibrations at `timestamp_ns` (static, but a viewer that
    /// joins later needs them again: the live server sends them with every frame-set).
    pub fn log_cameras(&self, timestamp_ns: u64) {
        for (calibration, channel) in self.camera_calibrations.iter().zip(&self.calibrations) {
            if channel.has_sinks() {
                let message = CameraCalibration { timestamp: stamp(timestamp_ns), ..calibration.clone() };
                channel.log_with_time(&message, timestamp_ns);
            }
        }
        let transforms = self
            .camera_transforms
            .iter()
            .map(|t| FrameTransform { timestamp: stamp(timestamp_ns), ..t.clone() })
            .collect();
        self.transforms.log_with_time(&FrameTransforms { transforms }, timestamp_ns);
    }

    /// One frame-set's robots: their frames, boxes (deleting the robots that are gone) and
    /// poses. A box is 0.4 x 0.3 m and as tall as twice the centre's height, turned by the
    /// heading.
    pub fn log_robots(&self, timestamp_ns: u64, robots: &[RobotJson]) {
        let transforms = robots
            .iter()
            .map(|r| FrameTransform {
                timestamp: stamp(timestamp_ns),
                parent_frame_id: WORLD_FRAME.to_owned(),
                child_frame_id: robot_frame(r.id),
                translation: vector(r.position),
                rotation: quaternion(r.pose.orientation),
            })
            .collect();
        self.transforms.log_with_time(&FrameTransforms { transforms }, timestamp_ns);
        let pose = |r: &RobotJson| Pose { position: vector(r.position), orientation: quaternion(r.pose.orientation) };
        let now: BTreeSet<u32> = robots.iter().map(|r| r.id).collect();
        let gone: Vec<u32> = match self.shown.lock() {
            Ok(mut shown) => {
                let gone = shown.difference(&now).copied().collect();
                *shown = now;
                gone
            }
            Err(_) => Vec::new(),
        };
        let entities = robots
            .iter()
            .map(|r| SceneEntity {
                timestamp: stamp(timestamp_ns),
                frame_id: WORLD_FRAME.to_owned(),
                id: robot_frame(r.id),
                cubes: vec![CubePrimitive {
                    pose: Some(pose(r)),
                    size: vector([0.4, 0.3, (2.0 * r.position[2]).max(0.05)]),
                    color: robot_colour(r.id),
                }],
                texts: vec![TextPrimitive {
                    pose: Some(Pose {
                        position: vector([r.position[0], r.position[1], 2.0 * r.position[2] + 0.15]),
                        orientation: quaternion([0.0, 0.0, 0.0, 1.0]),
                    }),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 }),
                    text: r.id.to_string(),
                }],
                metadata: vec![foxglove::messages::KeyValuePair {
                    key: "heading_resolved".to_owned(),
                    value: r.pose.heading_resolved.to_string(),
                }],
                ..SceneEntity::default()
            })
            .collect();
        let deletions = gone
            .iter()
            .map(|id| SceneEntityDeletion {
                timestamp: stamp(timestamp_ns),
                r#type: scene_entity_deletion::Type::MatchingId as i32,
                id: robot_frame(*id),
            })
            .collect();
        self.robots.log_with_time(&SceneUpdate { deletions, entities }, timestamp_ns);
        self.poses.log_with_time(
            &PosesInFrame {
                timestamp: stamp(timestamp_ns),
                frame_id: WORLD_FRAME.to_owned(),
                poses: robots.iter().map(pose).collect(),
            },
            timestamp_ns,
        );
    }

    /// Whether anyone takes camera `c`'s images (encoding them costs a few ms each).
    pub fn wants_image(&self, c: usize) -> bool {
        self.images.get(c).is_some_and(Channel::has_sinks)
    }

    /// Camera `c`'s image at `timestamp_ns`, as JPEG or PNG bytes.
    pub fn log_image(&self, c: usize, timestamp_ns: u64, bytes: &[u8]) {
        let Some(channel) = self.images.get(c) else { return };
        let format = if bytes.starts_with(&[0xff, 0xd8]) { "jpeg" } else { "png" };
        channel.log_with_time(
            &CompressedImage {
                timestamp: stamp(timestamp_ns),
                frame_id: self.camera_ids[c].clone(),
                data: bytes.to_vec().into(),
                format: format.to_owned(),
            },
            timestamp_ns,
        );
    }

    /// The occupancy grid's floor cells (1 occupied, 0 free).
    pub fn log_occupancy(&self, timestamp_ns: u64, floor: &pipeline::locate::FloorOccupancy) {
        if !self.occupancy.has_sinks() {
            return;
        }
        let [nx, ny] = floor.size;
        let mut data = vec![0u8; nx * ny];
        for &[ix, iy] in &floor.cells {
            if ix < nx && iy < ny {
                data[iy * nx + ix] = 1;
            }
        }
        self.occupancy.log_with_time(
            &Grid {
                timestamp: stamp(timestamp_ns),
                frame_id: WORLD_FRAME.to_owned(),
                pose: Some(Pose {
                    position: vector([floor.origin_m[0], floor.origin_m[1], 0.0]),
                    orientation: quaternion([0.0, 0.0, 0.0, 1.0]),
                }),
                column_count: nx as u32,
                cell_size: Some(foxglove::messages::Vector2 { x: floor.cell_m, y: floor.cell_m }),
                row_stride: nx as u32,
                cell_stride: 1,
                fields: vec![PackedElementField {
                    name: "occupied".to_owned(),
                    offset: 0,
                    r#type: NumericType::Uint8 as i32,
                }],
                data: data.into(),
            },
            timestamp_ns,
        );
    }
}

/// The onboard robots' pose channels (they need no camera array configured either).
pub struct OnboardChannels {
    context: Arc<Context>,
    /// Per onboard robot id its pose channel, opened when it first reports.
    robots: Mutex<std::collections::BTreeMap<String, Channel<PoseInFrame>>>,
}

impl OnboardChannels {
    /// No robot yet, on `context`.
    pub fn new(context: &Arc<Context>) -> Self {
        Self { context: Arc::clone(context), robots: Mutex::new(std::collections::BTreeMap::new()) }
    }

    /// Onboard robot `id`'s camera at `world_from_camera` (position, rotation rows).
    pub fn log_pose(&self, id: &str, timestamp_ns: u64, position: [f64; 3], rotation: &[[f64; 3]; 3]) {
        let Ok(mut robots) = self.robots.lock() else { return };
        let channel = robots
            .entry(id.to_owned())
            .or_insert_with(|| self.context.channel_builder(format!("/onboard/{id}/pose")).build());
        let matrix = nalgebra::Matrix3::from_fn(|r, c| rotation[r][c]);
        let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(matrix));
        let message = PoseInFrame {
            timestamp: stamp(timestamp_ns),
            frame_id: WORLD_FRAME.to_owned(),
            pose: Some(Pose { position: vector(position), orientation: quaternion([q.i, q.j, q.k, q.w]) }),
        };
        channel.log_with_time(&message, timestamp_ns);
    }

    /// Onboard robot `id` deleted: its channel closed, so viewers no longer list it.
    pub fn forget(&self, id: &str) {
        if let Ok(mut robots) = self.robots.lock()
            && let Some(channel) = robots.remove(id)
        {
            channel.close();
        }
    }
}

impl JointChannels {
    /// No arm yet, on `context`.
    pub fn new(context: &Arc<Context>) -> Self {
        Self { context: Arc::clone(context), arms: Mutex::new(std::collections::BTreeMap::new()) }
    }

    /// Manipulator `id`'s joints (any serialisable frame of them, as the API answers).
    pub fn log_joints<T: serde::Serialize>(&self, id: &str, timestamp_ns: u64, joints: &T) {
        let Ok(mut arms) = self.arms.lock() else { return };
        let channel = arms.entry(id.to_owned()).or_insert_with(|| {
            let schema = foxglove::Schema::new("ispace.ManipulatorJoints", "jsonschema", JOINTS_SCHEMA.as_bytes());
            // Building fails only without a message encoding, which is given.
            self.context
                .channel_builder(format!("/manipulators/{id}/joints"))
                .message_encoding("json")
                .schema(schema)
                .build_raw()
                .ok()
        });
        let Some(channel) = channel else { return };
        if let Ok(bytes) = serde_json::to_vec(joints) {
            channel.log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(timestamp_ns));
        }
    }

    /// Manipulator `id` deleted: its channel closed, so viewers no longer list it.
    pub fn forget(&self, id: &str) {
        if let Ok(mut arms) = self.arms.lock()
            && let Some(Some(channel)) = arms.remove(id)
        {
            channel.close();
        }
    }
}

//! The ROS 2 message types ATMAS speaks, field for field as their `.msg` files (the order is the
//! wire's), each with its type name and REP 2011 type hash.
//!
//! The hashes are Jazzy's, which Kilted and Rolling share for these types; they are checked
//! against rosbags' in `tests/wire.rs`.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::Error;

/// A ROS 2 message type.
pub trait Message: Serialize + DeserializeOwned + Send + Sync + 'static {
    /// Its ROS name, `package/msg/Type`.
    const TYPE: &'static str;
    /// Its REP 2011 type hash, `RIHS01_` and 64 hex digits.
    const HASH: &'static str;
    /// The largest payload taken for it: anything larger is dropped unread.
    const MAX_BYTES: usize;

    /// Checks what CDR cannot: the message is one a robot can use.
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the Unix epoch (saturating past 2038).
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Now, by the system clock.
    pub fn now() -> Self {
        Self::from_ns(unix_ns())
    }

    /// Nanoseconds after the Unix epoch; `None` before it.
    pub fn to_ns(self) -> Option<u64> {
        let sec = u64::try_from(self.sec).ok()?;
        Some(sec * 1_000_000_000 + u64::from(self.nanosec))
    }
}

/// Nanoseconds since the Unix epoch by the system clock (0 before it).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The frame it is in.
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`: each array is empty or as long as `name`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// When measured.
    pub header: Header,
    /// The joints' names.
    pub name: Vec<String>,
    /// Positions, rad or m.
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}

impl Message for JointState {
    const TYPE: &'static str = "sensor_msgs/msg/JointState";
    const HASH: &'static str =
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";
    const MAX_BYTES: usize = 64 * 1024;

    fn validate(&self) -> Result<(), Error> {
        let n = self.name.len();
        for (field, len) in [
            ("position", self.position.len()),
            ("velocity", self.velocity.len()),
            ("effort", self.effort.len()),
        ] {
            if len != 0 && len != n {
                return Err(Error::Invalid {
                    type_name: Self::TYPE,
                    field,
                    reason: "is neither empty nor one value per name",
                });
            }
        }
        Ok(())
    }
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// Its name.
    pub label: String,
    /// Its length.
    pub size: u32,
    /// The stride of its elements in `data`.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// The dimensions; none for a plain vector.
    pub dim: Vec<MultiArrayDimension>,
    /// Padding at the start of `data`.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`: what a ros2_control forward command controller takes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// The layout; empty for a vector.
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}

impl Message for Float64MultiArray {
    const TYPE: &'static str = "std_msgs/msg/Float64MultiArray";
    const HASH: &'static str =
        "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f";
    const MAX_BYTES: usize = 64 * 1024;
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions, one per joint name.
    pub positions: Vec<f64>,
    /// Velocities, none or one per joint.
    pub velocities: Vec<f64>,
    /// Accelerations, none or one per joint.
    pub accelerations: Vec<f64>,
    /// Efforts, none or one per joint.
    pub effort: Vec<f64>,
    /// When the point is to be reached, from the trajectory's start.
    pub time_from_start: Duration,
}

/// `trajectory_msgs/msg/JointTrajectory`: what a joint trajectory controller takes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// When it starts (zero: now).
    pub header: Header,
    /// The joints, in the order of each point's values.
    pub joint_names: Vec<String>,
    /// The points.
    pub points: Vec<JointTrajectoryPoint>,
}

impl Message for JointTrajectory {
    const TYPE: &'static str = "trajectory_msgs/msg/JointTrajectory";
    const HASH: &'static str =
        "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e";
    const MAX_BYTES: usize = 1024 * 1024;
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// When captured, in the camera's optical frame.
    pub header: Header,
    /// `jpeg`, `png`, …
    pub format: String,
    /// The compressed image.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Message for CompressedImage {
    const TYPE: &'static str = "sensor_msgs/msg/CompressedImage";
    const HASH: &'static str =
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a";
    const MAX_BYTES: usize = 8 * 1024 * 1024;
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left edge, px.
    pub x_offset: u32,
    /// Top edge, px.
    pub y_offset: u32,
    /// Height, px.
    pub height: u32,
    /// Width, px.
    pub width: u32,
    /// Whether to rectify the region.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: a camera's calibration.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// When, in the camera's optical frame.
    pub header: Header,
    /// Image height, px.
    pub height: u32,
    /// Image width, px.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, …
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsics, row-major 3 × 3.
    pub k: [f64; 9],
    /// Rectification, row-major 3 × 3.
    pub r: [f64; 9],
    /// Projection, row-major 3 × 4 (a stereo pair's right camera has −fx·baseline in `p[3]`).
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// The region of interest.
    pub roi: RegionOfInterest,
}

impl Message for CameraInfo {
    const TYPE: &'static str = "sensor_msgs/msg/CameraInfo";
    const HASH: &'static str =
        "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275";
    const MAX_BYTES: usize = 16 * 1024;

    fn validate(&self) -> Result<(), Error> {
        let all = self.k.iter().chain(&self.r).chain(&self.p).chain(&self.d);
        if all.clone().any(|v| !v.is_finite()) {
            return Err(Error::Invalid {
                type_name: Self::TYPE,
                field: "k, r, p or d",
                reason: "holds a non-finite number",
            });
        }
        Ok(())
    }
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Where.
    pub position: Point,
    /// Which way.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`: what motion-capture bridges publish for a tracked body.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// When, and in which frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

impl Message for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";
    const HASH: &'static str =
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    const MAX_BYTES: usize = 1024;

    fn validate(&self) -> Result<(), Error> {
        let (p, o) = (self.pose.position, self.pose.orientation);
        if [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
            .iter()
            .any(|v| !v.is_finite())
        {
            return Err(Error::Invalid {
                type_name: Self::TYPE,
                field: "pose",
                reason: "holds a non-finite number",
            });
        }
        Ok(())
    }
}

/// `sensor_msgs/msg/Joy`: a controller's axes and buttons.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Joy {
    /// When read.
    pub header: Header,
    /// Axes, −1 to 1.
    pub axes: Vec<f32>,
    /// Buttons, 1 pressed.
    pub buttons: Vec<i32>,
}

impl Message for Joy {
    const TYPE: &'static str = "sensor_msgs/msg/Joy";
    const HASH: &'static str =
        "RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5";
    const MAX_BYTES: usize = 8 * 1024;
}

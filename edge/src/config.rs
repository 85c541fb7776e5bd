//! The edge's configuration (the `[edge]` table of a node config file).

use std::path::PathBuf;

use atmas_proto::msg::{MAX_FRAME_SIDE, StereoCamera};
use atmas_ros2::{Context, Ros2Settings};
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::control::controller::ControlConfig;
use crate::control::executor::grasp_orientation;
use crate::driver::Driver;
use crate::kinematics::chain::{
    Chain, FR3_BASE, FR3_TCP, PANDA_BASE, PANDA_TCP, SHIPPED_FR3, SHIPPED_PANDA,
};
use crate::kinematics::ik::{Goal, Solver, SolverOptions};
use crate::ros2::{JointStatesOut, Ros2Arm, Ros2CameraConfig, Ros2Config};
use crate::sim::replay::{Replay, SHIPPED_REACH};
use crate::sim::simulator::Simulator;
use crate::sim::world::{World, default_camera};

/// How the edge node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EdgeConfig {
    /// Site the robot belongs to.
    pub site: String,
    /// Robot id, unique within the site.
    pub robot: String,
    /// Control-loop rate, Hz (at most 1000).
    pub rate_hz: f64,
    /// FIFO real-time priority of the control loop's thread (1–98), 0 to leave it at normal
    /// priority. Without the permission for it the loop runs at normal priority and says so.
    pub realtime_priority: i32,
    /// Lock the process's memory (`mlockall`, current and future, each page as it is first
    /// touched) when the loop runs at real-time priority, so that no page is swapped out
    /// from under a tick. On by default; it pins what the process uses, no more.
    pub lock_memory: bool,
    /// The e-stop latch: a file that exists while the robot is emergency-stopped, so that an
    /// edge restarted after a stop comes up stopped. None keeps the latch in memory only with
    /// the simulator; a real arm always has one, by default
    /// `$XDG_STATE_HOME/atmas/<site>-<robot>.estop` (or under `~/.local/state`).
    pub estop_latch: Option<PathBuf>,
    /// Seconds between health reports.
    pub health_period_s: f64,
    /// The robot driver.
    pub driver: DriverConfig,
    /// Teleop mapping, watchdogs and the autonomous pick.
    pub control: ControlConfig,
    /// The stereo camera.
    pub camera: CameraConfig,
    /// The robot's joints as a ROS 2 `JointState` topic, for RViz and Foxglove's ROS 2 views;
    /// none by default. A ROS 2 robot publishes its own.
    pub ros2_joint_states: Option<JointStatesOut>,
    /// The ROS 2 session the ROS 2 driver, camera and joint-state output share: a Zenoh
    /// session of its own, apart from `[zenoh]`'s, opened only when one of them is configured.
    pub ros2: Ros2Settings,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            robot: "panda-1".into(),
            rate_hz: 500.0,
            realtime_priority: 80,
            lock_memory: true,
            estop_latch: None,
            health_period_s: 1.0,
            driver: DriverConfig::default(),
            control: ControlConfig::default(),
            camera: CameraConfig::default(),
            ros2_joint_states: None,
            ros2: Ros2Settings::default(),
        }
    }
}

/// The edge's stereo camera: the simulated one, which renders what the robot's world looks
/// like, or a ROS 2 one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Whether to capture and publish frames at all.
    pub enabled: bool,
    /// Rendered image width, pixels.
    pub width: u32,
    /// Rendered image height, pixels.
    pub height: u32,
    /// Stereo pairs per second: rendered, or at most passed on from a ROS 2 camera.
    pub rate_hz: f64,
    /// Rendered JPEG quality, 1 to 100.
    pub jpeg_quality: u8,
    /// A ROS 2 stereo camera to take the frames from instead of rendering them; its images
    /// have their own size and quality.
    pub ros2: Option<Ros2CameraConfig>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        let camera = default_camera();
        Self {
            enabled: true,
            width: camera.width,
            height: camera.height,
            rate_hz: 30.0,
            jpeg_quality: 80,
            ros2: None,
        }
    }
}

impl CameraConfig {
    /// The default camera's calibration at this image size: the same field of view, so the
    /// focal lengths and the principal point scale with the sides.
    pub fn calibration(&self) -> StereoCamera {
        let camera = default_camera();
        let sx = f64::from(self.width) / f64::from(camera.width);
        let sy = f64::from(self.height) / f64::from(camera.height);
        StereoCamera {
            width: self.width,
            height: self.height,
            fx: camera.fx * sx,
            fy: camera.fy * sy,
            cx: camera.cx * sx,
            cy: camera.cy * sy,
            ..camera
        }
    }

    fn validate(&self) -> Result<(), Error> {
        // The frame size every receiver accepts (it also keeps within JPEG's 65535 px).
        atmas_proto::msg::check_frame_size("camera", self.width, self.height).map_err(|e| {
            let side_ok = (1..=MAX_FRAME_SIDE).contains(&self.width);
            Error::Config {
                field: if side_ok {
                    "camera.height"
                } else {
                    "camera.width"
                },
                reason: e.to_string(),
            }
        })?;
        if !(self.rate_hz.is_finite() && (0.1..=120.0).contains(&self.rate_hz)) {
            return Err(Error::Config {
                field: "camera.rate_hz",
                reason: format!("{} is outside 0.1..=120 Hz", self.rate_hz),
            });
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(Error::Config {
                field: "camera.jpeg_quality",
                reason: format!("{} is outside 1..=100", self.jpeg_quality),
            });
        }
        match &self.ros2 {
            Some(ros) => ros.validate(),
            None => Ok(()),
        }
    }
}

/// Which robot driver to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DriverConfig {
    /// The kinematic simulator in the default shelf world.
    Sim {
        /// A URDF file; the shipped Panda when absent.
        #[serde(default)]
        urdf: Option<PathBuf>,
        /// Base link of the arm.
        #[serde(default = "default_base")]
        base: String,
        /// Tool link of the arm: the point that grasps.
        #[serde(default = "default_tip")]
        tip: String,
        /// Joints at start; by default the ready pose, the tool at the layout's start point
        /// pointing into the shelf.
        #[serde(default)]
        start: Option<Vec<f64>>,
    },
    /// A real arm under ros2_control, over rmw_zenoh ([`Ros2Config`]).
    Ros2(Ros2Config),
    /// Replay a recorded end-effector trajectory.
    Replay {
        /// A `t,x,y,z` CSV file; the shipped reach when absent.
        #[serde(default)]
        file: Option<PathBuf>,
        /// Start over at the end.
        #[serde(default = "yes")]
        looped: bool,
    },
}

fn yes() -> bool {
    true
}

fn default_base() -> String {
    PANDA_BASE.into()
}

fn default_tip() -> String {
    PANDA_TCP.into()
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig::Sim {
            urdf: None,
            base: default_base(),
            tip: default_tip(),
            start: None,
        }
    }
}

/// A robot description shipped with ATMAS (`assets/robots/`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ArmModel {
    /// The Franka Emika Panda: `panda_link0` to `panda_tcp`, `panda_joint1` … `panda_joint7`.
    #[default]
    Panda,
    /// The Franka Research 3: `fr3_link0` to `fr3_hand_tcp`, `fr3_joint1` … `fr3_joint7`.
    Fr3,
}

impl ArmModel {
    /// Its URDF.
    pub fn urdf(self) -> &'static str {
        match self {
            ArmModel::Panda => SHIPPED_PANDA,
            ArmModel::Fr3 => SHIPPED_FR3,
        }
    }

    /// Its base link.
    pub fn base(self) -> &'static str {
        match self {
            ArmModel::Panda => PANDA_BASE,
            ArmModel::Fr3 => FR3_BASE,
        }
    }

    /// Its tool centre point's link, between the fingertips.
    pub fn tcp(self) -> &'static str {
        match self {
            ArmModel::Panda => PANDA_TCP,
            ArmModel::Fr3 => FR3_TCP,
        }
    }

    /// What its commands and stops keep to, rad/s²: half of Franka's datasheet joint
    /// acceleration limits (Panda 15, 7.5, 10, 12.5, 15, 20, 20; FR3 10 each), so that a
    /// stop planned from the measured arm is one the arm can follow without overshooting.
    pub fn max_acceleration(self) -> [f64; 7] {
        match self {
            ArmModel::Panda => [7.5, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0],
            ArmModel::Fr3 => [5.0; 7],
        }
    }

    /// What its commands and stops keep to, rad/s³: half of Franka's datasheet joint jerk
    /// limits (Panda 7,500, 3,750, 5,000, 6,250, 7,500, 10,000, 10,000; FR3 5,000 each).
    pub fn max_jerk(self) -> [f64; 7] {
        match self {
            ArmModel::Panda => [3750.0, 1875.0, 2500.0, 3125.0, 3750.0, 5000.0, 5000.0],
            ArmModel::Fr3 => [2500.0; 7],
        }
    }

    /// The chain from `base` to `tip` (this description's own when none) of the URDF file
    /// `urdf`, or of this shipped description.
    pub fn chain(
        self,
        urdf: Option<&std::path::Path>,
        base: Option<&str>,
        tip: Option<&str>,
    ) -> Result<Chain, Error> {
        let (base, tip) = (base.unwrap_or(self.base()), tip.unwrap_or(self.tcp()));
        let chain = match urdf {
            Some(path) => Chain::from_urdf_file(path, base, tip)?,
            None => Chain::from_urdf(self.urdf(), base, tip)?,
        };
        if chain.meshes_skipped() > 0 {
            tracing::warn!(
                meshes = chain.meshes_skipped(),
                "collision meshes are not checked; only primitive shapes count"
            );
        }
        Ok(chain)
    }
}

/// Elbow up, the arm in the vertical plane through x, the fingers opening along y: seeds the
/// search for the start pose.
const READY_SEED: [f64; 7] = [0.0, -0.4, 0.0, -2.2, 0.0, 1.9, -2.356];

/// Joints that put the tool of `chain` at the layout's start point in the grasp orientation.
fn ready_joints(chain: &Chain, pitch: f64) -> Result<Vec<f64>, Error> {
    let seed = if chain.dof() == READY_SEED.len() {
        READY_SEED.to_vec()
    } else {
        chain.mid_range()
    };
    let target = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::from(nalgebra::Vector3::from(atmas_proto::layout::READY)),
        grasp_orientation(pitch),
    );
    let mut solver = Solver::new(
        chain.clone(),
        SolverOptions {
            budget: std::time::Duration::from_secs(1),
            ..SolverOptions::default()
        },
    );
    if !solver.solve(&target, Goal::Pose, &seed)?.is_solved() {
        return Err(Error::Config {
            field: "driver.start",
            reason: "the arm cannot reach the ready pose; give start joints".into(),
        });
    }
    Ok(solver.joints().to_vec())
}

impl DriverConfig {
    /// Builds the driver for `robot`; a simulated arm starts with its tool pitched down by
    /// `tool_pitch` (rad), the way the autonomous pick holds it, in a world seen by `camera`.
    fn build(
        &self,
        robot: &str,
        tool_pitch: f64,
        camera: StereoCamera,
    ) -> Result<Box<dyn Driver>, Error> {
        match self {
            DriverConfig::Sim {
                urdf,
                base,
                tip,
                start,
            } => {
                // The simulated shelf and its ready pose are laid out for the Panda.
                let chain = ArmModel::Panda.chain(urdf.as_deref(), Some(base), Some(tip))?;
                let q = match start {
                    Some(q) => q.clone(),
                    None => ready_joints(&chain, tool_pitch)?,
                };
                Ok(Box::new(Simulator::new(
                    chain,
                    q,
                    World::shelf(robot).with_camera(camera),
                )?))
            }
            DriverConfig::Ros2(_) => Err(Error::Config {
                field: "driver.kind",
                reason: "the ros2 driver reaches the robot through its ROS 2 session; build it \
                         with EdgeConfig::build_driver_in"
                    .into(),
            }),
            DriverConfig::Replay { file: None, looped } => Ok(Box::new(
                Replay::from_csv(SHIPPED_REACH, *looped).map_err(|source| Error::Trajectory {
                    path: "<shipped reach>".into(),
                    source,
                })?,
            )),
            DriverConfig::Replay {
                file: Some(path),
                looped,
            } => {
                let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                    path: path.clone(),
                    source,
                })?;
                let replay =
                    Replay::from_csv(&text, *looped).map_err(|source| Error::Trajectory {
                        path: path.clone(),
                        source,
                    })?;
                Ok(Box::new(replay))
            }
        }
    }
}

impl EdgeConfig {
    /// Builds the configured robot driver, one that needs no bus (the simulator, a replay).
    pub fn build_driver(&self) -> Result<Box<dyn Driver>, Error> {
        self.driver.build(
            &self.robot,
            self.control.pick.tool_pitch,
            self.camera.calibration(),
        )
    }

    /// The e-stop latch's file: the configured one, or for a real arm (which must have one)
    /// the default under the state directory; none for a simulator without one.
    pub fn latch_path(&self) -> Option<PathBuf> {
        if let Some(path) = &self.estop_latch {
            return Some(path.clone());
        }
        if !matches!(self.driver, DriverConfig::Ros2(_)) {
            return None;
        }
        let state = std::env::var_os("XDG_STATE_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
            .unwrap_or_else(|| PathBuf::from("."));
        Some(
            state
                .join("atmas")
                .join(format!("{}-{}.estop", self.site, self.robot)),
        )
    }

    /// Whether any part of the edge speaks ROS 2 (the driver, the camera, the joint-state
    /// output), and so needs the `[edge.ros2]` session.
    pub fn uses_ros2(&self) -> bool {
        matches!(self.driver, DriverConfig::Ros2(_))
            || self.camera.ros2.is_some()
            || self.ros2_joint_states.is_some()
    }

    /// Builds the configured robot driver, any of them: a ROS 2 robot is reached in `ros2`,
    /// the `[edge.ros2]` session. Blocks until it is connected, so it is called off the async
    /// threads (in `spawn_blocking`), where the runtime's handle runs the connection.
    pub fn build_driver_in(&self, ros2: Option<&Context>) -> Result<Box<dyn Driver>, Error> {
        let DriverConfig::Ros2(ros) = &self.driver else {
            return self.build_driver();
        };
        let Some(context) = ros2 else {
            return self.build_driver();
        };
        let chain = ros.chain()?;
        let world = World::shelf(&self.robot).with_camera(self.camera.calibration());
        let handle = tokio::runtime::Handle::try_current().map_err(|_| Error::Config {
            field: "driver.kind",
            reason: "the ros2 driver is built within the edge's runtime".into(),
        })?;
        let arm = handle.block_on(Ros2Arm::connect(context, &self.robot, chain, world, ros))?;
        Ok(Box::new(arm))
    }

    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::health::validate_node(&self.site, "robot", &self.robot, self.health_period_s)?;
        if !(self.rate_hz.is_finite() && (1.0..=1_000.0).contains(&self.rate_hz)) {
            return Err(Error::Config {
                field: "rate_hz",
                reason: format!("{} is outside 1..=1000 Hz", self.rate_hz),
            });
        }
        if !(0..=98).contains(&self.realtime_priority) {
            return Err(Error::Config {
                field: "realtime_priority",
                reason: format!(
                    "{} is outside 0..=98 (0: normal priority)",
                    self.realtime_priority
                ),
            });
        }
        if let DriverConfig::Ros2(ros) = &self.driver {
            ros.validate()?;
        }
        if self.uses_ros2() {
            self.ros2.validate()?;
        }
        if let Some(out) = &self.ros2_joint_states {
            out.validate()?;
        }
        self.control.validate()?;
        self.camera.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_camera_config_gives_the_default_calibration() {
        let config = EdgeConfig::default();
        config.validate().expect("the defaults are valid");
        assert_eq!(config.camera.calibration(), default_camera());
    }

    #[test]
    fn the_fake_panda_starts_where_the_simulated_one_does() {
        let mut driver = EdgeConfig::default().build_driver().expect("a simulator");
        let q = driver.arm().expect("an arm").joints().to_vec();
        let ready = atmas_ros2::tool::READY;
        assert!(
            q.iter().zip(ready).all(|(a, b)| (a - b).abs() < 1e-3),
            "the simulator starts at {q:?}, the fake robot at {ready:?}"
        );
    }

    #[test]
    fn the_calibration_scales_with_the_image_size() {
        let half = CameraConfig {
            width: 320,
            height: 240,
            ..CameraConfig::default()
        };
        let (full, small) = (default_camera(), half.calibration());
        assert_eq!((small.width, small.height), (320, 240));
        assert_eq!(
            [small.fx, small.fy, small.cx, small.cy],
            [full.fx, full.fy, full.cx, full.cy].map(|v| v / 2.0)
        );
        assert_eq!((small.pose, small.baseline_m), (full.pose, full.baseline_m));
    }

    #[test]
    fn bad_control_settings_name_the_setting() {
        let bad = |edit: fn(&mut ControlConfig), field: &str| {
            let mut config = EdgeConfig::default();
            edit(&mut config.control);
            match config.validate() {
                Err(Error::Config { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected a config error, got {other:?}"),
            }
        };
        bad(|c| c.deadman_s = 0.0, "control.deadman_s");
        bad(
            |c| c.teleop.max_speed = f64::NAN,
            "control.teleop.max_speed",
        );
        bad(|c| c.teleop.scale = f64::INFINITY, "control.teleop.scale");
        bad(
            |c| c.teleop.workspace_slack = -0.1,
            "control.teleop.workspace_slack",
        );
        bad(
            |c| c.teleop.workspace_min[2] = 2.0,
            "control.teleop.workspace_min",
        );
        bad(
            |c| c.teleop.reach_center[0] = f64::NAN,
            "control.teleop.reach_center",
        );
        bad(
            |c| c.pick.min_confidence = 1.5,
            "control.pick.min_confidence",
        );
        bad(|c| c.pick.tool_pitch = f64::NAN, "control.pick.tool_pitch");
        bad(
            |c| c.pick.grasp_depth = f64::NAN,
            "control.pick.grasp_depth",
        );
        bad(|c| c.pick.lift = f64::NAN, "control.pick.lift");
    }

    #[test]
    fn bad_camera_settings_name_the_setting() {
        let bad = [
            (
                CameraConfig {
                    width: 0,
                    ..CameraConfig::default()
                },
                "camera.width",
            ),
            (
                CameraConfig {
                    height: MAX_FRAME_SIDE + 1,
                    ..CameraConfig::default()
                },
                "camera.height",
            ),
            (
                CameraConfig {
                    width: 4096,
                    height: 4096,
                    ..CameraConfig::default()
                },
                "camera.height",
            ),
            (
                CameraConfig {
                    rate_hz: f64::NAN,
                    ..CameraConfig::default()
                },
                "camera.rate_hz",
            ),
            (
                CameraConfig {
                    jpeg_quality: 0,
                    ..CameraConfig::default()
                },
                "camera.jpeg_quality",
            ),
        ];
        for (camera, name) in bad {
            let config = EdgeConfig {
                camera,
                ..EdgeConfig::default()
            };
            match config.validate() {
                Err(Error::Config { field, .. }) => assert_eq!(field, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }
}

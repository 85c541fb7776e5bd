//! The robot-driver interface: what the control loop needs from the arm, simulated, replayed
//! or real.

use atmas_proto::msg::{ControlMode, Gripper, Pose, WorldReport};

use crate::chain::Chain;
use crate::world::World;

/// One measurement of the arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Joint positions, base to tip (empty for a driver without joints).
    pub joints: Vec<f64>,
    /// End-effector pose in the robot base frame.
    pub ee: Pose,
    /// The gripper.
    pub gripper: Gripper,
    /// The simulated world's counts, if the driver simulates one.
    pub world: Option<WorldReport>,
}

/// A robot the control loop drives.
pub trait Driver: Send + std::fmt::Debug {
    /// The mode the arm is in while this driver runs it undisturbed.
    fn mode(&self) -> ControlMode;

    /// Advances the arm by `dt` seconds (0 while stopped) and measures it.
    fn step(&mut self, dt: f64) -> Measurement;

    /// The arm's command interface; `None` for a driver that does not follow commands (a
    /// replay), which can therefore neither be teleoperated nor run an autonomous pick.
    fn arm(&mut self) -> Option<&mut dyn Arm>;
}

/// An arm that follows joint targets.
pub trait Arm: Send + std::fmt::Debug {
    /// Its kinematic chain, base to tool point.
    fn chain(&self) -> &Chain;

    /// The joints now.
    fn joints(&self) -> &[f64];

    /// Sets the joint targets for the next step (already within position and velocity limits)
    /// and whether the gripper should close.
    fn command(&mut self, joints: &[f64], close_gripper: bool);

    /// The known world around the arm: what autonomous paths are checked against.
    fn world(&self) -> &World;
}

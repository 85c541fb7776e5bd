//! The robot-driver interface: what the control loop needs from the arm, simulated, replayed
//! or real.

use atmas_proto::msg::{ControlMode, Gripper, Pose};

/// One measurement of the arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Joint positions, base to tip (empty for a driver without joints).
    pub joints: Vec<f64>,
    /// End-effector pose in the robot base frame.
    pub ee: Pose,
    /// The gripper.
    pub gripper: Gripper,
}

/// A robot the control loop drives.
pub trait Driver: Send + std::fmt::Debug {
    /// The mode the arm is in while this driver runs it undisturbed.
    fn mode(&self) -> ControlMode;

    /// Advances the arm by `dt` seconds (0 while stopped) and measures it.
    fn step(&mut self, dt: f64) -> Measurement;

    /// Whether the driver follows commanded targets; a replay does not, so it can neither be
    /// teleoperated nor run an autonomous pick.
    fn commandable(&self) -> bool;
}

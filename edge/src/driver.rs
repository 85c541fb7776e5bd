//! The robot-driver interface: what the control loop needs from the arm, simulated, replayed
//! or real.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use atmas_proto::msg::{ControlMode, Gripper, Pose, WorldReport};

use crate::kinematics::chain::Chain;
use crate::sim::world::World;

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

/// Holds an arm from outside its control loop: what the loop's watchdog uses when the loop
/// itself has stopped ticking. The driver keeps the arm still while it is held; the loop lets
/// go once it runs again.
#[derive(Debug, Clone, Default)]
pub struct HoldSwitch(Arc<AtomicBool>);

impl HoldSwitch {
    /// Holds the arm.
    pub fn hold(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Lets go.
    pub fn release(&self) {
        self.0.store(false, Ordering::SeqCst);
    }

    /// Whether the arm is held.
    pub fn held(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Why a driver cannot vouch for what it measured: the loop holds the arm while it lasts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Fault {
    /// The arm has not been measured yet.
    #[error("no measurement from the robot yet")]
    NoMeasurement,
    /// The newest measurement is this old, over the driver's limit.
    #[error("the robot's newest measurement is {age_ms} ms old")]
    Stale {
        /// Its age.
        age_ms: u64,
    },
    /// The arm is this far from where it was commanded, over the driver's limit: it does not
    /// follow (blocked, or its controller is not running).
    #[error("the robot is {error_mrad} mrad from its command: it does not follow")]
    Tracking {
        /// The largest joint's error.
        error_mrad: u64,
    },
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

    /// The loop's period, s: how often it steps the driver when nothing is late. A driver
    /// that watches for a silent loop measures silence in it.
    fn set_period(&mut self, _period_s: f64) {}

    /// The switch that holds the arm from another thread, for a driver whose arm could move
    /// on its own while the loop is stalled; `None` when nothing moves between steps.
    fn hold_switch(&self) -> Option<HoldSwitch> {
        None
    }

    /// Why the last measurement is not to be trusted, if it is not: the loop holds the arm and
    /// reports a driver fault until it is again.
    fn fault(&self) -> Option<Fault> {
        None
    }

    /// The driver's own counts, for the edge's health report.
    fn counters(&self) -> Vec<atmas_proto::msg::Counter> {
        Vec::new()
    }
}

/// An arm that follows joint targets.
pub trait Arm: Send + std::fmt::Debug {
    /// Its kinematic chain, base to tool point.
    fn chain(&self) -> &Chain;

    /// The joints now.
    fn joints(&self) -> &[f64];

    /// Where the joints come to rest if the arm is held from now: the joints, for an arm that
    /// stops at once; further on for one whose commands keep to acceleration limits. What a
    /// path planned while the arm is held starts from.
    fn rest(&self) -> &[f64] {
        self.joints()
    }

    /// Sets the joint targets for the next step (already within position and velocity limits)
    /// and whether the gripper should close.
    fn command(&mut self, joints: &[f64], close_gripper: bool);

    /// The known world around the arm: what autonomous paths are checked against.
    fn world(&self) -> &World;

    /// Stops commanding the arm while it is emergency-stopped, for an arm whose own
    /// controller must then be left alone (a real robot's, which holds its last target);
    /// `false` for one held by commanding it where it is, as the simulator is.
    fn halt(&mut self) -> bool {
        false
    }
}

//! The kinematic simulator, the default robot driver: the arm follows its joint targets
//! within the URDF's velocity limits, the gripper opens and closes in a set time, and the
//! shelf world counts contacts and moves the item held.

use atmas_proto::msg::{ControlMode, Gripper, WorldReport};
use nalgebra::Isometry3;

use crate::driver::{Arm, Driver, HoldSwitch, Measurement};
use crate::error::Error;
use crate::kinematics::chain::Chain;
use crate::kinematics::geometry::Solid;
use crate::kinematics::pose::pose;
use crate::sim::world::World;

/// Seconds for the gripper to go from fully open to closed.
const GRIPPER_STROKE_S: f64 = 0.4;

/// A simulated arm in a simulated world.
#[derive(Debug)]
pub struct Simulator {
    chain: Chain,
    world: World,
    q: Vec<f64>,
    target: Vec<f64>,
    opening: f64,
    close: bool,
    bodies: Vec<(usize, Solid)>,
    hold: HoldSwitch,
}

impl Simulator {
    /// The arm of `chain` at joints `q` in `world`.
    pub fn new(chain: Chain, q: Vec<f64>, world: World) -> Result<Self, Error> {
        chain.forward(&q)?;
        Ok(Self {
            target: q.clone(),
            chain,
            world,
            q,
            opening: 1.0,
            close: false,
            bodies: Vec::new(),
            hold: HoldSwitch::default(),
        })
    }

    /// The arm's collision bodies now, base frame, with their link indices.
    pub fn bodies(&self) -> &[(usize, Solid)] {
        &self.bodies
    }

    fn tcp(&self) -> Isometry3<f64> {
        self.chain.forward_unchecked(&self.q)
    }
}

impl Driver for Simulator {
    fn mode(&self) -> ControlMode {
        ControlMode::Idle
    }

    fn step(&mut self, dt: f64) -> Measurement {
        let dt = if self.hold.held() { 0.0 } else { dt };
        for ((q, &target), joint) in self.q.iter_mut().zip(&self.target).zip(self.chain.joints()) {
            let reach = joint.velocity() * dt;
            *q += (target - *q).clamp(-reach, reach);
        }
        let stroke = dt / GRIPPER_STROKE_S;
        self.opening = if self.close {
            (self.opening - stroke).max(0.0)
        } else {
            (self.opening + stroke).min(1.0)
        };
        let tcp = self.tcp();
        // The fingers take the item once they have closed on it, and let go as they open.
        if self.close && self.opening == 0.0 && self.world.holding().is_none() {
            self.world.grasp(&tcp);
        } else if !self.close
            && self.opening > 0.5
            && let Some((goal, state)) = self.world.release()
        {
            tracing::info!(goal, ?state, "item released");
        }
        // Joints from the simulator's own state are always valid for its chain.
        if self.chain.bodies(&self.q, &mut self.bodies).is_ok() {
            for contact in self.world.step(&tcp, &self.bodies) {
                let link = self.chain.links()[contact.link].name();
                tracing::info!(link, obstacle = ?contact.obstacle, "collision");
            }
        }
        Measurement {
            joints: self.q.clone(),
            ee: pose(&tcp),
            gripper: Gripper {
                opening: self.opening,
                holding: self.world.holding(),
            },
            world: Some(WorldReport {
                collisions: self.world.collisions(),
                in_bin: self.world.in_bin(),
            }),
        }
    }

    fn arm(&mut self) -> Option<&mut dyn Arm> {
        Some(self)
    }

    fn hold_switch(&self) -> Option<HoldSwitch> {
        Some(self.hold.clone())
    }
}

impl Arm for Simulator {
    fn chain(&self) -> &Chain {
        &self.chain
    }

    fn joints(&self) -> &[f64] {
        &self.q
    }

    fn command(&mut self, joints: &[f64], close_gripper: bool) {
        // A command the chain cannot take leaves the target as it was.
        self.chain.clamp_into(joints, &mut self.target);
        self.close = close_gripper;
    }

    fn world(&self) -> &World {
        &self.world
    }
}

//! The ATMAS edge node: the robot side of the system.
//!
//! It runs the control loop over a robot [`Driver`], admits the operator's teleop commands and
//! autonomy requests only for its own robot and in sequence, publishes the robot state at the
//! control rate, and holds the robot's liveliness token. Its kinematics reads serial chains
//! from URDF ([`Chain`], with the Panda shipped as [`SHIPPED_PANDA`]) and solves inverse
//! kinematics without allocating ([`Solver`]).
//!
//! ```
//! use atmas_edge::{Controller, Replay, SHIPPED_REACH};
//! use atmas_proto::msg::ControlMode;
//!
//! let replay = Replay::from_csv(SHIPPED_REACH, true)?;
//! let mut controller = Controller::new("panda-1".into(), Box::new(replay));
//! let state = controller.tick(0.002, 0);
//! assert_eq!(state.mode, ControlMode::Replay);
//! assert_eq!(state.seq, 1);
//! # Ok::<(), atmas_proto::Error>(())
//! ```
//!
//! ```
//! use atmas_edge::{Chain, Goal, PANDA_HAND, Solver, SolverOptions};
//!
//! let panda = Chain::panda(PANDA_HAND)?;
//! let target = panda.forward(&[0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.6])?;
//! let mut solver = Solver::new(panda.clone(), SolverOptions::default());
//! let outcome = solver.solve(&target, Goal::Pose, &panda.mid_range())?;
//! assert!(outcome.is_solved());
//! let reached = panda.forward(solver.joints())?;
//! assert!((reached.translation.vector - target.translation.vector).norm() <= 1e-5);
//! # Ok::<(), atmas_edge::Error>(())
//! ```

mod camera;
mod chain;
mod config;
mod controller;
mod driver;
mod error;
mod executor;
mod geometry;
mod ik;
mod node;
mod render;
mod replay;
mod servo;
mod sim;
mod teleop;
mod world;

pub use camera::{Camera, SimCamera, View};
pub use chain::{Chain, ChainJoint, ChainLink, JointKind, PANDA_BASE, PANDA_HAND, SHIPPED_PANDA};
pub use config::{CameraConfig, DriverConfig, EdgeConfig};
pub use controller::{
    CheckedPick, ControlConfig, ControlCounts, Controller, GateCounts, PickCheck, Refused,
};
pub use driver::{Arm, Driver, Measurement};
pub use error::Error;
pub use executor::{Pick, PickConfig, Waypoint, grasp_orientation};
pub use geometry::{Aabb, Shape, Solid};
pub use ik::{Goal, Outcome, Residual, Solver, SolverOptions, Tolerance};
pub use node::run;
pub use replay::{Replay, SHIPPED_REACH};
pub use servo::{Servo, ServoOptions, Tracking};
pub use sim::Simulator;
pub use teleop::{Teleop, TeleopConfig};
pub use world::{Contact, Item, ItemState, Obstacle, World, default_camera};

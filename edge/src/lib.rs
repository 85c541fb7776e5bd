//! The ATMAS edge node: the robot side of the system.
//!
//! It runs the control loop over a robot [`Driver`], admits the operator's teleop commands and
//! autonomy requests only for its own robot and in sequence, publishes the robot state at the
//! control rate, and holds the robot's liveliness token.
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

mod chain;
mod config;
mod controller;
mod driver;
mod error;
mod ik;
mod node;
mod replay;

pub use chain::{Chain, ChainJoint, JointKind, PANDA_BASE, PANDA_HAND, SHIPPED_PANDA};
pub use config::{DriverConfig, EdgeConfig};
pub use controller::{Controller, GateCounts, Refused};
pub use driver::{Driver, Measurement};
pub use error::Error;
pub use ik::{Goal, Outcome, Residual, Solver, SolverOptions, Tolerance};
pub use node::run;
pub use replay::{Replay, SHIPPED_REACH};

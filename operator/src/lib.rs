//! The ATMAS operator node: the operator's side of the system.
//!
//! It keeps the latest state of every robot of its site and turns an input device into teleop
//! commands for the robot it drives. Its first input device is a scripted hand.
//!
//! The AR markers of the assistive modes are drawn here, on the operator's side, into the
//! frames the edge sends ([`markers`]): the edge then streams one set of frames to every
//! viewer, and what an operator sees follows the plan and prediction that operator received.
//!
//! ```
//! use atmas_operator::{HandScript, SHIPPED_HAND};
//!
//! let script = HandScript::from_csv(SHIPPED_HAND)?;
//! assert!(script.samples().iter().any(|s| s.clutch));
//! # Ok::<(), atmas_proto::Error>(())
//! ```

mod config;
mod error;
pub mod markers;
mod node;
mod script;

pub use config::{InputConfig, OperatorConfig};
pub use error::Error;
pub use markers::{Image, Marker, MarkerStyle, Overlay};
pub use node::run;
pub use script::{HandSample, HandScript, SHIPPED_HAND};

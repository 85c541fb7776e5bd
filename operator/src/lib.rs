//! The ATMAS operator node: the operator's side of the system.
//!
//! It keeps the latest state of every robot of its site and turns an input device into teleop
//! commands for the robot it drives. Its first input device is a scripted hand.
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
mod node;
mod script;

pub use config::{InputConfig, OperatorConfig};
pub use error::Error;
pub use node::run;
pub use script::{HandSample, HandScript, SHIPPED_HAND};

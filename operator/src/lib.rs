//! The ATMAS operator node: the operator's side of the system.
//!
//! It watches the robot it drives (state, the cloud's inference and plan, the scene and the
//! stereo camera), draws the AR markers into the camera frames ([`markers`]), serves the
//! operator console (a web page with the composited view, the goal probabilities, the
//! autonomy switch and the e-stop), and drives the robot from one input device: a person at
//! the console, a scripted hand, or the simulated participant running study trials.
//!
//! The markers are drawn here, on the operator's side, into the frames the edge sends: the
//! edge streams one set of frames to every viewer, and what an operator sees follows the plan
//! and prediction that operator received.
//!
//! While the robot picks on its own the markers show the path the edge says it executes, not
//! the cloud's plan, which is guidance for a hand. And while an operator is there (a script or
//! the simulated participant running, or a person whose console page holds control and is
//! alive) the node tells the edge so ten times a second: an autonomous pick whose supervising
//! station falls silent is held.
//!
//! ```
//! use atmas_operator::{HandScript, SHIPPED_HAND};
//!
//! let script = HandScript::from_csv(SHIPPED_HAND)?;
//! assert!(script.samples().iter().any(|s| s.clutch));
//! # Ok::<(), atmas_proto::Error>(())
//! ```

mod command;
mod config;
mod console;
mod error;
pub mod markers;
mod node;
pub mod participant;
pub mod remote;
mod script;
mod seen;
mod snapshot;
mod study;
mod tracker;

pub use command::HEARTBEAT_PERIOD;
pub use config::{ConsoleConfig, InputConfig, OperatorConfig};
pub use console::access::{BadToken, ConsoleToken};
pub use error::Error;
pub use markers::{Image, Marker, MarkerStyle, Overlay};
pub use node::run;
pub use participant::{HumanModel, Participant};
pub use script::{HandSample, HandScript, SHIPPED_HAND};
pub use snapshot::{Snapshot, SnapshotOptions, snapshot};
pub use study::{Planned, SessionConfig, StudyConfig};
pub use tracker::TrackerConfig;

//! The ATMAS cloud node: the server side of the system.
//!
//! It serves every robot of a site: each robot is registered from its state stream and its
//! liveliness token, and freed when the token goes. The registry answers queries on
//! `atmas/<site>/registry`.
//!
//! ```
//! use atmas_cloud::Registry;
//!
//! let mut registry = Registry::default();
//! registry.joined("panda-1");
//! assert_eq!(registry.len(), 1);
//! registry.left("panda-1");
//! assert!(registry.is_empty());
//! ```

pub mod cli;
pub mod client;
mod config;
pub mod dmp;
mod error;
pub mod inference;
mod intake;
pub mod intent;
pub mod library;
mod node;
mod presence;
mod quota;
pub mod reach;
mod registry;
mod service;
pub mod store;
pub mod trial;

pub use config::{CloudConfig, DmpConfig};
pub use error::Error;
pub use node::run;
pub use registry::{Registry, Robot};

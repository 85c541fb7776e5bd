//! What the integration tests and the benchmarks share: peers on loopback, message fixtures,
//! temporary directories and `atmas` child processes stopped the way a user stops them.

mod error;
mod freeze;
mod port;
mod process;
mod scene;
mod session;
mod state;

pub use error::Error;
pub use freeze::FrozenThread;
pub use port::free_port;
pub use process::{Process, Signal};
pub use scene::shelf_scene;

pub use session::session_pair;
pub use state::{StateBuilder, robot_state, trial_result};

/// A fresh temporary directory, removed when the guard drops.
pub fn temp_dir() -> Result<tempfile::TempDir, Error> {
    tempfile::Builder::new()
        .prefix("atmas-")
        .tempdir()
        .map_err(Error::TempDir)
}

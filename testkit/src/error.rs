//! The test kit's failures that a benchmark reports rather than panics on.

/// A set-up step that failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// No loopback port could be reserved.
    #[error("reserving a loopback port: {0}")]
    Port(#[source] std::io::Error),
    /// A Zenoh session did not open.
    #[error("opening a loopback session: {0}")]
    Session(#[source] atmas_proto::Error),
    /// No temporary directory could be made.
    #[error("creating a temporary directory: {0}")]
    TempDir(#[source] std::io::Error),
}

use std::path::PathBuf;

/// What can stop the edge node.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A protocol or bus operation failed.
    #[error(transparent)]
    Proto(#[from] atmas_proto::Error),
    /// The configuration is unusable.
    #[error("edge config `{field}`: {reason}")]
    Config {
        /// The offending setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// A trajectory file could not be read.
    #[error("trajectory {path}: {source}")]
    Trajectory {
        /// The file.
        path: PathBuf,
        /// What was wrong with it.
        source: atmas_proto::Error,
    },
    /// A file could not be opened.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

use std::path::PathBuf;

/// What can stop the operator node.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A protocol or bus operation failed.
    #[error(transparent)]
    Proto(#[from] atmas_proto::Error),
    /// The configuration is unusable.
    #[error("operator config `{field}`: {reason}")]
    Config {
        /// The offending setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// A hand script file could not be read.
    #[error("hand script {path}: {source}")]
    Script {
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

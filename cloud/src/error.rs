/// What can stop the cloud node.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A protocol or bus operation failed.
    #[error(transparent)]
    Proto(#[from] atmas_proto::Error),
    /// The configuration is unusable.
    #[error("cloud config `{field}`: {reason}")]
    Config {
        /// The offending setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

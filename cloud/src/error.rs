/// What can stop the cloud node.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A protocol or bus operation failed.
    #[error(transparent)]
    Proto(#[from] atmas_proto::Error),
    /// A demonstration cannot be learned from.
    #[error("demonstration {id}: {reason}")]
    Demo {
        /// Its id.
        id: String,
        /// Why.
        reason: String,
    },
    /// There is nothing to learn from.
    #[error("no demonstrations to learn from")]
    NoDemos,
    /// A motion library is unusable.
    #[error("motion library: {0}")]
    Library(String),
    /// DMP settings or parameters are unusable.
    #[error("DMP: {0}")]
    DmpSettings(String),
    /// The configuration is unusable.
    #[error("cloud config `{field}`: {reason}")]
    Config {
        /// The offending setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

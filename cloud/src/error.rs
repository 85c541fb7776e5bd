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
    /// The store failed.
    #[error("store: {0}")]
    Store(String),
    /// A demonstration with this id is already stored.
    #[error("demonstration id {0:?} is already stored")]
    DuplicateDemo(String),
    /// No library version with this number is stored.
    #[error("no library version {0}")]
    NoSuchVersion(u64),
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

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
    /// A demonstration refused before it reached the store; the reason names it.
    #[error("{0}")]
    Refused(String),
    /// Too much is waiting; the sender may try again later.
    #[error("busy: {0}")]
    Busy(String),
    /// The sender used up its quota.
    #[error("quota: sender {sender:?} {limit}")]
    Quota {
        /// Who sent the demonstration, as its key names them.
        sender: String,
        /// Which limit, and what it is.
        limit: String,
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
    /// A demonstration with this id and content was stored before receipts were kept, so its
    /// retry cannot be answered with the original receipt.
    #[error("demonstration id {0:?} is already stored, from before receipts were kept")]
    ReceiptUnknown(String),
    /// Learning was superseded by a rollback made while it ran; nothing was stored.
    #[error("learned version {version} superseded by a rollback made while learning")]
    Superseded {
        /// The version it would have been.
        version: u64,
    },
    /// No library version with this number is stored.
    #[error("no library version {0}")]
    NoSuchVersion(u64),
    /// A motion library is unusable.
    #[error("motion library: {0}")]
    Library(String),
    /// DMP settings or parameters are unusable.
    #[error("DMP: {0}")]
    DmpSettings(String),
    /// No cloud answered a library call.
    #[error("no cloud answered on {key} within {within:?}; is `atmas cloud` running?")]
    Unreachable {
        /// The service's key.
        key: String,
        /// How long the call kept trying.
        within: std::time::Duration,
    },
    /// The configuration is unusable.
    #[error("cloud config `{field}`: {reason}")]
    Config {
        /// The offending setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

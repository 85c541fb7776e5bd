//! Why a site's deployment was not made, or a config file not read or its nodes not run.

use std::path::PathBuf;

/// A site spec that cannot be deployed, a deployment that could not be written, a node config
/// file that could not be read, or one of its nodes that failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A site, robot or station name that cannot be part of a key.
    #[error("{flag}: {source}")]
    Name {
        /// The option that named it.
        flag: &'static str,
        /// Why the name is refused.
        #[source]
        source: atmas_proto::Error,
    },
    /// A station that drives a robot the site does not have.
    #[error("--stations: {station} drives {robot}, which is not in --robots")]
    UnknownRobot {
        /// The station.
        station: String,
        /// The robot it names.
        robot: String,
    },
    /// Two machines whose directories (and certificates) would have one name.
    #[error("two machines would be named {0}")]
    DuplicateMachine(String),
    /// No address to reach the cloud at.
    #[error("--cloud-address: at least one")]
    NoCloudAddress,
    /// An address for a certificate that is neither an IP address nor a DNS name.
    #[error("{flag} {address}: {source}")]
    Address {
        /// The flag that gave it.
        flag: &'static str,
        /// The address.
        address: String,
        /// Why it is refused.
        #[source]
        source: rcgen::Error,
    },
    /// A robot's ROS 2 router that cannot be reached safely, or is no robot's.
    #[error("--ros2-connect {endpoint}: {reason}")]
    Ros2Connect {
        /// What was given.
        endpoint: String,
        /// Why it is refused.
        reason: String,
    },
    /// The output directory exists: keys are never overwritten.
    #[error("{} exists; refusing to overwrite keys", .0.display())]
    Exists(PathBuf),
    /// Making a key or a certificate failed.
    #[error("{what}: {source}")]
    Certificate {
        /// What was being made.
        what: String,
        /// The cause.
        #[source]
        source: rcgen::Error,
    },
    /// A machine the site does not have.
    #[error("{machine} is none of the site's machines: {}", .known.join(", "))]
    UnknownMachine {
        /// The machine named.
        machine: String,
        /// The site's machines, by directory.
        known: Vec<String>,
    },
    /// A machine whose certificate was revoked, named for a new one: access control goes by
    /// the certificate's name, so the revoked certificate would be let in again with it.
    #[error(
        "{0} was revoked: its name stays refused (the revoked certificate carries it too); \
         give the machine a new name"
    )]
    Revoked(String),
    /// A server's certificate, which access control cannot revoke.
    #[error(
        "{0} cannot be revoked: its clients check its certificate against the site's CA \
         alone; replacing it takes a new CA (`atmas deploy certs` for a new site directory)"
    )]
    NotRevocable(String),
    /// A site directory's `site.toml` that is not one.
    #[error("parsing {path}: {reason}")]
    SiteFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A certificate that cannot be read.
    #[error("{path}: {reason}")]
    BadCertificate {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A node config file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A node config file is not a valid config.
    #[error("parsing {path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        reason: String,
    },
    /// A directory or file could not be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A node run from a config file failed.
    #[error("{node} node")]
    Node {
        /// Which node: `cloud`, `edge` or `operator`.
        node: &'static str,
        /// Its error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl Error {
    /// Node `node` failed with `source`.
    pub(crate) fn node(
        node: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Node {
            node,
            source: Box::new(source),
        }
    }
}

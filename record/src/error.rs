//! What recording and playback fail on.

use std::path::PathBuf;
use std::time::Duration;

/// A recording or a playback that could not go on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The site's keys, a session or a query of the bus.
    #[error(transparent)]
    Bus(#[from] atmas_proto::Error),
    /// The recorder's subscription to the site was refused.
    #[error("subscribing to the site: {0}")]
    Subscribe(#[source] zenoh::Error),
    /// The MCAP file could not be created.
    #[error("creating {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Writing the MCAP file failed.
    #[error("writing the MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The MCAP file's last bytes did not reach the disk.
    #[error("writing the MCAP file: {0}")]
    Flush(#[source] std::io::Error),
    /// The Foxglove live view could not listen.
    #[error("starting the Foxglove server on 127.0.0.1:{port}: {source}")]
    Live {
        /// The port asked for.
        port: u16,
        /// The cause.
        #[source]
        source: foxglove::FoxgloveError,
    },
    /// The live view's loopback port could not be listened on.
    #[error("listening on 127.0.0.1:{port} for the Foxglove live view: {source}")]
    Listen {
        /// The port asked for.
        port: u16,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A live view channel could not be made.
    #[error("Foxglove channel {topic}: {source}")]
    Channel {
        /// The channel's topic.
        topic: String,
        /// The cause.
        #[source]
        source: foxglove::FoxgloveError,
    },
    /// The recorder's writing task panicked or was cancelled.
    #[error("the recorder's task: {0}")]
    Task(#[from] tokio::task::JoinError),
    /// A recording could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A recording is not MCAP, or has a broken record.
    #[error("{path} is not a readable MCAP file: {source}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: mcap::McapError,
    },
    /// A recording without the raw channels that playback puts back on the bus.
    #[error("{} has no raw ({}) channels to play", .0.display(), crate::RAW_ENCODING)]
    NoRawChannels(PathBuf),
    /// A playback speed that is not a positive number.
    #[error("playback speed {0} is not a positive number")]
    Speed(f64),
    /// Nobody reached to ask whether the recording's robots are live.
    #[error(
        "reached no Zenoh router or peer within {within:?}, so whether a robot of site {sites} \
         is live is unknown; check the config's [zenoh] table, or pass --force to play anyway"
    )]
    Unreachable {
        /// How long the session waited.
        within: Duration,
        /// The recording's sites.
        sites: String,
    },
    /// The site's registry did not answer, so whether its robots are live is unknown.
    #[error(
        "the registry of site {site} did not answer ({source}), so whether its robots are live \
         is unknown; start its cloud, or pass --force to play anyway"
    )]
    NoRegistry {
        /// The site asked.
        site: String,
        /// Why no answer came.
        #[source]
        source: atmas_proto::Error,
    },
    /// Robots of the recording's site are live and would hear it.
    #[error(
        "refusing to play: live robot(s) {0} would hear the recording on their own keys; stop \
         their edges, or pass --force to play anyway"
    )]
    LiveRobots(String),
    /// The liveliness query failed.
    #[error("asking who is live on {key}: {source}")]
    Liveliness {
        /// The key.
        key: String,
        /// The cause.
        #[source]
        source: zenoh::Error,
    },
    /// A playback publisher could not be declared.
    #[error("declaring {key}: {source}")]
    Declare {
        /// The key.
        key: String,
        /// The cause.
        #[source]
        source: zenoh::Error,
    },
    /// A played sample could not be published.
    #[error("publishing on {key}: {source}")]
    Publish {
        /// The key.
        key: String,
        /// The cause.
        #[source]
        source: zenoh::Error,
    },
}

//! Why a benchmark could not run to its figures.

/// A benchmark that stopped before its figures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An argument out of its range.
    #[error("{0}")]
    Argument(&'static str),
    /// Sessions, ports or a temporary directory could not be set up.
    #[error(transparent)]
    Kit(#[from] atmas_testkit::Error),
    /// A key, a declaration or a message of the bus.
    #[error(transparent)]
    Bus(#[from] atmas_proto::Error),
    /// Raw Zenoh, where a benchmark uses it beside the bus.
    #[error("zenoh: {0}")]
    Zenoh(#[from] zenoh::Error),
    /// The edge node under measurement failed.
    #[error(transparent)]
    Edge(#[from] atmas_edge::Error),
    /// The ROS 2 side failed.
    #[error("ROS 2: {0}")]
    Ros2(#[from] atmas_ros2::Error),
    /// The cloud node under measurement failed.
    #[error(transparent)]
    Cloud(#[from] atmas_cloud::Error),
    /// The operator node under measurement failed.
    #[error(transparent)]
    Operator(#[from] atmas_operator::Error),
    /// The other end never showed up.
    #[error("{0} never matched")]
    NeverMatched(&'static str),
    /// The cloud did not register every simulated robot in time.
    #[error("the cloud never registered {0} robots")]
    NotRegistered(usize),
    /// A stream the benchmark reads ended early.
    #[error("{0} stopped")]
    Stopped(&'static str),
    /// The node measured sent no health report to read its figures from.
    #[error("the {0} sent no health report")]
    NoReport(&'static str),
    /// A file, directory or program of the benchmark.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A task of the benchmark panicked.
    #[error("the {0} task: {1}")]
    Task(&'static str, #[source] tokio::task::JoinError),
}

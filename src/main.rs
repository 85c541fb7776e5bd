//! `atmas`: runs the ATMAS nodes, alone or all together, and its benchmarks.

mod deploy;
mod kinematics;
mod log;
mod play;
mod record;
mod snapshot;
mod up;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::msg::NodeKind;
use clap::{Parser, Subcommand};

use atmas_deploy::ConfigFile;

/// How long a node waits for Zenoh to close before it exits anyway.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Debug, Parser)]
#[command(name = "atmas", version, about = "ATMAS assistive teleoperation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the edge node (robot side).
    Edge(NodeArgs),
    /// Run the operator node.
    Operator(OperatorArgs),
    /// Run the cloud node (motion library and inference).
    Cloud(NodeArgs),
    /// Run the whole system in one process: cloud, edge (the simulator, or the driver its
    /// config names), operator with its console, and the simulated participant running trials.
    Up(up::UpArgs),
    /// The motion library: import, export, versions, rollback; learn and roll out offline.
    Motion {
        #[command(subcommand)]
        what: atmas_cloud::cli::Motion,
    },
    /// Goal prediction, offline.
    Intent {
        #[command(subcommand)]
        what: atmas_cloud::cli::Intent,
    },
    /// Forward kinematics: the tip pose of a serial chain at given joint positions.
    Fk(kinematics::Fk),
    /// Inverse kinematics.
    Ik {
        #[command(subcommand)]
        what: kinematics::Ik,
    },
    /// Record a running system's bus to MCAP (raw and Foxglove channels), or serve it live
    /// to Foxglove.
    Record(record::RecordArgs),
    /// Put a recording's raw messages back on the bus, byte for byte, at their recorded pace;
    /// its commands only with `--include-commands`, onto a site with a live robot only with
    /// `--force`.
    Play(play::PlayArgs),
    /// Write the operator's composited view now as a PNG (the paper's Fig. 3).
    Snapshot(snapshot::SnapshotArgs),
    /// User studies: simulated participants, and the paper's analysis of any study.
    Study {
        #[command(subcommand)]
        what: atmas_study::cli::Study,
    },
    /// Set up a deployment across machines: certificates and configs.
    Deploy {
        #[command(subcommand)]
        what: deploy::Deploy,
    },
    /// A ROS 2 robot's side before there is one: a fake ros2_control robot, a router as
    /// rmw_zenohd runs it.
    Ros2 {
        #[command(subcommand)]
        what: atmas_ros2::tool::Tool,
    },
    /// E-stop a site's robot from any machine with a station's config, and print the stop's
    /// id once the robot's state shows it.
    Stop(StopArgs),
    /// Clear the robot's e-stop `--stop ID` (as `atmas stop` or the console shows it); taken
    /// from the station in control, or from any station while none is.
    Clear(ClearArgs),
    /// Measure the system.
    Bench {
        #[command(subcommand)]
        what: atmas_bench::Bench,
    },
}

#[derive(Debug, clap::Args)]
struct NodeArgs {
    /// TOML config file (`[zenoh]`, `[edge]`, `[cloud]`, `[operator]` tables); defaults
    /// without one.
    #[arg(long, short)]
    config: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
struct OperatorArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Print the console's address with a watch token too: it shows the view and the status
    /// and drives nothing.
    #[arg(long)]
    watch_token: bool,
}

#[derive(Debug, clap::Args)]
struct StopArgs {
    /// A station's TOML config (its `[zenoh]` and `[operator]` tables).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// The robot, if not the station's own.
    #[arg(long)]
    robot: Option<String>,
}

#[derive(Debug, clap::Args)]
struct ClearArgs {
    #[command(flatten)]
    station: StopArgs,
    /// The id of the stop cleared.
    #[arg(long)]
    stop: u64,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let (stderr, _flush) = log::Stderr::start().context("starting the log writer")?;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(stderr)
        .init();
    match Cli::parse().command {
        Command::Edge(args) => run_node(NodeKind::Edge, args).await,
        Command::Operator(args) => {
            let watch = args.watch_token;
            run_node_with(NodeKind::Operator, args.node, |file| {
                file.operator.console.print_watch_url = watch;
            })
            .await
        }
        Command::Cloud(args) => run_node(NodeKind::Cloud, args).await,
        Command::Up(args) => up::run(args).await,
        Command::Motion { what } => Ok(atmas_cloud::cli::motion(what, cloud_at).await?),
        Command::Intent { what } => Ok(atmas_cloud::cli::intent(what)?),
        Command::Bench { what } => Ok(atmas_bench::run(what).await?),
        Command::Ros2 { what } => Ok(atmas_ros2::tool::run(what, stop_signal()).await?),
        Command::Deploy { what } => deploy::run(what),
        Command::Snapshot(args) => snapshot::run(args).await,
        Command::Study { what } => Ok(atmas_study::cli::run(what, stop_signal()).await?),
        Command::Record(args) => record::run(args).await,
        Command::Play(args) => play::run(args).await,
        Command::Stop(args) => station_request(&args, None).await,
        Command::Clear(args) => station_request(&args.station, Some(args.stop)).await,
        Command::Fk(args) => kinematics::fk(args),
        Command::Ik { what } => kinematics::ik(what),
    }
}

/// Where the running cloud is for `atmas motion`: as the config file says, joined without
/// hosting.
fn cloud_at(config: Option<&Path>) -> Result<atmas_cloud::cli::Remote, atmas_deploy::Error> {
    let file = ConfigFile::load(config)?;
    Ok(atmas_cloud::cli::Remote {
        zenoh: file.joining(NodeKind::Cloud),
        site: file.cloud.site,
        task: file.cloud.task,
        sender: file.operator.id,
    })
}

async fn run_node(kind: NodeKind, args: NodeArgs) -> anyhow::Result<()> {
    run_node_with(kind, args, |_| {}).await
}

/// Runs node `kind` from its config, as `adjust` changes it first.
async fn run_node_with(
    kind: NodeKind,
    args: NodeArgs,
    adjust: impl FnOnce(&mut ConfigFile),
) -> anyhow::Result<()> {
    let mut file = ConfigFile::load(args.config.as_deref())?;
    adjust(&mut file);
    let session = bus::open(&file.zenoh(kind))
        .await
        .context("opening the zenoh session")?;
    // A client says when its router goes and comes back: how long a site was cut off and
    // how long it took to find the router again are read off every machine's log.
    tokio::spawn(bus::log_router_link(session.clone()));
    let stop = stop_signal();
    let result = match kind {
        NodeKind::Edge => atmas_edge::run(session.clone(), file.edge, stop)
            .await
            .map_err(anyhow::Error::from),
        NodeKind::Operator => atmas_operator::run(session.clone(), file.operator, stop)
            .await
            .map_err(anyhow::Error::from),
        NodeKind::Cloud => atmas_cloud::run(session.clone(), file.cloud, stop)
            .await
            .map_err(anyhow::Error::from),
    };
    bus::close(&session, CLOSE_TIMEOUT).await;
    result
}

/// `atmas stop` (no `clear`) or `atmas clear`, from the station `args` configures.
async fn station_request(args: &StopArgs, clear: Option<u64>) -> anyhow::Result<()> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.joining(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let robot = args.robot.as_deref();
    let config = &file.operator;
    let done = match clear {
        None => atmas_operator::remote::stop(&session, config, robot)
            .await
            .map(|id| println!("stopped: stop {id}")),
        Some(id) => atmas_operator::remote::clear(&session, config, robot, id)
            .await
            .map(|()| println!("cleared: stop {id}")),
    };
    bus::close(&session, CLOSE_TIMEOUT).await;
    Ok(done?)
}

/// Resolves on Ctrl-C (SIGINT) or SIGTERM.
async fn stop_signal() {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!("cannot watch SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        r = tokio::signal::ctrl_c() => {
            if let Err(e) = r {
                tracing::warn!("cannot watch Ctrl-C: {e}");
                std::future::pending::<()>().await;
            }
        }
        () = terminate => {}
    }
    tracing::info!("stopping");
}

//! `atmas up`: all three nodes in one process on one machine, the console served, and either
//! the simulated participant running trials or a person at the console.

use std::path::PathBuf;

use anyhow::Context;
use atmas_operator::InputConfig;
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{Method, NodeKind, TrialResult};
use tokio_util::sync::CancellationToken;

use atmas_deploy::ConfigFile;
use atmas_record::{RecordOptions, Recorder};

/// Who operates the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum OperatorKind {
    /// The simulated participant, running study trials.
    Simulated,
    /// A person at the console.
    Console,
}

#[derive(Debug, clap::Args)]
pub(crate) struct UpArgs {
    /// TOML config file (`[zenoh]`, `[edge]`, `[cloud]`, `[operator]` tables); defaults
    /// without one.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Who operates the robot.
    #[arg(long, value_enum, default_value = "simulated")]
    operator: OperatorKind,
    /// The method: for a simulated participant, every trial's (default: the three
    /// interleaved, five of each per fifteen trials); for a person, the session's (default va).
    #[arg(long)]
    method: Option<Method>,
    /// Stop after this many trials (headless: 15 by default).
    #[arg(long)]
    trials: Option<u32>,
    /// Seed of the trial schedule and the simulated participant.
    #[arg(long)]
    seed: Option<u64>,
    /// No console and no camera: run the trials, print one JSON line per trial, exit.
    #[arg(long)]
    headless: bool,
    /// Record the site's bus to this MCAP file (raw and Foxglove channels).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Serve the Foxglove channels live on this loopback port (0: any free port).
    #[arg(long, value_name = "PORT")]
    foxglove: Option<u16>,
    /// A web origin (`https://host[:port]`) whose pages may open the live view, besides
    /// Foxglove's own app; repeatable.
    #[arg(long = "foxglove-origin", value_name = "ORIGIN", requires = "foxglove")]
    foxglove_origins: Vec<String>,
    /// Print the console's address with a watch token too: it shows the view and the status
    /// and drives nothing.
    #[arg(long)]
    watch_token: bool,
}

pub(crate) async fn run(args: UpArgs) -> anyhow::Result<()> {
    let mut file = ConfigFile::load(args.config.as_deref())?;
    let wanted = apply(&args, &mut file)?;
    if file.operator.console.enabled {
        // The token is made here, not in the node, so that this line can carry it.
        let console = &mut file.operator.console;
        let token = console.resolve_token()?;
        println!(
            "console: {}  (open it in a browser)",
            console.listen_url(&token)?
        );
        console.token = Some(token);
        if args.watch_token {
            let watch = console.resolve_watch_token()?;
            println!("watch: {}  (watches only)", console.listen_url(&watch)?);
            console.watch_token = Some(watch);
        }
    }
    let site = file.edge.site.clone();
    // One session serves all three nodes: Zenoh delivers a session's own publications to its own
    // subscribers, and other machines can still join on the cloud's endpoint.
    let session = bus::open(&file.zenoh(NodeKind::Cloud))
        .await
        .context("opening the zenoh session")?;
    // Started before the nodes, so that the recording holds the first scene and states.
    let recording = RecordOptions {
        out: args.record.clone(),
        foxglove: args.foxglove,
        foxglove_origins: args.foxglove_origins.clone(),
    };
    let recorder = Recorder::start_if(&session, &site, &recording).await?;
    if let Some(port) = recorder.as_ref().and_then(Recorder::foxglove_port) {
        println!("foxglove live view: ws://127.0.0.1:{port}");
    }
    let stop = CancellationToken::new();
    let mut nodes = file.spawn_nodes(&session, &stop);
    let keys = Keys::new(&site)?;
    let results = Subscription::declare(&session, keys.every_trial_port(), 256).await?;
    let monitor = async {
        if args.headless {
            stop.cancelled().await;
            return Ok(());
        }
        atmas_record::monitor::print_lines(&session, &keys, stop.cancelled()).await
    };
    let mut failure = None;
    tokio::select! {
        () = crate::stop_signal() => {}
        r = monitor => if let Err(e) = r { failure = Some(e.into()) },
        r = print_trials(results, wanted) => if let Err(e) = r { failure = Some(e) },
        Some(r) = nodes.join_next() => failure = flatten(r).err(),
    }
    stop.cancel();
    while let Some(r) = nodes.join_next().await {
        if let Err(e) = flatten(r) {
            failure.get_or_insert(e);
        }
    }
    if let Some(recorder) = recorder
        && let Err(e) = recorder.finish().await
    {
        failure.get_or_insert(e.into());
    }
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    failure.map_or(Ok(()), Err)
}

/// Applies the command line to the config: who operates, the method, trials and seed, and
/// headless. Returns how many trials to run before stopping, if that many.
fn apply(args: &UpArgs, file: &mut ConfigFile) -> anyhow::Result<Option<u32>> {
    let trials = match (args.trials, args.headless) {
        (Some(n), _) => Some(n),
        (None, true) => Some(15),
        (None, false) => None,
    };
    match args.operator {
        OperatorKind::Simulated => {
            let mut study = match &file.operator.input {
                InputConfig::Participant(study) => study.clone(),
                _ => atmas_operator::StudyConfig::default(),
            };
            if let Some(m) = args.method {
                study.methods = vec![m];
            }
            if let Some(seed) = args.seed {
                study.seed = seed;
            }
            study.trials = trials.or(study.trials);
            file.operator.input = InputConfig::Participant(study);
        }
        OperatorKind::Console => {
            anyhow::ensure!(!args.headless, "a person at the console needs the console");
            file.operator.input = InputConfig::Console;
            if let Some(m) = args.method {
                file.operator.method = m;
            }
        }
    }
    if args.headless {
        file.operator.console.enabled = false;
        file.edge.camera.enabled = false;
    }
    if file.cloud.site != file.edge.site || file.operator.site != file.edge.site {
        anyhow::bail!(
            "`up` runs one site, but the config names sites {:?}, {:?} and {:?}",
            file.edge.site,
            file.cloud.site,
            file.operator.site
        );
    }
    Ok(match &file.operator.input {
        InputConfig::Participant(study) => study.trials,
        _ => None,
    })
}

/// Prints each finished trial as a JSON line, until `wanted` have finished (or forever).
async fn print_trials(
    mut results: Subscription<TrialResult>,
    wanted: Option<u32>,
) -> anyhow::Result<()> {
    let mut seen = 0u32;
    while let Some(d) = results.recv().await {
        println!("{}", serde_json::to_string(&d.msg)?);
        seen += 1;
        if wanted.is_some_and(|n| seen >= n) {
            return Ok(());
        }
    }
    Ok(())
}

/// A node task's end: its error, or the task's own (a panic) as `node task`.
pub(crate) fn flatten(
    r: Result<Result<(), atmas_deploy::Error>, tokio::task::JoinError>,
) -> anyhow::Result<()> {
    Ok(r.context("node task")??)
}

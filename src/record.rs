//! `atmas record`: a running site's bus to MCAP and, if asked, live to Foxglove
//! ([`atmas_record`] does the work).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::msg::NodeKind;
use atmas_record::{RecordOptions, Recorder};

use atmas_deploy::ConfigFile;

/// `atmas record`: records a running system.
#[derive(Debug, clap::Args)]
pub(crate) struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long, required_unless_present = "foxglove")]
    out: Option<PathBuf>,
    /// TOML config file: its `[zenoh]` table (as the operator's) and `[operator] site`.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Also serve the Foxglove channels live on this loopback port (0: any free port).
    #[arg(long)]
    foxglove: Option<u16>,
    /// A web origin (`https://host[:port]`) whose pages may open the live view, besides
    /// Foxglove's own app; repeatable.
    #[arg(long = "foxglove-origin", value_name = "ORIGIN", requires = "foxglove")]
    foxglove_origins: Vec<String>,
}

/// Runs `atmas record`: one JSON line of counts a second, and the totals at the end.
pub(crate) async fn run(args: RecordArgs) -> anyhow::Result<()> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let options = RecordOptions {
        out: args.out,
        foxglove: args.foxglove,
        foxglove_origins: args.foxglove_origins,
    };
    let recorder = Recorder::start(&session, &file.operator.site, &options).await?;
    if let Some(port) = recorder.foxglove_port() {
        println!("foxglove live view: ws://127.0.0.1:{port}");
    }
    let stats = recorder.stats();
    let started = Instant::now();
    let limit = args
        .seconds
        .filter(|s| s.is_finite() && *s >= 0.0)
        .map(Duration::from_secs_f64);
    let deadline = async {
        match limit {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let progress = async {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.tick().await;
        loop {
            tick.tick().await;
            println!(
                "{}",
                serde_json::json!({ "t_s": started.elapsed().as_secs_f64(), "recorded": stats.to_json() })
            );
        }
    };
    tokio::select! {
        () = crate::stop_signal() => {}
        () = deadline => {}
        () = progress => {}
    }
    let result = recorder.finish().await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let stats = result?;
    println!(
        "{}",
        serde_json::json!({ "t_s": started.elapsed().as_secs_f64(), "done": stats.to_json() })
    );
    Ok(())
}

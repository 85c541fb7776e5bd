//! `atmas play`: a recording's raw channels put back on the bus, byte for byte, at the pace
//! they were recorded.
//!
//! Replayed into a system without the recorded edge, the cloud infers and the console shows
//! exactly what they would have from the original messages; replayed beside the live edge of
//! the same robot, both would publish on the same keys, so pick the nodes to run.
//!
//! Safe by default: the commands of a recording (teleop, autonomy, heartbeats, resets) are left
//! out, since an edge that hears them acts on them, and nothing is played onto a site where a
//! robot is live, or whose registry does not answer to say. `--include-commands` and `--force`
//! lift each.

use std::collections::HashSet;
use std::path::PathBuf;

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::msg::NodeKind;
use atmas_record::playback;

use atmas_deploy::ConfigFile;

#[derive(Debug, clap::Args)]
pub(crate) struct PlayArgs {
    /// The MCAP file written by `--record` or `atmas record`.
    file: PathBuf,
    /// TOML config file whose `[zenoh]` table says how to reach the system.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Playback speed: 2 plays twice as fast; the order never changes.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Also play the recorded commands (teleop, autonomy, heartbeat, reset), which an edge
    /// listening on their robot's keys would execute.
    #[arg(long)]
    include_commands: bool,
    /// Play even though a robot of the recording's site is live, or no router, peer or registry
    /// answered to tell.
    #[arg(long)]
    force: bool,
}

pub(crate) async fn run(args: PlayArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed {} is not a positive number",
        args.speed
    );
    let mut samples = playback::read(&args.file)?;
    let left_out = if args.include_commands {
        playback::LeftOut::default()
    } else {
        playback::leave_out_commands(&mut samples)
    };
    anyhow::ensure!(
        !samples.is_empty(),
        "{} holds only commands ({}); --include-commands plays them",
        args.file.display(),
        left_out.topic_list()
    );
    let sites = playback::sites(&samples);

    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let result = async {
        if !args.force {
            playback::refuse_live_sites(&session, sites.values()).await?;
        }
        if left_out.messages > 0 {
            println!(
                "left out {} messages on {} command keys ({}): an edge would act on them; \
                 --include-commands plays them",
                left_out.messages,
                left_out.keys.len(),
                left_out.topic_list()
            );
        }
        playback::play(&session, &samples, args.speed).await
    }
    .await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let played = result?;
    println!(
        "played {played} messages on {} keys",
        samples
            .iter()
            .map(|s| s.key.as_str())
            .collect::<HashSet<_>>()
            .len()
    );
    Ok(())
}

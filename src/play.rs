//! `atmas play`: a recording's raw channels put back on the bus, byte for byte, at the pace
//! they were recorded.
//!
//! Replayed into a system without the recorded edge, the cloud infers and the console shows
//! exactly what they would have from the original messages; replayed beside the live edge of
//! the same robot, both would publish on the same keys, so pick the nodes to run.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::msg::NodeKind;

use crate::config::ConfigFile;
use crate::record::RAW_ENCODING;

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
}

/// One raw message of the recording.
struct Sample {
    log_ns: u64,
    key: String,
    bytes: Vec<u8>,
}

pub(crate) async fn run(args: PlayArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed {} is not a positive number",
        args.speed
    );
    let bytes =
        std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let mut samples = Vec::new();
    for message in mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", args.file.display()))?
    {
        let message =
            message.with_context(|| format!("a broken record in {}", args.file.display()))?;
        if message.channel.message_encoding == RAW_ENCODING {
            samples.push(Sample {
                log_ns: message.log_time,
                key: message.channel.topic.clone(),
                bytes: message.data.into_owned(),
            });
        }
    }
    anyhow::ensure!(
        !samples.is_empty(),
        "{} has no raw ({RAW_ENCODING}) channels to play",
        args.file.display()
    );
    // Chunks are written in arrival order, but nothing in the format promises it.
    samples.sort_by_key(|s| s.log_ns);

    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let result = play(&session, &samples, args.speed).await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let played = result?;
    println!(
        "played {played} messages on {} keys",
        samples
            .iter()
            .map(|s| s.key.as_str())
            .collect::<std::collections::HashSet<_>>()
            .len()
    );
    Ok(())
}

async fn play(session: &zenoh::Session, samples: &[Sample], speed: f64) -> anyhow::Result<usize> {
    let mut publishers = HashMap::new();
    for s in samples {
        if !publishers.contains_key(&s.key) {
            let publisher = session
                .declare_publisher(s.key.clone())
                .await
                .map_err(|e| anyhow::anyhow!("declaring {}: {e}", s.key))?;
            publishers.insert(s.key.clone(), publisher);
        }
    }
    // A put before a remote subscriber's route exists is lost: wait until every key that has
    // a subscriber somewhere is matched (keys nobody listens to never will be).
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    for p in publishers.values() {
        while tokio::time::Instant::now() < deadline
            && !p.matching_status().await.is_ok_and(|m| m.matching())
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let first = samples[0].log_ns;
    let started = tokio::time::Instant::now();
    for s in samples {
        let offset = (s.log_ns - first) as f64 * 1e-9 / speed;
        tokio::time::sleep_until(started + Duration::from_secs_f64(offset)).await;
        if let Some(p) = publishers.get(&s.key) {
            p.put(s.bytes.clone())
                .await
                .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", s.key))?;
        }
    }
    Ok(samples.len())
}

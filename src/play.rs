//! `atmas play`: a recording's raw channels put back on the bus, byte for byte, at the pace
//! they were recorded.
//!
//! Replayed into a system without the recorded edge, the cloud infers and the console shows
//! exactly what they would have from the original messages; replayed beside the live edge of
//! the same robot, both would publish on the same keys, so pick the nodes to run.
//!
//! Safe by default: the commands of a recording (teleop, autonomy, heartbeats, resets) are left
//! out, since an edge that hears them acts on them, and nothing is played onto a site where a
//! robot is live. `--include-commands` and `--force` lift each.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::NodeKind;

use crate::config::ConfigFile;
use crate::record::RAW_ENCODING;

/// How long the session may take to reach a router or peer before the live-robot check: with
/// nobody reached, no token can be seen, and an empty answer would prove nothing.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the site has to answer the liveliness query.
const LIVE_TIMEOUT: Duration = Duration::from_secs(1);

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
    /// Play even though a robot of the recording's site is live, or no router or peer answered
    /// to tell.
    #[arg(long)]
    force: bool,
}

/// One raw message of the recording.
struct Sample {
    log_ns: u64,
    key: String,
    bytes: Vec<u8>,
}

/// Where every key of the scheme lives (`atmas_proto::keys` keeps its own constant private;
/// the recorder spells it out the same way).
const ROOT: &str = "atmas/";

/// The keys of the site `key` names, when it is a key of the scheme.
///
/// Played keys are the recorded ones, not rewritten for the config's site: the site a message
/// lands on is the one its key names.
fn site_of(key: &str) -> Option<Keys> {
    let site = key.strip_prefix(ROOT)?.split('/').next()?;
    Keys::new(site).ok()
}

/// The command topic `key` is, for any robot of any site.
///
/// It belongs in `atmas_proto::keys` beside `robot_of`; it lives here while proto is being
/// changed elsewhere.
fn command_topic(key: &str) -> Option<Topic> {
    let keys = site_of(key)?;
    let robot = keys.robot_of(key)?;
    Topic::COMMANDS
        .into_iter()
        .find(|&topic| keys.robot(robot, topic) == key)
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
    let left_out = if args.include_commands {
        LeftOut::default()
    } else {
        leave_out_commands(&mut samples)
    };
    anyhow::ensure!(
        !samples.is_empty(),
        "{} holds only commands ({}); --include-commands plays them",
        args.file.display(),
        left_out.topics()
    );
    // Chunks are written in arrival order, but nothing in the format promises it.
    samples.sort_by_key(|s| s.log_ns);
    let sites: BTreeMap<String, Keys> = samples
        .iter()
        .filter_map(|s| site_of(&s.key))
        .map(|keys| (keys.site().to_owned(), keys))
        .collect();

    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let result = async {
        if !args.force {
            refuse_live_sites(&session, sites.values()).await?;
        }
        if left_out.messages > 0 {
            println!(
                "left out {} messages on {} command keys ({}): an edge would act on them; \
                 --include-commands plays them",
                left_out.messages,
                left_out.keys.len(),
                left_out.topics()
            );
        }
        play(&session, &samples, args.speed).await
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

/// What [`leave_out_commands`] took out of a recording.
#[derive(Debug, Default)]
struct LeftOut {
    messages: usize,
    keys: HashSet<String>,
    /// The command topics seen, by suffix so that they list in a stable order.
    topics: BTreeSet<&'static str>,
}

impl LeftOut {
    fn topics(&self) -> String {
        self.topics.iter().copied().collect::<Vec<_>>().join(", ")
    }
}

/// Removes every sample on a command key from `samples`.
fn leave_out_commands(samples: &mut Vec<Sample>) -> LeftOut {
    let mut left_out = LeftOut::default();
    samples.retain(|s| {
        let Some(topic) = command_topic(&s.key) else {
            return true;
        };
        left_out.messages += 1;
        left_out.topics.insert(topic.suffix());
        if !left_out.keys.contains(&s.key) {
            left_out.keys.insert(s.key.clone());
        }
        false
    });
    left_out
}

/// Fails, naming them, if any robot of `sites` holds its liveliness token, or if the bus is
/// out of reach so that nobody could say.
async fn refuse_live_sites(
    session: &zenoh::Session,
    sites: impl Iterator<Item = &Keys>,
) -> anyhow::Result<()> {
    let sites: Vec<&Keys> = sites.collect();
    if sites.is_empty() {
        return Ok(());
    }
    let names = || {
        sites
            .iter()
            .map(|k| k.site())
            .collect::<Vec<_>>()
            .join(", ")
    };
    anyhow::ensure!(
        connected(session).await,
        "reached no Zenoh router or peer within {CONNECT_TIMEOUT:?}, so whether a robot of site \
         {} is live is unknown; check the config's [zenoh] table, or pass --force to play anyway",
        names()
    );
    let mut live = Vec::new();
    for keys in &sites {
        for robot in live_robots(session, keys).await? {
            live.push(format!("{robot} (site {})", keys.site()));
        }
    }
    anyhow::ensure!(
        live.is_empty(),
        "refusing to play: live robot(s) {} would hear the recording on their own keys; stop \
         their edges, or pass --force to play anyway",
        live.join(", ")
    );
    Ok(())
}

/// Whether `session` reaches a router or a peer, waiting up to [`CONNECT_TIMEOUT`] for one:
/// `connect` endpoints are dialled in the background after the session opens.
async fn connected(session: &zenoh::Session) -> bool {
    let deadline = tokio::time::Instant::now() + CONNECT_TIMEOUT;
    loop {
        let info = session.info();
        if info.routers_zid().await.next().is_some() || info.peers_zid().await.next().is_some() {
            return true;
        }
        if tokio::time::Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The robots of `keys`'s site whose edge holds its liveliness token now.
async fn live_robots(session: &zenoh::Session, keys: &Keys) -> anyhow::Result<BTreeSet<String>> {
    let key = keys.every_robot(Topic::Alive);
    let replies = session
        .liveliness()
        .get(&key)
        .timeout(LIVE_TIMEOUT)
        .await
        .map_err(|e| anyhow::anyhow!("asking who is live on {key}: {e}"))?;
    let mut robots = BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        // An error reply says nothing about a token: only tokens count.
        if let Ok(sample) = reply.result()
            && let Some(robot) = keys.robot_of(sample.key_expr().as_str())
        {
            robots.insert(robot.to_owned());
        }
    }
    Ok(robots)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_are_told_by_their_key_in_any_site() {
        let keys = Keys::new("lab").expect("valid site");
        for topic in Topic::COMMANDS {
            assert_eq!(command_topic(&keys.robot("panda-1", topic)), Some(topic));
        }
        let other = Keys::new("recorded-elsewhere").expect("valid site");
        assert_eq!(
            command_topic(&other.robot("r7", Topic::Heartbeat)),
            Some(Topic::Heartbeat)
        );
        for topic in [
            Topic::State,
            Topic::Intent,
            Topic::Plan,
            Topic::Path,
            Topic::Scene,
            Topic::CameraLeft,
            Topic::Alive,
        ] {
            assert_eq!(
                command_topic(&keys.robot("panda-1", topic)),
                None,
                "{topic:?}"
            );
        }
        for key in [
            "atmas/lab/robot/panda-1/teleop/more",
            "atmas/lab/robot//teleop",
            "atmas/lab/library/teleop",
            "elsewhere/lab/robot/panda-1/teleop",
            "atmas/*/robot/panda-1/teleop",
            "teleop",
            "",
        ] {
            assert_eq!(command_topic(key), None, "{key}");
        }
    }
}

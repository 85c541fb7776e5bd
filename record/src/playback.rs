//! Playback: a recording's raw channels read back and put on the bus, byte for byte, at the
//! pace they were recorded.
//!
//! Safe by default is the caller's to choose, with what is here: [`leave_out_commands`] takes
//! out what an edge would act on (teleop, autonomy, heartbeats, resets), and
//! [`refuse_live_sites`] fails while a robot of the recording's site is live, or while its
//! registry does not answer to say.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::Path;
use std::time::Duration;

use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{RegistryRequest, RegistrySnapshot};

use crate::Error;
use crate::recorder::RAW_ENCODING;

/// How long the session may take to reach a router or peer before the live-robot check: with
/// nobody reached, no token can be seen, and an empty answer would prove nothing.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the site has to answer the registry and liveliness queries.
const LIVE_TIMEOUT: Duration = Duration::from_secs(2);

/// One raw message of the recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    /// When the recorder logged it, ns since the Unix epoch.
    pub log_ns: u64,
    /// The key it was published on.
    pub key: String,
    /// Its wire bytes, untouched.
    pub bytes: Vec<u8>,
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

/// The command topic `key` is, for any robot and station of any site; also as recordings
/// made before commands carried their station spell it.
fn command_topic(key: &str) -> Option<Topic> {
    let keys = site_of(key)?;
    let robot = keys.robot_of(key)?;
    let station = keys.station_of(key);
    Topic::COMMANDS.into_iter().find(|&topic| match station {
        Some(station) => keys.station(robot, topic, station) == key,
        None => keys.robot(robot, topic) == key,
    })
}

/// The raw channels of the MCAP file at `path`, in log-time order.
pub fn read(path: &Path) -> Result<Vec<Sample>, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Read {
        path: path.to_owned(),
        source,
    })?;
    let broken = |source| Error::NotMcap {
        path: path.to_owned(),
        source,
    };
    let mut samples = Vec::new();
    for message in mcap::MessageStream::new(&bytes).map_err(broken)? {
        let message = message.map_err(broken)?;
        if message.channel.message_encoding == RAW_ENCODING {
            samples.push(Sample {
                log_ns: message.log_time,
                key: message.channel.topic.clone(),
                bytes: message.data.into_owned(),
            });
        }
    }
    if samples.is_empty() {
        return Err(Error::NoRawChannels(path.to_owned()));
    }
    // Chunks are written in arrival order, but nothing in the format promises it.
    samples.sort_by_key(|s| s.log_ns);
    Ok(samples)
}

/// The sites the samples' keys name, each once.
pub fn sites(samples: &[Sample]) -> BTreeMap<String, Keys> {
    samples
        .iter()
        .filter_map(|s| site_of(&s.key))
        .map(|keys| (keys.site().to_owned(), keys))
        .collect()
}

/// What [`leave_out_commands`] took out of a recording.
#[derive(Debug, Default)]
pub struct LeftOut {
    /// Samples taken out.
    pub messages: usize,
    /// The keys they were on.
    pub keys: HashSet<String>,
    /// The command topics seen, by suffix so that they list in a stable order.
    pub topics: BTreeSet<&'static str>,
}

impl LeftOut {
    /// The command topics taken out, comma-separated.
    pub fn topic_list(&self) -> String {
        self.topics.iter().copied().collect::<Vec<_>>().join(", ")
    }
}

/// Removes every sample on a command key from `samples`.
pub fn leave_out_commands(samples: &mut Vec<Sample>) -> LeftOut {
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

/// Fails, naming them, if any robot of `sites` is live, or if nobody could say: the bus is out
/// of reach, or a site's registry does not answer.
///
/// A site's registry (its cloud's) is the authority, and a query any station may make; the
/// liveliness tokens the session can see are added to it. A deployed site's access control
/// drops a wildcard liveliness query, so that alone would see no robot and play.
pub async fn refuse_live_sites(
    session: &zenoh::Session,
    sites: impl Iterator<Item = &Keys>,
) -> Result<(), Error> {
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
    if !connected(session).await {
        return Err(Error::Unreachable {
            within: CONNECT_TIMEOUT,
            sites: names(),
        });
    }
    let mut live = Vec::new();
    for keys in &sites {
        for robot in live_robots(session, keys).await? {
            live.push(format!("{robot} (site {})", keys.site()));
        }
    }
    if !live.is_empty() {
        return Err(Error::LiveRobots(live.join(", ")));
    }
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

/// The robots of `keys`'s site its registry lists or whose liveliness token this session sees.
async fn live_robots(session: &zenoh::Session, keys: &Keys) -> Result<BTreeSet<String>, Error> {
    let registry: RegistrySnapshot = atmas_proto::bus::query(
        session,
        &keys.registry_service(),
        &RegistryRequest {},
        LIVE_TIMEOUT,
    )
    .await
    .map_err(|source| Error::NoRegistry {
        site: keys.site().to_owned(),
        source,
    })?;
    let key = keys.every_robot(Topic::Alive);
    let replies = session
        .liveliness()
        .get(&key)
        .timeout(LIVE_TIMEOUT)
        .await
        .map_err(|source| Error::Liveliness { key, source })?;
    let mut robots: BTreeSet<String> = registry.robots.into_iter().map(|e| e.robot).collect();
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

/// Puts `samples` (in log-time order) on the bus at `speed` times the pace they were logged
/// at, and says how many it played.
pub async fn play(
    session: &zenoh::Session,
    samples: &[Sample],
    speed: f64,
) -> Result<usize, Error> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(Error::Speed(speed));
    }
    let Some(first) = samples.first() else {
        return Ok(0);
    };
    let mut publishers = HashMap::new();
    for s in samples {
        if !publishers.contains_key(&s.key) {
            let publisher = session
                .declare_publisher(s.key.clone())
                .await
                .map_err(|source| Error::Declare {
                    key: s.key.clone(),
                    source,
                })?;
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
    let first = first.log_ns;
    let started = tokio::time::Instant::now();
    for s in samples {
        let offset = s.log_ns.saturating_sub(first) as f64 * 1e-9 / speed;
        tokio::time::sleep_until(started + Duration::from_secs_f64(offset)).await;
        if let Some(p) = publishers.get(&s.key) {
            p.put(s.bytes.clone())
                .await
                .map_err(|source| Error::Publish {
                    key: s.key.clone(),
                    source,
                })?;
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
            assert_eq!(
                command_topic(&keys.station("panda-1", topic, "s1")),
                Some(topic)
            );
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
            "atmas/lab/robot/panda-1/teleop/s1/more",
            "atmas/lab/robot/panda-1/teleop/",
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

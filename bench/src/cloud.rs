//! `atmas bench cloud`: one cloud node serving N simulated robots at 100 Hz over loopback,
//! after the raw-Zenoh floor of the same traffic.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::keys::{Keys, Topic, port};
use atmas_proto::msg::RobotState;
use atmas_proto::wire;
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::bytes::ZBytes;

use crate::{Error, p50_p99, robot_state};

/// Robots' state rate in `bench cloud`, Hz.
const ROBOT_RATE_HZ: f64 = 100.0;
/// Groups the robots send in, spread evenly over a period: independent robots are not in step,
/// and a thousand states sent at the same instant would measure a burst no fleet produces.
const SEND_SLOTS: u64 = 10;
/// A robot is served when it receives at least this share of the updates due to it.
const SERVED_SHARE: f64 = 0.9;

/// The index of robot `r<i>` from a per-robot key or id.
fn robot_index(keys: &atmas_proto::keys::Keys, key_or_id: &str) -> Option<usize> {
    keys.robot_of(key_or_id)
        .unwrap_or(key_or_id)
        .strip_prefix('r')?
        .parse()
        .ok()
}

/// When each robot sends: robot `i` in slot `i % SEND_SLOTS`, one slot after another, every
/// slot once per period.
struct Schedule {
    tick: tokio::time::Interval,
    next: u64,
}

impl Schedule {
    fn new() -> Self {
        let slot = Duration::from_secs_f64(1.0 / ROBOT_RATE_HZ / SEND_SLOTS as f64);
        let mut tick = tokio::time::interval(slot);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        Self { tick, next: 0 }
    }

    /// Waits for the next slot; its robots, and the sequence number of their state.
    async fn next(&mut self, robots: usize) -> (impl Iterator<Item = usize>, u64) {
        self.tick.tick().await;
        let (slot, seq) = (self.next % SEND_SLOTS, self.next / SEND_SLOTS + 1);
        self.next += 1;
        ((slot as usize..robots).step_by(SEND_SLOTS as usize), seq)
    }
}

/// What the robots received over the measured span.
struct Served {
    /// Updates received by each robot.
    per_robot: Vec<u64>,
    /// Latency of each, state stamp to arrival, µs.
    latencies_us: Vec<f64>,
    seconds: f64,
    /// States the robots sent, as a share of those due: below 1 the robots, not the node
    /// serving them, fell behind.
    sent_share: f64,
    /// CPU the whole process used meanwhile, in cores, when the system tells.
    cpu_cores: Option<f64>,
}

/// CPU time this process has used, seconds, if Linux tells.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name is in parentheses and may hold spaces; the fields after it start at the
    // third, so utime and stime (the 14th and 15th) are the 12th and 13th here.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i)?.parse::<f64>().ok();
    // Linux reports them in USER_HZ ticks, 100 a second whatever the kernel's own tick.
    Some((ticks(11)? + ticks(12)?) / 100.0)
}

/// The one-minute load average, if Linux tells: other work on the machine skews the figures.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Collects updates from `next` (robot index and the stamp of the state it answers) for
/// `seconds`, after one second of warm-up; `sent` counts the states the robots send.
async fn collect(
    robots: usize,
    seconds: f64,
    sent: &AtomicU64,
    mut next: impl AsyncFnMut() -> Option<(usize, u64)>,
) -> Served {
    let wait = Duration::from_millis(50);
    let warm = Instant::now() + Duration::from_secs(1);
    while Instant::now() < warm {
        let _ = tokio::time::timeout(wait, next()).await;
    }
    let measured = Instant::now();
    let cpu_before = cpu_seconds();
    let sent_before = sent.load(Ordering::Relaxed);
    let end = measured + Duration::from_secs_f64(seconds);
    let mut per_robot = vec![0; robots];
    let mut latencies_us = Vec::new();
    while Instant::now() < end {
        if let Ok(Some((robot, stamp_ns))) = tokio::time::timeout(wait, next()).await {
            let now = atmas_proto::time::now_ns();
            latencies_us.push(now.saturating_sub(stamp_ns) as f64 / 1e3);
            if let Some(n) = per_robot.get_mut(robot) {
                *n += 1;
            }
        }
    }
    let seconds = measured.elapsed().as_secs_f64();
    let sent = sent.load(Ordering::Relaxed) - sent_before;
    Served {
        sent_share: sent as f64 / (robots as f64 * ROBOT_RATE_HZ * seconds),
        per_robot,
        latencies_us,
        seconds,
        cpu_cores: cpu_seconds()
            .zip(cpu_before)
            .map(|(after, before)| (after - before) / seconds),
    }
}

impl Served {
    /// Prints the figures of a run in which each robot is due `per_robot_hz` updates.
    fn print(self, name: &str, per_robot_hz: f64) {
        let robots = self.per_robot.len();
        let due = per_robot_hz * self.seconds;
        let served_robots = self
            .per_robot
            .iter()
            .filter(|&&n| n as f64 >= SERVED_SHARE * due)
            .count();
        let expected = robots as f64 * per_robot_hz;
        let achieved = self.latencies_us.len() as f64 / self.seconds;
        let (p50, p99) = if self.latencies_us.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            let [p50, p99] = p50_p99(self.latencies_us);
            (p50 / 1e3, p99 / 1e3)
        };
        let cpu = self
            .cpu_cores
            .map_or(String::new(), |c| format!(", process CPU {c:.2} cores"));
        println!(
            "  {name:<30} {achieved:7.0} updates/s of {expected:6.0} ({:5.1} %), \
             {served_robots:>4} of {robots} robots served, state → update p50 {p50:7.2} ms, \
             p99 {p99:7.2} ms (robots sent {:.1} % of their states{cpu})",
            100.0 * achieved / expected,
            100.0 * self.sent_share,
        );
    }
}

pub(crate) async fn run(robots: usize, seconds: f64, undeclared_floor: bool) -> Result<(), Error> {
    if robots == 0 || seconds.is_nan() || seconds <= 0.0 {
        return Err(Error::Argument("need robots and a duration"));
    }
    let window = atmas_cloud::CloudConfig::default().predictor.window as u64;
    let load = load_average().map_or(String::new(), |l| format!("; load average {l:.2}"));
    println!(
        "{robots} robots at {ROBOT_RATE_HZ} Hz, {SEND_SLOTS} send slots a period, one update \
         per {window} states; served = at least {:.0} % of its updates{load}",
        SERVED_SHARE * 100.0
    );
    raw_floor(robots, seconds, window, true).await?;
    if undeclared_floor {
        raw_floor(robots, seconds, window, false).await?;
    }
    cloud_node(robots, seconds).await
}

/// The floor: the same sessions, robots, tokens, keys and schedule with raw Zenoh, and on the
/// serving side only a reply with the state's own bytes once per `window` states, delivered the
/// way the bus delivers (a callback into a Tokio channel). With `declared`, both sides declare
/// the keys they receive on, as the cloud node does.
async fn raw_floor(robots: usize, seconds: f64, window: u64, declared: bool) -> Result<(), Error> {
    let (a, b) = atmas_testkit::session_pair().await?;
    let keys = Keys::new(&format!("floor{}", std::process::id()))?;
    let size = wire::encode(&robot_state(1))?.len();
    let (server, mut seen) = FloorServer::start(&a, &b, &keys, robots, window, declared).await?;
    let (_replies, mut reply_rx) = floor_replies(&b, &keys).await?;
    let mut tokens = Vec::with_capacity(robots);
    let mut publishers = Vec::with_capacity(robots);
    for i in 0..robots {
        let id = format!("r{i}");
        tokens.push(
            b.liveliness()
                .declare_token(keys.robot(&id, Topic::Alive))
                .await?,
        );
        publishers.push(b.declare_publisher(keys.robot(&id, Topic::State)).await?);
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    for _ in 0..robots {
        tokio::time::timeout_at(deadline.into(), seen.recv())
            .await
            .map_err(|_| Error::NeverMatched("every robot's token, at the floor"))?;
    }
    let sent = Arc::new(AtomicU64::new(0));
    let sender = tokio::spawn(send_raw(publishers, size, Arc::clone(&sent)));
    let served = collect(robots, seconds, &sent, async || reply_rx.recv().await).await;
    sender.abort();
    server.task.abort();
    drop((tokens, server));
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    let name = match declared {
        true => "raw zenoh, keys declared",
        false => "raw zenoh, keys not declared",
    };
    served.print(name, ROBOT_RATE_HZ / window as f64);
    Ok(())
}

/// The floor's serving side, on session `a`: it learns the robots from their tokens and
/// answers every `window`-th state of each with that state's bytes.
struct FloorServer {
    task: tokio::task::JoinHandle<()>,
    _presence: zenoh::pubsub::Subscriber<()>,
    _states: zenoh::pubsub::Subscriber<()>,
    _declared_keys: Vec<bus::DeclaredKey>,
}

impl FloorServer {
    /// The server, and a channel that yields once per robot token seen.
    async fn start(
        a: &Session,
        b: &Session,
        keys: &Keys,
        robots: usize,
        window: u64,
        declared: bool,
    ) -> Result<(Self, mpsc::UnboundedReceiver<()>), Error> {
        let (seen_tx, seen) = mpsc::unbounded_channel();
        let _presence = a
            .liveliness()
            .declare_subscriber(keys.every_robot(Topic::Alive))
            .history(true)
            .callback(move |_| {
                let _ = seen_tx.send(());
            })
            .await?;
        let (state_tx, mut state_rx) = mpsc::channel::<(usize, ZBytes)>(8192);
        let serving_keys = keys.clone();
        let _states = a
            .declare_subscriber(keys.every_robot(Topic::State))
            .callback(move |s| {
                if let Some(i) = robot_index(&serving_keys, s.key_expr().as_str()) {
                    let _ = state_tx.try_send((i, s.payload().clone()));
                }
            })
            .await?;
        let mut replies = Vec::with_capacity(robots);
        let mut _declared_keys = Vec::new();
        for i in 0..robots {
            let id = format!("r{i}");
            replies.push(a.declare_publisher(keys.robot(&id, Topic::Intent)).await?);
            if declared {
                _declared_keys
                    .push(bus::DeclaredKey::declare(a, keys.robot(&id, Topic::State)).await?);
                _declared_keys
                    .push(bus::DeclaredKey::declare(b, keys.robot(&id, Topic::Intent)).await?);
            }
        }
        let task = tokio::spawn(async move {
            let mut counts = vec![0u64; replies.len()];
            while let Some((i, payload)) = state_rx.recv().await {
                let (Some(n), Some(reply)) = (counts.get_mut(i), replies.get(i)) else {
                    continue;
                };
                *n += 1;
                if *n % window == 0 && reply.put(payload).await.is_err() {
                    break;
                }
            }
        });
        let server = Self {
            task,
            _presence,
            _states,
            _declared_keys,
        };
        Ok((server, seen))
    }
}

/// The floor's robots' end of the replies, on session `b`: robot index and the stamp the
/// answered state carried in its first 8 bytes.
async fn floor_replies(
    b: &Session,
    keys: &Keys,
) -> Result<(zenoh::pubsub::Subscriber<()>, mpsc::Receiver<(usize, u64)>), Error> {
    let (reply_tx, reply_rx) = mpsc::channel::<(usize, u64)>(1 << 16);
    let robot_keys = keys.clone();
    let subscriber = b
        .declare_subscriber(keys.every_robot(Topic::Intent))
        .callback(move |s| {
            let stamp = s
                .payload()
                .to_bytes()
                .get(..8)
                .and_then(|b| b.try_into().ok());
            if let (Some(i), Some(stamp)) = (robot_index(&robot_keys, s.key_expr().as_str()), stamp)
            {
                let _ = reply_tx.try_send((i, u64::from_le_bytes(stamp)));
            }
        })
        .await?;
    Ok((subscriber, reply_rx))
}

/// The floor's robots sending on the schedule: `size` bytes each, stamped in the first 8.
async fn send_raw(
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    size: usize,
    sent: Arc<AtomicU64>,
) {
    let mut schedule = Schedule::new();
    loop {
        let (due, _) = schedule.next(publishers.len()).await;
        for i in due {
            let mut payload = vec![0x5a_u8; size];
            payload[..8].copy_from_slice(&atmas_proto::time::now_ns().to_le_bytes());
            if publishers[i].put(payload).await.is_err() {
                return;
            }
            sent.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The simulated robots of one session standing in for a fleet of edges.
struct Fleet {
    publishers: Vec<(String, Publisher<RobotState>)>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    // One session stands in for a thousand edges here, so it knows every robot's keys and
    // needs the intent keys declared as a node serving them all does; a real edge knows one.
    _intent_keys: Vec<bus::DeclaredKey>,
}

impl Fleet {
    async fn declare(b: &Session, keys: &Keys, robots: usize) -> Result<Self, Error> {
        let mut fleet = Self {
            publishers: Vec::with_capacity(robots),
            _tokens: Vec::with_capacity(robots),
            _intent_keys: Vec::with_capacity(robots),
        };
        for i in 0..robots {
            let id = format!("r{i}");
            fleet._tokens.push(
                b.liveliness()
                    .declare_token(keys.robot(&id, Topic::Alive))
                    .await?,
            );
            let publisher = Publisher::declare(b, keys.port(&id, port::STATE)).await?;
            fleet.publishers.push((id.clone(), publisher));
            fleet
                ._intent_keys
                .push(bus::DeclaredKey::declare(b, keys.robot(&id, Topic::Intent)).await?);
        }
        Ok(fleet)
    }

    /// Streams states on the schedule, each robot walking the same reaches from its own
    /// offset, until a put fails.
    async fn send(
        publishers: Vec<(String, Publisher<RobotState>)>,
        path: Vec<[f64; 3]>,
        sent: Arc<AtomicU64>,
    ) {
        let mut schedule = Schedule::new();
        loop {
            let (due, seq) = schedule.next(publishers.len()).await;
            for i in due {
                let (id, publisher) = &publishers[i];
                let mut state = robot_state(seq);
                state.robot.clone_from(id);
                state.ee.position = path[(seq as usize + i * 7) % path.len()];
                if publisher.put(&state).await.is_err() {
                    return;
                }
                sent.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Reaches to each shelf goal in turn, the end-effector path the fleet streams.
fn reach_path() -> Vec<[f64; 3]> {
    let mut people = atmas_cloud::reach::ReachModel::new(7);
    let goals = atmas_proto::layout::shelf_goals();
    (0..6)
        .flat_map(|i| {
            let start = people.start();
            people.reach(start, goals[i % 3].pose.position)
        })
        .map(|s| s.p)
        .collect()
}

/// Waits until the cloud's registry lists every robot.
async fn wait_registered(b: &Session, keys: &Keys, robots: usize) -> Result<(), Error> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let registry: Result<atmas_proto::msg::RegistrySnapshot, _> = bus::query(
            b,
            &keys.registry_service(),
            &atmas_proto::msg::RegistryRequest {},
            Duration::from_secs(2),
        )
        .await;
        if registry.is_ok_and(|r| r.robots.len() == robots) {
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(Error::NotRegistered(robots));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The cloud node on one session; the robots (a liveliness token and a state publisher each)
/// on a second one, streaming robot states on the schedule.
async fn cloud_node(robots: usize, seconds: f64) -> Result<(), Error> {
    let (a, b) = atmas_testkit::session_pair().await?;
    let store = tempfile_dir()?;
    let site = format!("bench{}", std::process::id());
    let keys = Keys::new(&site)?;
    let config = atmas_cloud::CloudConfig {
        site: site.clone(),
        store: Some(store.join("bench.redb")),
        seed_demos_per_goal: 4,
        ..atmas_cloud::CloudConfig::default()
    };
    let window = config.predictor.window;
    let stop = tokio_util::sync::CancellationToken::new();
    let node = tokio::spawn(atmas_cloud::run(
        a.clone(),
        config,
        stop.clone().cancelled_owned(),
    ));
    let mut fleet = Fleet::declare(&b, &keys, robots).await?;
    let mut intents = Subscription::declare(&b, keys.every_port(port::INTENT), 1 << 16).await?;
    // The cloud's own counters tell whether states reach it and intents leave it.
    let mut health = Subscription::declare(
        &b,
        keys.health_port(atmas_proto::msg::NodeKind::Cloud, "cloud-1"),
        64,
    )
    .await?;
    wait_registered(&b, &keys, robots).await?;
    let sent = Arc::new(AtomicU64::new(0));
    let publishers = std::mem::take(&mut fleet.publishers);
    let sender = tokio::spawn(Fleet::send(publishers, reach_path(), Arc::clone(&sent)));

    // The first and the last health report during the run give the cloud's own rates.
    while health.try_recv().is_some() {}
    let (mut first, mut last) = (None, None);
    let served = collect(robots, seconds, &sent, async || {
        let d = intents.recv().await?;
        while let Some(h) = health.try_recv() {
            if first.is_none() {
                first = Some(h.msg);
            } else {
                last = Some(h.msg);
            }
        }
        Some((robot_index(&keys, &d.msg.robot)?, d.msg.state_stamp_ns))
    })
    .await;
    sender.abort();
    stop.cancel();
    let _ = node.await;
    drop(fleet);
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    let _ = std::fs::remove_dir_all(&store);

    served.print("cloud node", ROBOT_RATE_HZ / window as f64);
    if let (Some(before), Some(after)) = (first, last) {
        print_own_counters(&before, &after);
    }
    Ok(())
}

/// The cloud's own rates between two of its health reports.
fn print_own_counters(before: &atmas_proto::msg::NodeHealth, after: &atmas_proto::msg::NodeHealth) {
    let rate = |name: &str| {
        let span = (after.uptime_s - before.uptime_s).max(1e-9);
        (after.counter(name).saturating_sub(before.counter(name))) as f64 / span
    };
    println!(
        "  {:<30} {:.0} states/s received, {:.0}/s dropped on its full queue, {:.0} intents/s published",
        "cloud node's own counters",
        rate("state.received"),
        rate("state.overflow"),
        rate("intent.published"),
    );
}

/// A fresh temporary directory for a benchmark's store.
fn tempfile_dir() -> Result<std::path::PathBuf, Error> {
    let dir = std::env::temp_dir().join(format!(
        "atmas-bench-{}-{}",
        std::process::id(),
        atmas_proto::time::now_ns()
    ));
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        what: format!("creating {}", dir.display()),
        source,
    })?;
    Ok(dir)
}

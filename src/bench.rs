//! `atmas bench`: measurements printed as text, for BENCHMARKS.md.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::msg::{ControlMode, RobotState};
use atmas_proto::wire;

#[derive(Debug, clap::Subcommand)]
pub(crate) enum Bench {
    /// Round-trip latency of a robot state through the typed bus and through raw Zenoh, between
    /// two peer sessions over TCP loopback, interleaved in one run.
    Transport {
        /// Round trips per path.
        #[arg(long, default_value_t = 20_000)]
        samples: usize,
        /// Round trips per path discarded first.
        #[arg(long, default_value_t = 2_000)]
        warmup: usize,
    },
    /// Every predictor on the same seeded reaches: correct at 50 % of the motion, where the
    /// prediction settles, and how long a change of mind takes to follow.
    Intent {
        /// Reaches per goal, and as many changes of mind.
        #[arg(long, default_value_t = 50)]
        reaches: usize,
        /// Seed of the reach model.
        #[arg(long, default_value_t = 2026)]
        seed: u64,
    },
    /// One cloud node serving N simulated robots that stream states at 100 Hz over loopback:
    /// intent updates achieved, robots served, and latency from a state's stamp to its intent's
    /// arrival; first the same traffic with raw Zenoh, the floor the node is compared with.
    Cloud {
        /// Robot counts to run, one after another.
        #[arg(long, value_delimiter = ',', default_values_t = [10, 100, 1000])]
        robots: Vec<usize>,
        /// Seconds measured per robot count, after one second of warm-up.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Also run the raw Zenoh floor without the declared keys, to show what they save.
        #[arg(long)]
        undeclared_floor: bool,
    },
    /// The whole system with the console open in a headless Chromium: frames displayed per
    /// second per eye and glass-to-glass latency, as the operator node measures them.
    Console {
        /// Seconds measured, after a warm-up that fills the latency window.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// The browser.
        #[arg(long, default_value = "chromium")]
        chromium: String,
    },
    /// The edge node's control loop on the simulator, teleoperated at 100 Hz over loopback:
    /// how late ticks start and how many miss their deadline.
    Edge {
        /// Seconds measured, after one second of warm-up.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Control rate, Hz.
        #[arg(long = "rate", alias = "rate-hz", default_value_t = 500.0)]
        rate_hz: f64,
    },
}

pub(crate) async fn run(what: Bench) -> anyhow::Result<()> {
    match what {
        Bench::Transport { samples, warmup } => transport(samples, warmup).await,
        Bench::Intent { reaches, seed } => {
            intent(reaches, seed);
            Ok(())
        }
        Bench::Cloud {
            robots,
            seconds,
            undeclared_floor,
        } => {
            for n in robots {
                cloud(n, seconds, undeclared_floor).await?;
            }
            Ok(())
        }
        Bench::Console { seconds, chromium } => {
            let (a, b) = atmas_testkit::session_pair().await?;
            crate::console_bench::run(a, b, seconds, &chromium).await
        }
        Bench::Edge { seconds, rate_hz } => {
            let (a, b) = atmas_testkit::session_pair().await?;
            crate::edge_bench::run(a, b, seconds, rate_hz).await
        }
    }
}

/// The state the benchmarks send: a 7-joint arm under teleop, stamped now.
fn robot_state(seq: u64) -> RobotState {
    atmas_testkit::robot_state("panda-1")
        .seq(seq)
        .stamp_ns(atmas_proto::time::now_ns())
        .joints([0.1, -0.4, 0.0, -2.1, 0.0, 1.7, 0.8])
        .ee_at([0.45, 0.02, 0.51])
        .mode(ControlMode::Teleop)
        .teleop_seq(seq)
        .build()
}

/// The median and 99th percentile of `us`; NaN when there are none.
fn p50_p99(mut us: Vec<f64>) -> [f64; 2] {
    atmas_proto::stats::percentiles(&mut us, [0.50, 0.99]).unwrap_or([f64::NAN; 2])
}

async fn transport(samples: usize, warmup: usize) -> anyhow::Result<()> {
    anyhow::ensure!(samples > 0, "--samples must be at least 1");
    let (a, b) = atmas_testkit::session_pair()
        .await
        .context("opening two sessions")?;
    let size = wire::encode(&robot_state(1))?.len();

    // Typed path: b decodes, re-encodes and answers; a decodes the answer.
    let bus_ping = Publisher::<RobotState>::declare(&a, "bench/bus/ping".into()).await?;
    let mut bus_back = Subscription::<RobotState>::declare(&a, "bench/bus/pong".into(), 16).await?;
    let mut bus_echo_in =
        Subscription::<RobotState>::declare(&b, "bench/bus/ping".into(), 16).await?;
    let bus_echo_out = Publisher::<RobotState>::declare(&b, "bench/bus/pong".into()).await?;
    let bus_echo = tokio::spawn(async move {
        while let Some(d) = bus_echo_in.recv().await {
            if bus_echo_out.put(&d.msg).await.is_err() {
                break;
            }
        }
    });

    // Raw path: the same number of bytes, Zenoh's own channel handler, no decoding.
    let raw_ping = a
        .declare_publisher("bench/raw/ping")
        .await
        .map_err(anyhow_z)?;
    let raw_back = a
        .declare_subscriber("bench/raw/pong")
        .await
        .map_err(anyhow_z)?;
    let raw_echo_in = b
        .declare_subscriber("bench/raw/ping")
        .await
        .map_err(anyhow_z)?;
    let raw_echo_out = b
        .declare_publisher("bench/raw/pong")
        .await
        .map_err(anyhow_z)?;
    let raw_echo = tokio::spawn(async move {
        while let Ok(sample) = raw_echo_in.recv_async().await {
            if raw_echo_out.put(sample.payload().clone()).await.is_err() {
                break;
            }
        }
    });

    // Raw bytes delivered the way the bus delivers: a callback into a Tokio channel. Against this
    // path the bus's difference is its codec and validation alone.
    let cb_ping = a
        .declare_publisher("bench/cb/ping")
        .await
        .map_err(anyhow_z)?;
    let (cb_tx, mut cb_back) = tokio::sync::mpsc::channel::<zenoh::bytes::ZBytes>(16);
    let _cb_back_sub = a
        .declare_subscriber("bench/cb/pong")
        .callback(move |s| {
            let _ = cb_tx.try_send(s.payload().clone());
        })
        .await
        .map_err(anyhow_z)?;
    let cb_echo_out = b
        .declare_publisher("bench/cb/pong")
        .await
        .map_err(anyhow_z)?;
    let (echo_tx, mut echo_rx) = tokio::sync::mpsc::channel::<zenoh::bytes::ZBytes>(16);
    let _cb_echo_sub = b
        .declare_subscriber("bench/cb/ping")
        .callback(move |s| {
            let _ = echo_tx.try_send(s.payload().clone());
        })
        .await
        .map_err(anyhow_z)?;
    let cb_echo = tokio::spawn(async move {
        while let Some(p) = echo_rx.recv().await {
            if cb_echo_out.put(p).await.is_err() {
                break;
            }
        }
    });

    let wait = Duration::from_secs(5);
    anyhow::ensure!(bus_ping.wait_matched(wait).await?, "bus echo never matched");
    let raw_listener = raw_ping.matching_listener().await.map_err(anyhow_z)?;
    if !raw_ping
        .matching_status()
        .await
        .map_err(anyhow_z)?
        .matching()
    {
        tokio::time::timeout(wait, raw_listener.recv_async())
            .await
            .context("raw echo never matched")?
            .map_err(anyhow_z)?;
    }
    // The reverse direction matches later than the forward one; a first round trip proves both.
    let mut probe = robot_state(0);
    loop {
        bus_ping.put(&probe).await?;
        if tokio::time::timeout(Duration::from_millis(200), bus_back.recv())
            .await
            .is_ok()
        {
            break;
        }
        probe.seq += 1;
    }
    let raw_payload = vec![0x5a_u8; size];
    loop {
        raw_ping.put(raw_payload.clone()).await.map_err(anyhow_z)?;
        if tokio::time::timeout(Duration::from_millis(200), raw_back.recv_async())
            .await
            .is_ok()
        {
            break;
        }
    }

    loop {
        cb_ping.put(raw_payload.clone()).await.map_err(anyhow_z)?;
        if tokio::time::timeout(Duration::from_millis(200), cb_back.recv())
            .await
            .is_ok()
        {
            break;
        }
    }

    let mut bus_us = Vec::with_capacity(samples);
    let mut cb_us = Vec::with_capacity(samples);
    let mut raw_us = Vec::with_capacity(samples);
    let block = 500;
    let total = warmup + samples;
    let mut seq = 1;
    // Interleaved blocks, so that drift in the machine's load falls on both paths alike.
    for start in (0..total).step_by(block) {
        for i in start..(start + block).min(total) {
            seq += 1;
            let t = Instant::now();
            bus_ping.put(&robot_state(seq)).await?;
            bus_back.recv().await.context("bus echo stopped")?;
            if i >= warmup {
                bus_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        for i in start..(start + block).min(total) {
            let t = Instant::now();
            raw_ping.put(raw_payload.clone()).await.map_err(anyhow_z)?;
            raw_back.recv_async().await.map_err(anyhow_z)?;
            if i >= warmup {
                raw_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        for i in start..(start + block).min(total) {
            let t = Instant::now();
            cb_ping.put(raw_payload.clone()).await.map_err(anyhow_z)?;
            cb_back.recv().await.context("callback echo stopped")?;
            if i >= warmup {
                cb_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    bus_echo.abort();
    raw_echo.abort();
    cb_echo.abort();
    let (typed, raw, cb) = (p50_p99(bus_us), p50_p99(raw_us), p50_p99(cb_us));
    println!(
        "transport round trip, {size}-byte robot state, {samples} samples per path, \
         TCP loopback, two peer sessions, paths interleaved in blocks of {block}"
    );
    let row = |name: &str, [p50, p99]: &[f64; 2]| {
        println!("  {name:<38} p50 {p50:8.1} µs   p99 {p99:8.1} µs");
    };
    row("raw zenoh, default FIFO handler", &raw);
    row("raw zenoh, callback -> tokio channel", &cb);
    row("typed bus (codec + validation)", &typed);
    for (name, base) in [("default handler", &raw), ("callback", &cb)] {
        println!(
            "  bus / raw {name:<28} p50 {:6.3}   p99 {:6.3}   (bus adds {:+.1} % at p50)",
            typed[0] / base[0],
            typed[1] / base[1],
            (typed[0] / base[0] - 1.0) * 100.0
        );
    }
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    Ok(())
}

fn anyhow_z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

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

async fn cloud(robots: usize, seconds: f64, undeclared_floor: bool) -> anyhow::Result<()> {
    anyhow::ensure!(robots > 0 && seconds > 0.0, "need robots and a duration");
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
async fn raw_floor(robots: usize, seconds: f64, window: u64, declared: bool) -> anyhow::Result<()> {
    use atmas_proto::keys::{Keys, Topic};

    let (a, b) = atmas_testkit::session_pair()
        .await
        .context("opening two sessions")?;
    let keys = Keys::new(&format!("floor{}", std::process::id()))?;
    let size = wire::encode(&robot_state(1))?.len();

    // The serving side, on `a`.
    let (seen_tx, mut seen) = tokio::sync::mpsc::unbounded_channel();
    let _presence = a
        .liveliness()
        .declare_subscriber(keys.every_robot(Topic::Alive))
        .history(true)
        .callback(move |_| {
            let _ = seen_tx.send(());
        })
        .await
        .map_err(anyhow_z)?;
    let (state_tx, mut state_rx) =
        tokio::sync::mpsc::channel::<(usize, zenoh::bytes::ZBytes)>(8192);
    let serving_keys = keys.clone();
    let _states = a
        .declare_subscriber(keys.every_robot(Topic::State))
        .callback(move |s| {
            if let Some(i) = robot_index(&serving_keys, s.key_expr().as_str()) {
                let _ = state_tx.try_send((i, s.payload().clone()));
            }
        })
        .await
        .map_err(anyhow_z)?;
    let mut replies = Vec::with_capacity(robots);
    let mut declared_keys = Vec::new();
    for i in 0..robots {
        let id = format!("r{i}");
        replies.push(
            a.declare_publisher(keys.robot(&id, Topic::Intent))
                .await
                .map_err(anyhow_z)?,
        );
        if declared {
            declared_keys.push(bus::DeclaredKey::declare(&a, keys.robot(&id, Topic::State)).await?);
            declared_keys
                .push(bus::DeclaredKey::declare(&b, keys.robot(&id, Topic::Intent)).await?);
        }
    }
    let server = tokio::spawn(async move {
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

    // The robots, on `b`.
    let (reply_tx, mut reply_rx) = tokio::sync::mpsc::channel::<(usize, u64)>(1 << 16);
    let robot_keys = keys.clone();
    let _replies = b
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
        .await
        .map_err(anyhow_z)?;
    let mut tokens = Vec::with_capacity(robots);
    let mut publishers = Vec::with_capacity(robots);
    for i in 0..robots {
        let id = format!("r{i}");
        tokens.push(
            b.liveliness()
                .declare_token(keys.robot(&id, Topic::Alive))
                .await
                .map_err(anyhow_z)?,
        );
        publishers.push(
            b.declare_publisher(keys.robot(&id, Topic::State))
                .await
                .map_err(anyhow_z)?,
        );
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    for _ in 0..robots {
        tokio::time::timeout_at(deadline.into(), seen.recv())
            .await
            .context("the floor never saw every robot's token")?;
    }
    let sent = Arc::new(AtomicU64::new(0));
    let counted = Arc::clone(&sent);
    let sender = tokio::spawn(async move {
        let mut schedule = Schedule::new();
        loop {
            let (due, _) = schedule.next(publishers.len()).await;
            for i in due {
                let mut payload = vec![0x5a_u8; size];
                payload[..8].copy_from_slice(&atmas_proto::time::now_ns().to_le_bytes());
                if publishers[i].put(payload).await.is_err() {
                    return;
                }
                counted.fetch_add(1, Ordering::Relaxed);
            }
        }
    });
    let served = collect(robots, seconds, &sent, async || reply_rx.recv().await).await;
    sender.abort();
    server.abort();
    drop((tokens, declared_keys));
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    let name = match declared {
        true => "raw zenoh, keys declared",
        false => "raw zenoh, keys not declared",
    };
    served.print(name, ROBOT_RATE_HZ / window as f64);
    Ok(())
}

/// The cloud node on one session; the robots (a liveliness token and a state publisher each)
/// on a second one, streaming robot states on the schedule.
async fn cloud_node(robots: usize, seconds: f64) -> anyhow::Result<()> {
    use atmas_proto::keys::{Keys, Topic};
    use atmas_proto::msg::IntentUpdate;

    let (a, b) = atmas_testkit::session_pair()
        .await
        .context("opening two sessions")?;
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

    let mut publishers = Vec::with_capacity(robots);
    let mut tokens = Vec::with_capacity(robots);
    // One session stands in for a thousand edges here, so it knows every robot's keys and
    // needs the intent keys declared as a node serving them all does; a real edge knows one.
    let mut intent_keys = Vec::with_capacity(robots);
    for i in 0..robots {
        let id = format!("r{i}");
        tokens.push(
            b.liveliness()
                .declare_token(keys.robot(&id, Topic::Alive))
                .await
                .map_err(anyhow_z)?,
        );
        publishers.push((
            id.clone(),
            Publisher::<RobotState>::declare(&b, keys.robot(&id, Topic::State)).await?,
        ));
        intent_keys.push(bus::DeclaredKey::declare(&b, keys.robot(&id, Topic::Intent)).await?);
    }
    let mut intents =
        Subscription::<IntentUpdate>::declare(&b, keys.every_robot(Topic::Intent), 1 << 16).await?;
    // The cloud's own counters tell whether states reach it and intents leave it.
    let mut health = Subscription::<atmas_proto::msg::NodeHealth>::declare(
        &b,
        keys.health(atmas_proto::msg::NodeKind::Cloud, "cloud-1"),
        64,
    )
    .await?;
    // Wait until the cloud serves every robot before measuring.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let registry: Result<atmas_proto::msg::RegistrySnapshot, _> = bus::query(
            &b,
            &keys.registry(),
            &atmas_proto::msg::RegistryRequest {},
            Duration::from_secs(2),
        )
        .await;
        if registry.is_ok_and(|r| r.robots.len() == robots) {
            break;
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the cloud never registered {robots} robots"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    let path: Vec<[f64; 3]> = {
        let mut people = atmas_cloud::reach::ReachModel::new(7);
        let goals = atmas_proto::layout::shelf_goals();
        (0..6)
            .flat_map(|i| {
                let start = people.start();
                people.reach(start, goals[i % 3].pose.position)
            })
            .map(|s| s.p)
            .collect()
    };
    let sent = Arc::new(AtomicU64::new(0));
    let counted = Arc::clone(&sent);
    let sender = tokio::spawn(async move {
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
                counted.fetch_add(1, Ordering::Relaxed);
            }
        }
    });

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
    drop((tokens, intent_keys));
    bus::close(&a, crate::CLOSE_TIMEOUT).await;
    bus::close(&b, crate::CLOSE_TIMEOUT).await;
    let _ = std::fs::remove_dir_all(&store);

    served.print("cloud node", ROBOT_RATE_HZ / window as f64);
    if let (Some(before), Some(after)) = (first, last) {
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
    Ok(())
}

/// A fresh temporary directory for a benchmark's store.
fn tempfile_dir() -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!(
        "atmas-bench-{}-{}",
        std::process::id(),
        atmas_proto::time::now_ns()
    ));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

fn intent(reaches: usize, seed: u64) {
    use atmas_cloud::intent::{Cosine, GoalSet, PredictorKind, PredictorSettings};
    use atmas_cloud::library::{self, LearnSettings};
    use atmas_cloud::reach::ReachModel;

    let goals_layout = atmas_proto::layout::shelf_goals();
    let demos = ReachModel::new(1).demonstrations(&goals_layout, 10);
    let Ok(lib) = library::learn("pick", 1, 0, &demos, &LearnSettings::default()) else {
        println!("the seeded demonstrations did not learn");
        return;
    };
    let Ok(goals) = GoalSet::from_library(&lib) else {
        println!("the learned library is unusable");
        return;
    };
    let mut people = ReachModel::new(seed);
    // Straight reaches to each goal, and reaches that turn to the next goal half-way.
    let mut straight = Vec::new();
    let mut turning = Vec::new();
    for i in 0..reaches * goals_layout.len() {
        let (g, h) = (&goals_layout[i % 3], &goals_layout[(i + 1) % 3]);
        let start = people.start();
        straight.push((g.id, people.reach(start, g.pose.position)));
        let first = people.reach(start, g.pose.position);
        let half = first.len() / 2;
        let turn = first[half];
        let mut path: Vec<[f64; 3]> = first[..=half].iter().map(|s| s.p).collect();
        path.extend(
            people
                .reach(turn.p, h.pose.position)
                .iter()
                .skip(1)
                .map(|s| s.p),
        );
        turning.push((h.id, half, path));
    }
    println!(
        "intent, {} straight reaches and {} changes of mind at 100 Hz, library from 10 seeded demos per goal",
        straight.len(),
        turning.len()
    );
    println!(
        "  predictor            cosine        correct@50%  settled at (mean)  follows a change of mind after (median samples, never)"
    );
    for kind in PredictorKind::ALL {
        for cosine in [Cosine::Absolute, Cosine::Displacement] {
            let windowed = matches!(
                kind,
                PredictorKind::Paper | PredictorKind::Sliding | PredictorKind::FullHistory
            );
            if !windowed && cosine == Cosine::Displacement {
                continue;
            }
            let settings = PredictorSettings {
                kind,
                cosine,
                ..PredictorSettings::default()
            };
            let run = |path: &mut dyn Iterator<Item = [f64; 3]>| -> Vec<Option<u32>> {
                let mut p = settings.build(std::sync::Arc::clone(&goals));
                let mut current = None;
                path.map(|y| {
                    if p.observe(y) {
                        current = Some(goals.goals[p.best().0].id);
                    }
                    current
                })
                .collect()
            };
            let (mut correct, mut settle_sum, mut settled) = (0, 0.0, 0);
            for (goal, path) in &straight {
                let pred = run(&mut path.iter().map(|s| s.p));
                if pred[pred.len() / 2] == Some(*goal) {
                    correct += 1;
                }
                if let Some(i) = pred.iter().rposition(|p| *p != Some(*goal)) {
                    if i + 1 < pred.len() {
                        settle_sum += (i + 1) as f64 / pred.len() as f64;
                        settled += 1;
                    }
                } else {
                    settled += 1;
                }
            }
            let mut lags = Vec::new();
            let mut never = 0;
            for (goal, half, path) in &turning {
                let pred = run(&mut path.iter().copied());
                match pred.iter().rposition(|p| *p != Some(*goal)) {
                    Some(i) if i + 1 < pred.len() => {
                        lags.push((i + 1).saturating_sub(*half) as f64)
                    }
                    Some(_) => never += 1,
                    None => lags.push(0.0),
                }
            }
            lags.sort_by(f64::total_cmp);
            let median = lags.get(lags.len() / 2).copied().unwrap_or(f64::NAN);
            // Time per sample over every straight reach, best of five passes.
            let all: Vec<[f64; 3]> = straight
                .iter()
                .flat_map(|(_, p)| p.iter().map(|s| s.p))
                .collect();
            let mut p = settings.build(std::sync::Arc::clone(&goals));
            let best = (0..5)
                .map(|_| {
                    let t = Instant::now();
                    for &y in &all {
                        std::hint::black_box(p.observe(std::hint::black_box(y)));
                    }
                    t.elapsed().as_secs_f64() * 1e9 / all.len() as f64
                })
                .fold(f64::INFINITY, f64::min);
            println!(
                "  {:<20} {:<13} {:>10.1} %  {:>16.1} %  {:>10.0} samples, {never} never   {best:6.1} ns/sample",
                kind.as_str(),
                format!("{cosine:?}").to_lowercase(),
                100.0 * correct as f64 / straight.len() as f64,
                100.0 * settle_sum / settled.max(1) as f64,
                median,
            );
        }
    }
}

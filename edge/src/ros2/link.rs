//! What passes between the control loop and the robot, off the loop: the newest joint state,
//! handed over by Zenoh's callback, and the newest command, published by a thread of its own.
//!
//! Both are fixed-size values in `AtomicCell`s: the loop neither waits on a lock that a
//! callback or the publishing thread holds nor calls Zenoh, and allocates nothing per tick.
//! The command thread publishes each command the loop posts, and is also the arm's watchdog:
//! when the loop is held (its [`HoldSwitch`]) or stops posting for [`STALL_PERIODS`] periods,
//! the thread brings the arm to a controlled stop on its own, continuing the last command
//! from its position and velocity (the loop's command keeps to the acceleration limits, and
//! the arm follows it), and keeps commanding the stop pose until the loop posts again. A
//! command at rest is held where it is: the arm settles on it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use atmas_proto::msg::MAX_JOINTS;
use atmas_ros2::Publisher;
use atmas_ros2::msg::{Float64MultiArray, JointTrajectory};
use crossbeam_utils::atomic::AtomicCell;

use crate::control::stop::Stop;
use crate::driver::HoldSwitch;

/// Periods without a command from the loop after which the command thread stops the arm.
pub(crate) const STALL_PERIODS: u32 = 3;

/// One joint state, in the chain's order.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sample {
    /// Positions.
    pub(crate) q: [f64; MAX_JOINTS],
    /// Velocities: the robot's, or from the positions' differences when it sends none.
    pub(crate) v: [f64; MAX_JOINTS],
    /// When it arrived; none before the first.
    pub(crate) at: Option<Instant>,
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            q: [0.0; MAX_JOINTS],
            v: [0.0; MAX_JOINTS],
            at: None,
        }
    }
}

/// A command from the loop.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Command {
    /// Joint targets, in the chain's order.
    pub(crate) q: [f64; MAX_JOINTS],
    /// How fast the targets move, rad/s (m/s).
    pub(crate) v: [f64; MAX_JOINTS],
    /// Close the gripper.
    pub(crate) close: bool,
    /// When the measurement it was computed from arrived.
    pub(crate) measured_at: Option<Instant>,
}

/// How the commands reach the robot's controller.
pub(crate) enum Commander {
    /// A forward position controller: the targets, in its joints' order.
    Position(Publisher<Float64MultiArray>, Float64MultiArray),
    /// A joint trajectory controller: one point a horizon ahead.
    Trajectory(Publisher<JointTrajectory>, JointTrajectory),
}

impl std::fmt::Debug for Commander {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Commander::Position(..) => "Position",
            Commander::Trajectory(..) => "Trajectory",
        })
    }
}

/// State-to-command latency buckets, 100 µs wide; the last takes everything longer.
const AGE_BUCKETS: usize = 200;
const AGE_BUCKET_US: u64 = 100;

/// What the thread shares with the loop.
#[derive(Debug)]
struct Shared {
    next: AtomicCell<Command>,
    /// Commands posted by the loop.
    posted: AtomicU64,
    /// The loop's period, ns.
    period_ns: AtomicU64,
    hold: HoldSwitch,
    quit: AtomicBool,
    /// Where the thread stopped the arm on its own, for the loop to carry on from.
    took_over: AtomicCell<Option<[f64; MAX_JOINTS]>>,
    sent: AtomicU64,
    failed: AtomicU64,
    /// Stops the thread made on its own.
    takeovers: AtomicU64,
    ages: [AtomicU64; AGE_BUCKETS],
}

/// The command thread and what it shares.
#[derive(Debug)]
pub(crate) struct Link {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

/// What the thread needs to publish.
pub(crate) struct Outlet {
    /// The arm's command.
    pub(crate) commander: Commander,
    /// The gripper's, if it has one.
    pub(crate) gripper: Option<Publisher<Float64MultiArray>>,
    /// The chain index of each commanded joint, in the controller's order.
    pub(crate) order: Vec<usize>,
    /// Each joint's acceleration and jerk limits, for a stop the thread makes itself.
    pub(crate) a_max: Vec<f64>,
    pub(crate) j_max: Vec<f64>,
}

impl Link {
    /// Starts the thread, publishing through `outlet` what the loop posts, `first` until it
    /// does.
    pub(crate) fn start(outlet: Outlet, first: &Command) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            next: AtomicCell::new(*first),
            posted: AtomicU64::new(0),
            period_ns: AtomicU64::new(2_000_000),
            hold: HoldSwitch::default(),
            quit: AtomicBool::new(false),
            took_over: AtomicCell::new(None),
            sent: AtomicU64::new(0),
            failed: AtomicU64::new(0),
            takeovers: AtomicU64::new(0),
            ages: std::array::from_fn(|_| AtomicU64::new(0)),
        });
        let thread = std::thread::Builder::new()
            .name("edge-ros2-commands".into())
            .spawn({
                let shared = Arc::clone(&shared);
                move || run(&shared, outlet)
            })?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Posts `command` for publishing: lock-free, and it wakes the thread.
    pub(crate) fn post(&self, command: &Command) {
        self.shared.next.store(*command);
        self.shared.posted.fetch_add(1, Ordering::Release);
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    /// The loop's period, which the thread waits on between commands.
    pub(crate) fn set_period(&self, dt: f64) {
        if dt.is_finite() && dt > 0.0 {
            let ns = (dt * 1e9) as u64;
            self.shared
                .period_ns
                .store(ns.clamp(100_000, 100_000_000), Ordering::Relaxed);
        }
    }

    /// The switch that makes the thread stop and hold the arm on its own.
    pub(crate) fn hold_switch(&self) -> HoldSwitch {
        self.shared.hold.clone()
    }

    /// Where the thread stopped the arm on its own since the loop last asked, if it did.
    pub(crate) fn took_over(&self) -> Option<[f64; MAX_JOINTS]> {
        self.shared.took_over.swap(None)
    }

    /// Commands published and not, stops the thread made, and the state-to-command latency's
    /// p50 and p99 since the last call, µs.
    pub(crate) fn counts(&self) -> LinkCounts {
        let s = &self.shared;
        let mut counts = [0u64; AGE_BUCKETS];
        for (c, b) in counts.iter_mut().zip(&s.ages) {
            *c = b.swap(0, Ordering::Relaxed);
        }
        LinkCounts {
            sent: s.sent.load(Ordering::Relaxed),
            failed: s.failed.load(Ordering::Relaxed),
            takeovers: s.takeovers.load(Ordering::Relaxed),
            age_p50_us: percentile(&counts, 0.5),
            age_p99_us: percentile(&counts, 0.99),
        }
    }
}

/// What [`Link::counts`] says.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LinkCounts {
    pub(crate) sent: u64,
    pub(crate) failed: u64,
    pub(crate) takeovers: u64,
    pub(crate) age_p50_us: Option<u64>,
    pub(crate) age_p99_us: Option<u64>,
}

/// The upper edge of the bucket holding the `q` quantile of `counts`.
fn percentile(counts: &[u64; AGE_BUCKETS], q: f64) -> Option<u64> {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return None;
    }
    let wanted = ((total as f64 * q).ceil() as u64).max(1);
    let mut seen = 0;
    counts.iter().enumerate().find_map(|(i, &c)| {
        seen += c;
        (seen >= wanted).then_some((i as u64 + 1) * AGE_BUCKET_US)
    })
}

impl Drop for Link {
    fn drop(&mut self) {
        // Not joined: a driver dropped on the loop (a reset) must not wait for a publish.
        self.shared.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
        }
    }
}

/// The thread: publishes what the loop posts, or, while the loop is held or silent, a stop of
/// its own and then the stop pose.
fn run(shared: &Shared, mut outlet: Outlet) {
    let mut seen = 0;
    let mut last_post = Instant::now();
    let mut gripper_sent = None;
    let mut own_stop: Option<(Stop, Instant)> = None;
    let n = outlet.order.len();
    while !shared.quit.load(Ordering::SeqCst) {
        let period = Duration::from_nanos(shared.period_ns.load(Ordering::Relaxed));
        std::thread::park_timeout(period);
        let posted = shared.posted.load(Ordering::Acquire);
        if posted == 0 {
            // Nothing is commanded before the loop first commands.
            continue;
        }
        let now = Instant::now();
        let fresh = posted != seen;
        if fresh {
            (seen, last_post) = (posted, now);
        }
        let stalled = now.duration_since(last_post) > period * STALL_PERIODS;
        if shared.hold.held() || stalled {
            let (stop, since) = own_stop.get_or_insert_with(|| {
                // The command carried on to rest: the arm follows it, with its lag, as it
                // followed every command before.
                let last = shared.next.load();
                shared.takeovers.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(
                    "the control loop is held or silent: the arm is stopped from its command thread"
                );
                let stop = Stop::plan(&last.q[..n], &last.v[..n], &outlet.a_max, &outlet.j_max);
                (stop, now)
            });
            let mut command = shared.next.load();
            stop.at(
                now.duration_since(*since).as_secs_f64(),
                &mut command.q[..n],
            );
            command.measured_at = None;
            let mut end = command.q;
            stop.at(f64::INFINITY, &mut end[..n]);
            shared.took_over.store(Some(end));
            publish(shared, &mut outlet, &command, &mut gripper_sent);
        } else if fresh {
            own_stop = None;
            publish(shared, &mut outlet, &shared.next.load(), &mut gripper_sent);
        }
    }
}

fn publish(
    shared: &Shared,
    outlet: &mut Outlet,
    command: &Command,
    gripper_sent: &mut Option<bool>,
) {
    let in_order = outlet.order.iter().map(|&i| command.q[i]);
    let sent = match &mut outlet.commander {
        Commander::Position(p, msg) => {
            msg.data.clear();
            msg.data.extend(in_order);
            p.put(msg)
        }
        Commander::Trajectory(p, msg) => {
            if let Some(point) = msg.points.first_mut() {
                // The same target again is a hold (the stop pose, a held arm): the point says
                // so with zero velocities, so that the controller comes to rest on it rather
                // than carry on through it. A moving target leaves them to the controller.
                let still = point.positions.iter().copied().eq(in_order.clone());
                point.positions.clear();
                point.positions.extend(in_order);
                point.velocities.clear();
                if still {
                    point.velocities.resize(point.positions.len(), 0.0);
                }
            }
            p.put(msg)
        }
    };
    match sent {
        Ok(()) => {
            shared.sent.fetch_add(1, Ordering::Relaxed);
            if let Some(at) = command.measured_at {
                let us = at.elapsed().as_micros() as u64;
                let bucket = ((us / AGE_BUCKET_US) as usize).min(AGE_BUCKETS - 1);
                shared.ages[bucket].fetch_add(1, Ordering::Relaxed);
            }
        }
        Err(e) => {
            let failures = shared.failed.fetch_add(1, Ordering::Relaxed) + 1;
            if failures % 500 == 1 {
                tracing::warn!(failures, "joint command not sent: {e}");
            }
        }
    }
    if let Some(g) = &outlet.gripper
        && *gripper_sent != Some(command.close)
    {
        let opening = if command.close { 0.0 } else { 1.0 };
        let msg = Float64MultiArray {
            data: vec![opening],
            ..Float64MultiArray::default()
        };
        if g.put(&msg).is_ok() {
            *gripper_sent = Some(command.close);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use atmas_ros2::qos::Qos;
    use atmas_ros2::{Context, Node, Ros2Settings};

    /// A link publishing position commands for one joint at 1 rad/s on a lone session, and
    /// what it publishes.
    async fn link(
        session: &zenoh::Session,
    ) -> (
        Link,
        Arc<AtomicCell<Sample>>,
        std::sync::mpsc::Receiver<f64>,
        Node,
    ) {
        let context = Context::on(session, &Ros2Settings::default())
            .await
            .expect("a context");
        let node = Node::new(&context, "link_test").await.expect("a node");
        let publisher = node
            .publisher::<Float64MultiArray>("/commands", Qos::reliable(100))
            .await
            .expect("a publisher");
        let (tx, rx) = std::sync::mpsc::channel();
        let subscription = node
            .subscription::<Float64MultiArray>("/commands", Qos::reliable(100), move |r| {
                let _ = tx.send(r.msg.data[0]);
            })
            .await
            .expect("a subscription");
        std::mem::forget(subscription);
        let mut moving = Sample {
            at: Some(Instant::now()),
            ..Sample::default()
        };
        moving.v[0] = 1.0;
        let sample = Arc::new(AtomicCell::new(moving));
        let first = Command {
            q: [0.0; MAX_JOINTS],
            v: [0.0; MAX_JOINTS],
            close: false,
            measured_at: None,
        };
        let outlet = Outlet {
            commander: Commander::Position(publisher, Float64MultiArray::default()),
            gripper: None,
            order: vec![0],
            a_max: vec![2.0],
            j_max: vec![100.0],
        };
        let link = Link::start(outlet, &first).expect("a link");
        (link, sample, rx, node)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_silent_loop_has_the_command_thread_stop_the_arm_and_hold_it() {
        let session = zenoh::open(zenoh::Config::default())
            .await
            .expect("a session");
        let (link, sample, published, _node) = link(&session).await;
        link.set_period(0.002);
        // Commanded towards 0 at 1 rad/s, where the arm is measured moving at 1 rad/s.
        for k in 0..=25 {
            let mut command = Command {
                q: [0.0; MAX_JOINTS],
                v: [0.0; MAX_JOINTS],
                close: false,
                measured_at: Some(Instant::now()),
            };
            command.q[0] = -0.05 + 0.002 * f64::from(k);
            command.v[0] = 1.0;
            link.post(&command);
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        // The loop falls silent: 1 rad/s at 2 rad/s² and 100 rad/s³ stops in 0.5 + 0.02 s,
        // 0.26 rad on.
        tokio::time::sleep(Duration::from_millis(800)).await;
        let values: Vec<f64> = published.try_iter().collect();
        let took_over = values
            .iter()
            .position(|&v| (0.0..0.01).contains(&v))
            .expect("the stop began from the last command, 0");
        let stop = &values[took_over..];
        assert!(
            stop.windows(2).all(|w| w[1] >= w[0] - 1e-12),
            "a stop only slows down"
        );
        let last = *stop.last().expect("the stop");
        assert!((last - 0.26).abs() < 1e-9, "held at {last}");
        assert_eq!(link.counts().takeovers, 1);
        assert!(
            link.took_over()
                .is_some_and(|end| (end[0] - 0.26).abs() < 1e-9)
        );
        // The arm at rest there, and the loop back: its commands are published again.
        let mut rest = Sample {
            at: Some(Instant::now()),
            ..Sample::default()
        };
        rest.q[0] = 0.26;
        sample.store(rest);
        let mut back = Command {
            q: [0.0; MAX_JOINTS],
            v: [0.0; MAX_JOINTS],
            close: false,
            measured_at: None,
        };
        back.q[0] = 0.27;
        for _ in 0..25 {
            link.post(&back);
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        // Silent again, the arm at rest: held at the last command.
        tokio::time::sleep(Duration::from_millis(50)).await;
        let after: Vec<f64> = published.try_iter().collect();
        assert!(
            after.iter().filter(|&&v| v == 0.27).count() >= 40,
            "{after:?}"
        );
        assert_eq!(after.last(), Some(&0.27), "{after:?}");
        assert_eq!(link.counts().takeovers, 2);
        drop(link);
        session.close().await.expect("closed");
    }

    #[test]
    fn the_latency_percentiles_come_from_the_histogram() {
        let mut counts = [0u64; AGE_BUCKETS];
        assert_eq!(percentile(&counts, 0.5), None);
        counts[10] = 98;
        counts[50] = 2;
        assert_eq!(percentile(&counts, 0.5), Some(1_100));
        assert_eq!(percentile(&counts, 0.99), Some(5_100));
        counts[AGE_BUCKETS - 1] = 1000;
        assert_eq!(percentile(&counts, 0.99), Some(20_000));
    }
}

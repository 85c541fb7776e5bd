//! The commands an operator station sends its robot: teleop and autonomy requests, numbered
//! in one increasing sequence from 1 under the station's origin (its id and a random session
//! drawn at start) whatever device produced them, and heartbeats in a sequence of their own.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use atmas_proto::bus::Publisher;
use atmas_proto::keys::{Keys, station_port};
use atmas_proto::msg::{AutonomyAction, AutonomyRequest, Heartbeat, Origin, Pose, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio::time::MissedTickBehavior;

use crate::Error;

/// Time between heartbeats: ten a second, so that the edge's 200 ms supervision deadline
/// survives a lost or late one.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

/// A failing heartbeat is logged at most this often: at 10 Hz a lost bus would otherwise
/// flood the log with one line per beat.
const FAILURE_LOG_PERIOD: Duration = Duration::from_secs(5);

/// Counts of what was sent.
#[derive(Debug, Default)]
pub(crate) struct Sent {
    /// Teleop commands.
    pub(crate) teleop: AtomicU64,
    /// Autonomy requests.
    pub(crate) requests: AtomicU64,
    /// Heartbeats.
    pub(crate) heartbeats: AtomicU64,
    /// Heartbeats whose publication failed.
    pub(crate) heartbeat_failures: AtomicU64,
}

/// What was sent so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct SentCounts {
    /// Teleop commands.
    pub(crate) teleop: u64,
    /// Autonomy requests.
    pub(crate) requests: u64,
    /// Heartbeats.
    pub(crate) heartbeats: u64,
    /// Heartbeats whose publication failed.
    pub(crate) heartbeat_failures: u64,
}

/// The station's command publishers.
#[derive(Debug, Clone)]
pub(crate) struct Commands {
    robot: String,
    origin: Origin,
    teleop: Arc<Publisher<TeleopCommand>>,
    autonomy: Arc<Publisher<AutonomyRequest>>,
    heartbeat: Arc<Publisher<Heartbeat>>,
    seq: Arc<AtomicU64>,
    heartbeat_seq: Arc<AtomicU64>,
    sent: Arc<Sent>,
}

impl Commands {
    /// Commands for `robot` from station `station`, on publishers declared on `session`:
    /// autonomy requests (the e-stop among them) and heartbeats at the urgent priority.
    pub(crate) async fn declare(
        session: &zenoh::Session,
        keys: &Keys,
        robot: &str,
        station: &str,
    ) -> Result<Self, Error> {
        let teleop = Publisher::declare(
            session,
            keys.from_station(robot, station, station_port::TELEOP),
        )
        .await?;
        let autonomy = Publisher::declare_urgent(
            session,
            keys.from_station(robot, station, station_port::AUTONOMY),
        )
        .await?;
        let heartbeat = Publisher::declare_urgent(
            session,
            keys.from_station(robot, station, station_port::HEARTBEAT),
        )
        .await?;
        Ok(Self {
            robot: robot.to_owned(),
            // A new session starts a new sequence at the edge: a restarted station needs no
            // memory of its last run's numbers.
            origin: Origin::new(station),
            teleop: Arc::new(teleop),
            autonomy: Arc::new(autonomy),
            heartbeat: Arc::new(heartbeat),
            seq: Arc::new(AtomicU64::new(0)),
            heartbeat_seq: Arc::new(AtomicU64::new(0)),
            sent: Arc::new(Sent::default()),
        })
    }

    /// The robot commanded.
    pub(crate) fn robot(&self) -> &str {
        &self.robot
    }

    /// The station the commands come from.
    pub(crate) fn station(&self) -> &str {
        &self.origin.station
    }

    fn next(&self) -> u64 {
        self.seq.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Sends a hand pose.
    pub(crate) async fn hand(
        &self,
        hand: Pose,
        clutch: bool,
        grip: bool,
        view_age_ms: u32,
    ) -> Result<(), Error> {
        self.teleop
            .put(&TeleopCommand {
                robot: self.robot.clone(),
                origin: self.origin.clone(),
                seq: self.next(),
                stamp_ns: now_ns(),
                hand,
                clutch,
                grip,
                view_age_ms,
            })
            .await?;
        self.sent.teleop.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Sends an autonomy request.
    pub(crate) async fn request(&self, action: AutonomyAction) -> Result<(), Error> {
        self.autonomy
            .put(&AutonomyRequest {
                robot: self.robot.clone(),
                origin: self.origin.clone(),
                seq: self.next(),
                stamp_ns: now_ns(),
                action,
            })
            .await?;
        self.sent.requests.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Tells the edge the operator is there.
    pub(crate) async fn heartbeat(&self) -> Result<(), Error> {
        self.heartbeat
            .put(&Heartbeat {
                robot: self.robot.clone(),
                origin: self.origin.clone(),
                seq: self.heartbeat_seq.fetch_add(1, Ordering::Relaxed) + 1,
                stamp_ns: now_ns(),
            })
            .await?;
        self.sent.heartbeats.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Sends a heartbeat every [`HEARTBEAT_PERIOD`] in which `present` says the operator is
    /// there, for as long as it is polled: it never returns. A failed publication is counted
    /// and logged at a bounded rate but never ends it, as a bus that recovers should find the
    /// heartbeats going again; meanwhile the edge holds any pick, the safe side.
    pub(crate) async fn beat(&self, mut present: impl FnMut() -> bool) {
        let mut tick = tokio::time::interval(HEARTBEAT_PERIOD);
        // A stalled runtime sends one late beat, not a burst that would pass for presence.
        tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
        let mut logged: Option<Instant> = None;
        let mut unlogged = 0u64;
        loop {
            tick.tick().await;
            if !present() {
                continue;
            }
            if let Err(e) = self.heartbeat().await {
                self.sent.heartbeat_failures.fetch_add(1, Ordering::Relaxed);
                unlogged += 1;
                if logged.is_none_or(|at| at.elapsed() >= FAILURE_LOG_PERIOD) {
                    tracing::warn!(
                        failed = unlogged,
                        "heartbeat not sent ({e}); the edge holds a pick it supervises until \
                         heartbeats get through"
                    );
                    logged = Some(Instant::now());
                    unlogged = 0;
                }
            }
        }
    }

    /// What was sent so far.
    pub(crate) fn sent(&self) -> SentCounts {
        SentCounts {
            teleop: self.sent.teleop.load(Ordering::Relaxed),
            requests: self.sent.requests.load(Ordering::Relaxed),
            heartbeats: self.sent.heartbeats.load(Ordering::Relaxed),
            heartbeat_failures: self.sent.heartbeat_failures.load(Ordering::Relaxed),
        }
    }
}

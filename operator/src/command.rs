//! The commands an operator station sends its robot: teleop and autonomy requests, numbered
//! in one increasing sequence from 1 under the station's origin (its id and a random session
//! drawn at start) whatever device produced them, and heartbeats in a sequence of their own.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use atmas_proto::bus::Publisher;
use atmas_proto::msg::{AutonomyAction, AutonomyRequest, Heartbeat, Origin, Pose, TeleopCommand};
use atmas_proto::time::now_ns;

use crate::Error;

/// Counts of what was sent.
#[derive(Debug, Default)]
pub(crate) struct Sent {
    /// Teleop commands.
    pub(crate) teleop: AtomicU64,
    /// Autonomy requests.
    pub(crate) requests: AtomicU64,
    /// Heartbeats.
    pub(crate) heartbeats: AtomicU64,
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
    /// Commands for `robot` from station `station` on these publishers.
    pub(crate) fn new(
        robot: String,
        station: &str,
        teleop: Publisher<TeleopCommand>,
        autonomy: Publisher<AutonomyRequest>,
        heartbeat: Publisher<Heartbeat>,
    ) -> Self {
        Self {
            robot,
            // A new session starts a new sequence at the edge: a restarted station needs no
            // memory of its last run's numbers.
            origin: Origin::new(station),
            teleop: Arc::new(teleop),
            autonomy: Arc::new(autonomy),
            heartbeat: Arc::new(heartbeat),
            seq: Arc::new(AtomicU64::new(0)),
            heartbeat_seq: Arc::new(AtomicU64::new(0)),
            sent: Arc::new(Sent::default()),
        }
    }

    /// The robot commanded.
    pub(crate) fn robot(&self) -> &str {
        &self.robot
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

    /// What was sent so far: teleop commands, autonomy requests, heartbeats.
    pub(crate) fn sent(&self) -> (u64, u64, u64) {
        (
            self.sent.teleop.load(Ordering::Relaxed),
            self.sent.requests.load(Ordering::Relaxed),
            self.sent.heartbeats.load(Ordering::Relaxed),
        )
    }
}

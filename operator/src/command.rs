//! The commands an operator station sends its robot: teleop and autonomy requests, numbered
//! in one increasing sequence per kind whatever device produced them.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use atmas_proto::bus::Publisher;
use atmas_proto::msg::{AutonomyAction, AutonomyRequest, Pose, TeleopCommand};
use atmas_proto::time::now_ns;

use crate::Error;

/// Counts of what was sent.
#[derive(Debug, Default)]
pub(crate) struct Sent {
    /// Teleop commands.
    pub(crate) teleop: AtomicU64,
    /// Autonomy requests.
    pub(crate) requests: AtomicU64,
}

/// The station's two command publishers.
#[derive(Debug, Clone)]
pub(crate) struct Commands {
    robot: String,
    teleop: Arc<Publisher<TeleopCommand>>,
    autonomy: Arc<Publisher<AutonomyRequest>>,
    seq: Arc<AtomicU64>,
    sent: Arc<Sent>,
}

impl Commands {
    /// Commands for `robot` on these publishers.
    pub(crate) fn new(
        robot: String,
        teleop: Publisher<TeleopCommand>,
        autonomy: Publisher<AutonomyRequest>,
    ) -> Self {
        Self {
            robot,
            teleop: Arc::new(teleop),
            autonomy: Arc::new(autonomy),
            // Starting from the clock in µs keeps a restarted station's sequence above its
            // last run's, which the edge would refuse as stale.
            seq: Arc::new(AtomicU64::new(now_ns() / 1_000)),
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
                seq: self.next(),
                stamp_ns: now_ns(),
                action,
            })
            .await?;
        self.sent.requests.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// What was sent so far.
    pub(crate) fn sent(&self) -> (u64, u64) {
        (
            self.sent.teleop.load(Ordering::Relaxed),
            self.sent.requests.load(Ordering::Relaxed),
        )
    }
}

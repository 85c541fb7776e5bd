//! A test operator station on the bus: a hand streaming at 100 Hz, autonomy requests and a
//! 10 Hz heartbeat, all under one origin whose commands share one sequence from 1, as the
//! operator node's.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use atmas_proto::bus::Publisher;
use atmas_proto::keys::{Keys, station_port};
use atmas_proto::msg::{AutonomyAction, AutonomyRequest, Heartbeat, Origin, Pose, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio::sync::watch;

use crate::harness::PATIENCE;

pub(crate) struct Station {
    robot: String,
    origin: Origin,
    seq: Arc<AtomicU64>,
    /// How far this station's clock is ahead of the edge's, ns.
    skew_ns: u64,
    hand: watch::Sender<([f64; 3], bool)>,
    beating: Arc<AtomicBool>,
    requests: Publisher<AutonomyRequest>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Station {
    /// A station `name` driving `robot`, its hand still with the clutch released.
    pub(crate) async fn start(
        session: &zenoh::Session,
        keys: &Keys,
        robot: &str,
        name: &str,
    ) -> Self {
        Self::skewed(session, keys, robot, name, 0).await
    }

    /// A station whose clock runs `skew_ns` ahead.
    pub(crate) async fn skewed(
        session: &zenoh::Session,
        keys: &Keys,
        robot: &str,
        name: &str,
        skew_ns: u64,
    ) -> Self {
        let teleop = Publisher::declare(
            session,
            keys.from_station(robot, name, station_port::TELEOP),
        )
        .await
        .expect("teleop publisher");
        let requests = Publisher::declare_urgent(
            session,
            keys.from_station(robot, name, station_port::AUTONOMY),
        )
        .await
        .expect("request publisher");
        let heartbeat = Publisher::declare_urgent(
            session,
            keys.from_station(robot, name, station_port::HEARTBEAT),
        )
        .await
        .expect("heartbeat publisher");
        for matched in [
            teleop.wait_matched(PATIENCE).await,
            requests.wait_matched(PATIENCE).await,
            heartbeat.wait_matched(PATIENCE).await,
        ] {
            assert!(matched.expect("matching"), "the edge subscribes");
        }
        let origin = Origin::new(name);
        let seq = Arc::new(AtomicU64::new(0));
        let beating = Arc::new(AtomicBool::new(true));
        let (hand, rx) = watch::channel(([0.0, 0.0, 1.0], false));
        let stream = tokio::spawn({
            let (robot, origin, seq) = (robot.to_owned(), origin.clone(), Arc::clone(&seq));
            async move {
                let mut tick = tokio::time::interval(Duration::from_millis(10));
                loop {
                    tick.tick().await;
                    let (at, clutch) = *rx.borrow();
                    let cmd = TeleopCommand {
                        robot: robot.clone(),
                        origin: origin.clone(),
                        seq: seq.fetch_add(1, Ordering::SeqCst) + 1,
                        stamp_ns: now_ns() + skew_ns,
                        hand: Pose::at(at),
                        clutch,
                        grip: false,
                        view_age_ms: 0,
                    };
                    if teleop.put(&cmd).await.is_err() {
                        return;
                    }
                }
            }
        });
        let beat = tokio::spawn({
            let (robot, origin, beating) = (robot.to_owned(), origin.clone(), Arc::clone(&beating));
            async move {
                let mut tick = tokio::time::interval(Duration::from_millis(100));
                let mut seq = 0;
                loop {
                    tick.tick().await;
                    if !beating.load(Ordering::SeqCst) {
                        continue;
                    }
                    seq += 1;
                    let beat = Heartbeat {
                        robot: robot.clone(),
                        origin: origin.clone(),
                        seq,
                        stamp_ns: now_ns() + skew_ns,
                    };
                    if heartbeat.put(&beat).await.is_err() {
                        return;
                    }
                }
            }
        });
        Self {
            robot: robot.to_owned(),
            origin,
            seq,
            skew_ns,
            hand,
            beating,
            requests,
            tasks: vec![stream, beat],
        }
    }

    /// Moves the hand to `offset` over `seconds` with the clutch held, then lets go.
    pub(crate) async fn reach(&self, offset: [f64; 3], seconds: f64) {
        self.hold(offset, seconds).await;
        self.hand.send_modify(|(_, clutch)| *clutch = false);
    }

    /// Moves the hand from where it is to `to` (relative to where it started) over `seconds`
    /// with the clutch held, and keeps holding it.
    pub(crate) async fn hold(&self, to: [f64; 3], seconds: f64) {
        let (from, _) = *self.hand.borrow();
        let to = [to[0], to[1], 1.0 + to[2]];
        let steps = ((seconds * 100.0) as u32).max(1);
        for k in 1..=steps {
            let f = f64::from(k) / f64::from(steps);
            let s = f * f * (3.0 - 2.0 * f);
            let at: [f64; 3] = std::array::from_fn(|i| from[i] + s * (to[i] - from[i]));
            self.hand.send_replace((at, true));
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Puts the hand at `at` (relative to where the reach started) with the clutch as given.
    pub(crate) fn hand(&self, at: [f64; 3], clutch: bool) {
        self.hand
            .send_replace(([at[0], at[1], 1.0 + at[2]], clutch));
    }

    /// Sends an autonomy request in the station's sequence.
    pub(crate) async fn request(&self, action: AutonomyAction) {
        self.send(AutonomyRequest {
            robot: self.robot.clone(),
            origin: self.origin.clone(),
            seq: self.seq.fetch_add(1, Ordering::SeqCst) + 1,
            stamp_ns: now_ns() + self.skew_ns,
            action,
        })
        .await;
    }

    /// Sends `request` as it is, whatever its origin and numbers.
    pub(crate) async fn send(&self, request: AutonomyRequest) {
        self.requests.put(&request).await.expect("request sent");
    }

    /// Stops or restarts the heartbeat.
    pub(crate) fn beat(&self, on: bool) {
        self.beating.store(on, Ordering::SeqCst);
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

//! Stops always win, across the bus: against forged numbers, skewed clocks, a clutch held
//! through the stop, and an edge restart.

use std::time::Duration;

use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    AutonomyAction, AutonomyRequest, CommandKind, ControlMode, LatchState, NodeKind, Origin,
    RefusalReason, RobotState,
};
use atmas_proto::time::now_ns;

use crate::harness::*;
use crate::station::Station;

const ROBOT: &str = "panda-1";

/// An edge on one session and a second session for the stations and the observer.
struct Rig {
    keys: Keys,
    sessions: Vec<zenoh::Session>,
    states: Subscription<RobotState>,
    edge: Option<Running>,
    config: atmas_edge::EdgeConfig,
    dir: tempfile::TempDir,
}

impl Rig {
    async fn start(prefix: &str) -> Self {
        let site = unique_site(prefix);
        let keys = Keys::new(&site).expect("valid site");
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = mesh(2).await;
        let (mut config, _, _) = configs(&site, dir.path());
        config.estop_latch = Some(dir.path().join("estop").join(ROBOT));
        let states = Subscription::declare(&sessions[1], keys.port(ROBOT, port::STATE), 4096)
            .await
            .expect("subscribe");
        let mut rig = Self {
            keys,
            sessions,
            states,
            edge: None,
            config,
            dir,
        };
        rig.start_edge();
        rig
    }

    fn start_edge(&mut self) {
        let config = self.config.clone();
        self.edge = Some(spawn(&self.sessions[0], |s, stop| {
            atmas_edge::run(s, config, stop)
        }));
    }

    async fn stop_edge(&mut self) {
        if let Some(edge) = self.edge.take() {
            edge.stop().await;
        }
    }

    fn observer(&self) -> &zenoh::Session {
        &self.sessions[1]
    }

    async fn station(&self, name: &str) -> Station {
        Station::start(self.observer(), &self.keys, ROBOT, name).await
    }

    /// The next state that satisfies `wanted`, failing with `what` after a while.
    async fn until(&mut self, what: &str, wanted: impl Fn(&RobotState) -> bool) -> RobotState {
        tokio::time::timeout(PATIENCE, async {
            loop {
                let s = self.states.recv().await.expect("state stream").msg;
                if wanted(&s) {
                    return s;
                }
            }
        })
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
    }

    /// States for `seconds`.
    async fn watch(&mut self, seconds: f64) -> Vec<RobotState> {
        let mut seen = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs_f64(seconds), async {
            while let Some(d) = self.states.recv().await {
                seen.push(d.msg);
            }
        })
        .await;
        seen
    }
}

fn moved(a: &RobotState, b: &RobotState) -> f64 {
    a.joints
        .iter()
        .zip(&b.joints)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_sequence_blocks_no_one_and_another_stations_stop_wins() {
    let mut rig = Rig::start("forged").await;
    let driver = rig.station("station-1").await;
    // One forged request under the driver's own origin and one under a new one, both at the
    // largest number there is.
    for origin in [
        Origin {
            station: "station-1".into(),
            session: 0,
        },
        Origin::new("forger"),
    ] {
        driver
            .send(AutonomyRequest {
                robot: ROBOT.into(),
                origin,
                seq: u64::MAX,
                stamp_ns: now_ns(),
                action: AutonomyAction::Revoke,
            })
            .await;
    }
    driver.hold([0.08, 0.0, 0.0], 0.6).await;
    let driving = rig
        .until("the arm driven", |s| s.mode == ControlMode::Teleop)
        .await;
    let other = rig.station("station-2").await;
    other.request(AutonomyAction::EStop).await;
    let stopped = rig
        .until("the stop", |s| s.mode == ControlMode::EStop)
        .await;
    assert!(stopped.seq > driving.seq);
    // Nothing moves after the stop, whatever the driver's hand does.
    driver.hand([0.15, 0.05, 0.0], true);
    // Long enough for the driver's stream to be the last refused at least once on a loaded
    // machine, beside the other station's own refused heartbeats.
    let after = rig.watch(1.5).await;
    assert!(!after.is_empty());
    for s in &after {
        assert_eq!(s.mode, ControlMode::EStop);
        assert!(moved(s, &stopped) < 1e-9, "moved after the stop");
    }
    // Every station's teleop is refused while stopped, the driver's among them, and each
    // refusal is reported.
    let refusal = after
        .iter()
        .filter_map(|s| s.refusals.last.as_ref())
        .find(|r| r.station == "station-1")
        .expect("the driver's teleop refused");
    assert_eq!(refusal.reason, RefusalReason::EStopped);
    assert_eq!(refusal.command, CommandKind::Teleop);
    let last = after.last().expect("states");
    assert!(last.refusals.count > stopped.refusals.count);
    drop((driver, other));
    rig.stop_edge().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_whose_clock_runs_ahead_is_refused_but_can_still_stop() {
    let mut rig = Rig::start("skew").await;
    let skewed = Station::skewed(
        rig.observer(),
        &rig.keys,
        ROBOT,
        "station-fast",
        10_000_000_000,
    )
    .await;
    let refused = rig
        .until("the skewed teleop refused", |s| {
            s.refusals
                .last
                .as_ref()
                .is_some_and(|r| r.station == "station-fast")
        })
        .await;
    assert_eq!(
        refused.refusals.last.expect("refusal").reason,
        RefusalReason::FromFuture
    );
    skewed.request(AutonomyAction::EStop).await;
    rig.until("the stop", |s| s.mode == ControlMode::EStop)
        .await;
    drop(skewed);
    rig.stop_edge().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_clear_nothing_moves_until_the_clutch_is_pressed_again_and_the_latch_survives_a_restart()
 {
    let mut rig = Rig::start("latch").await;
    let latch = rig.config.estop_latch.clone().expect("a latch file");
    let op = rig.station("station-1").await;
    op.request(AutonomyAction::EStop).await;
    let stopped = rig
        .until("the stop", |s| s.mode == ControlMode::EStop)
        .await;
    let stop = stopped.estop.expect("the stop in the state");
    assert_eq!(
        stop.latch,
        LatchState::Written,
        "the latch is on disk once the stop is reported"
    );
    assert!(latch.exists());

    // A restarted edge comes up stopped.
    rig.stop_edge().await;
    rig.start_edge();
    let first = rig
        .until("the new edge's first state", |s| s.seq <= 5)
        .await;
    assert_eq!(first.mode, ControlMode::EStop);
    assert_eq!(first.estop, Some(stop), "the same stop, still written");

    // The hand moves with the clutch held through the clear: nothing moves.
    op.hold([0.05, 0.0, 0.0], 0.3).await;
    op.request(AutonomyAction::ClearEStop { stop: stop.id })
        .await;
    let cleared = rig
        .until("the clear", |s| s.mode != ControlMode::EStop)
        .await;
    assert!(
        !latch.exists(),
        "the latch is gone once the clear is reported"
    );
    op.hold([0.10, 0.0, 0.0], 0.3).await;
    for s in rig.watch(0.3).await {
        assert!(moved(&s, &cleared) < 1e-9, "moved without a fresh press");
        assert_ne!(s.mode, ControlMode::Teleop);
    }
    // Released and pressed anew: the arm follows.
    op.hand([0.10, 0.0, 0.0], false);
    tokio::time::sleep(Duration::from_millis(50)).await;
    op.hand([0.10, 0.0, 0.0], true);
    tokio::time::sleep(Duration::from_millis(50)).await;
    op.hold([0.15, 0.0, 0.0], 0.3).await;
    let driven = rig
        .until("the arm driven", |s| {
            s.mode == ControlMode::Teleop && moved(s, &cleared) > 1e-3
        })
        .await;
    assert!(driven.ee.position[0] > cleared.ee.position[0]);
    drop(op);
    rig.stop_edge().await;
    drop(rig.dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_whose_latch_cannot_be_written_says_so_and_is_not_cleared_until_it_is() {
    let mut rig = Rig::start("unlatched").await;
    let mut health = HealthWatch::new(rig.observer(), &rig.keys).await;
    let latch = rig.config.estop_latch.clone().expect("a latch file");
    let dir = latch.parent().expect("the latch's directory").to_owned();
    rig.until("the edge's first state", |_| true).await;
    // The latch's directory becomes a file: no one, root included, can write the latch.
    std::fs::remove_dir_all(&dir).ok();
    std::fs::write(&dir, "in the way").expect("a file where the directory was");
    let op = rig.station("station-1").await;
    op.request(AutonomyAction::EStop).await;
    let stopped = rig
        .until("the stop, not written", |s| {
            s.estop.is_some_and(|e| e.latch == LatchState::NotWritten)
        })
        .await;
    let stop = stopped.estop.expect("the stop").id;
    op.request(AutonomyAction::ClearEStop { stop }).await;
    health
        .until(NodeKind::Edge, ROBOT, "the clear refused", |h| {
            h.counter("autonomy.rejected.not_latched") == 1
        })
        .await;
    for s in rig.watch(0.2).await {
        assert_eq!(s.mode, ControlMode::EStop, "cleared before it was written");
    }
    // Writable again: the next state's latch is on disk, and a clear sent as soon as a state
    // says so is taken.
    std::fs::remove_file(&dir).expect("the file out of the way");
    std::fs::create_dir(&dir).expect("the directory back");
    rig.until("the stop written", |s| {
        s.estop
            .is_some_and(|e| e.id == stop && e.latch == LatchState::Written)
    })
    .await;
    assert!(latch.exists());
    op.request(AutonomyAction::ClearEStop { stop }).await;
    rig.until("the clear", |s| s.mode != ControlMode::EStop)
        .await;
    drop(op);
    rig.stop_edge().await;
    drop(rig.dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn atmas_stop_stops_from_anywhere_and_its_clear_names_the_stop_and_waits_for_control() {
    use atmas_operator::remote;
    let mut rig = Rig::start("remote").await;
    let cell = atmas_operator::OperatorConfig {
        site: rig.keys.site().to_owned(),
        id: "cell-2".into(),
        robot: ROBOT.into(),
        ..atmas_operator::OperatorConfig::default()
    };
    let driver = rig.station("station-1").await;
    driver.hold([0.05, 0.0, 0.0], 0.3).await;
    let driving = rig
        .until("the arm driven", |s| s.mode == ControlMode::Teleop)
        .await;
    assert_eq!(driving.control.as_deref(), Some("station-1"));

    // A second person in the cell stops it while station-1 drives.
    let stop = remote::stop(rig.observer(), &cell, None)
        .await
        .expect("stopped");
    let stopped = rig
        .until("the stop", |s| s.mode == ControlMode::EStop)
        .await;
    assert_eq!(stopped.estop.map(|e| e.id), Some(stop));
    // Their clear is not theirs to give while station-1 is in control.
    match remote::clear(rig.observer(), &cell, None, stop).await {
        Err(atmas_operator::Error::Refused { reason }) => assert_eq!(reason, "not_in_control"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    // Station-1 goes: nobody is in control, and a clear naming an earlier stop undoes nothing.
    drop(driver);
    rig.until("control free", |s| s.control.is_none()).await;
    match remote::clear(rig.observer(), &cell, None, stop - 1).await {
        Err(atmas_operator::Error::Refused { reason }) => assert_eq!(reason, "stale_clear"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    remote::clear(rig.observer(), &cell, None, stop)
        .await
        .expect("cleared");
    let cleared = rig
        .until("the clear", |s| s.mode != ControlMode::EStop)
        .await;
    assert_eq!(cleared.estop, None);
    rig.stop_edge().await;
}

//! Variable Autonomy across the bus: the operator's reach is predicted by the cloud, the grant
//! goes to the edge, and the edge picks the item on its own, holding when the cloud is lost.

use std::time::Duration;

use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    Autonomy, AutonomyAction, AutonomyRequest, ControlMode, HoldReason, IntentUpdate, Origin, Pose,
    RobotState, Scene, SceneRequest, TeleopCommand,
};
use atmas_proto::time::now_ns;
use tokio::sync::watch;

use crate::harness::*;

const ROBOT: &str = "panda-1";
const BOTTLE: atmas_proto::msg::GoalId = 2;

/// A test operator: its hand streams at 100 Hz, and the test moves it.
struct Operator {
    hand: watch::Sender<([f64; 3], bool)>,
    requests: Publisher<AutonomyRequest>,
    task: tokio::task::JoinHandle<()>,
}

impl Operator {
    async fn start(session: &zenoh::Session, keys: &Keys) -> Self {
        let teleop = Publisher::<TeleopCommand>::declare(session, keys.robot(ROBOT, Topic::Teleop))
            .await
            .expect("teleop publisher");
        let requests =
            Publisher::<AutonomyRequest>::declare(session, keys.robot(ROBOT, Topic::Autonomy))
                .await
                .expect("request publisher");
        assert!(teleop.wait_matched(PATIENCE).await.expect("matching"));
        assert!(requests.wait_matched(PATIENCE).await.expect("matching"));
        let (hand, rx) = watch::channel(([0.0, 0.0, 1.0], false));
        let task = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            let mut seq = now_ns() / 1_000;
            loop {
                tick.tick().await;
                let (at, clutch) = *rx.borrow();
                seq += 1;
                let cmd = TeleopCommand {
                    robot: ROBOT.into(),
                    origin: Origin {
                        station: "tester".into(),
                        session: 1,
                    },
                    seq,
                    stamp_ns: now_ns(),
                    hand: Pose::at(at),
                    clutch,
                    grip: false,
                    view_age_ms: 0,
                };
                if teleop.put(&cmd).await.is_err() {
                    return;
                }
            }
        });
        Self {
            hand,
            requests,
            task,
        }
    }

    /// Moves the hand by `offset` over `seconds` with the clutch held, then lets go.
    async fn reach(&self, offset: [f64; 3], seconds: f64) {
        let steps = (seconds * 100.0) as u32;
        for k in 1..=steps {
            let f = f64::from(k) / f64::from(steps);
            let s = f * f * (3.0 - 2.0 * f);
            let at = [s * offset[0], s * offset[1], 1.0 + s * offset[2]];
            self.hand.send_replace((at, true));
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        self.hand.send_modify(|(_, clutch)| *clutch = false);
    }

    async fn request(&self, action: AutonomyAction) {
        self.requests
            .put(&AutonomyRequest {
                robot: ROBOT.into(),
                origin: Origin {
                    station: "tester".into(),
                    session: 1,
                },
                seq: now_ns() / 1_000,
                stamp_ns: now_ns(),
                action,
            })
            .await
            .expect("request sent");
    }
}

impl Drop for Operator {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Waits for a state from `states` that satisfies `wanted`.
async fn state_where(
    states: &mut Subscription<RobotState>,
    what: &str,
    wanted: impl Fn(&RobotState) -> bool,
) -> RobotState {
    tokio::time::timeout(Duration::from_secs(40), async {
        loop {
            let s = states.recv().await.expect("state stream").msg;
            if wanted(&s) {
                return s;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

/// Reaches towards the bottle until the cloud predicts it, then grants autonomy.
async fn reach_and_grant(
    operator: &Operator,
    intents: &mut Subscription<IntentUpdate>,
    states: &mut Subscription<RobotState>,
) {
    operator.reach([0.12, 0.0, -0.03], 1.5).await;
    tokio::time::timeout(PATIENCE, async {
        loop {
            let i = intents.recv().await.expect("intent stream").msg;
            if i.predicted == Some(BOTTLE) && i.confidence >= 0.6 {
                return;
            }
        }
    })
    .await
    .expect("the cloud predicts the bottle");
    operator.request(AutonomyAction::Grant).await;
    let s = state_where(states, "the pick to start", |s| {
        matches!(
            s.autonomy,
            Autonomy::Executing { .. } | Autonomy::Refused { .. }
        )
    })
    .await;
    assert!(
        matches!(s.autonomy, Autonomy::Executing { goal: BOTTLE, .. }),
        "{:?}",
        s.autonomy
    );
}

/// A cloud and an edge on their own sessions, and a third session that watches the robot.
struct Rig {
    keys: Keys,
    sessions: Vec<zenoh::Session>,
    states: Subscription<RobotState>,
    intents: Subscription<IntentUpdate>,
    cloud: Running,
    edge: Running,
    _dir: tempfile::TempDir,
}

impl Rig {
    async fn start(prefix: &str) -> Self {
        let site = unique_site(prefix);
        let keys = Keys::new(&site).expect("valid site");
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = mesh(3).await;
        let (edge, cloud, _) = configs(&site, dir.path());
        let observer = &sessions[2];
        let states =
            Subscription::<RobotState>::declare(observer, keys.robot(ROBOT, Topic::State), 4096)
                .await
                .expect("subscribe");
        let intents =
            Subscription::<IntentUpdate>::declare(observer, keys.robot(ROBOT, Topic::Intent), 4096)
                .await
                .expect("subscribe");
        let cloud = spawn(&sessions[0], |s, stop| atmas_cloud::run(s, cloud, stop));
        let edge = spawn(&sessions[1], |s, stop| atmas_edge::run(s, edge, stop));
        Self {
            keys,
            sessions,
            states,
            intents,
            cloud,
            edge,
            _dir: dir,
        }
    }

    fn observer(&self) -> &zenoh::Session {
        &self.sessions[2]
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_granted_pick_puts_the_predicted_item_in_the_bin() {
    let mut rig = Rig::start("pick").await;

    // A late joiner asks the edge for its scene.
    let scene: Scene = eventually("the scene answered", || async {
        bus::query(
            rig.observer(),
            &rig.keys.robot(ROBOT, Topic::Scene),
            &SceneRequest {},
            Duration::from_secs(2),
        )
        .await
        .ok()
    })
    .await;
    assert_eq!(scene.goals.len(), 3);
    assert_eq!((scene.camera.width, scene.camera.height), (640, 480));

    let operator = Operator::start(rig.observer(), &rig.keys).await;
    reach_and_grant(&operator, &mut rig.intents, &mut rig.states).await;
    let done = state_where(&mut rig.states, "the bottle in the bin", |s| {
        s.world.as_ref().is_some_and(|w| w.in_bin.contains(&BOTTLE))
    })
    .await;
    assert_eq!(done.world.expect("simulated").collisions, 0);
    let back = state_where(&mut rig.states, "control back", |s| {
        s.autonomy == Autonomy::Off
    })
    .await;
    assert_eq!(back.mode, ControlMode::Idle);

    drop(operator);
    rig.edge.stop().await;
    rig.cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn losing_the_cloud_mid_pick_holds_the_arm() {
    let mut rig = Rig::start("cloudloss").await;
    let operator = Operator::start(rig.observer(), &rig.keys).await;
    reach_and_grant(&operator, &mut rig.intents, &mut rig.states).await;

    bus::close(&rig.sessions[0], PATIENCE).await;
    let held = state_where(&mut rig.states, "the hold", |s| s.autonomy == Autonomy::Off).await;
    assert_eq!(held.mode, ControlMode::Hold(HoldReason::SupervisorLost));
    assert!(held.world.expect("simulated").in_bin.is_empty());
    drop(rig.cloud);
    drop(operator);
    rig.edge.stop().await;
}

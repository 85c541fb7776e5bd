//! ROS 2 robots, cameras and tools over rmw_zenoh's wire. The robot's machine is a router with
//! rmw_zenohd's settings on loopback, its ROS nodes peers of it; the edge and the operator are
//! its clients, through a ROS 2 session apart from the ATMAS one. Here the edge drives a fake
//! ros2_control robot that publishes joint states at 500 Hz and follows position commands with
//! second-order joints: teleop moves it, a VA pick runs on it, stale joint states hold it and an
//! e-stop at full speed is a controlled stop and then a hold; with a joint trajectory
//! controller, teleop moves it too.
//! The operator tracks a hand through ROS 2, and `camera` gives the edge a ROS 2 stereo camera.

mod camera;

use std::time::{Duration, Instant};

use atmas_edge::{DriverConfig, Ros2Command, Ros2Config};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    Autonomy, AutonomyAction, ControlMode, HoldReason, IntentUpdate, PickPhase, RobotState,
};
use atmas_ros2::Context;
use atmas_ros2::fake::{Controller, FakeRobot, Machine, Running as FakeArm};

use crate::harness::*;
use crate::station::Station;

const ROBOT: &str = "panda-1";

/// The robot's ROS 2 machine on loopback, and a ROS node's context on it.
pub(crate) struct RosMachine {
    pub(crate) machine: Machine,
    pub(crate) node: Context,
}

impl RosMachine {
    pub(crate) async fn start() -> Self {
        let machine = Machine::start(free_port())
            .await
            .expect("rmw_zenohd's router");
        let node = Context::open(&machine.node())
            .await
            .expect("a ROS node's session");
        Self { machine, node }
    }

    pub(crate) async fn stop(self) {
        self.node.close().await;
        self.machine.stop().await;
    }
}

/// A cloud and an edge with the ROS 2 driver on sessions of their own, a third that watches,
/// and the fake robot on the robot's ROS 2 machine.
struct Rig {
    keys: Keys,
    sessions: Vec<zenoh::Session>,
    states: Subscription<RobotState>,
    intents: Subscription<IntentUpdate>,
    arm: FakeArm,
    nodes: Vec<Running>,
    ros: RosMachine,
    _dir: tempfile::TempDir,
}

impl Rig {
    async fn start(prefix: &str, command: Ros2Command) -> Self {
        Self::with_order(prefix, command, None).await
    }

    /// The rig with the fake robot's controller taking its joints in `order` (indices of
    /// panda_joint1..7), which the edge is told.
    async fn with_order(prefix: &str, command: Ros2Command, order: Option<&[usize]>) -> Self {
        let site = unique_site(prefix);
        let keys = Keys::new(&site).expect("valid site");
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = mesh(3).await;
        let ros = RosMachine::start().await;
        let (mut edge, cloud, _) = configs(&site, dir.path());
        let ready = ready_joints(&edge);
        let controller = match &command {
            Ros2Command::Position { topic, .. } => Controller::Position(topic.clone()),
            Ros2Command::Trajectory { topic, .. } => Controller::Trajectory(topic.clone()),
        };
        let mut robot = FakeRobot::panda(ready, controller);
        let mut command = command;
        if let Some(order) = order {
            robot = robot.reordered(order);
            command = command.in_order(robot.joints.clone());
        }
        let arm = robot.start(&ros.node).await.expect("the fake robot");
        edge.ros2 = ros.machine.client();
        // A real arm always has its latch: this test's own.
        edge.estop_latch = Some(dir.path().join("estop"));
        edge.driver = DriverConfig::Ros2(Ros2Config {
            command,
            // A loaded two-core machine runs the fake robot's thread late now and then.
            stale_after_ms: 250,
            ..Ros2Config::default()
        });
        let observer = &sessions[2];
        let states = Subscription::declare(observer, keys.port(ROBOT, port::STATE), 4096)
            .await
            .expect("subscribe");
        let intents = Subscription::declare(observer, keys.port(ROBOT, port::INTENT), 4096)
            .await
            .expect("subscribe");
        let cloud = spawn(&sessions[0], |s, stop| atmas_cloud::run(s, cloud, stop));
        let edge = spawn(&sessions[1], |s, stop| atmas_edge::run(s, edge, stop));
        Self {
            keys,
            sessions,
            states,
            intents,
            arm,
            nodes: vec![edge, cloud],
            ros,
            _dir: dir,
        }
    }

    async fn station(&self) -> Station {
        Station::start(&self.sessions[2], &self.keys, ROBOT, "s1").await
    }

    async fn until(&mut self, what: &str, wanted: impl Fn(&RobotState) -> bool) -> RobotState {
        let mut last = None;
        let found = tokio::time::timeout(PATIENCE, async {
            loop {
                let s = self.states.recv().await.expect("state stream").msg;
                if wanted(&s) {
                    return s;
                }
                last = Some(s);
            }
        })
        .await;
        found.unwrap_or_else(|_| {
            let last = last.map(|s| (s.mode, s.ee.position, s.autonomy, s.refusals.count));
            panic!("timed out waiting for {what}; last (mode, tool, autonomy, refusals): {last:?}")
        })
    }

    /// The edge's health reports, from now.
    async fn health(&self) -> Subscription<atmas_proto::msg::NodeHealth> {
        Subscription::declare(
            &self.sessions[2],
            self.keys
                .health_port(atmas_proto::msg::NodeKind::Edge, ROBOT),
            64,
        )
        .await
        .expect("health")
    }

    /// Commands the fake robot takes in `window`.
    async fn commands_in(&self, window: Duration) -> u64 {
        let before = self.arm.commands();
        tokio::time::sleep(window).await;
        self.arm.commands() - before
    }

    async fn stop(self) {
        for node in self.nodes {
            node.stop().await;
        }
        drop(self.arm);
        self.ros.stop().await;
    }
}

/// The first of the edge's health reports counting more than `over` commands sent.
async fn commands_sent(
    health: &mut Subscription<atmas_proto::msg::NodeHealth>,
    over: u64,
) -> atmas_proto::msg::NodeHealth {
    tokio::time::timeout(PATIENCE, async {
        loop {
            let r = health.recv().await.expect("open").msg;
            if r.counter("driver.ros2.commands_sent") > over {
                return r;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no report of over {over} commands sent"))
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

async fn teleop_moves_it(rig: &mut Rig) {
    let first = rig.until("a state from the fake robot", |_| true).await;
    let joints_before = rig.arm.joints();
    let station = rig.station().await;
    station.reach([0.1, 0.0, 0.0], 1.5).await;
    let moved = rig
        .until("the tool 5 cm further on", |s| {
            distance(s.ee.position, first.ee.position) > 0.05
        })
        .await;
    assert!(moved.joints.iter().all(|q| q.is_finite()));
    let turned: f64 = rig
        .arm
        .joints()
        .iter()
        .zip(&joints_before)
        .map(|(a, b)| (a - b).abs())
        .sum();
    assert!(
        turned > 0.05,
        "the fake arm's joints turned {turned} rad in all"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleop_moves_a_ros2_control_arm_and_stale_joint_states_hold_it() {
    let mut rig = Rig::start("ros2-teleop", Ros2Command::default()).await;
    let mut health = rig.health().await;
    teleop_moves_it(&mut rig).await;
    // The driver's counts are in the edge's health report.
    let report = commands_sent(&mut health, 0).await;
    assert!(report.counter("driver.ros2.states_taken") > 0);
    assert_eq!(report.counter("driver.ros2.states_missing_joint"), 0);
    assert!(
        report
            .counters
            .iter()
            .any(|c| c.name == "driver.ros2.state_age_us.p99"),
        "the state-to-command latency"
    );
    assert!(
        rig.commands_in(Duration::from_millis(300)).await > 50,
        "a position command every tick"
    );
    rig.arm.pause_states(true);
    rig.until("a hold for stale joint states", |s| {
        s.mode == ControlMode::Hold(HoldReason::DriverFault)
    })
    .await;
    // Stopped and held where it stopped: its stop pose is commanded, and it stays there.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let held = rig.arm.joints();
    assert!(rig.commands_in(Duration::from_millis(300)).await > 50);
    assert!(furthest(&rig.arm.joints(), &held) < 1e-3, "held still");
    rig.arm.pause_states(false);
    rig.until("the driver measuring again", |s| {
        s.mode != ControlMode::Hold(HoldReason::DriverFault)
    })
    .await;
    rig.stop().await;
}

/// The largest joint difference between `a` and `b`.
/// Where the simulator of `edge` would start: the tool at the layout's start point.
pub(crate) fn ready_joints(edge: &atmas_edge::EdgeConfig) -> Vec<f64> {
    edge.build_driver()
        .expect("a simulator")
        .arm()
        .expect("an arm")
        .joints()
        .to_vec()
}

fn furthest(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_at_full_teleop_speed_is_a_controlled_stop_then_a_hold() {
    let mut rig = Rig::start("ros2-estop", Ros2Command::default()).await;
    let mut health = rig.health().await;
    rig.until("a state from the fake robot", |_| true).await;
    let station = rig.station().await;
    // The clutch pressed, then the hand far ahead at once: the tool goes at the teleop speed
    // limit.
    station.hand([0.0, 0.0, 0.0], true);
    rig.until("the arm driven", |s| s.mode == ControlMode::Teleop)
        .await;
    station.hand([0.3, 0.0, 0.0], true);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let speed = rig
        .arm
        .velocities()
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max);
    assert!(
        speed > 0.1,
        "the arm moves fast when stopped: {speed} rad/s"
    );
    rig.arm.peak_accelerations();
    station.request(AutonomyAction::EStop).await;
    let stopped = rig
        .until("the e-stop", |s| s.mode == ControlMode::EStop)
        .await;
    let planned = tokio::time::timeout(PATIENCE, async {
        loop {
            let r = health.recv().await.expect("open").msg;
            if r.counter("driver.ros2.stops") > 0 {
                return r;
            }
        }
    })
    .await
    .expect("the stop reported");
    let duration = Duration::from_millis(planned.counter("driver.ros2.last_stop.duration_ms"));
    let travel = planned.counter("driver.ros2.last_stop.travel_mrad") as f64 * 1e-3;
    assert!(
        travel > 0.0 && duration > Duration::ZERO,
        "{duration:?} {travel}"
    );
    // At rest within the planned time (and a little for the arm's own lag), never further
    // than the planned travel from where it was measured when the stop began.
    tokio::time::sleep(duration + Duration::from_millis(300)).await;
    let rest = rig.arm.joints();
    let still = rig
        .arm
        .velocities()
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max);
    assert!(still < 0.01, "still moving at {still} rad/s");
    let went = furthest(&rest, &stopped.joints);
    assert!(went <= travel + 0.01, "went {went} rad, {travel} planned");
    // Decelerated within the limits the stop was planned for (the Panda's defaults, half of
    // what the fake arm can do). The arm's position loop, critically damped, overshoots a
    // step in the commanded acceleration by 13.5 %; from accelerating at the limit to braking
    // at it is a step of twice the limit, so up to 1.27 times it. A command that jumped to a
    // stop pose would have the arm brake at its own limit, twice these, all the way.
    let limits = atmas_edge::ArmModel::Panda.max_acceleration();
    let peak = rig.arm.peak_accelerations();
    for (i, (p, a)) in peak.iter().zip(limits).enumerate() {
        assert!(
            *p <= a * 1.5,
            "joint {} braked at {p} rad/s², its limit {a}",
            i + 1
        );
    }
    // And held there: commanded, not left to the controller's last target.
    assert!(rig.commands_in(Duration::from_millis(300)).await > 50);
    assert!(furthest(&rig.arm.joints(), &rest) < 1e-3, "held still");
    station.hand([0.3, 0.0, 0.0], false);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_va_pick_runs_on_a_ros2_control_arm() {
    let mut rig = Rig::start("ros2-pick", Ros2Command::default()).await;
    rig.until("a state from the fake robot", |_| true).await;
    let station = rig.station().await;
    let (intents, states) = (&mut rig.intents, &mut rig.states);
    crate::autonomy::reach_and_grant(&station, intents, states).await;
    let before = rig.arm.joints();
    let carrying = rig
        .until("the pick carrying its item to the bin", |s| {
            matches!(
                s.autonomy,
                Autonomy::Executing {
                    phase: PickPhase::ToBin,
                    ..
                }
            )
        })
        .await;
    assert!(carrying.joints.iter().all(|q| q.is_finite()));
    let done = rig
        .until("the pick done, control back", |s| {
            s.autonomy == Autonomy::Off && s.mode != ControlMode::Autonomous
        })
        .await;
    // Out of the shelf and over to the bin: the fake arm went there.
    let turned: f64 = rig
        .arm
        .joints()
        .iter()
        .zip(&before)
        .map(|(a, b)| (a - b).abs())
        .sum();
    assert!(turned > 0.2, "the fake arm followed the pick: {turned} rad");
    assert!(furthest(&rig.arm.joints(), &done.joints) < 0.05);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleop_moves_an_arm_under_a_joint_trajectory_controller_and_a_stop_holds_it_at_rest() {
    use atmas_ros2::msg::JointTrajectory;
    use std::sync::{Arc, Mutex};

    let topic = "/joint_trajectory_controller/joint_trajectory";
    let mut rig = Rig::start("ros2-trajectory", Ros2Command::trajectory(topic)).await;
    // What the controller is sent, as a second subscriber on the robot's machine hears it.
    let last: Arc<Mutex<Option<JointTrajectory>>> = Arc::default();
    let node = atmas_ros2::Node::new(&rig.ros.node, "listener")
        .await
        .expect("a node");
    let _heard = node
        .subscription::<JointTrajectory>(topic, atmas_ros2::qos::Qos::reliable(10), {
            let last = Arc::clone(&last);
            move |r| *last.lock().expect("not poisoned") = Some(r.msg)
        })
        .await
        .expect("subscribed");
    teleop_moves_it(&mut rig).await;
    let moving = last.lock().expect("not poisoned").clone().expect("heard");
    assert!(
        moving.points[0].velocities.is_empty(),
        "a moving target leaves the velocities to the controller"
    );
    let station = rig.station().await;
    station.request(AutonomyAction::EStop).await;
    rig.until("the e-stop", |s| s.mode == ControlMode::EStop)
        .await;
    // Past the controlled stop: its pose, held as one point at rest.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let held = last.lock().expect("not poisoned").clone().expect("heard");
    let point = &held.points[0];
    assert_eq!(
        point.velocities,
        vec![0.0; point.positions.len()],
        "{held:?}"
    );
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_position_controller_whose_joints_are_in_another_order_is_commanded_in_that_order() {
    // A forward command controller takes data[i] for the i-th joint of its own `joints:` list.
    let order = [3, 0, 6, 1, 5, 2, 4];
    let mut rig = Rig::with_order("ros2-order", Ros2Command::default(), Some(&order)).await;
    let mut health = rig.health().await;
    teleop_moves_it(&mut rig).await;
    // Commanded in the chain's order instead, each joint would be sent another's target, and
    // the arm's lag behind its command would be a driver fault within a tick.
    let report = commands_sent(&mut health, 500).await;
    assert_eq!(report.counter("control.driver_faults"), 0);
    assert_eq!(rig.arm.refused(), 0);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_with_other_joints_or_none_at_all_or_no_latch_is_a_start_error_that_says_so() {
    let site = unique_site("ros2-wrong-arm");
    let dir = tempfile::tempdir().expect("temp dir");
    let sessions = mesh(1).await;
    let ros = RosMachine::start().await;
    let (mut edge, _, _) = configs(&site, dir.path());
    edge.ros2 = ros.machine.client();
    edge.estop_latch = Some(dir.path().join("estop"));
    edge.driver = DriverConfig::Ros2(Ros2Config::default());
    let run = |edge: atmas_edge::EdgeConfig| {
        let session = sessions[0].clone();
        async move {
            tokio::time::timeout(
                PATIENCE,
                atmas_edge::run(session, edge, std::future::pending()),
            )
            .await
            .expect("the edge gives up in time")
            .expect_err("no Panda to drive")
            .to_string()
        }
    };
    // A real arm with no latch it can write does not start at all.
    let blocked = dir.path().join("a file");
    std::fs::write(&blocked, "not a directory").expect("written");
    let unlatched = run(atmas_edge::EdgeConfig {
        estop_latch: Some(blocked.join("estop")),
        ..edge.clone()
    })
    .await;
    assert!(
        unlatched.contains("needs an e-stop latch it can write"),
        "{unlatched}"
    );
    // Nothing publishes joint states: that is what the error says, from the ROS 2 graph.
    let none = run(edge.clone()).await;
    assert!(
        none.contains("no joint states taken on /joint_states")
            && none.contains("nothing publishes /joint_states"),
        "{none}"
    );
    // An FR3 where a Panda was configured: the names it has.
    let fr3 = FakeRobot::fr3(
        atmas_ros2::tool::FR3_READY.to_vec(),
        Controller::Position("/forward_position_controller/commands".into()),
    )
    .start(&ros.node)
    .await
    .expect("a fake FR3");
    let wrong = run(edge).await;
    assert!(
        wrong.contains("\"fr3_joint1\"") && wrong.contains("without the chain's [\"panda_joint1\""),
        "{wrong}"
    );
    drop(fr3);
    ros.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_tracked_through_ros2_drives_the_robot_and_losing_it_holds_the_arm() {
    use atmas_operator::{InputConfig, TrackerConfig};
    use atmas_ros2::Node;
    use atmas_ros2::msg::{Joy, Point, Pose, PoseStamped};
    use atmas_ros2::qos::Qos;

    let site = unique_site("ros2-tracker");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let sessions = mesh(3).await;
    let ros = RosMachine::start().await;
    let (edge, _, mut operator) = configs(&site, dir.path());
    operator.console.enabled = false;
    operator.input = InputConfig::Tracker(TrackerConfig::default());
    operator.ros2 = ros.machine.client();
    let mut states = Subscription::declare(&sessions[2], keys.port(ROBOT, port::STATE), 4096)
        .await
        .expect("subscribe");
    let edge = spawn(&sessions[0], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&sessions[1], |s, stop| {
        atmas_operator::run(s, operator, stop)
    });
    // The mocap bridge and the controller's joy node, as ROS 2 publishes them.
    let bridge = Node::new(&ros.node, "mocap_bridge").await.expect("a node");
    let poses = bridge
        .publisher::<PoseStamped>("/hand/pose", Qos::sensor_data())
        .await
        .expect("pose publisher");
    let joy = bridge
        .publisher::<Joy>("/joy", Qos::sensor_data())
        .await
        .expect("joy publisher");
    let first = tokio::time::timeout(PATIENCE, states.recv())
        .await
        .expect("a state")
        .expect("open")
        .msg;
    for k in 0..=150 {
        let x = 0.1 * f64::from(k) / 150.0;
        let pose = PoseStamped {
            pose: Pose {
                position: Point { x, y: 0.0, z: 1.0 },
                ..Pose::default()
            },
            ..PoseStamped::default()
        };
        poses.put(&pose).expect("pose");
        joy.put(&Joy {
            buttons: vec![1, 0],
            ..Joy::default()
        })
        .expect("joy");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let deadline = Instant::now() + PATIENCE;
    let mut moved = 0.0;
    while moved < 0.05 {
        assert!(Instant::now() < deadline, "the tool moved only {moved} m");
        let s = states.recv().await.expect("open").msg;
        moved = distance(s.ee.position, first.ee.position);
    }
    // The tracker goes quiet: no hand, no heartbeat, and the edge holds the arm.
    tokio::time::timeout(PATIENCE, async {
        loop {
            let s = states.recv().await.expect("open").msg;
            if s.mode == ControlMode::Hold(HoldReason::Deadman) {
                return;
            }
        }
    })
    .await
    .expect("a hold once the tracker is lost");
    drop((poses, joy, bridge));
    operator.stop().await;
    edge.stop().await;
    ros.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulated_arm_shows_in_ros2_as_joint_states() {
    use atmas_edge::JointStatesOut;
    use atmas_ros2::Node;
    use atmas_ros2::msg::JointState;
    use atmas_ros2::qos::Qos;

    let site = unique_site("ros2-joint-states");
    let dir = tempfile::tempdir().expect("temp dir");
    let sessions = mesh(2).await;
    let ros = RosMachine::start().await;
    let (mut edge, _, _) = configs(&site, dir.path());
    edge.ros2_joint_states = Some(JointStatesOut::default());
    edge.ros2 = ros.machine.client();
    let keys = Keys::new(&site).expect("valid site");
    let mut states = Subscription::declare(&sessions[1], keys.port(ROBOT, port::STATE), 4096)
        .await
        .expect("subscribe");
    let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
    // RViz's side: a ROS 2 node subscribing to /joint_states.
    let rviz = Node::new(&ros.node, "rviz").await.expect("a node");
    let _sub = rviz
        .subscription::<JointState>("/joint_states", Qos::reliable(10), move |r| {
            let _ = tx.try_send(r.msg);
        })
        .await
        .expect("subscription");
    let edge = spawn(&sessions[0], |s, stop| atmas_edge::run(s, edge, stop));
    let state = tokio::time::timeout(PATIENCE, states.recv())
        .await
        .expect("a state")
        .expect("open")
        .msg;
    let shown = tokio::time::timeout(PATIENCE, rx.recv())
        .await
        .expect("a joint state in ROS 2")
        .expect("open");
    let names: Vec<String> = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    assert_eq!(shown.name, names);
    assert_eq!(shown.position.len(), 7);
    // The arm is still: what ROS 2 sees is where the edge says it is.
    for (a, b) in shown.position.iter().zip(&state.joints) {
        assert!(
            (a - b).abs() < 1e-6,
            "{:?} vs {:?}",
            shown.position,
            state.joints
        );
    }
    assert!(shown.header.stamp.to_ns().is_some_and(|ns| ns > 0));
    edge.stop().await;
    ros.stop().await;
}

//! The ROS 2 robot driver: a real arm under ros2_control, over rmw_zenoh on the same Zenoh
//! network as the edge.
//!
//! Joint positions come from a `JointState` topic, matched by name to the URDF chain (in any
//! order; joints the chain does not have are ignored). Each tick's targets go to a
//! ros2_control controller: a forward position controller (`Float64MultiArray`, streamed at
//! the loop's rate) or a joint trajectory controller (`JointTrajectory`, one point a short
//! horizon ahead). Joint states older than the limit make a driver fault: the loop holds the
//! arm and says so. An e-stop stops the command stream (the controller keeps its last
//! target); nothing is called that could not be undone.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use atmas_proto::msg::{ControlMode, Gripper};
use atmas_ros2::msg::{
    Duration as RosDuration, Float64MultiArray, Header, JointState, JointTrajectory,
    JointTrajectoryPoint,
};
use atmas_ros2::qos::Qos;
use atmas_ros2::{Node, Publisher, Subscription};
use serde::{Deserialize, Serialize};
use zenoh::Session;

use crate::driver::{Arm, Driver, Fault, Measurement};
use crate::error::Error;
use crate::kinematics::chain::Chain;
use crate::kinematics::pose::pose;
use crate::sim::world::World;

use super::lock;

/// Commands whose state age the latency figures are taken over.
const AGES: usize = 1000;

/// How long the driver waits for the robot's first joint state.
const FIRST_STATE_WITHIN: Duration = Duration::from_secs(5);

/// Where the robot is commanded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "controller", rename_all = "snake_case", deny_unknown_fields)]
pub enum Ros2Command {
    /// A forward position controller (`forward_command_controller/ForwardCommandController`
    /// on position interfaces): the joint targets each tick.
    Position {
        /// Its command topic.
        #[serde(default = "position_topic")]
        topic: String,
    },
    /// A joint trajectory controller: each tick a one-point trajectory reaching the targets
    /// `horizon_s` ahead.
    Trajectory {
        /// Its trajectory topic.
        #[serde(default = "trajectory_topic")]
        topic: String,
        /// How far ahead each point is, s.
        #[serde(default = "horizon")]
        horizon_s: f64,
    },
}

fn position_topic() -> String {
    "/forward_position_controller/commands".into()
}

fn trajectory_topic() -> String {
    "/joint_trajectory_controller/joint_trajectory".into()
}

fn horizon() -> f64 {
    0.05
}

impl Default for Ros2Command {
    fn default() -> Self {
        Ros2Command::Position {
            topic: position_topic(),
        }
    }
}

/// A ROS 2 robot: its URDF chain, topics and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// The robot's URDF file; the shipped Panda when absent.
    pub urdf: Option<std::path::PathBuf>,
    /// Base link of the arm.
    pub base: String,
    /// Tool link of the arm: the point that grasps.
    pub tip: String,
    /// ROS domain (`ROS_DOMAIN_ID`).
    pub domain: u32,
    /// The namespace relative topics are in.
    pub namespace: String,
    /// The joint-state topic.
    pub joint_states: String,
    /// Where the joint targets go.
    pub command: Ros2Command,
    /// A `Float64MultiArray` topic for the gripper: `[1.0]` open, `[0.0]` closed, sent when
    /// it changes; none for an arm without one.
    pub gripper: Option<String>,
    /// Joint states older than this make a driver fault, ms.
    pub stale_after_ms: u32,
    /// A joint this far from its command makes a driver fault, rad.
    pub max_tracking_error_rad: f64,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            urdf: None,
            base: crate::kinematics::chain::PANDA_BASE.into(),
            tip: "panda_tcp".into(),
            domain: 0,
            namespace: "/".into(),
            joint_states: "/joint_states".into(),
            command: Ros2Command::default(),
            gripper: None,
            stale_after_ms: 50,
            max_tracking_error_rad: 0.3,
        }
    }
}

impl Ros2Config {
    /// Checks the settings a robot would not run with.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field, reason: String| Err(Error::Config { field, reason });
        if !(1..=10_000).contains(&self.stale_after_ms) {
            return bad(
                "driver.stale_after_ms",
                format!("{} is outside 1..=10000", self.stale_after_ms),
            );
        }
        let tracking = self.max_tracking_error_rad;
        if !(tracking.is_finite() && (0.01..=3.0).contains(&tracking)) {
            return bad(
                "driver.max_tracking_error_rad",
                format!("{tracking} is outside 0.01..=3 rad"),
            );
        }
        if let Ros2Command::Trajectory { horizon_s, .. } = self.command
            && !(horizon_s.is_finite() && (0.001..=1.0).contains(&horizon_s))
        {
            return bad(
                "driver.command.horizon_s",
                format!("{horizon_s} is outside 0.001..=1 s"),
            );
        }
        let topics = [
            Some(&self.joint_states),
            Some(self.command_topic()),
            self.gripper.as_ref(),
        ];
        for topic in topics.into_iter().flatten() {
            atmas_ros2::name::qualified(&self.namespace, topic)?;
        }
        Ok(())
    }

    fn command_topic(&self) -> &String {
        match &self.command {
            Ros2Command::Position { topic } | Ros2Command::Trajectory { topic, .. } => topic,
        }
    }
}

/// The newest joint positions, in the chain's order, and when they came.
#[derive(Debug, Default)]
struct Latest {
    q: Option<(Vec<f64>, Instant)>,
}

/// Joint states not taken: counted, and logged now and then.
#[derive(Debug, Default)]
struct Dropped {
    /// Missing one of the chain's joints.
    missing: AtomicU64,
    /// With a non-finite position.
    non_finite: AtomicU64,
}

enum Commander {
    Position(Publisher<Float64MultiArray>),
    Trajectory(Publisher<JointTrajectory>, f64),
}

impl std::fmt::Debug for Commander {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Commander::Position(_) => "Position",
            Commander::Trajectory(..) => "Trajectory",
        })
    }
}

/// A ros2_control arm.
#[derive(Debug)]
pub struct Ros2Arm {
    chain: Chain,
    world: World,
    names: Vec<String>,
    latest: Arc<Mutex<Latest>>,
    dropped: Arc<Dropped>,
    stale_after: Duration,
    max_tracking_error: f64,
    /// The joints as the robot last reported them, and when that report arrived.
    measured: Vec<f64>,
    measured_at: Instant,
    /// The joints last commanded: what the servo steps from, so that the robot's lag behind
    /// its command does not slow every step down to it.
    target: Vec<f64>,
    fault: Option<Fault>,
    commander: Commander,
    gripper: Option<Publisher<Float64MultiArray>>,
    close: bool,
    /// The gripper command last sent, if any was.
    gripper_sent: Option<bool>,
    halted: bool,
    /// Commands published, and those that could not be.
    sent: u64,
    send_failures: u64,
    /// How old the joint state was when each of the last commands went out, µs: the
    /// state-to-command latency on the edge's side.
    ages_us: std::collections::VecDeque<u64>,
    subscription: Subscription,
    _node: Node,
}

impl Ros2Arm {
    /// Connects to the robot `robot` as `config` says, on `session`, and waits for its first
    /// joint state; `world` is what its picks are checked against.
    pub async fn connect(
        session: &Session,
        robot: &str,
        chain: Chain,
        world: World,
        config: &Ros2Config,
    ) -> Result<Self, Error> {
        config.validate()?;
        let node_name = format!("atmas_edge_{}", robot.replace('-', "_"));
        let node = Node::new(session, config.domain, &config.namespace, &node_name).await?;
        let names: Vec<String> = chain.joints().iter().map(|j| j.name().to_owned()).collect();
        let latest = Arc::new(Mutex::new(Latest::default()));
        let dropped = Arc::new(Dropped::default());
        let (into, seen_drop, order) = (Arc::clone(&latest), Arc::clone(&dropped), names.clone());
        let subscription = node
            .subscription::<JointState>(&config.joint_states, Qos::sensor_data(), move |r| {
                match ordered(&order, &r.msg) {
                    Ok(q) => lock(&into).q = Some((q, r.at)),
                    Err(counter) => {
                        let c = match counter {
                            Rejected::Missing => &seen_drop.missing,
                            Rejected::NonFinite => &seen_drop.non_finite,
                        };
                        if c.fetch_add(1, Ordering::Relaxed) % 500 == 0 {
                            tracing::warn!(
                                "joint state not taken: {counter:?} (every 500th logged)"
                            );
                        }
                    }
                }
            })
            .await?;
        let commander = match &config.command {
            Ros2Command::Position { topic } => {
                Commander::Position(node.publisher(topic, Qos::reliable(1)).await?)
            }
            Ros2Command::Trajectory { topic, horizon_s } => {
                Commander::Trajectory(node.publisher(topic, Qos::reliable(1)).await?, *horizon_s)
            }
        };
        let gripper = match &config.gripper {
            Some(topic) => Some(node.publisher(topic, Qos::reliable(10)).await?),
            None => None,
        };
        let q = first_state(&latest, &config.joint_states).await?;
        Ok(Self {
            chain,
            world,
            names,
            latest,
            dropped,
            stale_after: Duration::from_millis(u64::from(config.stale_after_ms)),
            max_tracking_error: config.max_tracking_error_rad,
            target: q.clone(),
            measured: q,
            measured_at: Instant::now(),
            fault: None,
            commander,
            gripper,
            close: false,
            gripper_sent: None,
            halted: false,
            sent: 0,
            send_failures: 0,
            ages_us: std::collections::VecDeque::with_capacity(AGES),
            subscription,
            _node: node,
        })
    }

    /// Sends the joint targets (and the gripper, if it changed).
    fn send(&mut self) {
        let sent = match &self.commander {
            Commander::Position(p) => p.put(&Float64MultiArray {
                data: self.target.clone(),
                ..Float64MultiArray::default()
            }),
            Commander::Trajectory(p, horizon) => p.put(&JointTrajectory {
                // A zero stamp: start now, on the controller's clock.
                header: Header::default(),
                joint_names: self.names.clone(),
                points: vec![JointTrajectoryPoint {
                    positions: self.target.clone(),
                    time_from_start: RosDuration {
                        sec: 0,
                        nanosec: (horizon * 1e9) as u32,
                    },
                    ..JointTrajectoryPoint::default()
                }],
            }),
        };
        match sent {
            Ok(()) => {
                self.sent += 1;
                // The measurement this command was computed from is the last step's.
                if self.ages_us.len() == AGES {
                    self.ages_us.pop_front();
                }
                self.ages_us
                    .push_back(self.measured_at.elapsed().as_micros() as u64);
            }
            Err(e) => {
                self.send_failures += 1;
                if self.send_failures % 500 == 1 {
                    tracing::warn!(failures = self.send_failures, "joint command not sent: {e}");
                }
            }
        }
        if let Some(g) = &self.gripper
            && self.gripper_sent != Some(self.close)
        {
            let opening = if self.close { 0.0 } else { 1.0 };
            let msg = Float64MultiArray {
                data: vec![opening],
                ..Float64MultiArray::default()
            };
            if g.put(&msg).is_ok() {
                self.gripper_sent = Some(self.close);
            }
        }
    }
}

/// Why a joint state was not taken.
#[derive(Debug, Clone, Copy)]
enum Rejected {
    Missing,
    NonFinite,
}

/// `msg`'s positions in the order of `names`.
fn ordered(names: &[String], msg: &JointState) -> Result<Vec<f64>, Rejected> {
    names
        .iter()
        .map(|n| {
            let i = msg
                .name
                .iter()
                .position(|m| m == n)
                .ok_or(Rejected::Missing)?;
            let v = *msg.position.get(i).ok_or(Rejected::Missing)?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Rejected::NonFinite)
            }
        })
        .collect()
}

async fn first_state(latest: &Mutex<Latest>, topic: &str) -> Result<Vec<f64>, Error> {
    let deadline = Instant::now() + FIRST_STATE_WITHIN;
    loop {
        if let Some((q, _)) = &lock(latest).q {
            return Ok(q.clone());
        }
        if Instant::now() > deadline {
            return Err(Error::NoJointStates {
                topic: topic.to_owned(),
                within_s: FIRST_STATE_WITHIN.as_secs(),
            });
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

impl Driver for Ros2Arm {
    fn mode(&self) -> ControlMode {
        ControlMode::Idle
    }

    fn step(&mut self, _dt: f64) -> Measurement {
        self.fault = match &lock(&self.latest).q {
            Some((q, at)) => {
                self.measured.clone_from(q);
                self.measured_at = *at;
                let age = at.elapsed();
                (age > self.stale_after).then_some(Fault::Stale {
                    age_ms: age.as_millis() as u64,
                })
            }
            None => Some(Fault::NoMeasurement),
        };
        let error = self
            .target
            .iter()
            .zip(&self.measured)
            .map(|(t, m)| (t - m).abs())
            .fold(0.0, f64::max);
        if self.fault.is_none() && error > self.max_tracking_error {
            self.fault = Some(Fault::Tracking {
                error_mrad: (error * 1e3) as u64,
            });
        }
        // Held or stopped, the command starts again from where the robot is.
        if self.fault.is_some() || self.halted {
            self.target.clone_from(&self.measured);
        }
        Measurement {
            joints: self.measured.clone(),
            ee: pose(&self.chain.forward_unchecked(&self.measured)),
            // What was commanded: a ros2_control arm reports no grasp.
            gripper: Gripper {
                opening: if self.close { 0.0 } else { 1.0 },
                holding: None,
            },
            world: None,
        }
    }

    fn arm(&mut self) -> Option<&mut dyn Arm> {
        Some(self)
    }

    fn fault(&self) -> Option<Fault> {
        self.fault
    }

    fn counters(&self) -> Vec<atmas_proto::msg::Counter> {
        use atmas_proto::health::counter;
        let taken = self.subscription.counts();
        let (missing, non_finite) = (
            self.dropped.missing.load(Ordering::Relaxed),
            self.dropped.non_finite.load(Ordering::Relaxed),
        );
        let mut out = vec![
            counter("driver.ros2.commands_sent", self.sent),
            counter("driver.ros2.commands_failed", self.send_failures),
            counter("driver.ros2.states_taken", taken.taken),
            counter("driver.ros2.states_malformed", taken.malformed),
            counter("driver.ros2.states_too_big", taken.too_big),
            counter("driver.ros2.states_unattached", taken.no_attachment),
            counter("driver.ros2.states_missing_joint", missing),
            counter("driver.ros2.states_non_finite", non_finite),
        ];
        let mut ages: Vec<u64> = self.ages_us.iter().copied().collect();
        ages.sort_unstable();
        for (name, q) in [("p50", 0.5), ("p99", 0.99)] {
            if let Some(v) = atmas_proto::stats::percentile(&ages, q) {
                out.push(counter(format!("driver.ros2.state_age_us.{name}"), v));
            }
        }
        out
    }
}

impl Arm for Ros2Arm {
    fn chain(&self) -> &Chain {
        &self.chain
    }

    fn joints(&self) -> &[f64] {
        &self.target
    }

    fn command(&mut self, joints: &[f64], close_gripper: bool) {
        // With joint states stale, nothing is sent: the robot's controller holds its last
        // target rather than being sent back to where the arm was last seen.
        if self.fault.is_some() || !self.chain.clamp_into(joints, &mut self.target) {
            return;
        }
        self.halted = false;
        self.close = close_gripper;
        self.send();
    }

    fn world(&self) -> &World {
        &self.world
    }

    fn halt(&mut self) -> bool {
        if !self.halted {
            tracing::warn!("e-stop: the command stream to the robot stops");
            self.halted = true;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_states_are_taken_by_name_in_any_order_with_extra_joints_ignored() {
        let names: Vec<String> = ["j1", "j2", "j3"].map(String::from).to_vec();
        let state = |n: &[&str], p: &[f64]| JointState {
            name: n.iter().map(|s| (*s).to_owned()).collect(),
            position: p.to_vec(),
            ..JointState::default()
        };
        let shuffled = state(&["finger", "j3", "j1", "j2"], &[0.04, 3.0, 1.0, 2.0]);
        assert_eq!(ordered(&names, &shuffled).ok(), Some(vec![1.0, 2.0, 3.0]));
        let missing = state(&["j1", "j2"], &[1.0, 2.0]);
        assert!(matches!(ordered(&names, &missing), Err(Rejected::Missing)));
        let nan = state(&["j1", "j2", "j3"], &[1.0, f64::NAN, 3.0]);
        assert!(matches!(ordered(&names, &nan), Err(Rejected::NonFinite)));
        let no_positions = state(&["j1", "j2", "j3"], &[]);
        assert!(matches!(
            ordered(&names, &no_positions),
            Err(Rejected::Missing)
        ));
    }

    #[test]
    fn the_driver_is_configured_in_the_edge_table_and_bad_settings_are_named() {
        let config: crate::EdgeConfig = toml::from_str(
            "[driver]\nkind = \"ros2\"\njoint_states = \"/panda/joint_states\"\n\
             [driver.command]\ncontroller = \"trajectory\"\nhorizon_s = 0.1\n",
        )
        .expect("a ros2 driver");
        let crate::DriverConfig::Ros2(ros) = &config.driver else {
            panic!("{:?}", config.driver);
        };
        assert_eq!(ros.joint_states, "/panda/joint_states");
        assert_eq!(
            ros.command,
            Ros2Command::Trajectory {
                topic: trajectory_topic(),
                horizon_s: 0.1
            }
        );
        config.validate().expect("valid");
        let refused = |edit: fn(&mut Ros2Config)| {
            let mut ros = Ros2Config::default();
            edit(&mut ros);
            ros.validate().expect_err("refused").to_string()
        };
        assert!(refused(|r| r.stale_after_ms = 0).contains("stale_after_ms"));
        assert!(refused(|r| r.max_tracking_error_rad = f64::NAN).contains("tracking"));
        assert!(refused(|r| r.joint_states = "/joint states".into()).contains("topic"));
        assert!(
            refused(|r| r.command = Ros2Command::Trajectory {
                topic: trajectory_topic(),
                horizon_s: 5.0
            })
            .contains("horizon_s")
        );
        let sim = crate::EdgeConfig::default();
        assert!(sim.build_driver().is_ok(), "the simulator needs no bus");
        let ros = crate::EdgeConfig {
            driver: crate::DriverConfig::Ros2(Ros2Config::default()),
            ..crate::EdgeConfig::default()
        };
        let err = ros.build_driver().expect_err("needs the bus").to_string();
        assert!(err.contains("build_driver_on"), "{err}");
    }
}

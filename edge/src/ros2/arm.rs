//! The ROS 2 robot driver: a real arm under ros2_control, over rmw_zenoh, on the edge's ROS 2
//! session (`[edge.ros2]`).
//!
//! Joint positions come from a `JointState` topic, matched by name to the URDF chain (in any
//! order; joints the chain does not have are ignored). Each tick's targets go to a
//! ros2_control controller: a forward position controller (`Float64MultiArray`, streamed at
//! the loop's rate, its values in the controller's `joints:` order) or a joint trajectory
//! controller (`JointTrajectory`, one point a short horizon ahead, its joints named). At start
//! the commanded joints are checked against the chain and the first joint state against
//! both, and what is wrong is named. Joint states older than the limit, or an arm that does
//! not follow, make a driver fault. On a fault and on an e-stop the arm comes to a controlled
//! stop from its measured joints and velocities within its acceleration and jerk limits
//! ([`crate::Stop`]), and the stop pose is commanded for as long as it is stopped; every
//! command's change of velocity stays within those limits too. The commands go out from a
//! thread of their own ([`super::link`]), which also stops and holds the arm if the loop is
//! held or falls silent.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use atmas_proto::msg::{ControlMode, Gripper, MAX_JOINTS};
use atmas_ros2::msg::{
    Duration as RosDuration, Float64MultiArray, Header, JointState, JointTrajectory,
    JointTrajectoryPoint,
};
use atmas_ros2::qos::Qos;
use atmas_ros2::{Context, Node, Received, Subscription};
use crossbeam_utils::atomic::AtomicCell;
use serde::{Deserialize, Serialize};

use crate::config::ArmModel;
use crate::control::stop::Stop;
use crate::driver::{Arm, Driver, Fault, HoldSwitch, Measurement};
use crate::error::Error;
use crate::kinematics::chain::Chain;
use crate::kinematics::pose::pose;
use crate::sim::world::World;

use super::link::{Command, Commander, Link, Outlet, Sample};
use super::lock;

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
        /// The controller's `joints:` list, in its order: `data[i]` is its i-th joint. The
        /// chain's order when absent.
        #[serde(default)]
        joints: Option<Vec<String>>,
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
        /// The order the trajectory names the joints in; the chain's when absent.
        #[serde(default)]
        joints: Option<Vec<String>>,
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
            joints: None,
        }
    }
}

impl Ros2Command {
    /// A joint trajectory controller on `topic`, the default horizon, the chain's order.
    pub fn trajectory(topic: &str) -> Self {
        Ros2Command::Trajectory {
            topic: topic.to_owned(),
            horizon_s: horizon(),
            joints: None,
        }
    }

    /// The command topic.
    pub fn topic(&self) -> &str {
        match self {
            Ros2Command::Position { topic, .. } | Ros2Command::Trajectory { topic, .. } => topic,
        }
    }

    /// The commanded joints' order, if it is not the chain's.
    pub fn joints(&self) -> Option<&[String]> {
        match self {
            Ros2Command::Position { joints, .. } | Ros2Command::Trajectory { joints, .. } => {
                joints.as_deref()
            }
        }
    }

    /// The same command in `joints`' order.
    pub fn in_order(mut self, order: Vec<String>) -> Self {
        match &mut self {
            Ros2Command::Position { joints, .. } | Ros2Command::Trajectory { joints, .. } => {
                *joints = Some(order);
            }
        }
        self
    }
}

/// A ROS 2 robot: its URDF chain, topics and limits. The ROS 2 session, domain and namespace
/// are the edge's (`[edge.ros2]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// A description shipped with ATMAS: `panda` or `fr3`.
    pub arm: ArmModel,
    /// The robot's URDF file, instead of the shipped description.
    pub urdf: Option<std::path::PathBuf>,
    /// Base link of the arm; the shipped description's by default.
    pub base: Option<String>,
    /// Tool link of the arm, the point that grasps; the shipped description's TCP by default.
    pub tip: Option<String>,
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
    /// Each joint's acceleration limit, rad/s² (m/s²): what every command and every stop
    /// keeps to. The shipped arm's by default; a URDF of another arm needs its own.
    pub max_acceleration: Option<Vec<f64>>,
    /// Each joint's jerk limit, rad/s³ (m/s³): what every stop keeps to. The shipped arm's by
    /// default; a URDF of another arm needs its own.
    pub max_jerk: Option<Vec<f64>>,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            arm: ArmModel::default(),
            urdf: None,
            base: None,
            tip: None,
            joint_states: "/joint_states".into(),
            command: Ros2Command::default(),
            gripper: None,
            stale_after_ms: 50,
            max_tracking_error_rad: 0.3,
            max_acceleration: None,
            max_jerk: None,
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
        if let Some(joints) = self.command.joints() {
            let mut seen = std::collections::HashSet::new();
            if let Some(twice) = joints.iter().find(|j| !seen.insert(j.as_str())) {
                return Err(Error::CommandedJoints {
                    reason: format!("{twice:?} is listed twice"),
                });
            }
        }
        // Relative topics are the namespace's, which is checked with the session's settings.
        let topics = [
            Some(self.joint_states.as_str()),
            Some(self.command.topic()),
            self.gripper.as_deref(),
        ];
        for topic in topics.into_iter().flatten() {
            atmas_ros2::name::qualified("/", topic)?;
        }
        Ok(())
    }

    /// The acceleration limit of each of the `n` joints: the configured ones, or the shipped
    /// arm's.
    pub fn acceleration_limits(&self, n: usize) -> Result<Vec<f64>, Error> {
        self.limits(
            "driver.max_acceleration",
            "acceleration",
            self.max_acceleration.as_deref(),
            &self.arm.max_acceleration(),
            n,
        )
    }

    /// The jerk limit of each of the `n` joints: the configured ones, or the shipped arm's.
    pub fn jerk_limits(&self, n: usize) -> Result<Vec<f64>, Error> {
        self.limits(
            "driver.max_jerk",
            "jerk",
            self.max_jerk.as_deref(),
            &self.arm.max_jerk(),
            n,
        )
    }

    /// `given`, or `shipped` for the shipped arm's description; one positive limit per joint.
    fn limits(
        &self,
        field: &'static str,
        what: &str,
        given: Option<&[f64]>,
        shipped: &[f64],
        n: usize,
    ) -> Result<Vec<f64>, Error> {
        let bad = |reason: String| Error::Config { field, reason };
        let limits = match (given, &self.urdf) {
            (Some(given), _) => given.to_vec(),
            (None, None) => shipped.to_vec(),
            (None, Some(_)) => {
                return Err(bad(format!(
                    "a URDF of its own needs the arm's {what} limits, one per joint"
                )));
            }
        };
        if limits.len() != n {
            return Err(bad(format!("{} limits for {n} joints", limits.len())));
        }
        if let Some(a) = limits.iter().find(|a| !(a.is_finite() && **a > 0.0)) {
            return Err(bad(format!("{a} is not a positive limit")));
        }
        Ok(limits)
    }

    /// The arm's chain: the URDF file's, or the shipped description's.
    pub fn chain(&self) -> Result<Chain, Error> {
        self.arm.chain(
            self.urdf.as_deref(),
            self.base.as_deref(),
            self.tip.as_deref(),
        )
    }
}

/// For each commanded joint, in the controller's order, its index in the chain: the chain's
/// own order when `commanded` is none. The two must name the same joints.
fn command_order(chain: &[String], commanded: Option<&[String]>) -> Result<Vec<usize>, Error> {
    let Some(commanded) = commanded else {
        return Ok((0..chain.len()).collect());
    };
    let strange: Vec<&String> = commanded.iter().filter(|j| !chain.contains(j)).collect();
    if !strange.is_empty() {
        return Err(Error::CommandedJoints {
            reason: format!("{strange:?} are not joints of the chain {chain:?}"),
        });
    }
    let left_out: Vec<&String> = chain.iter().filter(|j| !commanded.contains(j)).collect();
    if !left_out.is_empty() {
        return Err(Error::CommandedJoints {
            reason: format!("the chain's {left_out:?} are not commanded"),
        });
    }
    Ok(commanded
        .iter()
        .filter_map(|j| chain.iter().position(|c| c == j))
        .collect())
}

/// Joint names kept, at most, of what came before the first joint state taken.
const NAMES_SEEN: usize = 64;

/// How far the command may lead the measured arm before the servo steps from the measurement
/// instead, rad: it bounds how far the arm still travels to its last command, and so how far
/// a stop planned from the measurement can be off.
const LAG_BOUND_RAD: f64 = 0.05;

/// The weight of a new velocity difference in the filtered velocity of an arm that reports
/// none.
const VELOCITY_FILTER: f64 = 0.3;

/// Until a joint state is taken: how many came and the names they gave, for a start that says
/// what came.
#[derive(Debug, Default)]
struct Arrivals {
    came: u64,
    names_seen: Vec<String>,
}

impl Arrivals {
    /// Notes the names of a joint state that came before any was taken (several publishers
    /// may share the topic: a gripper's beside the arm's).
    fn saw(&mut self, names: &[String]) {
        self.came += 1;
        for n in names {
            if self.names_seen.len() < NAMES_SEEN && !self.names_seen.contains(n) {
                self.names_seen.push(n.clone());
            }
        }
    }
}

/// Joint states not taken: counted, and logged now and then.
#[derive(Debug, Default)]
struct Dropped {
    /// Missing one of the chain's joints.
    missing: AtomicU64,
    /// With a non-finite position.
    non_finite: AtomicU64,
}

/// A ros2_control arm.
#[derive(Debug)]
pub struct Ros2Arm {
    chain: Chain,
    world: World,
    /// The newest joint state, from Zenoh's callback.
    sample: Arc<AtomicCell<Sample>>,
    dropped: Arc<Dropped>,
    stale_after: Duration,
    max_tracking_error: f64,
    a_max: Vec<f64>,
    j_max: Vec<f64>,
    n: usize,
    /// The joints as the robot last reported them, and how fast they moved.
    measured: Vec<f64>,
    velocity: [f64; MAX_JOINTS],
    measured_at: Instant,
    /// The joints last commanded: what the servo steps from, so that the robot's lag behind
    /// its command does not slow every step down to it.
    target: Vec<f64>,
    /// The commanded velocity, which the acceleration limits bound tick to tick.
    commanded_velocity: [f64; MAX_JOINTS],
    /// Where the target comes to rest if held from now, decelerating at the limits.
    rest: Vec<f64>,
    dt: f64,
    fault: Option<Fault>,
    close: bool,
    /// A controlled stop under way (an e-stop's or a fault's), and when it began.
    stopping: Option<(Stop, Instant)>,
    /// Stops planned, and the last one's duration and longest joint travel.
    stops: u64,
    last_stop: (f64, f64),
    link: Link,
    subscription: Subscription,
    _node: Node,
}

impl Ros2Arm {
    /// Connects to the robot `robot` as `config` says, in `context`, and waits for its first
    /// joint state; `world` is what its picks are checked against.
    pub async fn connect(
        context: &Context,
        robot: &str,
        chain: Chain,
        world: World,
        config: &Ros2Config,
    ) -> Result<Self, Error> {
        config.validate()?;
        let names: Vec<String> = chain.joints().iter().map(|j| j.name().to_owned()).collect();
        if names.len() > MAX_JOINTS {
            return Err(Error::Config {
                field: "driver",
                reason: format!("the chain has {} joints, over {MAX_JOINTS}", names.len()),
            });
        }
        let a_max = config.acceleration_limits(names.len())?;
        let j_max = config.jerk_limits(names.len())?;
        let order = command_order(&names, config.command.joints())?;
        let node_name = format!("atmas_edge_{}", robot.replace('-', "_"));
        let node = Node::new(context, &node_name).await?;
        let sample = Arc::new(AtomicCell::new(Sample::default()));
        let arrivals = Arc::new(Mutex::new(Arrivals::default()));
        let dropped = Arc::new(Dropped::default());
        let subscription = node
            .subscription::<JointState>(
                &config.joint_states,
                Qos::sensor_data(),
                take_states(
                    names.clone(),
                    Arc::clone(&sample),
                    Arc::clone(&arrivals),
                    Arc::clone(&dropped),
                ),
            )
            .await?;
        let commanded: Vec<String> = order.iter().map(|&i| names[i].clone()).collect();
        let commander = match &config.command {
            Ros2Command::Position { topic, .. } => Commander::Position(
                node.command_publisher(topic, Qos::reliable(1)).await?,
                Float64MultiArray {
                    data: Vec::with_capacity(order.len()),
                    ..Float64MultiArray::default()
                },
            ),
            Ros2Command::Trajectory {
                topic, horizon_s, ..
            } => Commander::Trajectory(
                node.command_publisher(topic, Qos::reliable(1)).await?,
                JointTrajectory {
                    // A zero stamp: start now, on the controller's clock.
                    header: Header::default(),
                    joint_names: commanded,
                    points: vec![JointTrajectoryPoint {
                        positions: Vec::with_capacity(order.len()),
                        time_from_start: RosDuration {
                            sec: 0,
                            nanosec: (horizon_s * 1e9) as u32,
                        },
                        ..JointTrajectoryPoint::default()
                    }],
                },
            ),
        };
        let gripper = match &config.gripper {
            Some(topic) => Some(node.command_publisher(topic, Qos::reliable(10)).await?),
            None => None,
        };
        let first = first_state(context, &sample, &arrivals, subscription.topic(), &names).await?;
        let n = names.len();
        let q = first.q[..n].to_vec();
        let hold = Command {
            q: first.q,
            v: [0.0; MAX_JOINTS],
            close: false,
            measured_at: first.at,
        };
        let link = Link::start(
            Outlet {
                commander,
                gripper,
                order,
                a_max: a_max.clone(),
                j_max: j_max.clone(),
            },
            &hold,
        )
        .map_err(|source| Error::Io {
            path: "<the ROS 2 driver's command thread>".into(),
            source,
        })?;
        Ok(Self {
            chain,
            world,
            sample,
            dropped,
            stale_after: Duration::from_millis(u64::from(config.stale_after_ms)),
            max_tracking_error: config.max_tracking_error_rad,
            a_max,
            j_max,
            n,
            target: q.clone(),
            rest: q.clone(),
            measured: q,
            velocity: first.v,
            measured_at: first.at.unwrap_or_else(Instant::now),
            commanded_velocity: [0.0; MAX_JOINTS],
            dt: 0.002,
            fault: None,
            close: false,
            stopping: None,
            stops: 0,
            last_stop: (0.0, 0.0),
            link,
            subscription,
            _node: node,
        })
    }

    /// Notes where the target comes to rest if held from now: each tick its velocity falls
    /// by the limit's `a·dt` and it moves on by the new velocity, which adds up to
    /// `v·|v|/2a − v·dt/2`.
    fn settle(&mut self) {
        let dt = self.dt;
        let joints = self
            .target
            .iter()
            .zip(&self.commanded_velocity)
            .zip(&self.a_max);
        for (rest, ((&target, &v), &a)) in self.rest.iter_mut().zip(joints) {
            *rest = target + v * v.abs() / (2.0 * a) - v * dt / 2.0;
        }
    }

    /// Posts the joint targets (and the gripper) to the command thread.
    fn post(&self) {
        let mut command = Command {
            q: [0.0; MAX_JOINTS],
            v: self.commanded_velocity,
            close: self.close,
            measured_at: Some(self.measured_at),
        };
        if let Some((stop, since)) = &self.stopping {
            // The stop's own speed: a command thread taking over mid-stop carries it on.
            stop.velocity_at(since.elapsed().as_secs_f64(), &mut command.v[..self.n]);
        }
        command.q[..self.n].copy_from_slice(&self.target);
        self.link.post(&command);
    }

    /// Starts a controlled stop from the measured joints and velocities, unless one is under
    /// way.
    fn stop(&mut self, why: &str) {
        if self.stopping.is_some() {
            return;
        }
        // From the measured velocity and the position the arm is commanded to: the measured
        // one and the lag a position-controlled arm follows its command with (within
        // LAG_BOUND_RAD). Planned from the measured position alone, the command would fall
        // behind the moving arm at once, and it would brake at its own limits, not these.
        let stop = Stop::plan(
            &self.target,
            &self.velocity[..self.n],
            &self.a_max,
            &self.j_max,
        );
        let mut end = [0.0; MAX_JOINTS];
        stop.at(f64::INFINITY, &mut end[..self.n]);
        let travel = end[..self.n]
            .iter()
            .zip(&self.measured)
            .map(|(e, m)| (e - m).abs())
            .fold(0.0, f64::max);
        self.stops += 1;
        self.last_stop = (stop.duration_s(), travel);
        tracing::warn!(
            duration_ms = (stop.duration_s() * 1e3).round(),
            travel_mrad = (travel * 1e3).round(),
            "{why}: a controlled stop from the measured arm, then its stop pose held"
        );
        self.commanded_velocity = [0.0; MAX_JOINTS];
        self.stopping = Some((stop, Instant::now()));
    }

    /// Carries on from where the command thread stopped the arm on its own, if it did.
    fn take_over_back(&mut self) {
        if let Some(end) = self.link.took_over() {
            self.target.copy_from_slice(&end[..self.n]);
            self.commanded_velocity = [0.0; MAX_JOINTS];
            self.settle();
        }
    }

    /// The command `joints` once the commanded velocity has changed by no more than each
    /// joint's acceleration limit allows in a tick, into the target.
    fn accelerate_to(&mut self, joints: &[f64]) {
        let dt = self.dt;
        let limits = self.a_max.iter().zip(&mut self.commanded_velocity);
        for ((&wanted, target), (&a, v)) in joints.iter().zip(&mut self.target).zip(limits) {
            let dv = a * dt;
            *v = ((wanted - *target) / dt).clamp(*v - dv, *v + dv);
            *target += *v * dt;
        }
        self.settle();
    }
}

/// The JointState callback: each valid state, in the chain's order with its velocities (the
/// robot's, or filtered differences of its positions), into `sample`; what came before the
/// first into `arrivals`; the rest counted.
fn take_states(
    chain: Vec<String>,
    sample: Arc<AtomicCell<Sample>>,
    arrivals: Arc<Mutex<Arrivals>>,
    dropped: Arc<Dropped>,
) -> impl Fn(Received<JointState>) + Send + Sync + 'static {
    // The callback's own: no other thread takes it.
    let previous: Mutex<Option<Sample>> = Mutex::new(None);
    move |r: Received<JointState>| {
        let taken = ordered(&chain, &r.msg);
        let mut before = lock(&previous);
        if before.is_none() {
            lock(&arrivals).saw(&r.msg.name);
        }
        let q = match taken {
            Ok(q) => q,
            Err(why) => {
                let c = match why {
                    Rejected::Missing => &dropped.missing,
                    Rejected::NonFinite => &dropped.non_finite,
                };
                if c.fetch_add(1, Ordering::Relaxed) % 500 == 0 {
                    tracing::warn!("joint state not taken: {why:?} (every 500th logged)");
                }
                return;
            }
        };
        let mut next = Sample {
            at: Some(r.at),
            ..Sample::default()
        };
        next.q[..q.len()].copy_from_slice(&q);
        match velocities(&chain, &r.msg) {
            Some(v) => next.v[..v.len()].copy_from_slice(&v),
            None => {
                if let Some((prev, at)) = before.as_ref().and_then(|p| Some((p, p.at?))) {
                    let dt = r.at.duration_since(at).as_secs_f64();
                    if dt > 0.0 {
                        for i in 0..q.len() {
                            let raw = (next.q[i] - prev.q[i]) / dt;
                            next.v[i] = prev.v[i] + VELOCITY_FILTER * (raw - prev.v[i]);
                        }
                    }
                }
            }
        }
        *before = Some(next);
        sample.store(next);
    }
}

/// `msg`'s velocities in the order of `names`, if it has finite ones for all of them.
fn velocities(names: &[String], msg: &JointState) -> Option<Vec<f64>> {
    names
        .iter()
        .map(|n| {
            let i = msg.name.iter().position(|m| m == n)?;
            msg.velocity.get(i).copied().filter(|v| v.is_finite())
        })
        .collect()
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

/// The first joint state the robot sends that the driver takes, or, after waiting for it, an
/// error that says what came instead: no joint state at all (and what the ROS 2 graph shows of
/// the topic), joint states without the chain's joints (and which names they had), or joint
/// states with the chain's joints that were all refused.
async fn first_state(
    context: &Context,
    sample: &AtomicCell<Sample>,
    arrivals: &Mutex<Arrivals>,
    topic: &str,
    chain: &[String],
) -> Result<Sample, Error> {
    let deadline = Instant::now() + FIRST_STATE_WITHIN;
    loop {
        let s = sample.load();
        if s.at.is_some() {
            return Ok(s);
        }
        if Instant::now() > deadline {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let arrivals = lock(arrivals);
    let within_s = FIRST_STATE_WITHIN.as_secs();
    if arrivals.came == 0 {
        let why = context.graph().describe(topic).unwrap_or_else(|| {
            format!(
                "is the robot's driver running, and [edge.ros2] its router, domain {} and \
                 distro {}?",
                context.domain(),
                context.distro().as_str()
            )
        });
        return Err(Error::NoJointStates {
            topic: topic.to_owned(),
            within_s,
            why,
        });
    }
    let missing: Vec<String> = chain
        .iter()
        .filter(|j| !arrivals.names_seen.contains(j))
        .cloned()
        .collect();
    if missing.is_empty() {
        Err(Error::NoJointStates {
            topic: topic.to_owned(),
            within_s,
            why: format!(
                "{} came, and every one had a non-finite or no position for a chain joint",
                arrivals.came
            ),
        })
    } else {
        Err(Error::JointStateNames {
            topic: topic.to_owned(),
            missing,
            came: arrivals.names_seen.clone(),
        })
    }
}

impl Driver for Ros2Arm {
    fn mode(&self) -> ControlMode {
        ControlMode::Idle
    }

    fn set_period(&mut self, period_s: f64) {
        // The nominal period, not a tick's: a tick right after a late one is short, and
        // silence measured in it would have the command thread stop a loop that runs.
        self.link.set_period(period_s);
    }

    fn step(&mut self, dt: f64) -> Measurement {
        if dt > 0.0 {
            self.dt = dt;
        }
        self.take_over_back();
        let s = self.sample.load();
        self.fault = match s.at {
            Some(at) => {
                self.measured.copy_from_slice(&s.q[..self.n]);
                self.velocity = s.v;
                self.measured_at = at;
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
        if let Some(f) = self.fault {
            self.stop(&format!("driver fault ({f})"));
        }
        if let Some((stop, since)) = &self.stopping {
            stop.at(since.elapsed().as_secs_f64(), &mut self.target);
            stop.at(f64::INFINITY, &mut self.rest);
            self.post();
        } else {
            // A command far ahead of the arm, where it moves, is brought back to within a bound
            // of it, and the servo steps from there. One behind it (an arm overshooting a stop)
            // is left: the arm comes back to it. The command then moves no faster than the
            // arm does: a commanded velocity left to grow past the arm's would have a stop
            // planned from it run on far beyond where the arm can stop.
            let joints = self.target.iter_mut().zip(&self.measured);
            let speeds = self.commanded_velocity.iter_mut().zip(&self.velocity);
            for ((t, m), (v, measured)) in joints.zip(speeds) {
                let lead = *t - m;
                if lead * *v > 0.0 && lead.abs() > LAG_BOUND_RAD {
                    *t = m + LAG_BOUND_RAD.copysign(lead);
                    let arm = if measured.is_finite() {
                        measured.abs()
                    } else {
                        0.0
                    };
                    *v = v.signum() * v.abs().min(arm);
                }
            }
            self.settle();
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

    fn hold_switch(&self) -> Option<HoldSwitch> {
        Some(self.link.hold_switch())
    }

    fn fault(&self) -> Option<Fault> {
        self.fault
    }

    fn counters(&self) -> Vec<atmas_proto::msg::Counter> {
        use atmas_proto::health::counter;
        let taken = self.subscription.counts();
        let link = self.link.counts();
        let (missing, non_finite) = (
            self.dropped.missing.load(Ordering::Relaxed),
            self.dropped.non_finite.load(Ordering::Relaxed),
        );
        let mut out = vec![
            counter("driver.ros2.commands_sent", link.sent),
            counter("driver.ros2.commands_failed", link.failed),
            counter("driver.ros2.states_taken", taken.taken),
            counter("driver.ros2.states_malformed", taken.malformed),
            counter("driver.ros2.states_too_big", taken.too_big),
            counter("driver.ros2.states_unattached", taken.no_attachment),
            counter("driver.ros2.states_missing_joint", missing),
            counter("driver.ros2.states_non_finite", non_finite),
            counter("driver.ros2.stops", self.stops),
            counter("driver.ros2.stops_by_command_thread", link.takeovers),
            counter(
                "driver.ros2.last_stop.duration_ms",
                (self.last_stop.0 * 1e3).round() as u64,
            ),
            counter(
                "driver.ros2.last_stop.travel_mrad",
                (self.last_stop.1 * 1e3).round() as u64,
            ),
        ];
        for (name, v) in [("p50", link.age_p50_us), ("p99", link.age_p99_us)] {
            if let Some(v) = v {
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

    fn rest(&self) -> &[f64] {
        &self.rest
    }

    fn command(&mut self, joints: &[f64], close_gripper: bool) {
        self.take_over_back();
        // While a fault's stop is under way, the stop is what is commanded (by `step`).
        if self.fault.is_some() || joints.len() != self.n {
            return;
        }
        let mut wanted = [0.0; MAX_JOINTS];
        if !self.chain.clamp_into(joints, &mut wanted[..self.n]) {
            return;
        }
        if self.stopping.take().is_some() {
            // The stop ended by a command: it starts from the stop's pose, at rest.
            self.commanded_velocity = [0.0; MAX_JOINTS];
        }
        self.accelerate_to(&wanted[..self.n]);
        self.close = close_gripper;
        self.post();
    }

    fn world(&self) -> &World {
        &self.world
    }

    fn halt(&mut self) -> bool {
        self.take_over_back();
        self.stop("e-stop");
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_the_shipped_arms_or_the_configured_ones_one_positive_per_joint() {
        let shipped = Ros2Config::default();
        assert_eq!(
            shipped.jerk_limits(7).ok(),
            Some(ArmModel::Panda.max_jerk().to_vec())
        );
        let own_arm = Ros2Config {
            urdf: Some("other.urdf".into()),
            max_acceleration: Some(vec![1.0; 6]),
            ..Ros2Config::default()
        };
        assert_eq!(own_arm.acceleration_limits(6).ok(), Some(vec![1.0; 6]));
        let Err(Error::Config { field, reason }) = own_arm.jerk_limits(6) else {
            panic!("a URDF of its own without jerk limits")
        };
        assert_eq!(field, "driver.max_jerk");
        assert!(reason.contains("jerk limits"), "{reason}");
        let bad = Ros2Config {
            max_jerk: Some(vec![100.0, f64::NAN]),
            ..Ros2Config::default()
        };
        assert!(bad.jerk_limits(2).is_err());
        assert!(shipped.jerk_limits(6).is_err(), "7 limits for 6 joints");
    }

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
                horizon_s: 0.1,
                joints: None,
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
                horizon_s: 5.0,
                joints: None,
            })
            .contains("horizon_s")
        );
        assert!(
            refused(|r| r.command =
                Ros2Command::default().in_order(["j1", "j2", "j1"].map(String::from).to_vec()))
            .contains("\"j1\" is listed twice")
        );
        let sim = crate::EdgeConfig::default();
        assert!(sim.build_driver().is_ok(), "the simulator needs no bus");
        let ros = crate::EdgeConfig {
            driver: crate::DriverConfig::Ros2(Ros2Config::default()),
            ..crate::EdgeConfig::default()
        };
        let err = ros.build_driver().expect_err("needs the bus").to_string();
        assert!(err.contains("ROS 2 session"), "{err}");
    }

    #[test]
    fn the_commanded_order_must_name_exactly_the_chains_joints() {
        let chain: Vec<String> = ["j1", "j2", "j3"].map(String::from).to_vec();
        let order = |names: &[&str]| {
            let names: Vec<String> = names.iter().map(|s| (*s).to_owned()).collect();
            command_order(&chain, Some(&names))
        };
        assert_eq!(command_order(&chain, None).ok(), Some(vec![0, 1, 2]));
        assert_eq!(order(&["j3", "j1", "j2"]).ok(), Some(vec![2, 0, 1]));
        let strange = order(&["j1", "j2", "j3", "finger"]).expect_err("a finger");
        assert!(
            strange.to_string().contains("[\"finger\"] are not joints"),
            "{strange}"
        );
        let short = order(&["j1", "j3"]).expect_err("j2 left out");
        assert!(
            short.to_string().contains("[\"j2\"] are not commanded"),
            "{short}"
        );
    }
}

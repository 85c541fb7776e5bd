//! A fake ros2_control robot on the same wire as a real one: it publishes `/joint_states` at
//! its rate and follows the position commands of a forward position controller
//! (`Float64MultiArray`) or a joint trajectory controller (`JointTrajectory`, its last point)
//! with a first-order lag. What the edge's ROS 2 driver is tested and benchmarked against.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use zenoh::Session;

use crate::msg::{Float64MultiArray, Header, JointState, JointTrajectory, Time};
use crate::qos::Qos;
use crate::{Error, Node, Publisher, Subscription};

/// How the fake robot is commanded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Controller {
    /// A forward position controller: `Float64MultiArray` on this topic.
    Position(String),
    /// A joint trajectory controller: `JointTrajectory` on this topic.
    Trajectory(String),
}

/// What the fake robot is.
#[derive(Debug, Clone)]
pub struct FakeRobot {
    /// ROS domain.
    pub domain: u32,
    /// Its joints, in the order commands give them.
    pub joints: Vec<String>,
    /// Where they start.
    pub start: Vec<f64>,
    /// Joint states per second.
    pub rate_hz: f64,
    /// The lag's time constant, s.
    pub tau_s: f64,
    /// Its controller.
    pub controller: Controller,
}

/// What the running fake robot shares with its owner.
#[derive(Debug)]
struct Shared {
    q: Mutex<Vec<f64>>,
    target: Mutex<Vec<f64>>,
    commands: AtomicU64,
    last_command: Mutex<Option<Instant>>,
    paused: AtomicBool,
    stop: AtomicBool,
}

/// A running fake robot; it stops when dropped.
#[derive(Debug)]
pub struct Running {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
    _subscription: Subscription,
    _node: Node,
}

impl FakeRobot {
    /// A Panda (`panda_joint1` … `panda_joint7`) at `start` on ROS domain 0: joint states at
    /// 500 Hz, a 30 ms lag, commanded by `controller`.
    pub fn panda(start: Vec<f64>, controller: Controller) -> Self {
        Self {
            domain: 0,
            joints: (1..=7).map(|i| format!("panda_joint{i}")).collect(),
            start,
            rate_hz: 500.0,
            tau_s: 0.03,
            controller,
        }
    }

    /// Starts it on `session`.
    pub async fn start(self, session: &Session) -> Result<Running, Error> {
        let node = Node::new(session, self.domain, "/", "fake_ros2_control").await?;
        let shared = Arc::new(Shared {
            q: Mutex::new(self.start.clone()),
            target: Mutex::new(self.start.clone()),
            commands: AtomicU64::new(0),
            last_command: Mutex::new(None),
            paused: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        });
        let n = self.joints.len();
        let into = Arc::clone(&shared);
        let take = move |values: &[f64]| {
            if values.len() == n && values.iter().all(|v| v.is_finite()) {
                lock(&into.target).copy_from_slice(values);
                into.commands.fetch_add(1, Ordering::Relaxed);
                *lock(&into.last_command) = Some(Instant::now());
            }
        };
        let subscription = match &self.controller {
            Controller::Position(topic) => {
                node.subscription::<Float64MultiArray>(topic, Qos::reliable(10), move |r| {
                    take(&r.msg.data)
                })
                .await?
            }
            Controller::Trajectory(topic) => {
                node.subscription::<JointTrajectory>(topic, Qos::reliable(10), move |r| {
                    if let Some(last) = r.msg.points.last() {
                        take(&last.positions)
                    }
                })
                .await?
            }
        };
        let states = node
            .publisher::<JointState>("/joint_states", Qos::reliable(10))
            .await?;
        let (thread_shared, joints) = (Arc::clone(&shared), self.joints.clone());
        let (period, tau) = (1.0 / self.rate_hz, self.tau_s);
        let thread = std::thread::Builder::new()
            .name("fake-ros2-control".into())
            .spawn(move || publish(&thread_shared, &states, &joints, period, tau))
            .map_err(|source| Error::Io {
                what: "starting the fake robot's thread",
                source,
            })?;
        Ok(Running {
            shared,
            thread: Some(thread),
            _subscription: subscription,
            _node: node,
        })
    }
}

fn publish(
    shared: &Shared,
    states: &Publisher<JointState>,
    joints: &[String],
    period: f64,
    tau: f64,
) {
    let start = Instant::now();
    let mut tick = 0u64;
    let alpha = (period / tau).min(1.0);
    while !shared.stop.load(Ordering::Relaxed) {
        tick += 1;
        let position = {
            let target = lock(&shared.target).clone();
            let mut q = lock(&shared.q);
            for (q, t) in q.iter_mut().zip(&target) {
                *q += alpha * (t - *q);
            }
            q.clone()
        };
        if !shared.paused.load(Ordering::Relaxed) {
            let msg = JointState {
                header: Header {
                    stamp: Time::now(),
                    frame_id: String::new(),
                },
                name: joints.to_vec(),
                position,
                ..JointState::default()
            };
            if let Err(e) = states.put(&msg) {
                tracing::warn!("fake robot: {e}");
            }
        }
        let next = start + Duration::from_secs_f64(period * tick as f64);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
}

impl Running {
    /// Where its joints are.
    pub fn joints(&self) -> Vec<f64> {
        lock(&self.shared.q).clone()
    }

    /// Commands taken so far.
    pub fn commands(&self) -> u64 {
        self.shared.commands.load(Ordering::Relaxed)
    }

    /// When the last command came.
    pub fn last_command(&self) -> Option<Instant> {
        *lock(&self.shared.last_command)
    }

    /// Stops (true) or resumes publishing joint states, as a driver that hangs would; the arm
    /// still follows its commands.
    pub fn pause_states(&self, paused: bool) {
        self.shared.paused.store(paused, Ordering::Relaxed);
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

//! The edge node: the control loop's thread on one side, the bus on the other.
//!
//! The loop ([`crate::control::control_loop`]) owns the controller and the driver. This side
//! is, as every node, its [`Ports`] (typed, from the proto key table, each counted in the
//! health report where it is declared), its state [`Edge`] (counts, the scene last seen, the
//! latch's state, with no I/O) and a [`Pump`]: it publishes what the loop produces, answers
//! scene and reset queries, builds drivers and checks picks off the loop, and keeps the
//! e-stop latch file. A failed publish or reply is counted and logged at a bounded rate; it
//! never ends the node, and a state that does not go out holds the arm. The robot's
//! liveliness token ([`Presence`]) is held only while the loop ticks.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use atmas_proto::bus::{Listener, Publisher, Queryable, Request};
use atmas_proto::health::{Failures, HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic, port, station_port};
use atmas_proto::msg::{
    AutonomyAction, AutonomyRequest, CameraFrame, ControlMode, Counter, EdgePath, Heartbeat,
    IntentUpdate, LatchState, NodeKind, RefusalReason, ResetDone, ResetRequest, RobotState, Scene,
    SceneRequest, TeleopCommand,
};
use atmas_ros2::Context;
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;

use crate::Error;
use crate::config::{DriverConfig, EdgeConfig};
use crate::control::control_loop::{
    self, Bell, Control, Inbox, LoopSettings, Outbox, Output, Snapshot,
};
use crate::control::controller::{CheckedPick, Controller};
use crate::control::latch::Latch;
use crate::driver::Driver;
use crate::ros2::{JointStates, Ros2Stereo};
use crate::sim::camera::{Camera, SimCamera, View};
use crate::sim::world::World;

/// Renders and publishes camera frames off the control loop: rendering a stereo pair takes
/// milliseconds, several control ticks.
#[derive(Debug)]
struct CameraTask {
    snapshots: tokio::sync::mpsc::Sender<Snapshot>,
    stats: Arc<CameraStats>,
    task: tokio::task::JoinHandle<()>,
}

#[derive(Debug, Default)]
struct CameraStats {
    published: AtomicU64,
    /// Snapshots offered while the last one was still rendering.
    skipped: AtomicU64,
    failed: AtomicU64,
}

impl CameraTask {
    fn start(mut camera: Box<dyn Camera>, eyes: [Publisher<CameraFrame>; 2]) -> Self {
        let (snapshots, mut rx) = tokio::sync::mpsc::channel::<Snapshot>(1);
        let stats = Arc::new(CameraStats::default());
        let counts = Arc::clone(&stats);
        let task = tokio::spawn(async move {
            while let Some(snap) = rx.recv().await {
                let rendered = tokio::task::spawn_blocking(move || {
                    let view = View {
                        scene: &snap.scene,
                        arm: &snap.arm,
                        stamp_ns: snap.stamp_ns,
                    };
                    let frames = camera.capture(&view);
                    (camera, frames)
                })
                .await;
                let Ok((back, frames)) = rendered else {
                    tracing::error!("the camera renderer panicked; no more frames");
                    return;
                };
                camera = back;
                match frames {
                    Ok(frames) => {
                        for (eye, frame) in eyes.iter().zip(&frames) {
                            if let Err(e) = eye.put(frame).await {
                                tracing::warn!("camera frame not published: {e}");
                                counts.failed.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        counts.published.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => {
                        tracing::warn!("camera frame not rendered: {e}");
                        counts.failed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        });
        Self {
            snapshots,
            stats,
            task,
        }
    }

    /// Hands the renderer a snapshot, unless it is still busy with the last one.
    fn offer(&self, snapshot: Snapshot) {
        if self.snapshots.try_send(snapshot).is_err() {
            self.stats.skipped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn counters(&self) -> [Counter; 3] {
        let s = &self.stats;
        [
            counter(
                "camera.pairs_published",
                s.published.load(Ordering::Relaxed),
            ),
            counter("camera.skipped", s.skipped.load(Ordering::Relaxed)),
            counter("camera.failed", s.failed.load(Ordering::Relaxed)),
        ]
    }

    async fn stop(self) {
        drop(self.snapshots);
        // A frame in flight finishes; nothing else is waited for.
        let _ = self.task.await;
    }
}

/// Where the edge's frames come from.
#[derive(Debug)]
enum Eyes {
    /// Rendered from the loop's snapshots.
    Rendered(CameraTask),
    /// Taken from a ROS 2 stereo camera, whose calibration the scene then carries.
    Ros2(Ros2Stereo),
}

impl Eyes {
    fn counters(&self) -> Vec<Counter> {
        match self {
            Eyes::Rendered(c) => c.counters().to_vec(),
            Eyes::Ros2(c) => c.counters(),
        }
    }

    async fn stop(self) {
        match self {
            Eyes::Rendered(c) => c.stop().await,
            Eyes::Ros2(c) => c.stop().await,
        }
    }
}

/// Failures on this side of the node, by what failed.
#[derive(Debug)]
struct Failed {
    publish: Failures,
    reply: Failures,
    latch: Failures,
}

impl Default for Failed {
    fn default() -> Self {
        Self {
            publish: Failures::new("publish"),
            reply: Failures::new("reply"),
            latch: Failures::new("the e-stop latch"),
        }
    }
}

/// A reset being carried out: the query waits for the driver to be built and swapped in.
#[derive(Debug)]
struct PendingReset {
    request: Request<ResetRequest, ResetDone>,
    /// The driver being built, until it is handed to the loop.
    build: Option<JoinHandle<Result<Box<dyn Driver>, Error>>>,
}

/// What the node declares for its robot, each receiving port registered with the health
/// report as it is declared. The listeners feed the loop's queues from Zenoh's threads.
struct Ports {
    state: Publisher<RobotState>,
    path: Publisher<EdgePath>,
    scenes: Publisher<Scene>,
    scene_queries: Queryable<SceneRequest, Scene>,
    resets: Queryable<ResetRequest, ResetDone>,
    _teleop: Listener<TeleopCommand>,
    _requests: Listener<AutonomyRequest>,
    _heartbeats: Listener<Heartbeat>,
    _intents: Listener<IntentUpdate>,
    health: HealthReporter,
    camera: Option<Eyes>,
}

impl Ports {
    async fn declare(
        session: &Session,
        ros2: Option<&Context>,
        keys: &Keys,
        config: &EdgeConfig,
        inbox: &Arc<Inbox>,
    ) -> Result<Self, Error> {
        let robot = config.robot.as_str();
        let mut health = HealthReporter::declare(session, keys, NodeKind::Edge, robot).await?;
        let scene_queries = Queryable::declare(session, keys.scene_service(robot), 16).await?;
        let resets = Queryable::declare(session, keys.every_reset_service(robot), 16).await?;
        let teleop = Listener::declare(session, keys.to_robot(robot, station_port::TELEOP), {
            let inbox = Arc::clone(inbox);
            move |cmd| inbox.teleop.push(cmd).is_ok()
        })
        .await?;
        let requests = Listener::declare(session, keys.to_robot(robot, station_port::AUTONOMY), {
            let inbox = Arc::clone(inbox);
            move |req: AutonomyRequest| {
                if req.action == AutonomyAction::EStop {
                    inbox.estop();
                    true
                } else {
                    inbox.autonomy.push(req).is_ok()
                }
            }
        })
        .await?;
        let heartbeats =
            Listener::declare(session, keys.to_robot(robot, station_port::HEARTBEAT), {
                let inbox = Arc::clone(inbox);
                move |beat| inbox.heartbeats.push(beat).is_ok()
            })
            .await?;
        let intents = Listener::declare(session, keys.port(robot, port::INTENT), {
            let inbox = Arc::clone(inbox);
            move |update| {
                // The newest prediction is the one that matters: make room for it.
                inbox.intents.force_push(update);
                true
            }
        })
        .await?;
        let camera = if config.camera.enabled {
            let eyes = [
                Publisher::declare(session, keys.port(robot, port::CAMERA_LEFT)).await?,
                Publisher::declare(session, keys.port(robot, port::CAMERA_RIGHT)).await?,
            ];
            Some(match (&config.camera.ros2, ros2) {
                (Some(ros), Some(context)) => Eyes::Ros2(
                    Ros2Stereo::start(context, robot, ros, config.camera.rate_hz, eyes).await?,
                ),
                _ => {
                    let cam =
                        SimCamera::new(config.camera.calibration(), config.camera.jpeg_quality);
                    Eyes::Rendered(CameraTask::start(Box::new(cam), eyes))
                }
            })
        } else {
            None
        };
        Ok(Self {
            state: Publisher::declare(session, keys.port(robot, port::STATE)).await?,
            path: Publisher::declare(session, keys.port(robot, port::PATH)).await?,
            scenes: Publisher::declare(session, keys.port(robot, port::SCENE)).await?,
            _teleop: health.track("teleop", teleop),
            _requests: health.track("autonomy", requests),
            _heartbeats: health.track("heartbeat", heartbeats),
            _intents: health.track("intent", intents),
            scene_queries: health.track("scene.query", scene_queries),
            resets: health.track("reset.query", resets),
            health,
            camera,
        })
    }
}

/// How soon a latch write that failed is tried again, ns.
const LATCH_RETRY_NS: u64 = 100_000_000;

/// The bus side's state. No I/O: the pump asks it what to do and tells it what was done.
#[derive(Debug)]
struct Edge {
    robot: String,
    /// The scene last published, to answer queries with.
    scene: Scene,
    /// The stop the latch file holds, if one.
    latched: Option<u64>,
    /// After a failed write of the latch, not before this state stamp (Unix ns): a broken
    /// disk is tried ten times a second, not at every state.
    latch_retry_ns: Option<u64>,
    last_mode: Option<ControlMode>,
    published: u64,
    scene_replies: u64,
    trials: u64,
}

impl Edge {
    /// Whether `mode` differs from the last state's: the robot's own record of when it held
    /// or resumed, which outlives a network that did not carry the state.
    fn mode_changed(&mut self, mode: ControlMode) -> bool {
        let changed = self.last_mode != Some(mode);
        self.last_mode = Some(mode);
        changed
    }

    /// What the latch file must become before `state` goes out: `Some(Some(id))` stop `id`
    /// written before a state reports it, `Some(None)` removed once one reports it cleared.
    fn latch_change(&self, state: &RobotState) -> Option<Option<u64>> {
        if self.latch_retry_ns.is_some_and(|at| state.stamp_ns < at) {
            return None;
        }
        let stop = state.estop.map(|e| e.id);
        (stop != self.latched).then_some(stop)
    }

    /// Notes how writing the latch for the state stamped `stamp_ns` went.
    fn latch_written(&mut self, stamp_ns: u64, ok: bool) {
        self.latch_retry_ns = (!ok).then(|| stamp_ns.saturating_add(LATCH_RETRY_NS));
    }

    /// Why a reset asked for `robot` is refused, if it is.
    fn reset_refusal(&self, robot: &str, under_way: bool) -> Option<String> {
        if robot != self.robot {
            Some(format!("this edge drives {}, not {robot}", self.robot))
        } else if under_way {
            Some("busy: a reset is already under way".to_owned())
        } else {
            None
        }
    }

    /// The answer to a carried-out or refused reset.
    fn reset_answer(&mut self, outcome: Result<u64, RefusalReason>) -> Result<ResetDone, String> {
        match outcome {
            Ok(state_seq) => {
                self.trials += 1;
                Ok(ResetDone {
                    robot: self.robot.clone(),
                    state_seq,
                })
            }
            Err(RefusalReason::EStopped) => {
                Err("the robot is emergency-stopped; clear the stop first".to_owned())
            }
            Err(other) => Err(format!("refused: {}", other.as_str())),
        }
    }

    fn counters(&self, failed: &Failed, health_failed: u64) -> [Counter; 6] {
        [
            counter("state.published", self.published),
            counter("scene.replies", self.scene_replies),
            counter("trials.started", self.trials),
            counter("publish.failed", failed.publish.count() + health_failed),
            counter("reply.failed", failed.reply.count()),
            counter("latch.failed", failed.latch.count()),
        ]
    }
}

/// A loop that has finished no tick for this long is dead to the site. A debug build under
/// load stalls for a good part of it, and a robot whose presence came and went would have its
/// stations see it leave.
const LOOP_DEAD_AFTER: std::time::Duration =
    std::time::Duration::from_millis(crate::control::controller::LOOP_LOST_MS);

/// How often the node looks at the loop's ticks.
const PRESENCE_CHECK: std::time::Duration = std::time::Duration::from_millis(50);

/// The robot's liveliness token, held while its control loop ticks: a robot whose loop has
/// stalled or died is not there for the site, although its node still answers (and its
/// driver's command thread holds a real arm).
struct Presence {
    session: Session,
    key: String,
    token: Option<LivelinessToken>,
    ticks: u64,
    since: tokio::time::Instant,
}

impl Presence {
    async fn declare(session: &Session, key: String) -> Result<Self, Error> {
        let token = session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(atmas_proto::Error::from)?;
        Ok(Self {
            session: session.clone(),
            key,
            token: Some(token),
            ticks: 0,
            since: tokio::time::Instant::now(),
        })
    }

    /// Withdraws the token when `ticks` has not moved for [`LOOP_DEAD_AFTER`], and declares
    /// it again once it does.
    async fn check(&mut self, ticks: u64) {
        let now = tokio::time::Instant::now();
        if ticks != self.ticks {
            (self.ticks, self.since) = (ticks, now);
            if self.token.is_none() {
                match self
                    .session
                    .liveliness()
                    .declare_token(self.key.clone())
                    .await
                {
                    Ok(token) => {
                        self.token = Some(token);
                        tracing::warn!("the control loop ticks again: the robot is present again");
                    }
                    Err(e) => tracing::warn!("the robot's presence is not declared again yet: {e}"),
                }
            }
            return;
        }
        if now.duration_since(self.since) >= LOOP_DEAD_AFTER
            && let Some(token) = self.token.take()
        {
            tracing::error!(
                stalled_ms = now.duration_since(self.since).as_millis(),
                "the control loop has stopped ticking: the robot's presence is withdrawn"
            );
            if let Err(e) = token.undeclare().await {
                tracing::warn!("the robot's presence was not withdrawn cleanly: {e}");
            }
        }
    }

    async fn withdraw(&mut self) -> Result<(), Error> {
        if let Some(token) = self.token.take() {
            token.undeclare().await.map_err(atmas_proto::Error::from)?;
        }
        Ok(())
    }
}

/// Runs the edge node on `session` until `shutdown` resolves.
///
/// The control loop runs on its own thread at `rate_hz`; the robot's liveliness token lives
/// as long as this function runs.
pub async fn run(
    session: Session,
    config: EdgeConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), Error> {
    run_until(session, config, Box::pin(shutdown)).await
}

/// The node itself, not generic: compiled once here, not again in every crate that runs one.
async fn run_until(
    session: Session,
    config: EdgeConfig,
    shutdown: Pin<Box<dyn Future<Output = ()> + Send>>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    let latch = config.latch_path().map(Latch::new);
    if let (Some(latch), DriverConfig::Ros2(_)) = (&latch, &config.driver) {
        // A real arm restarted after a stop must come up stopped: no latch, no arm.
        latch.check_writable().map_err(|e| Error::Config {
            field: "estop_latch",
            reason: format!("a real arm needs an e-stop latch it can write: {e}"),
        })?;
        tracing::info!(%robot, latch = %latch.path().display(), "the e-stop latch");
    }
    let latched = latch.as_ref().and_then(Latch::engaged);
    // The ROS 2 side has a session of its own: the site's may be a client of another router,
    // over other credentials, than the robot's rmw_zenohd.
    let ros2 = if config.uses_ros2() {
        Some(Context::open(&config.ros2).await?)
    } else {
        None
    };
    let driver = {
        let (config, ros2) = (config.clone(), ros2.clone());
        tokio::task::spawn_blocking(move || config.build_driver_in(ros2.as_ref()))
            .await
            .map_err(|_| Error::Config {
                field: "driver",
                reason: "building the driver panicked".into(),
            })??
    };
    let mut controller = controller(&config, driver, latch.is_some(), latched);
    let joint_states = match (&config.ros2_joint_states, controller.driver().arm(), &ros2) {
        (Some(out), Some(arm), Some(context))
            if !matches!(config.driver, DriverConfig::Ros2(_)) =>
        {
            let names = arm
                .chain()
                .joints()
                .iter()
                .map(|j| j.name().to_owned())
                .collect();
            Some(out.declare(context, robot, names, config.rate_hz).await?)
        }
        _ => None,
    };
    let inbox = Arc::new(Inbox::new());
    let (outbox, bell) = Outbox::new().map_err(|source| Error::Io {
        path: "<edge control loop bell>".into(),
        source,
    })?;
    let outbox = Arc::new(outbox);
    let ports = Ports::declare(&session, ros2.as_ref(), &keys, &config, &inbox).await?;
    let presence = Presence::declare(&session, keys.robot(robot, Topic::Alive)).await?;
    let scene = match controller.driver().arm() {
        Some(arm) => arm.world().scene(),
        None => World::shelf(robot).scene(),
    };
    let settings = LoopSettings {
        rate_hz: config.rate_hz,
        // Only a rendering camera needs the loop's snapshots.
        camera_hz: matches!(ports.camera, Some(Eyes::Rendered(_))).then_some(config.camera.rate_hz),
        health_period_s: config.health_period_s,
        priority: config.realtime_priority,
        lock_memory: config.lock_memory,
    };
    let control = control_loop::spawn(
        controller,
        Arc::clone(&inbox),
        Arc::clone(&outbox),
        settings,
    )
    .map_err(|source| Error::Io {
        path: "<edge control thread>".into(),
        source,
    })?;
    tracing::info!(%robot, site = keys.site(), rate_hz = config.rate_hz, "edge running");
    let (checked_tx, checked) = tokio::sync::mpsc::channel(1);
    let mut pump = Pump {
        edge: Edge {
            robot: robot.to_owned(),
            scene,
            latched,
            latch_retry_ns: None,
            last_mode: None,
            published: 0,
            scene_replies: 0,
            trials: 0,
        },
        ports,
        config: config.clone(),
        ros2: ros2.clone(),
        joint_states,
        latch,
        inbox,
        outbox,
        failed: Failed::default(),
        checked_tx,
        reset: None,
        presence,
    };
    pump.run(shutdown, bell, checked, &control).await;
    stop(control, pump.ports.camera.take()).await?;
    pump.outbox.log.write_out();
    pump.presence.withdraw().await?;
    drop(pump);
    if let Some(context) = ros2 {
        context.close().await;
    }
    tracing::info!(%robot, "edge stopped");
    Ok(())
}

/// The controller, still stopped if the latch file says the robot was emergency-stopped
/// before this start.
fn controller(
    config: &EdgeConfig,
    driver: Box<dyn Driver>,
    on_disk: bool,
    latched: Option<u64>,
) -> Controller {
    let robot = config.robot.as_str();
    let controller = Controller::new(robot.to_owned(), driver, config.control);
    if !on_disk {
        tracing::info!(%robot, "the e-stop latch is kept in memory only: a restarted edge forgets a stop; set [edge] estop_latch to keep it on disk");
        return controller;
    }
    if let Some(stop) = latched {
        tracing::warn!(%robot, stop, "the robot was emergency-stopped before this start: it stays stopped until the stop is cleared");
    }
    controller.latch_file(latched)
}

/// Stops the control loop (which holds the arm) and then the camera.
async fn stop(control: control_loop::LoopHandle, camera: Option<Eyes>) -> Result<(), Error> {
    tokio::task::spawn_blocking(move || control.stop())
        .await
        .map_err(|_| Error::Io {
            path: "<edge control thread>".into(),
            source: std::io::Error::other("the control loop did not stop cleanly"),
        })?;
    if let Some(camera) = camera {
        camera.stop().await;
    }
    Ok(())
}

/// Moves the loop's outputs onto the bus and the bus's queries into the loop.
struct Pump {
    edge: Edge,
    ports: Ports,
    config: EdgeConfig,
    /// The ROS 2 session, which a ROS 2 driver rebuilt on a reset connects in.
    ros2: Option<Context>,
    /// The robot's joints for ROS 2 tools, if they are shown.
    joint_states: Option<JointStates>,
    latch: Option<Latch>,
    inbox: Arc<Inbox>,
    outbox: Arc<Outbox>,
    failed: Failed,
    checked_tx: tokio::sync::mpsc::Sender<CheckedPick>,
    reset: Option<PendingReset>,
    presence: Presence,
}

impl Pump {
    async fn run(
        &mut self,
        shutdown: impl Future<Output = ()>,
        mut bell: Bell,
        mut checked: tokio::sync::mpsc::Receiver<CheckedPick>,
        control: &control_loop::LoopHandle,
    ) {
        tokio::pin!(shutdown);
        let mut presence = tokio::time::interval(PRESENCE_CHECK);
        presence.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                () = &mut shutdown => break,
                _ = presence.tick() => self.presence.check(control.ticks()).await,
                () = bell.rung() => {
                    while let Some(out) = self.outbox.pop() {
                        self.output(out).await;
                    }
                    self.outbox.log.write_out();
                }
                Some(outcome) = checked.recv() => {
                    if self.inbox.control.push(Control::Checked(outcome)).is_err() {
                        tracing::warn!("the control loop's queue is full: a checked pick was dropped");
                    }
                }
                Some(request) = self.ports.scene_queries.recv() => {
                    match request.reply(&self.edge.scene).await {
                        Ok(()) => self.edge.scene_replies += 1,
                        Err(e) => self.failed.reply.note(&format_args!("scene reply: {e}")),
                    }
                }
                Some(request) = self.ports.resets.recv() => self.reset_asked(request).await,
                calibrated = async {
                    match self.ports.camera.as_mut() {
                        Some(Eyes::Ros2(camera)) => camera.changed().await,
                        _ => std::future::pending().await,
                    }
                } => {
                    // The scene again, which `scene` gives the new calibration.
                    if calibrated.is_some() {
                        self.scene(self.edge.scene.clone()).await;
                    }
                }
                built = async {
                    match self.reset.as_mut().and_then(|r| r.build.as_mut()) {
                        Some(build) => build.await,
                        None => std::future::pending().await,
                    }
                } => self.reset_built(built).await,
            }
        }
    }

    async fn output(&mut self, out: Output) {
        match out {
            Output::State(s) => self.state(s).await,
            Output::Path(p) => {
                if let Err(e) = self.ports.path.put(&p).await {
                    self.failed.publish.note(&format_args!("path publish: {e}"));
                }
            }
            Output::Scene(s) => self.scene(s).await,
            Output::Snapshot(snap) => {
                if let Some(Eyes::Rendered(camera)) = &self.ports.camera {
                    camera.offer(snap);
                }
            }
            Output::Check(check) => {
                let done = self.checked_tx.clone();
                tokio::task::spawn_blocking(move || {
                    // The node is gone only if it is stopping.
                    let _ = done.blocking_send(check.run());
                });
            }
            Output::Retired(driver) => {
                // A ROS 2 driver undeclares its node and topics as it goes.
                tokio::task::spawn_blocking(move || drop(driver));
            }
            Output::ResetDone(outcome) => {
                let Some(pending) = self.reset.take() else {
                    return;
                };
                let answer = self.edge.reset_answer(outcome);
                self.answer_reset(pending.request, answer).await;
            }
            Output::Counters(mut counters) => {
                counters.extend(self.edge.counters(&self.failed, self.ports.health.failed()));
                if let Some(camera) = &self.ports.camera {
                    counters.extend(camera.counters());
                }
                if let Some(context) = &self.ros2 {
                    let graph = context.graph().counters();
                    counters.extend(graph.into_iter().map(|(name, v)| counter(name, v)));
                }
                self.ports.health.report(counters).await;
            }
        }
    }

    /// Publishes `scene`, seen through the ROS 2 camera (while it is not calibrated, the
    /// camera the last scene had), and keeps it for queries. A ROS 2 camera's frames go out
    /// only while the last scene published carries their calibration.
    async fn scene(&mut self, mut scene: Scene) {
        let ros2 = match &self.ports.camera {
            Some(Eyes::Ros2(camera)) => Some(camera),
            _ => None,
        };
        if let Some(camera) = ros2 {
            scene.camera = camera.calibration().unwrap_or(self.edge.scene.camera);
        }
        match self.ports.scenes.put(&scene).await {
            Ok(()) => {
                if let Some(camera) = ros2 {
                    camera.announced(scene.camera);
                }
            }
            Err(e) => self
                .failed
                .publish
                .note(&format_args!("scene publish: {e}")),
        }
        self.edge.scene = scene;
    }

    async fn state(&mut self, mut s: RobotState) {
        if self.edge.mode_changed(s.mode) {
            tracing::info!(robot = %self.edge.robot, mode = ?s.mode, stamp_ns = s.stamp_ns, "mode");
        }
        if let Some(latch) = &self.latch
            && let Some(stop) = self.edge.latch_change(&s)
        {
            let done = match stop {
                Some(id) => latch.engage(&s.robot, id),
                None => latch.release(),
            };
            self.edge.latch_written(s.stamp_ns, done.is_ok());
            match done {
                Ok(()) => {
                    self.edge.latched = stop;
                    if let Some(id) = stop
                        && self.inbox.control.push(Control::Latched(id)).is_err()
                    {
                        // The loop is told again with the next state.
                        self.edge.latched = None;
                    }
                }
                Err(e) => self.failed.latch.note(&e),
            }
        }
        if let Some(e) = s.estop.as_mut()
            && self.latch.is_some()
            && self.edge.latched == Some(e.id)
        {
            // Written before this state goes out, which the loop made before it knew.
            e.latch = LatchState::Written;
        }
        if let Some(out) = self.joint_states.as_mut() {
            out.state(&s);
        }
        match self.ports.state.put(&s).await {
            Ok(()) => self.edge.published += 1,
            Err(e) => {
                // Nobody would see the arm move: it holds until states go out.
                self.inbox.publish_failed();
                self.failed
                    .publish
                    .note(&format_args!("state publish: {e}"));
            }
        }
    }

    async fn reset_asked(&mut self, request: Request<ResetRequest, ResetDone>) {
        match self
            .edge
            .reset_refusal(&request.body.robot, self.reset.is_some())
        {
            Some(reason) => self.answer_reset(request, Err(reason)).await,
            None => {
                let (config, ros2) = (self.config.clone(), self.ros2.clone());
                self.reset = Some(PendingReset {
                    request,
                    build: Some(tokio::task::spawn_blocking(move || {
                        config.build_driver_in(ros2.as_ref())
                    })),
                });
            }
        }
    }

    async fn reset_built(
        &mut self,
        built: Result<Result<Box<dyn Driver>, Error>, tokio::task::JoinError>,
    ) {
        let Some(mut pending) = self.reset.take() else {
            return;
        };
        pending.build = None;
        let driver = match built {
            Ok(Ok(driver)) => driver,
            Ok(Err(e)) => {
                let reason = format!("the robot could not be rebuilt: {e}");
                return self.answer_reset(pending.request, Err(reason)).await;
            }
            Err(e) => {
                let reason = format!("the robot could not be rebuilt: {e}");
                return self.answer_reset(pending.request, Err(reason)).await;
            }
        };
        match self.inbox.control.push(Control::Reset(driver)) {
            Ok(()) => self.reset = Some(pending),
            Err(_) => {
                let reason = "busy: the control loop's queue is full".to_owned();
                self.answer_reset(pending.request, Err(reason)).await;
            }
        }
    }

    async fn answer_reset(
        &mut self,
        request: Request<ResetRequest, ResetDone>,
        answer: Result<ResetDone, String>,
    ) {
        let sent = match answer {
            Ok(done) => request.reply(&done).await,
            Err(reason) => {
                tracing::warn!("reset refused: {reason}");
                request.refuse(reason).await
            }
        };
        if let Err(e) = sent {
            self.failed.reply.note(&format_args!("reset reply: {e}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edge() -> Edge {
        Edge {
            robot: "r1".into(),
            scene: World::shelf("r1").scene(),
            latched: None,
            latch_retry_ns: None,
            last_mode: None,
            published: 0,
            scene_replies: 0,
            trials: 0,
        }
    }

    fn state(mode: ControlMode) -> RobotState {
        atmas_testkit::robot_state("r1").seq(1).mode(mode).build()
    }

    fn stopped(id: u64) -> RobotState {
        atmas_testkit::robot_state("r1").seq(1).estop(id).build()
    }

    #[test]
    fn a_latch_that_could_not_be_written_is_tried_again_ten_times_a_second() {
        let mut e = edge();
        let at = |stamp_ns| {
            let mut s = stopped(7);
            s.stamp_ns = stamp_ns;
            s
        };
        assert_eq!(e.latch_change(&at(1_000)), Some(Some(7)));
        e.latch_written(1_000, false);
        assert_eq!(
            e.latch_change(&at(2_000_000)),
            None,
            "not at the next state"
        );
        assert_eq!(e.latch_change(&at(1_000 + LATCH_RETRY_NS)), Some(Some(7)));
        e.latch_written(1_000 + LATCH_RETRY_NS, true);
        e.latched = Some(7);
        assert_eq!(e.latch_change(&at(1_000 + LATCH_RETRY_NS + 1)), None);
    }

    #[test]
    fn the_latch_follows_the_stop_both_ways_and_each_new_stop() {
        let mut e = edge();
        assert_eq!(e.latch_change(&state(ControlMode::Idle)), None);
        assert_eq!(e.latch_change(&stopped(7)), Some(Some(7)));
        e.latched = Some(7);
        assert_eq!(e.latch_change(&stopped(7)), None);
        assert_eq!(e.latch_change(&stopped(9)), Some(Some(9)), "a new stop");
        assert_eq!(e.latch_change(&state(ControlMode::Teleop)), Some(None));
    }

    #[test]
    fn a_mode_is_logged_once_per_change() {
        let mut e = edge();
        assert!(e.mode_changed(ControlMode::Idle));
        assert!(!e.mode_changed(ControlMode::Idle));
        assert!(e.mode_changed(ControlMode::EStop));
    }

    #[test]
    fn resets_are_refused_for_another_robot_or_while_one_is_under_way() {
        let mut e = edge();
        assert!(
            e.reset_refusal("r2", false)
                .is_some_and(|r| r.contains("not r2"))
        );
        assert!(
            e.reset_refusal("r1", true)
                .is_some_and(|r| r.starts_with("busy"))
        );
        assert_eq!(e.reset_refusal("r1", false), None);
        let stopped = e.reset_answer(Err(RefusalReason::EStopped));
        assert!(stopped.is_err_and(|r| r.contains("emergency-stopped")));
        assert_eq!(e.trials, 0, "a refused reset starts no trial");
        let done = e.reset_answer(Ok(41)).expect("carried out");
        assert_eq!(
            (done.robot.as_str(), done.state_seq, e.trials),
            ("r1", 41, 1)
        );
    }

    #[test]
    fn health_failures_count_as_failed_publishes() {
        let e = edge();
        let mut failed = Failed::default();
        failed.publish.note(&"down");
        let counters = e.counters(&failed, 2);
        assert!(
            counters.contains(&counter("publish.failed", 3)),
            "{counters:?}"
        );
    }
}

//! The edge node: the control loop on the bus.

use std::future::Future;
use std::time::{Duration, Instant};

use atmas_proto::bus::{Publisher, Queryable, Subscription};
use atmas_proto::health::{HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    AutonomyRequest, CameraFrame, Counter, GoalId, IntentUpdate, NodeKind, Plan, ResetDone,
    ResetRequest, RobotState, Scene, SceneRequest, TeleopCommand,
};
use atmas_proto::time::now_ns;
use tokio::time::MissedTickBehavior;
use zenoh::Session;

use crate::camera::{Camera, SimCamera, View};
use crate::config::EdgeConfig;
use crate::controller::{ControlCounts, Controller, GateCounts};
use crate::geometry::Solid;
use crate::world::World;
use crate::{Error, Refused};

/// How late control ticks start, for health reports and `atmas bench edge`.
#[derive(Debug, Default)]
struct Timing {
    ticks: u64,
    /// Ticks whose work ended after the next tick was due.
    misses: u64,
    /// Lateness of each tick's start in µs since the last report.
    late_us: Vec<u32>,
}

impl Timing {
    fn record(&mut self, due: tokio::time::Instant, period: Duration) {
        let now = tokio::time::Instant::now();
        let late = now.saturating_duration_since(due);
        self.ticks += 1;
        if late > period {
            self.misses += 1;
        }
        self.late_us
            .push(u32::try_from(late.as_micros()).unwrap_or(u32::MAX));
    }

    /// Counters for the ticks since the last report, then forgets their lateness.
    fn counters(&mut self) -> Vec<Counter> {
        self.late_us.sort_unstable();
        let at = |q: f64| {
            let n = self.late_us.len();
            if n == 0 {
                return 0;
            }
            u64::from(self.late_us[((n - 1) as f64 * q).round() as usize])
        };
        let counters = vec![
            counter("control.ticks", self.ticks),
            counter("control.deadline_misses", self.misses),
            counter("control.late_us.p50", at(0.5)),
            counter("control.late_us.p99", at(0.99)),
            counter("control.late_us.max", at(1.0)),
        ];
        self.late_us.clear();
        counters
    }
}

/// What the camera sees at one instant.
#[derive(Debug)]
struct Snapshot {
    scene: Scene,
    arm: Vec<(usize, Solid)>,
    stamp_ns: u64,
}

/// Renders and publishes camera frames off the control loop: rendering a stereo pair takes
/// milliseconds, several control ticks.
#[derive(Debug)]
struct CameraTask {
    snapshots: tokio::sync::mpsc::Sender<Snapshot>,
    stats: std::sync::Arc<CameraStats>,
    task: tokio::task::JoinHandle<()>,
}

#[derive(Debug, Default)]
struct CameraStats {
    published: std::sync::atomic::AtomicU64,
    /// Snapshots offered while the last one was still rendering.
    skipped: std::sync::atomic::AtomicU64,
    failed: std::sync::atomic::AtomicU64,
}

impl CameraTask {
    fn start(mut camera: Box<dyn Camera>, eyes: [Publisher<CameraFrame>; 2]) -> Self {
        let (snapshots, mut rx) = tokio::sync::mpsc::channel::<Snapshot>(1);
        let stats = std::sync::Arc::new(CameraStats::default());
        let counts = std::sync::Arc::clone(&stats);
        let task = tokio::spawn(async move {
            use std::sync::atomic::Ordering::Relaxed;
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
                                counts.failed.fetch_add(1, Relaxed);
                            }
                        }
                        counts.published.fetch_add(1, Relaxed);
                    }
                    Err(e) => {
                        tracing::warn!("camera frame not rendered: {e}");
                        counts.failed.fetch_add(1, Relaxed);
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
            self.stats
                .skipped
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }

    fn counters(&self) -> [Counter; 3] {
        use std::sync::atomic::Ordering::Relaxed;
        [
            counter("camera.pairs_published", self.stats.published.load(Relaxed)),
            counter("camera.skipped", self.stats.skipped.load(Relaxed)),
            counter("camera.failed", self.stats.failed.load(Relaxed)),
        ]
    }

    async fn stop(self) {
        drop(self.snapshots);
        // A frame in flight finishes; nothing else is waited for.
        let _ = self.task.await;
    }
}

/// Runs the edge node on `session` until `shutdown` resolves.
///
/// Each control tick drains the teleop, autonomy, intent and plan queues into the controller,
/// advances it and publishes the robot state; the scene is published when an item changes
/// hands and answered to queries; the robot's liveliness token lives as long as this function
/// runs.
pub async fn run(
    session: Session,
    config: EdgeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    let mut controller = Controller::new(robot.to_owned(), config.build_driver()?, config.control);

    let state = Publisher::<RobotState>::declare(&session, keys.robot(robot, Topic::State)).await?;
    let scene_key = keys.robot(robot, Topic::Scene);
    let scenes = Publisher::<Scene>::declare(&session, scene_key.clone()).await?;
    let mut scene_queries = Queryable::<SceneRequest>::declare(&session, scene_key, 16).await?;
    let mut resets =
        Queryable::<ResetRequest>::declare(&session, keys.robot(robot, Topic::Reset), 16).await?;
    let mut teleop =
        Subscription::<TeleopCommand>::declare(&session, keys.robot(robot, Topic::Teleop), 1024)
            .await?;
    let mut requests =
        Subscription::<AutonomyRequest>::declare(&session, keys.robot(robot, Topic::Autonomy), 64)
            .await?;
    let mut intents =
        Subscription::<IntentUpdate>::declare(&session, keys.robot(robot, Topic::Intent), 64)
            .await?;
    let mut plans =
        Subscription::<Plan>::declare(&session, keys.robot(robot, Topic::Plan), 64).await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Edge, robot).await?;
    let camera = if config.camera.enabled {
        let eyes = [
            Publisher::<CameraFrame>::declare(&session, keys.robot(robot, Topic::CameraLeft))
                .await?,
            Publisher::<CameraFrame>::declare(&session, keys.robot(robot, Topic::CameraRight))
                .await?,
        ];
        let cam = SimCamera::new(config.camera.calibration(), config.camera.jpeg_quality);
        Some(CameraTask::start(Box::new(cam), eyes))
    } else {
        None
    };
    let token = session
        .liveliness()
        .declare_token(keys.robot(robot, Topic::Alive))
        .await
        .map_err(atmas_proto::Error::from)?;
    tracing::info!(%robot, site = keys.site(), rate_hz = config.rate_hz, "edge running");

    let scene_of = |c: &mut Controller| -> Scene {
        match c.driver().arm() {
            Some(arm) => arm.world().scene(),
            // A replay records a reach to the default shelf; that is the scene it plays in.
            None => World::shelf(robot).scene(),
        }
    };
    scenes.put(&scene_of(&mut controller)).await?;

    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    controller.set_period(period.as_secs_f64());
    // At most one grant is checked at a time.
    let (checked_tx, mut checked) = tokio::sync::mpsc::channel(1);
    let mut control = tokio::time::interval(period);
    control.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut shutter = tokio::time::interval(Duration::from_secs_f64(1.0 / config.camera.rate_hz));
    shutter.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut published: u64 = 0;
    let mut scene_replies: u64 = 0;
    let mut trials: u64 = 0;
    let mut timing = Timing::default();
    let mut last_tick = Instant::now();
    let mut hands: (Option<GoalId>, usize) = (None, 0);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            due = control.tick() => {
                while let Some(d) = teleop.try_recv() {
                    if let Err(why) = controller.teleop(&d.msg) {
                        tracing::debug!(seq = d.msg.seq, "teleop refused: {}", why.as_str());
                    }
                }
                while let Some(d) = requests.try_recv() {
                    match controller.autonomy(&d.msg) {
                        Ok(check) => {
                            tracing::info!(action = ?d.msg.action, "autonomy request");
                            if let Some(check) = check {
                                let done = checked_tx.clone();
                                tokio::task::spawn_blocking(move || {
                                    // The loop is gone only if the node is stopping.
                                    let _ = done.blocking_send(check.run());
                                });
                            }
                        }
                        Err(why) => tracing::warn!(
                            seq = d.msg.seq, "autonomy request refused: {}", why.as_str()
                        ),
                    }
                }
                while let Ok(outcome) = checked.try_recv() {
                    controller.checked(outcome);
                }
                while let Some(d) = intents.try_recv() {
                    controller.intent(d.msg);
                }
                while let Some(d) = plans.try_recv() {
                    controller.plan(d.msg);
                }
                let now = Instant::now();
                let dt = now.duration_since(last_tick).as_secs_f64();
                last_tick = now;
                let s = controller.tick(dt, now_ns());
                let moved = (
                    s.gripper.holding,
                    s.world.as_ref().map_or(0, |w| w.in_bin.len()),
                );
                state.put(&s).await?;
                published += 1;
                if moved != hands {
                    hands = moved;
                    scenes.put(&scene_of(&mut controller)).await?;
                }
                timing.record(due, period);
            }
            _ = shutter.tick(), if camera.is_some() => {
                if let (Some(camera), Some(arm)) = (camera.as_ref(), controller.driver().arm()) {
                    let mut bodies = Vec::new();
                    if arm.chain().bodies(arm.joints(), &mut bodies).is_ok() {
                        camera.offer(Snapshot {
                            scene: arm.world().scene(),
                            arm: bodies,
                            stamp_ns: now_ns(),
                        });
                    }
                }
            }
            Some(request) = scene_queries.recv() => {
                if let Err(e) = request.reply(&scene_of(&mut controller)).await {
                    tracing::warn!("scene reply failed: {e}");
                } else {
                    scene_replies += 1;
                }
            }
            Some(request) = resets.recv() => {
                let outcome = if request.body.robot != robot {
                    Err(format!("this edge drives {robot}, not {}", request.body.robot))
                } else {
                    config
                        .build_driver()
                        .map_err(|e| format!("the robot could not be rebuilt: {e}"))
                        .and_then(|driver| controller.reset(driver))
                };
                let sent = match outcome {
                    Ok(()) => {
                        trials += 1;
                        hands = (None, 0);
                        scenes.put(&scene_of(&mut controller)).await?;
                        request
                            .reply(&ResetDone {
                                robot: robot.to_owned(),
                                state_seq: controller.seq(),
                            })
                            .await
                    }
                    Err(reason) => {
                        tracing::warn!("reset refused: {reason}");
                        request.refuse(reason).await
                    }
                };
                if let Err(e) = sent {
                    tracing::warn!("reset reply failed: {e}");
                }
            }
            _ = report.tick() => {
                let mut counters = vec![
                    counter("state.published", published),
                    counter("scene.replies", scene_replies),
                    counter("trials.started", trials),
                ];
                counters.extend(timing.counters());
                counters.extend(teleop.stats().counters("teleop"));
                counters.extend(gate_counters("teleop", controller.teleop_counts()));
                counters.extend(requests.stats().counters("autonomy"));
                counters.extend(gate_counters("autonomy", controller.request_counts()));
                counters.extend(intents.stats().counters("intent"));
                counters.extend(plans.stats().counters("plan"));
                counters.extend(control_counters(controller.counts()));
                if let Some(camera) = &camera {
                    counters.extend(camera.counters());
                }
                health.publish(counters).await?;
            }
        }
    }
    if let Some(camera) = camera {
        camera.stop().await;
    }
    token.undeclare().await.map_err(atmas_proto::Error::from)?;
    tracing::info!(%robot, "edge stopped");
    Ok(())
}

fn gate_counters(topic: &str, c: GateCounts) -> [Counter; 4] {
    let rejected = |why: Refused| format!("{topic}.rejected.{}", why.as_str());
    [
        counter(format!("{topic}.accepted"), c.accepted),
        counter(rejected(Refused::WrongRobot), c.wrong_robot),
        counter(rejected(Refused::StaleSeq), c.stale_seq),
        counter(rejected(Refused::OutsideWorkspace), c.outside_workspace),
    ]
}

fn control_counters(c: ControlCounts) -> [Counter; 6] {
    [
        counter("control.ik_failures", c.ik_failures),
        counter("control.holds", c.holds),
        counter("autonomy.refused", c.grants_refused),
        counter("autonomy.picks_started", c.picks_started),
        counter("autonomy.picks_done", c.picks_done),
        counter("autonomy.takeovers", c.takeovers),
    ]
}

//! The edge node: the control loop's thread on one side, the bus on the other.
//!
//! The loop ([`crate::control_loop`]) owns the controller and the driver. This side declares
//! the keys, feeds the loop's queues from Zenoh's receive threads, publishes what the loop
//! produces, answers scene and reset queries from what it last saw, builds drivers and checks
//! picks off the loop, keeps the e-stop latch file, and reports health. A failed publish or
//! reply is counted and logged at a bounded rate; it never ends the node.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use atmas_proto::bus::{Listener, Publisher, Queryable, Request};
use atmas_proto::health::{Failures, HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic, port};
use atmas_proto::msg::{
    AutonomyAction, CameraFrame, ControlMode, Counter, NodeKind, ResetDone, ResetRequest,
    RobotState,
};
use atmas_proto::time::now_ns;
use zenoh::Session;

use crate::Error;
use crate::config::EdgeConfig;
use crate::control::control_loop::{self, Control, Inbox, LoopSettings, Outbox, Output, Snapshot};
use crate::control::controller::Controller;
use crate::control::latch::Latch;
use crate::driver::Driver;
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
    build: Option<tokio::task::JoinHandle<Result<Box<dyn Driver>, Error>>>,
}

/// Runs the edge node on `session` until `shutdown` resolves.
///
/// The control loop runs on its own thread at `rate_hz`; the robot's liveliness token lives
/// as long as this function runs.
pub async fn run(
    session: Session,
    config: EdgeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    let latch = config.estop_latch.clone().map(Latch::new);
    let mut latched = latch.as_ref().is_some_and(Latch::engaged);
    if latch.is_none() {
        tracing::info!(%robot, "the e-stop latch is kept in memory only: a restarted edge forgets a stop; set [edge] estop_latch to keep it on disk");
    }
    let mut controller = Controller::new(robot.to_owned(), config.build_driver()?, config.control);
    if latched {
        tracing::warn!(%robot, "the robot was emergency-stopped before this start: it stays stopped until the stop is cleared");
        controller = controller.latched();
    }

    let inbox = Arc::new(Inbox::new());
    let (outbox, mut bell) = Outbox::new().map_err(|source| Error::Io {
        path: "<edge control loop bell>".into(),
        source,
    })?;
    let outbox = Arc::new(outbox);
    let state = Publisher::declare(&session, keys.port(robot, port::STATE)).await?;
    let path = Publisher::declare(&session, keys.port(robot, port::PATH)).await?;
    let scenes = Publisher::declare(&session, keys.port(robot, port::SCENE)).await?;
    let mut scene_queries = Queryable::declare(&session, keys.scene_service(robot), 16).await?;
    let mut resets = Queryable::declare(&session, keys.reset_service(robot), 16).await?;
    let teleop = Listener::declare(&session, keys.port(robot, port::TELEOP), {
        let inbox = Arc::clone(&inbox);
        move |cmd| inbox.teleop.push(cmd).is_ok()
    })
    .await?;
    let requests = Listener::declare(&session, keys.port(robot, port::AUTONOMY), {
        let inbox = Arc::clone(&inbox);
        move |req| {
            if req.action == AutonomyAction::EStop {
                inbox.estop();
                true
            } else {
                inbox.autonomy.push(req).is_ok()
            }
        }
    })
    .await?;
    let heartbeats = Listener::declare(&session, keys.port(robot, port::HEARTBEAT), {
        let inbox = Arc::clone(&inbox);
        move |beat| inbox.heartbeats.push(beat).is_ok()
    })
    .await?;
    let intents = Listener::declare(&session, keys.port(robot, port::INTENT), {
        let inbox = Arc::clone(&inbox);
        move |update| {
            // The newest prediction is the one that matters: make room for it.
            inbox.intents.force_push(update);
            true
        }
    })
    .await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Edge, robot).await?;
    let camera = if config.camera.enabled {
        let eyes = [
            Publisher::declare(&session, keys.port(robot, port::CAMERA_LEFT)).await?,
            Publisher::declare(&session, keys.port(robot, port::CAMERA_RIGHT)).await?,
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
    let mut scene = match controller.driver().arm() {
        Some(arm) => arm.world().scene(),
        None => World::shelf(robot).scene(),
    };
    let control = control_loop::spawn(
        controller,
        Arc::clone(&inbox),
        Arc::clone(&outbox),
        LoopSettings {
            rate_hz: config.rate_hz,
            camera_hz: camera.as_ref().map(|_| config.camera.rate_hz),
            health_period_s: config.health_period_s,
            priority: config.realtime_priority,
        },
    )
    .map_err(|source| Error::Io {
        path: "<edge control thread>".into(),
        source,
    })?;
    tracing::info!(%robot, site = keys.site(), rate_hz = config.rate_hz, "edge running");

    let mut failed = Failed::default();
    let mut published: u64 = 0;
    let mut scene_replies: u64 = 0;
    let mut trials: u64 = 0;
    let (checked_tx, mut checked) = tokio::sync::mpsc::channel(1);
    let mut reset: Option<PendingReset> = None;
    let mut last_mode = None;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            () = bell.rung() => {
                while let Some(out) = outbox.pop() {
                    match out {
                        Output::State(s) => {
                            if last_mode != Some(s.mode) {
                                // The robot's own record of when it held or resumed, which
                                // outlives a network that did not carry the state.
                                tracing::info!(%robot, mode = ?s.mode, stamp_ns = s.stamp_ns, "mode");
                                last_mode = Some(s.mode);
                            }
                            if let Some(latch) = &latch {
                                keep_latch(latch, &s, &mut latched, &mut failed);
                            }
                            match state.put(&s).await {
                                Ok(()) => published += 1,
                                Err(e) => {
                                    // Nobody would see the arm move: it holds until states go out.
                                    inbox.publish_failed();
                                    failed.publish.note(&format_args!("state publish: {e}"));
                                }
                            }
                        }
                        Output::Path(p) => {
                            if let Err(e) = path.put(&p).await {
                                failed.publish.note(&format_args!("path publish: {e}"));
                            }
                        }
                        Output::Scene(s) => {
                            if let Err(e) = scenes.put(&s).await {
                                failed.publish.note(&format_args!("scene publish: {e}"));
                            }
                            scene = s;
                        }
                        Output::Snapshot(snap) => {
                            if let Some(camera) = &camera {
                                camera.offer(snap);
                            }
                        }
                        Output::Check(check) => {
                            let done = checked_tx.clone();
                            tokio::task::spawn_blocking(move || {
                                // The node is gone only if it is stopping.
                                let _ = done.blocking_send(check.run());
                            });
                        }
                        Output::ResetDone(outcome) => {
                            let Some(pending) = reset.take() else { continue };
                            let sent = match outcome {
                                Ok(state_seq) => {
                                    trials += 1;
                                    pending.request.reply(&ResetDone {
                                        robot: robot.to_owned(),
                                        state_seq,
                                    }).await
                                }
                                Err(why) => {
                                    let reason = match why {
                                        atmas_proto::msg::RefusalReason::EStopped => {
                                            "the robot is emergency-stopped; clear the stop first".to_owned()
                                        }
                                        other => format!("refused: {}", other.as_str()),
                                    };
                                    tracing::warn!("reset refused: {reason}");
                                    pending.request.refuse(reason).await
                                }
                            };
                            if let Err(e) = sent {
                                failed.reply.note(&format_args!("reset reply: {e}"));
                            }
                        }
                        Output::Counters(mut counters) => {
                            counters.extend([
                                counter("state.published", published),
                                counter("scene.replies", scene_replies),
                                counter("trials.started", trials),
                                counter("publish.failed", failed.publish.count()),
                                counter("reply.failed", failed.reply.count()),
                                counter("latch.failed", failed.latch.count()),
                            ]);
                            counters.extend(teleop.stats().counters("teleop"));
                            counters.extend(requests.stats().counters("autonomy"));
                            counters.extend(heartbeats.stats().counters("heartbeat"));
                            counters.extend(intents.stats().counters("intent"));
                            counters.extend(scene_queries.stats().counters("scene.query"));
                            counters.extend(resets.stats().counters("reset.query"));
                            if let Some(camera) = &camera {
                                counters.extend(camera.counters());
                            }
                            if let Err(e) = health.publish(counters).await {
                                failed.publish.note(&format_args!("health publish: {e}"));
                            }
                        }
                    }
                }
            }
            Some(outcome) = checked.recv() => {
                if inbox.control.push(Control::Checked(outcome)).is_err() {
                    tracing::warn!("the control loop's queue is full: a checked pick was dropped");
                }
            }
            Some(request) = scene_queries.recv() => {
                match request.reply(&scene).await {
                    Ok(()) => scene_replies += 1,
                    Err(e) => failed.reply.note(&format_args!("scene reply: {e}")),
                }
            }
            Some(request) = resets.recv() => {
                let refusal = if request.body.robot != robot {
                    Some(format!("this edge drives {robot}, not {}", request.body.robot))
                } else if reset.is_some() {
                    Some("busy: a reset is already under way".to_owned())
                } else {
                    None
                };
                match refusal {
                    Some(reason) => {
                        tracing::warn!("reset refused: {reason}");
                        if let Err(e) = request.refuse(reason).await {
                            failed.reply.note(&format_args!("reset reply: {e}"));
                        }
                    }
                    None => {
                        let config = config.clone();
                        reset = Some(PendingReset {
                            request,
                            build: Some(tokio::task::spawn_blocking(move || config.build_driver())),
                        });
                    }
                }
            }
            built = async {
                match reset.as_mut().and_then(|r| r.build.as_mut()) {
                    Some(build) => build.await,
                    None => std::future::pending().await,
                }
            } => {
                let Some(mut pending) = reset.take() else { continue };
                pending.build = None;
                let driver = match built {
                    Ok(Ok(driver)) => driver,
                    Ok(Err(e)) => {
                        let reason = format!("the robot could not be rebuilt: {e}");
                        if let Err(e) = pending.request.refuse(reason).await {
                            failed.reply.note(&format_args!("reset reply: {e}"));
                        }
                        continue;
                    }
                    Err(e) => {
                        if let Err(e) = pending.request.refuse(format!("the robot could not be rebuilt: {e}")).await {
                            failed.reply.note(&format_args!("reset reply: {e}"));
                        }
                        continue;
                    }
                };
                match inbox.control.push(Control::Reset(driver)) {
                    Ok(()) => reset = Some(pending),
                    Err(_) => {
                        if let Err(e) = pending.request.refuse("busy: the control loop's queue is full").await {
                            failed.reply.note(&format_args!("reset reply: {e}"));
                        }
                    }
                }
            }
        }
    }
    tokio::task::spawn_blocking(move || control.stop())
        .await
        .map_err(|_| Error::Io {
            path: "<edge control thread>".into(),
            source: std::io::Error::other("the control loop did not stop cleanly"),
        })?;
    if let Some(camera) = camera {
        camera.stop().await;
    }
    token.undeclare().await.map_err(atmas_proto::Error::from)?;
    tracing::info!(%robot, "edge stopped");
    Ok(())
}

/// Keeps the latch file in step with the state about to be published: written before a state
/// reports the stop, removed once one reports it cleared.
fn keep_latch(latch: &Latch, state: &RobotState, latched: &mut bool, failed: &mut Failed) {
    let stopped = state.mode == ControlMode::EStop;
    if stopped == *latched {
        return;
    }
    let done = if stopped {
        latch.engage(&state.robot, now_ns())
    } else {
        latch.release()
    };
    match done {
        Ok(()) => *latched = stopped,
        Err(e) => failed.latch.note(&e),
    }
}

//! The cloud node on the bus: robot registry, motion-library service and per-robot inference.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use atmas_proto::bus::{DeclaredKey, Publisher, Queryable, Request, Subscription};
use atmas_proto::health::{Failures, HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic, port};
use atmas_proto::msg::{
    DemoSet, IntentUpdate, MAX_EXPORT, MAX_EXPORT_SAMPLES, MotionLibrary, NodeKind, Plan,
    RobotState,
};
use atmas_proto::time::now_ns;
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{mpsc, watch};
use tokio::time::MissedTickBehavior;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::Error;
use crate::config::CloudConfig;
use crate::inference::Tracker;
use crate::intent::GoalSet;
use crate::quota::{self, Quotas};
use crate::registry::Registry;
use crate::service::{self, DemoCounts, Job, Learned, blocking};
use crate::store::Store;

/// Counters the loop keeps besides the bus's own.
#[derive(Debug, Default)]
struct Counts {
    key_mismatch: u64,
    no_token: u64,
    stamp_ahead: u64,
    stamp_behind: u64,
    intents: u64,
    publish_failed: u64,
}

/// What the node declares on the bus for each robot while it is registered.
#[derive(Debug)]
struct Outlets {
    intent: Publisher<IntentUpdate>,
    plan: Publisher<Plan>,
    /// The robot's state key: without it every state would be routed by matching it against
    /// every robot's keys, and at a thousand robots that, not inference, is what falls behind.
    _state: DeclaredKey,
}

impl Outlets {
    async fn declare(session: &Session, keys: &Keys, robot: &str) -> Result<Self, Error> {
        Ok(Self {
            intent: Publisher::declare(session, keys.port(robot, port::INTENT)).await?,
            plan: Publisher::declare(session, keys.port(robot, port::PLAN)).await?,
            _state: DeclaredKey::declare(session, keys.robot(robot, Topic::State)).await?,
        })
    }
}

/// Events that failed, by kind: each is counted and logged sparsely, and the node goes on.
#[derive(Debug)]
struct Failed {
    join: Failures,
    library: Failures,
    health: Failures,
}

impl Default for Failed {
    fn default() -> Self {
        Self {
            join: Failures::new("declaring a joining robot's publishers"),
            library: Failures::new("applying a new library version"),
            health: Failures::new("health publish"),
        }
    }
}

/// Swaps `next` in and publishes it; a failure is noted in `failed`, and the node keeps the
/// library it had.
async fn apply(
    library: &mut Arc<MotionLibrary>,
    goals: &mut Arc<GoalSet>,
    next: MotionLibrary,
    registry: &mut Registry,
    config: &CloudConfig,
    publisher: &Publisher<MotionLibrary>,
    failed: &mut Failures,
) {
    let applied = match swap(library, goals, next, registry, config) {
        Ok(()) => publisher.put(library).await.map_err(Error::from),
        Err(e) => Err(e),
    };
    if let Err(e) = applied {
        failed.note(&e);
    }
}

/// Runs the cloud node on `session` until `shutdown` resolves.
pub async fn run(
    session: Session,
    config: CloudConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let task = config.task.clone();
    let learn_settings = config.dmp.learn_settings();
    let path = config.store_path();
    let store = Arc::new(blocking(move || Store::open(&path)).await?);
    let (first, due, rollbacks) = {
        let (store, task, goals) = (Arc::clone(&store), task.clone(), config.goals.clone());
        let (per_goal, seed) = (config.seed_demos_per_goal, config.seed);
        blocking(move || {
            let first = service::prepare(&store, &task, &goals, per_goal, seed, &learn_settings)?;
            let due = service::learning_due(&store, &first)?;
            Ok((first, due, store.rollbacks()?))
        })
        .await?
    };
    let mut goals = GoalSet::from_library(&first)?;
    let mut library = Arc::new(first);

    let mut states = Subscription::declare(&session, keys.every_port(port::STATE), 8192).await?;
    // History delivers the tokens of robots that were up before this node, all at once while
    // the subscriber is being declared: a bounded channel nobody drains yet would stall that
    // declaration once a site has more robots than the channel holds. Presence changes are as
    // many as robots come and go, so an unbounded channel fed by the callback is safe.
    let (presence_tx, mut presence) = mpsc::unbounded_channel::<(String, SampleKind)>();
    let _presence = session
        .liveliness()
        .declare_subscriber(keys.every_robot(Topic::Alive))
        .history(true)
        .callback(move |sample| {
            let _ = presence_tx.send((sample.key_expr().as_str().to_owned(), sample.kind()));
        })
        .await
        .map_err(atmas_proto::Error::from)?;
    let mut registry_q = Queryable::declare(&session, keys.registry_service(), 64).await?;
    let library_pub = Publisher::declare(&session, keys.library_port(&task)).await?;
    let mut library_q = Queryable::declare(&session, keys.library_service(&task), 64).await?;
    let mut demo_q = Queryable::declare(&session, keys.demos_service(&task), 256).await?;
    let mut demo_sub = Subscription::declare(&session, keys.demos_port(&task), 256).await?;
    let mut versions_q = Queryable::declare(&session, keys.versions_service(&task), 16).await?;
    let mut export_q = Queryable::declare(&session, keys.export_service(&task), 16).await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Cloud, &config.id).await?;

    // The learner's wake-up: the rollbacks made when the newest demonstration was stored.
    let (wake, wake_rx) = watch::channel(rollbacks);
    if due {
        tracing::info!("demonstrations arrived after the newest version; learning again");
        wake.send_modify(|_| {});
    }
    let (learned_tx, mut learned) = mpsc::channel::<Learned>(4);
    let superseded = Arc::new(AtomicU64::new(0));
    let learner = tokio::spawn(service::learner(
        Arc::clone(&store),
        task.clone(),
        learn_settings,
        Duration::from_millis(config.learn_delay_ms),
        wake_rx,
        learned_tx,
        Arc::clone(&superseded),
    ));
    // Every library change the loop makes or takes carries the rollbacks made before it; a
    // learned version from before the last rollback applied is stale and not taken.
    let mut applied_rollbacks = rollbacks;
    // One writer in front of the store, behind a bounded queue: a burst beyond it is refused as
    // busy at once instead of piling up tasks that wait for the store.
    let (jobs, jobs_rx) = mpsc::channel::<Job>(config.demo_queue);
    let quotas = Arc::new(Mutex::new(Quotas::new(
        config.demos_per_minute,
        config.demos_pending_per_operator,
    )));
    let demo_counts = Arc::new(DemoCounts::default());
    let writer = tokio::spawn(service::writer(
        Arc::clone(&store),
        config.goals.clone(),
        jobs_rx,
        Arc::clone(&quotas),
        Arc::clone(&demo_counts),
        wake,
    ));
    library_pub.put(&library).await?;
    tracing::info!(
        id = %config.id, site = keys.site(), %task, version = library.version, "cloud running"
    );

    // Inference runs on this node's monotonic clock from here, never on the robots' stamps.
    let started = Instant::now();
    let period_ns = (1e9 / config.inference_rate_hz) as u64;
    let mut registry = Registry::default();
    let mut outlets: HashMap<String, Outlets> = HashMap::new();
    let mut counts = Counts::default();
    let mut failed = Failed::default();
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            Some((key, kind)) = presence.recv() => {
                let Some(robot) = keys.robot_of(&key) else {
                    tracing::warn!("liveliness token on unexpected key {key}");
                    continue;
                };
                match kind {
                    SampleKind::Put => {
                        tracing::info!(%robot, "robot joined");
                        registry.joined(robot);
                        match Outlets::declare(&session, &keys, robot).await {
                            Ok(out) => {
                                outlets.insert(robot.to_owned(), out);
                            }
                            Err(e) => {
                                failed.join.note(&e);
                            }
                        }
                    }
                    SampleKind::Delete => {
                        tracing::info!(%robot, "robot left; its state is freed");
                        registry.left(robot);
                        outlets.remove(robot);
                    }
                }
            }
            Some(first) = states.recv() => {
                // Read once per batch: the states of a batch were all waiting when it began.
                let clock = Clock {
                    wall_ns: now_ns(),
                    received_ns: u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX),
                };
                // Drain what has queued up before going back to select: at a thousand robots
                // the per-wake-up cost, not the inference, is what falls behind.
                let mut next = Some(first);
                for _ in 0..STATE_BATCH {
                    let Some(d) = next.take() else { break };
                    if let Some(update) =
                        infer(&keys, &mut registry, &mut counts, &config, &goals, period_ns, clock, d)
                        && let Some(out) = outlets.get(&update.intent.robot)
                    {
                        let sent = out.intent.put(&update.intent).await;
                        let planned = out.plan.put(&update.plan).await;
                        if sent.is_err() || planned.is_err() {
                            counts.publish_failed += 1;
                        } else {
                            counts.intents += 1;
                        }
                    }
                    next = states.try_recv();
                }
            }
            Some(request) = registry_q.recv() => {
                reply(request, Ok(registry.snapshot())).await;
            }
            Some(request) = library_q.recv() => {
                let answer = match request.body.version {
                    None => Ok(MotionLibrary::clone(&library)),
                    Some(v) if v == library.version => Ok(MotionLibrary::clone(&library)),
                    Some(v) => {
                        let store = Arc::clone(&store);
                        blocking(move || store.version(v)?.ok_or(Error::NoSuchVersion(v))).await
                    }
                };
                reply(request, answer).await;
            }
            Some(request) = demo_q.recv() => {
                if let Some((job, e)) =
                    enqueue(&jobs, &quotas, &demo_counts, &config, Job::Query(request))
                {
                    job.answer(Err(e)).await;
                }
            }
            Some(d) = demo_sub.recv() => {
                if let Some((job, e)) =
                    enqueue(&jobs, &quotas, &demo_counts, &config, Job::Put(d.msg))
                {
                    tracing::debug!("demonstration {} refused: {e}", job.demo().id);
                }
            }
            Some(request) = versions_q.recv() => {
                let rollback = request.body.rollback;
                let s = Arc::clone(&store);
                let result = blocking(move || {
                    let restored = rollback.map(|v| s.rollback(v)).transpose()?;
                    Ok((restored, service::versions(&s)?))
                })
                .await;
                let answer = match result {
                    Ok((restored, list)) => {
                        if let Some((lib, made)) = restored {
                            tracing::info!(version = lib.version, "rolled the library back");
                            applied_rollbacks = made;
                            apply(&mut library, &mut goals, lib, &mut registry, &config, &library_pub, &mut failed.library).await;
                        }
                        Ok(list)
                    }
                    Err(e) => Err(e),
                };
                reply(request, answer).await;
            }
            Some(request) = export_q.recv() => {
                let s = Arc::clone(&store);
                let answer = blocking(move || {
                    let demos = s.demos()?;
                    let samples: usize = demos.iter().map(|d| d.samples.len()).sum();
                    if demos.len() > MAX_EXPORT || samples > MAX_EXPORT_SAMPLES {
                        return Err(Error::Store(format!(
                            "{} demonstrations of {samples} samples are more than one export \
                             carries ({MAX_EXPORT} of {MAX_EXPORT_SAMPLES})",
                            demos.len()
                        )));
                    }
                    Ok(DemoSet { demos })
                })
                .await;
                reply(request, answer).await;
            }
            Some(l) = learned.recv() => {
                if l.rollbacks < applied_rollbacks {
                    superseded.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(
                        version = l.library.version,
                        "a rollback came after this version was learned; the rollback stands"
                    );
                } else {
                    apply(&mut library, &mut goals, l.library, &mut registry, &config, &library_pub, &mut failed.library).await;
                }
            }
            _ = report.tick() => {
                let mut counters = vec![
                    counter("robots.alive", registry.len() as u64),
                    counter("state.rejected.key_mismatch", counts.key_mismatch),
                    counter("state.rejected.stamp_ahead", counts.stamp_ahead),
                    counter("state.rejected.stamp_behind", counts.stamp_behind),
                    counter("state.ignored.no_token", counts.no_token),
                    counter("intent.published", counts.intents),
                    counter("intent.publish_failed", counts.publish_failed),
                    counter("library.version", library.version),
                    counter("library.learning_superseded", superseded.load(Ordering::Relaxed)),
                ];
                counters.extend(demo_counters(&demo_counts, &jobs, config.demo_queue));
                counters.extend(states.stats().counters("state"));
                counters.extend(registry_q.stats().counters("registry"));
                counters.extend(demo_q.stats().counters("demos.query"));
                counters.extend(demo_sub.stats().counters("demos.put"));
                counters.extend(library_q.stats().counters("library.query"));
                counters.extend(versions_q.stats().counters("versions.query"));
                counters.extend(export_q.stats().counters("export.query"));
                if let Err(e) = health.publish(counters).await {
                    failed.health.note(&e);
                }
            }
        }
    }
    // The writer stores what is queued (a bounded amount) and ends; with it goes the learner's
    // wake-up, and the learner ends after any learning under way, so the store is closed when
    // `run` returns and a restart can open it.
    drop(jobs);
    if let Err(e) = writer.await {
        tracing::warn!("the demonstration writer ended abnormally: {e}");
    }
    drop(learned);
    if let Err(e) = learner.await {
        tracing::warn!("the learner ended abnormally: {e}");
    }
    tracing::info!(id = %config.id, "cloud stopped");
    Ok(())
}

/// Most states handled per wake-up of the loop.
const STATE_BATCH: usize = 256;

/// When a batch of states is handled.
#[derive(Debug, Clone, Copy)]
struct Clock {
    /// This node's wall clock, Unix ns, to judge the states' stamps by.
    wall_ns: u64,
    /// This node's monotonic clock since it started, to schedule inference on.
    received_ns: u64,
}

/// Why a stamp is refused, if it is: further from `now_ns` than the config allows.
fn stamp_refusal(config: &CloudConfig, stamp_ns: u64, now_ns: u64) -> Option<Skew> {
    let limit = |ms: u64| (ms > 0).then(|| ms.saturating_mul(1_000_000));
    let ahead = stamp_ns.saturating_sub(now_ns);
    let behind = now_ns.saturating_sub(stamp_ns);
    if limit(config.max_stamp_ahead_ms).is_some_and(|l| ahead > l) {
        Some(Skew::Ahead)
    } else if limit(config.max_stamp_behind_ms).is_some_and(|l| behind > l) {
        Some(Skew::Behind)
    } else {
        None
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Skew {
    Ahead,
    Behind,
}

/// Registers one state and runs its robot's inference on it.
#[allow(clippy::too_many_arguments)]
fn infer(
    keys: &Keys,
    registry: &mut Registry,
    counts: &mut Counts,
    config: &CloudConfig,
    goals: &Arc<GoalSet>,
    period_ns: u64,
    clock: Clock,
    d: atmas_proto::bus::Delivery<RobotState>,
) -> Option<crate::inference::Update> {
    // A state must come from the robot it names, or one robot could pose as another.
    if keys.robot_of(d.key.as_str()) != Some(d.msg.robot.as_str()) {
        counts.key_mismatch += 1;
        return None;
    }
    // Nor is a state taken whose stamp no synchronised clock would give: it would reach the
    // robot's guidance (the plan starts at the state's stamp) and the registry as if current.
    match stamp_refusal(config, d.msg.stamp_ns, clock.wall_ns) {
        Some(Skew::Ahead) => {
            counts.stamp_ahead += 1;
            return None;
        }
        Some(Skew::Behind) => {
            counts.stamp_behind += 1;
            return None;
        }
        None => {}
    }
    let Some(robot) = registry.state(d.msg) else {
        counts.no_token += 1;
        return None;
    };
    let tracker = robot
        .tracker
        .get_or_insert_with(|| Tracker::new(&config.predictor, Arc::clone(goals)));
    let state = robot.latest.as_ref()?;
    tracker.observe(state, clock.received_ns, period_ns, config.plan_speed_mps)
}

/// Makes `next` the library in use: every robot's predictor moves to it, keeping the robot.
fn swap(
    library: &mut Arc<MotionLibrary>,
    goals: &mut Arc<GoalSet>,
    next: MotionLibrary,
    registry: &mut Registry,
    config: &CloudConfig,
) -> Result<(), Error> {
    *goals = GoalSet::from_library(&next)?;
    *library = Arc::new(next);
    for robot in registry.robots_mut() {
        if let Some(t) = robot.tracker.as_mut() {
            t.swap(&config.predictor, Arc::clone(goals));
        }
    }
    Ok(())
}

/// Answers `request` with `answer`, or with the error as the refusal's reason.
async fn reply<Req, Rep: atmas_proto::wire::Message>(
    request: Request<Req, Rep>,
    answer: Result<Rep, Error>,
) {
    let sent = match answer {
        Ok(rep) => request.reply(&rep).await,
        Err(e) => request.refuse(e.to_string()).await,
    };
    if let Err(e) = sent {
        tracing::warn!("reply failed: {e}");
    }
}

/// Queues `job` for the store writer if its operator's quota and the queue have room;
/// otherwise hands it back with the refusal, counted.
fn enqueue(
    jobs: &mpsc::Sender<Job>,
    quotas: &Mutex<Quotas>,
    counts: &DemoCounts,
    config: &CloudConfig,
    job: Job,
) -> Option<(Job, Error)> {
    let operator = job.demo().operator.clone();
    let mut q = quotas.lock().unwrap_or_else(|e| e.into_inner());
    if let Err(why) = q.admit(&operator, Instant::now()) {
        let e = match why {
            quota::Refused::Rate => {
                DemoCounts::bump(&counts.quota_rate);
                Error::Quota {
                    operator,
                    limit: format!(
                        "sent its {} demonstrations of the minute already",
                        config.demos_per_minute
                    ),
                }
            }
            quota::Refused::Pending => {
                DemoCounts::bump(&counts.quota_pending);
                Error::Quota {
                    operator,
                    limit: format!(
                        "has {} demonstrations waiting to be stored already",
                        config.demos_pending_per_operator
                    ),
                }
            }
            quota::Refused::Operators => {
                DemoCounts::bump(&counts.quota_operators);
                Error::Busy(format!(
                    "{} operators have demonstrations under way; try again later",
                    quota::MAX_OPERATORS
                ))
            }
        };
        return Some((job, e));
    }
    match jobs.try_send(job) {
        Ok(()) => None,
        Err(TrySendError::Full(job) | TrySendError::Closed(job)) => {
            q.release(&operator, true);
            DemoCounts::bump(&counts.busy);
            Some((
                job,
                Error::Busy(format!(
                    "{} demonstrations are waiting to be stored; try again later",
                    config.demo_queue
                )),
            ))
        }
    }
}

/// The demonstration path's health counters.
fn demo_counters(
    counts: &DemoCounts,
    jobs: &mpsc::Sender<Job>,
    depth: usize,
) -> Vec<atmas_proto::msg::Counter> {
    let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
    vec![
        counter("demos.stored", get(&counts.stored)),
        counter("demos.retried", get(&counts.retried)),
        counter("demos.refused", counts.refused()),
        counter("demos.refused.invalid", get(&counts.invalid)),
        counter("demos.refused.duplicate", get(&counts.duplicate)),
        counter("demos.refused.store_failed", get(&counts.store_failed)),
        counter("demos.refused.busy", get(&counts.busy)),
        counter("demos.refused.quota_rate", get(&counts.quota_rate)),
        counter("demos.refused.quota_pending", get(&counts.quota_pending)),
        counter(
            "demos.refused.quota_operators",
            get(&counts.quota_operators),
        ),
        counter("demos.queued", depth.saturating_sub(jobs.capacity()) as u64),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_judged_against_both_limits_without_overflow() {
        let config = CloudConfig {
            max_stamp_ahead_ms: 5,
            max_stamp_behind_ms: 60,
            ..CloudConfig::default()
        };
        let now = 1_000_000_000_000;
        let ms = 1_000_000;
        assert_eq!(stamp_refusal(&config, now, now), None);
        assert_eq!(stamp_refusal(&config, now + 5 * ms, now), None);
        assert_eq!(
            stamp_refusal(&config, now + 5 * ms + 1, now),
            Some(Skew::Ahead)
        );
        assert_eq!(stamp_refusal(&config, now - 60 * ms, now), None);
        assert_eq!(
            stamp_refusal(&config, now - 60 * ms - 1, now),
            Some(Skew::Behind)
        );
        assert_eq!(stamp_refusal(&config, u64::MAX, now), Some(Skew::Ahead));
        assert_eq!(stamp_refusal(&config, 0, now), Some(Skew::Behind));
        assert_eq!(stamp_refusal(&config, u64::MAX, 0), Some(Skew::Ahead));
        assert_eq!(stamp_refusal(&config, 0, u64::MAX), Some(Skew::Behind));
        let off = CloudConfig {
            max_stamp_ahead_ms: 0,
            max_stamp_behind_ms: 0,
            ..CloudConfig::default()
        };
        assert_eq!(stamp_refusal(&off, u64::MAX, 0), None);
        assert_eq!(stamp_refusal(&off, 0, u64::MAX), None);
        let huge = CloudConfig {
            max_stamp_ahead_ms: u64::MAX,
            ..off
        };
        assert_eq!(
            stamp_refusal(&huge, u64::MAX, 0),
            None,
            "a limit past the clock's end"
        );
    }
}

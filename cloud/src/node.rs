//! The cloud node on the bus: robot registry, motion-library service and per-robot inference.

use std::collections::HashMap;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use atmas_proto::bus::{DeclaredKey, Publisher, Queryable, Request, Subscription};
use atmas_proto::health::{HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    DemoReceipt, DemoSet, Demonstration, ExportRequest, IntentUpdate, LibraryRequest, MAX_EXPORT,
    MotionLibrary, NodeKind, Plan, RegistryRequest, RobotState, VersionsRequest,
};
use tokio::sync::mpsc;
use tokio::time::MissedTickBehavior;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::Error;
use crate::config::CloudConfig;
use crate::inference::Tracker;
use crate::intent::GoalSet;
use crate::registry::Registry;
use crate::service::{self, blocking};
use crate::store::Store;

/// Counters the loop keeps besides the bus's own.
#[derive(Debug, Default)]
struct Counts {
    key_mismatch: u64,
    no_token: u64,
    intents: u64,
    demos_stored: u64,
    demos_refused: u64,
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
    let (first, due) = {
        let (store, task, goals) = (Arc::clone(&store), task.clone(), config.goals.clone());
        let (per_goal, seed) = (config.seed_demos_per_goal, config.seed);
        blocking(move || {
            let first = service::prepare(&store, &task, &goals, per_goal, seed, &learn_settings)?;
            let due = service::learning_due(&store, &first)?;
            Ok((first, due))
        })
        .await?
    };
    let mut goals = GoalSet::from_library(&first)?;
    let mut library = Arc::new(first);

    let mut states =
        Subscription::<RobotState>::declare(&session, keys.every_robot(Topic::State), 8192).await?;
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
    let mut registry_q =
        Queryable::<RegistryRequest>::declare(&session, keys.registry(), 64).await?;
    let library_pub = Publisher::<MotionLibrary>::declare(&session, keys.library(&task)).await?;
    let mut library_q =
        Queryable::<LibraryRequest>::declare(&session, keys.library(&task), 64).await?;
    let mut demo_q = Queryable::<Demonstration>::declare(&session, keys.demos(&task), 256).await?;
    let mut demo_sub =
        Subscription::<Demonstration>::declare(&session, keys.demos(&task), 256).await?;
    let mut versions_q =
        Queryable::<VersionsRequest>::declare(&session, keys.versions(&task), 16).await?;
    let mut export_q =
        Queryable::<ExportRequest>::declare(&session, keys.export(&task), 16).await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Cloud, &config.id).await?;

    let (wake, wake_rx) = mpsc::channel::<()>(1);
    let (learned_tx, mut learned) = mpsc::channel::<MotionLibrary>(4);
    let (stored_tx, mut stored) = mpsc::channel::<bool>(256);
    let learner = tokio::spawn(service::learner(
        Arc::clone(&store),
        task.clone(),
        learn_settings,
        Duration::from_millis(config.learn_delay_ms),
        wake_rx,
        learned_tx,
    ));
    if due {
        tracing::info!("demonstrations arrived after the newest version; learning again");
        let _ = wake.try_send(());
    }
    library_pub.put(&library).await?;
    tracing::info!(
        id = %config.id, site = keys.site(), %task, version = library.version, "cloud running"
    );

    // Demonstration stores in flight; awaited at shutdown so the store is closed when `run`
    // returns and a restart can open it.
    let mut in_flight = tokio::task::JoinSet::new();
    let period_ns = (1e9 / config.inference_rate_hz) as u64;
    let mut registry = Registry::default();
    let mut outlets: HashMap<String, Outlets> = HashMap::new();
    let mut counts = Counts::default();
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
                        outlets.insert(robot.to_owned(), Outlets {
                            intent: Publisher::declare(&session, keys.robot(robot, Topic::Intent))
                                .await?,
                            plan: Publisher::declare(&session, keys.robot(robot, Topic::Plan))
                                .await?,
                            _state: DeclaredKey::declare(&session, keys.robot(robot, Topic::State))
                                .await?,
                        });
                    }
                    SampleKind::Delete => {
                        tracing::info!(%robot, "robot left; its state is freed");
                        registry.left(robot);
                        outlets.remove(robot);
                    }
                }
            }
            Some(first) = states.recv() => {
                // Drain what has queued up before going back to select: at a thousand robots
                // the per-wake-up cost, not the inference, is what falls behind.
                let mut next = Some(first);
                for _ in 0..STATE_BATCH {
                    let Some(d) = next.take() else { break };
                    if let Some(update) = infer(&keys, &mut registry, &mut counts, &config, &goals, period_ns, d)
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
            Some(_) = in_flight.join_next() => {}
            Some(request) = demo_q.recv() => {
                in_flight.spawn(store_demo(
                    Arc::clone(&store), config.goals.clone(), request.body.clone(),
                    Some(request), wake.clone(), stored_tx.clone(),
                ));
            }
            Some(d) = demo_sub.recv() => {
                in_flight.spawn(store_demo(
                    Arc::clone(&store), config.goals.clone(), d.msg,
                    None, wake.clone(), stored_tx.clone(),
                ));
            }
            Some(ok) = stored.recv() => {
                if ok { counts.demos_stored += 1 } else { counts.demos_refused += 1 }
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
                        if let Some(lib) = restored {
                            tracing::info!(version = lib.version, "rolled the library back");
                            swap(&mut library, &mut goals, lib, &mut registry, &config)?;
                            library_pub.put(&library).await?;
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
                    if demos.len() > MAX_EXPORT {
                        return Err(Error::Store(format!(
                            "{} demonstrations are more than one export carries ({MAX_EXPORT})",
                            demos.len()
                        )));
                    }
                    Ok(DemoSet { demos })
                })
                .await;
                reply(request, answer).await;
            }
            Some(lib) = learned.recv() => {
                swap(&mut library, &mut goals, lib, &mut registry, &config)?;
                library_pub.put(&library).await?;
            }
            _ = report.tick() => {
                let mut counters = vec![
                    counter("robots.alive", registry.len() as u64),
                    counter("state.rejected.key_mismatch", counts.key_mismatch),
                    counter("state.ignored.no_token", counts.no_token),
                    counter("intent.published", counts.intents),
                    counter("intent.publish_failed", counts.publish_failed),
                    counter("library.version", library.version),
                    counter("demos.stored", counts.demos_stored),
                    counter("demos.refused", counts.demos_refused),
                ];
                counters.extend(states.stats().counters("state"));
                counters.extend(registry_q.stats().counters("registry"));
                counters.extend(demo_q.stats().counters("demos.query"));
                counters.extend(demo_sub.stats().counters("demos.put"));
                counters.extend(library_q.stats().counters("library.query"));
                health.publish(counters).await?;
            }
        }
    }
    drop(wake);
    while in_flight.join_next().await.is_some() {}
    // With every sender gone the learner ends after any learning under way.
    if let Err(e) = learner.await {
        tracing::warn!("the learner ended abnormally: {e}");
    }
    tracing::info!(id = %config.id, "cloud stopped");
    Ok(())
}

/// Most states handled per wake-up of the loop.
const STATE_BATCH: usize = 256;

/// Registers one state and runs its robot's inference on it.
fn infer(
    keys: &Keys,
    registry: &mut Registry,
    counts: &mut Counts,
    config: &CloudConfig,
    goals: &Arc<GoalSet>,
    period_ns: u64,
    d: atmas_proto::bus::Delivery<RobotState>,
) -> Option<crate::inference::Update> {
    // A state must come from the robot it names, or one robot could pose as another.
    if keys.robot_of(d.key.as_str()) != Some(d.msg.robot.as_str()) {
        counts.key_mismatch += 1;
        return None;
    }
    let Some(robot) = registry.state(d.msg) else {
        counts.no_token += 1;
        return None;
    };
    let tracker = robot
        .tracker
        .get_or_insert_with(|| Tracker::new(&config.predictor, Arc::clone(goals)));
    let state = robot.latest.as_ref()?;
    tracker.observe(state, period_ns, config.plan_speed_mps)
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
    request: Request<Req>,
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

/// Checks and durably stores one demonstration; acknowledges only after the commit.
async fn store_demo(
    store: Arc<Store>,
    goals: Vec<atmas_proto::msg::Goal>,
    demo: Demonstration,
    request: Option<Request<Demonstration>>,
    wake: mpsc::Sender<()>,
    stored: mpsc::Sender<bool>,
) {
    let id = demo.id.clone();
    let result = match service::refusal(&goals, &demo) {
        Some(reason) => Err(Error::Demo {
            id: id.clone(),
            reason,
        }),
        None => blocking(move || store.add_demo(&demo)).await,
    };
    let ok = result.is_ok();
    match &result {
        Ok(_) => {
            // A full channel means a wake-up is already pending.
            let _ = wake.try_send(());
        }
        Err(e) => tracing::warn!("demonstration refused: {e}"),
    }
    let _ = stored.send(ok).await;
    if let Some(request) = request {
        reply(
            request,
            result.map(|n| DemoReceipt {
                id,
                stored_for_goal: n,
            }),
        )
        .await;
    }
}

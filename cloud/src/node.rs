//! The cloud node on the bus: robot registry, motion-library service and per-robot inference.
//!
//! The node is three parts: its [`Ports`] (typed, from the proto key table, each counted in
//! the health report where it is declared), its state [`Cloud`] (the registry, the library in
//! use and the counts, with no I/O), and the [`Pump`] that moves events between them. A
//! failed event (a robot joining, a publish, a reply) is counted and logged at a bounded
//! rate; only the shutdown ends the node.

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use atmas_proto::bus::{DeclaredKey, Delivery, Publisher, Queryable, Request, Subscription};
use atmas_proto::health::{self, Failures, HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic, port};
use atmas_proto::msg::{
    Counter, DemoReceipt, DemoSet, Demonstration, ExportRequest, IntentUpdate, LibraryRequest,
    LibraryVersions, MAX_EXPORT, MAX_EXPORT_SAMPLES, MotionLibrary, NodeKind, Plan,
    RegistryRequest, RegistrySnapshot, RobotState, TrialResult, TrialStart, TrialTrace,
    VersionsRequest,
};
use atmas_proto::time::now_ns;
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::Error;
use crate::config::CloudConfig;
use crate::inference::{Tracker, Update};
use crate::intake::Intake;
use crate::intent::GoalSet;
use crate::presence::Presence;
use crate::quota::{self, Quotas};
use crate::registry::Registry;
use crate::service::{self, DemoCounts, Job, Learned, Sent, blocking};
use crate::store::Store;
use crate::trial::Trace;

atmas_proto::counts! {
    /// What the node did with the states it heard and the inferences it made.
    struct Counts {
        key_mismatch => "state.rejected.key_mismatch",
        stamp_ahead => "state.rejected.stamp_ahead",
        stamp_behind => "state.rejected.stamp_behind",
        no_token => "state.ignored.no_token",
        intents => "intent.published",
        publish_failed => "intent.publish_failed",
        trials_started => "trial.started",
        trial_key_mismatch => "trial.rejected.key_mismatch",
        trial_no_robot => "trial.rejected.no_robot",
        trial_stamp_ahead => "trial.rejected.stamp_ahead",
        trial_stamp_behind => "trial.rejected.stamp_behind",
        trial_replayed => "trial.rejected.replayed",
        traces => "trace.published",
        trace_failed => "trace.publish_failed",
    }
}

/// What the node declares on the bus for each robot while it is registered.
#[derive(Debug)]
struct Outlets {
    intent: Publisher<IntentUpdate>,
    plan: Publisher<Plan>,
    trace: Publisher<TrialTrace>,
    /// The robot's state key: without it every state would be routed by matching it against
    /// every robot's keys, and at a thousand robots that, not inference, is what falls behind.
    _state: DeclaredKey,
    /// Times the robot came back while its outlets were kept: a flapping token would
    /// otherwise write two log lines a flap.
    returns: u64,
}

impl Outlets {
    async fn declare(session: &Session, keys: &Keys, robot: &str) -> Result<Self, Error> {
        Ok(Self {
            intent: Publisher::declare(session, keys.port(robot, port::INTENT)).await?,
            plan: Publisher::declare(session, keys.port(robot, port::PLAN)).await?,
            trace: Publisher::declare(session, keys.port(robot, port::TRACE)).await?,
            _state: DeclaredKey::declare(session, keys.robot(robot, Topic::State)).await?,
            returns: 0,
        })
    }
}

/// Events that failed, by kind: each is counted and logged sparsely, and the node goes on.
#[derive(Debug)]
struct Failed {
    join: Failures,
    library: Failures,
    reply: Failures,
}

impl Default for Failed {
    fn default() -> Self {
        Self {
            join: Failures::new("declaring a joining robot's publishers"),
            library: Failures::new("applying a new library version"),
            reply: Failures::new("reply"),
        }
    }
}

/// The site-wide ports of the node, each registered with the health report as it is
/// declared.
struct Ports {
    states: Intake,
    trial_starts: Subscription<TrialStart>,
    trial_ends: Subscription<TrialResult>,
    presence: Presence,
    registry: Queryable<RegistryRequest, RegistrySnapshot>,
    library_pub: Publisher<MotionLibrary>,
    library: Queryable<LibraryRequest, MotionLibrary>,
    demos: Queryable<Demonstration, DemoReceipt>,
    demo_puts: Subscription<Demonstration>,
    versions: Queryable<VersionsRequest, LibraryVersions>,
    export: Queryable<ExportRequest, DemoSet>,
    health: HealthReporter,
}

impl Ports {
    async fn declare(session: &Session, keys: &Keys, config: &CloudConfig) -> Result<Self, Error> {
        let task = config.task.as_str();
        let mut health =
            HealthReporter::declare(session, keys, NodeKind::Cloud, &config.id).await?;
        let states = Intake::declare(session, keys).await?;
        let trial_starts =
            Subscription::declare(session, keys.every_port(port::TRIAL), 256).await?;
        let trial_ends = Subscription::declare(session, keys.every_trial_port(), 256).await?;
        let presence = Presence::declare(session, keys).await?;
        let registry = Queryable::declare(session, keys.registry_service(), 64).await?;
        let library = Queryable::declare(session, keys.library_service(task), 64).await?;
        // Every sender's, each counted against the sender its key names.
        let demos = Queryable::declare(session, keys.demos_service(task, "*"), 256).await?;
        let demo_puts = Subscription::declare(session, keys.demos_port(task, "*"), 256).await?;
        let versions = Queryable::declare(session, keys.versions_service(task), 16).await?;
        let export = Queryable::declare(session, keys.export_service(task), 16).await?;
        Ok(Self {
            states: health.track("state", states),
            trial_starts: health.track("trial.start", trial_starts),
            trial_ends: health.track("trial.end", trial_ends),
            presence,
            registry: health.track("registry", registry),
            library_pub: Publisher::declare(session, keys.library_port(task)).await?,
            library: health.track("library.query", library),
            demos: health.track("demos.query", demos),
            demo_puts: health.track("demos.put", demo_puts),
            versions: health.track("versions.query", versions),
            export: health.track("export.query", export),
            health,
        })
    }
}

/// The node's state: what it knows of the site and the library in use. No I/O: the pump
/// feeds it events and carries out what it answers.
#[derive(Debug)]
struct Cloud {
    config: CloudConfig,
    keys: Keys,
    registry: Registry,
    counts: Counts,
    library: Arc<MotionLibrary>,
    goals: Arc<GoalSet>,
    /// Every library change the node makes or takes carries the rollbacks made before it; a
    /// learned version from before the last rollback applied is stale and not taken.
    applied_rollbacks: u64,
    /// Inference runs on this node's monotonic clock from here, never on the robots' stamps.
    started: Instant,
    period_ns: u64,
}

impl Cloud {
    fn new(
        config: CloudConfig,
        keys: Keys,
        library: MotionLibrary,
        rollbacks: u64,
    ) -> Result<Self, Error> {
        Ok(Self {
            period_ns: (1e9 / config.inference_rate_hz) as u64,
            goals: GoalSet::from_library(&library)?,
            library: Arc::new(library),
            config,
            keys,
            registry: Registry::default(),
            counts: Counts::default(),
            applied_rollbacks: rollbacks,
            started: Instant::now(),
        })
    }

    /// The clock a batch of states is judged and scheduled by, read once per batch: the
    /// states of a batch were all waiting when it began.
    fn clock(&self) -> Clock {
        Clock {
            wall_ns: now_ns(),
            received_ns: u64::try_from(self.started.elapsed().as_nanos()).unwrap_or(u64::MAX),
        }
    }

    /// Registers one state and runs its robot's inference on it.
    fn infer(&mut self, clock: Clock, d: Delivery<RobotState>) -> Option<Update> {
        let counts = &mut self.counts;
        // A state must come from the robot it names, or one robot could pose as another.
        if self.keys.robot_of(d.key.as_str()) != Some(d.msg.robot.as_str()) {
            counts.key_mismatch += 1;
            return None;
        }
        // Nor is a state taken whose stamp no synchronised clock would give: it would reach
        // the robot's guidance (the plan starts at the state's stamp) and the registry as if
        // current.
        match stamp_refusal(&self.config, d.msg.stamp_ns, clock.wall_ns) {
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
        let Some(robot) = self.registry.state(d.msg) else {
            counts.no_token += 1;
            return None;
        };
        let (config, goals) = (&self.config, &self.goals);
        let tracker = robot
            .tracker
            .get_or_insert_with(|| Tracker::new(&config.predictor, Arc::clone(goals)));
        let state = robot.latest.as_ref()?;
        let update = tracker.observe(
            state,
            clock.received_ns,
            self.period_ns,
            config.plan_speed_mps,
        )?;
        if let Some(trial) = robot.trial.as_mut() {
            trial.record(&update.intent, clock.received_ns);
        }
        Some(update)
    }

    /// A study trial starts on a robot: its predictor starts afresh, so that nothing of the
    /// trial before leaks into this one's window, and its trace opens. A start must be
    /// stamped now, as a state is, and after the robot's last one: replayed, it would empty a
    /// live trial's window.
    fn trial_started(&mut self, clock: Clock, d: Delivery<TrialStart>) {
        if self.keys.robot_of(d.key.as_str()) != Some(d.msg.robot.as_str()) {
            self.counts.trial_key_mismatch += 1;
            return;
        }
        match stamp_refusal(&self.config, d.msg.stamp_ns, clock.wall_ns) {
            Some(Skew::Ahead) => {
                self.counts.trial_stamp_ahead += 1;
                return;
            }
            Some(Skew::Behind) => {
                self.counts.trial_stamp_behind += 1;
                return;
            }
            None => {}
        }
        let Some(robot) = self.registry.get_mut(&d.msg.robot) else {
            self.counts.trial_no_robot += 1;
            return;
        };
        if d.msg.stamp_ns <= robot.trial_stamp_ns {
            self.counts.trial_replayed += 1;
            return;
        }
        robot.trial_stamp_ns = d.msg.stamp_ns;
        if let Some(tracker) = robot.tracker.as_mut() {
            tracker.reset();
        }
        robot.trial = Some(Trace::new(d.msg, &self.goals, clock.received_ns));
        self.counts.trials_started += 1;
    }

    /// A study trial ended: its trace, if this robot's trial under way is the one that ended.
    fn trial_ended(&mut self, d: &Delivery<TrialResult>) -> Option<TrialTrace> {
        // A station reports only its own trials.
        if d.key.as_str() != self.keys.trials(&d.msg.operator) {
            self.counts.trial_key_mismatch += 1;
            return None;
        }
        let robot = self.registry.get_mut(&d.msg.robot)?;
        let trial = robot.trial.take_if(|t| t.ends_with(&d.msg))?;
        Some(trial.finish())
    }

    /// Who sent the demonstration that came on `key`, as the key names them. The node hears
    /// demonstrations on no other keys; should one come, its whole key stands for its sender,
    /// a quota of its own.
    fn sender_of(&self, key: &str) -> String {
        self.keys
            .demos_sender(&self.config.task, key)
            .unwrap_or(key)
            .to_owned()
    }

    /// Counts the outcome of publishing one update.
    fn published(&mut self, ok: bool) {
        if ok {
            self.counts.intents += 1;
        } else {
            self.counts.publish_failed += 1;
        }
    }

    /// Makes `next` the library in use: every robot's predictor moves to it, keeping the
    /// robot. On an error the node keeps the library it had.
    fn swap(&mut self, next: MotionLibrary) -> Result<(), Error> {
        self.goals = GoalSet::from_library(&next)?;
        self.library = Arc::new(next);
        for robot in self.registry.robots_mut() {
            if let Some(t) = robot.tracker.as_mut() {
                t.swap(&self.config.predictor, Arc::clone(&self.goals));
            }
        }
        Ok(())
    }

    /// A rollback was made, `made` in all: learning asked for before it is stale from now on.
    fn rolled_back(&mut self, made: u64) {
        self.applied_rollbacks = made;
    }

    /// Whether a learned version is still current: one learned before the last rollback
    /// applied is not, and the rollback stands.
    fn takes(&self, learned: &Learned) -> bool {
        learned.rollbacks >= self.applied_rollbacks
    }

    /// The node's own counters.
    fn counters(&self) -> Vec<Counter> {
        let mut out = vec![
            counter("robots.alive", self.registry.len() as u64),
            counter("library.version", self.library.version),
        ];
        out.extend(self.counts.counters());
        out
    }
}

/// The demonstration writer and the learner, each a task behind a bounded channel.
struct Background {
    /// One writer in front of the store, behind a bounded queue: a burst beyond it is refused
    /// as busy at once instead of piling up tasks that wait for the store.
    jobs: mpsc::Sender<Job>,
    quotas: Arc<Mutex<Quotas>>,
    demo_counts: Arc<DemoCounts>,
    writer: JoinHandle<()>,
    learned: mpsc::Receiver<Learned>,
    superseded: Arc<AtomicU64>,
    learner: JoinHandle<()>,
}

impl Background {
    fn start(store: &Arc<Store>, config: &CloudConfig, due: bool, rollbacks: u64) -> Self {
        // The learner's wake-up: the rollbacks made when the newest demonstration was stored.
        let (wake, wake_rx) = watch::channel(rollbacks);
        if due {
            tracing::info!("demonstrations arrived after the newest version; learning again");
            wake.send_modify(|_| {});
        }
        let (learned_tx, learned) = mpsc::channel::<Learned>(4);
        let superseded = Arc::new(AtomicU64::new(0));
        let learner = tokio::spawn(service::learner(
            Arc::clone(store),
            config.task.clone(),
            config.dmp.learn_settings(),
            Duration::from_millis(config.learn_delay_ms),
            wake_rx,
            learned_tx,
            Arc::clone(&superseded),
        ));
        let (jobs, jobs_rx) = mpsc::channel::<Job>(config.demo_queue);
        let quotas = Arc::new(Mutex::new(Quotas::new(
            config.demos_per_minute,
            config.demos_pending_per_operator,
        )));
        let demo_counts = Arc::new(DemoCounts::default());
        let writer = tokio::spawn(service::writer(
            Arc::clone(store),
            config.goals.clone(),
            jobs_rx,
            Arc::clone(&quotas),
            Arc::clone(&demo_counts),
            wake,
        ));
        Self {
            jobs,
            quotas,
            demo_counts,
            writer,
            learned,
            superseded,
            learner,
        }
    }

    /// The writer stores what is queued (a bounded amount) and ends; with it goes the
    /// learner's wake-up, and the learner ends after any learning under way, so the store is
    /// closed when this returns and a restart can open it.
    async fn stop(self) {
        drop(self.jobs);
        if let Err(e) = self.writer.await {
            tracing::warn!("the demonstration writer ended abnormally: {e}");
        }
        drop(self.learned);
        if let Err(e) = self.learner.await {
            tracing::warn!("the learner ended abnormally: {e}");
        }
    }
}

/// Opens the store and prepares the first library: the one stored, or one learned from
/// seeded demonstrations. Also whether learning is due, and the rollbacks made so far.
async fn open(config: &CloudConfig) -> Result<(Arc<Store>, MotionLibrary, bool, u64), Error> {
    let path = config.store_path();
    let store = Arc::new(blocking(move || Store::open(&path)).await?);
    let (s, task, goals) = (
        Arc::clone(&store),
        config.task.clone(),
        config.goals.clone(),
    );
    let (per_goal, seed, learn) = (
        config.seed_demos_per_goal,
        config.seed,
        config.dmp.learn_settings(),
    );
    let (first, due, rollbacks) = blocking(move || {
        let first = service::prepare(&s, &task, &goals, per_goal, seed, &learn)?;
        let due = service::learning_due(&s, &first)?;
        Ok((first, due, s.rollbacks()?))
    })
    .await?;
    Ok((store, first, due, rollbacks))
}

/// Runs the cloud node on `session` until `shutdown` resolves.
pub async fn run(
    session: Session,
    config: CloudConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), Error> {
    run_until(session, config, Box::pin(shutdown)).await
}

/// The node itself, not generic: compiled once here, not again in every crate that runs one.
async fn run_until(
    session: Session,
    config: CloudConfig,
    shutdown: Pin<Box<dyn Future<Output = ()> + Send>>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let (store, first, due, rollbacks) = open(&config).await?;
    let ports = Ports::declare(&session, &keys, &config).await?;
    let background = Background::start(&store, &config, due, rollbacks);
    let report = health::interval(config.health_period_s);
    let cloud = Cloud::new(config, keys, first, rollbacks)?;
    ports.library_pub.put(&cloud.library).await?;
    let (id, task) = (cloud.config.id.clone(), cloud.config.task.clone());
    tracing::info!(
        %id, site = cloud.keys.site(), %task, version = cloud.library.version, "cloud running"
    );
    let mut pump = Pump {
        session,
        ports,
        cloud,
        store,
        background,
        outlets: HashMap::new(),
        retired: HashMap::new(),
        batch: Vec::with_capacity(STATE_BATCH),
        failed: Failed::default(),
        exports: tokio::task::JoinSet::new(),
    };
    pump.run(shutdown, report).await;
    pump.background.stop().await;
    tracing::info!(%id, "cloud stopped");
    Ok(())
}

/// Moves events between the ports and the state until the shutdown.
struct Pump {
    session: Session,
    ports: Ports,
    cloud: Cloud,
    store: Arc<Store>,
    background: Background,
    outlets: HashMap<String, Outlets>,
    /// The outlets of robots that left, kept a while: a token that comes back soon, as a
    /// flapping one does, costs no declarations.
    retired: HashMap<String, (Outlets, Instant)>,
    /// The states of one wake-up, reused.
    batch: Vec<Delivery<RobotState>>,
    failed: Failed,
    /// The export being read and sent, off the loop: at most one at a time.
    exports: tokio::task::JoinSet<Result<(), atmas_proto::Error>>,
}

impl Pump {
    async fn run(&mut self, shutdown: impl Future<Output = ()>, mut report: tokio::time::Interval) {
        tokio::pin!(shutdown);
        loop {
            let p = &mut self.ports;
            tokio::select! {
                () = &mut shutdown => break,
                (robot, kind) = p.presence.next() => self.presence(&robot, kind).await,
                () = p.states.waiting() => self.states().await,
                Some(d) = p.trial_starts.recv() => {
                    let clock = self.cloud.clock();
                    self.cloud.trial_started(clock, d);
                }
                Some(d) = p.trial_ends.recv() => self.trial_ended(&d).await,
                Some(request) = p.registry.recv() => {
                    let answer = Ok(self.cloud.registry.snapshot());
                    reply(request, answer, &mut self.failed.reply).await;
                }
                Some(request) = p.library.recv() => self.library_query(request).await,
                Some(request) = p.demos.recv() => {
                    let sender = self.cloud.sender_of(request.key());
                    let job = Job { sender, sent: Sent::Query(request) };
                    if let Some((job, e)) = self.enqueue(job) {
                        job.answer(Err(e)).await;
                    }
                }
                Some(d) = p.demo_puts.recv() => {
                    let sender = self.cloud.sender_of(d.key.as_str());
                    let job = Job { sender, sent: Sent::Put(d.msg) };
                    if let Some((job, e)) = self.enqueue(job) {
                        tracing::debug!("demonstration {} refused: {e}", job.demo().id);
                    }
                }
                Some(request) = p.versions.recv() => self.versions_query(request).await,
                Some(request) = p.export.recv() => self.export_query(request).await,
                Some(done) = self.exports.join_next() => match done {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => self.failed.reply.note(&e),
                    Err(e) => tracing::warn!("an export's task failed: {e}"),
                },
                Some(l) = self.background.learned.recv() => self.learned(l).await,
                _ = report.tick() => self.report().await,
            }
        }
    }

    /// A robot's liveliness token came or went.
    async fn presence(&mut self, robot: &str, kind: SampleKind) {
        match kind {
            SampleKind::Put => {
                self.cloud.registry.joined(robot);
                self.ports.states.open(robot);
                if self.outlets.contains_key(robot) {
                    return;
                }
                if let Some((mut out, _)) = self.retired.remove(robot) {
                    out.returns += 1;
                    if out.returns.is_power_of_two() {
                        tracing::info!(%robot, returns = out.returns, "robot back");
                    }
                    self.outlets.insert(robot.to_owned(), out);
                    return;
                }
                tracing::info!(%robot, "robot joined");
                match Outlets::declare(&self.session, &self.cloud.keys, robot).await {
                    Ok(out) => {
                        self.outlets.insert(robot.to_owned(), out);
                    }
                    Err(e) => self.failed.join.note(&e),
                }
            }
            SampleKind::Delete => {
                self.cloud.registry.left(robot);
                self.ports.states.close(robot);
                if let Some(out) = self.outlets.remove(robot) {
                    if out.returns == 0 || out.returns.is_power_of_two() {
                        tracing::info!(%robot, "robot left; its state is freed");
                    }
                    self.retired.insert(robot.to_owned(), (out, Instant::now()));
                }
            }
        }
    }

    /// Handles a batch of waiting states, a robot at a time in turn, before going back to
    /// select: at a thousand robots the per-wake-up cost, not the inference, is what falls
    /// behind.
    async fn states(&mut self) {
        let mut batch = std::mem::take(&mut self.batch);
        self.ports.states.take(&mut batch, STATE_BATCH);
        let clock = self.cloud.clock();
        for d in batch.drain(..) {
            if let Some(update) = self.cloud.infer(clock, d)
                && let Some(out) = self.outlets.get(&update.intent.robot)
            {
                let sent = out.intent.put(&update.intent).await;
                let planned = out.plan.put(&update.plan).await;
                self.cloud.published(sent.is_ok() && planned.is_ok());
            }
        }
        self.batch = batch;
    }

    async fn trial_ended(&mut self, d: &Delivery<TrialResult>) {
        let Some(trace) = self.cloud.trial_ended(d) else {
            return;
        };
        let sent = match self.outlets.get(&trace.robot) {
            Some(out) => out.trace.put(&trace).await.is_ok(),
            None => false,
        };
        if sent {
            self.cloud.counts.traces += 1;
        } else {
            self.cloud.counts.trace_failed += 1;
        }
    }

    async fn library_query(&mut self, request: Request<LibraryRequest, MotionLibrary>) {
        let library = &self.cloud.library;
        let answer = match request.body.version {
            None => Ok(MotionLibrary::clone(library)),
            Some(v) if v == library.version => Ok(MotionLibrary::clone(library)),
            Some(v) => {
                let store = Arc::clone(&self.store);
                blocking(move || store.version(v)?.ok_or(Error::NoSuchVersion(v))).await
            }
        };
        reply(request, answer, &mut self.failed.reply).await;
    }

    async fn versions_query(&mut self, request: Request<VersionsRequest, LibraryVersions>) {
        let rollback = request.body.rollback;
        let s = Arc::clone(&self.store);
        let result = blocking(move || {
            let restored = rollback.map(|v| s.rollback(v)).transpose()?;
            Ok((restored, service::versions(&s)?))
        })
        .await;
        let answer = match result {
            Ok((restored, list)) => {
                if let Some((lib, made)) = restored {
                    tracing::info!(version = lib.version, "rolled the library back");
                    self.cloud.rolled_back(made);
                    self.apply(lib).await;
                }
                Ok(list)
            }
            Err(e) => Err(e),
        };
        reply(request, answer, &mut self.failed.reply).await;
    }

    /// Reads and sends every demonstration off the loop, which goes on serving states: an
    /// export holds up to [`MAX_EXPORT_SAMPLES`] samples. A second while one is under way is
    /// refused as busy.
    async fn export_query(&mut self, request: Request<ExportRequest, DemoSet>) {
        if !self.exports.is_empty() {
            let busy = Err(Error::Busy("an export is under way; ask again".into()));
            reply(request, busy, &mut self.failed.reply).await;
            return;
        }
        let s = Arc::clone(&self.store);
        self.exports.spawn(async move {
            let answer = blocking(move || {
                let demos = s.demos()?;
                let samples: usize = demos.iter().map(|d| d.samples.len()).sum();
                if demos.len() > MAX_EXPORT || samples > MAX_EXPORT_SAMPLES {
                    return Err(Error::Store(format!(
                        "{} demonstrations of {samples} samples are more than one export carries \
                     ({MAX_EXPORT} of {MAX_EXPORT_SAMPLES})",
                        demos.len()
                    )));
                }
                Ok(DemoSet { demos })
            })
            .await;
            match answer {
                Ok(set) => request.reply(&set).await,
                Err(e) => request.refuse(e.to_string()).await,
            }
        });
    }

    async fn learned(&mut self, l: Learned) {
        if self.cloud.takes(&l) {
            self.apply(l.library).await;
        } else {
            self.background.superseded.fetch_add(1, Ordering::Relaxed);
            tracing::info!(
                version = l.library.version,
                "a rollback came after this version was learned; the rollback stands"
            );
        }
    }

    /// Swaps `next` in and publishes it; a failure is noted, and the node keeps the library
    /// it had.
    async fn apply(&mut self, next: MotionLibrary) {
        let applied = match self.cloud.swap(next) {
            Ok(()) => self
                .ports
                .library_pub
                .put(&self.cloud.library)
                .await
                .map_err(Error::from),
            Err(e) => Err(e),
        };
        if let Err(e) = applied {
            self.failed.library.note(&e);
        }
    }

    fn enqueue(&self, job: Job) -> Option<(Job, Error)> {
        let b = &self.background;
        enqueue(&b.jobs, &b.quotas, &b.demo_counts, &self.cloud.config, job)
    }

    async fn report(&mut self) {
        self.retired
            .retain(|_, (_, left)| left.elapsed() < RETIRED_FOR);
        self.cloud.counts.no_token += self.ports.states.take_unregistered();
        let b = &self.background;
        let mut counters = self.cloud.counters();
        counters.push(counter("presence.dropped", self.ports.presence.dropped()));
        counters.push(counter(
            "library.learning_superseded",
            b.superseded.load(Ordering::Relaxed),
        ));
        counters.extend(demo_counters(
            &b.demo_counts,
            &b.jobs,
            self.cloud.config.demo_queue,
        ));
        self.ports.health.report(counters).await;
    }
}

/// Most states handled per wake-up of the loop.
const STATE_BATCH: usize = 256;

/// How long the outlets of a robot that left are kept for its return.
const RETIRED_FOR: Duration = Duration::from_secs(10);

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

/// Answers `request` with `answer`, or with the error as the refusal's reason; a reply that
/// does not go out is noted in `failed`.
async fn reply<Req, Rep: atmas_proto::wire::Message>(
    request: Request<Req, Rep>,
    answer: Result<Rep, Error>,
    failed: &mut Failures,
) {
    let sent = match answer {
        Ok(rep) => request.reply(&rep).await,
        Err(e) => request.refuse(e.to_string()).await,
    };
    if let Err(e) = sent {
        failed.note(&e);
    }
}

/// Queues `job` for the store writer if its sender's quota and the queue have room;
/// otherwise hands it back with the refusal, counted.
fn enqueue(
    jobs: &mpsc::Sender<Job>,
    quotas: &Mutex<Quotas>,
    counts: &DemoCounts,
    config: &CloudConfig,
    job: Job,
) -> Option<(Job, Error)> {
    let sender = job.sender.clone();
    let mut q = quotas.lock().unwrap_or_else(|e| e.into_inner());
    if let Err(why) = q.admit(&sender, Instant::now()) {
        let e = match why {
            quota::Refused::Rate => {
                DemoCounts::bump(&counts.quota_rate);
                Error::Quota {
                    sender,
                    limit: format!(
                        "sent its {} demonstrations of the minute already",
                        config.demos_per_minute
                    ),
                }
            }
            quota::Refused::Pending => {
                DemoCounts::bump(&counts.quota_pending);
                Error::Quota {
                    sender,
                    limit: format!(
                        "has {} demonstrations waiting to be stored already",
                        config.demos_pending_per_operator
                    ),
                }
            }
            quota::Refused::Operators => {
                DemoCounts::bump(&counts.quota_operators);
                Error::Busy(format!(
                    "{} senders have demonstrations under way; try again later",
                    quota::MAX_OPERATORS
                ))
            }
        };
        return Some((job, e));
    }
    match jobs.try_send(job) {
        Ok(()) => None,
        Err(TrySendError::Full(job) | TrySendError::Closed(job)) => {
            q.release(&sender, true);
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

    fn library(version: u64) -> MotionLibrary {
        let demos =
            crate::reach::ReachModel::new(3).demonstrations(&atmas_proto::layout::shelf_goals(), 2);
        crate::library::learn("pick", version, 0, &demos, &Default::default()).expect("learns")
    }

    fn cloud() -> Cloud {
        let config = CloudConfig {
            max_stamp_ahead_ms: 5,
            max_stamp_behind_ms: 60,
            ..CloudConfig::default()
        };
        let keys = Keys::new(&config.site).expect("valid site");
        Cloud::new(config, keys, library(1), 0).expect("a library with goals")
    }

    fn delivery(cloud: &Cloud, key: &str, robot: &str, stamp_ns: u64) -> Delivery<RobotState> {
        let key = cloud.keys.robot(key, Topic::State);
        Delivery {
            key: zenoh::key_expr::KeyExpr::try_from(key).expect("a key"),
            msg: atmas_testkit::robot_state(robot)
                .seq(1)
                .stamp_ns(stamp_ns)
                .build(),
        }
    }

    #[test]
    fn every_refused_state_is_counted_by_why() {
        let mut c = cloud();
        let clock = c.clock();
        assert!(
            c.infer(clock, delivery(&c, "r1", "r2", clock.wall_ns))
                .is_none()
        );
        assert!(
            c.infer(clock, delivery(&c, "r1", "r1", clock.wall_ns))
                .is_none()
        );
        assert!(
            c.infer(clock, delivery(&c, "r1", "r1", clock.wall_ns + 10_000_000))
                .is_none()
        );
        assert!(
            c.infer(clock, delivery(&c, "r1", "r1", clock.wall_ns - 100_000_000))
                .is_none()
        );
        let expected = Counts {
            key_mismatch: 1,
            no_token: 1,
            stamp_ahead: 1,
            stamp_behind: 1,
            ..Counts::default()
        };
        assert_eq!(c.counts, expected);
        c.registry.joined("r1");
        let _ = c.infer(clock, delivery(&c, "r1", "r1", clock.wall_ns));
        assert_eq!(
            c.counts, expected,
            "a registered robot's current state is taken"
        );
        assert!(
            c.registry
                .get("r1")
                .and_then(|r| r.latest.as_ref())
                .is_some()
        );
        let alive = c.counters();
        assert!(alive.contains(&counter("robots.alive", 1)), "{alive:?}");
    }

    #[test]
    fn a_trial_start_empties_the_window_and_its_own_result_closes_the_trace() {
        use atmas_proto::msg::Method;
        let mut c = cloud();
        c.registry.joined("r1");
        let wall_ns = now_ns();
        let period = c.period_ns;
        let mut i = 0u64;
        // One state a period, the hand moving: what the window predictor decides on.
        let mut feed = |c: &mut Cloud, n: usize| -> usize {
            let mut updates = 0;
            for _ in 0..n {
                i += 1;
                let clock = Clock {
                    wall_ns,
                    received_ns: i * period,
                };
                let mut d = delivery(c, "r1", "r1", wall_ns);
                d.msg.seq = i;
                d.msg.ee.position = [0.3 + 0.002 * i as f64, 0.0, 0.45];
                updates += usize::from(c.infer(clock, d).is_some());
            }
            updates
        };
        let window = c.config.predictor.window;
        assert_eq!(feed(&mut c, window * 2 + window / 2), 2);
        let start = TrialStart {
            robot: "r1".into(),
            operator: "s1".into(),
            trial: 1,
            method: Method::Ftm,
            target: 2,
            reset_seq: 0,
            stamp_ns: wall_ns,
        };
        let key = |k: String| zenoh::key_expr::KeyExpr::try_from(k).expect("a key");
        let keys = c.keys.clone();
        let on = move |robot: &str, msg: TrialStart| Delivery {
            key: key(keys.robot(robot, Topic::Trial)),
            msg,
        };
        let forged = on("r2", start.clone());
        c.trial_started(c.clock(), forged);
        assert_eq!(
            c.counts.trial_key_mismatch, 1,
            "a start names its own robot"
        );
        // The test's clock allows 60 ms behind and 5 ms ahead.
        let stamped = |stamp_ns| TrialStart {
            stamp_ns,
            ..start.clone()
        };
        c.trial_started(c.clock(), on("r1", stamped(now_ns() - 1_000_000_000)));
        c.trial_started(c.clock(), on("r1", stamped(now_ns() + 1_000_000_000)));
        assert_eq!(
            (c.counts.trial_stamp_behind, c.counts.trial_stamp_ahead),
            (1, 1)
        );
        let real = stamped(now_ns());
        c.trial_started(c.clock(), on("r1", real.clone()));
        // Played again, the same start would empty the window of the trial under way.
        c.trial_started(c.clock(), on("r1", real));
        assert_eq!(c.counts.trial_replayed, 1);
        // Half a window was left from before: without the reset it would decide sooner.
        assert_eq!(feed(&mut c, window - 1), 0, "the window starts empty");
        assert_eq!(feed(&mut c, 1), 1);

        let ended = |operator: &str, trial, keyed: &str| Delivery {
            key: key(c.keys.trials(keyed)),
            msg: atmas_testkit::trial_result(operator, "r1", trial),
        };
        let (elsewhere, other, own) = (
            ended("s1", 1, "s2"),
            ended("s1", 2, "s1"),
            ended("s1", 1, "s1"),
        );
        assert!(
            c.trial_ended(&elsewhere).is_none(),
            "reported from another station's key"
        );
        assert!(c.trial_ended(&other).is_none(), "another trial");
        let trace = c.trial_ended(&own).expect("this trial's trace");
        assert_eq!(
            (trace.robot.as_str(), trace.trial, trace.steps.len()),
            ("r1", 1, 1)
        );
        assert_eq!(trace.goals.len(), c.goals.goals.len());
        assert!(c.trial_ended(&own).is_none(), "a trace is given once");
        assert_eq!(c.counts.trials_started, 1);
    }

    #[test]
    fn a_learned_version_older_than_a_rollback_is_not_taken() {
        let mut c = cloud();
        c.rolled_back(2);
        let stale = Learned {
            library: library(2),
            rollbacks: 1,
        };
        assert!(!c.takes(&stale));
        let current = Learned {
            library: library(3),
            rollbacks: 2,
        };
        assert!(c.takes(&current));
        c.swap(current.library).expect("swaps");
        assert_eq!(c.library.version, 3);
        assert!(c.counters().contains(&counter("library.version", 3)));
    }

    #[test]
    fn publishes_are_counted_both_ways() {
        let mut c = cloud();
        c.published(true);
        c.published(false);
        c.published(true);
        assert_eq!((c.counts.intents, c.counts.publish_failed), (2, 1));
    }
}

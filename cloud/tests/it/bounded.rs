//! The cloud's input bounded, on real Zenoh sessions over loopback: sender clocks cannot stall
//! or crash inference, demonstrations beyond the writer's queue or an operator's quota are
//! refused at once, a retry gets its original receipt, and a rollback stands against learning
//! asked for before it.

use std::future::Future;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use atmas_cloud::CloudConfig;
use atmas_proto::Error;
use atmas_proto::bus::{self, Publisher, Subscription, ZenohSettings};
use atmas_proto::keys::{Keys, Topic, port};
use atmas_proto::msg::*;
use atmas_proto::time::now_ns;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

const TASK: &str = "pick";
const ROBOT: &str = "panda-1";
/// How long any awaited condition may take on a loaded two-core machine.
const PATIENCE: Duration = Duration::from_secs(30);

fn unique_site(prefix: &str) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "{prefix}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

fn free_port() -> u16 {
    atmas_testkit::free_port().expect("the loopback interface has free ports")
}

/// Two peer sessions on loopback, the second connected to the first.
async fn pair() -> (Session, Session) {
    let (a, b) = (free_port(), free_port());
    let open = |listen: u16, connect: Option<u16>| {
        ZenohSettings::peer(
            vec![format!("tcp/127.0.0.1:{listen}")],
            connect
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .into_iter()
                .collect(),
        )
    };
    let first = bus::open(&open(a, None)).await.expect("open a session");
    let second = bus::open(&open(b, Some(a))).await.expect("open a session");
    (first, second)
}

async fn eventually<T, F, Fut>(what: &str, mut probe: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Some(v) = probe().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The cloud running as a task, stopped by its token.
struct Cloud {
    stop: CancellationToken,
    task: JoinHandle<Result<(), atmas_cloud::Error>>,
}

impl Cloud {
    fn start(session: &Session, config: CloudConfig) -> Self {
        let stop = CancellationToken::new();
        let run = atmas_cloud::run(session.clone(), config, stop.clone().cancelled_owned());
        Self {
            stop,
            task: tokio::spawn(run),
        }
    }

    async fn stop(self) {
        self.stop.cancel();
        tokio::time::timeout(PATIENCE, self.task)
            .await
            .expect("the cloud stops when asked")
            .expect("the cloud did not panic")
            .expect("the cloud ran without error");
    }
}

fn config(site: &str, dir: &Path) -> CloudConfig {
    CloudConfig {
        site: site.into(),
        health_period_s: 0.1,
        store: Some(dir.join("cloud.redb")),
        // Few seeded demonstrations keep learning quick.
        seed_demos_per_goal: 3,
        learn_delay_ms: 50,
        ..CloudConfig::default()
    }
}

fn reach(id: &str, operator: &str, goal: GoalId, samples: usize) -> Demonstration {
    let end = atmas_proto::layout::shelf_goals()
        .into_iter()
        .find(|g| g.id == goal)
        .map_or([0.6, 0.0, 0.4], |g| g.pose.position);
    let start = atmas_proto::layout::READY;
    Demonstration {
        id: id.into(),
        goal,
        operator: operator.into(),
        samples: (0..samples)
            .map(|i| {
                let s = i as f64 / (samples.max(2) - 1) as f64;
                TimedPoint {
                    t: 2.0 * s,
                    p: std::array::from_fn(|k| start[k] + (end[k] - start[k]) * s),
                }
            })
            .collect(),
    }
}

async fn submit(
    session: &Session,
    keys: &Keys,
    demo: &Demonstration,
) -> Result<DemoReceipt, Error> {
    submit_as(session, keys, "tester", demo).await
}

/// Sends `demo` on `sender`'s key: the quota it counts against.
async fn submit_as(
    session: &Session,
    keys: &Keys,
    sender: &str,
    demo: &Demonstration,
) -> Result<DemoReceipt, Error> {
    bus::query(session, &keys.demos_service(TASK, sender), demo, PATIENCE).await
}

fn refusal(result: Result<DemoReceipt, Error>) -> String {
    match result {
        Err(Error::Refused { reason }) => reason,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

async fn current(session: &Session, keys: &Keys) -> Option<MotionLibrary> {
    bus::query(
        session,
        &keys.library_service(TASK),
        &LibraryRequest::default(),
        Duration::from_secs(2),
    )
    .await
    .ok()
}

async fn library_when(
    session: &Session,
    keys: &Keys,
    what: &str,
    ok: impl Fn(&MotionLibrary) -> bool,
) -> MotionLibrary {
    eventually(what, || async {
        current(session, keys).await.filter(|l| ok(l))
    })
    .await
}

async fn versions(session: &Session, keys: &Keys, rollback: Option<u64>) -> LibraryVersions {
    bus::query(
        session,
        &keys.versions_service(TASK),
        &VersionsRequest { rollback },
        PATIENCE,
    )
    .await
    .expect("versions")
}

async fn stored_ids(session: &Session, keys: &Keys) -> Vec<String> {
    let set: DemoSet = bus::query(
        session,
        &keys.export_service(TASK),
        &ExportRequest {},
        PATIENCE,
    )
    .await
    .expect("export");
    set.demos.into_iter().map(|d| d.id).collect()
}

/// The cloud's next health report that satisfies `ok`.
async fn health_when(
    health: &mut Subscription<NodeHealth>,
    what: &str,
    ok: impl Fn(&NodeHealth) -> bool,
) -> NodeHealth {
    tokio::time::timeout(PATIENCE, async {
        loop {
            let d = health.recv().await.expect("health subscription");
            if d.msg.kind == NodeKind::Cloud && ok(&d.msg) {
                return d.msg;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting for the cloud's health: {what}"))
}

fn state(seq: u64, stamp_ns: u64) -> RobotState {
    // A slow reach along x, so the predictor has a path to judge.
    let x = 0.3 + 0.0005 * (seq % 400) as f64;
    RobotState {
        robot: ROBOT.into(),
        seq,
        stamp_ns,
        joints: Vec::new(),
        ee: Pose::at([x, 0.0, 0.42]),
        gripper: Gripper {
            opening: 1.0,
            holding: None,
        },
        mode: ControlMode::Teleop,
        autonomy: Autonomy::Off,
        teleop_seq: 0,
        refusals: Default::default(),
        world: None,
        estop: None,
        control: None,
    }
}

/// A robot as the cloud sees one: a liveliness token and a state stream.
struct Robot {
    _token: zenoh::liveliness::LivelinessToken,
    states: Publisher<RobotState>,
    seq: u64,
    /// The states every intent seen so far was inferred from.
    inferred_from: Vec<u64>,
}

impl Robot {
    async fn up(session: &Session, keys: &Keys) -> Self {
        let token = session
            .liveliness()
            .declare_token(keys.robot(ROBOT, Topic::Alive))
            .await
            .expect("token");
        let states = Publisher::declare(session, keys.port(ROBOT, port::STATE))
            .await
            .expect("publisher");
        Self {
            _token: token,
            states,
            seq: 0,
            inferred_from: Vec::new(),
        }
    }

    /// Sends one state stamped `stamp_ns`; returns its sequence number.
    async fn send(&mut self, stamp_ns: u64) -> u64 {
        self.seq += 1;
        self.states
            .put(&state(self.seq, stamp_ns))
            .await
            .expect("put");
        self.seq
    }

    /// Streams well-stamped states at about 80 Hz until an intent for a state after `after`
    /// arrives, and returns it.
    async fn until_intent_after(
        &mut self,
        intents: &mut Subscription<IntentUpdate>,
        after: u64,
    ) -> IntentUpdate {
        let deadline = Instant::now() + PATIENCE;
        loop {
            assert!(
                Instant::now() < deadline,
                "no intent for a state after #{after}: the robot's inference stalled"
            );
            self.send(now_ns()).await;
            tokio::time::sleep(Duration::from_millis(12)).await;
            while let Some(d) = intents.try_recv() {
                self.inferred_from.push(d.msg.state_seq);
                if d.msg.state_seq > after {
                    return d.msg;
                }
            }
        }
    }
}

/// Registers the robot with the cloud and waits until its states are taken.
async fn registered(session: &Session, keys: &Keys, robot: &mut Robot) {
    let deadline = Instant::now() + PATIENCE;
    loop {
        robot.send(now_ns()).await;
        let snapshot = bus::query::<_, RegistrySnapshot>(
            session,
            &keys.registry_service(),
            &RegistryRequest {},
            Duration::from_secs(1),
        )
        .await;
        if let Ok(s) = snapshot
            && s.get(ROBOT).is_some_and(|e| e.states > 0)
        {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for the robot to register"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn skewed_stamps_are_refused_counted_and_do_not_stall_inference() {
    let site = unique_site("skew");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    let mut intents = Subscription::declare(&observer, keys.port(ROBOT, port::INTENT), 4096)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(&cloud_session, config(&site, dir.path()));
    let mut robot = Robot::up(&observer, &keys).await;
    registered(&observer, &keys, &mut robot).await;
    let first = robot.until_intent_after(&mut intents, 0).await;

    // The end of the clock, an hour ahead, an hour behind.
    let end = robot.send(u64::MAX - 1).await;
    let ahead = robot.send(now_ns() + 3_600_000_000_000).await;
    let behind = robot.send(now_ns() - 3_600_000_000_000).await;
    let after = robot
        .until_intent_after(&mut intents, first.state_seq.max(behind))
        .await;
    assert!(after.state_seq > behind);
    let h = health_when(&mut health, "the skewed states counted", |h| {
        h.counter("state.rejected.stamp_ahead") == 2
            && h.counter("state.rejected.stamp_behind") == 1
    })
    .await;
    assert_eq!(h.counter("state.rejected.key_mismatch"), 0);
    // None of them reached inference.
    for refused in [end, ahead, behind] {
        assert!(
            !robot.inferred_from.contains(&refused),
            "state #{refused} was used"
        );
    }
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn states_of_a_robot_without_a_token_are_counted_and_never_inferred_from() {
    let site = unique_site("tokenless");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    let mut intents = Subscription::declare(&observer, keys.port(ROBOT, port::INTENT), 4096)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(&cloud_session, config(&site, dir.path()));
    library_when(&observer, &keys, "the seeded library", |_| true).await;
    let states = Publisher::declare(&observer, keys.port(ROBOT, port::STATE))
        .await
        .expect("a state publisher");
    // Enough for several intents, had it a token.
    for seq in 1..=50 {
        states.put(&state(seq, now_ns())).await.expect("put");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    health_when(&mut health, "the tokenless states counted", |h| {
        h.counter("state.ignored.no_token") >= 40 && h.counter("robots.alive") == 0
    })
    .await;
    assert!(
        intents.try_recv().is_none(),
        "an intent for a robot with no token"
    );
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_stamp_limits_off_a_stamp_at_the_end_of_the_clock_neither_crashes_nor_stalls() {
    let site = unique_site("clockend");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut intents = Subscription::declare(&observer, keys.port(ROBOT, port::INTENT), 4096)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(
        &cloud_session,
        CloudConfig {
            max_stamp_ahead_ms: 0,
            max_stamp_behind_ms: 0,
            ..config(&site, dir.path())
        },
    );
    let mut robot = Robot::up(&observer, &keys).await;
    registered(&observer, &keys, &mut robot).await;
    robot.until_intent_after(&mut intents, 0).await;

    // Inference is scheduled on the cloud's clock: these stamps reach it and change nothing.
    let mut last = 0;
    for stamp in [u64::MAX, u64::MAX - 1, now_ns() + 3_600_000_000_000, 1] {
        for _ in 0..20 {
            last = robot.send(stamp).await;
            tokio::time::sleep(Duration::from_millis(12)).await;
        }
    }
    let after = robot.until_intent_after(&mut intents, last).await;
    assert!(after.state_seq > last);
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_beyond_the_writer_queue_is_answered_busy_and_the_rest_stored() {
    let site = unique_site("burst");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(
        &cloud_session,
        CloudConfig {
            demo_queue: 1,
            demos_per_minute: 10_000,
            demos_pending_per_operator: 10_000,
            // Nothing learned while the test runs: the writer alone is measured.
            learn_delay_ms: 600_000,
            ..config(&site, dir.path())
        },
    );
    library_when(&observer, &keys, "the seeded library", |_| true).await;
    let seeded = stored_ids(&observer, &keys).await.len();

    // Large demonstrations, all at once: each takes the writer a commit of megabytes, and the
    // queue holds one.
    let burst: Vec<_> = (0..16)
        .map(|i| {
            let (session, keys) = (observer.clone(), keys.clone());
            tokio::spawn(async move {
                let demo = reach(&format!("burst-{i}"), "tester", 1 + i % 3, 40_000);
                (demo.id.clone(), submit(&session, &keys, &demo).await)
            })
        })
        .collect();
    let (mut stored, mut busy) = (Vec::new(), Vec::new());
    for task in burst {
        let (id, result) = task.await.expect("query task");
        match result {
            Ok(receipt) => {
                assert_eq!(receipt.id, id);
                stored.push(id);
            }
            Err(Error::Refused { reason }) => {
                assert!(reason.starts_with("busy:"), "{reason}");
                busy.push(id);
            }
            Err(e) => panic!("{id}: neither stored nor refused as busy: {e}"),
        }
    }
    assert!(
        !busy.is_empty(),
        "a queue of one took a burst of 16 ({} stored)",
        stored.len()
    );
    assert!(!stored.is_empty(), "nothing of the burst was stored");

    let ids = stored_ids(&observer, &keys).await;
    assert_eq!(ids.len(), seeded + stored.len());
    assert!(
        stored.iter().all(|id| ids.contains(id)),
        "acknowledged means stored"
    );
    assert!(
        busy.iter().all(|id| !ids.contains(id)),
        "busy means not stored"
    );
    let h = health_when(&mut health, "the burst counted", |h| {
        h.counter("demos.stored") == stored.len() as u64
    })
    .await;
    assert_eq!(h.counter("demos.refused.busy"), busy.len() as u64);
    assert_eq!(h.counter("demos.queued"), 0);

    // Busy is not a verdict on the demonstration: sent again, it is stored.
    let again = reach(&busy[0], "tester", 1, 100);
    assert_eq!(
        submit(&observer, &keys, &again).await.expect("stored").id,
        busy[0]
    );
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_demonstration_gets_its_original_receipt_also_after_a_restart() {
    let site = unique_site("retry");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(&cloud_session, config(&site, dir.path()));
    library_when(&observer, &keys, "the seeded library", |_| true).await;

    let (one, two) = (
        reach("mine-1", "tester", 2, 200),
        reach("mine-2", "tester", 2, 150),
    );
    let first = submit(&observer, &keys, &one).await.expect("stored");
    let second = submit(&observer, &keys, &two).await.expect("stored");
    assert_eq!(second.stored_for_goal, first.stored_for_goal + 1);
    // The reply was lost, say: the same demonstration again.
    assert_eq!(
        submit(&observer, &keys, &one).await.expect("a retry"),
        first
    );
    // The same id with other content is another demonstration, refused.
    let reason = refusal(submit(&observer, &keys, &reach("mine-1", "tester", 2, 201)).await);
    assert!(reason.contains("already stored"), "{reason}");
    let h = health_when(&mut health, "the retry counted", |h| {
        h.counter("demos.retried") == 1 && h.counter("demos.refused.duplicate") == 1
    })
    .await;
    assert_eq!(h.counter("demos.stored"), 2, "a retry is not stored again");
    cloud.stop().await;

    let cloud = Cloud::start(&cloud_session, config(&site, dir.path()));
    library_when(&observer, &keys, "the restarted cloud", |_| true).await;
    assert_eq!(
        submit(&observer, &keys, &one).await.expect("a retry"),
        first
    );
    assert_eq!(
        submit(&observer, &keys, &two).await.expect("a retry"),
        second
    );
    let ids = stored_ids(&observer, &keys).await;
    assert_eq!(ids.iter().filter(|id| id.starts_with("mine-")).count(), 2);
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rollback_while_learning_is_pending_is_not_undone_and_the_learner_goes_on() {
    let site = unique_site("rollback");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    // Learning waits 5 s for more demonstrations: the rollback comes within them.
    let cloud = Cloud::start(
        &cloud_session,
        CloudConfig {
            learn_delay_ms: 5_000,
            ..config(&site, dir.path())
        },
    );
    library_when(&observer, &keys, "the seeded library", |_| true).await;
    submit(&observer, &keys, &reach("x0", "tester", 1, 100))
        .await
        .expect("stored");
    library_when(&observer, &keys, "version 2", |l| l.version == 2).await;

    // A demonstration that asks for learning, then a rollback before the learner gets to it.
    submit(&observer, &keys, &reach("x1", "tester", 2, 100))
        .await
        .expect("stored");
    assert_eq!(versions(&observer, &keys, Some(1)).await.current, Some(1));
    health_when(&mut health, "the pending learning superseded", |h| {
        h.counter("library.learning_superseded") == 1
    })
    .await;
    let list = versions(&observer, &keys, None).await;
    assert_eq!(list.current, Some(1), "the rollback stands");
    assert_eq!(list.versions.len(), 2, "nothing learned over it");
    assert_eq!(current(&observer, &keys).await.map(|l| l.version), Some(1));

    // The learner is still there: the next demonstration learns from all of them.
    submit(&observer, &keys, &reach("x2", "tester", 3, 100))
        .await
        .expect("stored");
    let third = library_when(&observer, &keys, "version 3", |l| l.version == 3).await;
    for id in ["x0", "x1", "x2"] {
        assert!(third.demos.iter().any(|d| d == id), "{id} learned");
    }
    assert_eq!(versions(&observer, &keys, None).await.current, Some(3));
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sender_over_its_quota_is_refused_whatever_operator_it_names_and_others_are_not() {
    let site = unique_site("quota");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let (cloud_session, observer) = pair().await;
    let mut health = Subscription::declare(&observer, keys.every_health_port(), 1024)
        .await
        .expect("subscribe");
    let cloud = Cloud::start(
        &cloud_session,
        CloudConfig {
            demos_per_minute: 3,
            learn_delay_ms: 600_000,
            ..config(&site, dir.path())
        },
    );
    library_when(&observer, &keys, "the seeded library", |_| true).await;
    for i in 0..3 {
        submit_as(
            &observer,
            &keys,
            "alice",
            &reach(&format!("alice-{i}"), "alice", 1, 50),
        )
        .await
        .expect("within the quota");
    }
    let over = submit_as(&observer, &keys, "alice", &reach("alice-3", "alice", 1, 50)).await;
    let reason = refusal(over);
    assert!(
        reason.starts_with("quota:") && reason.contains("alice"),
        "{reason}"
    );
    assert!(
        reason.contains("3 demonstrations of the minute"),
        "{reason}"
    );
    // The operator a demonstration names is anyone's to make up: the key is the sender.
    let renamed = submit_as(&observer, &keys, "alice", &reach("carol-0", "carol", 1, 50)).await;
    assert!(refusal(renamed).contains("alice"));
    submit_as(&observer, &keys, "bob", &reach("bob-0", "alice", 1, 50))
        .await
        .expect("bob has a quota of his own");
    let ids = stored_ids(&observer, &keys).await;
    assert!(!ids.contains(&"alice-3".to_string()));
    assert!(!ids.contains(&"carol-0".to_string()));
    health_when(&mut health, "the quota refusals counted", |h| {
        h.counter("demos.refused.quota_rate") == 2 && h.counter("demos.stored") == 4
    })
    .await;
    cloud.stop().await;
}

//! The cloud's motion library over Zenoh: demonstrations in, versions out, persistence, and
//! inference that follows a new version.

use std::time::Duration;

use atmas_cloud::CloudConfig;
use atmas_proto::Error;
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::*;
use atmas_proto::wire::{Message, WIRE_VERSION};
use zenoh::Session;

use crate::harness::*;

const TASK: &str = "pick";

fn reach(id: &str, goal: GoalId, samples: usize) -> Demonstration {
    let end = atmas_proto::layout::shelf_goals()
        .into_iter()
        .find(|g| g.id == goal)
        .map_or([0.6, 0.0, 0.4], |g| g.pose.position);
    let start = atmas_proto::layout::READY;
    Demonstration {
        id: id.into(),
        goal,
        operator: "tester".into(),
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
    bus::query(
        session,
        &keys.demos_service(TASK, "tester"),
        demo,
        Duration::from_secs(10),
    )
    .await
}

/// Sends raw bytes as a demonstration query, for payloads a valid sender cannot encode.
async fn submit_raw(session: &Session, keys: &Keys, bytes: Vec<u8>) -> String {
    let replies = session
        .get(keys.demos(TASK, "tester"))
        .payload(bytes)
        .timeout(Duration::from_secs(10))
        .await
        .expect("query");
    let reply = replies.recv_async().await.expect("an answer");
    match reply.into_result() {
        Ok(_) => panic!("an invalid demonstration was accepted"),
        Err(e) => {
            atmas_proto::wire::decode::<Refusal>(&e.payload().to_bytes())
                .expect("a typed refusal")
                .reason
        }
    }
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

async fn current(session: &Session, keys: &Keys) -> MotionLibrary {
    bus::query(
        session,
        &keys.library_service(TASK),
        &LibraryRequest::default(),
        PATIENCE,
    )
    .await
    .expect("library")
}

/// The current library once it satisfies `ok`, asked until it does.
async fn library_when(
    session: &Session,
    keys: &Keys,
    what: &str,
    ok: impl Fn(&MotionLibrary) -> bool,
) -> MotionLibrary {
    eventually(what, || async {
        bus::query::<_, MotionLibrary>(
            session,
            &keys.library_service(TASK),
            &LibraryRequest::default(),
            Duration::from_secs(1),
        )
        .await
        .ok()
        .filter(|l| ok(l))
    })
    .await
}

fn cloud_config(site: &str, dir: &std::path::Path) -> CloudConfig {
    let (_, mut cloud, _) = configs(site, dir);
    // Few seeded demonstrations keep learning quick in tests.
    cloud.seed_demos_per_goal = 3;
    cloud.learn_delay_ms = 50;
    cloud
}

fn refusal(result: Result<DemoReceipt, Error>) -> String {
    match result {
        Err(Error::Refused { reason }) => reason,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demonstrations_are_checked_stored_learned_and_survive_a_restart() {
    let site = unique_site("library");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let config = cloud_config(&site, dir.path());
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, config.clone(), stop));
    let observer = &s[1];

    // A fresh store seeds itself and learns version 1, which a late joiner can ask for.
    let first = library_when(observer, &keys, "the seeded library", |_| true).await;
    assert_eq!(first.version, 1);
    assert_eq!(first.primitives.len(), 3);
    assert_eq!(first.demos.len(), 9);
    let seeded = stored_ids(observer, &keys).await;
    assert_eq!(seeded.len(), 9);

    let mut announcements = Subscription::declare(observer, keys.library_port(TASK), 16)
        .await
        .expect("subscribe");

    // Good demonstrations are acknowledged once stored.
    let receipt = submit(observer, &keys, &reach("mine-1", 2, 200))
        .await
        .expect("stored");
    assert_eq!(
        receipt,
        DemoReceipt {
            id: "mine-1".into(),
            stored_for_goal: 4
        }
    );

    // Bad ones are refused with the reason, and nothing is stored.
    let reason = refusal(submit(observer, &keys, &reach("short", 2, 2)).await);
    assert!(reason.contains("at least 3"), "{reason}");
    let mut backwards = reach("backwards", 2, 50);
    backwards.samples[10].t = backwards.samples[9].t;
    let reason = refusal(submit(observer, &keys, &backwards).await);
    assert!(reason.contains("does not increase"), "{reason}");
    let reason = refusal(submit(observer, &keys, &reach("nowhere", 99, 50)).await);
    assert!(reason.contains("unknown goal 99"), "{reason}");
    let reason = refusal(submit(observer, &keys, &reach("mine-1", 1, 50)).await);
    assert!(reason.contains("already stored"), "{reason}");
    let mut nan = reach("nan", 2, 50);
    nan.samples[3].p[1] = f64::NAN;
    let mut raw = vec![WIRE_VERSION, Demonstration::KIND];
    raw.extend(postcard::to_allocvec(&nan).expect("encodes"));
    let reason = submit_raw(observer, &keys, raw).await;
    assert!(reason.contains("not a finite number"), "{reason}");
    let huge = reach("huge", 2, MAX_SAMPLES + 1);
    let mut raw = vec![WIRE_VERSION, Demonstration::KIND];
    raw.extend(postcard::to_allocvec(&huge).expect("encodes"));
    let reason = submit_raw(observer, &keys, raw).await;
    assert!(reason.contains("100001"), "{reason}");
    let mut ids = stored_ids(observer, &keys).await;
    ids.sort();
    let mut want = seeded.clone();
    want.push("mine-1".into());
    want.sort();
    assert_eq!(ids, want, "only the good demonstration was stored");

    // Learning runs off the request path and announces version 2.
    let second = tokio::time::timeout(PATIENCE, async {
        loop {
            let d = announcements.recv().await.expect("announcements");
            if d.msg.version == 2 {
                return d.msg;
            }
        }
    })
    .await
    .expect("version 2 is announced");
    assert!(second.demos.contains(&"mine-1".to_string()));
    assert_eq!(current(observer, &keys).await.version, 2);

    // Older versions stay retrievable, and the current one can be rolled back.
    let old: MotionLibrary = bus::query(
        observer,
        &keys.library_service(TASK),
        &LibraryRequest { version: Some(1) },
        PATIENCE,
    )
    .await
    .expect("version 1");
    assert_eq!(old, first);
    let list = versions(observer, &keys, Some(1)).await;
    assert_eq!(list.current, Some(1));
    assert_eq!(
        list.versions.iter().map(|v| v.version).collect::<Vec<_>>(),
        [1, 2]
    );
    assert_eq!(current(observer, &keys).await.version, 1);
    match bus::query::<_, LibraryVersions>(
        observer,
        &keys.versions_service(TASK),
        &VersionsRequest { rollback: Some(7) },
        PATIENCE,
    )
    .await
    {
        Err(Error::Refused { reason }) => assert!(reason.contains("no library version 7")),
        other => panic!("rollback to a missing version: {other:?}"),
    }

    // Kill and restart: the version and every acknowledged demonstration are still there.
    cloud.stop().await;
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, config, stop));
    let after = library_when(observer, &keys, "the restarted cloud's library", |_| true).await;
    assert_eq!(after.version, 1, "the rollback survived the restart");
    let mut again = stored_ids(observer, &keys).await;
    again.sort();
    assert_eq!(again, want);
    assert_eq!(versions(observer, &keys, None).await.versions.len(), 2);
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inference_follows_a_new_library_version() {
    let site = unique_site("swap");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(3).await;
    let (edge, _, _) = configs(&site, dir.path());
    let config = cloud_config(&site, dir.path());
    let observer = &s[2];
    let mut intents = Subscription::declare(observer, keys.port("panda-1", port::INTENT), 1024)
        .await
        .expect("subscribe");
    let mut plans = Subscription::declare(observer, keys.port("panda-1", port::PLAN), 1024)
        .await
        .expect("subscribe");
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, config, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));

    let first = tokio::time::timeout(PATIENCE, intents.recv())
        .await
        .expect("intent updates flow")
        .expect("subscription");
    assert_eq!(first.msg.library_version, 1);
    assert_eq!(first.msg.beliefs.len(), 3);
    let sum: f64 = first.msg.beliefs.iter().map(|b| b.probability).sum();
    assert!((sum - 1.0).abs() < 1e-9);
    let plan = tokio::time::timeout(PATIENCE, plans.recv())
        .await
        .expect("plans flow")
        .expect("subscription");
    assert_eq!(
        Some(plan.msg.goal),
        first.msg.predicted.or(Some(plan.msg.goal))
    );
    let goal_at = atmas_proto::layout::shelf_goals()
        .into_iter()
        .find(|g| g.id == plan.msg.goal)
        .expect("plan to a shelf goal")
        .pose
        .position;
    let miss: f64 = (0..3)
        .map(|i| (plan.msg.segment.end[i] - goal_at[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(miss < 0.01, "the plan ends {miss} m from its goal");

    submit(observer, &keys, &reach("new-1", 3, 100))
        .await
        .expect("stored");
    let seq_before = first.msg.seq;
    let swapped = tokio::time::timeout(PATIENCE, async {
        loop {
            let d = intents.recv().await.expect("intents");
            if d.msg.library_version == 2 {
                return d.msg;
            }
        }
    })
    .await
    .expect("intent updates report version 2");
    assert!(
        swapped.seq > seq_before,
        "the robot's inference went on through the swap"
    );
    edge.stop().await;
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demonstrations_acknowledged_before_a_stop_are_learned_at_the_next_start() {
    let site = unique_site("pending");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let observer = &s[1];
    // A learner that would wait a minute: the stop comes first.
    let slow = CloudConfig {
        learn_delay_ms: 60_000,
        ..cloud_config(&site, dir.path())
    };
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, slow, stop));
    let first = library_when(observer, &keys, "the seeded library", |_| true).await;
    submit(observer, &keys, &reach("late-1", 1, 100))
        .await
        .expect("acknowledged");
    cloud.stop().await;

    let quick = cloud_config(&site, dir.path());
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, quick, stop));
    let learned = library_when(
        observer,
        &keys,
        "the pending demonstration learned after the restart",
        |l| l.demos.iter().any(|d| d == "late-1"),
    )
    .await;
    assert_eq!(learned.version, first.version + 1);

    // After a rollback, a restart keeps the rolled-back version instead of learning again.
    versions(observer, &keys, Some(first.version)).await;
    cloud.stop().await;
    let again = cloud_config(&site, dir.path());
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, again, stop));
    let after = library_when(observer, &keys, "the restarted library", |_| true).await;
    assert_eq!(after.version, first.version);
    assert_eq!(versions(observer, &keys, None).await.versions.len(), 2);
    cloud.stop().await;
}

//! Every subscribed key gets garbage, a wrong wire version and a NaN; every node counts each as
//! rejected and keeps working.

use std::time::Duration;

use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic, port, station_port};
use atmas_proto::msg::*;
use atmas_proto::wire::{self, Message, WIRE_VERSION};
use atmas_proto::{Error, Rejection};
use zenoh::Session;

use crate::harness::*;

/// Encodes without validation, as a faulty sender would.
fn unvalidated<M: Message>(msg: &M) -> Vec<u8> {
    let mut out = vec![WIRE_VERSION, M::KIND];
    out.extend(postcard::to_allocvec(msg).expect("postcard encodes anything"));
    out
}

/// Three bad payloads for type `M`, given a valid message with a NaN in it:
/// garbage behind a good header, a wrong version, and the NaN.
fn bad_payloads<M: Message>(with_nan: &M) -> [Vec<u8>; 3] {
    let garbage = vec![
        WIRE_VERSION,
        M::KIND,
        0xff,
        0xff,
        0xff,
        0xff,
        0xff,
        0xff,
        0xff,
        0xff,
    ];
    let mut old = unvalidated(with_nan);
    old[0] = WIRE_VERSION + 1;
    [garbage, old, unvalidated(with_nan)]
}

/// Publishes `payloads` on `key` once a subscriber matches it.
async fn publish_raw(session: &Session, key: &str, payloads: &[Vec<u8>]) {
    let publisher = session
        .declare_publisher(key.to_owned())
        .await
        .expect("declare publisher");
    eventually(&format!("a subscriber on {key}"), || async {
        publisher
            .matching_status()
            .await
            .ok()
            .filter(|m| m.matching())
    })
    .await;
    for p in payloads {
        publisher.put(p.clone()).await.expect("put");
    }
}

fn state(robot: &str) -> RobotState {
    robot_state(robot)
        .seq(1)
        .joints([f64::NAN])
        .ee_at([0.0; 3])
        .build()
}

fn rejected_once_each(h: &NodeHealth, prefix: &str) -> bool {
    ["malformed", "version", "invalid"]
        .iter()
        .all(|class| h.counter(&format!("{prefix}.rejected.{class}")) == 1)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_node_counts_bad_payloads_and_keeps_working() {
    let site = unique_site("bad");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (edge, cloud, mut operator) = configs(&site, dir.path());
    // No scripted hand: the test is the only teleop source, so counts are exact.
    operator.input = atmas_operator::InputConfig::None;
    let observer = &s[3];
    let mut health = HealthWatch::new(observer, &keys).await;
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
    eventually("panda-1 registered", || async {
        registry(observer, &keys).await?.get("panda-1").map(|_| ())
    })
    .await;

    let teleop_key = keys.station("panda-1", Topic::Teleop, "tester");
    let hand = Pose {
        position: [0.0, f64::NAN, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };
    let bad_teleop = TeleopCommand {
        robot: "panda-1".into(),
        origin: Origin {
            station: "tester".into(),
            session: 1,
        },
        seq: 10,
        // The edge refuses commands older than half a second.
        stamp_ns: atmas_proto::time::now_ns(),
        hand,
        clutch: true,
        grip: false,
        view_age_ms: 0,
    };
    publish_raw(observer, &teleop_key, &bad_payloads(&bad_teleop)).await;

    let bad_request = AutonomyRequest {
        robot: "panda-1".into(),
        origin: Origin {
            station: "tester".into(),
            session: 1,
        },
        seq: 10,
        stamp_ns: 0,
        action: AutonomyAction::Grant,
    };
    // An autonomy request has no number to spoil; an invalid robot id stands in for the NaN.
    let [garbage, old, _] = bad_payloads(&bad_request);
    let invalid = unvalidated(&AutonomyRequest {
        robot: "no/such robot".into(),
        origin: Origin {
            station: "tester".into(),
            session: 1,
        },
        ..bad_request.clone()
    });
    publish_raw(
        observer,
        &keys.station("panda-1", Topic::Autonomy, "tester"),
        &[garbage, old, invalid],
    )
    .await;

    // The cloud subscribes to every robot's state, the operator to its own robot's.
    publish_raw(
        observer,
        &keys.robot("panda-1", Topic::State),
        &bad_payloads(&state("panda-1")),
    )
    .await;

    // The cloud also takes demonstrations as plain puts on the library's demos key.
    let bad_demo = Demonstration {
        id: "bad".into(),
        goal: 1,
        operator: "tester".into(),
        samples: vec![
            TimedPoint {
                t: 0.0,
                p: [0.3, 0.0, 0.4],
            },
            TimedPoint {
                t: f64::NAN,
                p: [0.4, 0.0, 0.4],
            },
        ],
    };
    publish_raw(
        observer,
        &keys.demos("pick", "tester"),
        &bad_payloads(&bad_demo),
    )
    .await;

    // A camera frame that is a valid message but no JPEG: the console counts it and skips it.
    let frames = bus::Publisher::declare(observer, keys.port("panda-1", port::CAMERA_LEFT))
        .await
        .expect("camera publisher");
    frames
        .put(&CameraFrame {
            robot: "panda-1".into(),
            eye: Eye::Left,
            seq: 1,
            stamp_ns: 1,
            encoding: Encoding::Jpeg,
            width: 640,
            height: 480,
            data: vec![0xff, 0xd8, 0xff, 0x00, 0x13, 0x37],
        })
        .await
        .expect("put the frame");

    // A garbage query to the registry is refused with the reason.
    let garbage_query = observer
        .get(keys.registry())
        .payload(vec![WIRE_VERSION, RegistryRequest::KIND, 0xff])
        .timeout(Duration::from_secs(5))
        .await
        .expect("query");
    let reply = garbage_query.recv_async().await.expect("an answer");
    let refusal = match reply.into_result() {
        Ok(_) => panic!("the registry answered a garbage request"),
        Err(e) => wire::decode::<Refusal>(&e.payload().to_bytes()).expect("a typed refusal"),
    };
    // An empty request with a byte behind it is longer than any valid one: refused unread.
    assert!(
        refusal.reason.contains("more than the"),
        "{}",
        refusal.reason
    );
    // And an empty one, with the reason too, through the typed client.
    match bus::query::<RegistryRequest, RegistrySnapshot>(
        observer,
        &keys.registry_service(),
        &RegistryRequest {},
        Duration::from_secs(5),
    )
    .await
    {
        Ok(snapshot) => assert!(snapshot.get("panda-1").is_some()),
        Err(e) => panic!("a valid registry query failed: {e}"),
    }

    let e = health
        .until(
            NodeKind::Edge,
            "panda-1",
            "teleop and autonomy rejections",
            |h| rejected_once_each(h, "teleop") && rejected_once_each(h, "autonomy"),
        )
        .await;
    assert_eq!(e.counter("teleop.accepted"), 0);
    health
        .until(NodeKind::Cloud, "cloud-1", "state rejections", |h| {
            rejected_once_each(h, "state")
                && rejected_once_each(h, "demos.put")
                && h.counter("registry.rejected.oversized") == 1
        })
        .await;
    health
        .until(
            NodeKind::Operator,
            "operator-1",
            "state rejections, the broken frame",
            |h| rejected_once_each(h, "state") && h.counter("console.frames_undecodable") == 1,
        )
        .await;

    // A reset for another robot is refused with the reason, and nothing is reset.
    match bus::query::<ResetRequest, ResetDone>(
        observer,
        &keys.reset_service("panda-1", "tester"),
        &ResetRequest {
            robot: "ghost".into(),
        },
        Duration::from_secs(5),
    )
    .await
    {
        Err(atmas_proto::Error::Refused { reason }) => {
            assert!(reason.contains("drives panda-1"), "{reason}");
        }
        other => panic!("a reset for another robot was not refused: {other:?}"),
    }

    // Still working: good teleop is accepted, a wrong robot and an old sequence are refused.
    let teleop = bus::Publisher::declare(
        observer,
        keys.from_station("panda-1", "tester", station_port::TELEOP),
    )
    .await
    .expect("publisher");
    assert!(teleop.wait_matched(PATIENCE).await.expect("matching"));
    let good = TeleopCommand {
        hand: Pose::at([0.1, 0.2, 0.3]),
        stamp_ns: atmas_proto::time::now_ns(),
        ..bad_teleop.clone()
    };
    for cmd in [
        good.clone(),
        TeleopCommand {
            robot: "panda-2".into(),
            origin: Origin {
                station: "tester".into(),
                session: 1,
            },
            seq: 11,
            ..good.clone()
        },
        TeleopCommand {
            seq: 9,
            ..good.clone()
        },
        // Five metres from where the clutch engaged: a glitch, not a reach.
        TeleopCommand {
            seq: 12,
            hand: Pose::at([5.1, 0.2, 0.3]),
            ..good.clone()
        },
    ] {
        teleop.put(&cmd).await.expect("put");
    }
    assert!(matches!(
        teleop
            .put(&TeleopCommand {
                seq: 13,
                ..bad_teleop.clone()
            })
            .await,
        Err(Error::NonFinite { .. })
    ));
    // A valid command on another station's key: the router vouches for the key, so the
    // payload's claim to be "tester" is refused, however valid and timely.
    let impostor = TeleopCommand {
        seq: 14,
        stamp_ns: atmas_proto::time::now_ns(),
        ..good.clone()
    };
    publish_raw(
        observer,
        &keys.station("panda-1", Topic::Teleop, "someone-else"),
        &[wire::encode(&impostor).expect("a valid command")],
    )
    .await;
    health
        .until(NodeKind::Edge, "panda-1", "good teleop after bad", |h| {
            h.counter("teleop.accepted") == 1
                && h.counter("teleop.rejected.wrong_robot") == 1
                && h.counter("teleop.rejected.stale_seq") == 1
                && h.counter("teleop.rejected.outside_workspace") == 1
                && h.counter("teleop.rejected.impostor") == 1
        })
        .await;
    let before = registry(observer, &keys)
        .await
        .and_then(|r| r.get("panda-1").map(|e| e.states))
        .expect("registered");
    eventually("states still flowing to the cloud", || async {
        let now = registry(observer, &keys).await?.get("panda-1")?.states;
        (now > before).then_some(())
    })
    .await;
    let seen = health
        .until(
            NodeKind::Operator,
            "operator-1",
            "states still flowing",
            |h| h.counter("state.received") > 0,
        )
        .await
        .counter("state.received");
    health
        .until(NodeKind::Operator, "operator-1", "more states", |h| {
            h.counter("state.received") > seen
        })
        .await;

    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
}

/// A deterministic spray of `len` bytes.
fn spray(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// Longest payload sent as oversized: past every kind's bound but the largest kinds', and
/// under the sessions' Zenoh limit, so that it reaches the node and is counted there.
const OVERSIZED: usize = 8 * 1024 * 1024 + 1;

/// What a hostile sender puts on a key of kind `M`, `valid` being one valid message: random
/// bytes, random bytes behind a good header, the valid message cut short, the valid message
/// labelled with another kind, and a payload past the kind's bound (at least [`OVERSIZED`]).
fn hostile<M: Message>(valid: &M, seed: u64) -> Vec<Vec<u8>> {
    let good = wire::encode(valid).expect("the valid example is valid");
    let random = spray(seed, 256);
    let mut behind_header = vec![WIRE_VERSION, M::KIND];
    behind_header.extend(spray(seed ^ 0xabcd, 254));
    let truncated = good[..good.len() - 1].to_vec();
    let mut wrong_kind = good.clone();
    wrong_kind[1] = if M::KIND == RobotState::KIND {
        TeleopCommand::KIND
    } else {
        RobotState::KIND
    };
    let mut oversized = good;
    oversized.resize((M::MAX_BYTES + 1).max(OVERSIZED), 0x5a);
    vec![random, behind_header, truncated, wrong_kind, oversized]
}

/// How a node of this build classes each of `payloads` as `M`: what its counters must show.
/// Every one must be refused, and the last, oversized, as oversized.
fn classes<M: Message>(payloads: &[Vec<u8>]) -> Vec<Rejection> {
    let classes: Vec<Rejection> = payloads
        .iter()
        .map(|p| match wire::decode::<M>(p) {
            Ok(_) => panic!("a hostile {} payload decodes", M::NAME),
            Err(e) => e.rejection().expect("a payload error"),
        })
        .collect();
    assert_eq!(classes.last(), Some(&Rejection::Oversized), "{}", M::NAME);
    classes
}

/// The counters `<prefix>.rejected.<class>` must reach for `classes`.
fn expect(prefix: &str, classes: &[Rejection]) -> Vec<(String, u64)> {
    Rejection::ALL
        .into_iter()
        .map(|c| {
            let n = classes.iter().filter(|&&k| k == c).count() as u64;
            (format!("{prefix}.rejected.{}", c.as_str()), n)
        })
        .collect()
}

fn counts_match(h: &NodeHealth, wanted: &[(String, u64)]) -> bool {
    wanted.iter().all(|(name, n)| h.counter(name) == *n)
}

/// Puts `payloads` on `key`, blocking rather than dropping when the link is busy, so that
/// every one is delivered and the counts are exact.
async fn put_all(session: &Session, key: &str, payloads: &[Vec<u8>]) {
    let publisher = session
        .declare_publisher(key.to_owned())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("declare publisher");
    eventually(&format!("a subscriber on {key}"), || async {
        publisher
            .matching_status()
            .await
            .ok()
            .filter(|m| m.matching())
    })
    .await;
    for p in payloads {
        publisher.put(p.clone()).await.expect("put");
    }
}

/// Sends each of `payloads` as a query to `key` and returns the refusals' reasons.
async fn query_all(session: &Session, key: &str, payloads: &[Vec<u8>]) -> Vec<String> {
    let mut reasons = Vec::new();
    for p in payloads {
        let replies = session
            .get(key.to_owned())
            .payload(p.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .timeout(PATIENCE)
            .await
            .expect("query");
        let reply = replies.recv_async().await.expect("an answer");
        match reply.into_result() {
            Ok(_) => panic!("{key} answered a hostile request"),
            Err(e) => reasons.push(
                wire::decode::<Refusal>(&e.payload().to_bytes())
                    .expect("a typed refusal")
                    .reason,
            ),
        }
    }
    reasons
}

/// Checks a queryable refused `payloads` for what each is, the oversized one as oversized.
async fn refused_all<M: Message>(session: &Session, key: &str, payloads: &[Vec<u8>]) {
    let reasons = query_all(session, key, payloads).await;
    for (p, reason) in payloads.iter().zip(&reasons) {
        let expected = match wire::decode::<M>(p) {
            Ok(_) => panic!("a hostile {} payload decodes", M::NAME),
            Err(e) => e.to_string(),
        };
        assert_eq!(reason, &expected, "{key}");
    }
    let last = reasons.last().expect("some");
    assert!(last.contains("more than the"), "{key}: {last}");
}

fn origin() -> Origin {
    Origin {
        station: "hostile".into(),
        session: 7,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_payloads_on_every_key_are_counted_and_the_nodes_keep_running() {
    let site = unique_site("hostile");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (edge, cloud, mut operator) = configs(&site, dir.path());
    operator.input = atmas_operator::InputConfig::None;
    let observer = &s[3];
    let mut health = HealthWatch::new(observer, &keys).await;
    let mut states =
        bus::Subscription::declare(observer, keys.port("panda-1", port::STATE), 1 << 16)
            .await
            .expect("subscribe to states");
    let mut intents =
        bus::Subscription::declare(observer, keys.port("panda-1", port::INTENT), 1 << 12)
            .await
            .expect("subscribe to intents");
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
    eventually("panda-1 registered", || async {
        registry(observer, &keys).await?.get("panda-1").map(|_| ())
    })
    .await;
    let scene: Scene = bus::query(
        observer,
        &keys.scene_service("panda-1"),
        &SceneRequest {},
        PATIENCE,
    )
    .await
    .expect("the edge's scene");
    let first = states.recv().await.expect("a state").msg;

    let now = atmas_proto::time::now_ns();
    let robot = || "panda-1".to_owned();
    let teleop = TeleopCommand {
        robot: robot(),
        origin: origin(),
        seq: 1,
        stamp_ns: now,
        hand: Pose::at([0.1, 0.2, 0.3]),
        clutch: true,
        grip: false,
        view_age_ms: 0,
    };
    let request = AutonomyRequest {
        robot: robot(),
        origin: origin(),
        seq: 1,
        stamp_ns: now,
        action: AutonomyAction::Grant,
    };
    let heartbeat = Heartbeat {
        robot: robot(),
        origin: origin(),
        seq: 1,
        stamp_ns: now,
    };
    let intent = IntentUpdate {
        robot: robot(),
        seq: 1,
        state_seq: 1,
        state_stamp_ns: now,
        library_version: 1,
        beliefs: Vec::new(),
        predicted: None,
        confidence: 0.0,
    };
    let segment = atmas_proto::minjerk::MinJerk {
        start: [0.3; 3],
        end: [0.4; 3],
        duration_s: 1.0,
        start_ns: now,
    };
    let plan = Plan {
        robot: robot(),
        seq: 1,
        goal: 1,
        library_version: 1,
        segment,
    };
    let path = EdgePath {
        robot: robot(),
        seq: 1,
        stamp_ns: now,
        source: PathSource::Servo,
        segments: vec![segment],
    };
    let frame = CameraFrame {
        robot: robot(),
        eye: Eye::Left,
        seq: 1,
        stamp_ns: now,
        encoding: Encoding::Jpeg,
        width: 640,
        height: 480,
        data: vec![0xff, 0xd8],
    };
    let demo = Demonstration {
        id: "hostile".into(),
        goal: 1,
        operator: "hostile".into(),
        samples: vec![TimedPoint {
            t: 0.0,
            p: [0.3, 0.0, 0.4],
        }],
    };

    // One payload past the sessions' Zenoh limit: Zenoh drops it before any node sees it,
    // so it shows in no count, and the link carries on.
    let beyond = vec![0x5a; bus::MAX_MESSAGE_SIZE + 1];
    let sent = |topic| keys.station("panda-1", topic, "hostile");
    put_all(observer, &sent(Topic::Teleop), &[beyond]).await;

    // The edge's command keys; the intent key reaches the operator too.
    let mut edge_wants = Vec::new();
    let mut operator_wants = Vec::new();
    let mut cloud_wants = Vec::new();
    macro_rules! put {
        ($t:ty, $valid:expr, $topic:expr, $seed:expr, $($wants:ident = $prefix:expr),+) => {{
            let payloads = hostile::<$t>(&$valid, $seed);
            let classes = classes::<$t>(&payloads);
            let key = if Topic::COMMANDS.contains(&$topic) {
                sent($topic)
            } else {
                keys.robot("panda-1", $topic)
            };
            put_all(observer, &key, &payloads).await;
            $($wants.extend(expect($prefix, &classes));)+
        }};
    }
    put!(
        TeleopCommand,
        teleop,
        Topic::Teleop,
        1,
        edge_wants = "teleop"
    );
    put!(
        AutonomyRequest,
        request,
        Topic::Autonomy,
        2,
        edge_wants = "autonomy"
    );
    put!(
        Heartbeat,
        heartbeat,
        Topic::Heartbeat,
        3,
        edge_wants = "heartbeat"
    );
    put!(
        IntentUpdate,
        intent,
        Topic::Intent,
        4,
        edge_wants = "intent",
        operator_wants = "intent"
    );
    put!(
        RobotState,
        robot_state("panda-1").seq(1).build(),
        Topic::State,
        5,
        operator_wants = "state",
        cloud_wants = "state"
    );
    put!(Plan, plan, Topic::Plan, 6, operator_wants = "plan");
    put!(EdgePath, path, Topic::Path, 7, operator_wants = "path");
    put!(
        CameraFrame,
        frame,
        Topic::CameraLeft,
        8,
        operator_wants = "camera.left"
    );
    put!(
        CameraFrame,
        CameraFrame {
            eye: Eye::Right,
            ..frame.clone()
        },
        Topic::CameraRight,
        9,
        operator_wants = "camera.right"
    );
    // The operator's scene subscription has no counters of its own; it must keep its scene.
    put_all(
        observer,
        &keys.robot("panda-1", Topic::Scene),
        &hostile::<Scene>(&scene, 10),
    )
    .await;

    // The cloud's demonstrations come as puts and as queries.
    let payloads = hostile::<Demonstration>(&demo, 11);
    let demo_classes = classes::<Demonstration>(&payloads);
    put_all(observer, &keys.demos("pick", "tester"), &payloads).await;
    cloud_wants.extend(expect("demos.put", &demo_classes));
    refused_all::<Demonstration>(observer, &keys.demos("pick", "tester"), &payloads).await;
    cloud_wants.extend(expect("demos.query", &demo_classes));

    // Every queryable refuses each with its reason.
    macro_rules! ask {
        ($t:ty, $valid:expr, $key:expr, $seed:expr $(, $prefix:expr)?) => {{
            let payloads = hostile::<$t>(&$valid, $seed);
            let _classes = classes::<$t>(&payloads);
            refused_all::<$t>(observer, &$key, &payloads).await;
            $(cloud_wants.extend(expect($prefix, &_classes));)?
        }};
    }
    ask!(
        RegistryRequest,
        RegistryRequest {},
        keys.registry(),
        12,
        "registry"
    );
    ask!(
        LibraryRequest,
        LibraryRequest { version: None },
        keys.library("pick"),
        13,
        "library.query"
    );
    ask!(
        VersionsRequest,
        VersionsRequest { rollback: None },
        keys.versions("pick"),
        14
    );
    ask!(ExportRequest, ExportRequest {}, keys.export("pick"), 15);
    ask!(
        SceneRequest,
        SceneRequest {},
        keys.robot("panda-1", Topic::Scene),
        16
    );
    ask!(
        ResetRequest,
        ResetRequest { robot: robot() },
        sent(Topic::Reset),
        17
    );

    let oversized = |wants: &[(String, u64)]| {
        wants
            .iter()
            .filter(|(name, n)| name.ends_with(".oversized") && *n > 0)
            .count()
    };
    assert_eq!(oversized(&edge_wants), 4);
    assert_eq!(oversized(&operator_wants), 6);
    assert_eq!(oversized(&cloud_wants), 5);
    health
        .until(NodeKind::Edge, "panda-1", "the edge's rejections", |h| {
            counts_match(h, &edge_wants)
        })
        .await;
    health
        .until(
            NodeKind::Operator,
            "operator-1",
            "the operator's rejections",
            |h| counts_match(h, &operator_wants),
        )
        .await;
    health
        .until(NodeKind::Cloud, "cloud-1", "the cloud's rejections", |h| {
            counts_match(h, &cloud_wants)
        })
        .await;

    // Still running: the edge's states and the cloud's intents flow on, the operator keeps
    // receiving states and still has its scene to draw in, and the edge still answers.
    let flood_over = atmas_proto::time::now_ns();
    let last = eventually("a state stamped after the flood", || {
        let found = std::iter::from_fn(|| states.try_recv())
            .map(|d| d.msg)
            .filter(|s| s.stamp_ns > flood_over)
            .last();
        async move { found }
    })
    .await;
    eventually("an intent about a state after the flood", || {
        let found = std::iter::from_fn(|| intents.try_recv())
            .find(|d| d.msg.state_stamp_ns > flood_over)
            .map(|_| ());
        async move { found }
    })
    .await;
    let seen = health
        .until(NodeKind::Operator, "operator-1", "states", |h| {
            h.counter("state.received") > 0
        })
        .await
        .counter("state.received");
    health
        .until(NodeKind::Operator, "operator-1", "more states", |h| {
            h.counter("state.received") > seen
        })
        .await;
    let again: Scene = bus::query(
        observer,
        &keys.scene_service("panda-1"),
        &SceneRequest {},
        PATIENCE,
    )
    .await
    .expect("the edge still answers");
    assert_eq!(again, scene);
    // The state stream's own numbering across the flood: states per second of the edge's
    // clock, for the log (the rate a loaded debug build keeps is no test of the code).
    let span_s = (last.stamp_ns - first.stamp_ns) as f64 * 1e-9;
    println!(
        "edge published {} states in {span_s:.1} s across the flood ({:.0}/s)",
        last.seq - first.seq,
        (last.seq - first.seq) as f64 / span_s
    );

    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
}

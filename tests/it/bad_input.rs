//! Every subscribed key gets garbage, a wrong wire version and a NaN; every node counts each as
//! rejected and keeps working.

use std::time::Duration;

use atmas_proto::Error;
use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::*;
use atmas_proto::wire::{self, Message, WIRE_VERSION};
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
    RobotState {
        joints: vec![f64::NAN],
        ee: Pose::at([0.0; 3]),
        ..idle_state(robot, 1)
    }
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

    let teleop_key = keys.robot("panda-1", Topic::Teleop);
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
        &keys.robot("panda-1", Topic::Autonomy),
        &[garbage, old, invalid],
    )
    .await;

    // Both the cloud and the operator subscribe to every robot's state.
    publish_raw(
        observer,
        &keys.robot("ghost", Topic::State),
        &bad_payloads(&state("ghost")),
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
    publish_raw(observer, &keys.demos("pick"), &bad_payloads(&bad_demo)).await;

    // A camera frame that is a valid message but no JPEG: the console counts it and skips it.
    let frames =
        bus::Publisher::<CameraFrame>::declare(observer, keys.robot("panda-1", Topic::CameraLeft))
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
    assert!(refusal.reason.contains("trailing"), "{}", refusal.reason);
    // And an empty one, with the reason too, through the typed client.
    match bus::query::<RegistryRequest, RegistrySnapshot>(
        observer,
        &keys.registry(),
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
                && h.counter("registry.rejected.malformed") == 1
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
        &keys.robot("panda-1", Topic::Reset),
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
    let teleop = bus::Publisher::<TeleopCommand>::declare(observer, teleop_key)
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
    health
        .until(NodeKind::Edge, "panda-1", "good teleop after bad", |h| {
            h.counter("teleop.accepted") == 1
                && h.counter("teleop.rejected.wrong_robot") == 1
                && h.counter("teleop.rejected.stale_seq") == 1
                && h.counter("teleop.rejected.outside_workspace") == 1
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

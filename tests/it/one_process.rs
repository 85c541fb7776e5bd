//! All three nodes in one process, each on its own session, over loopback.

use atmas_edge::{CameraConfig, EdgeConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{CameraFrame, Encoding, Eye, NodeKind};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_flow_both_ways() {
    let site = unique_site("flow");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (edge, cloud, operator) = configs(&site, dir.path());
    let observer = &s[3];
    let mut health = HealthWatch::new(observer, &keys).await;
    let mut states = Subscription::declare(observer, keys.port("panda-1", port::STATE), 64)
        .await
        .expect("subscribe");

    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));

    // State → cloud registry.
    let entry = eventually("the cloud to register panda-1 with states", || async {
        registry(observer, &keys)
            .await?
            .get("panda-1")
            .filter(|e| e.states > 0)
            .cloned()
    })
    .await;
    assert!(entry.last_seq > 0);
    // State → operator.
    health
        .until(
            NodeKind::Operator,
            "operator-1",
            "states seen, teleop sent",
            |h| {
                h.counter("state.received") > 0
                    && h.counter("robots.known") == 1
                    && h.counter("teleop.sent") > 0
            },
        )
        .await;
    // Teleop → edge: the edge reports the operator's sequence numbers back in its state.
    tokio::time::timeout(PATIENCE, async {
        let mut first = None;
        loop {
            let seq = states.recv().await.expect("state stream").msg.teleop_seq;
            match first {
                None if seq > 0 => first = Some(seq),
                Some(f) if seq > f => return,
                _ => {}
            }
        }
    })
    .await
    .expect("the edge keeps accepting the operator's teleop");
    health
        .until(NodeKind::Edge, "panda-1", "teleop accepted", |h| {
            h.counter("teleop.accepted") > 0 && h.counter_sum("teleop.rejected.") == 0
        })
        .await;

    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cloud_sees_robots_join_and_leave() {
    let site = unique_site("presence");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (_, cloud, _) = configs(&site, dir.path());
    let observer = &s[3];
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let robot = |id: &str| EdgeConfig {
        site: site.clone(),
        robot: id.into(),
        camera: CameraConfig {
            enabled: false,
            ..CameraConfig::default()
        },
        ..EdgeConfig::default()
    };

    // An edge that stops cleanly, and one whose session simply goes away.
    let stopped = spawn(&s[1], |s, stop| atmas_edge::run(s, robot("robot-a"), stop));
    let vanished = spawn(&s[2], |s, stop| atmas_edge::run(s, robot("robot-b"), stop));
    eventually("both robots registered alive", || async {
        let r = registry(observer, &keys).await?;
        let alive = |id| r.get(id).is_some_and(|e| e.states > 0);
        (alive("robot-a") && alive("robot-b")).then_some(())
    })
    .await;

    stopped.stop().await;
    eventually("robot-a freed after it stopped", || async {
        let r = registry(observer, &keys).await?;
        (r.get("robot-a").is_none() && r.get("robot-b").is_some()).then_some(())
    })
    .await;

    atmas_proto::bus::close(&s[2], PATIENCE).await;
    eventually("robot-b freed after its session closed", || async {
        registry(observer, &keys)
            .await?
            .get("robot-b")
            .is_none()
            .then_some(())
    })
    .await;
    drop(vanished);
    cloud.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_edge_streams_stereo_frames_of_its_scene() {
    let site = unique_site("camera");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let (edge, _, _) = configs(&site, dir.path());
    let edge = EdgeConfig {
        camera: CameraConfig {
            enabled: true,
            width: 160,
            height: 120,
            rate_hz: 5.0,
            ..CameraConfig::default()
        },
        ..edge
    };
    let observer = &s[1];
    let subscribe = |port| Subscription::declare(observer, keys.port("panda-1", port), 8);
    let mut left = subscribe(port::CAMERA_LEFT).await.expect("subscribe");
    let mut right = subscribe(port::CAMERA_RIGHT).await.expect("subscribe");
    let started = atmas_proto::time::now_ns();
    let edge = spawn(&s[0], |s, stop| atmas_edge::run(s, edge, stop));
    let (l, r) = (next_frame(&mut left).await, next_frame(&mut right).await);
    assert_eq!((l.eye, r.eye), (Eye::Left, Eye::Right));
    assert_eq!(
        l.seq, r.seq,
        "both eyes of a pair share the sequence number"
    );
    assert_eq!(l.stamp_ns, r.stamp_ns, "and the capture time");
    assert!(l.stamp_ns >= started);
    assert_eq!((l.width, l.height, l.encoding), (160, 120, Encoding::Jpeg));
    assert_eq!(&l.data[..2], &[0xff, 0xd8], "a JPEG");
    edge.stop().await;
}

async fn next_frame(sub: &mut Subscription<CameraFrame>) -> CameraFrame {
    tokio::time::timeout(PATIENCE, sub.recv())
        .await
        .expect("a frame in time")
        .expect("frame stream")
        .msg
}

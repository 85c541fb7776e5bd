//! Declared keys: samples on them still reach a wildcard subscription, before and after the
//! declaration goes, and a robot that leaves and comes back is served again.

use std::time::{Duration, Instant};

use atmas_edge::EdgeConfig;
use atmas_proto::bus::{DeclaredKey, Publisher, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{NodeHealth, NodeKind};

use crate::harness::*;

fn health(stamp_ns: u64) -> NodeHealth {
    NodeHealth {
        kind: NodeKind::Edge,
        id: "e".into(),
        stamp_ns,
        uptime_s: 0.0,
        counters: vec![],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_declared_key_changes_routing_not_delivery() {
    let keys = Keys::new(&unique_site("declared")).expect("valid site");
    let s = mesh(2).await;
    let key = keys.health(NodeKind::Edge, "e");
    let mut sub = Subscription::declare(&s[0], keys.every_health_port(), 64)
        .await
        .expect("subscribe");
    let publisher = Publisher::declare(&s[1], keys.health_port(NodeKind::Edge, "e"))
        .await
        .expect("declare publisher");
    assert!(publisher.wait_matched(PATIENCE).await.expect("matching"));

    let mut stamp = 0;
    for declared in [true, false] {
        let _declaration = match declared {
            true => Some(
                DeclaredKey::declare(&s[0], key.clone())
                    .await
                    .expect("declare"),
            ),
            false => None,
        };
        // A put racing a change of routes may be lost; put until one arrives.
        let deadline = Instant::now() + PATIENCE;
        let got = loop {
            stamp += 1;
            publisher.put(&health(stamp)).await.expect("put");
            if let Ok(Some(d)) = tokio::time::timeout(Duration::from_millis(100), sub.recv()).await
            {
                break d;
            }
            assert!(
                Instant::now() < deadline,
                "nothing arrived (declared: {declared})"
            );
        };
        assert_eq!(got.key.as_str(), key);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_comes_back_is_served_again() {
    let site = unique_site("rejoin");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(3).await;
    let (_, cloud, _) = configs(&site, dir.path());
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let robot = || EdgeConfig {
        site: site.clone(),
        robot: "robot-a".into(),
        ..EdgeConfig::default()
    };
    let streaming = || async {
        let r = registry(&s[2], &keys).await?;
        r.get("robot-a").is_some_and(|e| e.states > 0).then_some(())
    };

    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, robot(), stop));
    eventually("robot-a streaming", streaming).await;
    edge.stop().await;
    eventually("robot-a freed", || async {
        registry(&s[2], &keys)
            .await?
            .get("robot-a")
            .is_none()
            .then_some(())
    })
    .await;
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, robot(), stop));
    eventually("robot-a streaming again", streaming).await;
    let mut intents = Subscription::declare(&s[2], keys.port("robot-a", port::INTENT), 64)
        .await
        .expect("subscribe to intents");
    tokio::time::timeout(PATIENCE, intents.recv())
        .await
        .expect("an intent for robot-a after it came back")
        .expect("intent stream");
    edge.stop().await;
    cloud.stop().await;
}

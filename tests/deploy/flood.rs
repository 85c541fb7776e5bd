//! A fair share for every machine: a stolen robot computer, with its own certificate,
//! flooding its state at fifty times its rate and flapping its liveliness token as fast as it
//! can, while the other robot's intents keep their rate and the router (the cloud's process)
//! stays bounded.
//!
//! Against the cloud and router of before (commit 65a8fc9: one queue for every robot's
//! states, an unbounded queue of presence changes, three declarations a flap, no rate rules)
//! the same attack (25,000 states and 8,200 flaps a second) left the other robot 0.13 intents
//! a second of its 10 and grew the router from 43 to 58 MB in 15 s. A hundred flaps a second
//! did not: that is why the token flaps unpaced. The states are paced, so the thief, on the
//! same two cores as the site here, does not starve the site of CPU instead.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use atmas_proto::bus::{Listener, Publisher};
use atmas_proto::keys::{Topic, port};
use atmas_proto::time::now_ns;

use crate::site::*;

/// The deployed robots' state rate (`rate_hz` in their `atmas.toml`), and the least the
/// flood must reach.
const ROBOT_RATE_HZ: f64 = 500.0;
const FLOOD_HZ: f64 = 50.0 * ROBOT_RATE_HZ;
/// Each span intents are counted over.
const SPAN: Duration = Duration::from_secs(15);

/// The resident memory of process `pid`, bytes.
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("its status");
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS");
    kb * 1024
}

#[test]
fn a_robot_flooding_its_state_and_flapping_its_token_starves_no_other_robot() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start(CLOUD);
        site.start(EDGE_B);
        let watcher = site.session(RECORDER).await;
        let intents = Arc::new(AtomicU64::new(0));
        let counting = Arc::clone(&intents);
        let _intents =
            Listener::declare(&watcher, site.keys.port(ROBOT_B, port::INTENT), move |_| {
                counting.fetch_add(1, Ordering::Relaxed);
                true
            })
            .await
            .expect("a subscription to panda-2's intents");
        eventually("panda-2's intents", || intents.load(Ordering::Relaxed) > 20).await;
        let rate = |span: Duration| {
            let intents = Arc::clone(&intents);
            async move {
                let before = intents.load(Ordering::Relaxed);
                tokio::time::sleep(span).await;
                (intents.load(Ordering::Relaxed) - before) as f64 / span.as_secs_f64()
            }
        };
        let steady = rate(SPAN).await;
        let cloud = site.pid(CLOUD);
        let rss_before = rss(cloud);

        // The stolen computer of panda-1, its real node stopped: states as valid as a real
        // robot's, fifty times too many, and a token that comes and goes as fast as it can.
        let thief = Arc::new(site.session(EDGE_A).await);
        let publisher = Publisher::declare(&thief, site.keys.port(ROBOT_A, port::STATE))
            .await
            .expect("panda-1's state publisher");
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let flood = tokio::spawn({
            let (stop, sent) = (Arc::clone(&stop), Arc::clone(&sent));
            async move {
                let started = Instant::now();
                let mut seq = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    let due = (started.elapsed().as_secs_f64() * FLOOD_HZ) as u64;
                    while seq < due {
                        seq += 1;
                        let state = atmas_testkit::robot_state(ROBOT_A)
                            .seq(seq)
                            .stamp_ns(now_ns())
                            .build();
                        if publisher.put(&state).await.is_ok() {
                            sent.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
        });
        let flaps = Arc::new(AtomicU64::new(0));
        let flapping = tokio::spawn({
            let (stop, flaps, thief) = (Arc::clone(&stop), Arc::clone(&flaps), Arc::clone(&thief));
            let alive = site.keys.robot(ROBOT_A, Topic::Alive);
            async move {
                while !stop.load(Ordering::Relaxed) {
                    let token = thief
                        .liveliness()
                        .declare_token(alive.clone())
                        .await
                        .expect("panda-1's token");
                    tokio::task::yield_now().await;
                    token.undeclare().await.expect("the token undeclared");
                    flaps.fetch_add(1, Ordering::Relaxed);
                    tokio::task::yield_now().await;
                }
            }
        });
        // Queues fill in the first seconds; what must not happen is growth after that.
        tokio::time::sleep(Duration::from_secs(3)).await;
        let rss_filled = rss(cloud);
        let (sent_before, flaps_before) =
            (sent.load(Ordering::Relaxed), flaps.load(Ordering::Relaxed));
        let flooded = rate(SPAN).await;
        let sent_hz = (sent.load(Ordering::Relaxed) - sent_before) as f64 / SPAN.as_secs_f64();
        let flaps_hz = (flaps.load(Ordering::Relaxed) - flaps_before) as f64 / SPAN.as_secs_f64();
        let rss_after = rss(cloud);
        stop.store(true, Ordering::Relaxed);
        flood.await.expect("the flood ends");
        flapping.await.expect("the flapping ends");
        crate::report(
            "robot_flood",
            serde_json::json!({
                "flood_states_per_s": sent_hz.round(), "flaps_per_s": flaps_hz.round(),
                "intents_per_s_steady": steady, "intents_per_s_flooded": flooded,
                "router_rss_mb": [rss_before >> 20, rss_filled >> 20, rss_after >> 20],
            }),
        );
        assert!(
            sent_hz >= 0.8 * FLOOD_HZ,
            "the test flooded only {sent_hz:.0} states/s of {FLOOD_HZ}"
        );
        assert!(
            flaps_hz >= 1_000.0,
            "the token flapped only {flaps_hz:.0} times a second"
        );
        assert!(
            flooded >= 0.95 * steady,
            "panda-2's intents fell from {steady:.1}/s to {flooded:.1}/s under panda-1's flood"
        );
        // The cloud of before grew 15 MB in these 15 s; this one 1 MB.
        let growth = rss_after.saturating_sub(rss_filled);
        assert!(
            growth < 6 << 20,
            "the router grew {} MB in {SPAN:?} of flood",
            growth >> 20
        );
        assert!(site.running(CLOUD) && site.running(EDGE_B));
    });
}

//! Access control by machine: each certificate reaches its own machine's keys and nothing
//! else, a client without one (or with another site's) is refused, and the recorder's reads
//! everything and writes nothing.

use std::time::Duration;

use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    DemoReceipt, LibraryVersions, NodeKind, ResetDone, ResetRequest, Scene, SceneRequest,
    VersionsRequest,
};
use atmas_proto::wire::Message as _;

use crate::site::*;

const TASK: &str = "pick";

/// Bytes no node sends: whoever sees them saw the test's message.
fn marked(who: &str, key: &str) -> Vec<u8> {
    format!("sent by the test as {who} on {key}").into_bytes()
}

/// Every key a machine must not publish on, with the key it may (a control: the test only
/// means something if the allowed message arrives while the forged ones do not).
fn forgeries(k: &Keys) -> Vec<(&'static str, String, Vec<String>)> {
    let a = |t| k.robot(ROBOT_A, t);
    let b = |t| k.robot(ROBOT_B, t);
    // What `station` sends `robot` on `t`.
    let from = |robot, t, station| k.station(robot, t, station);
    vec![
        (
            EDGE_A,
            k.health(NodeKind::Edge, ROBOT_A),
            vec![
                b(Topic::State),
                b(Topic::Scene),
                b(Topic::CameraLeft),
                from(ROBOT_A, Topic::Teleop, STATION),
                a(Topic::Intent),
                a(Topic::Plan),
                k.health(NodeKind::Edge, ROBOT_B),
                k.health(NodeKind::Cloud, "cloud"),
                k.trials(STATION),
            ],
        ),
        (
            OPERATOR,
            k.health(NodeKind::Operator, STATION),
            vec![
                a(Topic::State),
                a(Topic::Intent),
                a(Topic::Plan),
                a(Topic::Path),
                a(Topic::Scene),
                k.health(NodeKind::Edge, ROBOT_A),
                k.health(NodeKind::Cloud, "cloud"),
                k.health(NodeKind::Operator, STATION_B),
                from(ROBOT_B, Topic::Teleop, STATION_B),
                from(ROBOT_B, Topic::Autonomy, STATION),
                from(ROBOT_B, Topic::Heartbeat, STATION_B),
                // Its own robot, as another station: the key is the sender's name.
                from(ROBOT_A, Topic::Teleop, STATION_B),
                from(ROBOT_A, Topic::Autonomy, STATION_B),
                from(ROBOT_A, Topic::Heartbeat, STATION_B),
                a(Topic::Teleop),
                k.demos(TASK, STATION),
                k.demos(TASK, ADMIN),
                k.library(TASK),
            ],
        ),
        (
            ADMIN,
            k.demos(TASK, ADMIN),
            vec![
                // Demonstrations as another sender: the quota is the key's.
                k.demos(TASK, STATION),
                from(ROBOT_A, Topic::Teleop, STATION),
                a(Topic::State),
                k.library(TASK),
            ],
        ),
    ]
}

#[test]
fn each_certificate_reaches_only_its_own_machines_keys() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start_all();
        let k = site.keys.clone();
        let watcher = site.session(RECORDER).await;
        let mut tap = Tap::new(&watcher, &format!("atmas/{SITE}/**")).await;
        let teleop_a = k.station(ROBOT_A, Topic::Teleop, STATION);
        let state_b = k.robot(ROBOT_B, Topic::State);
        eventually("the station driving panda-1 and panda-2 reporting", || {
            tap.count(&teleop_a) > 0 && tap.count(&state_b) > 0
        })
        .await;

        // Publishing: forged messages never arrive, the same session's allowed one does.
        let mut checked = 0;
        for (machine, allowed, forbidden) in forgeries(&k) {
            let session = site.session(machine).await;
            tap.clear();
            for key in &forbidden {
                put(&session, key, marked(machine, key)).await;
            }
            put(&session, &allowed, marked(machine, &allowed)).await;
            eventually(&format!("{machine}'s message on {allowed}"), || {
                tap.saw(&allowed, &marked(machine, &allowed))
            })
            .await;
            // Anything let through would have come before the allowed one, on the same link.
            tokio::time::sleep(Duration::from_millis(300)).await;
            for key in &forbidden {
                assert!(
                    !tap.saw(key, &marked(machine, key)),
                    "{machine}'s certificate published on {key}"
                );
                checked += 1;
            }
            session.close().await.expect("closed");
        }

        // The recorder's certificate writes nothing: not even where a station may.
        let recorder = site.session(RECORDER).await;
        let station = site.session(OPERATOR).await;
        tap.clear();
        let heartbeat_a = k.station(ROBOT_A, Topic::Heartbeat, STATION);
        let health_s1 = k.health(NodeKind::Operator, STATION);
        let demos = k.demos(TASK, ADMIN);
        for key in [&teleop_a, &heartbeat_a, &health_s1, &demos] {
            put(&recorder, key, marked(RECORDER, key)).await;
        }
        put(&station, &health_s1, marked(OPERATOR, &health_s1)).await;
        eventually("the station's control message", || {
            tap.saw(&health_s1, &marked(OPERATOR, &health_s1))
        })
        .await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        for key in [&teleop_a, &heartbeat_a, &health_s1, &demos] {
            assert!(
                !tap.saw(key, &marked(RECORDER, key)),
                "the recorder's certificate published on {key}"
            );
        }

        // Size: the router drops a payload on an allowed key that is longer than any message
        // of the key's kind, before it reaches anyone.
        let too_long = vec![7u8; atmas_proto::msg::TeleopCommand::MAX_BYTES + 1];
        let fits = marked(OPERATOR, &teleop_a);
        tap.clear();
        put(&station, &teleop_a, too_long.clone()).await;
        // Not sooner than a console sends: the router's rate rule would drop it too.
        tokio::time::sleep(Duration::from_millis(50)).await;
        put(&station, &teleop_a, fits.clone()).await;
        eventually("the station's short payload", || tap.saw(&teleop_a, &fits)).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(
            !tap.saw(&teleop_a, &too_long),
            "an oversized teleop payload crossed the router"
        );

        // Reading: robot-panda-1's certificate hears none of panda-2's commands, which
        // panda-2's own certificate hears.
        let spy = site.session(EDGE_A).await;
        let owner = site.session(EDGE_B).await;
        let teleop_b = k.station(ROBOT_B, Topic::Teleop, STATION_B);
        let mut spied = Tap::new(&spy, &teleop_b).await;
        let mut spied_all = Tap::new(&spy, &format!("atmas/{SITE}/**")).await;
        let mut heard = Tap::new(&owner, &teleop_b).await;
        let commander = site.session(OPERATOR_B).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let command = marked(OPERATOR_B, &teleop_b);
        put(&commander, &teleop_b, command.clone()).await;
        eventually("panda-2's certificate hearing its command", || {
            heard.saw(&teleop_b, &command)
        })
        .await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(
            spied.count(&teleop_b),
            0,
            "panda-1's certificate read panda-2's teleop"
        );
        assert!(
            spied_all.drain().is_empty(),
            "panda-1's certificate subscribed to the whole site: {:?}",
            spied_all.drain().iter().map(|(k, _)| k).collect::<Vec<_>>()
        );
        // Nor does the station's see panda-2's state, which flows.
        let mut peeked = Tap::new(&station, &state_b).await;
        tap.clear();
        eventually("panda-2's state flowing", || tap.count(&state_b) > 5).await;
        assert_eq!(
            peeked.count(&state_b),
            0,
            "the station read panda-2's state"
        );

        // Queries: the station may ask its robot's scene, not the other robot's, and may not
        // touch the library; the admin may.
        let ask = Duration::from_secs(2);
        let scene_a: Result<Scene, _> =
            bus::query(&station, &k.scene_service(ROBOT_A), &SceneRequest {}, ask).await;
        assert!(
            scene_a.is_ok(),
            "the station's own robot's scene: {scene_a:?}"
        );
        let scene_b: Result<Scene, _> =
            bus::query(&station, &k.scene_service(ROBOT_B), &SceneRequest {}, ask).await;
        assert!(scene_b.is_err(), "the station asked panda-2: {scene_b:?}");
        // A reset as itself is answered (done, or refused with a reason); as another station
        // the router drops it, so nothing answers.
        let reset = ResetRequest {
            robot: ROBOT_A.into(),
        };
        let own: Result<ResetDone, _> = bus::query(
            &station,
            &k.reset_service(ROBOT_A, STATION),
            &reset,
            ask * 3,
        )
        .await;
        assert!(
            matches!(own, Ok(_) | Err(atmas_proto::Error::Refused { .. })),
            "the station's own reset: {own:?}"
        );
        let forged: Result<ResetDone, _> =
            bus::query(&station, &k.reset_service(ROBOT_A, STATION_B), &reset, ask).await;
        assert!(
            matches!(forged, Err(atmas_proto::Error::NoReply { .. })),
            "the station reset panda-1 as s2: {forged:?}"
        );
        let rollback = VersionsRequest { rollback: Some(1) };
        let by_station: Result<LibraryVersions, _> =
            bus::query(&station, &k.versions_service(TASK), &rollback, ask).await;
        assert!(
            by_station.is_err(),
            "the station rolled back: {by_station:?}"
        );
        let stored: Result<DemoReceipt, _> =
            bus::query(&station, &k.demos_service(TASK, STATION), &demo(1000), ask).await;
        assert!(
            stored.is_err(),
            "the station sent a demonstration: {stored:?}"
        );
        let admin = site.session(ADMIN).await;
        let by_admin = demo(1001);
        let as_station: Result<DemoReceipt, _> =
            bus::query(&admin, &k.demos_service(TASK, STATION), &demo(1002), ask).await;
        assert!(
            matches!(as_station, Err(atmas_proto::Error::NoReply { .. })),
            "the admin sent a demonstration as s1: {as_station:?}"
        );
        let receipt: DemoReceipt = bus::query(
            &admin,
            &k.demos_service(TASK, ADMIN),
            &by_admin,
            Duration::from_secs(10),
        )
        .await
        .expect("the admin's demonstration is stored");
        assert_eq!(receipt.id, by_admin.id);
        let versions: LibraryVersions = bus::query(
            &admin,
            &k.versions_service(TASK),
            &VersionsRequest { rollback: None },
            ask,
        )
        .await
        .expect("the admin lists versions");
        assert!(versions.current.is_some());

        crate::report(
            "access",
            serde_json::json!({ "forged_keys_refused": checked + 5, "reads_refused": 3 }),
        );
    });
}

#[test]
fn clients_without_the_sites_certificate_are_refused() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start(CLOUD);
        // The cloud is up once a real machine's session opens.
        let admin = site.session(ADMIN).await;
        admin.close().await.expect("closed");
        let cloud = site.host(CLOUD).ip;
        let patience = Duration::from_secs(3);
        let client = |endpoint: String, tls: serde_json::Value| {
            let text = serde_json::json!({
                "mode": "client",
                "connect": { "endpoints": [endpoint], "timeout_ms": patience.as_millis() as u64, "exit_on_failure": true },
                "scouting": { "multicast": { "enabled": false } },
                "transport": { "link": { "tls": tls } },
            })
            .to_string();
            zenoh::Config::from_json5(&text).expect("a client config")
        };
        let ca = site.machine(OPERATOR).join("ca.pem").display().to_string();
        // TLS that trusts the site but shows no certificate.
        let anonymous = client(
            format!("quic/{cloud}:7450"),
            serde_json::json!({ "root_ca_certificate": ca }),
        );
        // Plain TCP to the router's port: it listens on QUIC alone.
        let plain = client(format!("tcp/{cloud}:7450"), serde_json::json!({}));
        // The site's own station credentials over TLS-over-TCP, the link the deployment
        // leaves out (RELIABILITY.md): nothing listens for it either.
        // Mutual TLS that trusts our cloud, showing the certificate in `dir`.
        let mtls = |dir: &std::path::Path| {
            let file = |f: &str| dir.join(f).display().to_string();
            serde_json::json!({
                "root_ca_certificate": ca,
                "connect_certificate": file("cert.pem"),
                "connect_private_key": file("key.pem"),
                "enable_mtls": true,
            })
        };
        let tls_over_tcp = client(format!("tls/{cloud}:7450"), mtls(&site.machine(OPERATOR)));
        // Another site's CA and certificate.
        let other = tempfile::tempdir().expect("a directory");
        let made = std::process::Command::new(env!("CARGO_BIN_EXE_atmas"))
            .args(["deploy", "certs", "--site", SITE, "--robots", ROBOT_A])
            .args(["--stations", STATION, "--cloud-address", &cloud.to_string()])
            .arg("--out")
            .arg(other.path().join("site"))
            .output()
            .expect("atmas deploy certs");
        assert!(made.status.success());
        // It trusts our cloud, so the only thing wrong is its own certificate.
        let stranger = client(
            format!("quic/{cloud}:7450"),
            mtls(&other.path().join("site").join(OPERATOR)),
        );
        for (what, config) in [
            ("no certificate", anonymous),
            ("plain TCP", plain),
            ("TLS over TCP", tls_over_tcp),
            ("another site's certificate", stranger),
        ] {
            let opened = tokio::time::timeout(patience * 3, zenoh::open(config)).await;
            assert!(
                matches!(opened, Ok(Err(_))),
                "a client with {what} was let in (or hung)"
            );
        }
        // And the site's own certificate, same address, gets in: the refusals were for the
        // credentials, not the network.
        let station = zenoh::open(site.impatient_config(OPERATOR, patience))
            .await
            .expect("the site's station is let in");
        station.close().await.expect("closed");
        drop(site);
    });
}

//! The site over its life, as the README's "Over the site's life" runs it: a machine's
//! certificate reissued and the machine back on the site with it, a station revoked and
//! refused once the cloud restarts with its new config, a robot added and its state reaching
//! the cloud, its node started as its systemd unit starts it.

use std::time::Duration;

use atmas_proto::bus;
use atmas_proto::keys::Topic;
use atmas_proto::msg::{NodeKind, RegistryRequest, RegistrySnapshot};

use crate::site::*;

const ROBOT_C: &str = "panda-3";
const EDGE_C: &str = "robot-panda-3";

/// Bytes no node sends.
fn marked(who: &str) -> Vec<u8> {
    format!("sent by the test as {who}").into_bytes()
}

#[test]
fn a_reissued_machine_connects_with_its_new_certificate() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start(CLOUD);
        site.start(EDGE_A);
        let recorder = site.session(RECORDER).await;
        let mut states = States::new(&recorder, &site.keys, ROBOT_A).await;
        states.until("panda-1's state", PATIENCE, |_| true).await;

        let cert = site.machine(EDGE_A).join("cert.pem");
        let old = std::fs::read(&cert).expect("its certificate");
        let said = site
            .deploy("reissue", &[EDGE_A])
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(said.contains(EDGE_A), "{said}");
        assert_ne!(std::fs::read(&cert).expect("its certificate"), old);
        let err = site
            .deploy("reissue", &["robot-panda-9"])
            .expect_err("unknown");
        assert!(
            err.contains("robot-panda-9") && err.contains(EDGE_A),
            "{err}"
        );

        // The node restarted, as the README says, presents the new certificate and is let
        // in: its states flow again, newer than any before.
        site.kill(EDGE_A);
        let last = states
            .until("panda-1's state", PATIENCE, |_| true)
            .await
            .seq;
        site.start(EDGE_A);
        let restarted = states
            .until("the restarted edge's state", PATIENCE, |s| s.seq < last)
            .await;
        assert!(restarted.seq < last, "a new process counts from the start");
        let check = site.deploy("check", &[]).unwrap_or_else(|e| panic!("{e}"));
        assert!(check.contains(EDGE_A) && check.contains("ok"), "{check}");
    });
}

#[test]
fn a_revoked_station_is_refused_once_the_cloud_restarts() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start(CLOUD);
        let k = site.keys.clone();
        let revoked = k.health(NodeKind::Operator, STATION_B);
        let kept = k.health(NodeKind::Operator, STATION);

        // Both stations publish their health, as their certificates allow; the recorder's
        // session hears it through the router.
        let both_heard = |tap: &mut Tap| {
            tap.saw(&revoked, &marked(OPERATOR_B)) && tap.saw(&kept, &marked(OPERATOR))
        };
        {
            let recorder = site.session(RECORDER).await;
            let mut tap = Tap::new(&recorder, &format!("atmas/{SITE}/**")).await;
            let (s1, s2) = (site.session(OPERATOR).await, site.session(OPERATOR_B).await);
            tokio::time::sleep(Duration::from_millis(300)).await;
            put(&s2, &revoked, marked(OPERATOR_B)).await;
            put(&s1, &kept, marked(OPERATOR)).await;
            eventually("both stations' health, before", || both_heard(&mut tap)).await;
            for s in [s1, s2, recorder] {
                s.close().await.expect("closed");
            }
        }

        let said = site
            .deploy("revoke", &[OPERATOR_B])
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(said.contains("cloud/zenoh.json5"), "{said}");
        // The cloud's directory is the one its node runs from: the new config is in place.
        site.kill(CLOUD);
        site.start(CLOUD);

        let recorder = site.session(RECORDER).await;
        let mut tap = Tap::new(&recorder, &format!("atmas/{SITE}/**")).await;
        let s1 = site.session(OPERATOR).await;
        // The revoked station's session may open (the handshake checks the CA alone), but
        // the router lets nothing of it through.
        let s2 = zenoh::open(site.impatient_config(OPERATOR_B, Duration::from_secs(5))).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        if let Ok(s2) = &s2 {
            put(s2, &revoked, marked(OPERATOR_B)).await;
        }
        put(&s1, &kept, marked(OPERATOR)).await;
        eventually("the kept station's health, after", || {
            tap.saw(&kept, &marked(OPERATOR))
        })
        .await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert!(
            !tap.saw(&revoked, &marked(OPERATOR_B)),
            "the revoked station's health crossed the router"
        );
        // Nor does it hear anything: a robot's state it may otherwise watch.
        if let Ok(s2) = &s2 {
            site.start(EDGE_B);
            let state_b = k.robot(ROBOT_B, Topic::State);
            let mut spied = Tap::new(s2, &state_b).await;
            let mut heard = Tap::new(&recorder, &state_b).await;
            eventually("panda-2's state flowing", || heard.count(&state_b) > 20).await;
            assert_eq!(
                spied.count(&state_b),
                0,
                "the revoked station hears panda-2"
            );
        }
        let err = site
            .deploy("add-station", &["s2=panda-2"])
            .expect_err("revoked");
        assert!(err.contains("revoked"), "{err}");
    });
}

#[test]
fn an_added_robot_started_as_its_unit_reaches_the_cloud() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        let cert_a = std::fs::read(site.machine(EDGE_A).join("cert.pem")).expect("a cert");
        let said = site
            .deploy("add-robot", &[ROBOT_C])
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(said.contains(&format!("{EDGE_C}/cert.pem")), "{said}");
        assert!(said.contains("cloud/zenoh.json5"), "{said}");
        assert_eq!(
            std::fs::read(site.machine(EDGE_A).join("cert.pem")).expect("a cert"),
            cert_a,
            "an existing machine's certificate is untouched"
        );
        site.add_host(EDGE_C);
        site.start(CLOUD);
        site.start_unit(EDGE_C);

        let recorder = site.session(RECORDER).await;
        let mut states = States::new(&recorder, &site.keys, ROBOT_C).await;
        let state = states.until("panda-3's state", PATIENCE, |_| true).await;
        assert_eq!(state.robot, ROBOT_C);
        // The cloud's node itself knows it: panda-3 is in its registry.
        let admin = site.session(ADMIN).await;
        let k = site.keys.clone();
        let mut registered = false;
        for _ in 0..50 {
            let snapshot: Result<RegistrySnapshot, _> = bus::query(
                &admin,
                &k.registry_service(),
                &RegistryRequest {},
                Duration::from_secs(2),
            )
            .await;
            if snapshot.is_ok_and(|s| s.get(ROBOT_C).is_some()) {
                registered = true;
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        assert!(registered, "panda-3 never reached the cloud's registry");
        assert!(site.running(EDGE_C));
    });
}

/// The README's "Deploying across machines", from its heading to the next.
fn readme_deployment() -> &'static str {
    let readme = include_str!("../../README.md");
    let start = readme
        .find("## Deploying across machines")
        .expect("the README deploys");
    let len = readme[start + 3..].find("\n## ").expect("a next section") + 3;
    &readme[start..start + len]
}

/// The section's shell lines, continuations joined, comments dropped.
fn readme_commands() -> Vec<String> {
    let mut lines = Vec::new();
    let mut pending = String::new();
    for line in readme_deployment().lines() {
        let line = line.split("  #").next().unwrap_or_default().trim();
        match line.strip_suffix('\\') {
            Some(part) => pending.push_str(part),
            None => {
                pending.push_str(line);
                lines.push(std::mem::take(&mut pending));
            }
        }
    }
    lines
}

/// Every `atmas deploy` command the README's deployment gives runs, in its order, as it is
/// written, on the site it makes; and the files its install steps name are those made.
/// Needs no network, so no root.
#[test]
fn the_readmes_deployment_commands_run_as_written() {
    let dir = tempfile::tempdir().expect("a directory");
    let mut ran = Vec::new();
    for line in readme_commands() {
        let Some(args) = line.strip_prefix("atmas deploy ") else {
            continue;
        };
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_atmas"))
            .arg("deploy")
            .args(args.split_whitespace())
            .current_dir(dir.path())
            .output()
            .expect("running atmas");
        assert!(
            out.status.success(),
            "{line}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        ran.push(
            args.split_whitespace()
                .next()
                .unwrap_or_default()
                .to_owned(),
        );
    }
    assert_eq!(
        ran,
        [
            "certs",
            "check",
            "reissue",
            "revoke",
            "add-robot",
            "add-station"
        ]
    );
    let site = dir.path().join("site");
    let spec = std::fs::read_to_string(site.join("site.toml")).expect("site.toml");
    assert!(spec.contains("revoked = [\"station-s1\"]"), "{spec}");
    // The install steps name files the site has, at their installed paths.
    let mut named = 0;
    for line in readme_commands() {
        let installed = line
            .split_whitespace()
            .filter_map(|w| w.strip_prefix(atmas_deploy::INSTALL_DIR))
            .filter(|rest| rest.contains('.'));
        for rest in installed {
            let path = site.join(rest.trim_start_matches('/'));
            assert!(path.is_file(), "{line}: {} is not made", path.display());
            named += 1;
        }
        if let Some(unit) = line.strip_prefix("systemctl enable --now ") {
            let machine = unit.trim().trim_start_matches("atmas-");
            let file = site.join(machine).join(format!("{unit}.service"));
            assert!(file.is_file(), "{line}: no {}", file.display());
            named += 1;
        }
    }
    assert!(
        named >= 4,
        "the install steps name the key, the unit and the config"
    );
}

//! A study trial end to end across the hosts, with the recorder's certificate recording it,
//! and the recording refused when a station plays it back onto the live site.

use std::process::Stdio;
use std::time::Duration;

use atmas_proto::bus::Subscription;
use atmas_proto::msg::Method;

use crate::site::*;

#[test]
fn a_va_trial_runs_across_the_hosts_and_the_recorder_records_it() {
    crate::exclusive(|| async {
        let mut site = Site::new();
        site.start_all();
        let watcher = site.session(RECORDER).await;
        let mut trials = Subscription::declare(&watcher, site.keys.every_trial_port(), 64)
            .await
            .expect("a trial subscription");
        let recording = site.dir.path().join("site.mcap");
        let recorder = site
            .host(RECORDER)
            .command(env!("CARGO_BIN_EXE_atmas"))
            .args(["record", "--seconds", "90", "--config"])
            .arg(site.machine(RECORDER).join("atmas.toml"))
            .arg("--out")
            .arg(&recording)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting atmas record");
        let started = std::time::Instant::now();
        let trial = loop {
            let next = tokio::time::timeout(Duration::from_secs(120), trials.recv())
                .await
                .expect("a trial result within 120 s")
                .expect("the subscription lasts");
            eprintln!("trial: {:?}", next.msg);
            if next.msg.method == Method::Va {
                break next.msg;
            }
        };
        let took = started.elapsed();
        assert_eq!(trial.operator, STATION);
        assert_eq!(trial.robot, ROBOT_A);
        assert!(trial.success, "the VA trial failed: {trial:?}");
        assert!(trial.autonomous, "the robot picked on its own: {trial:?}");
        // SIGINT: the recorder finishes its file and prints its totals.
        let pid = recorder.id().to_string();
        std::process::Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .expect("kill -INT");
        let out = recorder.wait_with_output().expect("the recorder ends");
        let text = String::from_utf8_lossy(&out.stdout);
        let done = text
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find_map(|v| v.get("done").cloned())
            .unwrap_or_else(|| panic!("no totals from the recorder: {text}"));
        for what in ["state", "camera", "intent", "plan", "scene", "trial"] {
            assert!(
                done[what].as_u64().unwrap_or(0) > 0,
                "the recorder's certificate recorded no {what}: {done}"
            );
        }
        assert_eq!(done["dropped"].as_u64(), Some(0), "{done}");
        // Played back from a station onto the live site it recorded: the registry, which the
        // station may ask, names the live robots, so nothing is played.
        let played = site
            .host(OPERATOR)
            .command(env!("CARGO_BIN_EXE_atmas"))
            .arg("play")
            .arg(&recording)
            .arg("--config")
            .arg(site.machine(OPERATOR).join("atmas.toml"))
            .output()
            .expect("atmas play");
        let said = String::from_utf8_lossy(&played.stderr);
        assert!(!played.status.success(), "played onto a live site: {said}");
        assert!(
            said.contains("live robot(s)") && said.contains(ROBOT_A) && said.contains("--force"),
            "{said}"
        );
        crate::report(
            "va_trial",
            serde_json::json!({ "first_va_trial_s": took.as_secs_f64(), "recorded": done }),
        );
    });
}

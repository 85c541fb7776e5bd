//! The `atmas edge`, `atmas cloud` and `atmas operator` binaries as separate processes.

use std::path::Path;
use std::time::Duration;

use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::Keys;
use atmas_proto::msg::NodeKind;

use crate::harness::*;

/// Starts node `name` with `config` written into `dir`, its log beside it.
fn node(name: &str, dir: &Path, config: &str) -> Process {
    let config_path = dir.join(format!("{name}.toml"));
    std::fs::write(&config_path, config).expect("write config");
    let config_path = config_path.display().to_string();
    let log = dir.join(format!("{name}.log"));
    start(&[name, "--config", &config_path], "info,zenoh=warn", log)
}

fn config(site: &str, listen: u16, connect: &[u16], node_table: &str) -> String {
    let connect: Vec<String> = connect
        .iter()
        .map(|&p| format!("{:?}", endpoint(p)))
        .collect();
    let mut text = format!(
        "[zenoh]\nlisten = [{:?}]\nconnect = [{}]\n\n[{node_table}]\nsite = {site:?}\nhealth_period_s = 0.2\n",
        endpoint(listen),
        connect.join(", ")
    );
    if node_table == "operator" {
        // Tests run side by side: each console on a port of its own.
        text += "[operator.console]\nlisten = \"127.0.0.1:0\"\n";
    }
    text
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn separate_processes_find_each_other_and_stop_on_sigint() {
    let site = unique_site("procs");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let [pc, pe, po] = [free_port(), free_port(), free_port()];

    // Started in the order that makes finding each other hardest: nobody is listening yet
    // when the operator and the edge first try to connect.
    let mut operator = node("operator", dir, &config(&site, po, &[pc, pe], "operator"));
    let mut edge = node("edge", dir, &config(&site, pe, &[pc, po], "edge"));
    let cloud_config =
        config(&site, pc, &[pe, po], "cloud") + &format!("store = {:?}\n", dir.join("cloud.redb"));
    let mut cloud = node("cloud", dir, &cloud_config);

    let observer = bus::open(&ZenohSettings::peer(
        vec![],
        [pc, pe, po].iter().map(|&p| endpoint(p)).collect(),
    ))
    .await
    .expect("observer session");
    let mut health = HealthWatch::new(&observer, &keys).await;

    eventually(
        "the cloud process to register the edge process's robot",
        || async {
            registry(&observer, &keys)
                .await?
                .get("panda-1")
                .filter(|e| e.states > 0)
                .map(|_| ())
        },
    )
    .await;
    health
        .until(
            NodeKind::Edge,
            "panda-1",
            "teleop from the operator process",
            |h| h.counter("teleop.accepted") > 0,
        )
        .await;
    health
        .until(
            NodeKind::Operator,
            "operator-1",
            "states from the edge process",
            |h| h.counter("robots.known") == 1 && h.counter("state.received") > 0,
        )
        .await;
    bus::close(&observer, Duration::from_secs(1)).await;

    for node in [&mut operator, &mut edge, &mut cloud] {
        let took = node.interrupt(Duration::from_secs(10));
        assert!(
            took < Duration::from_secs(2),
            "{} took {took:?} to stop on SIGINT",
            node.name()
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_cloud_keeps_every_acknowledged_demonstration() {
    use atmas_proto::msg::{
        DemoReceipt, DemoSet, Demonstration, ExportRequest, LibraryRequest, MotionLibrary,
        TimedPoint,
    };

    let site = unique_site("kill");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let port = free_port();
    let cloud_config = config(&site, port, &[], "cloud")
        + &format!(
            "store = {:?}\nseed_demos_per_goal = 2\nlearn_delay_ms = 0\n",
            dir.join("cloud.redb")
        );
    let mut cloud = node("cloud", dir, &cloud_config);
    let observer = bus::open(&ZenohSettings::peer(vec![], vec![endpoint(port)]))
        .await
        .expect("observer session");
    let ask_library = || async {
        bus::query::<_, MotionLibrary>(
            &observer,
            &keys.library_service("pick"),
            &LibraryRequest::default(),
            Duration::from_secs(1),
        )
        .await
        .ok()
    };
    eventually("the cloud process's library", ask_library).await;

    let demo = |i: usize| Demonstration {
        id: format!("acked-{i}"),
        goal: 2,
        operator: "tester".into(),
        samples: (0..50)
            .map(|k| TimedPoint {
                t: k as f64 * 0.04,
                p: [0.3 + 0.0065 * k as f64, 0.0, 0.45 - 0.001 * k as f64],
            })
            .collect(),
    };
    for i in 0..5 {
        let receipt: DemoReceipt = bus::query(
            &observer,
            &keys.demos_service("pick", "tester"),
            &demo(i),
            Duration::from_secs(10),
        )
        .await
        .expect("acknowledged");
        assert_eq!(receipt.id, format!("acked-{i}"));
    }
    let learned = eventually("a version learned from the new demonstrations", || async {
        ask_library()
            .await
            .filter(|l| l.demos.iter().any(|d| d == "acked-4"))
    })
    .await;

    // No shutdown: the process dies where it stands.
    cloud.kill();
    let _cloud = node("cloud", dir, &cloud_config);
    let after = eventually("the restarted cloud process's library", ask_library).await;
    assert_eq!(after.version, learned.version);
    let set: DemoSet = bus::query(
        &observer,
        &keys.export_service("pick"),
        &ExportRequest {},
        PATIENCE,
    )
    .await
    .expect("export");
    for i in 0..5 {
        assert!(
            set.demos.iter().any(|d| d.id == format!("acked-{i}")),
            "acked-{i} lost"
        );
    }
    bus::close(&observer, Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_edge_process_holds_instead_of_jumping() {
    use atmas_proto::bus::Subscription;
    use atmas_proto::keys::port;
    use atmas_proto::msg::{ControlMode, HoldReason, RobotState};

    let site = unique_site("stall");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let edge = node("edge", tmp.path(), &config(&site, port, &[], "edge"));
    let observer = bus::open(&ZenohSettings::peer(vec![], vec![endpoint(port)]))
        .await
        .expect("observer session");
    let mut states = Subscription::declare(&observer, keys.port("panda-1", port::STATE), 8192)
        .await
        .expect("subscribe");
    let station = crate::station::Station::start(&observer, &keys, "panda-1", "station-1").await;
    // The hand moves on throughout, so the servo has somewhere to go every tick.
    let drive = station.hold([0.15, 0.0, 0.0], 1.5);
    let stall = async {
        tokio::time::sleep(Duration::from_millis(700)).await;
        edge.signal(Signal::Stop);
        std::thread::sleep(Duration::from_millis(150));
        edge.signal(Signal::Continue);
    };
    let watch = async {
        let mut seen: Vec<RobotState> = Vec::new();
        let _ = tokio::time::timeout(Duration::from_millis(2500), async {
            while let Some(d) = states.recv().await {
                seen.push(d.msg);
            }
        })
        .await;
        seen
    };
    let ((), (), seen) = tokio::join!(drive, stall, watch);
    let stalled = seen
        .windows(2)
        .find(|w| w[1].stamp_ns - w[0].stamp_ns > 100_000_000)
        .expect("a gap of over 100 ms in the state stream");
    let after = &stalled[1];
    assert!(
        matches!(
            after.mode,
            ControlMode::Hold(HoldReason::Overrun | HoldReason::Watchdog)
        ),
        "the first tick after the stall holds: {:?}",
        after.mode
    );
    let jump = after
        .joints
        .iter()
        .zip(&stalled[0].joints)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(jump < 0.01, "the arm jumped {jump} rad across the stall");
    assert!(
        seen.iter()
            .any(|s| s.mode == ControlMode::Teleop && s.stamp_ns > after.stamp_ns),
        "teleop goes on after the stall"
    );
    drop(station);
    bus::close(&observer, Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_edge_whose_standard_error_nobody_reads_goes_on_publishing() {
    use std::process::{Command, Stdio};

    use atmas_proto::bus::Subscription;
    use atmas_proto::keys::port;
    use atmas_proto::msg::{AutonomyAction, RobotState};

    let site = unique_site("pipe");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let path = tmp.path().join("edge.toml");
    std::fs::write(&path, config(&site, port, &[], "edge")).expect("write config");
    // Standard error is a pipe held open and never read: 64 KiB in, every write blocks.
    let mut edge = Command::new(env!("CARGO_BIN_EXE_atmas"))
        .args(["edge", "--config"])
        .arg(&path)
        .env("RUST_LOG", "info,zenoh=warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("atmas edge starts");
    let _unread = edge.stderr.take();
    let observer = bus::open(&ZenohSettings::peer(vec![], vec![endpoint(port)]))
        .await
        .expect("observer session");
    let mut health = HealthWatch::new(&observer, &keys).await;
    let mut states = Subscription::declare(&observer, keys.port("panda-1", port::STATE), 8192)
        .await
        .expect("subscribe");
    tokio::time::timeout(PATIENCE, states.recv())
        .await
        .expect("the edge's first state");
    // Each request the edge takes is a line of its log (about 150 bytes): 1,500 are three
    // times what the pipe holds.
    let station = crate::station::Station::start(&observer, &keys, "panda-1", "station-1").await;
    for _ in 0..2_000 {
        station.request(AutonomyAction::Revoke).await;
        // One a tick or so: the edge's queue for them is bounded, and a flood is dropped.
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // Most of them: a queue the loop found full drops a request now and then, counted.
    health
        .until(
            NodeKind::Edge,
            "panda-1",
            "1,500 of the requests taken",
            |h| h.counter("autonomy.accepted") >= 1_500,
        )
        .await;
    // Its states still go out, at its rate, with the pipe full.
    while states.try_recv().is_some() {}
    let window = Duration::from_secs(1);
    let mut fresh: Vec<RobotState> = Vec::new();
    let _ = tokio::time::timeout(window, async {
        while let Some(s) = states.recv().await {
            fresh.push(s.msg);
        }
    })
    .await;
    assert!(
        fresh.len() > 100,
        "{} states in the second after the pipe filled",
        fresh.len()
    );
    drop(station);
    let _ = edge.kill();
    let _ = edge.wait();
    bus::close(&observer, Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn atmas_stop_and_atmas_clear_work_from_a_stations_config() {
    use atmas_proto::bus::Subscription;
    use atmas_proto::keys::port;
    use atmas_proto::msg::RobotState;

    let site = unique_site("stop-cli");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let _edge = node("edge", tmp.path(), &config(&site, port, &[], "edge"));
    let observer = bus::open(&ZenohSettings::peer(vec![], vec![endpoint(port)]))
        .await
        .expect("observer session");
    let mut states: Subscription<RobotState> =
        Subscription::declare(&observer, keys.port("panda-1", port::STATE), 64)
            .await
            .expect("subscribe");
    tokio::time::timeout(PATIENCE, states.recv())
        .await
        .expect("the edge's first state");
    // A second person's station: its Zenoh reaches the site, its [operator] names it.
    let station = tmp.path().join("station.toml");
    std::fs::write(
        &station,
        format!(
            "[zenoh]\nconnect = [{:?}]\n\n[operator]\nsite = {site:?}\nid = \"cell-2\"\n",
            endpoint(port)
        ),
    )
    .expect("write config");
    let station = station.display().to_string();
    let run = |args: Vec<String>, succeeds: bool| {
        tokio::task::spawn_blocking(move || {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            if succeeds { ok(&args) } else { failing(&args) }
        })
    };
    let stopped = run(
        vec!["stop".into(), "--config".into(), station.clone()],
        true,
    )
    .await
    .expect("ran");
    let id = stopped
        .trim()
        .strip_prefix("stopped: stop ")
        .unwrap_or_else(|| panic!("{stopped}"))
        .to_owned();
    let clear = |id: &str| {
        vec![
            "clear".into(),
            "--config".into(),
            station.clone(),
            "--stop".into(),
            id.to_owned(),
        ]
    };
    let cleared = run(clear(&id), true).await.expect("ran");
    assert_eq!(cleared.trim(), format!("cleared: stop {id}"));
    // The same stop again: it holds nothing now.
    let again = run(clear(&id), false).await.expect("ran");
    assert!(again.contains("stale_clear"), "{again}");
    bus::close(&observer, Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros2_edge_whose_control_thread_hangs_has_its_arm_stopped_held_and_gone_from_the_site() {
    use atmas_edge::EdgeConfig;
    use atmas_proto::bus::Subscription;
    use atmas_proto::keys::{Topic, port};
    use atmas_proto::msg::ControlMode;
    use atmas_ros2::fake::{Controller, FakeRobot};
    use atmas_testkit::FrozenThread;
    use zenoh::sample::SampleKind;

    let site = unique_site("hung-loop");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let ros = crate::ros2::RosMachine::start().await;
    let topic = "/forward_position_controller/commands";
    let ready = crate::ros2::ready_joints(&EdgeConfig::default());
    let arm = FakeRobot::panda(ready, Controller::Position(topic.into()))
        .start(&ros.node)
        .await
        .expect("the fake robot");
    let port = free_port();
    let mut text = config(&site, port, &[], "edge");
    text += &format!(
        "estop_latch = {:?}\n\n[edge.ros2]\nconnect = {:?}\n\n[edge.driver]\nkind = \"ros2\"\narm = \"panda\"\nstale_after_ms = 250\n\n[edge.driver.command]\ncontroller = \"position\"\ntopic = {topic:?}\n",
        tmp.path().join("estop").display().to_string(),
        ros.machine.client().connect,
    );
    let edge = node("edge", tmp.path(), &text);
    let observer = bus::open(&ZenohSettings::peer(vec![], vec![endpoint(port)]))
        .await
        .expect("observer session");
    let mut states = Subscription::declare(&observer, keys.port("panda-1", port::STATE), 8192)
        .await
        .expect("subscribe");
    let presence = observer
        .liveliness()
        .declare_subscriber(keys.robot("panda-1", Topic::Alive))
        .history(true)
        .await
        .expect("a liveliness subscriber");
    let present = |kind: SampleKind, what: &'static str| {
        let presence = &presence;
        async move {
            tokio::time::timeout(PATIENCE, async {
                while let Ok(s) = presence.recv_async().await {
                    if s.kind() == kind {
                        return;
                    }
                }
            })
            .await
            .unwrap_or_else(|_| panic!("timed out waiting for the robot's presence {what}"));
        }
    };
    present(SampleKind::Put, "declared").await;
    let station = crate::station::Station::start(&observer, &keys, "panda-1", "station-1").await;
    station.hand([0.0, 0.0, 0.0], true);
    until_mode(&mut states, ControlMode::Teleop).await;
    station.hand([0.3, 0.0, 0.0], true);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let fastest = |v: Vec<f64>| v.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let furthest = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    assert!(fastest(arm.velocities()) > 0.1, "the arm moves fast");

    // The loop's thread hangs, the rest of the process running on.
    let frozen = FrozenThread::freeze(edge.id(), "edge-control").expect("the loop thread stopped");
    // The driver's command thread brings the arm to rest and keeps commanding it there.
    eventually("the arm at rest", || async {
        (fastest(arm.velocities()) < 0.01).then_some(())
    })
    .await;
    let rest = arm.joints();
    let before = arm.commands();
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(arm.commands() - before > 50, "the stop pose is commanded");
    assert!(furthest(&arm.joints(), &rest) < 1e-3, "held still");
    // With no loop, the robot is not there for the site.
    present(SampleKind::Delete, "withdrawn").await;
    assert!(
        arm.velocities().iter().all(|v| v.abs() < 0.01),
        "still at rest"
    );

    // The loop runs again: the robot is back, and the arm follows the held clutch only once it
    // is pressed anew.
    drop(frozen);
    present(SampleKind::Put, "declared again").await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        furthest(&arm.joints(), &rest) < 1e-3,
        "the old press moved the arm"
    );
    station.hand([0.3, 0.0, 0.0], false);
    tokio::time::sleep(Duration::from_millis(100)).await;
    station.hand([0.3, 0.0, 0.0], true);
    until_mode(&mut states, ControlMode::Teleop).await;
    drop(station);
    drop(edge);
    drop(arm);
    bus::close(&observer, Duration::from_secs(1)).await;
    ros.stop().await;
}

/// The first state in `states` in `mode`.
async fn until_mode(
    states: &mut atmas_proto::bus::Subscription<atmas_proto::msg::RobotState>,
    mode: atmas_proto::msg::ControlMode,
) -> atmas_proto::msg::RobotState {
    tokio::time::timeout(PATIENCE, async {
        loop {
            let s = states.recv().await.expect("state stream").msg;
            if s.mode == mode {
                return s;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting for {mode:?}"))
}

//! `atmas up --headless` and `atmas snapshot` as a user runs them.

use std::io::Read;
use std::time::{Duration, Instant};

use atmas_operator::InputConfig;
use atmas_proto::msg::Method;

use crate::harness::*;

/// A config file for one site of its own, on a loopback port of its own.
fn config_file(dir: &std::path::Path, site: &str, zenoh: &str) -> std::path::PathBuf {
    let path = dir.join("atmas.toml");
    let store = dir.join("cloud.redb");
    std::fs::write(
        &path,
        format!(
            "[zenoh]\n{zenoh}\n[edge]\nsite = {site:?}\n[cloud]\nsite = {site:?}\nstore = {store:?}\n[operator]\nsite = {site:?}\n"
        ),
    )
    .expect("write the config");
    path
}

/// Starts `atmas up` with `args` and `config`, its log beside the config.
fn start_up(args: &[&str], config: &std::path::Path) -> Process {
    let config_arg = config.display().to_string();
    let args: Vec<&str> = ["up"]
        .into_iter()
        .chain(args.iter().copied())
        .chain(["--config", &config_arg])
        .collect();
    start(&args, "warn", config.with_file_name("up.log"))
}

/// Runs `atmas up --headless --method va --trials 2 --seed 5` with `config` and returns its
/// trials, each checked for the fields a study reads.
fn va_trials(config: &std::path::Path) -> Vec<serde_json::Value> {
    let mut child = start_up(
        &[
            "--headless",
            "--method",
            "va",
            "--trials",
            "2",
            "--seed",
            "5",
        ],
        config,
    );
    let status = child.wait(Duration::from_secs(240), "finish its trials");
    let out = child.stdout();
    assert!(status.success(), "exit {status}: {out}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 2, "{out}");
    for (i, line) in lines.iter().enumerate() {
        assert_eq!(line["trial"], i + 1);
        assert_eq!(line["method"], "va");
        assert!(line["success"].as_bool().expect("success"), "{line}");
        for field in [
            "target_name",
            "duration_s",
            "collisions",
            "predicted_at_half",
        ] {
            assert!(line.get(field).is_some(), "{field} in {line}");
        }
    }
    lines
}

#[test]
fn up_headless_runs_va_trials_alike_on_the_simulator_and_on_a_ros2_control_arm() {
    let site = unique_site("up");
    let dir = tempfile::tempdir().expect("temp dir");
    let zenoh = format!("listen = [{:?}]", endpoint(free_port()));
    let simulated = va_trials(&config_file(dir.path(), &site, &zenoh));

    // The same trials on the fake ros2_control robot, run as a new user runs it: its router
    // and the robot as processes of their own, the edge told to drive it.
    let ros = tempfile::tempdir().expect("temp dir");
    let router = endpoint(free_port());
    let _router = start(
        &["ros2", "router", "--listen", &router],
        "warn",
        ros.path().join("router.log"),
    );
    let _robot = start(
        &["ros2", "fake-robot", "--connect", &router],
        "warn",
        ros.path().join("robot.log"),
    );
    let site = unique_site("up-ros2");
    let zenoh = format!("listen = [{:?}]", endpoint(free_port()));
    let config = config_file(ros.path(), &site, &zenoh);
    let mut text = std::fs::read_to_string(&config).expect("the config");
    text = text.replace(
        "[edge]\n",
        &format!(
            "[edge]\nestop_latch = {:?}\n",
            ros.path().join("estop").display().to_string()
        ),
    );
    text += &format!(
        "[edge.ros2]\nconnect = [{router:?}]\n[edge.driver]\nkind = \"ros2\"\n[edge.driver.command]\ncontroller = \"position\"\ntopic = \"/forward_position_controller/commands\"\n"
    );
    std::fs::write(&config, text).expect("write the config");
    let on_ros2 = va_trials(&config);
    for (sim, ros2) in simulated.iter().zip(&on_ros2) {
        assert_eq!(sim["target"], ros2["target"], "the same schedule");
        let (s, r) = (
            sim["duration_s"].as_f64().expect("a duration"),
            ros2["duration_s"].as_f64().expect("a duration"),
        );
        // An arm with inertia and lag takes a little longer, not a retry or a time-out more.
        assert!(r <= 1.5 * s, "{r} s on the ROS 2 arm, {s} s simulated");
        assert_eq!(ros2["autonomous"], true, "{ros2}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn snapshot_writes_both_eyes_with_the_markers() {
    let site = unique_site("snapshot");
    let dir = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let sessions = {
        let settings = atmas_proto::bus::ZenohSettings::peer(vec![endpoint(port)], vec![]);
        atmas_proto::bus::open(&settings).await.expect("session")
    };
    let (mut edge, cloud, mut operator) = configs(&site, dir.path());
    edge.camera.enabled = true;
    operator.console.enabled = false;
    operator.input = InputConfig::Participant(atmas_operator::StudyConfig {
        methods: vec![Method::Va],
        ..atmas_operator::StudyConfig::default()
    });
    let cloud = spawn(&sessions, |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&sessions, |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&sessions, |s, stop| atmas_operator::run(s, operator, stop));
    let config = config_file(
        dir.path(),
        &site,
        &format!("connect = [{:?}]", endpoint(port)),
    );
    let png = dir.path().join("view.png");
    let args = [
        "snapshot".to_owned(),
        "--out".into(),
        png.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--wait".into(),
        "30".into(),
    ];
    let printed = tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&args)
    })
    .await
    .expect("snapshot ran");
    assert!(printed.contains("with markers"), "{printed}");
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png).expect("the PNG was written"),
    ));
    let reader = decoder.read_info().expect("a PNG");
    let info = reader.info();
    assert_eq!(
        (info.width, info.height),
        (1280, 480),
        "both eyes side by side"
    );
    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
    atmas_proto::bus::close(&sessions, Duration::from_secs(1)).await;
}

#[test]
fn up_serves_the_console_and_stops_cleanly_on_ctrl_c() {
    let site = unique_site("up-console");
    let dir = tempfile::tempdir().expect("temp dir");
    let zenoh = format!("listen = [{:?}]", endpoint(free_port()));
    let config = config_file(dir.path(), &site, &zenoh);
    let console = free_port();
    let text = std::fs::read_to_string(&config).expect("config")
        + &format!("[operator.console]\nlisten = \"127.0.0.1:{console}\"\n");
    std::fs::write(&config, text).expect("config");
    let mut child = start_up(&[], &config);
    // Printed as Jupyter does, with the station's token, on standard output.
    let prefix = format!("console: http://127.0.0.1:{console}/?token=");
    let deadline = Instant::now() + PATIENCE;
    let token = loop {
        let out = child.stdout();
        if let Some(token) = out
            .lines()
            .find_map(|l| l.strip_prefix(&prefix))
            .and_then(|rest| rest.split_whitespace().next())
        {
            break token.to_owned();
        }
        assert!(
            Instant::now() < deadline,
            "the console's address is printed with its token: {out}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(token.len(), 64, "{token}");
    assert!(token.chars().all(|c| c.is_ascii_hexdigit()), "{token}");
    let ask = |request: String| {
        std::net::TcpStream::connect(("127.0.0.1", console)).and_then(|mut s| {
            use std::io::Write;
            s.write_all(request.as_bytes())?;
            let mut body = String::new();
            s.read_to_string(&mut body)?;
            Ok(body)
        })
    };
    let get = |path: &str, extra: &str| {
        format!(
            "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{console}\r\n{extra}Connection: close\r\n\r\n"
        )
    };
    // The printed address starts a session, whose cookie then opens the page.
    let deadline = Instant::now() + PATIENCE;
    let session = loop {
        let got = ask(get(&format!("/?token={token}"), ""));
        let cookie = got.as_ref().ok().and_then(|head| {
            head.lines()
                .find(|l| l.to_ascii_lowercase().starts_with("set-cookie: "))
                .and_then(|l| l["set-cookie: ".len()..].split(';').next())
                .map(str::to_owned)
        });
        match cookie {
            Some(cookie) => break cookie,
            None if Instant::now() > deadline => panic!("the console never answered: {got:?}"),
            None => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    let page = ask(get("/", &format!("Cookie: {session}\r\n"))).expect("the page");
    assert!(page.contains("ATMAS operator console"), "{page}");
    let tokenless = ask(get("/", "")).expect("an answer");
    assert!(tokenless.starts_with("HTTP/1.1 401"), "{tokenless}");
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    // A name the console does not have is refused, though it reached the console's address.
    let mut refused = String::new();
    std::net::TcpStream::connect(("127.0.0.1", console))
        .and_then(|mut s| {
            use std::io::Write;
            s.write_all(b"GET / HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n")?;
            s.read_to_string(&mut refused)
        })
        .expect("an answer");
    assert!(refused.starts_with("HTTP/1.1 403"), "{refused}");
    child.interrupt(PATIENCE);
    // Said once, on standard output: the log has no token.
    assert!(!child.log().contains(&token), "the token is in the log");
}

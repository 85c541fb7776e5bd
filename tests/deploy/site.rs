//! A whole site on namespaced hosts: certificates and configs from `atmas deploy certs`, the
//! real `atmas` binaries started with them, and sessions that act as any of its machines.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{ControlMode, Demonstration, RobotState, TimedPoint};
use zenoh::Session;

use crate::net::{Host, Net};

pub(crate) const SITE: &str = "store-17";
pub(crate) const ROBOT_A: &str = "panda-1";
pub(crate) const ROBOT_B: &str = "panda-2";
/// The station the site runs: it drives panda-1.
pub(crate) const STATION: &str = "s1";
/// A second station's certificate, driving panda-2, that no process uses: the tests act as
/// it to send panda-2 commands another robot must not hear.
pub(crate) const STATION_B: &str = "s2";

/// The robot machine of panda-1 when it drives a real arm: its router (`atmas ros2 router`,
/// in rmw_zenohd's place) and the fake ros2_control robot.
pub(crate) const ROBOT_PC_A: &str = "ros2-panda-1";

/// The machines a site can run, by their directory from `atmas deploy certs`.
pub(crate) const CLOUD: &str = "cloud";
pub(crate) const EDGE_A: &str = "robot-panda-1";
pub(crate) const EDGE_B: &str = "robot-panda-2";
pub(crate) const OPERATOR: &str = "station-s1";
pub(crate) const OPERATOR_B: &str = "station-s2";
pub(crate) const ADMIN: &str = "admin";
pub(crate) const RECORDER: &str = "recorder";

/// Patience for anything that crosses the site.
pub(crate) const PATIENCE: Duration = Duration::from_secs(30);

/// A running site. Its processes are killed, then its network deleted, on drop.
#[derive(Debug)]
pub(crate) struct Site {
    procs: HashMap<&'static str, Child>,
    pub(crate) keys: Keys,
    pub(crate) dir: tempfile::TempDir,
    hosts: HashMap<&'static str, Host>,
    net: Net,
}

impl Site {
    /// Makes the site's certificates and configs and its hosts (cloud, two robots, one
    /// station), and starts nothing.
    pub(crate) fn new() -> Self {
        Self::made(false)
    }

    /// The site with panda-1 driving a real arm through ROS 2 on a machine of its own
    /// ([`ROBOT_PC_A`]), as `atmas deploy certs --driver ros2 --ros2-connect` makes it.
    pub(crate) fn with_ros2_arm() -> Self {
        Self::made(true)
    }

    fn made(ros2: bool) -> Self {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let mut net = Net::new();
        let mut hosts = HashMap::new();
        let mut machines = vec![CLOUD, EDGE_A, EDGE_B, OPERATOR, RECORDER];
        if ros2 {
            machines.push(ROBOT_PC_A);
        }
        for machine in machines {
            hosts.insert(machine, net.host(machine));
        }
        let cloud_ip = hosts[CLOUD].ip.to_string();
        let ros2_args = match hosts.get(ROBOT_PC_A) {
            Some(pc) => vec![
                "--driver".to_owned(),
                "ros2".to_owned(),
                "--ros2-connect".to_owned(),
                format!("{ROBOT_A}=quic/{}:7447", pc.ip),
            ],
            None => Vec::new(),
        };
        let out = dir.path().join("site");
        let state = dir.path().join("state");
        std::fs::create_dir_all(&state).expect("a state directory");
        std::fs::create_dir_all(dir.path().join("logs")).expect("a log directory");
        let made = std::process::Command::new(env!("CARGO_BIN_EXE_atmas"))
            .args(["deploy", "certs", "--site", SITE])
            .args(["--robots", &format!("{ROBOT_A},{ROBOT_B}")])
            .args([
                "--stations",
                &format!("{STATION}={ROBOT_A},{STATION_B}={ROBOT_B}"),
            ])
            .args(["--cloud-address", &cloud_ip])
            .arg("--state-dir")
            .arg(&state)
            .args(&ros2_args)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("running atmas deploy certs");
        assert!(
            made.status.success(),
            "atmas deploy certs: {}",
            String::from_utf8_lossy(&made.stderr)
        );
        let site = Self {
            procs: HashMap::new(),
            keys: Keys::new(SITE).expect("a valid site"),
            dir,
            hosts,
            net,
        };
        site.station_runs_the_participant();
        site
    }

    /// The station as a study runs it: the simulated participant doing VA trials, in place of
    /// the person at the console the generated config expects, and no console to serve.
    fn station_runs_the_participant(&self) {
        let path = self.config(OPERATOR);
        let text = std::fs::read_to_string(&path).expect("the station's config");
        let mut config: toml::Table = text.parse().expect("the station's config parses");
        let operator = config
            .get_mut("operator")
            .and_then(|o| o.as_table_mut())
            .expect("an [operator] table");
        let input: toml::Table = toml::from_str(
            "kind = \"participant\"\nmethods = [\"va\"]\nseed = 3\ntime_limit_s = 40.0\n",
        )
        .expect("a participant");
        operator.insert("input".into(), input.into());
        let console: toml::Table = toml::from_str("enabled = false\n").expect("a console");
        operator.insert("console".into(), console.into());
        std::fs::write(&path, toml::to_string(&config).expect("serialises"))
            .expect("writing the station's config");
    }

    /// A machine's directory.
    pub(crate) fn machine(&self, machine: &str) -> PathBuf {
        self.dir.path().join("site").join(machine)
    }

    fn config(&self, machine: &str) -> PathBuf {
        self.machine(machine).join("atmas.toml")
    }

    pub(crate) fn host(&self, machine: &str) -> &Host {
        &self.hosts[machine]
    }

    pub(crate) fn net(&self) -> &Net {
        &self.net
    }

    pub(crate) fn log_path(&self, machine: &str) -> PathBuf {
        self.dir.path().join("logs").join(format!("{machine}.log"))
    }

    /// What a machine's processes wrote, across restarts.
    pub(crate) fn log(&self, machine: &str) -> String {
        std::fs::read_to_string(self.log_path(machine)).unwrap_or_default()
    }

    /// Starts `machine`'s node on its host, with its generated config; on the robot's
    /// machine, its router from the generated config (in its directory, as the README says)
    /// and the fake robot, as a ROS node.
    pub(crate) fn start(&mut self, machine: &'static str) {
        if machine == ROBOT_PC_A {
            let router = self.atmas(
                machine,
                &["ros2", "router", "--config", "router.json5"],
                None,
            );
            self.procs.insert("robot-pc router", router);
            crate::ros2::wait_for_router(&self.log_path(machine));
            let out = self.dir.path().join("logs").join("fake-robot.jsonl");
            let robot = self.atmas(machine, &["ros2", "fake-robot"], Some(&out));
            self.procs.insert("robot-pc fake robot", robot);
            return;
        }
        let node = match machine {
            CLOUD => "cloud",
            EDGE_A | EDGE_B => "edge",
            OPERATOR => "operator",
            other => panic!("{other} runs no node"),
        };
        let config = self.config(machine).display().to_string();
        let child = self.atmas(machine, &[node, "--config", &config], None);
        self.procs.insert(machine, child);
    }

    /// Adds a machine to the network, for one the site grows by.
    pub(crate) fn add_host(&mut self, machine: &'static str) {
        let host = self.net.host(machine);
        self.hosts.insert(machine, host);
    }

    /// Runs `atmas deploy <verb> --site-dir <the site> <args>` as the README gives it, and
    /// returns what it printed, or what it said when it failed.
    pub(crate) fn deploy(&self, verb: &str, args: &[&str]) -> Result<String, String> {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_atmas"))
            .args(["deploy", verb, "--site-dir"])
            .arg(self.dir.path().join("site"))
            .args(args)
            .output()
            .expect("running atmas deploy");
        let said = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        if out.status.success() {
            Ok(said(&out.stdout))
        } else {
            Err(format!("{}{}", said(&out.stdout), said(&out.stderr)))
        }
    }

    /// Starts `machine`'s node as its systemd unit does: its `ExecStart`, with the installed
    /// binary this build's and the installed directory the site's.
    pub(crate) fn start_unit(&mut self, machine: &'static str) {
        let unit = self
            .machine(machine)
            .join(format!("atmas-{machine}.service"));
        let text = std::fs::read_to_string(&unit).expect("the machine's unit");
        let exec = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart="))
            .expect("an ExecStart");
        let mut words = exec.split_whitespace();
        assert_eq!(words.next(), Some(atmas_deploy::INSTALLED_BINARY), "{exec}");
        let site = self.dir.path().join("site").display().to_string();
        let args: Vec<String> = words
            .map(|w| w.replacen(atmas_deploy::INSTALL_DIR, &site, 1))
            .collect();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let child = self.atmas(machine, &args, None);
        self.procs.insert(machine, child);
    }

    /// Where the fake robot on the robot's machine prints what reaches it.
    pub(crate) fn fake_robot_out(&self) -> PathBuf {
        self.dir.path().join("logs").join("fake-robot.jsonl")
    }

    /// `atmas args` on `machine`'s host in its directory, logging to its log (stdout to `out`
    /// when given).
    fn atmas(&self, machine: &str, args: &[&str], out: Option<&std::path::Path>) -> Child {
        let log = self.log_file(machine);
        let stdout = match out {
            Some(path) => File::create(path).expect("an output file"),
            None => log.try_clone().expect("a log handle"),
        };
        self.hosts[machine]
            .command(env!("CARGO_BIN_EXE_atmas"))
            .args(args)
            .current_dir(self.machine(machine))
            .env(
                "RUST_LOG",
                std::env::var("ATMAS_TEST_LOG").unwrap_or_else(|_| "info,zenoh=warn".into()),
            )
            // Plain text: the tests read the edge's log.
            .env("NO_COLOR", "1")
            .stdout(stdout)
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .expect("starting atmas")
    }

    fn log_file(&self, machine: &str) -> File {
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.log_path(machine))
            .expect("a log file")
    }

    /// Starts the cloud, both robots and the station, in that order.
    pub(crate) fn start_all(&mut self) {
        for machine in [CLOUD, EDGE_A, EDGE_B, OPERATOR] {
            self.start(machine);
        }
    }

    /// Kills `machine`'s node at once (SIGKILL): no shutdown of any kind.
    pub(crate) fn kill(&mut self, machine: &str) {
        let mut child = self.procs.remove(machine).expect("the machine runs");
        child.kill().expect("SIGKILL");
        child.wait().expect("reaped");
    }

    /// Whether `machine`'s process is still the one started, and running.
    pub(crate) fn running(&mut self, machine: &str) -> bool {
        self.procs
            .get_mut(machine)
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    /// The process id of `machine`'s node.
    pub(crate) fn pid(&self, machine: &str) -> u32 {
        self.procs[machine].id()
    }

    /// A session from the test host that presents `machine`'s certificate. It gives up
    /// after [`PATIENCE`] without a router (a machine's own config waits for ever, inside
    /// Zenoh, where no timeout of the test's can reach).
    pub(crate) async fn session(&self, machine: &str) -> Session {
        zenoh::open(self.impatient_config(machine, PATIENCE))
            .await
            .unwrap_or_else(|e| panic!("no session as {machine} within {PATIENCE:?}: {e}"))
    }

    /// A Zenoh config presenting `machine`'s certificate that gives up on connecting
    /// after `timeout` instead of waiting for the router.
    pub(crate) fn impatient_config(&self, machine: &str, timeout: Duration) -> zenoh::Config {
        let settings = ZenohSettings::file(self.machine(machine).join("zenoh.json5"));
        let mut config = settings.to_config().expect("the machine's Zenoh file");
        config
            .insert_json5("connect/timeout_ms", &timeout.as_millis().to_string())
            .expect("a timeout");
        config
            .insert_json5("connect/exit_on_failure", "true")
            .expect("exit on failure");
        config
    }
}

impl Drop for Site {
    fn drop(&mut self) {
        // A node the test did not kill has no business ending: it fails the test, and says
        // how (a signal leaves no log).
        let mut ended = Vec::new();
        for (machine, child) in &mut self.procs {
            if let Ok(Some(status)) = child.try_wait() {
                ended.push(format!("{machine} ended on its own: {status}"));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        if std::thread::panicking() || !ended.is_empty() {
            // What each machine said is how a failure across hosts gets explained.
            for machine in [CLOUD, EDGE_A, EDGE_B, OPERATOR, ROBOT_PC_A] {
                let log = self.log(machine);
                let lines: Vec<&str> = log.lines().collect();
                let tail = &lines[lines.len().saturating_sub(40)..];
                eprintln!(
                    "--- {machine} (last {} lines)\n{}",
                    tail.len(),
                    tail.join("\n")
                );
            }
        }
        if !ended.is_empty() && !std::thread::panicking() {
            panic!("{}", ended.join("; "));
        }
    }
}

/// Every message on the site's keys, raw, as one session receives it.
#[derive(Debug)]
pub(crate) struct Tap {
    rx: std::sync::mpsc::Receiver<(String, Vec<u8>)>,
    seen: Vec<(String, Vec<u8>)>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Tap {
    /// Listens on `key` (wildcards allowed) through `session`.
    pub(crate) async fn new(session: &Session, key: &str) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel(100_000);
        let sub = session
            .declare_subscriber(key.to_owned())
            .callback(move |s| {
                let _ = tx.try_send((
                    s.key_expr().as_str().to_owned(),
                    s.payload().to_bytes().to_vec(),
                ));
            })
            .await
            .expect("a subscriber");
        Self {
            rx,
            seen: Vec::new(),
            _sub: sub,
        }
    }

    /// Moves everything received so far into [`Tap::seen`].
    pub(crate) fn drain(&mut self) -> &[(String, Vec<u8>)] {
        self.seen.extend(self.rx.try_iter());
        &self.seen
    }

    /// Whether exactly `bytes` arrived on `key`.
    pub(crate) fn saw(&mut self, key: &str, bytes: &[u8]) -> bool {
        self.drain().iter().any(|(k, b)| k == key && b == bytes)
    }

    /// How many messages arrived on `key`.
    pub(crate) fn count(&mut self, key: &str) -> usize {
        self.drain().iter().filter(|(k, _)| k == key).count()
    }

    /// Forgets what arrived.
    pub(crate) fn clear(&mut self) {
        self.drain();
        self.seen.clear();
    }
}

/// Robot states as they arrive, with the test host's receive time.
#[derive(Debug)]
pub(crate) struct States {
    sub: bus::Subscription<RobotState>,
}

impl States {
    pub(crate) async fn new(session: &Session, keys: &Keys, robot: &str) -> Self {
        let sub = bus::Subscription::declare(session, keys.port(robot, port::STATE), 4096)
            .await
            .expect("a state subscription");
        Self { sub }
    }

    /// The next state that satisfies `want`, or a panic naming `what` after `patience`.
    pub(crate) async fn until(
        &mut self,
        what: &str,
        patience: Duration,
        mut want: impl FnMut(&RobotState) -> bool,
    ) -> RobotState {
        let deadline = Instant::now() + patience;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match tokio::time::timeout(left, self.sub.recv()).await {
                Ok(Some(d)) if want(&d.msg) => return d.msg,
                Ok(Some(_)) => {}
                Ok(None) => panic!("the state subscription ended waiting for {what}"),
                Err(_) => panic!("no {what} within {patience:?}"),
            }
        }
    }
}

/// The robot moving under the operator's hand: the clutch held, commands accepted.
pub(crate) fn driven(s: &RobotState) -> bool {
    s.mode == ControlMode::Teleop && s.teleop_seq > 0
}

/// The edge's log lines `mode ... stamp_ns=N`: (the mode's debug text, its state's stamp).
pub(crate) fn mode_changes(log: &str) -> Vec<(String, u64)> {
    log.lines()
        .filter(|l| l.contains(" mode=") && l.contains("stamp_ns="))
        .filter_map(|l| {
            let mode = l.split("mode=").nth(1)?.split(' ').next()?.to_owned();
            let stamp = l
                .split("stamp_ns=")
                .nth(1)?
                .split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()?;
            Some((mode, stamp))
        })
        .collect()
}

/// When, by `machine`'s log, its link to the router was lost and when it was back, the first
/// time it came back after `since_ns` (stamps, Unix ns), as `bus::log_router_link` logs it.
pub(crate) fn router_link_back(site: &Site, machine: &str, since_ns: u64) -> Option<(u64, u64)> {
    let field = |line: &str, name: &str| -> Option<u64> {
        line.split(&format!("{name}="))
            .nth(1)?
            .split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    };
    site.log(machine)
        .lines()
        .filter(|l| l.contains("the link to the router is back"))
        .filter_map(|l| Some((field(l, "lost_ns")?, field(l, "stamp_ns")?)))
        .find(|&(_, back_ns)| back_ns > since_ns)
}

/// Puts `bytes` on `key` as raw Zenoh, for the router's access control to judge.
pub(crate) async fn put(session: &Session, key: &str, bytes: Vec<u8>) {
    session
        .put(key.to_owned(), bytes)
        .await
        .expect("a put is sent (the router decides)");
}

/// Polls `probe` until it holds, or panics after [`PATIENCE`] naming `what`.
pub(crate) async fn eventually(what: &str, mut probe: impl FnMut() -> bool) {
    let deadline = Instant::now() + PATIENCE;
    while !probe() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A valid demonstration, different for every `n`.
pub(crate) fn demo(n: usize) -> Demonstration {
    let goals = atmas_proto::layout::shelf_goals();
    let goal = &goals[n % goals.len()];
    let start = atmas_proto::layout::READY;
    let end = goal.pose.position;
    let wobble = 0.002 * (n % 7) as f64;
    Demonstration {
        id: format!("deploy-{n}"),
        goal: goal.id,
        operator: "deploy-test".into(),
        samples: (0..30)
            .map(|i| {
                let s = f64::from(i) / 29.0;
                TimedPoint {
                    t: 2.0 * s,
                    p: std::array::from_fn(|k| {
                        start[k] + (end[k] - start[k]) * s + wobble * (s * (1.0 - s))
                    }),
                }
            })
            .collect(),
    }
}

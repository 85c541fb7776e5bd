//! What the tests share: a mesh of loopback sessions, the nodes started on it, and waits on
//! observable conditions instead of sleeps.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use atmas_cloud::CloudConfig;
use atmas_edge::{CameraConfig, EdgeConfig};
use atmas_operator::OperatorConfig;
use atmas_proto::bus::{self, Subscription, ZenohSettings};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{NodeHealth, NodeKind, RegistryRequest, RegistrySnapshot};
pub(crate) use atmas_testkit::{Process, Signal, robot_state};
use tokio::task::JoinHandle;
use tokio_util::sync::{CancellationToken, WaitForCancellationFutureOwned};
use zenoh::Session;

/// How long any awaited condition may take on a loaded two-core machine.
pub(crate) const PATIENCE: Duration = Duration::from_secs(20);

/// A site name no other test uses.
pub(crate) fn unique_site(prefix: &str) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "{prefix}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

/// A loopback port no other test here was given, free a moment ago ([`atmas_testkit::free_port`]).
pub(crate) fn free_port() -> u16 {
    atmas_testkit::free_port().expect("the loopback interface has free ports")
}

pub(crate) fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// `n` peer sessions, each listening on its own port and connected to every earlier one.
pub(crate) async fn mesh(n: usize) -> Vec<Session> {
    let ports: Vec<u16> = (0..n).map(|_| free_port()).collect();
    let mut sessions = Vec::with_capacity(n);
    for i in 0..n {
        let settings = ZenohSettings::peer(
            vec![endpoint(ports[i])],
            ports[..i].iter().map(|&p| endpoint(p)).collect(),
        );
        sessions.push(bus::open(&settings).await.expect("open a loopback session"));
    }
    sessions
}

/// Polls `probe` until it yields `Some`, or panics after [`PATIENCE`] naming `what`.
pub(crate) async fn eventually<T, F, Fut>(what: &str, mut probe: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Some(v) = probe().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The cloud's registry, once a query to it is answered.
pub(crate) async fn registry(session: &Session, keys: &Keys) -> Option<RegistrySnapshot> {
    bus::query(
        session,
        &keys.registry_service(),
        &RegistryRequest {},
        Duration::from_secs(1),
    )
    .await
    .ok()
}

/// Watches every node's health reports of one site.
pub(crate) struct HealthWatch {
    sub: Subscription<NodeHealth>,
}

impl HealthWatch {
    pub(crate) async fn new(session: &Session, keys: &Keys) -> Self {
        let sub = Subscription::declare(session, keys.every_health_port(), 1024)
            .await
            .expect("subscribe to health");
        Self { sub }
    }

    /// Waits for a report of node (`kind`, `id`) that satisfies `ok`, and returns it.
    pub(crate) async fn until(
        &mut self,
        kind: NodeKind,
        id: &str,
        what: &str,
        ok: impl Fn(&NodeHealth) -> bool,
    ) -> NodeHealth {
        let waited = tokio::time::timeout(PATIENCE, async {
            loop {
                let Some(d) = self.sub.recv().await else {
                    panic!("health subscription closed");
                };
                if d.msg.kind == kind && d.msg.id == id && ok(&d.msg) {
                    return d.msg;
                }
            }
        })
        .await;
        waited.unwrap_or_else(|_| panic!("timed out waiting for {kind:?} {id}: {what}"))
    }
}

/// A node running as a task, stopped by cancelling its token.
pub(crate) struct Running {
    stop: CancellationToken,
    task: JoinHandle<Result<(), String>>,
}

impl Running {
    pub(crate) async fn stop(self) {
        self.stop.cancel();
        let result = tokio::time::timeout(PATIENCE, self.task)
            .await
            .expect("node stops when asked")
            .expect("node task did not panic");
        result.expect("node ran without error");
    }
}

/// Runs a node's `run` as a task: `spawn(&session, |s, stop| atmas_edge::run(s, config, stop))`.
pub(crate) fn spawn<F, Fut, E>(session: &Session, node: F) -> Running
where
    F: FnOnce(Session, WaitForCancellationFutureOwned) -> Fut,
    Fut: Future<Output = Result<(), E>> + Send + 'static,
    E: std::fmt::Display,
{
    let stop = CancellationToken::new();
    let run = node(session.clone(), stop.clone().cancelled_owned());
    let task = tokio::spawn(async move { run.await.map_err(|e| e.to_string()) });
    Running { stop, task }
}

/// Node configs for `site` that report health ten times a second, the cloud's store in `dir`.
pub(crate) fn configs(site: &str, dir: &Path) -> (EdgeConfig, CloudConfig, OperatorConfig) {
    (
        EdgeConfig {
            site: site.into(),
            health_period_s: 0.1,
            // A debug build renders a frame in a good part of a second: cameras only where a
            // test looks at them.
            camera: CameraConfig {
                enabled: false,
                ..CameraConfig::default()
            },
            ..EdgeConfig::default()
        },
        CloudConfig {
            site: site.into(),
            health_period_s: 0.1,
            store: Some(dir.join("cloud.redb")),
            ..CloudConfig::default()
        },
        OperatorConfig {
            site: site.into(),
            health_period_s: 0.1,
            // Tests run side by side: each console on a port of its own.
            console: atmas_operator::ConsoleConfig {
                listen: "127.0.0.1:0".into(),
                ..atmas_operator::ConsoleConfig::default()
            },
            ..OperatorConfig::default()
        },
    )
}

/// Runs the `atmas` binary with `args`.
pub(crate) fn atmas(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_atmas"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run atmas")
}

/// Runs `atmas` with `args`, requires success, and returns its standard output.
pub(crate) fn ok(args: &[&str]) -> String {
    let out = atmas(args);
    assert!(
        out.status.success(),
        "atmas {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `atmas` with `args`, requires failure, and returns what it printed.
pub(crate) fn failing(args: &[&str]) -> String {
    let out = atmas(args);
    assert!(!out.status.success(), "atmas {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout)
}

/// Starts `atmas` with `args` as a child, its log (`RUST_LOG=log_filter`) in `log`.
pub(crate) fn start(args: &[&str], log_filter: &str, log: PathBuf) -> Process {
    Process::start(env!("CARGO_BIN_EXE_atmas"), args, log_filter, log)
}

/// A request for the socket of the console at `port`, with `token` (the station's or the
/// watch token) as a bearer token, as a client that is not a browser presents it.
pub(crate) fn console_socket(
    port: u16,
    token: &str,
) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://127.0.0.1:{port}/ws")
        .into_client_request()
        .expect("a request");
    request.headers_mut().insert(
        "authorization",
        format!("Bearer {token}").parse().expect("a header"),
    );
    request
}

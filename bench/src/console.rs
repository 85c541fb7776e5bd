//! `atmas bench console`: the whole system on one machine with the console open in a headless
//! Chromium, measured by the operator node itself: frames displayed per second per eye and
//! glass-to-glass latency (the edge's capture stamp to the page's note of displaying the
//! composited frame).

use std::process::{Command, Stdio};
use std::time::Duration;

use atmas_cloud::CloudConfig;
use atmas_edge::EdgeConfig;
use atmas_operator::{ConsoleConfig, ConsoleToken, OperatorConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::Keys;
use atmas_proto::msg::{NodeHealth, NodeKind};
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::Error;

/// Runs cloud, edge and operator (with the simulated participant) on `nodes`, opens the console
/// in `chromium`, and prints what the operator reported over `seconds` after a warm-up.
pub(crate) async fn run(
    nodes: Session,
    observer: Session,
    seconds: f64,
    chromium: &str,
) -> Result<(), Error> {
    let site = "bench-console";
    let store = tempfile_path()?;
    let console = ConsoleConfig {
        listen: format!("127.0.0.1:{}", atmas_testkit::free_port()?),
        token: Some(ConsoleToken::generate()?),
        ..ConsoleConfig::default()
    };
    let token = console.resolve_token()?;
    let url = console.listen_url(&token)?;
    let operator = OperatorConfig {
        site: site.into(),
        console,
        ..OperatorConfig::default()
    };
    let mut health = Subscription::declare(
        &observer,
        Keys::new(site)?.health_port(NodeKind::Operator, &operator.id),
        64,
    )
    .await?;
    let stop = CancellationToken::new();
    let mut tasks = spawn_nodes(&nodes, site, &store, operator, &stop);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let profile = std::env::temp_dir().join(format!("atmas-bench-console-{}", std::process::id()));
    let mut browser = open_headless(chromium, &profile, &url)?;

    // The latency window holds the last 600 displayed frames, 10 s at 30 frames/s per eye.
    let warmup = Duration::from_secs(12);
    let started = tokio::time::Instant::now();
    let total = warmup + Duration::from_secs_f64(seconds);
    let mut reports = Vec::new();
    while started.elapsed() < total {
        tokio::select! {
            Some(d) = health.recv() => {
                if started.elapsed() >= warmup {
                    reports.push(d.msg);
                }
            }
            () = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
    let _ = browser.kill();
    let _ = browser.wait();
    stop.cancel();
    while let Some(r) = tasks.join_next().await {
        r.map_err(|e| Error::Task("node", e))??;
    }
    let _ = std::fs::remove_dir_all(&profile);
    let _ = std::fs::remove_file(&store);
    print_reports(seconds, &reports)
}

/// Cloud, edge and operator of `site` on one session, until `stop`.
fn spawn_nodes(
    nodes: &Session,
    site: &str,
    store: &std::path::Path,
    operator: OperatorConfig,
    stop: &CancellationToken,
) -> tokio::task::JoinSet<Result<(), Error>> {
    let edge = EdgeConfig {
        site: site.into(),
        ..EdgeConfig::default()
    };
    let cloud = CloudConfig {
        site: site.into(),
        store: Some(store.to_owned()),
        ..CloudConfig::default()
    };
    let mut tasks = tokio::task::JoinSet::new();
    let (s, t) = (nodes.clone(), stop.clone());
    tasks.spawn(async move {
        atmas_cloud::run(s, cloud, t.cancelled_owned())
            .await
            .map_err(Error::from)
    });
    let (s, t) = (nodes.clone(), stop.clone());
    tasks.spawn(async move {
        atmas_edge::run(s, edge, t.cancelled_owned())
            .await
            .map_err(Error::from)
    });
    let (s, t) = (nodes.clone(), stop.clone());
    tasks.spawn(async move {
        atmas_operator::run(s, operator, t.cancelled_owned())
            .await
            .map_err(Error::from)
    });
    tasks
}

/// A headless Chromium showing `url`, with a profile of its own.
fn open_headless(
    chromium: &str,
    profile: &std::path::Path,
    url: &str,
) -> Result<std::process::Child, Error> {
    Command::new(chromium)
        .args([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|source| Error::Io {
            what: format!("starting {chromium}"),
            source,
        })
}

/// The operator's figures: the worst and the last frame rates, the last latency window.
fn print_reports(seconds: f64, reports: &[NodeHealth]) -> Result<(), Error> {
    let Some(last) = reports.last() else {
        return Err(Error::NoReport("operator"));
    };
    let ms = |h: &NodeHealth, name: &str| h.counter(name) as f64 / 1e3;
    let fps: Vec<(u64, u64)> = reports
        .iter()
        .map(|h| {
            (
                h.counter("console.fps.left"),
                h.counter("console.fps.right"),
            )
        })
        .collect();
    println!(
        "console over {seconds:.0} s ({} reports): frames displayed per second per eye min {} / {} (left / right), last {} / {}",
        reports.len(),
        fps.iter().map(|f| f.0).min().unwrap_or(0),
        fps.iter().map(|f| f.1).min().unwrap_or(0),
        fps.last().map_or(0, |f| f.0),
        fps.last().map_or(0, |f| f.1),
    );
    println!(
        "glass-to-glass (capture → composited → displayed), last 600 frames: p50 {:.1} ms, p95 {:.1} ms, p99 {:.1} ms",
        ms(last, "console.latency_us.p50"),
        ms(last, "console.latency_us.p95"),
        ms(last, "console.latency_us.p99"),
    );
    println!(
        "frames composited {}, skipped while busy {}, undecodable {}",
        last.counter("console.frames_composited"),
        last.counter("console.frames_skipped"),
        last.counter("console.frames_undecodable"),
    );
    Ok(())
}

fn tempfile_path() -> Result<std::path::PathBuf, Error> {
    Ok(std::env::temp_dir().join(format!("atmas-bench-console-{}.redb", std::process::id())))
}

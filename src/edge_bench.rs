//! `atmas bench edge`: the edge node's control loop under teleoperation, measured by the node
//! itself (tick lateness and deadline misses in its health reports).

use std::time::Duration;

use anyhow::Context;
use atmas_edge::EdgeConfig;
use atmas_proto::bus::{Publisher, Subscription};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{NodeHealth, NodeKind, Origin, Pose, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

/// Runs the edge on `edge_session` and a scripted operator on `operator_session` for
/// `seconds` after a second of warm-up, and prints what the edge reported.
pub(crate) async fn run(
    edge_session: Session,
    operator_session: Session,
    seconds: f64,
    rate_hz: f64,
) -> anyhow::Result<()> {
    let config = EdgeConfig {
        site: "bench-edge".into(),
        rate_hz,
        ..EdgeConfig::default()
    };
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.clone();
    let mut health = Subscription::<NodeHealth>::declare(
        &operator_session,
        keys.health(NodeKind::Edge, &robot),
        64,
    )
    .await?;
    let teleop =
        Publisher::<TeleopCommand>::declare(&operator_session, keys.robot(&robot, Topic::Teleop))
            .await?;
    let stop = CancellationToken::new();
    let edge = tokio::spawn({
        let stop = stop.clone();
        async move { atmas_edge::run(edge_session, config, stop.cancelled_owned()).await }
    });
    teleop.wait_matched(Duration::from_secs(10)).await?;

    // The hand circles 10 cm wide, forward of where the clutch engaged (the start pose has
    // the elbow folded to its limit, so the arm can reach forwards only), and the servo works
    // on every tick.
    let started = tokio::time::Instant::now();
    let warmup = Duration::from_secs(1);
    let total = warmup + Duration::from_secs_f64(seconds);
    let mut hand = tokio::time::interval(Duration::from_millis(10));
    let origin = Origin::new("bench");
    let mut seq = 0;
    let mut reports: Vec<NodeHealth> = Vec::new();
    while started.elapsed() < total {
        tokio::select! {
            _ = hand.tick() => {
                let t = started.elapsed().as_secs_f64();
                let phase = t * std::f64::consts::TAU / 4.0;
                seq += 1;
                teleop
                    .put(&TeleopCommand {
                        robot: robot.clone(),
                        origin: origin.clone(),
                        seq,
                        stamp_ns: now_ns(),
                        hand: Pose::at([0.05 * (1.0 - phase.cos()), 0.05 * phase.sin(), 1.0]),
                        clutch: true,
                        grip: false,
                        view_age_ms: 0,
                    })
                    .await?;
            }
            Some(report) = health.recv() => {
                if started.elapsed() > warmup + Duration::from_millis(500) {
                    reports.push(report.msg);
                }
            }
        }
    }
    stop.cancel();
    edge.await.context("edge task")??;

    let (Some(first), Some(last)) = (reports.first(), reports.last()) else {
        anyhow::bail!("the edge sent no health report in {seconds} s");
    };
    let ticks = last.counter("control.ticks") - first.counter("control.ticks");
    let misses = last.counter("control.deadline_misses") - first.counter("control.deadline_misses");
    let window = last.uptime_s - first.uptime_s;
    let worst = |name: &str| reports.iter().map(|r| r.counter(name)).max().unwrap_or(0);
    let median = |name: &str| {
        let mut v: Vec<u64> = reports.iter().map(|r| r.counter(name)).collect();
        v.sort_unstable();
        v[v.len() / 2]
    };
    println!(
        "edge control loop, {rate_hz} Hz, kinematic simulator, Panda servo, teleop at 100 Hz over TCP loopback, {window:.1} s in {} health windows",
        reports.len().saturating_sub(1)
    );
    println!(
        "  ticks {ticks} ({:.1} Hz achieved), deadline misses {misses} ({:.3} %)",
        ticks as f64 / window,
        100.0 * misses as f64 / ticks.max(1) as f64
    );
    println!(
        "  tick start lateness: p50 {} µs, p99 {} µs (median window), worst window p99 {} µs, max {} µs",
        median("control.late_us.p50"),
        median("control.late_us.p99"),
        worst("control.late_us.p99"),
        worst("control.late_us.max")
    );
    println!(
        "  IK holds {}, teleop accepted {}",
        last.counter("control.ik_failures"),
        last.counter("teleop.accepted")
    );
    Ok(())
}

//! `atmas bench stop`: how far and how long a ros2_control arm under the edge's ROS 2 driver
//! takes to stand still after an e-stop at full teleop speed. The arm is the fake
//! ros2_control robot (second-order joints with Franka's acceleration limits); the stop is
//! the edge's controlled stop within the Panda's defaults (`[edge.driver] max_acceleration`,
//! half of Franka's). Distance and time are the tool's, from the first state that reports
//! the stop to the first in which the tool has stopped moving, by the states' own stamps;
//! beside them, the planned figures the driver reports.

use std::collections::VecDeque;
use std::time::Duration;

use atmas_edge::EdgeConfig;
use atmas_proto::bus::{Publisher, Subscription};
use atmas_proto::keys::{Keys, port, station_port};
use atmas_proto::msg::{
    AutonomyAction, AutonomyRequest, ControlMode, NodeHealth, NodeKind, Origin, Pose, RobotState,
    TeleopCommand,
};
use atmas_proto::time::now_ns;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::Error;
use crate::edge::{FakePanda, STATION};

/// Tool speed, m/s, at which the stop is asked for.
const STOP_AT: f64 = 0.45;
/// Tool speed, m/s, under which it counts as standing still.
const STILL: f64 = 0.005;
/// The window speeds are measured over, ns.
const WINDOW_NS: u64 = 20_000_000;

/// One stop.
#[derive(Debug)]
struct Stopped {
    speed: f64,
    distance_m: f64,
    time_s: f64,
    planned_ms: u64,
    planned_travel_mrad: u64,
}

/// Runs `runs` stops, each on a fresh edge and fake arm, and prints each and their worst.
pub(crate) async fn run(
    edge_session: Session,
    operator_session: Session,
    runs: usize,
) -> Result<(), Error> {
    if runs == 0 {
        return Err(Error::Argument("--runs must be at least 1"));
    }
    println!(
        "e-stop at full teleop speed (hand far ahead, the tool at the 0.5 m/s limit), ROS 2 driver, fake ros2_control Panda (Franka's acceleration limits), the stop within half of them"
    );
    let mut all = Vec::new();
    for i in 0..runs {
        let s = once(&edge_session, &operator_session, i).await?;
        println!(
            "    stop {}: from {:.3} m/s, the tool {:.1} mm on and still after {:.0} ms (planned: {} ms, {} mrad at the furthest joint)",
            i + 1,
            s.speed,
            s.distance_m * 1e3,
            s.time_s * 1e3,
            s.planned_ms,
            s.planned_travel_mrad
        );
        all.push(s);
    }
    let worst = |f: fn(&Stopped) -> f64| all.iter().map(f).fold(0.0, f64::max);
    println!(
        "    worst of {runs}: {:.1} mm, {:.0} ms",
        worst(|s| s.distance_m) * 1e3,
        worst(|s| s.time_s) * 1e3
    );
    Ok(())
}

async fn once(
    edge_session: &Session,
    operator_session: &Session,
    run: usize,
) -> Result<Stopped, Error> {
    // A real arm's edge keeps its stops in a latch file.
    let dir = atmas_testkit::temp_dir()?;
    let sim = EdgeConfig {
        site: format!("bench-stop-{run}"),
        health_period_s: 0.1,
        estop_latch: Some(dir.path().join("estop")),
        ..EdgeConfig::default()
    };
    let (panda, config) = FakePanda::start(sim, atmas_edge::Ros2Config::default()).await?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.clone();
    let mut states =
        Subscription::declare(operator_session, keys.port(&robot, port::STATE), 8192).await?;
    let mut health = Subscription::declare(
        operator_session,
        keys.health_port(NodeKind::Edge, &robot),
        64,
    )
    .await?;
    let teleop = Publisher::declare(
        operator_session,
        keys.from_station(&robot, STATION, station_port::TELEOP),
    )
    .await?;
    let requests = Publisher::declare_urgent(
        operator_session,
        keys.from_station(&robot, STATION, station_port::AUTONOMY),
    )
    .await?;
    let stop = CancellationToken::new();
    let edge = tokio::spawn({
        let (stop, config) = (stop.clone(), config.clone());
        let session = edge_session.clone();
        async move { atmas_edge::run(session, config, stop.cancelled_owned()).await }
    });
    teleop.wait_matched(Duration::from_secs(10)).await?;
    let origin = Origin::new(STATION);
    // The clutch pressed at the start, then the hand 0.3 m ahead, held there at 100 Hz.
    let hand = tokio::spawn({
        let (robot, origin) = (robot.clone(), origin.clone());
        async move {
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            for seq in 1..=1_000u64 {
                tick.tick().await;
                let x = if seq < 20 { 0.0 } else { 0.3 };
                let sent = teleop
                    .put(&TeleopCommand {
                        robot: robot.clone(),
                        origin: origin.clone(),
                        seq,
                        stamp_ns: now_ns(),
                        hand: Pose::at([x, 0.0, 1.0]),
                        clutch: true,
                        grip: false,
                        view_age_ms: 0,
                    })
                    .await;
                if sent.is_err() {
                    return;
                }
            }
        }
    });
    // Positions over the last 20 ms of states: single ticks carry the loop's jitter.
    let mut recent: VecDeque<(u64, Pose)> = VecDeque::new();
    let mut asked_at = None;
    let mut stopped: Option<RobotState> = None;
    let rest = tokio::time::timeout(Duration::from_secs(15), async {
        while let Some(s) = states.recv().await {
            let s = s.msg;
            recent.push_back((s.stamp_ns, s.ee));
            while recent
                .get(1)
                .is_some_and(|(t, _)| s.stamp_ns.saturating_sub(*t) >= WINDOW_NS)
            {
                recent.pop_front();
            }
            let Some(&(t0, p0)) = recent.front() else {
                continue;
            };
            let span = s.stamp_ns.saturating_sub(t0);
            if span < WINDOW_NS / 2 {
                continue;
            }
            let speed = distance(&s.ee, &p0) / (span as f64 * 1e-9);
            match &stopped {
                None if s.mode == ControlMode::EStop => stopped = Some(s),
                None if asked_at.is_none() && speed >= STOP_AT && s.mode == ControlMode::Teleop => {
                    asked_at = Some(speed);
                    requests
                        .put(&AutonomyRequest {
                            robot: robot.clone(),
                            origin: origin.clone(),
                            seq: 1,
                            stamp_ns: now_ns(),
                            action: AutonomyAction::EStop,
                        })
                        .await?;
                }
                Some(_) if speed < STILL => return Ok(s),
                _ => {}
            }
        }
        Err(Error::Stopped("the edge's states"))
    })
    .await
    .map_err(|_| Error::Stopped("the arm coming to rest within 15 s"))??;
    let at_stop = stopped.ok_or(Error::Stopped("the stop"))?;
    let planned = planned(&mut health).await?;
    hand.abort();
    stop.cancel();
    edge.await.map_err(|e| Error::Task("edge", e))??;
    panda.stop().await;
    Ok(Stopped {
        speed: asked_at.unwrap_or(f64::NAN),
        distance_m: distance(&rest.ee, &at_stop.ee),
        time_s: rest.stamp_ns.saturating_sub(at_stop.stamp_ns) as f64 * 1e-9,
        planned_ms: planned.counter("driver.ros2.last_stop.duration_ms"),
        planned_travel_mrad: planned.counter("driver.ros2.last_stop.travel_mrad"),
    })
}

/// The first health report that has the stop's plan.
async fn planned(health: &mut Subscription<NodeHealth>) -> Result<NodeHealth, Error> {
    tokio::time::timeout(Duration::from_secs(5), async {
        while let Some(h) = health.recv().await {
            if h.msg.counter("driver.ros2.stops") > 0 {
                return Ok(h.msg);
            }
        }
        Err(Error::NoReport("edge"))
    })
    .await
    .map_err(|_| Error::NoReport("edge"))?
}

fn distance(a: &Pose, b: &Pose) -> f64 {
    (0..3)
        .map(|i| (a.position[i] - b.position[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

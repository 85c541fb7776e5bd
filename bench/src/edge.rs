//! `atmas bench edge`: the edge node's control loop under teleoperation, measured by the node
//! itself (tick lateness and deadline misses in its health reports), and beside it, in the
//! same run, the same controller ticked by a Tokio interval timer, as the edge did before its
//! loop had a thread of its own.

use std::time::Duration;

use atmas_edge::{Controller, EdgeConfig};
use atmas_proto::bus::{Publisher, Subscription};
use atmas_proto::keys::{Keys, port, station_port};
use atmas_proto::msg::{NodeHealth, NodeKind, Origin, Pose, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio::time::MissedTickBehavior;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::Error;

/// The station the benches' commands come from.
pub(crate) const STATION: &str = "bench";

/// Streams the hand at 100 Hz for `total`: it circles 10 cm wide, forward of where the clutch
/// engaged (the start pose has the elbow folded to its limit, so the arm can reach forwards
/// only), and the servo works on every tick.
async fn hand(
    teleop: Publisher<TeleopCommand>,
    robot: String,
    total: Duration,
) -> Result<(), Error> {
    let origin = Origin::new(STATION);
    let started = tokio::time::Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    let mut seq = 0;
    while started.elapsed() < total {
        tick.tick().await;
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
    Ok(())
}

/// Lateness figures of one loop.
#[derive(Debug)]
struct Figures {
    ticks: u64,
    misses: u64,
    window_s: f64,
    p50_us: u64,
    p99_us: u64,
    max_us: u64,
}

impl Figures {
    fn print(&self, name: &str, rate_hz: f64) {
        println!(
            "  {name}: ticks {} ({:.1} Hz of {rate_hz}), deadline misses {} ({:.3} %), tick-start lateness p50 {} µs, p99 {} µs, max {} µs",
            self.ticks,
            self.ticks as f64 / self.window_s,
            self.misses,
            100.0 * self.misses as f64 / self.ticks.max(1) as f64,
            self.p50_us,
            self.p99_us,
            self.max_us
        );
    }
}

impl Figures {
    /// The node's own figures over its health reports: counts between the first and the last,
    /// lateness percentiles of the median window, the worst tick of all.
    fn of_reports(reports: &[NodeHealth]) -> Result<Self, Error> {
        let (Some(first), Some(last)) = (reports.first(), reports.last()) else {
            return Err(Error::NoReport("edge"));
        };
        let delta = |name: &str| last.counter(name) - first.counter(name);
        Ok(Self {
            ticks: delta("control.ticks"),
            misses: delta("control.deadline_misses"),
            window_s: last.uptime_s - first.uptime_s,
            p50_us: median_window(reports, "control.late_us.p50"),
            p99_us: median_window(reports, "control.late_us.p99"),
            max_us: worst(reports, "control.late_us.max"),
        })
    }
}

/// The median over the health windows of a per-window figure.
fn median_window(reports: &[NodeHealth], name: &str) -> u64 {
    let mut values: Vec<u64> = reports.iter().map(|r| r.counter(name)).collect();
    values.sort_unstable();
    percentile(&values, 0.5)
}

/// The largest over the health windows of a per-window figure.
fn worst(reports: &[NodeHealth], name: &str) -> u64 {
    reports.iter().map(|r| r.counter(name)).max().unwrap_or(0)
}

/// What the loop's ticks did besides starting on time: their work, IK holds, accepted teleop,
/// overruns and watchdog trips.
fn print_work(reports: &[NodeHealth]) {
    let (Some(first), Some(last)) = (reports.first(), reports.last()) else {
        return;
    };
    let delta = |name: &str| last.counter(name) - first.counter(name);
    println!(
        "    ({} health windows; p50/p99 are the median window's; a tick's work p99 {} µs (median window), max {} µs; IK holds {}, teleop accepted {}, overruns {}, watchdog trips {})",
        reports.len().saturating_sub(1),
        median_window(reports, "control.work_us.p99"),
        worst(reports, "control.work_us.max"),
        delta("control.ik_failures"),
        delta("teleop.accepted"),
        delta("control.overruns"),
        delta("control.watchdog_trips"),
    );
}

/// The `q`-quantile of `sorted`, 0 when nothing was measured.
fn percentile(sorted: &[u64], q: f64) -> u64 {
    atmas_proto::stats::percentile(sorted, q).unwrap_or(0)
}

/// The robot the edge drives in the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchDriver {
    /// The kinematic simulator.
    Sim,
    /// A fake ros2_control robot on the operator's session: joint states at 500 Hz, position
    /// commands followed with a first-order lag.
    Ros2,
}

/// Runs the edge on `edge_session` and a scripted operator on `operator_session` for
/// `seconds` after a second of warm-up, and prints the loop's figures. With the simulator the
/// same controller on a Tokio timer runs after it for as long; with the ROS 2 driver the
/// simulator does, and the command stream's rate and state age are printed.
pub(crate) async fn run(
    edge_session: Session,
    operator_session: Session,
    seconds: f64,
    rate_hz: f64,
    driver: BenchDriver,
) -> Result<(), Error> {
    let config = EdgeConfig {
        site: "bench-edge".into(),
        rate_hz,
        ..EdgeConfig::default()
    };
    let reports = drive(&edge_session, &operator_session, &config, seconds).await?;
    let node = Figures::of_reports(&reports)?;
    println!(
        "edge control loop, {rate_hz} Hz, kinematic simulator, Panda servo, teleop at 100 Hz over TCP loopback, {:.1} s each",
        node.window_s
    );
    node.print("edge node (own thread, absolute deadlines)", rate_hz);
    print_work(&reports);
    match driver {
        BenchDriver::Sim => {
            let timer =
                tokio_timer_loop(&edge_session, &operator_session, &config, seconds).await?;
            timer.print("Tokio interval timer, same controller", rate_hz);
        }
        BenchDriver::Ros2 => {
            ros2(&edge_session, &operator_session, config, seconds, &node).await?;
        }
    }
    Ok(())
}

/// A fake ros2_control Panda at the simulator's ready pose on a ROS 2 machine of its own, as
/// rmw_zenoh makes one (its router, the robot a peer of it), following a forward position
/// controller; the edge reaches it as a client of that router, as from a second machine.
pub(crate) struct FakePanda {
    pub(crate) arm: atmas_ros2::fake::Running,
    robot_side: atmas_ros2::Context,
    machine: atmas_ros2::fake::Machine,
}

impl FakePanda {
    /// Starts it, and gives `sim` with the ROS 2 driver (`driver` but for its command and
    /// session) in the simulator's place.
    pub(crate) async fn start(
        sim: EdgeConfig,
        driver: atmas_edge::Ros2Config,
    ) -> Result<(Self, EdgeConfig), Error> {
        use atmas_ros2::fake::{Controller, FakeRobot, Machine};
        let ready = sim
            .build_driver()?
            .arm()
            .map(|a| a.joints().to_vec())
            .unwrap_or_default();
        let machine = Machine::start(atmas_testkit::free_port()?).await?;
        let robot_side = atmas_ros2::Context::open(&machine.node()).await?;
        let topic = "/forward_position_controller/commands".to_owned();
        let arm = FakeRobot::panda(ready, Controller::Position(topic.clone()))
            .start(&robot_side)
            .await?;
        let config = EdgeConfig {
            driver: atmas_edge::DriverConfig::Ros2(atmas_edge::Ros2Config {
                command: atmas_edge::Ros2Command::Position {
                    topic,
                    joints: None,
                },
                ..driver
            }),
            ros2: machine.client(),
            ..sim
        };
        let panda = Self {
            arm,
            robot_side,
            machine,
        };
        Ok((panda, config))
    }

    pub(crate) async fn stop(self) {
        drop(self.arm);
        self.robot_side.close().await;
        self.machine.stop().await;
    }
}

/// The same teleop on a fake ros2_control robot: the loop's figures, and the command stream
/// the robot took beside the simulator's (one command a tick, measured in the tick).
async fn ros2(
    edge_session: &Session,
    operator_session: &Session,
    sim: EdgeConfig,
    seconds: f64,
    simulated: &Figures,
) -> Result<(), Error> {
    let driver = atmas_edge::Ros2Config {
        stale_after_ms: 100,
        ..atmas_edge::Ros2Config::default()
    };
    let (panda, config) = FakePanda::start(sim, driver).await?;
    let arm = &panda.arm;
    let taken_before = arm.commands();
    let reports = drive(edge_session, operator_session, &config, seconds).await?;
    let taken = arm.commands() - taken_before;
    let node = Figures::of_reports(&reports)?;
    let rate = config.rate_hz;
    node.print("edge node, ROS 2 driver, fake ros2_control robot", rate);
    print_work(&reports);
    let (Some(first), Some(last)) = (reports.first(), reports.last()) else {
        return Err(Error::NoReport("edge"));
    };
    let delta = |name: &str| last.counter(name) - first.counter(name);
    let sent = delta("driver.ros2.commands_sent");
    println!(
        "    command stream: {:.1} commands/s sent ({} failed), the robot took {taken} in the run; joint states taken {:.1}/s, dropped {} (missing joint {}, non-finite {}, malformed {}); simulator beside it: {:.1} commands/s, state measured in the tick",
        sent as f64 / node.window_s,
        delta("driver.ros2.commands_failed"),
        delta("driver.ros2.states_taken") as f64 / node.window_s,
        delta("driver.ros2.states_missing_joint")
            + delta("driver.ros2.states_non_finite")
            + delta("driver.ros2.states_malformed"),
        delta("driver.ros2.states_missing_joint"),
        delta("driver.ros2.states_non_finite"),
        delta("driver.ros2.states_malformed"),
        simulated.ticks as f64 / simulated.window_s,
    );
    println!(
        "    state-to-command latency (a joint state's arrival to the command computed from it leaving): p50 {} µs, p99 {} µs (median window); driver faults {}",
        median_window(&reports, "driver.ros2.state_age_us.p50"),
        median_window(&reports, "driver.ros2.state_age_us.p99"),
        delta("control.driver_faults"),
    );
    panda.stop().await;
    Ok(())
}

/// Runs the edge as `config` says with the hand streaming, and returns its health reports
/// after the warm-up.
async fn drive(
    edge_session: &Session,
    operator_session: &Session,
    config: &EdgeConfig,
    seconds: f64,
) -> Result<Vec<NodeHealth>, Error> {
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.clone();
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
    let stop = CancellationToken::new();
    let edge = tokio::spawn({
        let (stop, config) = (stop.clone(), config.clone());
        let session = edge_session.clone();
        async move { atmas_edge::run(session, config, stop.cancelled_owned()).await }
    });
    teleop.wait_matched(Duration::from_secs(10)).await?;
    let warmup = Duration::from_secs(1);
    let total = warmup + Duration::from_secs_f64(seconds);
    let driving = tokio::spawn(hand(teleop, robot.clone(), total));
    let started = tokio::time::Instant::now();
    let mut reports: Vec<NodeHealth> = Vec::new();
    while started.elapsed() < total {
        if let Ok(Some(report)) =
            tokio::time::timeout(Duration::from_millis(100), health.recv()).await
            && started.elapsed() > warmup + Duration::from_millis(500)
        {
            reports.push(report.msg);
        }
    }
    driving.await.map_err(|e| Error::Task("hand", e))??;
    stop.cancel();
    edge.await.map_err(|e| Error::Task("edge", e))??;
    Ok(reports)
}

/// The same controller, subscriptions and state publishing on a `tokio::time::interval`, the
/// way the edge ticked before; lateness measured against each tick's due instant.
async fn tokio_timer_loop(
    edge_session: &Session,
    operator_session: &Session,
    config: &EdgeConfig,
    seconds: f64,
) -> Result<Figures, Error> {
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.clone();
    let mut controller = Controller::new(robot.clone(), config.build_driver()?, config.control);
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    controller.set_period(period.as_secs_f64());
    let mut commands = Subscription::declare(
        edge_session,
        keys.to_robot(&robot, station_port::TELEOP),
        1024,
    )
    .await?;
    let state = Publisher::declare(edge_session, keys.port(&robot, port::STATE)).await?;
    let teleop = Publisher::declare(
        operator_session,
        keys.from_station(&robot, STATION, station_port::TELEOP),
    )
    .await?;
    teleop.wait_matched(Duration::from_secs(10)).await?;
    let warmup = Duration::from_secs(1);
    let total = warmup + Duration::from_secs_f64(seconds);
    let driving = tokio::spawn(hand(teleop, robot, total));
    let mut control = tokio::time::interval(period);
    control.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let started = tokio::time::Instant::now();
    let (mut ticks, mut misses, mut late_us) = (0u64, 0u64, Vec::new());
    let mut last = std::time::Instant::now();
    while started.elapsed() < total {
        let due = control.tick().await;
        let late = tokio::time::Instant::now().saturating_duration_since(due);
        while let Some(d) = commands.try_recv() {
            let _ = controller.teleop(&d.msg, now_ns());
        }
        let now = std::time::Instant::now();
        let s = controller.tick(now.duration_since(last).as_secs_f64(), now_ns());
        last = now;
        state.put(&s).await?;
        if started.elapsed() > warmup {
            ticks += 1;
            misses += u64::from(late > period);
            late_us.push(late.as_micros() as u64);
        }
    }
    driving.await.map_err(|e| Error::Task("hand", e))??;
    late_us.sort_unstable();
    Ok(Figures {
        ticks,
        misses,
        window_s: seconds,
        p50_us: percentile(&late_us, 0.5),
        p99_us: percentile(&late_us, 0.99),
        max_us: late_us.last().copied().unwrap_or(0),
    })
}

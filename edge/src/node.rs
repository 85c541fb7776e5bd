//! The edge node: the control loop on the bus.

use std::future::Future;
use std::time::{Duration, Instant};

use atmas_proto::bus::{Publisher, Subscription};
use atmas_proto::health::{HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{AutonomyRequest, Counter, NodeKind, RobotState, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio::time::MissedTickBehavior;
use zenoh::Session;

use crate::config::EdgeConfig;
use crate::controller::{Controller, GateCounts};
use crate::{Error, Refused};

/// Runs the edge node on `session` until `shutdown` resolves.
///
/// Each control tick drains the teleop and autonomy queues through the controller's checks,
/// advances the driver and publishes the robot state; the robot's liveliness token lives as long
/// as this function runs.
pub async fn run(
    session: Session,
    config: EdgeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    let mut controller = Controller::new(robot.to_owned(), config.driver.build()?);

    let state = Publisher::<RobotState>::declare(&session, keys.robot(robot, Topic::State)).await?;
    let mut teleop =
        Subscription::<TeleopCommand>::declare(&session, keys.robot(robot, Topic::Teleop), 1024)
            .await?;
    let mut requests =
        Subscription::<AutonomyRequest>::declare(&session, keys.robot(robot, Topic::Autonomy), 64)
            .await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Edge, robot).await?;
    let token = session
        .liveliness()
        .declare_token(keys.robot(robot, Topic::Alive))
        .await
        .map_err(atmas_proto::Error::from)?;
    tracing::info!(%robot, site = keys.site(), rate_hz = config.rate_hz, "edge running");

    let mut control = tokio::time::interval(Duration::from_secs_f64(1.0 / config.rate_hz));
    control.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut published: u64 = 0;
    let mut last_tick = Instant::now();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            _ = control.tick() => {
                while let Some(d) = teleop.try_recv() {
                    if let Err(why) = controller.teleop(&d.msg) {
                        tracing::debug!(seq = d.msg.seq, "teleop refused: {}", why.as_str());
                    }
                }
                while let Some(d) = requests.try_recv() {
                    match controller.autonomy(&d.msg) {
                        Ok(()) => tracing::info!(action = ?d.msg.action, "autonomy request"),
                        Err(why) => tracing::warn!(
                            seq = d.msg.seq, "autonomy request refused: {}", why.as_str()
                        ),
                    }
                }
                let now = Instant::now();
                let dt = now.duration_since(last_tick).as_secs_f64();
                last_tick = now;
                state.put(&controller.tick(dt, now_ns())).await?;
                published += 1;
            }
            _ = report.tick() => {
                let mut counters = vec![counter("state.published", published)];
                counters.extend(teleop.stats().counters("teleop"));
                counters.extend(gate_counters("teleop", controller.teleop_counts()));
                counters.extend(requests.stats().counters("autonomy"));
                counters.extend(gate_counters("autonomy", controller.request_counts()));
                health.publish(counters).await?;
            }
        }
    }
    token.undeclare().await.map_err(atmas_proto::Error::from)?;
    tracing::info!(%robot, "edge stopped");
    Ok(())
}

fn gate_counters(topic: &str, c: GateCounts) -> [Counter; 3] {
    [
        counter(format!("{topic}.accepted"), c.accepted),
        counter(
            format!("{topic}.rejected.{}", Refused::WrongRobot.as_str()),
            c.wrong_robot,
        ),
        counter(
            format!("{topic}.rejected.{}", Refused::StaleSeq.as_str()),
            c.stale_seq,
        ),
    ]
}

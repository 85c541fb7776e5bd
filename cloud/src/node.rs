//! The cloud node on the bus.

use std::future::Future;
use std::time::Duration;

use atmas_proto::bus::{Queryable, Subscription};
use atmas_proto::health::{HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{NodeKind, RegistryRequest, RobotState};
use tokio::time::MissedTickBehavior;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::Error;
use crate::config::CloudConfig;
use crate::registry::Registry;

/// Runs the cloud node on `session` until `shutdown` resolves.
pub async fn run(
    session: Session,
    config: CloudConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let mut states =
        Subscription::<RobotState>::declare(&session, keys.every_robot(Topic::State), 8192).await?;
    // History delivers the tokens of robots that were up before this node.
    let presence = session
        .liveliness()
        .declare_subscriber(keys.every_robot(Topic::Alive))
        .history(true)
        .await
        .map_err(atmas_proto::Error::from)?;
    let mut registry_requests =
        Queryable::<RegistryRequest>::declare(&session, keys.registry(), 64).await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Cloud, &config.id).await?;
    tracing::info!(id = %config.id, site = keys.site(), "cloud running");

    let mut registry = Registry::default();
    let mut key_mismatch: u64 = 0;
    let mut unregistered: u64 = 0;
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            Ok(sample) = presence.recv_async() => {
                let key = sample.key_expr().as_str();
                let Some(robot) = keys.robot_of(key) else {
                    tracing::warn!("liveliness token on unexpected key {key}");
                    continue;
                };
                match sample.kind() {
                    SampleKind::Put => {
                        tracing::info!(%robot, "robot joined");
                        registry.joined(robot);
                    }
                    SampleKind::Delete => {
                        tracing::info!(%robot, "robot left; its state is freed");
                        registry.left(robot);
                    }
                }
            }
            Some(d) = states.recv() => {
                // A state must come from the robot it names, or one robot could pose as another.
                if keys.robot_of(d.key.as_str()) != Some(d.msg.robot.as_str()) {
                    key_mismatch += 1;
                } else if !registry.state(d.msg) {
                    unregistered += 1;
                }
            }
            Some(request) = registry_requests.recv() => {
                if let Err(e) = request.reply(&registry.snapshot()).await {
                    tracing::warn!("registry reply failed: {e}");
                }
            }
            _ = report.tick() => {
                let mut counters = vec![
                    counter("robots.alive", registry.len() as u64),
                    counter("state.rejected.key_mismatch", key_mismatch),
                    counter("state.ignored.no_token", unregistered),
                ];
                counters.extend(states.stats().counters("state"));
                counters.extend(registry_requests.stats().counters("registry"));
                health.publish(counters).await?;
            }
        }
    }
    tracing::info!(id = %config.id, "cloud stopped");
    Ok(())
}

//! The operator node on the bus.

use std::collections::BTreeMap;
use std::future::Future;
use std::time::Duration;

use atmas_proto::bus::{Publisher, Subscription};
use atmas_proto::health::{HealthReporter, counter};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{NodeKind, RobotState, TeleopCommand};
use atmas_proto::time::now_ns;
use tokio::time::{Instant, MissedTickBehavior};
use zenoh::Session;

use crate::Error;
use crate::config::OperatorConfig;
use crate::script::HandScript;

/// Plays a hand script against the wall clock.
#[derive(Debug)]
struct Playback {
    script: HandScript,
    looped: bool,
    started: Instant,
    next: usize,
}

impl Playback {
    /// When the next sample is due, or `None` once a one-shot script is done.
    fn due(&self) -> Option<Instant> {
        let samples = self.script.samples();
        let first = samples[0].t;
        // A one-sample script has no period to loop over; play it once.
        let period = self.script.duration();
        let (lap, index) = if self.looped && period > 0.0 {
            (self.next / samples.len(), self.next % samples.len())
        } else if self.next < samples.len() {
            (0, self.next)
        } else {
            return None;
        };
        let offset = lap as f64 * period + (samples[index].t - first);
        Some(self.started + Duration::from_secs_f64(offset))
    }

    fn take(&mut self) -> crate::script::HandSample {
        let samples = self.script.samples();
        let sample = samples[self.next % samples.len()];
        self.next += 1;
        sample
    }
}

/// Runs the operator node on `session` until `shutdown` resolves.
///
/// It keeps the latest state of every robot of the site and, with a scripted hand, publishes
/// teleop commands to its robot at the script's times.
pub async fn run(
    session: Session,
    config: OperatorConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let mut states =
        Subscription::<RobotState>::declare(&session, keys.every_robot(Topic::State), 4096).await?;
    let teleop =
        Publisher::<TeleopCommand>::declare(&session, keys.robot(&config.robot, Topic::Teleop))
            .await?;
    let health = HealthReporter::declare(&session, &keys, NodeKind::Operator, &config.id).await?;
    let mut playback = config.input.script()?.map(|(script, looped)| Playback {
        script,
        looped,
        started: Instant::now(),
        next: 0,
    });
    tracing::info!(id = %config.id, robot = %config.robot, "operator running");

    // Starting from the clock in µs keeps a restarted operator's sequence above its last run.
    let mut seq = now_ns() / 1_000;
    let mut sent: u64 = 0;
    let mut latest: BTreeMap<String, RobotState> = BTreeMap::new();
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        let due = playback.as_ref().and_then(Playback::due);
        tokio::select! {
            () = &mut shutdown => break,
            Some(d) = states.recv() => {
                if keys.robot_of(d.key.as_str()) == Some(d.msg.robot.as_str()) {
                    latest.insert(d.msg.robot.clone(), d.msg);
                }
            }
            () = sleep_until(due), if due.is_some() => {
                if let Some(p) = playback.as_mut() {
                    let sample = p.take();
                    seq += 1;
                    teleop
                        .put(&TeleopCommand {
                            robot: config.robot.clone(),
                            seq,
                            stamp_ns: now_ns(),
                            hand: sample.hand,
                            clutch: sample.clutch,
                            grip: false,
                        })
                        .await?;
                    sent += 1;
                }
            }
            _ = report.tick() => {
                let mut counters = vec![
                    counter("robots.known", latest.len() as u64),
                    counter("teleop.sent", sent),
                ];
                counters.extend(states.stats().counters("state"));
                health.publish(counters).await?;
            }
        }
    }
    tracing::info!(id = %config.id, "operator stopped");
    Ok(())
}

async fn sleep_until(due: Option<Instant>) {
    if let Some(at) = due {
        tokio::time::sleep_until(at).await;
    }
}

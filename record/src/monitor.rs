//! A running site at a glance, a line a second: each robot's latest state and prediction, and
//! each node's health in a few of its counts (what `atmas up` prints while it runs).

use std::collections::BTreeMap;
use std::future::Future;
use std::time::{Duration, Instant};

use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{IntentUpdate, NodeHealth, NodeKind, RobotState};
use zenoh::Session;

use crate::Result;

/// What was last heard of each robot and node.
#[derive(Debug, Default)]
pub struct Glance {
    robots: BTreeMap<String, RobotState>,
    beliefs: BTreeMap<String, IntentUpdate>,
    nodes: BTreeMap<(u8, String), NodeHealth>,
}

impl Glance {
    /// A robot's state.
    pub fn state(&mut self, state: RobotState) {
        self.robots.insert(state.robot.clone(), state);
    }

    /// A robot's prediction.
    pub fn intent(&mut self, intent: IntentUpdate) {
        self.beliefs.insert(intent.robot.clone(), intent);
    }

    /// A node's health.
    pub fn health(&mut self, health: NodeHealth) {
        self.nodes
            .insert((health.kind as u8, health.id.clone()), health);
    }

    /// The line for `elapsed_s` into the run.
    pub fn line(&self, elapsed_s: f64) -> String {
        let mut line = format!("[{elapsed_s:>6.1} s]");
        for s in self.robots.values() {
            let [x, y, z] = s.ee.position;
            line += &format!(
                " {} #{} {:?} ee=({x:.3},{y:.3},{z:.3})",
                s.robot, s.seq, s.mode
            );
            if let Some(i) = self.beliefs.get(&s.robot) {
                let p: Vec<String> = i
                    .beliefs
                    .iter()
                    .map(|b| format!("{}:{:.2}", b.goal, b.probability))
                    .collect();
                line += &format!(
                    " goal {} ({:.0} %) [{}] lib v{}",
                    i.predicted.map_or("-".into(), |g| g.to_string()),
                    i.confidence * 100.0,
                    p.join(" "),
                    i.library_version
                );
            }
            line += " |";
        }
        for h in self.nodes.values() {
            line += &format!(" {}", summary(h));
        }
        line
    }
}

fn summary(h: &NodeHealth) -> String {
    match h.kind {
        NodeKind::Edge => format!(
            "edge {}: {} states, teleop {} ok/{} refused;",
            h.id,
            h.counter("state.published"),
            h.counter("teleop.accepted"),
            h.counter_sum("teleop.rejected."),
        ),
        NodeKind::Cloud => format!(
            "cloud {}: {} robot(s) alive, {} states;",
            h.id,
            h.counter("robots.alive"),
            h.counter("state.received")
        ),
        NodeKind::Operator => format!(
            "operator {}: {} teleop sent, {} robot(s) seen;",
            h.id,
            h.counter("teleop.sent"),
            h.counter("robots.known")
        ),
    }
}

/// Prints the site's line once a second until `stop`.
pub async fn print_lines(
    session: &Session,
    keys: &Keys,
    stop: impl Future<Output = ()>,
) -> Result<()> {
    let mut states = Subscription::declare(session, keys.every_port(port::STATE), 4096).await?;
    let mut health = Subscription::declare(session, keys.every_health_port(), 256).await?;
    let mut intents = Subscription::declare(session, keys.every_port(port::INTENT), 4096).await?;
    let mut glance = Glance::default();
    let started = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tokio::pin!(stop);
    loop {
        tokio::select! {
            () = &mut stop => return Ok(()),
            Some(d) = states.recv() => glance.state(d.msg),
            Some(d) = health.recv() => glance.health(d.msg),
            Some(d) = intents.recv() => glance.intent(d.msg),
            _ = tick.tick() => println!("{}", glance.line(started.elapsed().as_secs_f64())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use atmas_proto::msg::{Counter, GoalBelief};

    #[test]
    fn the_line_names_each_robot_its_prediction_and_each_nodes_counts() {
        let mut g = Glance::default();
        assert_eq!(g.line(0.0), "[   0.0 s]");
        g.state(atmas_testkit::robot_state("panda-1").seq(7).build());
        g.intent(IntentUpdate {
            robot: "panda-1".into(),
            seq: 1,
            state_seq: 7,
            state_stamp_ns: 0,
            library_version: 3,
            beliefs: vec![
                GoalBelief {
                    goal: 1,
                    probability: 0.25,
                    cost: 0.0,
                },
                GoalBelief {
                    goal: 2,
                    probability: 0.75,
                    cost: 0.0,
                },
            ],
            predicted: Some(2),
            confidence: 0.75,
        });
        g.health(NodeHealth {
            kind: NodeKind::Cloud,
            id: "cloud".into(),
            stamp_ns: 0,
            uptime_s: 1.0,
            counters: vec![Counter {
                name: "robots.alive".into(),
                value: 1,
            }],
        });
        let line = g.line(12.34);
        assert_eq!(
            line,
            "[  12.3 s] panda-1 #7 Idle ee=(0.300,0.000,0.450) goal 2 (75 %) [1:0.25 2:0.75] lib v3 | \
             cloud cloud: 1 robot(s) alive, 0 states;"
        );
    }
}

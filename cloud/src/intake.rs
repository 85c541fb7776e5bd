//! The robots' states on their way to inference: one bounded lane per registered robot,
//! served in turn.
//!
//! A single queue for every robot is first come, first served: a robot that sends fifty
//! times its rate fills it, and every other robot's states wait behind its flood or are
//! dropped with it. Here each robot's states queue in a lane of their own, a full lane drops
//! its own oldest, and the node takes one state from each waiting robot in turn, so a robot
//! gets its share of the node however much the others send.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use atmas_proto::bus::{Delivery, Listener, SubscriptionStats};
use atmas_proto::health::Counted;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::RobotState;
use tokio::sync::Notify;
use zenoh::Session;

use crate::Error;

/// States held per robot: a few wake-ups' worth at a robot's rate. Inference needs the
/// newest, so a lane that fills keeps those.
pub(crate) const LANE_DEPTH: usize = 64;

/// The lanes, filled by the subscription's callback and emptied by the node.
#[derive(Debug)]
pub(crate) struct Intake {
    shared: Arc<Shared>,
    listener: Listener<RobotState>,
}

#[derive(Debug, Default)]
struct Shared {
    lanes: Mutex<Lanes>,
    waiting: Notify,
    /// States of robots with no lane (no token): dropped before they queue.
    unregistered: AtomicU64,
}

impl Shared {
    fn lanes(&self) -> MutexGuard<'_, Lanes> {
        // Nothing in a lane's bookkeeping panics midway; a poisoned lock holds whole lanes.
        self.lanes.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Intake {
    /// Subscribes to every robot's state. A robot's states are taken once its lane is
    /// [opened](Intake::open).
    pub(crate) async fn declare(session: &Session, keys: &Keys) -> Result<Self, Error> {
        let shared = Arc::new(Shared::default());
        let filling = Arc::clone(&shared);
        let keys = keys.clone();
        let listener =
            Listener::declare_keyed(session, keys.every_port(port::STATE), move |key, msg| {
                let Some(robot) = keys.robot_of(key.as_str()) else {
                    return true;
                };
                let d = Delivery {
                    key: key.clone(),
                    msg,
                };
                match filling.lanes().push(robot, d) {
                    Pushed::Unregistered => {
                        filling.unregistered.fetch_add(1, Ordering::Relaxed);
                        true
                    }
                    Pushed::First => {
                        filling.waiting.notify_one();
                        true
                    }
                    Pushed::Queued => true,
                    Pushed::Overflowed => false,
                }
            })
            .await?;
        Ok(Self { shared, listener })
    }

    /// Takes `robot`'s states from now on.
    pub(crate) fn open(&self, robot: &str) {
        self.shared.lanes().open(robot);
    }

    /// Drops `robot`'s lane and what waits in it.
    pub(crate) fn close(&self, robot: &str) {
        self.shared.lanes().close(robot);
    }

    /// Resolves once a state waits, or soon after one did (a wake-up may be spare).
    pub(crate) async fn waiting(&self) {
        self.shared.waiting.notified().await;
    }

    /// Moves up to `most` states into `out`, one robot after another; if states are left
    /// over, the next [`Intake::waiting`] resolves at once.
    pub(crate) fn take(&self, out: &mut Vec<Delivery<RobotState>>, most: usize) {
        let left = {
            let mut lanes = self.shared.lanes();
            lanes.take(out, most);
            lanes.turns.len()
        };
        if left > 0 {
            self.shared.waiting.notify_one();
        }
    }

    /// States dropped as from a robot with no token, since the last call.
    pub(crate) fn take_unregistered(&self) -> u64 {
        self.shared.unregistered.swap(0, Ordering::Relaxed)
    }
}

impl Counted for Intake {
    fn receive_stats(&self) -> Arc<SubscriptionStats> {
        self.listener.stats()
    }
}

/// What became of a state offered to the lanes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pushed {
    /// Its robot has no lane.
    Unregistered,
    /// Queued in an empty lane: the robot is waiting now.
    First,
    /// Queued behind others of its robot.
    Queued,
    /// Queued in a full lane, whose oldest state was dropped for it.
    Overflowed,
}

#[derive(Debug)]
struct Lane {
    states: VecDeque<Delivery<RobotState>>,
    /// Tells this lane's turns from those of an earlier lane of the same robot, closed with
    /// a turn still queued.
    generation: u64,
}

/// Every registered robot's lane, and the order waiting robots are served in.
#[derive(Debug, Default)]
struct Lanes {
    lanes: HashMap<Box<str>, Lane>,
    /// Robots with states waiting, each once, in the order they are served.
    turns: VecDeque<(Box<str>, u64)>,
    generations: u64,
}

impl Lanes {
    fn open(&mut self, robot: &str) {
        if !self.lanes.contains_key(robot) {
            self.generations += 1;
            let lane = Lane {
                states: VecDeque::new(),
                generation: self.generations,
            };
            self.lanes.insert(robot.into(), lane);
        }
    }

    fn close(&mut self, robot: &str) {
        // Its turn, if queued, is skipped when it comes up.
        self.lanes.remove(robot);
    }

    fn push(&mut self, robot: &str, d: Delivery<RobotState>) -> Pushed {
        let Some(lane) = self.lanes.get_mut(robot) else {
            return Pushed::Unregistered;
        };
        let pushed = if lane.states.is_empty() {
            self.turns.push_back((robot.into(), lane.generation));
            Pushed::First
        } else if lane.states.len() >= LANE_DEPTH {
            lane.states.pop_front();
            Pushed::Overflowed
        } else {
            Pushed::Queued
        };
        lane.states.push_back(d);
        pushed
    }

    fn take(&mut self, out: &mut Vec<Delivery<RobotState>>, most: usize) {
        let mut taken = 0;
        while taken < most
            && let Some((robot, generation)) = self.turns.pop_front()
        {
            let Some(lane) = self
                .lanes
                .get_mut(&robot)
                .filter(|l| l.generation == generation)
            else {
                continue;
            };
            if let Some(d) = lane.states.pop_front() {
                out.push(d);
                taken += 1;
            }
            if !lane.states.is_empty() {
                self.turns.push_back((robot, generation));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use zenoh::key_expr::KeyExpr;

    fn state(robot: &str, seq: u64) -> Delivery<RobotState> {
        let keys = Keys::new("lab").expect("a site");
        let key = keys.robot(robot, atmas_proto::keys::Topic::State);
        Delivery {
            key: KeyExpr::try_from(key).expect("a key"),
            msg: atmas_testkit::robot_state(robot).seq(seq).build(),
        }
    }

    fn taken(lanes: &mut Lanes, most: usize) -> Vec<(String, u64)> {
        let mut out = Vec::new();
        lanes.take(&mut out, most);
        out.into_iter().map(|d| (d.msg.robot, d.msg.seq)).collect()
    }

    #[test]
    fn a_flooding_robot_gets_one_turn_in_each_round_like_the_rest() {
        let mut lanes = Lanes::default();
        for r in ["flood", "a", "b"] {
            lanes.open(r);
        }
        for seq in 1..=1_000 {
            lanes.push("flood", state("flood", seq));
        }
        assert_eq!(lanes.push("a", state("a", 1)), Pushed::First);
        assert_eq!(lanes.push("a", state("a", 2)), Pushed::Queued);
        lanes.push("b", state("b", 1));
        let first = taken(&mut lanes, 5);
        // The flood's newest LANE_DEPTH states are what is left of it.
        let oldest = 1_000 - LANE_DEPTH as u64 + 1;
        assert_eq!(
            first,
            [
                ("flood".into(), oldest),
                ("a".into(), 1),
                ("b".into(), 1),
                ("flood".into(), oldest + 1),
                ("a".into(), 2),
            ]
        );
        let rest = taken(&mut lanes, usize::MAX);
        assert_eq!(rest.len(), LANE_DEPTH - 2);
        assert!(rest.iter().all(|(r, _)| r == "flood"));
        assert!(lanes.turns.is_empty());
    }

    #[test]
    fn a_full_lane_drops_its_own_oldest() {
        let mut lanes = Lanes::default();
        lanes.open("r");
        let pushed: Vec<Pushed> = (1..=LANE_DEPTH as u64 + 2)
            .map(|seq| lanes.push("r", state("r", seq)))
            .collect();
        assert_eq!(pushed[0], Pushed::First);
        assert_eq!(pushed[LANE_DEPTH - 1], Pushed::Queued);
        assert_eq!(pushed[LANE_DEPTH..], [Pushed::Overflowed; 2]);
        let seqs: Vec<u64> = taken(&mut lanes, usize::MAX)
            .into_iter()
            .map(|(_, s)| s)
            .collect();
        assert_eq!(seqs, (3..=LANE_DEPTH as u64 + 2).collect::<Vec<_>>());
    }

    #[test]
    fn a_robot_without_a_lane_queues_nothing_and_a_closed_lane_loses_its_turn() {
        let mut lanes = Lanes::default();
        assert_eq!(lanes.push("r", state("r", 1)), Pushed::Unregistered);
        lanes.open("r");
        lanes.push("r", state("r", 2));
        lanes.close("r");
        lanes.open("r");
        lanes.push("r", state("r", 3));
        // The first lane's turn is still queued: it is skipped, and the new lane's state
        // comes once, not twice.
        assert_eq!(lanes.turns.len(), 2);
        assert_eq!(taken(&mut lanes, usize::MAX), [("r".into(), 3)]);
        assert!(lanes.turns.is_empty());
    }
}

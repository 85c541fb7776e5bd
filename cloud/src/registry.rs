//! The registry of robots the cloud serves, fed by their state streams and liveliness tokens.

use std::collections::HashMap;

use atmas_proto::msg::{RegistrySnapshot, RobotEntry, RobotState};

use crate::inference::Tracker;
use crate::trial::Trace;

/// Per-robot bookkeeping.
#[derive(Debug, Default)]
pub struct Robot {
    /// States received.
    pub states: u64,
    /// Its latest state.
    pub latest: Option<RobotState>,
    /// Its inference, once a library is there to infer with.
    pub tracker: Option<Tracker>,
    /// The study trial under way on it, if one is.
    pub trial: Option<Trace>,
    /// The stamp of the latest trial start taken for it, Unix ns: a start is taken only
    /// after it, so a replayed one cannot restart a live predictor.
    pub trial_stamp_ns: u64,
}

/// Robots by id. Membership is the liveliness token: a robot is registered while its token is
/// present, and its states update it only then, so a state still in flight when the token goes
/// cannot bring a robot back.
#[derive(Debug, Default)]
pub struct Registry {
    // Looked up once per state: hashed, as ordered look-ups at a thousand robots cost a few
    // per cent of the node's time.
    robots: HashMap<String, Robot>,
}

impl Registry {
    /// A robot's token appeared.
    pub fn joined(&mut self, robot: &str) {
        self.robots.entry(robot.to_owned()).or_default();
    }

    /// A robot's token went: its state is freed.
    pub fn left(&mut self, robot: &str) -> Option<Robot> {
        self.robots.remove(robot)
    }

    /// A state arrived: the robot, updated, or `None` (and nothing kept) if it has no token.
    pub fn state(&mut self, state: RobotState) -> Option<&mut Robot> {
        let robot = self.robots.get_mut(&state.robot)?;
        robot.states += 1;
        robot.latest = Some(state);
        Some(robot)
    }

    /// Every robot, for a library swap.
    pub fn robots_mut(&mut self) -> impl Iterator<Item = &mut Robot> {
        self.robots.values_mut()
    }

    /// The robot `id`, if registered.
    pub fn get(&self, id: &str) -> Option<&Robot> {
        self.robots.get(id)
    }

    /// The robot `id`, if registered, to change.
    pub fn get_mut(&mut self, id: &str) -> Option<&mut Robot> {
        self.robots.get_mut(id)
    }

    /// Number of robots registered.
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether no robot is registered.
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// The registry as the protocol reports it, robots in the order of their ids.
    pub fn snapshot(&self) -> RegistrySnapshot {
        let mut robots: Vec<RobotEntry> = self
            .robots
            .iter()
            .map(|(id, r)| RobotEntry {
                robot: id.clone(),
                states: r.states,
                last_seq: r.latest.as_ref().map_or(0, |s| s.seq),
            })
            .collect();
        robots.sort_unstable_by(|a, b| a.robot.cmp(&b.robot));
        RegistrySnapshot { robots }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(robot: &str, seq: u64) -> RobotState {
        atmas_testkit::robot_state(robot).seq(seq).build()
    }

    #[test]
    fn join_stream_leave() {
        let mut r = Registry::default();
        assert!(
            r.state(state("b", 1)).is_none(),
            "no token, no registration"
        );
        r.joined("a");
        assert!(r.state(state("a", 7)).is_some());
        r.joined("a");
        let snap = r.snapshot();
        assert_eq!(snap.robots.len(), 1);
        assert_eq!(snap.get("a").map(|e| (e.states, e.last_seq)), Some((1, 7)));
        assert!(r.left("a").is_some());
        assert!(
            r.state(state("a", 8)).is_none(),
            "a late state does not bring it back"
        );
        assert!(r.is_empty());
    }

    #[test]
    fn snapshot_lists_robots_by_id() {
        let mut r = Registry::default();
        for id in ["c", "a", "b"] {
            r.joined(id);
        }
        let ids: Vec<String> = r.snapshot().robots.into_iter().map(|e| e.robot).collect();
        assert_eq!(ids, ["a", "b", "c"]);
    }
}

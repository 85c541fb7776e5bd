//! The registry of robots the cloud serves, fed by their state streams and liveliness tokens.

use std::collections::BTreeMap;

use atmas_proto::msg::{RegistrySnapshot, RobotEntry, RobotState};

/// Per-robot bookkeeping; later capabilities hang each robot's inference state here.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// Its liveliness token is present.
    pub alive: bool,
    /// States received.
    pub states: u64,
    /// Its latest state.
    pub latest: Option<RobotState>,
}

/// Robots by id.
#[derive(Debug, Default)]
pub struct Registry {
    robots: BTreeMap<String, Robot>,
}

impl Registry {
    /// A robot's token appeared.
    pub fn joined(&mut self, robot: &str) {
        self.entry(robot).alive = true;
    }

    /// A robot's token went: its state is freed.
    pub fn left(&mut self, robot: &str) -> Option<Robot> {
        self.robots.remove(robot)
    }

    /// A state arrived. A robot that streams before its token is seen is registered, not
    /// alive, until the token shows up.
    pub fn state(&mut self, state: RobotState) {
        let robot = self.entry(&state.robot);
        robot.states += 1;
        robot.latest = Some(state);
    }

    fn entry(&mut self, robot: &str) -> &mut Robot {
        self.robots.entry(robot.to_owned()).or_insert(Robot {
            alive: false,
            states: 0,
            latest: None,
        })
    }

    /// The robot `id`, if registered.
    pub fn get(&self, id: &str) -> Option<&Robot> {
        self.robots.get(id)
    }

    /// Number of robots registered.
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether no robot is registered.
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// Number of robots whose token is present.
    pub fn alive(&self) -> usize {
        self.robots.values().filter(|r| r.alive).count()
    }

    /// The registry as the protocol reports it.
    pub fn snapshot(&self) -> RegistrySnapshot {
        RegistrySnapshot {
            robots: self
                .robots
                .iter()
                .map(|(id, r)| RobotEntry {
                    robot: id.clone(),
                    alive: r.alive,
                    states: r.states,
                    last_seq: r.latest.as_ref().map_or(0, |s| s.seq),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use atmas_proto::msg::{Autonomy, ControlMode, Gripper, Pose};

    fn state(robot: &str, seq: u64) -> RobotState {
        RobotState {
            robot: robot.into(),
            seq,
            stamp_ns: 0,
            joints: vec![],
            ee: Pose::at([0.0; 3]),
            gripper: Gripper {
                opening: 1.0,
                holding: None,
            },
            mode: ControlMode::Idle,
            autonomy: Autonomy::Off,
            teleop_seq: 0,
        }
    }

    #[test]
    fn join_stream_leave() {
        let mut r = Registry::default();
        r.state(state("b", 1));
        r.joined("a");
        r.state(state("a", 7));
        let snap = r.snapshot();
        assert_eq!(snap.robots.len(), 2);
        assert_eq!(
            snap.get("a").map(|e| (e.alive, e.last_seq)),
            Some((true, 7))
        );
        assert_eq!(snap.get("b").map(|e| e.alive), Some(false));
        assert_eq!(r.alive(), 1);
        assert!(r.left("a").is_some());
        assert!(r.get("a").is_none());
        assert_eq!(r.len(), 1);
    }
}

//! The edge's decision logic, free of I/O: which commands are accepted, which mode the arm is in,
//! and the state it reports each tick.

use atmas_proto::msg::{
    Autonomy, AutonomyAction, AutonomyRequest, ControlMode, RobotState, TeleopCommand,
};

use crate::driver::Driver;

/// Why a command was refused; each has its own counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The command names another robot.
    WrongRobot,
    /// Its sequence number is not above the last accepted one.
    StaleSeq,
}

impl Refused {
    /// Counter suffix.
    pub const fn as_str(self) -> &'static str {
        match self {
            Refused::WrongRobot => "wrong_robot",
            Refused::StaleSeq => "stale_seq",
        }
    }
}

/// Counts of accepted and refused commands on one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Commands accepted.
    pub accepted: u64,
    /// Refused for naming another robot.
    pub wrong_robot: u64,
    /// Refused for an old sequence number.
    pub stale_seq: u64,
}

/// Admits commands for one robot in strictly increasing sequence order.
#[derive(Debug, Clone, Default)]
struct Gate {
    last_seq: u64,
    counts: GateCounts,
}

impl Gate {
    fn admit(&mut self, own: &str, robot: &str, seq: u64) -> Result<(), Refused> {
        let verdict = if robot != own {
            Err(Refused::WrongRobot)
        } else if seq <= self.last_seq {
            Err(Refused::StaleSeq)
        } else {
            Ok(())
        };
        match verdict {
            Ok(()) => {
                self.last_seq = seq;
                self.counts.accepted += 1;
            }
            Err(Refused::WrongRobot) => self.counts.wrong_robot += 1,
            Err(Refused::StaleSeq) => self.counts.stale_seq += 1,
        }
        verdict
    }
}

/// One robot's control state.
#[derive(Debug)]
pub struct Controller {
    robot: String,
    driver: Box<dyn Driver>,
    seq: u64,
    estopped: bool,
    autonomy: Autonomy,
    teleop: Gate,
    requests: Gate,
}

impl Controller {
    /// A controller for `robot` driving `driver`.
    pub fn new(robot: String, driver: Box<dyn Driver>) -> Self {
        Self {
            robot,
            driver,
            seq: 0,
            estopped: false,
            autonomy: Autonomy::Off,
            teleop: Gate::default(),
            requests: Gate::default(),
        }
    }

    /// Takes a teleop command, or says why not.
    pub fn teleop(&mut self, cmd: &TeleopCommand) -> Result<(), Refused> {
        self.teleop.admit(&self.robot, &cmd.robot, cmd.seq)
    }

    /// Takes an autonomy request, or says why not.
    pub fn autonomy(&mut self, req: &AutonomyRequest) -> Result<(), Refused> {
        self.requests.admit(&self.robot, &req.robot, req.seq)?;
        match req.action {
            AutonomyAction::EStop => {
                self.estopped = true;
                self.autonomy = Autonomy::Off;
                tracing::warn!(robot = %self.robot, "emergency stop");
            }
            AutonomyAction::ClearEStop => {
                if self.estopped {
                    tracing::info!(robot = %self.robot, "emergency stop cleared");
                }
                self.estopped = false;
            }
            AutonomyAction::Revoke => self.autonomy = Autonomy::Off,
            AutonomyAction::Grant => {
                let reason = if self.estopped {
                    "the robot is emergency-stopped"
                } else if !self.driver.commandable() {
                    "this robot driver replays a recording and cannot execute a pick"
                } else {
                    "no autonomous executor runs on this edge"
                };
                tracing::info!(robot = %self.robot, "autonomy refused: {reason}");
                self.autonomy = Autonomy::Refused {
                    reason: reason.into(),
                };
            }
        }
        Ok(())
    }

    /// Advances the arm by `dt` seconds (frozen while emergency-stopped) and reports its state.
    pub fn tick(&mut self, dt: f64, now_ns: u64) -> RobotState {
        let m = self.driver.step(if self.estopped { 0.0 } else { dt });
        self.seq += 1;
        RobotState {
            robot: self.robot.clone(),
            seq: self.seq,
            stamp_ns: now_ns,
            joints: m.joints,
            ee: m.ee,
            gripper: m.gripper,
            mode: if self.estopped {
                ControlMode::EStop
            } else {
                self.driver.mode()
            },
            autonomy: self.autonomy.clone(),
            teleop_seq: self.teleop.last_seq,
        }
    }

    /// Teleop command counts.
    pub fn teleop_counts(&self) -> GateCounts {
        self.teleop.counts
    }

    /// Autonomy request counts.
    pub fn request_counts(&self) -> GateCounts {
        self.requests.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{Replay, SHIPPED_REACH};
    use atmas_proto::msg::Pose;

    fn controller() -> Controller {
        let replay = Replay::from_csv(SHIPPED_REACH, true).expect("shipped asset");
        Controller::new("r1".into(), Box::new(replay))
    }

    fn teleop(robot: &str, seq: u64) -> TeleopCommand {
        TeleopCommand {
            robot: robot.into(),
            seq,
            stamp_ns: 0,
            hand: Pose::at([0.0; 3]),
            clutch: true,
        }
    }

    fn request(seq: u64, action: AutonomyAction) -> AutonomyRequest {
        AutonomyRequest {
            robot: "r1".into(),
            seq,
            stamp_ns: 0,
            action,
        }
    }

    #[test]
    fn teleop_gate_refuses_other_robots_and_old_sequences() {
        let mut c = controller();
        assert_eq!(c.teleop(&teleop("r1", 5)), Ok(()));
        assert_eq!(c.teleop(&teleop("r2", 6)), Err(Refused::WrongRobot));
        assert_eq!(c.teleop(&teleop("r1", 5)), Err(Refused::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 4)), Err(Refused::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 9)), Ok(()));
        let counts = c.teleop_counts();
        assert_eq!(
            (counts.accepted, counts.wrong_robot, counts.stale_seq),
            (2, 1, 2)
        );
        assert_eq!(c.tick(0.002, 1).teleop_seq, 9);
    }

    #[test]
    fn estop_freezes_the_arm_until_cleared() {
        let mut c = controller();
        let before = c.tick(0.5, 1).ee.position;
        let moving = c.tick(0.5, 1).ee.position;
        assert_ne!(before, moving, "the replay moves");
        c.autonomy(&request(1, AutonomyAction::EStop))
            .expect("admitted");
        let a = c.tick(0.5, 2);
        let b = c.tick(0.5, 3);
        assert_eq!(a.mode, ControlMode::EStop);
        assert_eq!(a.ee.position, moving);
        assert_eq!(b.ee.position, moving);
        c.autonomy(&request(2, AutonomyAction::ClearEStop))
            .expect("admitted");
        let c2 = c.tick(0.5, 4);
        assert_eq!(c2.mode, ControlMode::Replay);
        assert_ne!(c2.ee.position, b.ee.position);
    }

    #[test]
    fn a_grant_on_a_replay_is_refused_with_a_reason() {
        let mut c = controller();
        c.autonomy(&request(1, AutonomyAction::Grant))
            .expect("admitted");
        match c.tick(0.002, 1).autonomy {
            Autonomy::Refused { reason } => assert!(reason.contains("replays")),
            other => panic!("expected a refusal, got {other:?}"),
        }
        c.autonomy(&request(2, AutonomyAction::Revoke))
            .expect("admitted");
        assert_eq!(c.tick(0.002, 2).autonomy, Autonomy::Off);
    }
}

//! Whether a trial's item is in the bin, as far as the robot's states tell.
//!
//! The simulator's world report says so. A robot without one (a real arm under ros2_control
//! senses nothing of its items) tells only what its own picks did: there, a pick of the target
//! that ran through its release to its end, with no stop or hold on the way, counts as placed,
//! on the robot's word. A teleoperated pick on such a robot cannot be told from its states and
//! never counts: its trials run to their time limit.

use atmas_proto::msg::{Autonomy, ControlMode, GoalId, PickPhase, RobotState};

/// A trial's target, watched state by state.
#[derive(Debug)]
pub(crate) struct Placed {
    target: GoalId,
    /// The robot's pick of the target is releasing it over the bin.
    releasing: bool,
}

impl Placed {
    pub(crate) fn new(target: GoalId) -> Self {
        Self {
            target,
            releasing: false,
        }
    }

    /// Notes `state`: whether the target is in the bin by then.
    pub(crate) fn saw(&mut self, state: &RobotState) -> bool {
        if let Some(world) = &state.world {
            return world.in_bin.contains(&self.target);
        }
        match &state.autonomy {
            Autonomy::Executing { goal, phase } => {
                self.releasing = *goal == self.target && *phase == PickPhase::Release;
                false
            }
            Autonomy::Refused { .. } => {
                self.releasing = false;
                false
            }
            Autonomy::Off => {
                let done = self.releasing
                    && !matches!(state.mode, ControlMode::EStop | ControlMode::Hold(_));
                self.releasing = false;
                done
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use atmas_proto::msg::{HoldReason, WorldReport};
    use atmas_testkit::robot_state;

    fn state(autonomy: Autonomy, mode: ControlMode) -> RobotState {
        let mut s = robot_state("panda-1").mode(mode).build();
        s.autonomy = autonomy;
        s.world = None;
        s
    }

    fn executing(goal: GoalId, phase: PickPhase) -> RobotState {
        state(Autonomy::Executing { goal, phase }, ControlMode::Autonomous)
    }

    #[test]
    fn the_simulators_world_decides_where_there_is_one() {
        let mut placed = Placed::new(3);
        let mut s = state(Autonomy::Off, ControlMode::Idle);
        s.world = Some(WorldReport {
            collisions: 0,
            in_bin: vec![3],
        });
        assert!(placed.saw(&s));
        s.world = Some(WorldReport {
            collisions: 0,
            in_bin: vec![1],
        });
        assert!(!placed.saw(&s));
    }

    #[test]
    fn without_a_world_a_pick_of_the_target_run_to_its_end_counts_and_nothing_else() {
        let mut placed = Placed::new(3);
        assert!(!placed.saw(&executing(3, PickPhase::ToBin)));
        assert!(!placed.saw(&executing(3, PickPhase::Release)));
        assert!(placed.saw(&state(Autonomy::Off, ControlMode::Idle)));
        // Stopped while releasing: not on the robot's word.
        let mut stopped = Placed::new(3);
        stopped.saw(&executing(3, PickPhase::Release));
        assert!(!stopped.saw(&state(Autonomy::Off, ControlMode::EStop)));
        assert!(
            !stopped.saw(&state(Autonomy::Off, ControlMode::Idle)),
            "once only"
        );
        let mut held = Placed::new(3);
        held.saw(&executing(3, PickPhase::Release));
        assert!(!held.saw(&state(
            Autonomy::Off,
            ControlMode::Hold(HoldReason::SupervisorLost)
        )));
        // Another item's pick, and a pick given up before its release.
        let mut other = Placed::new(3);
        other.saw(&executing(1, PickPhase::Release));
        assert!(!other.saw(&state(Autonomy::Off, ControlMode::Idle)));
        let mut revoked = Placed::new(3);
        revoked.saw(&executing(3, PickPhase::ToBin));
        assert!(!revoked.saw(&state(Autonomy::Off, ControlMode::Teleop)));
    }
}

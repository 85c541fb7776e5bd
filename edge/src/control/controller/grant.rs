//! A grant of autonomy, from the request to the pick: the arm stops following the hand and
//! comes to rest, the pick for the predicted item is planned from there and checked off the
//! loop, and then it starts, or the grant is refused with the reason.

use atmas_proto::msg::{Autonomy, Origin};

use super::{Controller, Supervisor, bounded, max_difference};
use crate::control::executor::Pick;
use crate::control::refusal::GrantRefusal;
use crate::control::servo::Servo;
use crate::sim::world::World;

/// A grant's pick, to be checked against the world off the control loop.
#[derive(Debug)]
pub struct PickCheck {
    pick: Pick,
    servo: Servo,
    joints: Vec<f64>,
    world: World,
    dt: f64,
    trial: u64,
}

impl PickCheck {
    /// Runs the whole pick through the servo against the world.
    pub fn run(mut self) -> CheckedPick {
        let result = self
            .pick
            .validate(&mut self.servo, &self.joints, &self.world, self.dt)
            .map(|()| self.pick);
        CheckedPick {
            result,
            joints: self.joints,
            trial: self.trial,
        }
    }
}

/// The outcome of a [`PickCheck`].
#[derive(Debug)]
pub struct CheckedPick {
    result: Result<Pick, GrantRefusal>,
    /// The joints the pick starts from.
    joints: Vec<f64>,
    /// The trial it was planned in.
    trial: u64,
}

/// How long a grant waits for an arm with inertia to come to rest before it is refused, s: a
/// held arm decelerates from full speed in a fraction of it.
const SETTLE_TIMEOUT_S: f64 = 1.0;

/// How far an arm's rest pose may be from its command for it to count as at rest, rad.
const AT_REST_RAD: f64 = 1e-6;

impl Controller {
    /// Takes a grant from `origin`: the check of its pick, to run off the loop, if the arm is
    /// at rest; none while a pick or a check is under way, or while the arm comes to rest (the
    /// check then comes from [`Controller::take_check`]), or if it is refused.
    pub(super) fn grant(&mut self, origin: &Origin) -> Option<PickCheck> {
        if self.per_trial.pick.is_some()
            || self.per_trial.checking.is_some()
            || self.per_trial.settling.is_some()
        {
            return None;
        }
        if !self.arm_at_rest() {
            // Planned from a moving arm, the pick would start from where the arm was.
            self.per_trial.settling = Some((origin.clone(), self.clock));
            return None;
        }
        match self.plan_pick() {
            Ok(check) => {
                self.per_trial.checking = Some(origin.clone());
                Some(check)
            }
            Err(reason) => {
                self.refuse_grant(reason);
                None
            }
        }
    }

    /// Starts the pick whose check came back clean, or refuses the grant with the reason.
    pub fn checked(&mut self, outcome: CheckedPick) {
        if outcome.trial != self.trial {
            // Its world is gone; the reset already cleared the request.
            return;
        }
        let Some(origin) = self.per_trial.checking.take() else {
            // A stop or a takeover came first.
            return;
        };
        let result = outcome.result.and_then(|pick| {
            if self.estop.stopped() {
                return Err(GrantRefusal::EStoppedWhileChecked);
            }
            let moved = self.driver.arm().map_or(f64::INFINITY, |arm| {
                max_difference(arm.rest(), &outcome.joints)
            });
            if moved > 1e-3 {
                return Err(GrantRefusal::MovedWhileChecked);
            }
            Ok(pick)
        });
        match result {
            Ok(pick) => {
                tracing::info!(
                    robot = %self.robot, goal = pick.goal(), station = %origin.station,
                    seconds = pick.duration(), "autonomous pick started"
                );
                self.counts.picks_started += 1;
                self.per_trial.autonomy = Autonomy::Executing {
                    goal: pick.goal(),
                    phase: pick.phase(),
                };
                self.per_trial.hold = None;
                self.per_trial.mapping.release();
                self.per_trial.pick = Some(pick);
                // The granting station supervises; the pick gets one timeout from its start.
                self.per_trial.supervisor = Some(Supervisor {
                    origin,
                    heard: self.clock,
                    heard_since_tick: true,
                });
            }
            Err(reason) => self.refuse_grant(reason),
        }
    }

    pub(super) fn refuse_grant(&mut self, refusal: GrantRefusal) {
        tracing::info!(robot = %self.robot, "autonomy refused: {refusal}");
        let reason = bounded(refusal.to_string());
        self.grant_refusal = Some(refusal);
        self.counts.grants_refused += 1;
        self.per_trial.autonomy = Autonomy::Refused { reason };
    }

    /// Whether the arm stands where it is commanded: true of one without inertia, and of an
    /// arm without joints (whose grant is refused for that).
    fn arm_at_rest(&mut self) -> bool {
        self.driver
            .arm()
            .is_none_or(|arm| max_difference(arm.rest(), arm.joints()) <= AT_REST_RAD)
    }

    /// Plans the pick of a grant that waited for the arm once it is at rest, or refuses the
    /// grant once it has waited [`SETTLE_TIMEOUT_S`].
    pub(super) fn grant_when_at_rest(&mut self) {
        let Some(since) = self.per_trial.settling.as_ref().map(|(_, since)| *since) else {
            return;
        };
        if self.arm_at_rest() {
            let Some((origin, _)) = self.per_trial.settling.take() else {
                return;
            };
            match self.plan_pick() {
                Ok(check) => {
                    self.per_trial.checking = Some(origin);
                    self.per_trial.check_due = Some(check);
                }
                Err(reason) => self.refuse_grant(reason),
            }
        } else if self.clock - since > SETTLE_TIMEOUT_S {
            self.per_trial.settling = None;
            self.refuse_grant(GrantRefusal::StillMoving {
                timeout_s: SETTLE_TIMEOUT_S,
            });
        }
    }

    /// The collision check of a pick planned at the last tick (a grant that waited for the arm
    /// to come to rest), to run off the loop as [`Controller::autonomy`]'s.
    pub fn take_check(&mut self) -> Option<PickCheck> {
        self.per_trial.check_due.take()
    }

    /// The pick a grant would start now, still to be checked, or the reason there is none.
    fn plan_pick(&mut self) -> Result<PickCheck, GrantRefusal> {
        let (Some(arm), Some(servo)) = (self.driver.arm(), self.per_trial.servo.as_mut()) else {
            return Err(GrantRefusal::Replay);
        };
        let max_age = self.config.pick.max_prediction_age_s;
        let Some((heard, intent)) = &self.per_trial.intent else {
            return Err(GrantRefusal::NoPrediction);
        };
        let age = self.clock - heard;
        if age > max_age {
            return Err(GrantRefusal::StalePrediction { age_s: age });
        }
        let Some(goal) = intent.predicted else {
            return Err(GrantRefusal::NoGoal);
        };
        if intent.confidence < self.config.pick.min_confidence {
            return Err(GrantRefusal::NotConfident {
                confidence: intent.confidence,
                min_confidence: self.config.pick.min_confidence,
            });
        }
        // A held arm may still be slowing down: the pick starts where it comes to rest.
        let tool = arm
            .chain()
            .forward(arm.rest())
            .map_err(GrantRefusal::Kinematics)?;
        let pick = Pick::plan(arm.world(), goal, &tool, &self.config.pick)?;
        Ok(PickCheck {
            pick,
            servo: servo.clone(),
            joints: arm.rest().to_vec(),
            world: arm.world().clone(),
            dt: self.period,
            trial: self.trial,
        })
    }
}

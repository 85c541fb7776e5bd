//! Per-robot inference: each robot's predictor fed from its state stream, and the intent and
//! plan each update publishes.

use std::sync::Arc;

use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{GoalBelief, IntentUpdate, Plan, RobotState};

use crate::intent::{GoalSet, Predictor, PredictorSettings};

/// Longest plan, seconds.
const MAX_PLAN_S: f64 = 30.0;
/// Shortest plan, seconds: below this a "plan" is a jump.
const MIN_PLAN_S: f64 = 0.2;

/// One robot's inference state.
#[derive(Debug)]
pub struct Tracker {
    predictor: Box<dyn Predictor>,
    last_used_ns: Option<u64>,
    seq: u64,
}

/// What one inference update produces.
#[derive(Debug, Clone, PartialEq)]
pub struct Update {
    /// The posterior.
    pub intent: IntentUpdate,
    /// The minimum-jerk plan from the end effector to the predicted goal.
    pub plan: Plan,
}

impl Tracker {
    /// A tracker predicting over `goals`.
    pub fn new(settings: &PredictorSettings, goals: Arc<GoalSet>) -> Self {
        Self {
            predictor: settings.build(goals),
            last_used_ns: None,
            seq: 0,
        }
    }

    /// Swaps in a new library version; the window starts over, the robot's sequence goes on.
    pub fn swap(&mut self, settings: &PredictorSettings, goals: Arc<GoalSet>) {
        self.predictor = settings.build(goals);
    }

    /// Feeds `state` (if at least `period_ns` after the last state used) and returns the update
    /// when the posterior changed.
    pub fn observe(&mut self, state: &RobotState, period_ns: u64, speed: f64) -> Option<Update> {
        if self
            .last_used_ns
            .is_some_and(|t| state.stamp_ns < t.saturating_add(period_ns))
        {
            return None;
        }
        self.last_used_ns = Some(state.stamp_ns);
        let y = state.ee.position;
        if !self.predictor.observe(y) {
            return None;
        }
        self.seq += 1;
        let goals = self.predictor.goals();
        let (best, confidence) = self.predictor.best();
        let beliefs = goals
            .goals
            .iter()
            .zip(self.predictor.posterior())
            .zip(self.predictor.costs())
            .map(|((g, &probability), &cost)| GoalBelief {
                goal: g.id,
                probability: probability.clamp(0.0, 1.0),
                cost,
            })
            .collect();
        let target = &goals.goals[best];
        let end = target.end();
        let distance = (0..3).map(|i| (end[i] - y[i]).powi(2)).sum::<f64>().sqrt();
        Some(Update {
            intent: IntentUpdate {
                robot: state.robot.clone(),
                seq: self.seq,
                state_seq: state.seq,
                state_stamp_ns: state.stamp_ns,
                library_version: goals.version,
                beliefs,
                predicted: Some(target.id),
                confidence: confidence.clamp(0.0, 1.0),
            },
            plan: Plan {
                robot: state.robot.clone(),
                seq: self.seq,
                goal: target.id,
                library_version: goals.version,
                segment: MinJerk {
                    start: y,
                    end,
                    duration_s: (distance / speed).clamp(MIN_PLAN_S, MAX_PLAN_S),
                    start_ns: state.stamp_ns,
                },
            },
        })
    }
}

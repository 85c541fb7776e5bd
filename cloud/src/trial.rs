//! A study trial as the cloud sees it: a [`TrialStart`] starts its robot's predictor afresh
//! and opens a trace, every inference step of the robot is kept in it, and the trial's
//! [`TrialResult`] closes it as a [`TrialTrace`] (the data of the paper's Figs. 4–7).

use atmas_proto::msg::{
    GoalId, IntentUpdate, MAX_TRACE_STEPS, MAX_TRACE_VALUES, TraceStep, TrialResult, TrialStart,
    TrialTrace,
};

use crate::intent::GoalSet;

/// One robot's trial under way.
#[derive(Debug)]
pub struct Trace {
    start: TrialStart,
    /// When it started, on the cloud's monotonic clock, ns.
    begun_ns: u64,
    library_version: u64,
    goals: Vec<GoalId>,
    cumulative: Vec<f64>,
    steps: Vec<TraceStep>,
    dropped: u64,
}

impl Trace {
    /// The trial `start` announces, over `goals`, begun at `at_ns` on the cloud's clock.
    pub fn new(start: TrialStart, goals: &GoalSet, at_ns: u64) -> Self {
        let goals: Vec<GoalId> = goals.goals.iter().map(|g| g.id).collect();
        Self {
            start,
            begun_ns: at_ns,
            library_version: 0,
            cumulative: vec![0.0; goals.len()],
            goals,
            steps: Vec::new(),
            dropped: 0,
        }
    }

    /// Keeps the inference step `intent`, made at `at_ns` on the cloud's clock. A step over
    /// other goals (the library changed mid-trial) or beyond the message's bounds is counted
    /// as dropped.
    pub fn record(&mut self, intent: &IntentUpdate, at_ns: u64) {
        let same_goals = intent.beliefs.len() == self.goals.len()
            && intent
                .beliefs
                .iter()
                .zip(&self.goals)
                .all(|(b, &g)| b.goal == g);
        let room = self.steps.len() < MAX_TRACE_STEPS
            && (self.steps.len() + 1) * self.goals.len() <= MAX_TRACE_VALUES;
        if !(same_goals && room) {
            self.dropped += 1;
            return;
        }
        if self.steps.is_empty() {
            self.library_version = intent.library_version;
        }
        for (sum, b) in self.cumulative.iter_mut().zip(&intent.beliefs) {
            *sum += b.cost;
        }
        self.steps.push(TraceStep {
            t_s: at_ns.saturating_sub(self.begun_ns) as f64 * 1e-9,
            probability: intent.beliefs.iter().map(|b| b.probability).collect(),
            cumulative_cost: self.cumulative.clone(),
        });
    }

    /// Whether `result` is the end of this trial.
    pub fn ends_with(&self, result: &TrialResult) -> bool {
        (result.operator.as_str(), result.trial) == (self.start.operator.as_str(), self.start.trial)
    }

    /// The trace, complete.
    pub fn finish(self) -> TrialTrace {
        TrialTrace {
            robot: self.start.robot,
            operator: self.start.operator,
            trial: self.start.trial,
            library_version: self.library_version,
            goals: self.goals,
            steps: self.steps,
            dropped: self.dropped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::{self, LearnSettings};
    use crate::reach::ReachModel;
    use atmas_proto::layout::shelf_goals;
    use atmas_proto::msg::{GoalBelief, Method};
    use atmas_proto::wire::Message;

    fn goals() -> std::sync::Arc<GoalSet> {
        let demos = ReachModel::new(1).demonstrations(&shelf_goals(), 1);
        let lib = library::learn("pick", 4, 0, &demos, &LearnSettings::default()).expect("learns");
        GoalSet::from_library(&lib).expect("goal set")
    }

    fn start() -> TrialStart {
        TrialStart {
            robot: "r1".into(),
            operator: "s1".into(),
            trial: 3,
            method: Method::Ftm,
            target: 2,
            reset_seq: 10,
            stamp_ns: 0,
        }
    }

    fn intent(goals: &[GoalId], p: &[f64], cost: f64) -> IntentUpdate {
        IntentUpdate {
            robot: "r1".into(),
            seq: 1,
            state_seq: 11,
            state_stamp_ns: 0,
            library_version: 4,
            beliefs: goals
                .iter()
                .zip(p)
                .map(|(&goal, &probability)| GoalBelief {
                    goal,
                    probability,
                    cost,
                })
                .collect(),
            predicted: Some(goals[0]),
            confidence: p[0],
        }
    }

    #[test]
    fn steps_are_timed_from_the_start_and_costs_add_up() {
        let set = goals();
        let ids: Vec<GoalId> = set.goals.iter().map(|g| g.id).collect();
        let mut trace = Trace::new(start(), &set, 1_000_000_000);
        trace.record(&intent(&ids, &[0.5, 0.3, 0.2], 1.0), 1_100_000_000);
        trace.record(&intent(&ids, &[0.6, 0.3, 0.1], 2.5), 1_200_000_000);
        // The library changed to other goals: not this trace's steps.
        trace.record(&intent(&[9, 8, 7], &[0.6, 0.3, 0.1], 1.0), 1_300_000_000);
        let done = trace.finish();
        assert_eq!((done.trial, done.library_version, done.dropped), (3, 4, 1));
        assert_eq!(done.goals, ids);
        assert_eq!(done.steps.len(), 2);
        assert!((done.steps[0].t_s - 0.1).abs() < 1e-12);
        assert_eq!(done.steps[1].probability, [0.6, 0.3, 0.1]);
        assert_eq!(done.steps[1].cumulative_cost, [3.5, 3.5, 3.5]);
        done.validate().expect("a valid trace");
    }

    #[test]
    fn only_its_own_result_ends_it_and_it_stays_within_its_bounds() {
        let set = goals();
        let ids: Vec<GoalId> = set.goals.iter().map(|g| g.id).collect();
        let mut trace = Trace::new(start(), &set, 0);
        let result = |operator: &str, trial| atmas_testkit::trial_result(operator, "r1", trial);
        assert!(trace.ends_with(&result("s1", 3)));
        assert!(!trace.ends_with(&result("s1", 2)));
        assert!(!trace.ends_with(&result("s2", 3)));
        for i in 0..MAX_TRACE_STEPS as u64 + 5 {
            trace.record(&intent(&ids, &[0.4, 0.3, 0.3], 0.1), i);
        }
        let done = trace.finish();
        assert_eq!(done.steps.len(), MAX_TRACE_STEPS);
        assert_eq!(done.dropped, 5);
        let bytes = atmas_proto::wire::encode(&done).expect("encodes within its bound");
        assert!(bytes.len() <= TrialTrace::MAX_BYTES);
    }
}

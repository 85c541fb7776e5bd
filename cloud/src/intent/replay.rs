//! A predictor run offline over a recorded trajectory, one row per sample: what the cloud
//! would have believed at each moment of it.

use std::sync::Arc;

use atmas_proto::msg::{GoalId, TimedPoint};
use atmas_proto::table::number;

use super::{GoalSet, PredictorSettings};

/// The predictor's belief after each sample of a trajectory.
#[derive(Debug, Clone)]
pub struct Replay {
    /// The goals, in the order of each row's posterior.
    pub goals: Vec<GoalId>,
    /// One row per sample, in time order.
    pub rows: Vec<ReplayRow>,
}

/// The belief after one sample.
#[derive(Debug, Clone)]
pub struct ReplayRow {
    /// The sample's time, seconds.
    pub t: f64,
    /// The most probable goal at the last update; `None` before the first.
    pub predicted: Option<GoalId>,
    /// The posterior per goal.
    pub posterior: Vec<f64>,
}

impl Replay {
    /// Runs the predictor `settings` describe over `samples`.
    pub fn run(goals: &Arc<GoalSet>, samples: &[TimedPoint], settings: &PredictorSettings) -> Self {
        let mut p = settings.build(Arc::clone(goals));
        let mut predicted = None;
        let rows = samples
            .iter()
            .map(|s| {
                if p.observe(s.p) {
                    predicted = Some(goals.goals[p.best().0].id);
                }
                ReplayRow {
                    t: s.t,
                    predicted,
                    posterior: p.posterior().to_vec(),
                }
            })
            .collect();
        Self {
            goals: goals.goals.iter().map(|g| g.id).collect(),
            rows,
        }
    }

    /// The rows as CSV `t,predicted,p_<goal>…`; `predicted` is empty before the first update.
    pub fn to_csv(&self) -> String {
        let mut csv = String::from("t,predicted");
        for g in &self.goals {
            csv += &format!(",p_{g}");
        }
        csv.push('\n');
        for row in &self.rows {
            csv += &number(row.t);
            csv.push(',');
            if let Some(g) = row.predicted {
                csv += &g.to_string();
            }
            for &q in &row.posterior {
                csv.push(',');
                csv += &number(q);
            }
            csv.push('\n');
        }
        csv
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::intent::{Cosine, PredictorKind};
    use crate::library::{self, LearnSettings};
    use crate::reach::ReachModel;
    use atmas_proto::layout::shelf_goals;

    #[test]
    fn predictors_and_cosines_are_named_as_the_command_line_spells_them() {
        for kind in PredictorKind::ALL {
            assert_eq!(kind.as_str().parse::<PredictorKind>().ok(), Some(kind));
        }
        let err = "windowed"
            .parse::<PredictorKind>()
            .expect_err("no such predictor");
        assert!(err.to_string().contains("paper, sliding"), "{err}");
        assert_eq!("absolute".parse::<Cosine>().ok(), Some(Cosine::Absolute));
        assert!("relative".parse::<Cosine>().is_err());
    }

    #[test]
    fn a_reach_to_a_goal_ends_predicting_it() {
        let goals = shelf_goals();
        let demos = ReachModel::new(5).demonstrations(&goals, 2);
        let lib = library::learn("pick", 1, 0, &demos, &LearnSettings::default()).expect("learns");
        let set = GoalSet::from_library(&lib).expect("goal set");
        let reach = &demos
            .iter()
            .find(|d| d.goal == goals[1].id)
            .expect("a demo")
            .samples;
        for kind in PredictorKind::ALL {
            let settings = PredictorSettings {
                kind,
                ..PredictorSettings::default()
            };
            let replay = Replay::run(&set, reach, &settings);
            assert_eq!(replay.rows.len(), reach.len());
            let last = replay.rows.last().expect("rows");
            assert_eq!(last.predicted, Some(goals[1].id), "{kind:?}");
            assert!((last.posterior.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            let csv = replay.to_csv();
            assert_eq!(csv.lines().count(), reach.len() + 1);
            assert!(csv.starts_with(&format!("t,predicted,p_{}", goals[0].id)));
        }
        // The paper's window decides once it holds K samples; until then there is no guess.
        let paper = Replay::run(&set, reach, &PredictorSettings::default());
        let window = PredictorSettings::default().window;
        assert!(
            paper.rows[..window - 1]
                .iter()
                .all(|r| r.predicted.is_none())
        );
        assert!(paper.rows[window - 1].predicted.is_some());
        assert!(
            paper
                .to_csv()
                .lines()
                .nth(1)
                .is_some_and(|l| l.contains(",,"))
        );
    }
}

//! Learning a motion library — one DMP per goal — from a set of demonstrations.

use std::collections::BTreeMap;

use atmas_proto::msg::{Demonstration, GoalId, GoalPrimitive, MotionLibrary, TimedPoint};

use crate::Error;
use crate::dmp::{Dmp, DmpSettings};

/// How a library is learned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnSettings {
    /// DMP settings.
    pub dmp: DmpSettings,
    /// Samples of each goal's rollout `y_dmp(g)` (N of the paper).
    pub rollout_steps: usize,
}

impl Default for LearnSettings {
    fn default() -> Self {
        Self {
            dmp: DmpSettings::default(),
            rollout_steps: 1000,
        }
    }
}

/// Learns version `version` of `task`'s library from `demos`: one common DMP per goal, rolled
/// out from its learned start to its learned goal.
pub fn learn(
    task: &str,
    version: u64,
    created_ns: u64,
    demos: &[Demonstration],
    settings: &LearnSettings,
) -> Result<MotionLibrary, Error> {
    let mut by_goal: BTreeMap<GoalId, Vec<(&str, &[TimedPoint])>> = BTreeMap::new();
    for d in demos {
        by_goal
            .entry(d.goal)
            .or_default()
            .push((d.id.as_str(), d.samples.as_slice()));
    }
    if by_goal.is_empty() {
        return Err(Error::NoDemos);
    }
    let primitives = by_goal
        .into_iter()
        .map(|(goal, set)| {
            let dmp = Dmp::learn(&set, &settings.dmp)?;
            let rollout = dmp.rollout_learned(settings.rollout_steps);
            Ok(GoalPrimitive {
                goal,
                dmp: dmp.params().clone(),
                rollout,
            })
        })
        .collect::<Result<Vec<_>, Error>>()?;
    let mut ids: Vec<String> = demos.iter().map(|d| d.id.clone()).collect();
    ids.sort();
    Ok(MotionLibrary {
        task: task.to_owned(),
        version,
        created_ns,
        demos: ids,
        primitives,
    })
}

/// Operator id given to demonstrations read from CSV, which has no column for it.
pub const CSV_OPERATOR: &str = "csv";

/// Reads demonstrations from CSV with header `demo,goal,t,x,y,z` (seconds, metres in the robot
/// base frame), one sample a row; a demonstration's rows need not be adjacent.
pub fn demos_from_csv(text: &str) -> Result<Vec<Demonstration>, Error> {
    let table = atmas_proto::table::Table::parse(text, &["demo", "goal", "t", "x", "y", "z"])?;
    let mut order: Vec<String> = Vec::new();
    let mut by_id: BTreeMap<String, Demonstration> = BTreeMap::new();
    for r in table.records() {
        let id = r.text("demo")?.to_owned();
        atmas_proto::validate::id("demo", &id)?;
        let goal_text = r.text("goal")?;
        let goal: GoalId = goal_text.parse().map_err(|_| atmas_proto::Error::Csv {
            line: r.line(),
            reason: format!("goal {goal_text:?} is not a goal id"),
        })?;
        let sample = TimedPoint {
            t: r.number("t")?,
            p: r.point()?,
        };
        let demo = by_id.entry(id.clone()).or_insert_with(|| {
            order.push(id.clone());
            Demonstration {
                id: id.clone(),
                goal,
                operator: CSV_OPERATOR.into(),
                samples: Vec::new(),
            }
        });
        if demo.goal != goal {
            return Err(atmas_proto::Error::Csv {
                line: r.line(),
                reason: format!(
                    "demonstration {id} switches from goal {} to {goal}",
                    demo.goal
                ),
            }
            .into());
        }
        demo.samples.push(sample);
    }
    Ok(order
        .into_iter()
        .filter_map(|id| by_id.remove(&id))
        .collect())
}

/// `goal`'s primitive of `library` rolled out over its duration in `steps` samples, from
/// `start` to `end` (the learned start and goal where not given).
pub fn rollout(
    library: &MotionLibrary,
    goal: GoalId,
    start: Option<[f64; 3]>,
    end: Option<[f64; 3]>,
    steps: usize,
) -> Result<Vec<TimedPoint>, Error> {
    let primitive = library
        .primitives
        .iter()
        .find(|p| p.goal == goal)
        .ok_or_else(|| {
            let have: Vec<String> = library
                .primitives
                .iter()
                .map(|p| p.goal.to_string())
                .collect();
            Error::Library(format!(
                "no goal {goal} (the library has {})",
                have.join(", ")
            ))
        })?;
    if steps < 2 {
        return Err(Error::Library(format!(
            "{steps} rollout steps, need at least 2"
        )));
    }
    let dmp = Dmp::from_params(primitive.dmp.clone())?;
    let path = dmp.rollout(
        start.unwrap_or(primitive.dmp.x0),
        end.unwrap_or(primitive.dmp.goal),
        steps,
    );
    let tau = primitive.dmp.tau;
    Ok(path
        .into_iter()
        .enumerate()
        .map(|(i, p)| TimedPoint {
            t: tau * i as f64 / (steps - 1) as f64,
            p,
        })
        .collect())
}

/// Writes demonstrations as CSV with header `demo,goal,t,x,y,z`.
pub fn demos_to_csv(demos: &[Demonstration]) -> String {
    let mut out = String::from("demo,goal,t,x,y,z\n");
    for d in demos {
        for s in &d.samples {
            let [x, y, z] = s.p.map(atmas_proto::table::number);
            let t = atmas_proto::table::number(s.t);
            out += &format!("{},{},{t},{x},{y},{z}\n", d.id, d.goal);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::ReachModel;

    #[test]
    fn demos_round_trip_through_csv() {
        let demos = ReachModel::new(3).demonstrations(&atmas_proto::layout::shelf_goals(), 2);
        let back = demos_from_csv(&demos_to_csv(&demos)).expect("parses");
        assert_eq!(back.len(), demos.len());
        for (a, b) in demos.iter().zip(&back) {
            assert_eq!((&a.id, a.goal, &a.samples), (&b.id, b.goal, &b.samples));
        }
    }

    #[test]
    fn bad_csv_names_the_line() {
        let err = demos_from_csv("demo,goal,t,x,y,z\nd1,1,0,0,0,0\nd1,2,1,0,0,0\n")
            .expect_err("goal switch");
        assert!(err.to_string().contains("line 3"), "{err}");
        assert!(demos_from_csv("demo,goal,t,x,y,z\nd1,x,0,0,0,0\n").is_err());
        assert!(demos_from_csv("demo,goal,t,x,y,z\nd/1,1,0,0,0,0\n").is_err());
    }
}

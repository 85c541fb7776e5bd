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

//! `atmas bench intent`: every predictor on the same seeded reaches.

use std::sync::Arc;
use std::time::Instant;

use atmas_cloud::intent::{Cosine, GoalSet, PredictorKind, PredictorSettings};
use atmas_cloud::library::{self, LearnSettings};
use atmas_cloud::reach::ReachModel;
use atmas_proto::msg::TimedPoint;

/// The seeded reaches every predictor is scored on.
struct Reaches {
    /// Straight reaches: the goal's id and the motion.
    straight: Vec<(u32, Vec<TimedPoint>)>,
    /// Reaches that turn to the next goal half-way: the final goal's id, the sample at which
    /// the turn starts, and the path.
    turning: Vec<(u32, usize, Vec<[f64; 3]>)>,
}

impl Reaches {
    fn draw(reaches: usize, seed: u64) -> Self {
        let goals = atmas_proto::layout::shelf_goals();
        let mut people = ReachModel::new(seed);
        let mut straight = Vec::new();
        let mut turning = Vec::new();
        for i in 0..reaches * goals.len() {
            let (g, h) = (&goals[i % 3], &goals[(i + 1) % 3]);
            let start = people.start();
            straight.push((g.id, people.reach(start, g.pose.position)));
            let first = people.reach(start, g.pose.position);
            let half = first.len() / 2;
            let turn = first[half];
            let mut path: Vec<[f64; 3]> = first[..=half].iter().map(|s| s.p).collect();
            path.extend(
                people
                    .reach(turn.p, h.pose.position)
                    .iter()
                    .skip(1)
                    .map(|s| s.p),
            );
            turning.push((h.id, half, path));
        }
        Self { straight, turning }
    }
}

/// A fresh predictor's best goal after each sample of `path`, once it has one.
fn predict(
    settings: &PredictorSettings,
    goals: &Arc<GoalSet>,
    path: impl Iterator<Item = [f64; 3]>,
) -> Vec<Option<u32>> {
    let mut p = settings.build(Arc::clone(goals));
    let mut current = None;
    path.map(|y| {
        if p.observe(y) {
            current = Some(goals.goals[p.best().0].id);
        }
        current
    })
    .collect()
}

pub(crate) fn run(reaches: usize, seed: u64) {
    let demos = ReachModel::new(1).demonstrations(&atmas_proto::layout::shelf_goals(), 10);
    let Ok(lib) = library::learn("pick", 1, 0, &demos, &LearnSettings::default()) else {
        println!("the seeded demonstrations did not learn");
        return;
    };
    let Ok(goals) = GoalSet::from_library(&lib) else {
        println!("the learned library is unusable");
        return;
    };
    let reaches = Reaches::draw(reaches, seed);
    println!(
        "intent, {} straight reaches and {} changes of mind at 100 Hz, library from 10 seeded demos per goal",
        reaches.straight.len(),
        reaches.turning.len()
    );
    println!(
        "  predictor            cosine        correct@50%  settled at (mean)  follows a change of mind after (median samples, never)"
    );
    for kind in PredictorKind::ALL {
        for cosine in [Cosine::Absolute, Cosine::Displacement] {
            let windowed = matches!(
                kind,
                PredictorKind::Paper | PredictorKind::Sliding | PredictorKind::FullHistory
            );
            if !windowed && cosine == Cosine::Displacement {
                continue;
            }
            let settings = PredictorSettings {
                kind,
                cosine,
                ..PredictorSettings::default()
            };
            let (correct, settled) = straight_scores(&settings, &goals, &reaches);
            let (median, never) = change_of_mind(&settings, &goals, &reaches);
            let best = ns_per_sample(&settings, &goals, &reaches);
            println!(
                "  {:<20} {:<13} {:>10.1} %  {:>16.1} %  {:>10.0} samples, {never} never   {best:6.1} ns/sample",
                kind.as_str(),
                format!("{cosine:?}").to_lowercase(),
                100.0 * correct,
                100.0 * settled,
                median,
            );
        }
    }
}

/// Over the straight reaches: the share correct at half the motion, and the mean share of the
/// motion after which the prediction no longer leaves the goal.
fn straight_scores(
    settings: &PredictorSettings,
    goals: &Arc<GoalSet>,
    reaches: &Reaches,
) -> (f64, f64) {
    let (mut correct, mut settle_sum, mut settled) = (0, 0.0, 0);
    for (goal, path) in &reaches.straight {
        let pred = predict(settings, goals, path.iter().map(|s| s.p));
        if pred[pred.len() / 2] == Some(*goal) {
            correct += 1;
        }
        if let Some(i) = pred.iter().rposition(|p| *p != Some(*goal)) {
            if i + 1 < pred.len() {
                settle_sum += (i + 1) as f64 / pred.len() as f64;
                settled += 1;
            }
        } else {
            settled += 1;
        }
    }
    (
        correct as f64 / reaches.straight.len() as f64,
        settle_sum / settled.max(1) as f64,
    )
}

/// Over the changes of mind: the median samples from the turn until the prediction stays on
/// the new goal, and how many never reach it.
fn change_of_mind(
    settings: &PredictorSettings,
    goals: &Arc<GoalSet>,
    reaches: &Reaches,
) -> (f64, usize) {
    let mut lags = Vec::new();
    let mut never = 0;
    for (goal, half, path) in &reaches.turning {
        let pred = predict(settings, goals, path.iter().copied());
        match pred.iter().rposition(|p| *p != Some(*goal)) {
            Some(i) if i + 1 < pred.len() => lags.push((i + 1).saturating_sub(*half) as f64),
            Some(_) => never += 1,
            None => lags.push(0.0),
        }
    }
    lags.sort_by(f64::total_cmp);
    let median = lags.get(lags.len() / 2).copied().unwrap_or(f64::NAN);
    (median, never)
}

/// Time per sample over every straight reach, best of five passes.
fn ns_per_sample(settings: &PredictorSettings, goals: &Arc<GoalSet>, reaches: &Reaches) -> f64 {
    let all: Vec<[f64; 3]> = reaches
        .straight
        .iter()
        .flat_map(|(_, p)| p.iter().map(|s| s.p))
        .collect();
    let mut p = settings.build(Arc::clone(goals));
    (0..5)
        .map(|_| {
            let t = Instant::now();
            for &y in &all {
                std::hint::black_box(p.observe(std::hint::black_box(y)));
            }
            t.elapsed().as_secs_f64() * 1e9 / all.len() as f64
        })
        .fold(f64::INFINITY, f64::min)
}

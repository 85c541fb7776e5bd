//! Goal prediction on generated reaches: the paper's predictor, its variants and the baselines,
//! on the same trajectories.

use std::sync::Arc;

use atmas_cloud::intent::{Cosine, GoalSet, PredictorKind, PredictorSettings};
use atmas_cloud::library::{self, LearnSettings};
use atmas_cloud::reach::ReachModel;
use atmas_proto::layout::shelf_goals;
use atmas_proto::msg::{GoalId, TimedPoint};

fn goal_set() -> Arc<GoalSet> {
    let demos = ReachModel::new(1).demonstrations(&shelf_goals(), 8);
    let lib = library::learn("pick", 1, 0, &demos, &LearnSettings::default()).expect("learns");
    GoalSet::from_library(&lib).expect("usable")
}

/// The goal predicted after each sample (`None` before the first update).
fn predictions(
    goals: &Arc<GoalSet>,
    settings: PredictorSettings,
    path: &[TimedPoint],
) -> Vec<Option<GoalId>> {
    let mut p = settings.build(Arc::clone(goals));
    let mut current = None;
    path.iter()
        .map(|s| {
            if p.observe(s.p) {
                let post = p.posterior();
                assert!(post.iter().all(|q| q.is_finite()), "NaN in {post:?}");
                let sum: f64 = post.iter().sum();
                assert!((sum - 1.0).abs() < 1e-9, "posterior sums to {sum}");
                assert!(post.iter().any(|&q| q > 0.0), "all-zero posterior");
                current = Some(goals.goals[p.best().0].id);
            }
            current
        })
        .collect()
}

/// Fraction of the motion after which the prediction is `goal` for good, if it ever is.
fn settled_at(pred: &[Option<GoalId>], goal: GoalId) -> Option<f64> {
    let last_wrong = pred.iter().rposition(|p| *p != Some(goal));
    match last_wrong {
        None => Some(0.0),
        Some(i) if i + 1 < pred.len() => Some((i + 1) as f64 / pred.len() as f64),
        Some(_) => None,
    }
}

/// The paper's predictor exactly as written: reset window, cosine on absolute positions.
fn paper() -> PredictorSettings {
    PredictorSettings {
        kind: PredictorKind::Paper,
        cosine: Cosine::Absolute,
        ..PredictorSettings::default()
    }
}

#[test]
fn reaches_to_each_goal_are_predicted_before_60_percent() {
    let goals = goal_set();
    let mut people = ReachModel::new(777);
    for (kind, cosine) in [
        (PredictorKind::Paper, Cosine::Absolute),
        (PredictorKind::Paper, Cosine::Displacement),
        (PredictorKind::Sliding, Cosine::Absolute),
    ] {
        for trial in 0..5 {
            for g in shelf_goals() {
                let start = people.start();
                let path = people.reach(start, g.pose.position);
                let settings = PredictorSettings {
                    kind,
                    cosine,
                    ..paper()
                };
                let at = settled_at(&predictions(&goals, settings, &path), g.id);
                match at {
                    Some(f) => assert!(
                        f < 0.6,
                        "{kind:?} {cosine:?} trial {trial}: goal {} settled only at {:.0} %",
                        g.id,
                        f * 100.0
                    ),
                    None => panic!("{kind:?} trial {trial}: goal {} never predicted", g.id),
                }
            }
        }
    }
}

/// A reach to goal 1 that turns to goal 2 half-way, and the index of the sample from which on
/// the hand's path is closer to goal 2's offline motion than to goal 1's: every later sample
/// costs less for goal 2 than for goal 1 (eq. 6). That is when the evidence turns; how long a
/// predictor takes to follow after it is its latency.
fn switching_reach(goals: &GoalSet) -> (Vec<TimedPoint>, usize) {
    let items = shelf_goals();
    let (g1, g2) = (items[0].pose.position, items[1].pose.position);
    let mut people = ReachModel::new(4242);
    let start = atmas_proto::layout::READY;
    let first = people.reach(start, g1);
    let half = first.len() / 2;
    let turn = first[half];
    let second = people.reach(turn.p, g2);
    let mut path: Vec<TimedPoint> = first[..=half].to_vec();
    path.extend(second.iter().skip(1).map(|s| TimedPoint {
        t: turn.t + s.t,
        p: s.p,
    }));
    let model = |id: GoalId| {
        goals
            .goals
            .iter()
            .find(|g| g.id == id)
            .expect("goal in the library")
    };
    let (m1, m2) = (model(1), model(2));
    let favours_2 =
        |s: &TimedPoint| m2.cost(s.p, Cosine::Absolute) < m1.cost(s.p, Cosine::Absolute);
    let last_not = path
        .iter()
        .rposition(|s| !favours_2(s))
        .expect("the reach starts by favouring goal 1");
    (path, last_not + 1)
}

#[test]
fn a_change_of_mind_is_followed_within_two_windows() {
    let goals = goal_set();
    let (path, diverge) = switching_reach(&goals);
    let settings = paper();
    let pred = predictions(&goals, settings, &path);
    assert_eq!(
        pred[diverge - 1],
        Some(1),
        "goal 1 predicted before the turn"
    );
    let followed = (diverge..path.len())
        .find(|&i| pred[i] == Some(2))
        .expect("goal 2 is predicted after the turn");
    let windows = (followed - diverge) as f64 / settings.window as f64;
    assert!(
        windows <= 2.0,
        "followed {windows:.1} windows after the paths diverged"
    );
    assert!(settled_at(&pred, 2).is_some(), "and it stays on goal 2");
}

#[test]
fn the_full_history_baseline_follows_slowly_and_never_collapses() {
    let goals = goal_set();
    let (path, diverge) = switching_reach(&goals);
    let latency = |kind| {
        let pred = predictions(&goals, PredictorSettings { kind, ..paper() }, &path);
        (diverge..path.len())
            .find(|&i| pred[i] == Some(2) && settled_at(&pred[i..], 2) == Some(0.0))
            .map(|i| i - diverge)
    };
    let ours = latency(PredictorKind::Paper).expect("ours follows the switch");
    let history = latency(PredictorKind::FullHistory).expect("in log space it recovers");
    eprintln!(
        "samples from divergence to following goal 2: paper {ours}, full-history {history}, \
         maxent {:?}, softq {:?}",
        latency(PredictorKind::MaxEnt),
        latency(PredictorKind::SoftQ)
    );
    // In log space the full history does recover, but later than the reset window.
    assert!(
        history > 2 * ours,
        "full history ({history}) should lag the paper's window ({ours})"
    );

    // The naive product of exp(−C²) that the comparison method computes underflows: within one
    // four-second reach some goal's probability is already below the smallest normal f64, and
    // the longer a trial runs the more goals follow it to zero (the paper's Fig. 7). Log space
    // keeps every predictor of ours clear of it.
    let mut naive = vec![1.0f64; goals.goals.len()];
    let mut p = PredictorSettings {
        kind: PredictorKind::Paper,
        ..paper()
    }
    .build(Arc::clone(&goals));
    for s in &path {
        if p.observe(s.p) {
            for (q, c) in naive.iter_mut().zip(p.costs()) {
                *q *= (-c * c).exp();
            }
        }
    }
    assert!(
        naive.iter().any(|&q| q < f64::MIN_POSITIVE),
        "naive product: {naive:?}"
    );
    assert!(p.posterior().iter().all(|&q| q.is_normal() || q == 0.0));
    assert!(p.posterior().iter().any(|&q| q > 0.5));
}

#[test]
fn no_predictor_outputs_nan_or_all_zero_on_odd_input() {
    let goals = goal_set();
    let odd: Vec<TimedPoint> = [
        [0.0, 0.0, 0.0],
        [1e6, -1e6, 1e6],
        [0.30, 0.0, 0.45],
        [0.30, 0.0, 0.45],
        [-5.0, 3.0, 0.0],
    ]
    .iter()
    .cycle()
    .take(200)
    .enumerate()
    .map(|(i, p)| TimedPoint { t: i as f64, p: *p })
    .collect();
    for kind in PredictorKind::ALL {
        predictions(&goals, PredictorSettings { kind, ..paper() }, &odd);
    }
}

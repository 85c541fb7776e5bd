//! The paper's equations written as plainly as the paper has them, and random goals and paths
//! to hold the fast code to them (tests only).

use std::sync::Arc;

use atmas_proto::msg::GoalId;
use atmas_proto::vec3::{V3, dot, norm, sub};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Cosine;
use super::cost::{GoalModel, GoalSet, fast_acos};

/// Eqs. 4–6 and Algorithm 2 as the paper writes them, from the rollout alone.
pub(super) fn paper_cost(rollout: &[V3], y: V3, cosine: Cosine) -> f64 {
    let n = rollout.len();
    let (y0, yg) = (rollout[0], rollout[n - 1]);
    let t_r = norm(sub(y, y0)) / norm(sub(yg, y0));
    let r = if t_r >= 1.0 {
        rollout[n - 1]
    } else {
        let upto = (t_r * n as f64).floor() as usize;
        rollout[upto.saturating_sub(1).min(n - 1)]
    };
    let (u, v) = match cosine {
        Cosine::Absolute => (y, r),
        Cosine::Displacement => (sub(y, y0), sub(r, y0)),
    };
    let den = norm(u) * norm(v);
    let cos = if den > 0.0 { dot(u, v) / den } else { 1.0 };
    fast_acos(cos.clamp(-1.0, 1.0)) + norm(sub(y, r))
}

/// Eq. 7: `p(g) ∝ p(g) exp(−C²)`, from summed log-likelihoods.
pub(super) fn paper_posterior(log: &[f64]) -> Vec<f64> {
    let max = log.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = log.iter().map(|l| (l - max).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|w| w / sum).collect()
}

fn point(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> V3 {
    std::array::from_fn(|_| lo + (hi - lo) * rng.random::<f64>())
}

/// Five goals with bowed rollouts of different lengths, down to the shortest a model
/// accepts.
pub(super) fn random_goals(rng: &mut ChaCha8Rng) -> Arc<GoalSet> {
    let goals = [2, 37, 200, 1000, 999]
        .iter()
        .enumerate()
        .map(|(id, &n)| {
            let (y0, yg, bow) = (
                point(rng, 0.2, 0.4),
                point(rng, 0.4, 0.8),
                point(rng, -0.1, 0.1),
            );
            let rollout = (0..n)
                .map(|i| {
                    let t = i as f64 / (n - 1) as f64;
                    let s = t * t * (3.0 - 2.0 * t);
                    let b = (std::f64::consts::PI * t).sin();
                    std::array::from_fn(|a| y0[a] + (yg[a] - y0[a]) * s + bow[a] * b)
                })
                .collect();
            GoalModel::new(id as GoalId, rollout).expect("a usable rollout")
        })
        .collect();
    Arc::new(GoalSet { version: 1, goals })
}

/// Positions around and beyond the goals.
pub(super) fn random_path(rng: &mut ChaCha8Rng, len: usize) -> Vec<V3> {
    (0..len).map(|_| point(rng, -0.5, 1.5)).collect()
}

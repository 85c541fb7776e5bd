//! The paper's window predictor (Algorithms 1–2, eq. 7) and its sliding and full-history
//! variants: the costs of each window of samples, summed, update the belief over the goals.

use std::sync::Arc;

use atmas_proto::vec3::V3;

use super::cost::{Chunk, GoalSet, LANES, Scratch, block_costs};
use super::{Predictor, PredictorSettings, normalise};

/// The paper's predictor and its window variants.
#[derive(Debug)]
pub struct WindowPredictor {
    goals: Arc<GoalSet>,
    settings: PredictorSettings,
    sliding: bool,
    accumulate: bool,
    /// The samples of the window being filled (Algorithm 1's buffer), whose costs are
    /// computed together once it is full; the sliding window keeps only the last.
    buffer: Vec<Chunk>,
    /// Room for computing the buffer's costs.
    scratch: Scratch,
    /// Sliding window: per-sample costs of the last K samples, `window × goals`, row per sample.
    ring: Vec<f64>,
    filled: usize,
    head: usize,
    log_prior: Vec<f64>,
    log_post: Vec<f64>,
    post: Vec<f64>,
    cost: Vec<f64>,
}

impl WindowPredictor {
    pub(super) fn new(
        goals: Arc<GoalSet>,
        settings: PredictorSettings,
        sliding: bool,
        accumulate: bool,
    ) -> Self {
        let n = goals.goals.len();
        let log_prior = vec![-(n as f64).ln(); n];
        // The sliding window computes the costs of its newest sample only.
        let block = if sliding { 1 } else { settings.window };
        Self {
            buffer: vec![[[0.0; LANES]; 3]; block.div_ceil(LANES)],
            scratch: Scratch::new(n, block),
            ring: if sliding {
                vec![0.0; settings.window * n]
            } else {
                Vec::new()
            },
            filled: 0,
            head: 0,
            log_post: log_prior.clone(),
            post: vec![1.0 / n as f64; n],
            cost: vec![0.0; n],
            log_prior,
            goals,
            settings,
            sliding,
            accumulate,
        }
    }

    /// The sliding window's step: the new sample's costs, then the window's.
    // Kept out of `observe`, whose reset-window path only stores the sample.
    #[inline(never)]
    fn slide(&mut self, y: V3) -> bool {
        let n = self.goals.goals.len();
        let k = self.settings.window;
        if let Some(chunk) = self.buffer.first_mut() {
            [chunk[0][0], chunk[1][0], chunk[2][0]] = y;
        }
        block_costs(
            &self.goals.goals,
            self.settings.cosine,
            &self.buffer,
            &mut self.scratch,
            &mut self.ring[self.head * n..(self.head + 1) * n],
        );
        self.head += 1;
        if self.head == k {
            self.head = 0;
        }
        self.filled = (self.filled + 1).min(k);
        if self.filled < k {
            return false;
        }
        // C_user(g) = Σ_k cost_k(g) over the last K samples.
        self.cost.fill(0.0);
        for sample in self.ring.chunks_exact(n) {
            for (c, s) in self.cost.iter_mut().zip(sample) {
                *c += s;
            }
        }
        self.update();
        true
    }

    /// A full reset window: its costs, the posterior, and an empty buffer.
    // Kept out of `observe`, which for K − 1 samples in K only stores the sample.
    #[inline(never)]
    fn close_window(&mut self) {
        let (goals, cosine) = (&self.goals.goals, self.settings.cosine);
        // C_user(g) = Σ_k cost_k(g).
        block_costs(
            goals,
            cosine,
            &self.buffer,
            &mut self.scratch,
            &mut self.cost,
        );
        // Algorithm 1, line 12: reset the buffer.
        self.filled = 0;
        self.update();
    }

    /// The posterior from `cost`.
    fn update(&mut self) {
        // log p(y|g) = −C².
        for ((lp, prior), c) in self
            .log_post
            .iter_mut()
            .zip(&self.log_prior)
            .zip(&self.cost)
        {
            let base = if self.accumulate { *lp } else { *prior };
            *lp = base - c * c;
        }
        if self.accumulate {
            // Keep the running sum bounded; a shift of every log-weight changes nothing.
            let max = self
                .log_post
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            self.log_post.iter_mut().for_each(|l| *l -= max);
        }
        normalise(&self.log_post, &mut self.post);
    }
}

impl Predictor for WindowPredictor {
    fn observe(&mut self, y: V3) -> bool {
        if self.sliding {
            return self.slide(y);
        }
        if let Some(chunk) = self.buffer.get_mut(self.filled / LANES) {
            let l = self.filled % LANES;
            [chunk[0][l], chunk[1][l], chunk[2][l]] = y;
        }
        self.filled += 1;
        if self.filled < self.settings.window {
            return false;
        }
        self.close_window();
        true
    }

    fn posterior(&self) -> &[f64] {
        &self.post
    }

    fn costs(&self) -> &[f64] {
        &self.cost
    }

    fn goals(&self) -> &Arc<GoalSet> {
        &self.goals
    }

    fn reset(&mut self) {
        let n = self.goals.goals.len();
        self.filled = 0;
        self.head = 0;
        self.log_post.copy_from_slice(&self.log_prior);
        self.post.fill(1.0 / n as f64);
        self.cost.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::intent::Cosine;
    use crate::intent::PredictorKind;
    use crate::intent::paper::{paper_cost, paper_posterior, random_goals, random_path};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn window_predictors_agree_with_the_paper_on_random_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let goals = random_goals(&mut rng);
        let path = random_path(&mut rng, 500);
        let n = goals.goals.len();
        for kind in [
            PredictorKind::Paper,
            PredictorKind::Sliding,
            PredictorKind::FullHistory,
        ] {
            for cosine in [Cosine::Absolute, Cosine::Displacement] {
                // One sample, one chunk, the default, and longer windows, the last chunk full
                // or not.
                for window in [1, 2, 9, 10, 32, 39] {
                    let settings = PredictorSettings {
                        kind,
                        window,
                        cosine,
                        ..PredictorSettings::default()
                    };
                    let mut p = settings.build(Arc::clone(&goals));
                    let mut log = vec![-(n as f64).ln(); n];
                    let mut since_update = 0;
                    for (k, &y) in path.iter().enumerate() {
                        since_update += 1;
                        let updated = p.observe(y);
                        let expected = match kind {
                            PredictorKind::Sliding => k + 1 >= window,
                            _ => since_update == window,
                        };
                        assert_eq!(updated, expected, "{kind:?} K={window} sample {k}");
                        if !updated {
                            continue;
                        }
                        since_update = 0;
                        let samples = &path[k + 1 - window..=k];
                        for (g, (model, &ours)) in goals.goals.iter().zip(p.costs()).enumerate() {
                            let paper: f64 = samples
                                .iter()
                                .map(|&y| paper_cost(&model.rollout, y, cosine))
                                .sum();
                            assert!(
                                (ours - paper).abs() < 1e-9,
                                "{kind:?} {cosine:?} K={window} sample {k} goal {g}: {ours} vs {paper}"
                            );
                            let prior = if kind == PredictorKind::FullHistory {
                                log[g]
                            } else {
                                -(n as f64).ln()
                            };
                            log[g] = prior - paper * paper;
                        }
                        for (ours, paper) in p.posterior().iter().zip(paper_posterior(&log)) {
                            assert!(
                                (ours - paper).abs() < 1e-9,
                                "{kind:?} K={window}: {ours} vs {paper}"
                            );
                        }
                    }
                }
            }
        }
    }
}

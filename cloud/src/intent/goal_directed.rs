//! The goal-directed baselines the paper's predictor is compared with: MaxEnt inverse optimal
//! control and soft-Q, whose belief follows how much closer each sample brings the hand to
//! each goal's end.

use std::sync::Arc;

use atmas_proto::vec3::{V3, norm, sub};

use super::cost::GoalSet;
use super::{Predictor, normalise};

/// Highest belief soft-Q lets any goal reach.
pub const SOFTQ_CLIP: f64 = 0.99;

/// How a [`GoalDirected`] predictor updates its belief.
#[derive(Debug, Clone, Copy)]
pub(super) enum Rule {
    /// Dragan–Srinivasa MaxEnt with Euclidean value functions: the belief depends only on where
    /// the motion started and where it is now.
    MaxEnt { start: Option<V3> },
    /// Recursive soft-Q: `b(g) ∝ b(g)·exp(β(Q_g − V_g))` per step, with Euclidean costs, and no
    /// goal's belief above [`SOFTQ_CLIP`] so that a change of mind can still be followed.
    SoftQ { last: Option<V3> },
}

/// The baselines that reason about distances to the goals' positions rather than about the
/// offline motions: MaxEnt and soft-Q.
#[derive(Debug)]
pub struct GoalDirected {
    goals: Arc<GoalSet>,
    beta: f64,
    rule: Rule,
    log: Vec<f64>,
    post: Vec<f64>,
    zeros: Vec<f64>,
}

impl GoalDirected {
    pub(super) fn new(goals: Arc<GoalSet>, beta: f64, rule: Rule) -> Self {
        let n = goals.goals.len();
        Self {
            goals,
            beta,
            rule,
            log: vec![-(n as f64).ln(); n],
            post: vec![1.0 / n as f64; n],
            zeros: vec![0.0; n],
        }
    }

    /// Caps the best goal's belief at [`SOFTQ_CLIP`], sharing the rest in proportion.
    fn clip(&mut self) {
        let n = self.post.len();
        let (best, p) = self.best();
        if p <= SOFTQ_CLIP || n < 2 {
            return;
        }
        let rest = 1.0 - p;
        for (i, q) in self.post.iter_mut().enumerate() {
            *q = if i == best {
                SOFTQ_CLIP
            } else if rest > 0.0 {
                *q / rest * (1.0 - SOFTQ_CLIP)
            } else {
                (1.0 - SOFTQ_CLIP) / (n - 1) as f64
            };
        }
        for (l, &q) in self.log.iter_mut().zip(&self.post) {
            *l = q.ln();
        }
    }
}

impl Predictor for GoalDirected {
    fn observe(&mut self, y: V3) -> bool {
        match &mut self.rule {
            Rule::MaxEnt { start } => {
                let s = *start.get_or_insert(y);
                for (l, g) in self.log.iter_mut().zip(&self.goals.goals) {
                    *l = self.beta * (norm(sub(s, g.end())) - norm(sub(y, g.end())));
                }
                normalise(&self.log, &mut self.post);
            }
            Rule::SoftQ { last } => {
                let Some(prev) = last.replace(y) else {
                    return false;
                };
                let step = norm(sub(y, prev));
                for (l, g) in self.log.iter_mut().zip(&self.goals.goals) {
                    // Q_g(s, a) − V_g(s) = −(‖a‖ + V_g(s')) + V_g(s).
                    *l += self.beta * (norm(sub(prev, g.end())) - norm(sub(y, g.end())) - step);
                }
                normalise(&self.log, &mut self.post);
                self.clip();
            }
        }
        true
    }

    fn posterior(&self) -> &[f64] {
        &self.post
    }

    fn costs(&self) -> &[f64] {
        &self.zeros
    }

    fn goals(&self) -> &Arc<GoalSet> {
        &self.goals
    }

    fn reset(&mut self) {
        let n = self.post.len();
        self.rule = match self.rule {
            Rule::MaxEnt { .. } => Rule::MaxEnt { start: None },
            Rule::SoftQ { .. } => Rule::SoftQ { last: None },
        };
        self.log.fill(-(n as f64).ln());
        self.post.fill(1.0 / n as f64);
    }
}

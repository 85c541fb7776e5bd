//! Goal prediction: the paper's predictor (Algorithms 1–2, eqs. 4–7), its variants, and the
//! baselines it is compared with, all behind one [`Predictor`] trait.
//!
//! Every predictor keeps its belief as log-probabilities normalised by log-sum-exp: `exp(−C²)`
//! underflows to zero for every goal on ordinary inputs, and a naive `0/0` gives NaN. No
//! predictor here can output NaN or an all-zero posterior.

use std::sync::Arc;

use atmas_proto::msg::{GoalId, MotionLibrary};

use crate::Error;

type V3 = [f64; 3];

#[inline]
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// `arccos` for `x ∈ [−1, 1]` to within 2·10⁻⁸ rad (Abramowitz & Stegun 4.4.46).
///
/// The cost takes one arccos per goal and sample; the library call is most of the predictor's
/// time, this polynomial a fraction of it, and its error is far below any difference between
/// two reaches.
#[inline]
pub fn fast_acos(x: f64) -> f64 {
    let a = x.abs().min(1.0);
    let poly = 1.570_796_305_0
        + a * (-0.214_598_801_6
            + a * (0.088_978_987_4
                + a * (-0.050_174_304_6
                    + a * (0.030_891_881_0
                        + a * (-0.017_088_125_6 + a * (0.006_670_090_1 - a * 0.001_262_491_1))))));
    let r = (1.0 - a).sqrt() * poly;
    if x < 0.0 { std::f64::consts::PI - r } else { r }
}

/// One goal's offline motion `y_dmp(g)`, with what the cost needs precomputed.
#[derive(Debug, Clone)]
pub struct GoalModel {
    /// The goal.
    pub id: GoalId,
    /// `y_dmp(g)`: the DMP rollout, N samples.
    pub rollout: Vec<V3>,
    y0: V3,
    yg: V3,
    inv_extent: f64,
    /// `1/‖ref‖` per rollout sample (0 for a zero vector), for the absolute cosine term.
    inv_norms: Vec<f64>,
    /// `ref − y0` and `1/‖ref − y0‖` (0 for a zero vector) per rollout sample, for the
    /// displacement cosine term.
    displaced: Vec<(V3, f64)>,
}

impl GoalModel {
    /// A model from a rollout of at least two samples whose end differs from its start.
    pub fn new(id: GoalId, rollout: Vec<V3>) -> Result<Self, Error> {
        let bad = |reason: &str| Error::Library(format!("goal {id}: {reason}"));
        if rollout.len() < 2 {
            return Err(bad("rollout has fewer than 2 samples"));
        }
        if rollout.iter().flatten().any(|v| !v.is_finite()) {
            return Err(bad("rollout is not finite"));
        }
        let (y0, yg) = (rollout[0], rollout[rollout.len() - 1]);
        let extent = norm(sub(yg, y0));
        if extent < 1e-9 {
            return Err(bad("rollout ends where it starts"));
        }
        let inv = |n: f64| if n > 0.0 { 1.0 / n } else { 0.0 };
        let inv_norms = rollout.iter().map(|&r| inv(norm(r))).collect();
        let displaced = rollout
            .iter()
            .map(|&r| {
                let d = sub(r, y0);
                (d, inv(norm(d)))
            })
            .collect();
        Ok(Self {
            id,
            rollout,
            y0,
            yg,
            inv_extent: 1.0 / extent,
            inv_norms,
            displaced,
        })
    }

    /// Start of the offline motion, `y0`.
    pub fn start(&self) -> V3 {
        self.y0
    }

    /// End of the offline motion, `yg`: the goal's position.
    pub fn end(&self) -> V3 {
        self.yg
    }

    /// Algorithm 2: the index of the reference sample for position `y`, through the
    /// trajectory ratio `t_r = ‖y − y0‖ / ‖yg − y0‖` (eq. 4).
    #[inline]
    pub fn reference_index(&self, y: V3) -> usize {
        self.index_at(norm(sub(y, self.y0)))
    }

    /// [`GoalModel::reference_index`] from `‖y − y0‖`.
    #[inline(always)]
    fn index_at(&self, distance_from_start: f64) -> usize {
        let n = self.rollout.len();
        let ratio = distance_from_start * self.inv_extent;
        if ratio >= 1.0 {
            return n - 1;
        }
        // uptoIndex = ⌊t_r·N⌋; the reference is the last sample of y_dmp[0:uptoIndex], or the
        // first sample when uptoIndex is 0.
        let upto = (ratio * n as f64) as usize;
        upto.saturating_sub(1).min(n - 1)
    }

    /// One sample's term of the user cost (eq. 6): angle between `y` and its reference plus
    /// their distance. `cosine` picks absolute positions (the paper) or displacements from `y0`.
    pub fn cost(&self, y: V3, cosine: Cosine) -> f64 {
        let n = norm(y);
        self.sample_cost(y, if n > 0.0 { 1.0 / n } else { 0.0 }, cosine)
    }

    /// [`GoalModel::cost`] with `1/‖y‖` (0 for the origin) computed once for every goal.
    // Inlined into the per-goal loop so the goals' independent sqrt chains can overlap.
    #[inline(always)]
    fn sample_cost(&self, y: V3, inv_y_norm: f64, cosine: Cosine) -> f64 {
        // ‖y − y0‖ serves both the trajectory ratio and the displacement cosine.
        let dy = sub(y, self.y0);
        let dy_norm = norm(dy);
        let i = self.index_at(dy_norm);
        let r = self.rollout[i];
        // A zero vector has no direction: count it as aligned rather than NaN.
        let cos = match cosine {
            Cosine::Absolute => {
                let scale = inv_y_norm * self.inv_norms[i];
                if scale > 0.0 { dot(y, r) * scale } else { 1.0 }
            }
            Cosine::Displacement => {
                let (dr, inv_dr_norm) = self.displaced[i];
                let den = dy_norm * inv_dr_norm;
                if den > 0.0 {
                    dot(dy, dr) * (inv_dr_norm / dy_norm)
                } else {
                    1.0
                }
            }
        };
        fast_acos(cos.clamp(-1.0, 1.0)) + norm(sub(y, r))
    }
}

/// The goals of one motion-library version, shared by every robot's predictor.
#[derive(Debug, Clone)]
pub struct GoalSet {
    /// Library version the models come from.
    pub version: u64,
    /// One model per goal.
    pub goals: Vec<GoalModel>,
}

impl GoalSet {
    /// The goal models of `library`.
    pub fn from_library(library: &MotionLibrary) -> Result<Arc<Self>, Error> {
        let goals = library
            .primitives
            .iter()
            .map(|p| GoalModel::new(p.goal, p.rollout.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        if goals.is_empty() {
            return Err(Error::Library(format!(
                "library version {} has no goals",
                library.version
            )));
        }
        Ok(Arc::new(Self {
            version: library.version,
            goals,
        }))
    }
}

/// Which positions the cosine term of the cost compares.
///
/// The default is `Displacement`: on `atmas bench intent` it is as often right at 50 % of the
/// motion as the paper's absolute form, settles earlier, and does not depend on where the robot
/// base happens to be (BENCHMARKS.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cosine {
    /// Positions in the robot base frame, as the paper writes it (depends on the origin).
    Absolute,
    /// Displacements from the DMP's start `y0` (independent of the origin).
    #[default]
    Displacement,
}

/// Which predictor to run; configs spell them as the command line does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PredictorKind {
    /// The paper: a window of K samples, reset once full.
    #[default]
    Paper,
    /// The paper's cost over a sliding window of the last K samples, updated every sample.
    Sliding,
    /// The paper's reference [11] as the paper describes it: window likelihoods multiplied
    /// over the whole history.
    #[serde(rename = "full-history")]
    FullHistory,
    /// Dragan–Srinivasa MaxEnt: `P(g|ξ) ∝ P(g) exp(β(V_g(S) − V_g(U)))`, `V` Euclidean.
    MaxEnt,
    /// Recursive soft-Q belief update with beliefs clipped at 0.99.
    SoftQ,
}

impl PredictorKind {
    /// Every kind, for comparisons.
    pub const ALL: [PredictorKind; 5] = [
        PredictorKind::Paper,
        PredictorKind::Sliding,
        PredictorKind::FullHistory,
        PredictorKind::MaxEnt,
        PredictorKind::SoftQ,
    ];

    /// Name as the command line spells it.
    pub const fn as_str(self) -> &'static str {
        match self {
            PredictorKind::Paper => "paper",
            PredictorKind::Sliding => "sliding",
            PredictorKind::FullHistory => "full-history",
            PredictorKind::MaxEnt => "maxent",
            PredictorKind::SoftQ => "softq",
        }
    }
}

/// Predictor settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorSettings {
    /// Which predictor.
    pub kind: PredictorKind,
    /// Window length K, samples.
    pub window: usize,
    /// The cosine term's positions.
    pub cosine: Cosine,
    /// Rationality β of MaxEnt and soft-Q, per metre.
    pub beta: f64,
}

impl Default for PredictorSettings {
    fn default() -> Self {
        Self {
            kind: PredictorKind::Paper,
            window: 10,
            cosine: Cosine::default(),
            beta: 30.0,
        }
    }
}

impl PredictorSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), Error> {
        if !(1..=10_000).contains(&self.window) {
            return Err(Error::Config {
                field: "window",
                reason: format!("{} is outside 1..=10000", self.window),
            });
        }
        if !(self.beta.is_finite() && self.beta > 0.0) {
            return Err(Error::Config {
                field: "beta",
                reason: format!("{} is not positive", self.beta),
            });
        }
        Ok(())
    }

    /// A predictor of this kind over `goals`, with uniform priors.
    pub fn build(&self, goals: Arc<GoalSet>) -> Box<dyn Predictor> {
        match self.kind {
            PredictorKind::Paper => Box::new(WindowPredictor::new(goals, *self, false, false)),
            PredictorKind::Sliding => Box::new(WindowPredictor::new(goals, *self, true, false)),
            PredictorKind::FullHistory => Box::new(WindowPredictor::new(goals, *self, false, true)),
            PredictorKind::MaxEnt => Box::new(GoalDirected::new(
                goals,
                self.beta,
                Rule::MaxEnt { start: None },
            )),
            PredictorKind::SoftQ => Box::new(GoalDirected::new(
                goals,
                self.beta,
                Rule::SoftQ { last: None },
            )),
        }
    }
}

/// A goal predictor fed one end-effector position at a time.
pub trait Predictor: Send + std::fmt::Debug {
    /// Feeds a position; `true` when the posterior was updated.
    fn observe(&mut self, y: V3) -> bool;
    /// Posterior per goal, in the goal set's order; sums to 1.
    fn posterior(&self) -> &[f64];
    /// The last user cost per goal (eq. 6) where the predictor has one, else zeros.
    fn costs(&self) -> &[f64];
    /// The goal set it predicts over.
    fn goals(&self) -> &Arc<GoalSet>;
    /// Forgets everything observed.
    fn reset(&mut self);

    /// Index of the most probable goal and its probability.
    fn best(&self) -> (usize, f64) {
        self.posterior()
            .iter()
            .copied()
            .enumerate()
            .fold((0, f64::MIN), |b, (i, p)| if p > b.1 { (i, p) } else { b })
    }
}

/// Normalises log-weights in place into probabilities (`out`), by log-sum-exp.
fn normalise(log: &[f64], out: &mut [f64]) {
    let max = log.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        // Nothing to tell the goals apart: uniform, never NaN.
        out.fill(1.0 / out.len() as f64);
        return;
    }
    let mut sum = 0.0;
    for (o, &l) in out.iter_mut().zip(log) {
        *o = (l - max).exp();
        sum += *o;
    }
    for o in out.iter_mut() {
        *o /= sum;
    }
}

/// The paper's predictor and its window variants.
#[derive(Debug)]
pub struct WindowPredictor {
    goals: Arc<GoalSet>,
    settings: PredictorSettings,
    sliding: bool,
    accumulate: bool,
    /// Sliding window: per-sample costs of the last K samples, `window × goals`, row per sample.
    ring: Vec<f64>,
    /// Reset window: the cost sums of the window being filled.
    partial: Vec<f64>,
    filled: usize,
    head: usize,
    log_prior: Vec<f64>,
    log_post: Vec<f64>,
    post: Vec<f64>,
    cost: Vec<f64>,
}

impl WindowPredictor {
    fn new(
        goals: Arc<GoalSet>,
        settings: PredictorSettings,
        sliding: bool,
        accumulate: bool,
    ) -> Self {
        let n = goals.goals.len();
        let log_prior = vec![-(n as f64).ln(); n];
        Self {
            ring: if sliding {
                vec![0.0; settings.window * n]
            } else {
                Vec::new()
            },
            partial: vec![0.0; n],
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
}

impl Predictor for WindowPredictor {
    fn observe(&mut self, y: V3) -> bool {
        let n = self.goals.goals.len();
        let k = self.settings.window;
        let y_norm = norm(y);
        let inv = if y_norm > 0.0 { 1.0 / y_norm } else { 0.0 };
        let cosine = self.settings.cosine;
        if self.sliding {
            let row = &mut self.ring[self.head * n..(self.head + 1) * n];
            for (c, g) in row.iter_mut().zip(&self.goals.goals) {
                *c = g.sample_cost(y, inv, cosine);
            }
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
        } else {
            // The reset window needs no buffer of costs, only their running sums.
            for (acc, g) in self.partial.iter_mut().zip(&self.goals.goals) {
                *acc += g.sample_cost(y, inv, cosine);
            }
            self.filled += 1;
            if self.filled < k {
                return false;
            }
            self.cost.copy_from_slice(&self.partial);
            // Algorithm 1, line 12: reset the buffer.
            self.partial.fill(0.0);
            self.filled = 0;
        }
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
        self.partial.fill(0.0);
        self.log_post.copy_from_slice(&self.log_prior);
        self.post.fill(1.0 / n as f64);
        self.cost.fill(0.0);
    }
}

/// Highest belief soft-Q lets any goal reach.
pub const SOFTQ_CLIP: f64 = 0.99;

/// How a [`GoalDirected`] predictor updates its belief.
#[derive(Debug, Clone, Copy)]
enum Rule {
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
    fn new(goals: Arc<GoalSet>, beta: f64, rule: Rule) -> Self {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_acos_is_within_its_bound() {
        let worst = (0..=200_000)
            .map(|i| -1.0 + i as f64 / 100_000.0)
            .map(|x: f64| (fast_acos(x) - x.acos()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 3e-8, "worst error {worst}");
    }
}

//! Goal prediction: the paper's predictor (Algorithms 1–2, eqs. 4–7), its variants, and the
//! baselines it is compared with, all behind one [`Predictor`] trait.
//!
//! Every predictor keeps its belief as log-probabilities normalised by log-sum-exp: `exp(−C²)`
//! underflows to zero for every goal on ordinary inputs, and a naive `0/0` gives NaN. No
//! predictor here can output NaN or an all-zero posterior.
//!
//! [`cost`] is the user cost and the kernel that computes it, [`window`] the paper's predictor,
//! [`goal_directed`] the baselines; the settings that choose between them are here.

use std::sync::Arc;

use atmas_proto::vec3::V3;

use crate::Error;

mod cost;
mod goal_directed;
#[cfg(test)]
mod paper;
mod replay;
mod window;

pub use cost::{GoalModel, GoalSet, fast_acos};
pub use goal_directed::{GoalDirected, SOFTQ_CLIP};
pub use replay::{Replay, ReplayRow};
pub use window::WindowPredictor;

use goal_directed::Rule;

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

impl std::str::FromStr for PredictorKind {
    type Err = Error;

    /// A kind by the name [`PredictorKind::as_str`] gives it.
    fn from_str(s: &str) -> Result<Self, Error> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| Error::Config {
                field: "predictor",
                reason: format!(
                    "{s:?} is not one of {}",
                    Self::ALL.map(Self::as_str).join(", ")
                ),
            })
    }
}

impl std::str::FromStr for Cosine {
    type Err = Error;

    /// `absolute` or `displacement`.
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "absolute" => Ok(Cosine::Absolute),
            "displacement" => Ok(Cosine::Displacement),
            other => Err(Error::Config {
                field: "cosine",
                reason: format!("{other:?} is not absolute or displacement"),
            }),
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
        // exp(0) = 1 exactly; the best goal needs no call.
        *o = if l == max { 1.0 } else { (l - max).exp() };
        sum += *o;
    }
    for o in out.iter_mut() {
        *o /= sum;
    }
}

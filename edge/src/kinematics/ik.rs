//! Inverse kinematics: damped least squares (Levenberg–Marquardt) with joint-limit clamping and
//! random restarts within a time budget.

use std::time::{Duration, Instant};

use nalgebra::{Cholesky, Isometry3, Matrix6, Matrix6xX, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::Error;
use crate::kinematics::chain::{Chain, JointKind};

/// What the solver is asked to match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Goal {
    /// Position and orientation of the tip.
    Pose,
    /// Position of the tip only; the orientation is free.
    Position,
}

/// When a solve counts as reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Largest distance between the tip and the target position (m).
    pub position: f64,
    /// Largest rotation angle between the tip and the target orientation (rad), the norm of
    /// the rotation vector `log(R_target · R_tipᵀ)`. Ignored for [`Goal::Position`].
    pub rotation: f64,
}

impl Default for Tolerance {
    /// 10 µm and 10 µrad: the 1e-5 of the TRAC-IK benchmarks, here bounding the norms, which
    /// is stricter than TRAC-IK's bound on each twist component.
    fn default() -> Self {
        Self {
            position: 1e-5,
            rotation: 1e-5,
        }
    }
}

/// How the solver searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverOptions {
    /// When a solve counts as reached.
    pub tolerance: Tolerance,
    /// Wall-clock time one solve may take before it returns its best configuration.
    pub budget: Duration,
    /// Iterations over all attempts before a solve returns its best configuration, however
    /// much of the budget is left: a bound that does not depend on the machine's speed.
    pub max_iterations: u32,
    /// Iterations from one start before a random restart, at most.
    pub attempt_iterations: u32,
    /// Consecutive iterations that fail to halve the squared error before a random restart.
    pub patience: u32,
    /// Seed of the restarts' random configurations.
    pub seed: u64,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            tolerance: Tolerance::default(),
            budget: Duration::from_millis(5),
            max_iterations: u32::MAX,
            attempt_iterations: 60,
            patience: 1,
            seed: 0,
        }
    }
}

/// How close the solver's configuration came, and what it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Residual {
    /// Distance from the target position (m).
    pub position: f64,
    /// Rotation angle from the target orientation (rad); zero for [`Goal::Position`].
    pub rotation: f64,
    /// Iterations over all attempts.
    pub iterations: u32,
    /// Random restarts after the first attempt.
    pub restarts: u32,
}

/// The result of a solve; the configuration itself is [`Solver::joints`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[must_use]
pub enum Outcome {
    /// The target was reached within tolerance.
    Solved(Residual),
    /// The budget ran out; [`Solver::joints`] holds the closest configuration found.
    NotSolved(Residual),
}

impl Outcome {
    /// Whether the target was reached.
    pub fn is_solved(&self) -> bool {
        matches!(self, Self::Solved(_))
    }

    /// The residual, solved or not.
    pub fn residual(&self) -> Residual {
        match *self {
            Self::Solved(r) | Self::NotSolved(r) => r,
        }
    }
}

/// The smallest damping, in m² (or rad²): keeps the step bounded where the Jacobian loses
/// rank, small enough that convergence near a solution stays nearly Gauss–Newton.
const DAMPING_FLOOR: f64 = 1e-9;

/// An inverse-kinematics solver for one chain. It owns every buffer it needs, so a solve does
/// not allocate; reuse it across solves.
#[derive(Debug)]
pub struct Solver {
    chain: Chain,
    options: SolverOptions,
    rng: ChaCha8Rng,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Where restarts sample: the limits, or one turn for a continuous joint.
    sample_lower: Vec<f64>,
    sample_upper: Vec<f64>,
    q: Vec<f64>,
    best: Vec<f64>,
    jacobian: Matrix6xX<f64>,
}

impl Solver {
    /// A solver for `chain`.
    pub fn new(chain: Chain, options: SolverOptions) -> Self {
        let n = chain.dof();
        let (lower, upper) = chain
            .joints()
            .iter()
            .map(|j| (j.lower(), j.upper()))
            .unzip();
        let (sample_lower, sample_upper) = chain
            .joints()
            .iter()
            .map(|j| match j.kind() {
                JointKind::Continuous => (-std::f64::consts::PI, std::f64::consts::PI),
                _ => (j.lower(), j.upper()),
            })
            .unzip();
        Self {
            chain,
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            options,
            lower,
            upper,
            sample_lower,
            sample_upper,
            q: vec![0.0; n],
            best: vec![0.0; n],
            jacobian: Matrix6xX::zeros(n),
        }
    }

    /// The chain solved for.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The options in use.
    pub fn options(&self) -> &SolverOptions {
        &self.options
    }

    /// The configuration of the last solve: the solution, or the closest one found.
    pub fn joints(&self) -> &[f64] {
        &self.best
    }

    /// Solves for `target` (the tip pose in the base frame), starting from `seed`.
    ///
    /// Errors only on bad input: a seed of the wrong length, or a non-finite target or seed.
    /// Not reaching the target is [`Outcome::NotSolved`].
    pub fn solve(
        &mut self,
        target: &Isometry3<f64>,
        goal: Goal,
        seed: &[f64],
    ) -> Result<Outcome, Error> {
        let started = Instant::now();
        self.check(target, seed)?;
        let tolerance = self.options.tolerance;
        let rotation_weight = match goal {
            Goal::Pose => 1.0,
            Goal::Position => 0.0,
        };

        for ((q, s), (lo, hi)) in self
            .q
            .iter_mut()
            .zip(seed)
            .zip(self.lower.iter().zip(&self.upper))
        {
            *q = s.clamp(*lo, *hi);
        }
        self.best.copy_from_slice(&self.q);
        let mut best = Residual {
            position: f64::INFINITY,
            rotation: f64::INFINITY,
            iterations: 0,
            restarts: 0,
        };
        let mut best_cost = f64::INFINITY;
        let mut attempt_iterations = 0;
        let mut previous_cost = f64::INFINITY;
        let mut stalled = 0;
        let mut iterations = 0;
        let mut restarts = 0;
        loop {
            let pose = self.chain.jacobian_unchecked(&self.q, &mut self.jacobian);
            let error = pose_error(&pose, target, rotation_weight);
            let position = error.fixed_rows::<3>(0).norm();
            let rotation = error.fixed_rows::<3>(3).norm();
            let cost = error.norm_squared();
            if cost < best_cost {
                best_cost = cost;
                best = Residual {
                    position,
                    rotation,
                    iterations,
                    restarts,
                };
                self.best.copy_from_slice(&self.q);
            }
            if position <= tolerance.position && rotation <= tolerance.rotation {
                self.best.copy_from_slice(&self.q);
                return Ok(Outcome::Solved(Residual {
                    position,
                    rotation,
                    iterations,
                    restarts,
                }));
            }
            if iterations >= self.options.max_iterations || started.elapsed() >= self.options.budget
            {
                best.iterations = iterations;
                best.restarts = restarts;
                return Ok(Outcome::NotSolved(best));
            }
            iterations += 1;
            attempt_iterations += 1;
            // Near a solution the error falls quadratically; an attempt that stops halving it
            // is stuck at a joint limit or in a local minimum, and a fresh start is cheaper.
            stalled = if cost > 0.5 * previous_cost {
                stalled + 1
            } else {
                0
            };
            previous_cost = cost;
            if attempt_iterations > self.options.attempt_iterations
                || stalled > self.options.patience
            {
                attempt_iterations = 0;
                stalled = 0;
                previous_cost = f64::INFINITY;
                restarts += 1;
                self.restart();
                continue;
            }
            if rotation_weight == 0.0 {
                self.jacobian.fixed_rows_mut::<3>(3).fill(0.0);
            }
            if !self.step(cost, &error) {
                // Only non-finite entries break a positive-definite matrix; start over.
                attempt_iterations = self.options.attempt_iterations;
            }
        }
    }

    /// A seed of the chain's joint count and a target, all finite.
    fn check(&self, target: &Isometry3<f64>, seed: &[f64]) -> Result<(), Error> {
        let n = self.chain.dof();
        if seed.len() != n {
            return Err(Error::JointCount {
                expected: n,
                got: seed.len(),
            });
        }
        if seed.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "IK seed" });
        }
        if !target.translation.vector.iter().all(|v| v.is_finite())
            || !target.rotation.coords.iter().all(|v| v.is_finite())
        {
            return Err(Error::NonFinite { what: "IK target" });
        }
        Ok(())
    }

    /// A fresh start, drawn within the sampling limits.
    fn restart(&mut self) {
        for i in 0..self.q.len() {
            self.q[i] = self
                .rng
                .random_range(self.sample_lower[i]..=self.sample_upper[i]);
        }
    }

    /// One damped least-squares step from the Jacobian in place towards `error`, whose
    /// squared norm is `cost`; false if the normal matrix was not positive definite.
    #[inline]
    fn step(&mut self, cost: f64, error: &Vector6<f64>) -> bool {
        // Damping grows with the squared error (Sugihara 2011): far from the target the
        // step is short and safe, near it the method turns Gauss–Newton.
        let damping = 0.5 * cost + DAMPING_FLOOR;
        let Some(step) = damped_step(&self.jacobian, damping, error) else {
            return false;
        };
        for i in 0..self.q.len() {
            let dq = self.jacobian.fixed_view::<6, 1>(0, i).dot(&step);
            self.q[i] = (self.q[i] + dq).clamp(self.lower[i], self.upper[i]);
        }
        true
    }
}

/// The damped least-squares step in task space, `(J Jᵀ + λI)⁻¹ e`: the joint step is `Jᵀ`
/// times it. `None` if the normal matrix is not positive definite, which only non-finite
/// entries cause.
#[inline]
pub(crate) fn damped_step(
    jacobian: &Matrix6xX<f64>,
    damping: f64,
    error: &Vector6<f64>,
) -> Option<Vector6<f64>> {
    let mut normal = Matrix6::from_diagonal_element(damping);
    for c in 0..jacobian.ncols() {
        let column = jacobian.fixed_view::<6, 1>(0, c);
        normal.ger(1.0, &column, &column, 1.0);
    }
    Some(Cholesky::new(normal)?.solve(error))
}

/// The twist that moves `pose` onto `target`: position difference and the rotation vector of
/// `R_target · R_poseᵀ`, both in the base frame; the rotation part scaled by `rotation_weight`.
#[inline]
pub(crate) fn pose_error(
    pose: &Isometry3<f64>,
    target: &Isometry3<f64>,
    rotation_weight: f64,
) -> Vector6<f64> {
    let dp = target.translation.vector - pose.translation.vector;
    let dr = if rotation_weight == 0.0 {
        Vector3::zeros()
    } else {
        (target.rotation * pose.rotation.inverse()).scaled_axis() * rotation_weight
    };
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

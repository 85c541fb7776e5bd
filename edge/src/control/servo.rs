//! Tracking a moving end-effector target one control tick at a time.
//!
//! Each tick takes damped least-squares steps from the current joints towards the target and
//! scales the whole joint step down until every joint is within its velocity limit. There are
//! no restarts: a restart is a jump, and a teleoperated arm must never jump. Near a singularity
//! the damping grows with the loss of manipulability (Nakamura and Hanafusa 1986), so the arm
//! slows smoothly in the direction it cannot move instead of stopping: the false singularity
//! stops that users of other servo loops complain about cannot happen here.

use nalgebra::{Isometry3, Matrix3, Matrix6xX, Vector6};

use crate::error::Error;
use crate::kinematics::chain::Chain;
use crate::kinematics::ik::{Goal, damped_step, pose_error};

/// How the servo tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoOptions {
    /// Damping at a singularity, m (λ of λ²).
    pub max_damping: f64,
    /// Manipulability below which damping starts to grow.
    pub manipulability_threshold: f64,
    /// Damped least-squares iterations per tick.
    pub iterations: usize,
    /// Fraction of each URDF velocity limit the servo may use.
    pub velocity_scale: f64,
    /// Position error above which a step that makes no progress is a failure, m.
    pub tolerance: f64,
    /// Fastest the tool is steered towards its target, m/s: far from the target (the arm
    /// lagging at the edge of its reach) a full step would swing the joints wildly.
    pub max_tool_speed: f64,
    /// Fastest the tool is turned towards its target, rad/s.
    pub max_tool_turn_rate: f64,
}

impl Default for ServoOptions {
    fn default() -> Self {
        Self {
            max_damping: 0.05,
            manipulability_threshold: 0.04,
            iterations: 2,
            velocity_scale: 0.8,
            tolerance: 0.01,
            max_tool_speed: 1.0,
            max_tool_turn_rate: 3.0,
        }
    }
}

/// What one tick of tracking did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Position error to the target after the step, m.
    pub position_error: f64,
    /// Rotation error to the target after the step, rad.
    pub rotation_error: f64,
    /// Factor the step was scaled by to respect velocity limits (1: not scaled).
    pub speed_scale: f64,
    /// Manipulability √det(J Jᵀ) where the step started.
    pub manipulability: f64,
    /// Whether the target is out of reach: far, and the step brought it no nearer.
    pub stuck: bool,
}

/// A damped least-squares tracker for one chain; it owns its buffers, so a tick does not
/// allocate.
#[derive(Debug, Clone)]
pub struct Servo {
    chain: Chain,
    options: ServoOptions,
    jacobian: Matrix6xX<f64>,
    work: Vec<f64>,
}

impl Servo {
    /// A servo for `chain`.
    pub fn new(chain: Chain, options: ServoOptions) -> Self {
        let n = chain.dof();
        Self {
            chain,
            options,
            jacobian: Matrix6xX::zeros(n),
            work: vec![0.0; n],
        }
    }

    /// The chain it drives.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// Writes into `out` the joints one tick of `dt` seconds after `q`, moving towards
    /// `target`, within every joint's position and velocity limits.
    pub fn step(
        &mut self,
        q: &[f64],
        target: &Isometry3<f64>,
        goal: Goal,
        dt: f64,
        out: &mut [f64],
    ) -> Result<Tracking, Error> {
        self.check(target, dt, out)?;
        let start_pose = self.chain.jacobian(q, &mut self.jacobian)?;
        let weight = match goal {
            Goal::Pose => 1.0,
            Goal::Position => 0.0,
        };
        let start_error = pose_error(&start_pose, target, weight);
        let manipulability = self.manipulability(goal);
        self.work.copy_from_slice(q);
        for iteration in 0..self.options.iterations {
            let mut error = if iteration == 0 {
                start_error
            } else {
                let pose = self
                    .chain
                    .jacobian_unchecked(&self.work, &mut self.jacobian);
                pose_error(&pose, target, weight)
            };
            let per_iteration = dt / self.options.iterations as f64;
            clamp_norm(&mut error, 0, self.options.max_tool_speed * per_iteration);
            clamp_norm(
                &mut error,
                3,
                self.options.max_tool_turn_rate * per_iteration,
            );
            if weight == 0.0 {
                self.jacobian.fixed_rows_mut::<3>(3).fill(0.0);
            }
            let w = if iteration == 0 {
                manipulability
            } else {
                self.manipulability(goal)
            };
            let Some(step) = damped_step(&self.jacobian, self.damping(w), &error) else {
                break;
            };
            for i in 0..self.work.len() {
                self.work[i] += self.jacobian.fixed_view::<6, 1>(0, i).dot(&step);
            }
        }
        let speed_scale = self.limit_speed(q, dt, out);
        let end_pose = self.chain.forward_unchecked(out);
        let end_error = pose_error(&end_pose, target, weight);
        let position_error = end_error.fixed_rows::<3>(0).norm();
        let rotation_error = end_error.fixed_rows::<3>(3).norm();
        // The step is steered by position and rotation clamped apart, so it may trade one for
        // the other; it is stuck only if it gains on neither.
        let gained = |rows: usize, end: f64| start_error.fixed_rows::<3>(rows).norm() - end > 1e-7;
        Ok(Tracking {
            position_error,
            rotation_error,
            speed_scale,
            manipulability,
            stuck: position_error > self.options.tolerance
                && !gained(0, position_error)
                && !gained(3, rotation_error),
        })
    }

    /// An output of the chain's joint count, a duration and a target, all finite.
    fn check(&self, target: &Isometry3<f64>, dt: f64, out: &[f64]) -> Result<(), Error> {
        let n = self.chain.dof();
        if out.len() != n {
            return Err(Error::JointCount {
                expected: n,
                got: out.len(),
            });
        }
        if !(dt.is_finite() && dt >= 0.0) {
            return Err(Error::NonFinite { what: "servo dt" });
        }
        if !target.translation.vector.iter().all(|v| v.is_finite())
            || !target.rotation.coords.iter().all(|v| v.is_finite())
        {
            return Err(Error::NonFinite {
                what: "servo target",
            });
        }
        Ok(())
    }

    /// Damping for manipulability `w`: none above the threshold, rising to the maximum as the
    /// arm nears a singularity.
    fn damping(&self, w: f64) -> f64 {
        let threshold = self.options.manipulability_threshold;
        let damping = if w < threshold {
            let k = 1.0 - w / threshold;
            self.options.max_damping.powi(2) * k * k
        } else {
            0.0
        };
        damping + 1e-9
    }

    /// Writes to `out` the step from `q` towards the solution in `work`, slowed so that no
    /// joint exceeds its scaled velocity limit over `dt` and clamped to the joint limits;
    /// returns the factor it was slowed by.
    fn limit_speed(&self, q: &[f64], dt: f64, out: &mut [f64]) -> f64 {
        // One factor for every joint keeps the direction of the motion, so the end effector
        // slows along its path instead of veering.
        let mut speed_scale: f64 = 1.0;
        for (i, joint) in self.chain.joints().iter().enumerate() {
            let dq = (self.work[i] - q[i]).abs();
            let allowed = joint.velocity() * self.options.velocity_scale * dt;
            if dq > allowed {
                speed_scale = speed_scale.min(allowed / dq);
            }
        }
        for (i, joint) in self.chain.joints().iter().enumerate() {
            out[i] =
                (q[i] + speed_scale * (self.work[i] - q[i])).clamp(joint.lower(), joint.upper());
        }
        speed_scale
    }

    /// √det(J Jᵀ) over the rows the goal uses: the volume of the velocities the arm can make.
    fn manipulability(&self, goal: Goal) -> f64 {
        let j = &self.jacobian;
        let det = match goal {
            Goal::Pose => (j * j.transpose()).determinant(),
            Goal::Position => {
                let linear = j.fixed_rows::<3>(0);
                let jjt: Matrix3<f64> = linear * linear.transpose();
                jjt.determinant()
            }
        };
        det.max(0.0).sqrt()
    }
}

/// Shortens the 3 rows of `v` from `start` to at most `limit` long, keeping their direction.
fn clamp_norm(v: &mut Vector6<f64>, start: usize, limit: f64) {
    let mut rows = v.fixed_rows_mut::<3>(start);
    let norm = rows.norm();
    if norm > limit {
        rows *= limit / norm;
    }
}

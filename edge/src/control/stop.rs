//! A controlled stop (IEC 60204-1 category 2): from the measured joint positions and
//! velocities to standstill within each joint's acceleration and jerk limits, then the stop
//! pose held with the drives on. Every joint decelerates over the same time `T`, the slowest
//! joint's, and along the same profile scaled to its speed, so the arm stops on the path it
//! was moving along rather than each joint on its own.
//!
//! The deceleration ramps up at constant jerk for `r·T`, holds for `(1 − 2r)·T` and ramps
//! down for `r·T`: a trapezoid of height `v₀/((1 − r)·T)`, whose slopes are the jerk,
//! `v₀/(r·(1 − r)·T²)`. Each joint's two limits give it a shortest `T` for each `r`, one
//! growing with `r` and one shrinking, so the largest over the joints has one minimum, which
//! a ternary search finds. Without jerk limits `r` is 0: uniform deceleration, and a joint
//! stops at `q₀ + v₀·(t − t²/2T)`. Either way a joint travels `v₀·T/2`. Fixed-size, so the
//! control loop plans and follows a stop without allocating.
//!
//! ```
//! use atmas_edge::Stop;
//!
//! let no_jerk_limit = [f64::INFINITY; 2];
//! let stop = Stop::plan(&[0.0, 1.0], &[1.0, -0.5], &[2.0, 2.0], &no_jerk_limit);
//! assert_eq!(stop.duration_s(), 0.5);
//! let mut q = [0.0; 2];
//! stop.at(10.0, &mut q);
//! assert_eq!(q, [0.25, 0.875]);
//! // A jerk limit adds the time the deceleration takes to ramp up and down.
//! let smooth = Stop::plan(&[0.0], &[1.0], &[2.0], &[20.0]);
//! assert!((smooth.duration_s() - 0.6).abs() < 1e-9);
//! ```

use atmas_proto::msg::MAX_JOINTS;

/// Steps of the ternary search for the ramps' share of the stop: each keeps two thirds, so
/// 60 leave 0.5·(2/3)⁶⁰ ≈ 1e-11 of it.
const SEARCH_STEPS: usize = 60;

/// A planned stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    q0: [f64; MAX_JOINTS],
    v0: [f64; MAX_JOINTS],
    n: usize,
    duration: f64,
    /// The share of the stop each jerk ramp takes, `0..=0.5`.
    ramp: f64,
}

impl Stop {
    /// The stop from positions `q` moving at `v`, each joint within its acceleration limit in
    /// `a_max` (rad/s² or m/s²) and its jerk limit in `j_max` (rad/s³ or m/s³; infinite for
    /// none). Joints past [`MAX_JOINTS`], or past the shortest of the slices, are not planned;
    /// a non-finite velocity or an acceleration limit that is not positive counts as a joint
    /// at rest, and a jerk limit that is not positive as none.
    pub fn plan(q: &[f64], v: &[f64], a_max: &[f64], j_max: &[f64]) -> Self {
        let n = q
            .len()
            .min(v.len())
            .min(a_max.len())
            .min(j_max.len())
            .min(MAX_JOINTS);
        let mut stop = Self {
            q0: [0.0; MAX_JOINTS],
            v0: [0.0; MAX_JOINTS],
            n,
            duration: 0.0,
            ramp: 0.0,
        };
        let mut jerk = [f64::INFINITY; MAX_JOINTS];
        let mut acceleration = [f64::INFINITY; MAX_JOINTS];
        for i in 0..n {
            let (vi, ai) = (v[i], a_max[i]);
            let moving = vi.is_finite() && ai.is_finite() && ai > 0.0;
            stop.q0[i] = q[i];
            stop.v0[i] = if moving { vi } else { 0.0 };
            acceleration[i] = ai;
            if j_max[i].is_finite() && j_max[i] > 0.0 {
                jerk[i] = j_max[i];
            }
        }
        // The shortest stop every joint can follow with ramps of share `r`.
        let shortest = |r: f64| {
            (0..n).fold(0.0_f64, |t, i| {
                let speed = stop.v0[i].abs();
                let by_acceleration = speed / (acceleration[i] * (1.0 - r));
                let by_jerk = if jerk[i].is_finite() {
                    (speed / (jerk[i] * r * (1.0 - r))).sqrt()
                } else {
                    0.0
                };
                t.max(by_acceleration).max(by_jerk)
            })
        };
        if jerk[..n].iter().all(|j| j.is_infinite()) {
            stop.duration = shortest(0.0);
            return stop;
        }
        let (mut low, mut high) = (0.0, 0.5);
        for _ in 0..SEARCH_STEPS {
            let (a, b) = (low + (high - low) / 3.0, high - (high - low) / 3.0);
            if shortest(a) <= shortest(b) {
                high = b;
            } else {
                low = a;
            }
        }
        stop.ramp = (low + high) / 2.0;
        stop.duration = shortest(stop.ramp);
        stop
    }

    /// How long the stop takes, s.
    pub fn duration_s(&self) -> f64 {
        self.duration
    }

    /// The joints it plans.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// Where the joints are `t` seconds into the stop (at its end from then on), into `out`.
    pub fn at(&self, t: f64, out: &mut [f64]) {
        let t = if t.is_finite() {
            t.clamp(0.0, self.duration)
        } else {
            self.duration
        };
        let travelled = if self.duration > 0.0 {
            self.duration * self.profile(t / self.duration)
        } else {
            0.0
        };
        for (i, o) in out.iter_mut().enumerate().take(self.n) {
            *o = self.q0[i] + self.v0[i] * travelled;
        }
    }

    /// How fast the joints move `t` seconds into the stop (at rest from its end), into `out`.
    pub fn velocity_at(&self, t: f64, out: &mut [f64]) {
        let tau = if t.is_finite() && self.duration > 0.0 {
            (t / self.duration).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let share = self.speed(tau);
        for (i, o) in out.iter_mut().enumerate().take(self.n) {
            *o = self.v0[i] * share;
        }
    }

    /// The share of its starting speed a joint keeps at `tau` (`0..=1`) of the stop.
    fn speed(&self, tau: f64) -> f64 {
        let r = self.ramp;
        if r <= 0.0 {
            return 1.0 - tau;
        }
        let d = 1.0 / (1.0 - r);
        if tau <= r {
            1.0 - d * tau * tau / (2.0 * r)
        } else if tau <= 1.0 - r {
            1.0 - d * (r / 2.0 + (tau - r))
        } else {
            d * (1.0 - tau).powi(2) / (2.0 * r)
        }
    }

    /// How far a joint starting at unit speed has gone at `tau` (`0..=1`) of the stop, in
    /// units of the stop's duration: 1/2 at its end.
    fn profile(&self, tau: f64) -> f64 {
        let r = self.ramp;
        if r <= 0.0 {
            return tau - tau * tau / 2.0;
        }
        // The deceleration's height, for the trapezoid's area to be one.
        let d = 1.0 / (1.0 - r);
        if tau <= r {
            tau - d * tau.powi(3) / (6.0 * r)
        } else if tau <= 1.0 - r {
            let u = tau - r;
            r - d * r * r / 6.0 + u - d * (r * u / 2.0 + u * u / 2.0)
        } else {
            0.5 - d * (1.0 - tau).powi(3) / (6.0 * r)
        }
    }

    /// How far each joint travels before it stands still, into `out` (signed).
    pub fn travel(&self, out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate().take(self.n) {
            *o = self.v0[i] * self.duration / 2.0;
        }
    }

    /// The largest distance a joint travels, rad or m.
    pub fn longest_travel(&self) -> f64 {
        (0..self.n)
            .map(|i| (self.v0[i] * self.duration / 2.0).abs())
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_joint_stops_at_once_within_its_limit_and_then_stays() {
        let (q, v, a) = ([0.0, 1.0, -1.0], [2.0, -1.0, 0.0], [4.0, 4.0, 4.0]);
        let stop = Stop::plan(&q, &v, &a, &[f64::INFINITY; 3]);
        // The first joint needs 0.5 s at its limit; the second is slowed to stop with it.
        assert_eq!(stop.duration_s(), 0.5);
        let mut before = q;
        let steps = 100;
        let dt = stop.duration_s() / f64::from(steps);
        let mut speed = v;
        for k in 1..=steps {
            let mut now = [0.0; 3];
            stop.at(dt * f64::from(k), &mut now);
            for i in 0..3 {
                let v_now = (now[i] - before[i]) / dt;
                // Within the limit (a little for the discrete difference).
                assert!(((v_now - speed[i]) / dt).abs() <= a[i] * 1.02, "{k} {i}");
                speed[i] = v_now;
            }
            before = now;
        }
        let mut end = [0.0; 3];
        stop.at(99.0, &mut end);
        assert_eq!(end, [0.5, 0.75, -1.0]);
        let mut travel = [0.0; 3];
        stop.travel(&mut travel);
        assert_eq!(travel, [0.5, -0.25, 0.0]);
        assert_eq!(stop.longest_travel(), 0.5);
    }

    #[test]
    fn an_arm_at_rest_stops_where_it_is_and_bad_numbers_count_as_rest() {
        let stop = Stop::plan(&[0.3, 0.4], &[0.0, f64::NAN], &[1.0, 1.0], &[0.0, 5.0]);
        assert_eq!(stop.duration_s(), 0.0);
        let mut out = [9.0; 2];
        stop.at(0.0, &mut out);
        assert_eq!(out, [0.3, 0.4]);
        let no_limit = Stop::plan(&[0.0], &[1.0], &[0.0], &[1.0]);
        assert_eq!(no_limit.duration_s(), 0.0);
        let mut out = [9.0];
        no_limit.at(f64::NAN, &mut out);
        assert_eq!(out, [0.0]);
    }

    /// Velocities and accelerations by differences of `stop` sampled every `dt`.
    fn peaks(stop: &Stop, joints: usize, dt: f64) -> (Vec<f64>, Vec<f64>) {
        let steps = (stop.duration_s() / dt).ceil() as usize + 2;
        let sample = |k: usize| {
            let mut q = vec![0.0; joints];
            stop.at(dt * k as f64, &mut q);
            q
        };
        let (mut peak_a, mut peak_j) = (vec![0.0_f64; joints], vec![0.0_f64; joints]);
        let q: Vec<Vec<f64>> = (0..steps + 3).map(sample).collect();
        for k in 0..steps {
            for i in 0..joints {
                let a = (q[k + 2][i] - 2.0 * q[k + 1][i] + q[k][i]) / (dt * dt);
                let a_next = (q[k + 3][i] - 2.0 * q[k + 2][i] + q[k + 1][i]) / (dt * dt);
                peak_a[i] = peak_a[i].max(a.abs());
                peak_j[i] = peak_j[i].max(((a_next - a) / dt).abs());
            }
        }
        (peak_a, peak_j)
    }

    #[test]
    fn a_jerk_limit_ramps_the_deceleration_and_keeps_every_joint_within_both_limits() {
        let (q, v, a, j) = (
            [0.0, 1.0, 2.0],
            [1.0, -0.5, 0.1],
            [2.0, 4.0, 2.0],
            [20.0, 10.0, 50.0],
        );
        let stop = Stop::plan(&q, &v, &a, &j);
        // The first joint alone would take v/a + a/j = 0.6 s; the second, 2·√(v/j) = 0.447.
        assert!(
            (stop.duration_s() - 0.6).abs() < 1e-6,
            "{}",
            stop.duration_s()
        );
        let (peak_a, peak_j) = peaks(&stop, 3, 1e-4);
        for i in 0..3 {
            assert!(peak_a[i] <= a[i] * 1.001, "joint {i} at {} m/s²", peak_a[i]);
            // The differences see the jump in jerk at each ramp's ends as a little over it.
            assert!(peak_j[i] <= j[i] * 1.01, "joint {i} at {} m/s³", peak_j[i]);
        }
        // The binding joint uses both of its limits.
        assert!(peak_a[0] > a[0] * 0.99 && peak_j[0] > j[0] * 0.98);
        // It still travels v·T/2, at rest at its end and without going back.
        let mut end = [0.0; 3];
        stop.at(1.0, &mut end);
        for i in 0..3 {
            assert!((end[i] - (q[i] + v[i] * 0.3)).abs() < 1e-6, "{i}");
        }
        let (mut before, mut now) = ([0.0; 3], [0.0; 3]);
        stop.at(0.0, &mut before);
        assert_eq!(before, q);
        for k in 1..=600 {
            stop.at(f64::from(k) * 1e-3, &mut now);
            for i in 0..3 {
                assert!((now[i] - before[i]) * v[i].signum() >= -1e-12, "{k} {i}");
            }
            before = now;
        }
    }

    #[test]
    fn a_slow_joint_under_a_jerk_limit_never_reaches_its_acceleration_limit() {
        // v < a²/j: the deceleration is a triangle, T = 2·√(v/j).
        let stop = Stop::plan(&[0.0], &[0.01], &[2.0], &[20.0]);
        assert!((stop.duration_s() - 2.0 * (0.01_f64 / 20.0).sqrt()).abs() < 1e-6);
        let (peak_a, _) = peaks(&stop, 1, 1e-5);
        assert!(peak_a[0] < 2.0 * 0.5, "{}", peak_a[0]);
    }

    #[test]
    fn the_velocity_is_the_positions_rate_all_through_the_stop() {
        for j in [f64::INFINITY, 20.0] {
            let stop = Stop::plan(&[0.0, 1.0], &[1.0, -0.5], &[2.0, 4.0], &[j, j]);
            let dt = 1e-6;
            for k in 0..=70 {
                let t = stop.duration_s() * f64::from(k) / 64.0;
                let (mut a, mut b, mut v) = ([0.0; 2], [0.0; 2], [0.0; 2]);
                stop.at(t, &mut a);
                stop.at(t + dt, &mut b);
                stop.velocity_at(t, &mut v);
                for i in 0..2 {
                    let rate = (b[i] - a[i]) / dt;
                    assert!((rate - v[i]).abs() < 1e-4, "{j} {k} {i}: {rate} {}", v[i]);
                }
            }
            let mut start = [0.0; 2];
            stop.velocity_at(0.0, &mut start);
            assert_eq!(start, [1.0, -0.5]);
        }
    }
}

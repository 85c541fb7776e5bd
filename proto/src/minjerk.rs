//! The minimum-jerk segment (Flash & Hogan) that a plan carries.
//!
//! `x(t) = x0 + (xf − x0)(10τ³ − 15τ⁴ + 6τ⁵)`, `τ = t/T`: zero velocity and acceleration at both
//! ends. Plans travel as this segment rather than a list of points so that every node evaluates
//! the same curve.

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::validate::{finite, finite_all};

/// Longest segment accepted, in seconds; a reach is a few seconds, an hour is a bug.
pub const MAX_DURATION_S: f64 = 3600.0;

/// One minimum-jerk segment from `start` to `end`, beginning at `start_ns` (Unix nanoseconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MinJerk {
    /// Start position, metres, robot base frame.
    pub start: [f64; 3],
    /// End position, metres, robot base frame.
    pub end: [f64; 3],
    /// Duration in seconds; zero means "already there".
    pub duration_s: f64,
    /// Wall-clock start, Unix nanoseconds.
    pub start_ns: u64,
}

impl MinJerk {
    /// Phase `τ ∈ [0, 1]` at wall-clock time `t_ns`, clamped outside the segment.
    pub fn phase(&self, t_ns: u64) -> f64 {
        if self.duration_s <= 0.0 {
            return 1.0;
        }
        let elapsed = t_ns.saturating_sub(self.start_ns) as f64 * 1e-9;
        (elapsed / self.duration_s).clamp(0.0, 1.0)
    }

    /// Position at phase `tau` (clamped to `[0, 1]`).
    pub fn position_at_phase(&self, tau: f64) -> [f64; 3] {
        let tau = tau.clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        // This form lands exactly on `start` and `end` at the ends.
        std::array::from_fn(|i| self.start[i] * (1.0 - s) + self.end[i] * s)
    }

    /// Position at wall-clock time `t_ns`: `start` before the segment, `end` after it.
    pub fn position(&self, t_ns: u64) -> [f64; 3] {
        self.position_at_phase(self.phase(t_ns))
    }

    /// Velocity in m/s at wall-clock time `t_ns`; zero outside the segment.
    pub fn velocity(&self, t_ns: u64) -> [f64; 3] {
        if self.duration_s <= 0.0 {
            return [0.0; 3];
        }
        let tau = self.phase(t_ns);
        // d/dτ of the quintic, divided by T for d/dt.
        let ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / self.duration_s;
        std::array::from_fn(|i| (self.end[i] - self.start[i]) * ds)
    }

    /// Straight-line length of the segment in metres.
    pub fn length(&self) -> f64 {
        (0..3)
            .map(|i| (self.end[i] - self.start[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    pub(crate) fn validate(&self) -> Result<(), Error> {
        finite_all("segment.start", &self.start)?;
        finite_all("segment.end", &self.end)?;
        finite("segment.duration_s", self.duration_s)?;
        if !(0.0..=MAX_DURATION_S).contains(&self.duration_s) {
            return Err(Error::Invalid {
                field: "segment.duration_s",
                reason: format!("{} s is outside [0, {MAX_DURATION_S}]", self.duration_s),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEG: MinJerk = MinJerk {
        start: [0.1, -0.2, 0.3],
        end: [0.6, 0.4, 0.1],
        duration_s: 2.0,
        start_ns: 1_000_000_000,
    };

    fn at(s: f64) -> u64 {
        SEG.start_ns + (s * 1e9) as u64
    }

    #[test]
    fn ends_and_middle() {
        assert_eq!(SEG.position(0), SEG.start);
        assert_eq!(SEG.position(at(0.0)), SEG.start);
        assert_eq!(SEG.position(at(2.0)), SEG.end);
        assert_eq!(SEG.position(at(99.0)), SEG.end);
        let mid = SEG.position(at(1.0));
        for (i, m) in mid.iter().enumerate() {
            assert!((m - 0.5 * (SEG.start[i] + SEG.end[i])).abs() < 1e-12);
        }
    }

    #[test]
    fn velocity_is_the_derivative_and_zero_at_the_ends() {
        assert_eq!(SEG.velocity(at(0.0)), [0.0; 3]);
        assert!(SEG.velocity(at(2.0)).iter().all(|v| v.abs() < 1e-12));
        for &t in &[0.3, 0.9, 1.0, 1.7] {
            let h = 1e-3;
            let (a, b) = (SEG.position(at(t - h)), SEG.position(at(t + h)));
            let v = SEG.velocity(at(t));
            for i in 0..3 {
                let numeric = (b[i] - a[i]) / (2.0 * h);
                assert!((numeric - v[i]).abs() < 1e-4, "t={t} axis {i}");
            }
        }
        // Peak speed of a minimum-jerk reach is 1.875 × the mean speed, at the middle.
        let peak: f64 = SEG
            .velocity(at(1.0))
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        assert!((peak - 1.875 * SEG.length() / SEG.duration_s).abs() < 1e-9);
    }

    #[test]
    fn zero_duration_is_already_there() {
        let seg = MinJerk {
            duration_s: 0.0,
            ..SEG
        };
        assert_eq!(seg.position(at(0.0)), seg.end);
        assert_eq!(seg.velocity(at(0.0)), [0.0; 3]);
        assert!(seg.validate().is_ok());
    }

    #[test]
    fn refuses_bad_numbers() {
        let nan = MinJerk {
            duration_s: f64::NAN,
            ..SEG
        };
        assert!(matches!(nan.validate(), Err(Error::NonFinite { .. })));
        let negative = MinJerk {
            duration_s: -1.0,
            ..SEG
        };
        assert!(matches!(negative.validate(), Err(Error::Invalid { .. })));
    }
}

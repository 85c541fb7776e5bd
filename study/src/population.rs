//! The simulated participants: each a seeded draw from a population around the participant
//! model, so that participants differ as people do (some faster, some less precise, some
//! trusting the markers more) and the study's within-subject statistics have subjects to be
//! within.

use atmas_operator::HumanModel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How participants vary around the base model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Population {
    /// Standard deviation of the log of each participant's speed factor (Fitts' law's
    /// intercept and slope are divided by it).
    pub speed_log_sd: f64,
    /// Standard deviation of the log of each participant's aiming-error and path-bow factor.
    pub precision_log_sd: f64,
    /// Range of marker guidance (how much the markers shrink a participant's aiming error:
    /// lower trusts them more).
    pub marker_guidance: (f64, f64),
    /// Range of the probability of first reaching for another item.
    pub change_of_mind: (f64, f64),
}

impl Default for Population {
    fn default() -> Self {
        Self {
            speed_log_sd: 0.2,
            precision_log_sd: 0.25,
            marker_guidance: (0.25, 0.6),
            change_of_mind: (0.1, 0.3),
        }
    }
}

impl Population {
    /// Participant `index` (from 0) of the study seeded `seed`: their model, and the seed of
    /// their schedule and movements.
    pub fn draw(&self, base: &HumanModel, seed: u64, index: u32) -> (HumanModel, u64) {
        let own = seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(u64::from(index) + 1);
        let mut rng = ChaCha8Rng::seed_from_u64(own);
        let speed = (self.speed_log_sd * normal(&mut rng)).exp();
        let precision = (self.precision_log_sd * normal(&mut rng)).exp();
        let uniform =
            |rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)| lo + (hi - lo) * rng.random::<f64>();
        let model = HumanModel {
            fitts_a_s: base.fitts_a_s / speed,
            fitts_b_s: base.fitts_b_s / speed,
            aim_sd_m: base.aim_sd_m * precision,
            bow_sd_m: base.bow_sd_m * precision,
            marker_guidance: uniform(&mut rng, self.marker_guidance),
            change_of_mind: uniform(&mut rng, self.change_of_mind),
            ..*base
        };
        (model, own)
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn participants_differ_are_valid_and_are_the_same_again_from_the_seed() {
        let base = HumanModel::default();
        let p = Population::default();
        let drawn: Vec<(HumanModel, u64)> = (0..30).map(|i| p.draw(&base, 11, i)).collect();
        for (model, _) in &drawn {
            model.validate().expect("a valid model");
            assert!((0.25..=0.6).contains(&model.marker_guidance));
        }
        assert_eq!(drawn[3], p.draw(&base, 11, 3));
        assert_ne!(drawn[3].0, drawn[4].0);
        assert_ne!(drawn[3].1, p.draw(&base, 12, 3).1);
        let speeds: Vec<f64> = drawn
            .iter()
            .map(|(m, _)| base.fitts_b_s / m.fitts_b_s)
            .collect();
        let log_mean = speeds.iter().map(|s| s.ln()).sum::<f64>() / speeds.len() as f64;
        assert!(
            log_mean.abs() < 0.15,
            "speeds centre on the base model: {log_mean}"
        );
        assert!(speeds.iter().any(|&s| s > 1.1) && speeds.iter().any(|&s| s < 0.9));
    }
}

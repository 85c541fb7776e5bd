//! A seeded model of human reaches, for seeding an empty motion library and for tests.
//!
//! A reach is a minimum-jerk movement from a start scattered around the ready pose to the item,
//! with a bell-shaped sideways bow (people do not move in straight lines), a duration drawn
//! per reach, and millimetre sensor noise, sampled at 100 Hz.

use atmas_proto::msg::{Demonstration, Goal, TimedPoint};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Sampling rate of generated reaches, Hz.
pub const RATE_HZ: f64 = 100.0;

/// One standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// The human-reach generator.
#[derive(Debug)]
pub struct ReachModel {
    rng: ChaCha8Rng,
    /// Mean start of a reach.
    pub ready: [f64; 3],
    /// Standard deviation of the start around `ready`, metres.
    pub start_spread: f64,
    /// Largest sideways bow, metres.
    pub bow: f64,
    /// Range of reach durations, seconds.
    pub duration: (f64, f64),
    /// Standard deviation of the sensor noise, metres.
    pub noise: f64,
}

impl ReachModel {
    /// A model drawing from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            ready: atmas_proto::layout::READY,
            start_spread: 0.02,
            bow: 0.03,
            duration: (1.5, 3.0),
            noise: 0.001,
        }
    }

    /// A random start around the ready pose.
    pub fn start(&mut self) -> [f64; 3] {
        let spread = self.start_spread;
        std::array::from_fn(|i| self.ready[i] + spread * normal(&mut self.rng))
    }

    /// A reach from `start` to `end`, times from 0.
    pub fn reach(&mut self, start: [f64; 3], end: [f64; 3]) -> Vec<TimedPoint> {
        let (lo, hi) = self.duration;
        let duration = lo + (hi - lo) * self.rng.random::<f64>();
        // A bow perpendicular to the reach, in a random direction, peaking mid-way.
        let d: [f64; 3] = std::array::from_fn(|i| end[i] - start[i]);
        let raw: [f64; 3] = std::array::from_fn(|_| normal(&mut self.rng));
        let dd = d.iter().map(|v| v * v).sum::<f64>().max(1e-12);
        let along = raw.iter().zip(&d).map(|(r, v)| r * v).sum::<f64>() / dd;
        let perp: [f64; 3] = std::array::from_fn(|i| raw[i] - along * d[i]);
        let pn = perp.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
        let bow = self.bow * (2.0 * self.rng.random::<f64>() - 1.0);
        let n = (duration * RATE_HZ).round() as usize + 1;
        (0..n)
            .map(|k| {
                let tau = k as f64 / (n - 1) as f64;
                let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
                let bell = 16.0 * tau * tau * (1.0 - tau) * (1.0 - tau);
                let noise = if k == 0 || k == n - 1 {
                    0.0
                } else {
                    self.noise
                };
                TimedPoint {
                    t: tau * duration,
                    p: std::array::from_fn(|i| {
                        start[i] * (1.0 - s)
                            + end[i] * s
                            + bow * bell * perp[i] / pn
                            + noise * normal(&mut self.rng)
                    }),
                }
            })
            .collect()
    }

    /// `per_goal` demonstrations to each of `goals`, ids `seed-<goal>-<n>`.
    pub fn demonstrations(&mut self, goals: &[Goal], per_goal: usize) -> Vec<Demonstration> {
        let mut out = Vec::with_capacity(goals.len() * per_goal);
        for g in goals {
            for n in 0..per_goal {
                let start = self.start();
                out.push(Demonstration {
                    id: format!("seed-{}-{n}", g.id),
                    goal: g.id,
                    operator: "reach-model".into(),
                    samples: self.reach(start, g.pose.position),
                });
            }
        }
        out
    }
}

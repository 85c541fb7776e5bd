//! `atmas ik bench`: the edge's IK solver on random reachable poses of a chain.

use std::time::Instant;

use atmas_edge::{Chain, Goal, JointKind, Solver, SolverOptions, Tolerance};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::Error;

/// How the solver is run.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct Ik {
    /// Configurations to solve for.
    #[arg(long, default_value_t = 10_000)]
    pub samples: usize,
    /// Seed of the configurations and of the solver's restarts.
    #[arg(long, default_value_t = 2026)]
    pub seed: u64,
    /// Time budget per solve (ms).
    #[arg(long, default_value_t = 5.0)]
    pub budget_ms: f64,
    /// Tolerance: distance (m) and rotation angle (rad) from the target.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Iterations from one start before a random restart.
    #[arg(long, default_value_t = SolverOptions::default().attempt_iterations)]
    pub attempt_iterations: u32,
    /// Consecutive iterations that fail to halve the squared error before a restart.
    #[arg(long, default_value_t = SolverOptions::default().patience)]
    pub patience: u32,
}

/// Solves the full pose of `samples` random configurations of `chain` within its limits,
/// from mid-range, and prints how many were solved and how long each solve took.
pub fn run(chain: Chain, ik: &Ik) -> Result<(), Error> {
    let Ik {
        samples,
        seed,
        budget_ms,
        tolerance,
        attempt_iterations,
        patience,
    } = *ik;
    if samples == 0 {
        return Err(Error::Argument("--samples must be at least 1"));
    }
    if !(budget_ms.is_finite() && budget_ms > 0.0) {
        return Err(Error::Argument("--budget-ms must be positive"));
    }
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(Error::Argument("--tolerance must be positive"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ranges: Vec<(f64, f64)> = chain
        .joints()
        .iter()
        .map(|j| match j.kind() {
            JointKind::Continuous => (-std::f64::consts::PI, std::f64::consts::PI),
            _ => (j.lower(), j.upper()),
        })
        .collect();
    let mut targets = Vec::with_capacity(samples);
    let mut q = vec![0.0; chain.dof()];
    for _ in 0..samples {
        for (qi, &(lo, hi)) in q.iter_mut().zip(&ranges) {
            *qi = rng.random_range(lo..=hi);
        }
        targets.push(chain.forward(&q)?);
    }
    let start = chain.mid_range();
    let (base, tip, dof) = (chain.base().to_owned(), chain.tip().to_owned(), chain.dof());
    let mut solver = Solver::new(
        chain,
        SolverOptions {
            tolerance: Tolerance {
                position: tolerance,
                rotation: tolerance,
            },
            budget: std::time::Duration::from_secs_f64(budget_ms / 1e3),
            attempt_iterations,
            patience,
            seed,
            ..SolverOptions::default()
        },
    );
    let mut times = Vec::with_capacity(samples);
    let mut solved = 0usize;
    for target in &targets {
        let began = Instant::now();
        let outcome = solver.solve(target, Goal::Pose, &start)?;
        times.push(began.elapsed().as_secs_f64());
        solved += usize::from(outcome.is_solved());
    }
    times.sort_by(f64::total_cmp);
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    println!(
        "ik bench: {base} → {tip} ({dof} joints), {samples} random configurations within limits (seed {seed}), \
         full pose from mid-range, tolerance {tolerance:e} m and {tolerance:e} rad, budget {budget_ms} ms"
    );
    println!(
        "solved {solved}/{samples} ({:.2} %)",
        100.0 * solved as f64 / samples as f64
    );
    println!(
        "time per solve, failures included: mean {:.1} µs, p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        mean * 1e6,
        pct(0.5) * 1e6,
        pct(0.99) * 1e6,
        pct(1.0) * 1e6
    );
    Ok(())
}

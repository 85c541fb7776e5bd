//! `atmas fk` and `atmas ik`: the robot kinematics of the edge crate, from the command line.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use atmas_edge::{
    Chain, Goal, JointKind, PANDA_BASE, PANDA_HAND, Solver, SolverOptions, Tolerance,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Which chain of which robot.
#[derive(Debug, clap::Args)]
pub(crate) struct ChainArgs {
    /// URDF file; the shipped Franka Emika Panda if omitted.
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Base link of the chain.
    #[arg(long, default_value = PANDA_BASE)]
    base: String,
    /// Tip link of the chain.
    #[arg(long, default_value = PANDA_HAND)]
    tip: String,
}

impl ChainArgs {
    fn load(&self) -> anyhow::Result<Chain> {
        let chain = match &self.urdf {
            Some(path) => Chain::from_urdf_file(path, &self.base, &self.tip),
            None => Chain::from_urdf(atmas_edge::SHIPPED_PANDA, &self.base, &self.tip),
        };
        chain.with_context(|| format!("loading the chain {} → {}", self.base, self.tip))
    }
}

/// Arguments of `atmas fk`.
#[derive(Debug, clap::Args)]
pub(crate) struct Fk {
    #[command(flatten)]
    chain: ChainArgs,
    /// Joint positions (rad for revolute, m for prismatic), base first, comma-separated.
    // The whole list is one value before it is split, so `-0.5,0.2` is no number and only
    // hyphen values let a negative first joint through as `--joints -0.5,…`.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    joints: Vec<f64>,
}

/// `atmas ik` commands.
#[derive(Debug, clap::Subcommand)]
pub(crate) enum Ik {
    /// The TRAC-IK protocol: random joint configurations within limits, the target is the tip
    /// pose of each, solved for the full pose from the mid-range configuration; prints the
    /// solve rate and the time per solve, failures included.
    Bench {
        #[command(flatten)]
        chain: ChainArgs,
        /// Configurations to solve for.
        #[arg(long, default_value_t = 10_000)]
        samples: usize,
        /// Seed of the configurations and of the solver's restarts.
        #[arg(long, default_value_t = 2026)]
        seed: u64,
        /// Time budget per solve (ms).
        #[arg(long, default_value_t = 5.0)]
        budget_ms: f64,
        /// Tolerance: distance (m) and rotation angle (rad) from the target.
        #[arg(long, default_value_t = 1e-5)]
        tolerance: f64,
        /// Iterations from one start before a random restart.
        #[arg(long, default_value_t = SolverOptions::default().attempt_iterations)]
        attempt_iterations: u32,
        /// Consecutive iterations that fail to halve the squared error before a restart.
        #[arg(long, default_value_t = SolverOptions::default().patience)]
        patience: u32,
    },
}

pub(crate) fn fk(args: Fk) -> anyhow::Result<()> {
    let chain = args.chain.load()?;
    let pose = chain.forward(&args.joints)?;
    let p = pose.translation.vector;
    let q = pose.rotation.coords;
    println!("position (m) x y z: {:.9} {:.9} {:.9}", p.x, p.y, p.z);
    println!(
        "quaternion x y z w: {:.9} {:.9} {:.9} {:.9}",
        q.x, q.y, q.z, q.w
    );
    Ok(())
}

pub(crate) fn ik(what: Ik) -> anyhow::Result<()> {
    match what {
        Ik::Bench {
            chain,
            samples,
            seed,
            budget_ms,
            tolerance,
            attempt_iterations,
            patience,
        } => bench(
            &chain,
            samples,
            seed,
            budget_ms,
            tolerance,
            (attempt_iterations, patience),
        ),
    }
}

fn bench(
    args: &ChainArgs,
    samples: usize,
    seed: u64,
    budget_ms: f64,
    tolerance: f64,
    (attempt_iterations, patience): (u32, u32),
) -> anyhow::Result<()> {
    anyhow::ensure!(samples > 0, "--samples must be at least 1");
    anyhow::ensure!(
        budget_ms.is_finite() && budget_ms > 0.0,
        "--budget-ms must be positive"
    );
    anyhow::ensure!(
        tolerance.is_finite() && tolerance > 0.0,
        "--tolerance must be positive"
    );
    let chain = args.load()?;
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

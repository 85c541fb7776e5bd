//! Cost of forward kinematics, of the Jacobian and of one inverse-kinematics solve on the
//! shipped Panda.

use std::hint::black_box;

use atmas_edge::{Chain, Goal, PANDA_HAND, Solver, SolverOptions};
use criterion::{Criterion, criterion_main};
use nalgebra::Matrix6xX;

/// A configuration away from singularities and limits.
const Q: [f64; 7] = [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.6];

fn bench(c: &mut Criterion) {
    let chain = Chain::panda(PANDA_HAND).expect("shipped Panda");
    c.bench_function("fk panda_hand", |b| {
        b.iter(|| chain.forward(black_box(&Q)).expect("7 joints"))
    });
    let mut jacobian = Matrix6xX::zeros(chain.dof());
    c.bench_function("fk+jacobian panda_hand", |b| {
        b.iter(|| {
            chain
                .jacobian(black_box(&Q), &mut jacobian)
                .expect("7 joints")
        })
    });
    let target = chain.forward(&Q).expect("7 joints");
    let seed = chain.mid_range();
    let mut solver = Solver::new(chain, SolverOptions::default());
    c.bench_function("ik pose from mid-range", |b| {
        b.iter(|| {
            solver
                .solve(black_box(&target), Goal::Pose, &seed)
                .expect("finite input")
        })
    });
    c.bench_function("ik position from mid-range", |b| {
        b.iter(|| {
            solver
                .solve(black_box(&target), Goal::Position, &seed)
                .expect("finite input")
        })
    });
}

#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::bench);
}
use group::benches;
criterion_main!(benches);

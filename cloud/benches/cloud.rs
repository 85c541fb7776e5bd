//! The cloud's hot paths: goal inference per sample, DMP learning and rollout.

use std::hint::black_box;
use std::sync::Arc;

use atmas_cloud::dmp::{Dmp, DmpSettings};
use atmas_cloud::intent::{GoalSet, PredictorKind, PredictorSettings};
use atmas_cloud::library::{self, LearnSettings};
use atmas_cloud::reach::ReachModel;
use atmas_proto::layout::shelf_goals;
use atmas_proto::msg::TimedPoint;
use criterion::{Criterion, Throughput, criterion_main};

/// A library of 3 goals, rollouts of N = 1000 samples.
fn goal_set() -> Arc<GoalSet> {
    let demos = ReachModel::new(1).demonstrations(&shelf_goals(), 5);
    let lib = library::learn("pick", 1, 0, &demos, &LearnSettings::default()).expect("learns");
    GoalSet::from_library(&lib).expect("usable")
}

fn inference(c: &mut Criterion) {
    let goals = goal_set();
    let mut people = ReachModel::new(2);
    let path: Vec<[f64; 3]> = (0..4)
        .flat_map(|i| {
            let start = people.start();
            people.reach(start, shelf_goals()[i % 3].pose.position)
        })
        .map(|s| s.p)
        .collect();
    let mut g = c.benchmark_group("inference_3_goals_n1000");
    g.throughput(Throughput::Elements(path.len() as u64));
    for kind in PredictorKind::ALL {
        let settings = PredictorSettings {
            kind,
            window: 10,
            ..PredictorSettings::default()
        };
        let mut p = settings.build(Arc::clone(&goals));
        g.bench_function(format!("{}_k10", kind.as_str()), |b| {
            b.iter(|| {
                for &y in &path {
                    black_box(p.observe(black_box(y)));
                }
            })
        });
    }
    g.finish();
}

fn min_jerk_demo(seed: u64, samples: usize) -> Vec<TimedPoint> {
    let mut m = ReachModel::new(seed);
    let start = m.start();
    let reach = m.reach(start, shelf_goals()[1].pose.position);
    // Resample to exactly `samples` points by linear interpolation over time.
    let (t0, t1) = (reach[0].t, reach[reach.len() - 1].t);
    (0..samples)
        .map(|k| {
            let t = t0 + (t1 - t0) * k as f64 / (samples - 1) as f64;
            let j = reach
                .partition_point(|s| s.t <= t)
                .clamp(1, reach.len() - 1);
            let (a, b) = (reach[j - 1], reach[j]);
            let w = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
            TimedPoint {
                t,
                p: std::array::from_fn(|i| a.p[i] + (b.p[i] - a.p[i]) * w),
            }
        })
        .collect()
}

fn dmp(c: &mut Criterion) {
    let demos: Vec<Vec<TimedPoint>> = (0..10).map(|i| min_jerk_demo(i, 1000)).collect();
    let named: Vec<(&str, &[TimedPoint])> = demos.iter().map(|d| ("d", d.as_slice())).collect();
    let settings = DmpSettings::default();
    let mut g = c.benchmark_group("dmp");
    g.bench_function("learn_10_demos_x1000_50_bases", |b| {
        b.iter(|| Dmp::learn(black_box(&named), &settings).expect("learns"))
    });
    let learned = Dmp::learn(&named, &settings).expect("learns");
    g.bench_function("rollout_1000_steps_50_bases", |b| {
        b.iter(|| learned.rollout(black_box([0.3, 0.0, 0.45]), [0.62, 0.0, 0.4], 1000))
    });
    let ten = DmpSettings {
        bases: 10,
        ..settings
    };
    let learned10 = Dmp::learn(&named, &ten).expect("learns");
    g.bench_function("rollout_1000_steps_10_bases", |b| {
        b.iter(|| learned10.rollout(black_box([0.3, 0.0, 0.45]), [0.62, 0.0, 0.4], 1000))
    });
    g.finish();
}

// criterion_group! generates an undocumented public function.
#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::inference, super::dmp);
}
use group::benches;
criterion_main!(benches);

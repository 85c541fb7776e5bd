//! The operator's per-frame cost of the AR markers: a stereo pair of the edge's 640×480 JPEG
//! frames decoded, drawn on and re-encoded, and the drawing alone.

use std::hint::black_box;

use atmas_operator::markers::{Image, MarkerStyle, Overlay, compose, draw};
use atmas_proto::layout::{READY, default_camera, shelf_goals};
use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{CameraFrame, Cuboid, Encoding, Eye, GoalBelief, IntentUpdate, Plan, Scene};
use criterion::{Criterion, Throughput, criterion_main};

/// A frame with some texture, so the JPEG costs what a rendered scene's would rather than a
/// flat image's.
fn frame(eye: Eye) -> CameraFrame {
    let mut image = Image::filled(640, 480, [0; 3]);
    for (i, p) in image.rgb.chunks_mut(3).enumerate() {
        let (x, y) = (i % 640, i / 640);
        p.copy_from_slice(&[
            (x / 3) as u8,
            (y / 2) as u8,
            if (x / 40 + y / 40) % 2 == 0 { 60 } else { 190 },
        ]);
    }
    CameraFrame {
        robot: "panda-1".into(),
        eye,
        seq: 1,
        stamp_ns: 0,
        encoding: Encoding::Jpeg,
        width: 640,
        height: 480,
        data: image.encode_jpeg(80).expect("encodes"),
    }
}

fn markers(c: &mut Criterion) {
    let goals = shelf_goals();
    let target = goals[1].pose.position;
    let scene = Scene {
        robot: "panda-1".into(),
        goals,
        shelf: Vec::new(),
        bin: Cuboid {
            center: [0.3, -0.5, 0.1],
            half_extents: [0.1; 3],
        },
        camera: default_camera(),
    };
    let plan = Plan {
        robot: "panda-1".into(),
        seq: 1,
        goal: 2,
        library_version: 1,
        segment: MinJerk {
            start: READY,
            end: target,
            duration_s: 2.0,
            start_ns: 0,
        },
    };
    let intent = IntentUpdate {
        robot: "panda-1".into(),
        seq: 1,
        state_seq: 1,
        state_stamp_ns: 0,
        library_version: 1,
        beliefs: vec![GoalBelief {
            goal: 2,
            probability: 0.9,
            cost: 0.1,
        }],
        predicted: Some(2),
        confidence: 0.9,
    };
    let overlay = Overlay {
        scene: &scene,
        plan: Some(&plan),
        intent: Some(&intent),
        now_ns: 0,
    };
    let style = MarkerStyle::default();
    let pair = [frame(Eye::Left), frame(Eye::Right)];
    let mut g = c.benchmark_group("markers_640x480_pair");
    g.throughput(Throughput::Elements(2));
    g.bench_function("compose_jpeg_q80", |b| {
        b.iter(|| {
            for f in &pair {
                black_box(compose(black_box(f), &overlay, &style, 80).expect("composes"));
            }
        })
    });
    let mut images = pair.clone().map(|f| Image::decode(&f).expect("decodes"));
    g.bench_function("draw", |b| {
        b.iter(|| {
            for (image, eye) in images.iter_mut().zip([Eye::Left, Eye::Right]) {
                draw(black_box(image), &overlay, eye, &style);
            }
        })
    });
    g.bench_function("decode", |b| {
        b.iter(|| {
            for f in &pair {
                black_box(Image::decode(black_box(f)).expect("decodes"));
            }
        })
    });
    g.bench_function("encode_q80", |b| {
        b.iter(|| {
            for image in &images {
                black_box(image.encode_jpeg(80).expect("encodes"));
            }
        })
    });
    g.finish();
}

// criterion_group! generates an undocumented public function.
#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::markers);
}
use group::benches;
criterion_main!(benches);

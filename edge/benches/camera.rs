//! Cost of one stereo pair from the simulated camera: the default shelf scene with the arm at
//! mid-range, rendered and JPEG-encoded for both eyes, and of the JPEG encoding alone.

use std::hint::black_box;

use atmas_edge::{Camera, Chain, PANDA_HAND, SimCamera, View, World};
use criterion::{Criterion, criterion_main};

fn bench(c: &mut Criterion) {
    let world = World::shelf("panda-1");
    let scene = world.scene();
    let panda = Chain::panda(PANDA_HAND).expect("shipped Panda");
    let mut arm = Vec::new();
    panda
        .bodies(&panda.mid_range(), &mut arm)
        .expect("7 joints");
    let mut camera = SimCamera::new(*world.camera(), 80);
    let view = View {
        scene: &scene,
        arm: &arm,
        stamp_ns: 0,
    };
    let [left, _] = camera.capture(&view).expect("a frame");
    println!(
        "{}×{} stereo pair, JPEG quality 80: {} + {} bytes",
        left.width,
        left.height,
        left.data.len(),
        camera.capture(&view).expect("a frame")[1].data.len()
    );
    c.bench_function("sim camera: render + JPEG, stereo pair 640x480", |b| {
        b.iter(|| camera.capture(black_box(&view)).expect("a frame"))
    });

    let rgb = jpeg_decoder::Decoder::new(left.data.as_slice())
        .decode()
        .expect("the frame decodes");
    c.bench_function("JPEG alone, stereo pair 640x480", |b| {
        b.iter(|| {
            for _ in 0..2 {
                let mut data = Vec::with_capacity(64 * 1024);
                jpeg_encoder::Encoder::new(&mut data, 80)
                    .encode(black_box(&rgb), 640, 480, jpeg_encoder::ColorType::Rgb)
                    .expect("encodes");
                black_box(data);
            }
        })
    });
}

#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::bench);
}
use group::benches;
criterion_main!(benches);

//! Criterion benchmarks of the simulator's hot path: one world step of the perf workload
//! (about ten moving actors at a four-way junction) and one oriented-box collision test.
//! Run with `cargo bench -p colmin-sim`.

use colmin_sim::geometry::{Obb, Vec2};
use colmin_sim::perf::perf_world;
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn step(c: &mut Criterion) {
    let initial = perf_world(1);
    c.bench_function("world_step_perf_workload", |b| {
        let mut w = initial.clone();
        let mut n = 0u32;
        b.iter(|| {
            w.step();
            n += 1;
            if n == 600 {
                w = initial.clone();
                n = 0;
            }
        })
    });
}

fn collision(c: &mut Criterion) {
    let a = Obb::new(Vec2::new(0.0, 0.0), 0.3, 4.9, 2.1);
    let near = Obb::new(Vec2::new(3.0, 1.5), 1.2, 4.9, 2.1);
    let far = Obb::new(Vec2::new(30.0, 1.5), 1.2, 4.9, 2.1);
    c.bench_function("obb_sat_near_pair", |b| b.iter(|| black_box(&a).intersects(black_box(&near))));
    c.bench_function("obb_sat_far_pair_broad_phase", |b| b.iter(|| black_box(&a).intersects(black_box(&far))));
}

criterion_group!(benches, step, collision);
criterion_main!(benches);

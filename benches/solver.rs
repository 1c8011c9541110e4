//! Per-frame solver cost on one core, against a floor measured in the same
//! run: one bare pass over every edge of the graph for each landmark.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use voxkin::graph::{Connectivity, VoxelGraph};
use voxkin::solver::NssParams;
use voxkin::synth::presets::preset;

fn bench(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let solver = NssParams::default().validate().unwrap();
    let human = preset("human_waving", 1).unwrap();
    for vs in [20.0, 10.0] {
        let v = human.scan(0, vs).unwrap();
        let name = format!("human_{}mm_{}voxels", vs as u32, v.len());
        let mut g = c.benchmark_group(name);
        g.sample_size(20);
        g.bench_function("solve_frame_1core", |b| {
            b.iter(|| pool.install(|| solver.solve(black_box(&v)).unwrap()))
        });
        let graph = VoxelGraph::new(&v, Connectivity::Eighteen);
        g.bench_function("floor_32_edge_passes", |b| {
            b.iter(|| {
                let (_, targets, classes) = graph.csr();
                let mut acc = 0u64;
                for _ in 0..32 {
                    for (t, c) in targets.iter().zip(classes) {
                        acc = acc.wrapping_add(*t as u64 ^ *c as u64);
                    }
                }
                black_box(acc)
            })
        });
        g.finish();
    }
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let frames: Vec<_> = (0..8)
        .map(|t| preset("human_waving", 8).unwrap().scan(t, 20.0).unwrap())
        .collect();
    let mut g = c.benchmark_group("human_20mm_8frames");
    g.sample_size(10);
    g.bench_function("solve_many_2cores", |b| {
        b.iter(|| two.install(|| solver.solve_many(black_box(&frames))))
    });
    g.bench_function("solve_many_1core", |b| {
        b.iter(|| pool.install(|| solver.solve_many(black_box(&frames))))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! Passes two and three (normaliser, motion, filtering) over 1,000 frames
//! of a human at 20 mm on one core, against one pass-1 frame in the same run.

use criterion::{criterion_group, criterion_main, Criterion};
use rayon::prelude::*;
use std::hint::black_box;
use voxkin::sequence::track::fit::FrameData;
use voxkin::sequence::{model_and_motion, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::presets::preset;

fn bench(c: &mut Criterion) {
    let n = 1000;
    let s = preset("human_jumping_jacks", n).unwrap();
    let solver = NssParams::default().validate().unwrap();
    let solved: Vec<_> = (0..n)
        .into_par_iter()
        .map(|t| solver.solve(&s.scan(t, 20.0).unwrap()).ok())
        .collect();
    let frame_models: Vec<_> = solved
        .iter()
        .map(|x| x.as_ref().map(|x| x.model.clone()))
        .collect();
    let no_data: Vec<Option<FrameData>> = vec![None; n];
    let params = SequenceParams {
        fps: 30.0,
        track: None,
        ..SequenceParams::default()
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let frame0 = s.scan(0, 20.0).unwrap();
    let mut g = c.benchmark_group("sequence_human_20mm");
    g.sample_size(10);
    g.bench_function("passes_2_and_3_1000_frames_1core", |b| {
        b.iter(|| {
            one.install(|| model_and_motion(black_box(&frame_models), &no_data, &params).unwrap())
        })
    });
    g.bench_function("baseline_pass1_one_frame_1core", |b| {
        b.iter(|| one.install(|| solver.solve(black_box(&frame0)).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

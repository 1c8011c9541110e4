//! Pass 4 (model-based tracking) on one core: one frame's pose fit from
//! the previous frame's pose, at 20 mm (about 7.5k voxels) and 10 mm,
//! against pass 1 (the NSS solver) on the same frame in the same run; the
//! live tracker's call per frame; and
//! the whole tracking pass (shapes, two tracks) over 60 frames at 20 mm;
//! and a whole solve (passes 1 to 4) of 300 frames at 20 mm on two threads.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use voxkin::sequence::track::body::BodyModel;
use voxkin::sequence::track::fit::{fit_pose, FitParams, FrameData};
use voxkin::sequence::track::{acquire_and_track, TrackParams};
use voxkin::sequence::{frame_data, solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::presets::preset;
use voxkin::synth::Up;

fn bench(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let solver = NssParams::default().validate().unwrap();
    let mut g = c.benchmark_group("track_human");
    g.sample_size(10);
    for vs in [20.0, 10.0] {
        let n = 60;
        let s = preset("human_jumping_jacks", n).unwrap();
        let vols: Vec<_> = (0..n).map(|t| s.scan(t, vs).unwrap()).collect();
        let sol = solve_sequence(&vols, &solver, &SequenceParams::default()).unwrap();
        let tr = sol.tracked.as_ref().unwrap();
        let data: Vec<FrameData> = sol
            .frames
            .iter()
            .map(|f| frame_data(&f.as_ref().unwrap().volume, Up::Y))
            .collect();
        let chains = tr.model.chains();
        let t = 30;
        let prev = BodyModel::pose_of(&tr.motion, t - 1);
        let params = FitParams::default();
        g.bench_function(format!("fit_one_frame_{vs}mm_1core"), |b| {
            b.iter(|| {
                fit_pose(
                    &tr.model,
                    &chains,
                    black_box(&data[t]),
                    &prev,
                    Some(&prev),
                    &params,
                )
            })
        });
        // The live tracker: one frame per call from the two before (what a
        // rig's loop pays per frame, from surface voxels to the pose).
        g.bench_function(format!("live_track_one_frame_{vs}mm_1core"), |b| {
            let mut live = voxkin::sequence::track::live::LiveTracker::new(
                tr.model.clone(),
                TrackParams::default(),
            )
            .unwrap();
            live.track(&data[t - 2]);
            live.track(&data[t - 1]);
            let mut k = 0usize;
            b.iter(|| {
                k += 1;
                // Alternate frames so the history keeps moving like a take.
                one.install(|| live.track(black_box(&data[t - 1 + k % 2])))
            })
        });
        g.bench_function(format!("baseline_pass1_one_frame_{vs}mm_1core"), |b| {
            b.iter(|| one.install(|| solver.solve(black_box(&vols[t])).unwrap()))
        });
        if vs == 20.0 {
            let refs: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
            let trusted = vec![true; n];
            g.bench_function("tracking_pass_60_frames_20mm_1core", |b| {
                b.iter(|| {
                    one.install(|| {
                        acquire_and_track(
                            black_box(&sol.initial),
                            &refs,
                            &trusted,
                            sol.model.reference_frame,
                            &TrackParams::default(),
                        )
                    })
                })
            });
        }
    }
    // The whole of `voxkin solve` but the file I/O: 300 frames at 20 mm,
    // passes 1 to 4, on two threads (the budget is 2 s wall on two
    // cores).
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let n = 300;
    let s = preset("human_jumping_jacks", n).unwrap();
    let vols: Vec<_> = (0..n).map(|t| s.scan(t, 20.0).unwrap()).collect();
    g.bench_function("solve_300_frames_20mm_2threads", |b| {
        b.iter(|| {
            two.install(|| {
                solve_sequence(black_box(&vols), &solver, &SequenceParams::default()).unwrap()
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

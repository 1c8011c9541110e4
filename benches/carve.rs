//! Carving one frame: 8 cameras of 1280x720 masks around a 2 m cube, at
//! 20 mm (1 million voxels) and 10 mm (8 million), one core, with and
//! without coarse-to-fine (and coarse-to-fine on two cores); baseline in the same run: one pass reading every
//! mask byte.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use voxkin::carve::{CarveParams, Carver, MaskView};
use voxkin::grid::VoxelGrid;
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;

fn bench(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let s = preset("human_jumping_jacks", 1).unwrap();
    let cams = RingRig {
        cameras: 8,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 1000.0,
        width: 1280,
        image_height: 720,
        k1: -0.05,
    }
    .build();
    let masks: Vec<Vec<u8>> = cams.iter().map(|cam| s.silhouette(0, cam)).collect();
    let views: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 1280, 720))
        .collect();
    for vs in [20.0, 10.0] {
        let grid =
            VoxelGrid::from_bounds([-1000.0, 0.0, -1000.0], [1000.0, 2000.0, 1000.0], vs).unwrap();
        let mut g = c.benchmark_group(format!(
            "carve_8x1280x720_{}mm_{}voxels",
            vs as u32,
            grid.len()
        ));
        g.sample_size(10);
        for ctf in [false, true] {
            let carver = one.install(|| {
                Carver::new(
                    &cams,
                    grid,
                    CarveParams {
                        coarse_to_fine: ctf,
                        ..CarveParams::default()
                    },
                )
                .unwrap()
            });
            eprintln!(
                "tables at {vs} mm (coarse_to_fine {ctf}): {} MB",
                carver.table_bytes() / (1 << 20)
            );
            let name = if ctf {
                "coarse_to_fine_1core"
            } else {
                "full_1core"
            };
            g.bench_function(name, |b| {
                b.iter(|| one.install(|| carver.carve(black_box(&views)).unwrap()))
            });
            if ctf {
                g.bench_function("coarse_to_fine_2cores", |b| {
                    b.iter(|| two.install(|| carver.carve(black_box(&views)).unwrap()))
                });
            }
        }
        g.bench_function("baseline_read_all_mask_bytes", |b| {
            b.iter(|| {
                masks
                    .iter()
                    .map(|m| m.iter().map(|&v| v as u64).sum::<u64>())
                    .sum::<u64>()
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! Times the Isomap pieces on one frame (development aid).
use std::time::Instant;
use voxkin::embedding::{farthest_point_landmarks, landmark_isomap};
use voxkin::geodesic::{sweep, SweepBuffers};
use voxkin::graph::{Connectivity, VoxelGraph};

fn main() {
    let vs: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let v = voxkin::synth::presets::preset("human_waving", 1)
        .unwrap()
        .scan(0, vs)
        .unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        for _ in 0..3 {
            let t = Instant::now();
            let g = VoxelGraph::new(&v, Connectivity::Eighteen);
            let tg = t.elapsed();
            let t = Instant::now();
            let c = v.centres();
            let lm = farthest_point_landmarks(&c, 32);
            let tl = t.elapsed();
            let t = Instant::now();
            let mut d = vec![0.0; g.len()];
            let mut b = SweepBuffers::default();
            for &s in &lm {
                sweep(&g, s, &mut d, &mut b);
            }
            let ts = t.elapsed();
            let t = Instant::now();
            let _e = landmark_isomap(&g, &lm).unwrap();
            let ti = t.elapsed();
            println!(
                "N={} E={} graph {:?} fps {:?} 32 sweeps {:?} landmark_isomap {:?}",
                g.len(),
                g.directed_edge_count(),
                tg,
                tl,
                ts,
                ti
            );
        }
    });
}

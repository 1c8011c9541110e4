//! Accuracy on real motion: the capsule human driven by each BVH file in a
//! directory (default `../shared/data/motions`), five clips per file, voxel
//! size 20 mm (or the second argument), solved by the full sequence
//! pipeline. Prints, per clip, the mean over end effectors of the mean
//! distance (voxels) from each true end effector to the nearest End Site
//! of the BVH's forward kinematics, and the model's joint count.
//!
//! `cargo run --release --example real_motion_report [DIR] [VOXEL_MM]`
use nalgebra::Vector3;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};

/// (start as a fraction of the file, step, frames)
const CLIPS: [(f64, usize, usize); 5] = [
    (0.0, 1, 240),
    (0.33, 1, 240),
    (0.66, 1, 240),
    (0.2, 4, 60),
    (0.5, 2, 120),
];

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/motions"),
        PathBuf::from,
    );
    let vs: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .collect();
    files.sort();
    let solver = NssParams::default().validate().unwrap();
    println!("clips: (start fraction, step, frames) {CLIPS:?}; voxel {vs} mm");
    println!("file: per clip 'leaf error in voxels / joints'");
    let (mut total, mut count) = (0.0, 0);
    for f in &files {
        let bvh = Bvh::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let (subject, _) = subject_from_bvh(&bvh, "bvh", BvhUnits::Auto).unwrap();
        let mut line = format!("{}:", f.file_stem().unwrap().to_string_lossy());
        for (start, step, frames) in CLIPS {
            let first = (start * subject.frame_count() as f64) as usize;
            let n = frames.min(subject.frame_count().saturating_sub(first) / step);
            if n == 0 {
                line.push_str(" -");
                continue;
            }
            let s = subject.clone().resample(first, step, Some(n)).unwrap();
            let vols: Vec<_> = (0..n).map(|t| s.scan(t, vs).unwrap()).collect();
            let params = SequenceParams {
                fps: s.fps,
                ..SequenceParams::default()
            };
            let sol = solve_sequence(&vols, &solver, &params).unwrap();
            let leaves = s.leaves();
            let mut err = 0.0;
            for t in 0..n {
                let truth = s.joint_positions(t);
                let (_, ends) = sol.motion.world_positions(t);
                for &l in &leaves {
                    err += ends
                        .iter()
                        .flatten()
                        .map(|e| (Vector3::from(*e) - Vector3::from(truth[l])).norm())
                        .fold(f64::INFINITY, f64::min);
                }
            }
            let e = err / (n * leaves.len()) as f64 / vs;
            total += e;
            count += 1;
            line.push_str(&format!(" {e:.2}/{}", sol.motion.joints.len()));
        }
        println!("{line}");
    }
    println!(
        "mean leaf error over {count} clips: {:.2} voxels",
        total / count.max(1) as f64
    );
}

//! Accuracy through cameras: the capsule human driven by real BVH motions,
//! seen by a virtual ring of calibrated cameras, its exact silhouettes
//! carved by the calibrated carver (default options) and solved by the full
//! sequence pipeline. Unlike `real_motion_report`, which scans the exact
//! body, the carve keeps the visual hull's phantom volume (the wedges
//! between limbs that few cameras cannot carve away), as a real rig does.
//!
//! The ring copies the geometry of the Pose2Sim demo's four-camera rig
//! (`../shared/data/multiview`): cameras 3.5 m from the subject and 1.9 m
//! high, looking down at it. Per motion (the first `FRAMES` frames, 20 mm)
//! and camera count (and for the exact scan, as `real_motion_report` solves
//! it) it prints the hull's volume against the exact body's,
//! the BVH's End Site count (5 for a person), and the mean distance from
//! each true end effector to the nearest End Site, in voxels.
//!
//! `cargo run --release --example rig_report [DIR] [FRAMES] [STEP] [INPUTS]`
//! (defaults: 60 frames, every 4th frame of the file: 30 fps for CMU's
//! 120 fps captures, the usual rate of a camera rig; inputs `exact,4,8`,
//! a comma-separated list of `exact` and camera counts). With
//! `RIG_REPORT_LEAVES` set, each solve's per-leaf errors go to stderr.
use nalgebra::Vector3;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::carve::{CarveParams, Carver, MaskView};
use voxkin::grid::VoxelGrid;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};
use voxkin::synth::render::RingRig;
use voxkin::synth::Subject;

const VOXEL_MM: f64 = 20.0;

/// World bounds (mm) of every body over the motion, grown by `margin`.
fn motion_bounds(s: &Subject, margin: f64) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for t in 0..s.frame_count() {
        for (b, body) in s.bodies.iter().enumerate() {
            let (a, c) = s.body_segment(t, b);
            for p in [a, c] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - body.radius - margin);
                    hi[k] = hi[k].max(p[k] + body.radius + margin);
                }
            }
        }
    }
    (lo, hi)
}

/// (hull voxels / exact voxels, End Sites, mean leaf error in voxels)
/// through `cameras`, or of the exact scan for `None`.
fn run(s: &Subject, cameras: Option<usize>) -> (f64, usize, f64) {
    let n = s.frame_count();
    let Some(cameras) = cameras else {
        let vols: Vec<_> = (0..n).map(|t| s.scan(t, VOXEL_MM).unwrap()).collect();
        let (sites, err) = solve_and_score(s, &vols);
        return (1.0, sites, err);
    };
    let (lo, hi) = motion_bounds(s, 2.0 * VOXEL_MM);
    let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    // The Pose2Sim rig: 3.5 m away, 1.9 m high, the body about two thirds
    // of a 1088x1920 portrait image's height. A subject that travels far
    // (a walk, a run) gets a ring wide enough to stay 2 m inside it, the
    // focal length scaled so that it keeps its size in the images.
    let travel = (hi[0] - lo[0]).max(hi[2] - lo[2]);
    let radius = 3500f64.max(0.5 * travel + 2000.0);
    let rig = RingRig {
        cameras,
        radius,
        height: 1900.0,
        target: [centre[0], 900.0, centre[2]],
        focal: 1670.0 * radius / 3500.0,
        width: 1088,
        image_height: 1920,
        k1: -0.05,
    };
    let cams = rig.build();
    let grid = VoxelGrid::from_bounds(lo, hi, VOXEL_MM).unwrap();
    let carver = Carver::new(&cams, grid, CarveParams::default()).unwrap();
    let mut hull = 0usize;
    let mut exact = 0usize;
    let vols: Vec<_> = (0..n)
        .map(|t| {
            let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(t, c)).collect();
            let views: Vec<MaskView> = masks
                .iter()
                .map(|m| MaskView::packed(m, rig.width as usize, rig.image_height as usize))
                .collect();
            let v = carver.carve(&views).unwrap();
            hull += v.len();
            exact += s.scan(t, VOXEL_MM).unwrap().len();
            v
        })
        .collect();
    let (sites, err) = solve_and_score(s, &vols);
    (hull as f64 / exact.max(1) as f64, sites, err)
}

/// End Sites and mean leaf error (voxels) of the solved `vols`.
fn solve_and_score(s: &Subject, vols: &[voxkin::volume::PointVolume]) -> (usize, f64) {
    let n = s.frame_count();
    let params = SequenceParams {
        fps: s.fps,
        ..SequenceParams::default()
    };
    let solver = NssParams::default().validate().unwrap();
    let sol = solve_sequence(vols, &solver, &params).unwrap();
    let m = &sol.motion;
    let childless: Vec<bool> = (0..m.joints.len())
        .map(|j| !m.joints.iter().any(|k| k.parent == Some(j)))
        .collect();
    let leaves = s.leaves();
    let mut e = 0.0;
    let mut per_leaf = vec![0.0; leaves.len()];
    for t in 0..n {
        let truth = s.joint_positions(t);
        let (_, ends) = m.world_positions(t);
        for (k, &l) in leaves.iter().enumerate() {
            let d = ends
                .iter()
                .zip(&childless)
                .filter(|(_, &c)| c)
                .filter_map(|(p, _)| *p)
                .map(|p| (Vector3::from(p) - Vector3::from(truth[l])).norm())
                .fold(f64::INFINITY, f64::min);
            e += d;
            per_leaf[k] += d;
        }
    }
    if std::env::var_os("RIG_REPORT_LEAVES").is_some() {
        let names: Vec<String> = leaves
            .iter()
            .zip(&per_leaf)
            .map(|(&l, d)| format!("{} {:.1}", s.joints[l].name, d / n as f64 / VOXEL_MM))
            .collect();
        eprintln!("  leaves: {}", names.join(", "));
    }
    let sites = m.joints.iter().filter(|j| j.end_site.is_some()).count();
    (sites, e / (n * leaves.len()) as f64 / VOXEL_MM)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/data/motions"));
    let frames: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(60);
    let step: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4).max(1);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .collect();
    files.sort();
    println!("{frames} frames (every {step}th) at {VOXEL_MM} mm; per camera count: hull/exact volume, End Sites (5), mean leaf error (voxels)");
    let counts: Vec<Option<usize>> = args
        .get(4)
        .map_or("exact,4,8", |s| s.as_str())
        .split(',')
        .map(|w| match w {
            "exact" => None,
            n => Some(
                n.parse()
                    .unwrap_or_else(|_| panic!("input '{n}': 'exact' or a camera count")),
            ),
        })
        .collect();
    let mut sums = vec![(0.0, 0usize, 0.0); counts.len()];
    for f in &files {
        let bvh = Bvh::read(f).unwrap();
        let (subject, _) = subject_from_bvh(&bvh, "bvh", BvhUnits::Auto).unwrap();
        let n = frames.min(subject.frame_count() / step);
        let s = subject.resample(0, step, Some(n)).unwrap();
        let mut line = format!("{:<24}", f.file_stem().unwrap().to_string_lossy());
        for (k, &c) in counts.iter().enumerate() {
            let (ratio, sites, err) = run(&s, c);
            let label = c.map_or("exact scan".to_string(), |c| format!("{c} cams"));
            line += &format!("  {label}: {ratio:.2}x {sites:>2} ends {err:5.2}");
            sums[k].0 += err;
            sums[k].1 += (sites == 5) as usize;
            sums[k].2 += ratio;
        }
        println!("{line}");
    }
    let nf = files.len().max(1) as f64;
    for (k, &c) in counts.iter().enumerate() {
        let label = c.map_or("exact scan".to_string(), |c| format!("{c} cameras"));
        println!(
            "{label}: mean leaf error {:.2} voxels, 5 End Sites in {} of {}, hull {:.2}x the body",
            sums[k].0 / nf,
            sums[k].1,
            files.len(),
            sums[k].2 / nf
        );
    }
}

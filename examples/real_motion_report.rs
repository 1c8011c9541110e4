//! Accuracy on real motion: the capsule human driven by each BVH file in a
//! directory (default `../shared/data/motions`), five clips per file, voxel
//! size 20 mm (or the second argument), solved by the full sequence
//! pipeline (pass 4, tracking, on; and off for comparison).
//!
//! Per clip it prints the mean distance (voxels) from each true end
//! effector to the nearest End Site of the BVH's forward kinematics (the
//! End Sites a BVH file holds: of joints without children); the
//! same for the key joints (elbows and shoulders, counted up each arm from
//! its end; knees and hips, up each leg: ankle, knee, hip) to the nearest
//! BVH joint; and the model's joint count against the truth's (joints
//! with children, the root included); the summary also counts the clips
//! whose End Sites are as many as the truth's leaves, and gives the mean
//! errors by kind: elbows, shoulders, knees and hips; hands, feet and the
//! head.
//!
//! **Noise floor.** The pipeline's discrete choices (which start a frame
//! keeps, which limbs grow, where a leaf ends) make its output sensitive
//! at the rounding level: a change of the pose fit's normal matrix by one
//! ulp (a symmetric instead of a full rank-one update) moved the summary
//! from mean leaf error 2.17 / End Sites right in 37 / joint count within
//! one in 28 to 2.22 / 34 / 29 (December 2026). Differences of that size
//! are noise; judge a change by more than that, and on every clip.
//!
//! **Lattice phases.** The same motions carved on another phase of the
//! voxel lattice (every subject moved by a few mm) come out differently:
//! in December 2026 a shift of 5, 10 or 15 mm along each axis moved the
//! mean leaf error from 2.08 to 2.59, 2.45 and 2.54 voxels, the worst clip
//! from 5.67 to 6.3 to 9.0. So every clip runs at four phases (0, 5, 10,
//! 15 mm) by default; the summary of each phase and of all four is
//! printed, and the mean over all four is the figure to judge by.
//!
//! `cargo run --release --example real_motion_report [DIR] [VOXEL_MM] [SHIFTS_MM]`
//! (`SHIFTS_MM`: comma-separated shifts, e.g. `0` for one phase).
use nalgebra::Vector3;
use rayon::prelude::*;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::sequence::motion::Motion;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};
use voxkin::synth::Subject;

/// Default lattice phases (mm along each axis). At 0 the lattice is
/// symmetric about the subjects' sagittal plane (cell centres at
/// `(i + 1/2) s`), so left and right limbs are carved alike; no rig
/// guarantees that, and in December 2026 the other phases gave a mean leaf
/// error of 2.45 to 2.59 voxels where phase 0 gave 2.08.
const DEFAULT_SHIFTS: [f64; 4] = [0.0, 5.0, 10.0, 15.0];

/// (start as a fraction of the file, step, frames)
const CLIPS: [(f64, usize, usize); 5] = [
    (0.0, 1, 240),
    (0.33, 1, 240),
    (0.66, 1, 240),
    (0.2, 4, 60),
    (0.5, 2, 120),
];

/// Elbows, shoulders, knees and hips of a capsule human.
fn key_joints(s: &Subject) -> Vec<usize> {
    let leaves = s.leaves();
    let rest = s.joint_positions(0);
    let mut by_height = leaves.clone();
    by_height.sort_by(|&a, &b| rest[b][1].total_cmp(&rest[a][1]));
    let chain = |t: usize| {
        let mut c = vec![t];
        while let Some(p) = s.joints[*c.last().unwrap()].parent {
            c.push(p);
        }
        c
    };
    let mut out = Vec::new();
    for (rank, &t) in by_height.iter().enumerate() {
        let c = chain(t);
        match rank {
            1 | 2 => out.extend(c.get(1..3).unwrap_or(&[])),
            3 | 4 => out.extend(c.get(2..4).unwrap_or(&[])),
            _ => {}
        }
    }
    out
}

/// A tree written as nested chains: each node is the number of joints in an
/// unbranched chain (End Sites not counted), followed by its
/// sub-trees in brackets, sorted so equal trees print alike.
fn shape(parents: &[Option<usize>]) -> String {
    let n = parents.len();
    let mut children = vec![Vec::new(); n];
    for (i, p) in parents.iter().enumerate() {
        if let Some(p) = p {
            children[*p].push(i);
        }
    }
    fn walk(j: usize, children: &[Vec<usize>]) -> String {
        let mut len = 0;
        let mut k = j;
        while children[k].len() == 1 {
            len += 1;
            k = children[k][0];
        }
        if children[k].is_empty() {
            return (len + 1).to_string();
        }
        let mut subs: Vec<String> = children[k].iter().map(|&c| walk(c, children)).collect();
        subs.sort();
        format!("{}({})", len + 1, subs.join(","))
    }
    walk(0, &children)
}

struct Score {
    leaf: f64,
    key: f64,
    joints: usize,
    /// End Sites (leaves) of the model.
    ends: usize,
    shape: String,
    /// Mean error of elbows, shoulders, knees, hips (voxels).
    kinds: [f64; 4],
    /// Mean error of hands, feet, head (voxels), end effectors by kind.
    ends_by_kind: [f64; 3],
}

fn score(s: &Subject, m: &Motion, vs: f64) -> Score {
    let leaves = s.leaves();
    let keys = key_joints(s);
    let n = m.frame_count();
    let childless: Vec<bool> = (0..m.joints.len())
        .map(|j| !m.joints.iter().any(|k| k.parent == Some(j)))
        .collect();
    let nearest = |ps: &mut dyn Iterator<Item = [f64; 3]>, x: [f64; 3]| {
        ps.map(|e| (Vector3::from(e) - Vector3::from(x)).norm())
            .fold(f64::INFINITY, f64::min)
    };
    let (mut leaf, mut key) = (0.0, 0.0);
    let mut kinds = [0.0; 4];
    // End effectors by kind from their rest height: head, then two hands,
    // then two feet (a five-leaf human).
    let rest = s.joint_positions(0);
    let mut by_height = leaves.clone();
    by_height.sort_by(|&a, &b| rest[b][1].total_cmp(&rest[a][1]));
    let end_kind = |l: usize| match by_height.iter().position(|&x| x == l) {
        Some(0) => 2,
        Some(1 | 2) => 0,
        _ => 1,
    };
    let mut ends_by_kind = [0.0; 3];
    for t in 0..n {
        let truth = s.joint_positions(t);
        let (pos, ends) = m.world_positions(t);
        // The End Sites a BVH holds: those of joints without children.
        let ends: Vec<[f64; 3]> = ends
            .iter()
            .zip(&childless)
            .filter_map(|(e, &c)| e.filter(|_| c))
            .collect();
        for &l in &leaves {
            let d = nearest(&mut ends.iter().copied(), truth[l]);
            leaf += d;
            if leaves.len() == 5 {
                let share = if end_kind(l) == 2 { 1.0 } else { 0.5 };
                ends_by_kind[end_kind(l)] += share * d / n as f64 / vs;
            }
        }
        for (i, &k) in keys.iter().enumerate() {
            let d = nearest(&mut pos.iter().copied(), truth[k]);
            key += d;
            if keys.len() == 8 {
                // Elbow, shoulder (twice), knee, hip (twice).
                kinds[(i / 4) * 2 + i % 2] += d / (2 * n) as f64 / vs;
            }
        }
    }
    Score {
        leaf: leaf / (n * leaves.len()) as f64 / vs,
        key: key / (n * keys.len().max(1)) as f64 / vs,
        joints: m.joints.len(),
        ends: m.joints.iter().filter(|j| j.end_site.is_some()).count(),
        kinds,
        ends_by_kind,
        shape: shape(&m.joints.iter().map(|j| j.parent).collect::<Vec<_>>()),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/motions"),
        PathBuf::from,
    );
    let vs: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    // Lattice phases: every subject moved by each of these (mm) along each
    // axis, the same motions carved on another phase of the voxel lattice.
    let shifts: Vec<f64> = args.get(3).map_or_else(
        || DEFAULT_SHIFTS.to_vec(),
        |a| {
            a.split(',')
                .map(|x| {
                    x.trim()
                        .parse()
                        .expect("SHIFTS: numbers (mm), comma-separated")
                })
                .collect()
        },
    );
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .collect();
    files.sort();
    let solver = NssParams::default().validate().unwrap();
    println!(
        "clips: (start fraction, step, frames) {CLIPS:?}; voxel {vs} mm; lattice phases: subjects moved by {shifts:?} mm along each axis"
    );
    println!(
        "per clip: 'leaf error / key-joint error (voxels) / joints (truth)', pass 4 then [pass 3]"
    );
    let jobs: Vec<(usize, usize, usize)> = (0..shifts.len())
        .flat_map(|k| (0..files.len()).flat_map(move |f| (0..CLIPS.len()).map(move |c| (k, f, c))))
        .collect();
    let results: Vec<Option<(Score, Score, usize, usize)>> = jobs
        .par_iter()
        .map(|&(k, fi, ci)| {
            let f = &files[fi];
            let bvh = Bvh::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            let (subject, _) = subject_from_bvh(&bvh, "bvh", BvhUnits::Auto).unwrap();
            let (start, step, frames) = CLIPS[ci];
            let first = (start * subject.frame_count() as f64) as usize;
            let n = frames.min(subject.frame_count().saturating_sub(first) / step);
            if n == 0 {
                return None;
            }
            let mut s = subject.resample(first, step, Some(n)).unwrap();
            let moved = nalgebra::Translation3::new(shifts[k], shifts[k], shifts[k]);
            for p in s.poses.iter_mut().flatten() {
                *p = moved * *p;
            }
            let vols: Vec<_> = (0..n).map(|t| s.scan(t, vs).unwrap()).collect();
            let params = SequenceParams {
                fps: s.fps,
                track: Some(voxkin::sequence::track::TrackParams::default()),
                ..SequenceParams::default()
            };
            let sol = solve_sequence(&vols, &solver, &params).unwrap();
            let truth_joints = s.children().iter().filter(|c| !c.is_empty()).count();
            if std::env::var_os("VK_SHAPE").is_some() {
                // The truth's leaves are End Sites in a BVH.
                let ch = s.children();
                let kept: Vec<usize> = (0..s.joints.len()).filter(|&j| !ch[j].is_empty()).collect();
                let parents: Vec<Option<usize>> = kept
                    .iter()
                    .map(|&j| {
                        s.joints[j]
                            .parent
                            .map(|p| kept.iter().position(|&k| k == p).unwrap())
                    })
                    .collect();
                let truth = shape(&parents);
                let a = score(&s, &sol.motion, vs);
                eprintln!(
                    "{} clip {ci} shift {}: truth {truth} model {} elbow/shoulder/knee/hip {:.1?}",
                    f.file_stem().unwrap().to_string_lossy(),
                    shifts[k],
                    a.shape,
                    a.kinds
                );
            }
            Some((
                score(&s, &sol.motion, vs),
                score(&s, &sol.initial, vs),
                truth_joints,
                s.leaves().len(),
            ))
        })
        .collect();
    let per_phase = files.len() * CLIPS.len();
    let mut all = Summary::default();
    for (k, shift) in shifts.iter().enumerate() {
        println!("phase: subjects moved by {shift} mm");
        let mut sum = Summary::default();
        for (fi, f) in files.iter().enumerate() {
            let mut line = format!("{}:", f.file_stem().unwrap().to_string_lossy());
            for ci in 0..CLIPS.len() {
                match &results[k * per_phase + fi * CLIPS.len() + ci] {
                    None => line.push_str(" -"),
                    Some((a, b, tj, tl)) => {
                        line.push_str(&format!(
                            " {:.2}/{:.2}/{}({}) [{:.2}/{:.2}/{}]",
                            a.leaf, a.key, a.joints, tj, b.leaf, b.key, b.joints
                        ));
                        sum.add(a, b, *tj, *tl);
                        all.add(a, b, *tj, *tl);
                    }
                }
            }
            println!("{line}");
        }
        sum.print(&format!("{} clips", sum.count));
    }
    if shifts.len() > 1 {
        all.print(&format!(
            "all {} phases ({} clip runs)",
            shifts.len(),
            all.count
        ));
    }
}

/// The summary of some clip runs.
#[derive(Default)]
struct Summary {
    count: usize,
    leaf: f64,
    worst: f64,
    key: f64,
    pass3: f64,
    kinds: [f64; 4],
    ends_by_kind: [f64; 3],
    exact: usize,
    off_by_one: usize,
    ends_right: usize,
}

impl Summary {
    fn add(&mut self, a: &Score, pass3: &Score, truth_joints: usize, truth_leaves: usize) {
        self.count += 1;
        self.leaf += a.leaf;
        self.worst = self.worst.max(a.leaf);
        self.key += a.key;
        self.pass3 += pass3.leaf;
        for (k, v) in self.kinds.iter_mut().zip(a.kinds) {
            *k += v;
        }
        for (k, v) in self.ends_by_kind.iter_mut().zip(a.ends_by_kind) {
            *k += v;
        }
        self.exact += usize::from(a.joints == truth_joints);
        self.off_by_one += usize::from(a.joints.abs_diff(truth_joints) <= 1);
        self.ends_right += usize::from(a.ends == truth_leaves);
    }

    fn print(&self, over: &str) {
        let c = self.count.max(1) as f64;
        println!(
            "over {over}: leaf error mean {:.2} voxels (worst {:.2}; pass 3 alone {:.2}), key joints mean {:.2}; joint count exact in {}, within one in {}; End Sites as many as the truth's leaves in {}",
            self.leaf / c,
            self.worst,
            self.pass3 / c,
            self.key / c,
            self.exact,
            self.off_by_one,
            self.ends_right
        );
        println!(
            "key joints by kind (mean voxels): elbows {:.2}, shoulders {:.2}, knees {:.2}, hips {:.2}",
            self.kinds[0] / c,
            self.kinds[1] / c,
            self.kinds[2] / c,
            self.kinds[3] / c
        );
        println!(
            "end effectors by kind (mean voxels): hands {:.2}, feet {:.2}, head {:.2}",
            self.ends_by_kind[0] / c,
            self.ends_by_kind[1] / c,
            self.ends_by_kind[2] / c
        );
    }
}

//! Accuracy on the synthetic presets, clean and noisy: the acceptance
//! figures of issue 10's "presets" item.
//!
//! For every preset (the standard ones and the contact ones), 60 frames at
//! 20 mm (or the first argument), clean and with `--noise default` seeds
//! 1–3, the full sequence pipeline (tracking on). Per run it prints the
//! model's joint count against the truth's (joints with children, the root
//! included; and how many of them the motion bends by more than 20
//! degrees, the root counted: a joint that never bends is invisible in the
//! voxels), the worst end effector's mean error (the mean over frames of
//! the distance from the true leaf to the nearest End Site) and the worst
//! moving joint's (true joints whose local rotation varies by more than 20
//! degrees, to the nearest BVH joint), in voxels. The goals are an exact
//! count, leaves within 1 voxel and moving joints within 1.5.
//!
//! `cargo run --release --example preset_report [VOXEL_MM] [FRAMES] [SHIFT_MM]`
//! (`SHIFT_MM`: every subject moved by that much along each axis, another
//! phase of the voxel lattice).
use nalgebra::Vector3;
use rayon::prelude::*;
use voxkin::sequence::motion::Motion;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::noise::NoiseSpec;
use voxkin::synth::presets::{preset, CONTACT_PRESET_NAMES, PRESET_NAMES};
use voxkin::synth::Subject;

/// Mean over frames of the distance from each true leaf to the nearest End
/// Site, worst leaf (mm).
fn worst_leaf(s: &Subject, m: &Motion) -> (String, f64) {
    let n = s.frame_count();
    // The End Sites a BVH holds: those of joints without children.
    let childless: Vec<bool> = (0..m.joints.len())
        .map(|j| !m.joints.iter().any(|k| k.parent == Some(j)))
        .collect();
    s.leaves()
        .into_iter()
        .map(|l| {
            let e = (0..n)
                .map(|t| {
                    let truth = Vector3::from(s.joint_positions(t)[l]);
                    let (_, ends) = m.world_positions(t);
                    ends.iter()
                        .zip(&childless)
                        .filter_map(|(e, &c)| e.filter(|_| c))
                        .map(|p| (Vector3::from(p) - truth).norm())
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / n as f64;
            (s.joints[l].name.clone(), e)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_default()
}

/// Largest rotation (degrees) of true joint `j` against its parent,
/// relative to the first frame.
fn swing_deg(s: &Subject, j: usize) -> f64 {
    let Some(p) = s.joints[j].parent else {
        return 0.0;
    };
    let rel = |t: usize| s.poses[t][p].rotation.inverse() * s.poses[t][j].rotation;
    (0..s.frame_count())
        .map(|t| rel(t).angle_to(&rel(0)).to_degrees())
        .fold(0.0, f64::max)
}

/// The true joints the motion articulates: the root and every joint with
/// children that swings by more than 20 degrees (a joint that never bends
/// cannot be seen in the voxels).
fn articulated(s: &Subject) -> usize {
    let children = s.children();
    (0..s.joints.len())
        .filter(|&j| {
            !children[j].is_empty() && (s.joints[j].parent.is_none() || swing_deg(s, j) > 20.0)
        })
        .count()
}

/// The same for true joints whose local rotation varies by more than 20
/// degrees, to the nearest model joint (mm), worst joint.
fn worst_moving(s: &Subject, m: &Motion) -> (String, f64) {
    let n = s.frame_count();
    let children = s.children();
    let mut worst = (String::from("-"), 0.0);
    for (j, tj) in s.joints.iter().enumerate() {
        if tj.parent.is_none() || children[j].is_empty() {
            continue;
        }
        if swing_deg(s, j) <= 20.0 {
            continue;
        }
        let d = (0..n)
            .map(|t| {
                let truth = Vector3::from(s.joint_positions(t)[j]);
                let (pos, _) = m.world_positions(t);
                pos.iter()
                    .map(|p| (Vector3::from(*p) - truth).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / n as f64;
        if d > worst.1 {
            worst = (tj.name.clone(), d);
        }
    }
    worst
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let vs: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let frames: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(60);
    // Another phase of the voxel lattice: every subject moved by this
    // (mm) along each axis.
    let shift: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let names: Vec<&str> = PRESET_NAMES
        .iter()
        .chain(CONTACT_PRESET_NAMES)
        .copied()
        .collect();
    let noises: Vec<(String, NoiseSpec)> =
        std::iter::once(("clean".to_string(), NoiseSpec::none()))
            .chain((1..=3).map(|seed| {
                (
                    format!("noisy seed {seed}"),
                    NoiseSpec {
                        seed,
                        ..NoiseSpec::default()
                    },
                )
            }))
            .collect();
    let jobs: Vec<(usize, usize)> = (0..names.len())
        .flat_map(|p| (0..noises.len()).map(move |k| (p, k)))
        .collect();
    let solver = NssParams::default().validate().unwrap();
    let rows: Vec<String> = jobs
        .par_iter()
        .map(|&(p, k)| {
            let mut s = preset(names[p], frames).unwrap();
            let moved = nalgebra::Translation3::new(shift, shift, shift);
            for p in s.poses.iter_mut().flatten() {
                *p = moved * *p;
            }
            let noise = &noises[k].1;
            let vols: Vec<_> = (0..s.frame_count())
                .map(|t| noise.apply(&s.scan(t, vs).unwrap(), t as u64))
                .collect();
            let params = SequenceParams {
                fps: s.fps,
                ..SequenceParams::default()
            };
            let sol = solve_sequence(&vols, &solver, &params).unwrap();
            let truth = s.children().iter().filter(|c| !c.is_empty()).count();
            let (leaf, le) = worst_leaf(&s, &sol.motion);
            let (joint, je) = worst_moving(&s, &sol.motion);
            let ok = sol.motion.joints.len() == truth && le <= vs && je <= 1.5 * vs;
            format!(
                "{:<22} {:<13} joints {:>2} ({:>2}, {:>2} bend)  worst leaf {:>5.2} ({leaf})  worst moving joint {:>5.2} ({joint}){}",
                names[p],
                noises[k].0,
                sol.motion.joints.len(),
                truth,
                articulated(&s),
                le / vs,
                je / vs,
                if ok { "" } else { "  MISSES" }
            )
        })
        .collect();
    println!("{frames} frames at {vs} mm, subjects moved by {shift} mm along each axis; errors in voxels; goals: exact joints, leaves <= 1, moving joints <= 1.5");
    for r in &rows {
        println!("{r}");
    }
    let met = rows.iter().filter(|r| !r.ends_with("MISSES")).count();
    println!("goals met in {met} of {} runs", rows.len());
}

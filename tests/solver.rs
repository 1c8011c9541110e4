//! Acceptance tests of the per-frame NSS solver on synthetic subjects with
//! known kinematics (20 mm voxels unless stated).

use nalgebra::Vector3;
use voxkin::embedding::{exact_isomap, farthest_point_landmarks, landmark_isomap, procrustes_rms};
use voxkin::graph::{Connectivity, VoxelGraph};
use voxkin::solver::{ComponentPolicy, NssParams, SolveError};
use voxkin::synth::noise::NoiseSpec;
use voxkin::synth::presets::{preset, PRESET_NAMES};
use voxkin::synth::Subject;
use voxkin::volume::PointVolume;

fn solver() -> voxkin::solver::NssSolver {
    NssParams::default().validate().unwrap()
}

#[test]
fn landmark_isomap_agrees_with_exact_after_procrustes() {
    // A chain at 40 mm (about 250 voxels) and a human at 60 mm.
    for (name, vs) in [
        ("chain5", 40.0),
        ("human_waving", 60.0),
        ("tripod_tail", 40.0),
    ] {
        let v = preset(name, 1).unwrap().scan(0, vs).unwrap();
        let (v, _) = voxkin::graph::largest_component(&v, Connectivity::Eighteen);
        let g = VoxelGraph::new(&v, Connectivity::Eighteen);
        let exact = exact_isomap(&g).unwrap();
        let lm = farthest_point_landmarks(&v.centres(), 32);
        let approx = landmark_isomap(&g, &lm).unwrap();
        let rms_radius = (exact
            .coords
            .iter()
            .map(|c| c.iter().map(|x| x * x).sum::<f64>())
            .sum::<f64>()
            / exact.coords.len() as f64)
            .sqrt();
        let res = procrustes_rms(&approx.coords, &exact.coords);
        // Bound: landmark MDS is exact when the geodesic distances are
        // Euclidean in 3-D; on voxel graphs the residual stays within a few
        // percent of the embedding's size and below two voxels.
        assert!(
            res < 0.05 * rms_radius && res < 2.0 * vs,
            "{name}: residual {res:.1} mm, rms radius {rms_radius:.1}"
        );
    }
}

/// True terminal joints and the radius of the body that ends at each.
fn terminals(s: &Subject) -> Vec<(usize, f64)> {
    s.leaves()
        .into_iter()
        .map(|l| {
            let r = s
                .bodies
                .iter()
                .filter(|b| b.joints.contains(&l))
                .map(|b| b.radius)
                .fold(0.0, f64::max);
            (l, r)
        })
        .collect()
}

#[test]
fn humans_have_five_leaves_on_the_right_sides_near_the_true_ends() {
    let vs = 20.0;
    for name in ["human_waving", "human_jumping_jacks"] {
        let s = preset(name, 60).unwrap();
        let mut apart = 0;
        for t in 0..s.frame_count() {
            if s.clearance(t) <= 2.0 * vs {
                continue;
            }
            apart += 1;
            let sol = solver().solve(&s.scan(t, vs).unwrap()).unwrap();
            let sk = &sol.skeleton;
            let leaves = sk.leaves();
            assert_eq!(leaves.len(), 5, "{name} frame {t}");
            assert_eq!(sol.loops, 0, "{name} frame {t}: no loop in a genus-0 body");
            // Each true end within one link radius plus one voxel of a leaf.
            let truth = s.joint_positions(t);
            let mut side_of = Vec::new();
            for (j, r) in terminals(&s) {
                let p = Vector3::from(truth[j]);
                let (best, d) = leaves
                    .iter()
                    .map(|&l| (l, (Vector3::from(sk.nodes[l].position) - p).norm()))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                assert!(
                    d <= r + vs,
                    "{name} frame {t}: {} is {d:.1} mm from its leaf (bound {})",
                    s.joints[j].name,
                    r + vs
                );
                // Which child of the root does this leaf hang from?
                let mut c = best;
                while sk.nodes[c].parent != Some(0) {
                    c = sk.nodes[c].parent.unwrap();
                }
                side_of.push((s.joints[j].name.clone(), c));
            }
            let side = |n: &str| side_of.iter().find(|(m, _)| m == n).unwrap().1;
            assert_eq!(
                side("head_top"),
                side("l_hand"),
                "{name} {t}: head and arms on one side"
            );
            assert_eq!(side("head_top"), side("r_hand"));
            assert_eq!(
                side("l_foot"),
                side("r_foot"),
                "{name} {t}: legs on the other"
            );
            assert_ne!(side("head_top"), side("l_foot"));
        }
        assert!(apart >= 50, "{name}: {apart} frames with limbs apart");
    }
}

#[test]
fn non_human_presets_have_the_true_leaf_count_in_every_frame() {
    for vs in [20.0, 10.0] {
        for name in ["hexapod_walker", "chain5", "tripod_tail"] {
            let frames = if vs == 20.0 { 60 } else { 12 };
            let s = preset(name, frames).unwrap();
            let want = s.leaves().len();
            for t in 0..frames {
                let sol = solver().solve(&s.scan(t, vs).unwrap()).unwrap();
                assert_eq!(
                    sol.skeleton.leaves().len(),
                    want,
                    "{name} at {vs} mm frame {t}"
                );
                assert_eq!(sol.model.leaf_count(), want);
                assert_eq!(
                    sol.loops, 0,
                    "{name} at {vs} mm frame {t}: genus-0 subject reports no loop"
                );
            }
        }
    }
}

#[test]
fn noisy_variants_keep_the_leaf_count() {
    // Surface flips 5%, two detached ghosts, three holes, eight noise seeds
    // (480 frames a subject). Measured: humans and tripod_tail 480/480,
    // chain5 478/480, hexapod_walker 471/480. The hexapod's legs are 2.5
    // voxels thick, so a hole can cut a leg piece off by up to 4 voxels:
    // limb bridges (elongated pieces, along their axis) reattach most; the
    // misses are gaps beyond 3.87 voxels.
    for &name in PRESET_NAMES {
        let s = preset(name, 60).unwrap();
        let want = s.leaves().len();
        let mut ok = 0;
        for seed in 1..=8 {
            let spec = NoiseSpec {
                seed,
                ..NoiseSpec::default()
            };
            for t in 0..60 {
                let v = spec.apply(&s.scan(t, 20.0).unwrap(), t as u64);
                let sol = solver().solve(&v).unwrap();
                // Two ghosts of radius 2 voxels (33 voxels each) stay detached.
                assert!(
                    sol.dropped_voxels >= 50,
                    "{name} seed {seed} frame {t}: ghosts are dropped, got {}",
                    sol.dropped_voxels
                );
                ok += usize::from(sol.skeleton.leaves().len() == want);
            }
        }
        let rate = ok as f64 / 480.0;
        assert!(rate >= 0.95, "{name}: {ok}/480 frames with {want} leaves");
    }
}

#[test]
fn frame_model_of_a_straight_bar_has_no_cuts_and_a_bent_arm_has_one() {
    let mut bar = Vec::new();
    for x in 0..60 {
        for y in -2..=2 {
            for z in -2..=2 {
                if y * y + z * z <= 5 {
                    bar.push([x, y, z]);
                }
            }
        }
    }
    let straight = PointVolume::from_indices([0.0; 3], 10.0, bar.clone()).unwrap();
    let sol = solver().solve(&straight).unwrap();
    assert_eq!(sol.skeleton.leaves().len(), 2);
    assert!(
        sol.model.branches.iter().all(|b| b.cuts.is_empty()),
        "{:?}",
        sol.model
            .branches
            .iter()
            .map(|b| &b.cuts)
            .collect::<Vec<_>>()
    );
    // An L: the second half turned by 90 degrees.
    let l: Vec<[i32; 3]> = bar
        .iter()
        .map(|&[x, y, z]| {
            if x < 30 {
                [x, y, z]
            } else {
                [29 + y, x - 29, z]
            }
        })
        .collect();
    let bent = PointVolume::from_indices([0.0; 3], 10.0, l).unwrap();
    let sol = solver().solve(&bent).unwrap();
    let cuts: usize = sol.model.branches.iter().map(|b| b.cuts.len()).sum();
    assert!(
        sol.skeleton.leaves().len() == 2,
        "{}",
        sol.skeleton.leaves().len()
    );
    assert!(cuts >= 1, "a bend of 90 degrees is cut");
}

#[test]
fn bad_volumes_get_clear_errors() {
    let empty = PointVolume::from_indices([0.0; 3], 20.0, vec![]).unwrap();
    assert_eq!(solver().solve(&empty).unwrap_err(), SolveError::EmptyVolume);
    let one = PointVolume::from_indices([0.0; 3], 20.0, vec![[0, 0, 0]]).unwrap();
    assert_eq!(
        solver().solve(&one).unwrap_err(),
        SolveError::TooFewVoxels(1)
    );
    // Two pieces: solved (largest) by default, refused when asked.
    let mut two: Vec<[i32; 3]> = (0..40).map(|x| [x, 0, 0]).collect();
    two.extend((0..5).map(|x| [x, 10, 0]));
    let two = PointVolume::from_indices([0.0; 3], 20.0, two).unwrap();
    let sol = solver().solve(&two).unwrap();
    assert_eq!(sol.dropped_voxels, 5);
    let strict = NssParams {
        components: ComponentPolicy::Fail,
        ..NssParams::default()
    }
    .validate()
    .unwrap();
    assert!(matches!(
        strict.solve(&two),
        Err(SolveError::Disconnected {
            components: 2,
            dropped: 5
        })
    ));
    // A flat one-voxel-thick plate solves without NaN.
    let plate: Vec<[i32; 3]> = (0..30)
        .flat_map(|x| (0..20).map(move |y| [x, y, 0]))
        .collect();
    let sol = solver()
        .solve(&PointVolume::from_indices([0.0; 3], 20.0, plate).unwrap())
        .unwrap();
    assert!(sol
        .intrinsic
        .iter()
        .all(|c| c.iter().all(|v| v.is_finite())));
    // A ring (genus 1) is reported as a loop, not an endless loop.
    let mut ring = Vec::new();
    for a in 0..360 {
        let t = (a as f64).to_radians();
        for dr in -1..=1 {
            for z in -1..=1 {
                let r = 20.0 + dr as f64;
                ring.push([
                    (r * t.cos()).round() as i32,
                    (r * t.sin()).round() as i32,
                    z,
                ]);
            }
        }
    }
    let sol = solver()
        .solve(&PointVolume::from_indices([0.0; 3], 20.0, ring).unwrap())
        .unwrap();
    assert!(sol.loops >= 1, "ring reports its loop");
    // Parameters are validated once.
    assert!(NssParams {
        shells: 1,
        ..NssParams::default()
    }
    .validate()
    .is_err());
    assert!(NssParams {
        skew_threshold: f64::NAN,
        ..NssParams::default()
    }
    .validate()
    .is_err());
    assert!(NssParams {
        isomap: voxkin::solver::IsomapMethod::Landmark(2),
        ..NssParams::default()
    }
    .validate()
    .is_err());
}

#[test]
fn nearest_neighbour_counts_are_checked() {
    for k in [0u8, 65] {
        let Err(e) = (NssParams {
            connectivity: Connectivity::Nearest(k),
            ..NssParams::default()
        })
        .validate() else {
            panic!("knn:{k} must be refused");
        };
        assert!(e.to_string().contains("1..=64"), "{e}");
    }
}

#[test]
fn other_neighbourhoods_solve_too() {
    // 26-connectivity and the k-nearest-voxel graph (Isomap's other
    // neighbourhood) give every non-human preset its true leaf count, and
    // humans five leaves when the limbs stand apart.
    for connectivity in [Connectivity::TwentySix, Connectivity::Nearest(10)] {
        let solver = NssParams {
            connectivity,
            ..NssParams::default()
        }
        .validate()
        .unwrap();
        for name in [
            "hexapod_walker",
            "chain5",
            "tripod_tail",
            "human_jumping_jacks",
        ] {
            let s = preset(name, 20).unwrap();
            for t in 0..20 {
                if name.starts_with("human") && s.clearance(t) <= 40.0 {
                    continue;
                }
                let sol = solver.solve(&s.scan(t, 20.0).unwrap()).unwrap();
                assert_eq!(
                    sol.skeleton.leaves().len(),
                    s.leaves().len(),
                    "{name} frame {t} with {connectivity:?}"
                );
            }
        }
    }
}

//! Limb selection: a limb of the acquired model stays only if the voxels
//! need it.
//!
//! Pass 2 keeps a branch track that enough frames show; some such tracks
//! are not limbs: a second copy of a limb (the head seen once from a root
//! at the hips and once from a root at the chest), a ghost next to the
//! body, the loop a hand closes on a hip. After a first track, each
//! **limb** (the chain of joints from a leaf up to the first branching
//! joint) is scored by the surface voxels it alone explains:
//!
//! `share(L, t) = #{x : |d_L(x)| ≤ v, min_{G≠L} |d_G(x)| > 2v} / A_L`
//!
//! where `d_G` is the signed distance to the nearest capsule surface of
//! group `G` (a limb, or the rest of the body), `v` the voxel size and
//! `A_L = Σ 2π r̄ ℓ / v²` the surface voxels the limb's capsules would show
//! on their own. A real limb explains a good part of its own surface in a
//! typical frame even when it lies against the body (its outer side); a
//! copy explains nothing the original does not, and a ghost's capsules are
//! empty in most frames. The limb with the lowest median share goes first
//! while that median is under the threshold, and the scores are recomputed
//! after every removal (of two copies, one stays).

use super::body::{segment_parameter, BodyModel, Pose};
use super::fit::FrameData;
use nalgebra::Vector3;

/// A leaf chain of a model: its joints (top first) and its capsules.
#[derive(Debug, Clone, PartialEq)]
pub struct Limb {
    /// Joints from the top (whose parent branches or is the root) to the
    /// leaf.
    pub joints: Vec<usize>,
    /// Capsules on the limb: those its joints carry, and those of the
    /// parent's link to the top.
    pub capsules: Vec<usize>,
}

/// The link (child joint) of `joint` that a capsule carried by `joint`
/// lies along: the nearest by axis midpoint, if the midpoint is past the
/// first quarter of that link (a trunk capsule around the joint itself
/// belongs to no link); `None` also for the End Site's link.
fn capsule_link(model: &BodyModel, children: &[Vec<usize>], capsule: usize) -> Option<usize> {
    let c = &model.capsules[capsule];
    let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
    let along = |end: Vector3<f64>| {
        let s = segment_parameter(&mid, &Vector3::zeros(), &end, end.norm_squared());
        ((mid - end * s).norm(), s)
    };
    let mut best: (f64, f64, Option<usize>) = (f64::INFINITY, 0.0, None);
    for &k in &children[c.joint] {
        let (d, s) = along(Vector3::from(model.joints[k].offset));
        if d < best.0 {
            best = (d, s, Some(k));
        }
    }
    if let Some(e) = model.joints[c.joint].end_site {
        if along(Vector3::from(e)).0 < best.0 {
            return None;
        }
    }
    best.2.filter(|_| best.1 >= 0.25)
}

/// Every limb of `model` that could be removed: the parent of its top
/// keeps another child (so no joint is left without children or End Site).
pub fn limbs(model: &BodyModel) -> Vec<Limb> {
    let children = model.children();
    let link: Vec<Option<usize>> = (0..model.capsules.len())
        .map(|i| capsule_link(model, &children, i))
        .collect();
    let mut out = Vec::new();
    for leaf in 0..model.joint_count() {
        if !children[leaf].is_empty() || model.joints[leaf].end_site.is_none() {
            continue;
        }
        let mut chain = vec![leaf];
        let mut top = leaf;
        while let Some(p) = model.joints[top].parent {
            if children[p].len() != 1 || model.joints[p].parent.is_none() {
                break;
            }
            top = p;
            chain.push(p);
        }
        let Some(parent) = model.joints[top].parent else {
            continue;
        };
        if children[parent].len() < 2 {
            continue;
        }
        chain.reverse();
        let capsules = (0..model.capsules.len())
            .filter(|&i| {
                let j = model.capsules[i].joint;
                chain.contains(&j) || (j == parent && link[i] == Some(top))
            })
            .collect();
        out.push(Limb {
            joints: chain,
            capsules,
        });
    }
    out
}

/// Surface voxels a limb's capsules would show alone: `Σ 2π r̄ ℓ / v²`.
fn expected_surface(model: &BodyModel, limb: &Limb, voxel: f64) -> f64 {
    limb.capsules
        .iter()
        .map(|&i| {
            let c = &model.capsules[i];
            std::f64::consts::TAU * 0.5 * (c.ra + c.rb) * c.length()
        })
        .sum::<f64>()
        / (voxel * voxel)
}

/// Median over `frames` of each limb's uniquely explained share (module
/// docs).
pub fn limb_shares(
    model: &BodyModel,
    limbs: &[Limb],
    data: &[Option<&FrameData>],
    poses: &[Pose],
    frames: &[usize],
) -> Vec<f64> {
    let nl = limbs.len();
    let mut group = vec![nl; model.capsules.len()];
    for (l, limb) in limbs.iter().enumerate() {
        for &i in &limb.capsules {
            group[i] = l;
        }
    }
    let mut per_frame: Vec<Vec<f64>> = vec![Vec::new(); nl];
    let mut best = vec![f64::INFINITY; nl + 1];
    for &t in frames {
        let Some(d) = data[t] else { continue };
        let v = d.voxel_size;
        let expected: Vec<f64> = limbs
            .iter()
            .map(|l| expected_surface(model, l, v).max(1.0))
            .collect();
        let world = model.world(&poses[t]);
        let axes = model.capsule_axes(&world);
        let mut unique = vec![0usize; nl];
        for x in &d.points {
            best.iter_mut().for_each(|b| *b = f64::INFINITY);
            for (i, ((a, b), c)) in axes.iter().zip(&model.capsules).enumerate() {
                let ab = b - a;
                let s = segment_parameter(x, a, &ab, ab.norm_squared());
                let sd = ((x - (a + ab * s)).norm() - (c.ra + (c.rb - c.ra) * s)).abs();
                let g = group[i];
                if sd < best[g] {
                    best[g] = sd;
                }
            }
            for l in 0..nl {
                if best[l] <= v && best.iter().enumerate().all(|(g, &b)| g == l || b > 2.0 * v) {
                    unique[l] += 1;
                }
            }
        }
        for l in 0..nl {
            per_frame[l].push(unique[l] as f64 / expected[l]);
        }
    }
    per_frame
        .into_iter()
        .map(|mut s| {
            if s.is_empty() {
                return f64::INFINITY;
            }
            s.sort_by(|a, b| a.total_cmp(b));
            s[s.len() / 2]
        })
        .collect()
}

/// Removes `joints` (a leaf chain) and `capsules` from `model`, and the
/// joints' rotations from every pose in `poses`.
pub fn remove_limb(model: &mut BodyModel, poses: &mut [&mut Pose], limb: &Limb) {
    let mut idx = 0;
    model.capsules.retain(|_| {
        let keep = !limb.capsules.contains(&idx);
        idx += 1;
        keep
    });
    let mut gone: Vec<usize> = limb.joints.clone();
    gone.sort_unstable();
    for &j in gone.iter().rev() {
        model.joints.remove(j);
        for p in poses.iter_mut() {
            p.local.remove(j);
        }
    }
    let shift = |i: usize| i - gone.iter().filter(|&&g| g < i).count();
    for mj in model.joints.iter_mut() {
        mj.parent = mj.parent.map(shift);
    }
    for c in model.capsules.iter_mut() {
        c.joint = shift(c.joint);
    }
}

/// Removes, one at a time and the least needed first, every limb whose
/// median uniquely explained share is under `min_share`, re-scoring after
/// each removal; `poses` (per frame) and `seeds` follow. Returns the number
/// of limbs removed.
pub fn drop_unneeded_limbs(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    data: &[Option<&FrameData>],
    frames: &[usize],
    min_share: f64,
) -> usize {
    let mut removed = 0;
    loop {
        let ls = limbs(model);
        if ls.is_empty() {
            return removed;
        }
        let shares = limb_shares(model, &ls, data, poses, frames);
        let (l, &s) = shares
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("at least one limb");
        if s >= min_share {
            return removed;
        }
        let mut all: Vec<&mut Pose> = poses.iter_mut().chain(seeds.iter_mut().flatten()).collect();
        remove_limb(model, &mut all, &ls[l]);
        removed += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::MotionJoint;
    use crate::track::body::Capsule;
    use crate::track::surface_data;
    use crate::volume::PointVolume;
    use nalgebra::UnitQuaternion;

    const VS: f64 = 10.0;

    fn joint(name: &str, offset: [f64; 3], end: [f64; 3]) -> MotionJoint {
        MotionJoint {
            name: name.into(),
            parent: Some(0),
            offset,
            end_site: Some(end),
            track_link: None,
        }
    }

    fn cap(joint: usize, a: [f64; 3], b: [f64; 3], r: f64) -> Capsule {
        Capsule {
            joint,
            a,
            b,
            ra: r,
            rb: r,
        }
    }

    /// A torso with two arms, plus a copy of the right arm and a ghost limb
    /// pointing forward from the hips: only the torso and the two arms are
    /// in the voxels.
    fn model() -> BodyModel {
        BodyModel {
            joints: vec![
                MotionJoint {
                    name: "root".into(),
                    parent: None,
                    offset: [0.0; 3],
                    end_site: None,
                    track_link: None,
                },
                joint("left", [110.0, 130.0, 0.0], [250.0, 0.0, 0.0]),
                joint("right", [-110.0, 130.0, 0.0], [-250.0, 0.0, 0.0]),
                joint("copy", [-110.0, 130.0, 0.0], [-245.0, 5.0, 0.0]),
                joint("ghost", [0.0, -120.0, 60.0], [0.0, 0.0, 300.0]),
            ],
            capsules: vec![
                cap(0, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
                cap(1, [0.0; 3], [250.0, 0.0, 0.0], 30.0),
                cap(2, [0.0; 3], [-250.0, 0.0, 0.0], 30.0),
                cap(3, [0.0; 3], [-245.0, 5.0, 0.0], 30.0),
                cap(4, [0.0; 3], [0.0, 0.0, 300.0], 30.0),
            ],
        }
    }

    /// Voxels of capsules `real` of `m` at `pose`.
    fn voxelise(m: &BodyModel, pose: &Pose, real: &[usize]) -> PointVolume {
        let world = m.world(pose);
        let axes = m.capsule_axes(&world);
        let mut pts = Vec::new();
        for i in -50..50 {
            for j in -50..50 {
                for k in -50..50 {
                    let x = Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * VS;
                    let inside = real.iter().any(|&c| {
                        let (a, b) = &axes[c];
                        let ab = b - a;
                        let s = segment_parameter(&x, a, &ab, ab.norm_squared());
                        (x - (a + ab * s)).norm() <= m.capsules[c].ra
                    });
                    if inside {
                        pts.push([i, j, k]);
                    }
                }
            }
        }
        PointVolume::from_indices([0.0; 3], VS, pts).unwrap()
    }

    fn pose(deg: f64) -> Pose {
        let mut p = Pose::rest(5, Vector3::new(0.0, 0.0, 0.0));
        p.local[1] = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (deg - 30.0).to_radians());
        p.local[2] = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (30.0 - deg).to_radians());
        p.local[3] = p.local[2];
        p
    }

    #[test]
    fn limbs_are_the_leaf_chains_with_their_capsules() {
        let ls = limbs(&model());
        assert_eq!(ls.len(), 4);
        for (l, j) in ls.iter().zip(1..) {
            assert_eq!(l.joints, vec![j]);
            assert_eq!(l.capsules, vec![j], "the torso belongs to no limb");
        }
    }

    #[test]
    fn a_copy_and_a_ghost_go_and_the_arms_stay() {
        let m = model();
        let mut poses: Vec<Pose> = (0..4).map(|t| pose(20.0 * t as f64)).collect();
        let vols: Vec<PointVolume> = poses.iter().map(|p| voxelise(&m, p, &[0, 1, 2])).collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let frames = [0, 1, 2, 3];
        let shares = limb_shares(&m, &limbs(&m), &data, &poses, &frames);
        assert!(
            shares[0] > 0.4,
            "a real arm explains its surface: {shares:?}"
        );
        assert!(shares[3] < 0.05, "the ghost explains nothing: {shares:?}");
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None, None, None];
        let mut m2 = m.clone();
        let removed = drop_unneeded_limbs(&mut m2, &mut poses, &mut seeds, &data, &frames, 0.15);
        assert_eq!(removed, 2);
        let names: Vec<&str> = m2.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names.len(), 3);
        assert!(names.contains(&"left"));
        assert!(names.contains(&"right") ^ names.contains(&"copy"));
        assert!(poses.iter().all(|p| p.local.len() == 3));
        assert_eq!(seeds[0].as_ref().unwrap().local.len(), 3);
        assert_eq!(m2.capsules.len(), 3);
        assert!(m2.capsules.iter().all(|c| c.joint < 3));
        m2.validate().unwrap();
        // The threshold 0 keeps everything.
        let mut m3 = m.clone();
        let mut p3: Vec<Pose> = (0..4).map(|t| pose(20.0 * t as f64)).collect();
        assert_eq!(
            drop_unneeded_limbs(&mut m3, &mut p3, &mut [], &data, &frames, 0.0),
            0
        );
    }
}

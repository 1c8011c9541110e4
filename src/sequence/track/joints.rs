//! Joint edits on a tracked model: swings, merging joints that never swing, rebasing the rest pose.

use super::body::{BodyModel, Pose};
use crate::algo::stats::quantile;
use crate::sequence::motion::MotionJoint;
use nalgebra::{UnitQuaternion, Vector3};

/// Swing of every joint over `poses`: the 90th percentile over frames of
/// the angle between each of its capsules' axes and that axis's mean
/// direction, in the parent's frame (the twist about a capsule's own axis,
/// which its voxels do not show, is left out). Degrees; the root gets
/// infinity.
pub fn joint_swings(model: &BodyModel, poses: &[Pose]) -> Vec<f64> {
    let nj = model.joint_count();
    let mut out = vec![f64::INFINITY; nj];
    for (j, o) in out.iter_mut().enumerate().skip(1) {
        // Axes carried by j: its capsules' axes, and its children's offsets.
        let mut dirs: Vec<Vector3<f64>> = model
            .capsules
            .iter()
            .filter(|c| c.joint == j)
            .map(|c| Vector3::from(c.b) - Vector3::from(c.a))
            .collect();
        dirs.extend(
            model
                .joints
                .iter()
                .filter(|c| c.parent == Some(j))
                .map(|c| Vector3::from(c.offset)),
        );
        dirs.retain(|d| d.norm() > 1e-9);
        if dirs.is_empty() {
            *o = 0.0;
            continue;
        }
        let mut worst: f64 = 0.0;
        for d in &dirs {
            let u = d.normalize();
            let now: Vec<Vector3<f64>> = poses.iter().map(|p| p.local[j] * u).collect();
            let mean = now.iter().sum::<Vector3<f64>>();
            if mean.norm() < 1e-9 {
                worst = 180.0;
                continue;
            }
            let mean = mean.normalize();
            let mut ang: Vec<f64> = now
                .iter()
                .map(|v| v.dot(&mean).clamp(-1.0, 1.0).acos().to_degrees())
                .collect();
            worst = worst.max(quantile(&mut ang, 0.9).unwrap_or(0.0));
        }
        *o = worst;
    }
    out
}

/// Merges joint `j` into its parent: its children hang from the parent
/// (offsets summed in the rest axes), its capsules ride on the parent, its
/// End Site becomes the parent's (when the parent has no other child and
/// no End Site of its own); the poses are carried over so that the world
/// posture of every remaining joint is unchanged. Returns `false` (and
/// changes nothing) when the merge would lose an End Site.
pub fn merge_joint(model: &mut BodyModel, poses: &mut [Pose], j: usize) -> bool {
    let Some(p) = model.joints[j].parent else {
        return false;
    };
    let siblings = model.joints.iter().filter(|c| c.parent == Some(p)).count();
    if model.joints[j].end_site.is_some() && (siblings > 1 || model.joints[p].end_site.is_some()) {
        return false;
    }
    let oj = Vector3::from(model.joints[j].offset);
    if let Some(e) = model.joints[j].end_site {
        model.joints[p].end_site = Some((oj + Vector3::from(e)).into());
    }
    for c in model.capsules.iter_mut() {
        if c.joint == j {
            c.joint = p;
            c.a = (oj + Vector3::from(c.a)).into();
            c.b = (oj + Vector3::from(c.b)).into();
        }
    }
    let children: Vec<usize> = (0..model.joints.len())
        .filter(|&c| model.joints[c].parent == Some(j))
        .collect();
    for &c in &children {
        model.joints[c].offset = (oj + Vector3::from(model.joints[c].offset)).into();
        model.joints[c].parent = Some(p);
    }
    for pose in poses.iter_mut() {
        let lj = pose.local[j];
        for &c in &children {
            pose.local[c] = lj * pose.local[c];
        }
        pose.local.remove(j);
    }
    model.joints.remove(j);
    let shift = |i: usize| if i > j { i - 1 } else { i };
    for mj in model.joints.iter_mut() {
        mj.parent = mj.parent.map(shift);
    }
    for c in model.capsules.iter_mut() {
        c.joint = shift(c.joint);
    }
    true
}

/// Merges, one at a time and the stillest first, every joint whose swing
/// ([`joint_swings`]) stays under `below_deg`. Returns the number merged.
pub fn merge_still_joints(model: &mut BodyModel, poses: &mut [Pose], below_deg: f64) -> usize {
    let mut merged = 0;
    loop {
        let swings = joint_swings(model, poses);
        let mut order: Vec<usize> = (1..model.joint_count())
            .filter(|&j| swings[j] < below_deg)
            .collect();
        order.sort_by(|&a, &b| swings[a].total_cmp(&swings[b]));
        let Some(&j) = order.iter().find(|&&j| {
            let mut m = model.clone();
            let mut p = vec![poses[0].clone()];
            merge_joint(&mut m, &mut p, j)
        }) else {
            return merged;
        };
        merge_joint(model, poses, j);
        merged += 1;
    }
}

/// Re-gauges `model` and `poses` so that frame `r`'s posture is the rest
/// pose (all local rotations identity in frame `r`), with the same world
/// posture in every frame: offsets and End Sites turn by frame `r`'s world
/// rotations (`o'_j = W_p(r) o_j`), capsules by their joint's, and local
/// rotations become `L'_j(t) = W_p(r) L_j(t) W_j(r)^-1`.
pub fn rebase(model: &mut BodyModel, poses: &mut [Pose], r: usize) {
    if poses.is_empty() {
        return;
    }
    let wr = model.world(&poses[r.min(poses.len() - 1)]).rotations;
    for (j, mj) in model.joints.iter_mut().enumerate() {
        if let Some(p) = mj.parent {
            mj.offset = (wr[p] * Vector3::from(mj.offset)).into();
        }
        if let Some(e) = mj.end_site {
            mj.end_site = Some((wr[j] * Vector3::from(e)).into());
        }
    }
    for c in model.capsules.iter_mut() {
        c.a = (wr[c.joint] * Vector3::from(c.a)).into();
        c.b = (wr[c.joint] * Vector3::from(c.b)).into();
    }
    let parents: Vec<Option<usize>> = model.joints.iter().map(|j| j.parent).collect();
    for pose in poses.iter_mut() {
        for (j, p) in parents.iter().enumerate() {
            let wp = p.map_or(UnitQuaternion::identity(), |p| wr[p]);
            pose.local[j] = wp * pose.local[j] * wr[j].inverse();
        }
    }
}

/// Carries poses over the skeleton `from` onto `to` (a subset of its
/// joints by name, the others merged into their parents).
pub(super) fn merge_like(from: &[MotionJoint], to: &BodyModel, poses: &mut [Pose]) {
    let mut m = BodyModel {
        joints: from.to_vec(),
        capsules: Vec::new(),
    };
    let keep: std::collections::HashSet<&str> = to.joints.iter().map(|j| j.name.as_str()).collect();
    while let Some(j) = (1..m.joints.len())
        .rev()
        .find(|&j| !keep.contains(m.joints[j].name.as_str()))
    {
        // End Sites do not matter here: force the merge.
        m.joints[j].end_site = None;
        merge_joint(&mut m, poses, j);
    }
}

//! Shapes (step 1 and the refinement's): every link's tapered capsule measured from the voxels of the frames posed by a motion.

use super::body::{segment_parameter, BodyModel, Pose};
use super::fit;
use super::fit::{FitParams, FrameData};
use crate::algo::stats::quantile;
use nalgebra::Vector3;
use rayon::prelude::*;

/// Evenly spaced frame indices, at most `n`, among those `ok`.
pub(super) fn spaced(ok: &[bool], n: usize) -> Vec<usize> {
    let idx: Vec<usize> = (0..ok.len()).filter(|&t| ok[t]).collect();
    if idx.len() <= n {
        return idx;
    }
    (0..n).map(|i| idx[i * idx.len() / n]).collect()
}

/// Fits every capsule's axis and radii to the surface voxels of `frames`
/// posed by `poses` (k-lines clustering in the joints' rest frames).
///
/// Each voxel is carried back into the rest frame of the joint that
/// carries its nearest capsule surface (`x_rest = W_j^-1 (x - P_j)`), and
/// four rounds alternate: assign every voxel to its nearest capsule; refit
/// each capsule's axis as the principal line of its voxels, spanning their
/// 2nd to 98th percentile projections less the end radii; take the radii at
/// 1/4 and 3/4 of the axis as the median distance of its voxels from the
/// axis there, extrapolated linearly to the ends. Voxels more than three
/// voxels outside every capsule (ghosts) measure nothing after the first
/// round. A capsule ending
/// at an End Site moves the End Site with its end. Joints do not move.
pub fn measure_shapes(
    model: &mut BodyModel,
    data: &[Option<&FrameData>],
    poses: &[Pose],
    frames: &[usize],
) {
    measure_shapes_with(
        model,
        data,
        poses,
        frames,
        false,
        0.0,
        FitParams::default().ray_tolerance_voxels,
    );
}

/// [`measure_shapes`] with every capsule held on its bone: its axis keeps
/// the direction of the link it lies along (its joint to the nearest
/// child joint or End Site) and stays within a voxel of the link's line.
/// Such capsules cannot drift onto a limb the model lacks, so the voxels
/// they leave unexplained show that limb ([`super::limbs::grow_missing_limbs`]);
/// free capsules fit the voxels better where the joints are off.
pub fn measure_bone_shapes(
    model: &mut BodyModel,
    data: &[Option<&FrameData>],
    poses: &[Pose],
    frames: &[usize],
) {
    measure_shapes_with(
        model,
        data,
        poses,
        frames,
        true,
        0.0,
        FitParams::default().ray_tolerance_voxels,
    );
}

/// [`measure_shapes`] (or, `on_bone`, [`measure_bone_shapes`]) where a
/// joint's voxels measure only in the cells of its rest frame (two voxels
/// wide) that the body (the voxels of any joint) fills in at least
/// `persistent_share` of the frames ([`super::TrackParams::persistent_share`]; 0
/// keeps every voxel), and, on a carved frame with `ray_tolerance`, only
/// the voxels the pose fit counts ([`fit::RayGroups`]).
pub fn measure_shapes_with(
    model: &mut BodyModel,
    data: &[Option<&FrameData>],
    poses: &[Pose],
    frames: &[usize],
    on_bone: bool,
    persistent_share: f64,
    ray_tolerance: Option<f64>,
) {
    let nc = model.capsules.len();
    let voxel = frames
        .iter()
        .find_map(|&t| data[t].map(|d| d.voxel_size))
        .unwrap_or(1.0);
    let leaf_capsule: Vec<bool> = model
        .capsules
        .iter()
        .map(|c| {
            model.joints[c.joint]
                .end_site
                .is_some_and(|e| (Vector3::from(e) - Vector3::from(c.b)).norm() < 1e-6)
        })
        .collect();
    let nj = model.joint_count();
    let carriers: Vec<bool> = (0..nj)
        .map(|j| model.capsules.iter().any(|c| c.joint == j))
        .collect();
    let min_len = voxel;
    // With `on_bone`, each capsule is flesh around one bone: the link
    // (from its joint to a child joint or the End Site) nearest its axis's
    // midpoint.
    let bones: Vec<Vector3<f64>> = model
        .capsules
        .iter()
        .map(|c| {
            let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
            let mut ends: Vec<Vector3<f64>> = model
                .joints
                .iter()
                .filter(|k| k.parent == Some(c.joint))
                .map(|k| Vector3::from(k.offset))
                .collect();
            ends.extend(model.joints[c.joint].end_site.map(Vector3::from));
            ends.into_iter()
                .filter(|e| e.norm() > 1e-9)
                .min_by(|x, y| {
                    let d = |e: &Vector3<f64>| {
                        let s = segment_parameter(&mid, &Vector3::zeros(), e, e.norm_squared());
                        (mid - e * s).norm()
                    };
                    d(x).total_cmp(&d(y))
                })
                .unwrap_or_else(|| Vector3::from(c.b) - Vector3::from(c.a))
        })
        .collect();
    let mut occupancy = (persistent_share > 0.0).then(|| {
        Occupancy::new(
            model,
            data,
            poses,
            frames,
            &carriers,
            2.0 * voxel,
            persistent_share,
        )
    });
    for round in 0..4 {
        // No ghost gate in the first round: the starting radii may be far
        // too small (a torso would be gated out whole).
        let gate = if round == 0 {
            f64::INFINITY
        } else {
            3.0 * voxel
        };
        // Every frame's voxels in the rest frame of each joint (frames in
        // parallel, gathered in frame order).
        let per_frame: Vec<Vec<Vec<Vector3<f64>>>> = frames
            .par_iter()
            .map(|&t| {
                let mut local: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); nj];
                let Some(d) = data[t] else { return local };
                let world = model.world(&poses[t]);
                let near = fit::nearest_capsules(model, &world, &d.points);
                // On a carved frame, only the voxels the fit counts (on a
                // camera ray, within the tolerance of the one nearest the
                // model): the hull's phantom volume does not fatten the shapes.
                let on_rays = match ray_tolerance {
                    Some(tol) if !d.rays.is_empty() => {
                        let r: Vec<f64> = near.iter().map(|n| n.0 / voxel).collect();
                        fit::term_weights(&r, Some(&d.rays), tol).0
                    }
                    _ => Vec::new(),
                };
                for (i, (x, &(sd, c))) in d.points.iter().zip(&near).enumerate() {
                    // Carried by the joint of the nearest capsule surface.
                    if sd > gate || on_rays.get(i) == Some(&0.0) {
                        continue;
                    }
                    let j = model.capsules[c].joint;
                    if carriers[j] {
                        local[j].push(world.rotations[j].inverse() * (x - world.positions[j]));
                    }
                }
                local
            })
            .collect();
        let mut local: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); nj];
        let mut tags: Vec<Vec<usize>> = vec![Vec::new(); nj];
        for (fi, frame) in per_frame.into_iter().enumerate() {
            for (j, pts) in frame.into_iter().enumerate() {
                tags[j].extend(std::iter::repeat_n(fi, pts.len()));
                local[j].extend(pts);
            }
        }
        // Only where the body persists in the joint's frame: a cell of its
        // rest frame (two voxels wide) occupied in at least
        // `persistent_share` of the frames, by whichever voxels (see
        // `occupancy` below). A limb the model lacks, swinging past the
        // segment (a runner's forearm past the trunk), is nearest the
        // segment's capsules in some frames at ever other places, and would
        // stretch them across its sweep; the segment's own flesh is there
        // in every frame, even where a neighbour's capsule claims it. A
        // segment tracked too loosely to persist keeps all its voxels (the
        // filter would drop more than half of them).
        if let Some(occ) = &mut occupancy {
            for j in 0..nj {
                occ.add_beyond_reach(j, &local[j], &tags[j]);
                let kept: Vec<Vector3<f64>> = local[j]
                    .iter()
                    .filter(|x| occ.persists(j, x))
                    .copied()
                    .collect();
                if kept.len() >= local[j].len() / 2 {
                    local[j] = kept;
                }
            }
        }
        let mut members: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); nc];
        for (j, pts) in local.iter().enumerate() {
            let caps: Vec<usize> = (0..nc).filter(|&i| model.capsules[i].joint == j).collect();
            for x in pts {
                let mut best = (f64::INFINITY, caps[0]);
                for &i in &caps {
                    let c = &model.capsules[i];
                    let (a, b) = (Vector3::from(c.a), Vector3::from(c.b));
                    let ab = b - a;
                    let s = segment_parameter(x, &a, &ab, ab.norm_squared());
                    let sd = (x - (a + ab * s)).norm() - (c.ra + (c.rb - c.ra) * s);
                    if sd < best.0 {
                        best = (sd, i);
                    }
                }
                members[best.1].push(*x);
            }
        }
        for (i, pts) in members.iter().enumerate() {
            if pts.len() < 8 {
                continue;
            }
            let c = &mut model.capsules[i];
            let mut centroid = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
            let dir: Vector3<f64> = if on_bone && bones[i].norm() > 1e-9 {
                // The bone's line through the origin (the joint): the
                // centroid's offset from it is capped at one voxel.
                let u = bones[i].normalize();
                let foot = u * centroid.dot(&u);
                let off = centroid - foot;
                let n = off.norm();
                centroid = foot + if n > voxel { off * (voxel / n) } else { off };
                u
            } else {
                let mut cov = nalgebra::Matrix3::<f64>::zeros();
                for x in pts {
                    let d = x - centroid;
                    cov += d * d.transpose();
                }
                let eig = cov.symmetric_eigen();
                let k = eig.eigenvalues.imax();
                let mut dir: Vector3<f64> = eig.eigenvectors.column(k).into();
                // Keep the capsule's orientation (a toward b).
                if dir.dot(&(Vector3::from(c.b) - Vector3::from(c.a))) < 0.0 {
                    dir = -dir;
                }
                dir
            };
            let mut proj: Vec<f64> = pts.iter().map(|x| (x - centroid).dot(&dir)).collect();
            let lo = quantile(&mut proj, 0.02).unwrap();
            let hi = quantile(&mut proj, 0.98).unwrap();
            // Radii from the distances to the (provisional) full-extent axis.
            let (mut near, mut far): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
            let mid = 0.5 * (lo + hi);
            for x in pts {
                let d = x - centroid;
                let along = d.dot(&dir);
                let r = (d - dir * along).norm();
                if along < mid {
                    near.push(r);
                } else {
                    far.push(r);
                }
            }
            let (Some(q1), Some(q3)) = (quantile(&mut near, 0.5), quantile(&mut far, 0.5)) else {
                continue;
            };
            // Radii at least half a voxel, and no wider than twice the
            // larger median (a taper extrapolated from thin pieces).
            let (lo_r, hi_r) = (0.5 * voxel, (2.0 * q1.max(q3)).max(0.5 * voxel));
            let ra = (1.5 * q1 - 0.5 * q3).clamp(lo_r, hi_r);
            let rb = (1.5 * q3 - 0.5 * q1).clamp(lo_r, hi_r);
            // The caps reach a radius beyond the axis ends.
            let (mut s0, mut s1) = (lo + ra, hi - rb);
            if s1 - s0 < min_len {
                let m = 0.5 * (s0 + s1);
                s0 = m - 0.5 * min_len;
                s1 = m + 0.5 * min_len;
            }
            c.a = (centroid + dir * s0).into();
            c.b = (centroid + dir * s1).into();
            c.ra = ra;
            c.rb = rb;
        }
    }
    for (i, c) in model.capsules.iter().enumerate() {
        if leaf_capsule[i] {
            model.joints[c.joint].end_site = Some(c.b);
        }
    }
}

/// Which cells of each joint's rest frame the body fills in enough frames
/// ([`super::TrackParams::persistent_share`]): every voxel within a joint's reach
/// (its capsules' farthest surface point plus four voxels), carried into
/// the joint's rest frame, marks its cell for that frame.
pub(super) struct Occupancy {
    cell: f64,
    reach: Vec<f64>,
    /// Per joint: cell -> (last frame counted, frames occupied), within
    /// the joint's reach.
    cells: Vec<std::collections::HashMap<[i64; 3], (usize, usize)>>,
    /// The same beyond the reach, from the joint's own voxels of one round
    /// ([`Occupancy::add_beyond_reach`]).
    beyond: std::collections::HashMap<[i64; 3], (usize, usize)>,
    need: f64,
}

impl Occupancy {
    fn new(
        model: &BodyModel,
        data: &[Option<&FrameData>],
        poses: &[Pose],
        frames: &[usize],
        carriers: &[bool],
        cell: f64,
        share: f64,
    ) -> Occupancy {
        let nj = model.joint_count();
        let pad = 2.0 * cell;
        let reach: Vec<f64> = (0..nj)
            .map(|j| {
                model
                    .capsules
                    .iter()
                    .filter(|c| c.joint == j)
                    .map(|c| {
                        (Vector3::from(c.a).norm() + c.ra).max(Vector3::from(c.b).norm() + c.rb)
                    })
                    .fold(0.0, f64::max)
                    + pad
            })
            .collect();
        let mut cells = vec![std::collections::HashMap::new(); nj];
        let mut observed = 0usize;
        for (fi, &t) in frames.iter().enumerate() {
            let Some(d) = data[t] else { continue };
            observed += 1;
            let world = model.world(&poses[t]);
            for j in (0..nj).filter(|&j| carriers[j]) {
                let (p, r2) = (world.positions[j], reach[j] * reach[j]);
                let inv = world.rotations[j].inverse();
                for x in &d.points {
                    if (x - p).norm_squared() > r2 {
                        continue;
                    }
                    let e = cells[j]
                        .entry(Self::key(cell, &(inv * (x - p))))
                        .or_insert((usize::MAX, 0));
                    if e.0 != fi {
                        *e = (fi, e.1 + 1);
                    }
                }
            }
        }
        Occupancy {
            cell,
            reach,
            cells,
            beyond: std::collections::HashMap::new(),
            need: share * observed as f64,
        }
    }

    /// Counts joint `j`'s own voxels `local` (rest frame; `tags` their
    /// frames, ascending) beyond its reach, for [`Occupancy::persists`] on
    /// joint `j` (replacing the previous joint's).
    fn add_beyond_reach(&mut self, j: usize, local: &[Vector3<f64>], tags: &[usize]) {
        self.beyond.clear();
        for (x, &f) in local.iter().zip(tags) {
            if x.norm() > self.reach[j] {
                let e = self
                    .beyond
                    .entry(Self::key(self.cell, x))
                    .or_insert((usize::MAX, 0));
                if e.0 != f {
                    *e = (f, e.1 + 1);
                }
            }
        }
    }

    fn key(cell: f64, x: &Vector3<f64>) -> [i64; 3] {
        [
            (x.x / cell).floor() as i64,
            (x.y / cell).floor() as i64,
            (x.z / cell).floor() as i64,
        ]
    }

    /// Whether rest-frame point `x` of joint `j` lies where the body
    /// persists (beyond the joint's reach, where its own voxels do:
    /// [`Occupancy::add_beyond_reach`] on `j` first).
    fn persists(&self, j: usize, x: &Vector3<f64>) -> bool {
        let cells = if x.norm() > self.reach[j] {
            &self.beyond
        } else {
            &self.cells[j]
        };
        cells
            .get(&Self::key(self.cell, x))
            .is_some_and(|&(_, n)| n as f64 >= self.need)
    }
}

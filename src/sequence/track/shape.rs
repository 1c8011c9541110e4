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
///
/// A leaf's End Site is the far end of the capsule it ended at before.
/// (Measured, December 25, 2026: the far end of whichever of its capsules
/// reaches farthest from its joint instead, so that a foot at right
/// angles to the lower shin of one leaf link gets its End Site at the
/// toe, not the ankle: on `cmu_05_15_dance` from a third of the file the
/// left foot's error went from 2.7 along and 5.8 across its bone to -0.7
/// and 1.5 voxels, but over the real-motion report's four default phases
/// end effectors 2.02 -> 2.03, feet 1.75 -> 1.72, hands 2.86 -> 2.92, the
/// joint count exact in 35 runs of 200 instead of 37. Not landed.)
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
    cells: Vec<CellCounts>,
    /// The same beyond the reach, from the joint's own voxels of one round
    /// ([`Occupancy::add_beyond_reach`]).
    beyond: std::collections::HashMap<[i64; 3], (usize, usize)>,
    need: f64,
}

/// Per cell of a joint's rest frame within its reach: the last frame
/// counted and the frames occupied. A dense cube of cells when it is small
/// enough (every lookup an index), else a map.
enum CellCounts {
    Dense {
        /// Cells from the joint to the cube's face: keys in `[-half, half)`.
        half: i64,
        counts: Vec<(u32, u32)>,
    },
    Sparse(std::collections::HashMap<[i64; 3], (usize, usize)>),
}

/// A joint's dense cube holds at most this many cells (8 bytes each).
const MAX_DENSE_CELLS: usize = 1 << 21;

impl CellCounts {
    fn new(reach: f64, cell: f64) -> CellCounts {
        let half = (reach / cell).ceil() as i64 + 1;
        let side = (2 * half) as usize;
        if half > 0 && side.checked_pow(3).is_some_and(|n| n <= MAX_DENSE_CELLS) {
            CellCounts::Dense {
                half,
                counts: vec![(u32::MAX, 0); side * side * side],
            }
        } else {
            CellCounts::Sparse(std::collections::HashMap::new())
        }
    }

    fn index(half: i64, k: &[i64; 3]) -> Option<usize> {
        let side = 2 * half;
        let mut i = 0i64;
        for &c in k {
            let c = c + half;
            if !(0..side).contains(&c) {
                return None;
            }
            i = i * side + c;
        }
        Some(i as usize)
    }

    /// Counts cell `k` for frame `f` (once per frame).
    fn mark(&mut self, k: [i64; 3], f: usize) {
        match self {
            CellCounts::Dense { half, counts } => {
                if let Some(i) = Self::index(*half, &k) {
                    let e = &mut counts[i];
                    if e.0 != f as u32 {
                        *e = (f as u32, e.1 + 1);
                    }
                } else {
                    debug_assert!(false, "a cell within reach lies in the cube");
                }
            }
            CellCounts::Sparse(map) => {
                let e = map.entry(k).or_insert((usize::MAX, 0));
                if e.0 != f {
                    *e = (f, e.1 + 1);
                }
            }
        }
    }

    /// Frames that occupied cell `k`.
    fn frames(&self, k: &[i64; 3]) -> usize {
        match self {
            CellCounts::Dense { half, counts } => {
                Self::index(*half, k).map_or(0, |i| counts[i].1 as usize)
            }
            CellCounts::Sparse(map) => map.get(k).map_or(0, |e| e.1),
        }
    }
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
        let worlds: Vec<_> = frames
            .iter()
            .map(|&t| data[t].map(|d| (d, model.world(&poses[t]))))
            .collect();
        let observed = worlds.iter().flatten().count();
        // Joints in parallel, each over the frames in order.
        let cells: Vec<CellCounts> = (0..nj)
            .into_par_iter()
            .map(|j| {
                let mut counts = CellCounts::new(if carriers[j] { reach[j] } else { 0.0 }, cell);
                if !carriers[j] {
                    return counts;
                }
                for (fi, w) in worlds.iter().enumerate() {
                    let Some((d, world)) = w else { continue };
                    let (p, r2) = (world.positions[j], reach[j] * reach[j]);
                    let inv = world.rotations[j].inverse();
                    for x in &d.points {
                        if (x - p).norm_squared() > r2 {
                            continue;
                        }
                        counts.mark(Self::key(cell, &(inv * (x - p))), fi);
                    }
                }
                counts
            })
            .collect();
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
        let k = Self::key(self.cell, x);
        let n = if x.norm() > self.reach[j] {
            self.beyond.get(&k).map_or(0, |e| e.1)
        } else {
            self.cells[j].frames(&k)
        };
        n as f64 >= self.need
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dense cube and the map count the same frames per cell: each
    /// frame once, however many of its voxels fall in the cell.
    #[test]
    fn dense_and_sparse_cell_counts_agree() {
        let (reach, cell) = (130.0, 40.0);
        let mut dense = CellCounts::new(reach, cell);
        assert!(matches!(dense, CellCounts::Dense { .. }));
        let mut sparse = CellCounts::Sparse(std::collections::HashMap::new());
        let key = |x: Vector3<f64>| Occupancy::key(cell, &x);
        // Points within the reach, frame by frame (ascending, as counted).
        let mut marks = Vec::new();
        for f in 0..5usize {
            for k in 0..40 {
                let t = (k * 7 + f * 3) as f64;
                let x = Vector3::new(
                    reach * (t * 0.37).sin(),
                    reach * (t * 0.11).cos(),
                    0.3 * reach * (t * 0.5).sin(),
                ) * 0.57;
                assert!(x.norm() <= reach);
                marks.push((key(x), f));
            }
        }
        for (k, f) in &marks {
            dense.mark(*k, *f);
            sparse.mark(*k, *f);
        }
        for (k, _) in &marks {
            assert_eq!(dense.frames(k), sparse.frames(k), "cell {k:?}");
            assert!((1..=5).contains(&dense.frames(k)));
        }
        // A cell no voxel fell in, and one outside the cube, count none.
        assert_eq!(dense.frames(&[3, -3, 3]), sparse.frames(&[3, -3, 3]));
        assert_eq!(dense.frames(&[1000, 0, 0]), 0);
        // A cube too large for memory falls back on the map.
        assert!(matches!(CellCounts::new(1e6, 1.0), CellCounts::Sparse(_)));
    }
}

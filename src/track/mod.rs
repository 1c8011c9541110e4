//! Model-based tracking (pass 4): the model acquired by passes 1–3 is given
//! a shape and fitted to every frame.
//!
//! The paper stops at the per-frame model, which a limb touching the body
//! breaks. Once the sequence has shown each limb apart for a while, the
//! tree, the link lengths and their thicknesses are known; from then on
//! each frame is a fitting problem with few unknowns.
//!
//! 1. **Shapes** ([`measure_shapes`]): every link becomes a tapered capsule
//!    whose radii are robust statistics of the distances of its voxels from
//!    its axis in the frames of an initial motion (pass 3), and whose leaf
//!    ends reach as far as its voxels do.
//! 2. **Track** ([`track_poses`]): from the anchor frame (the model's
//!    reference) forward and backward, every frame is fitted by
//!    [`fit::fit_pose`] from several starts (the previous pose, the
//!    constant-velocity prediction, and the frame's own pass-3 pose, which
//!    re-seeds a lost limb), keeping the lowest robust cost.
//! 3. **Limbs the voxels need** ([`limbs`]), after that first track: a
//!    limb whose capsules explain almost none of their own surface alone (a
//!    copy of another, a ghost) is removed; pieces of voxels that a copy of
//!    the model with its capsules held on their bones
//!    ([`measure_bone_shapes`]) leaves unexplained, at one place of one
//!    joint in most frames, grow a new limb (an arm that pass 2 saw apart
//!    too rarely, a held object). A limb segment that pass 2 drew as a
//!    link of the trunk (a thigh from the pelvis to the knee, its hip
//!    missed) gets its own joint where its voxels leave the trunk
//!    ([`limbs::split_trunk_links`]); optionally, links of one joint that
//!    end at one place (a trunk drawn from the pelvis to each shoulder and
//!    the neck) share a new joint there, the chest
//!    ([`limbs::join_shared_branch_points`]); and the sequence is
//!    re-tracked so that they swing.
//! 4. **Joints where the body bends** ([`merge_still_joints`]): a joint
//!    whose links never swing against its parent by more than a threshold
//!    over the tracked sequence is merged into the parent (off by default);
//!    every joint of a limb segment moves to its functional centre, where
//!    the segment's own axis lines meet in its parent's frame over the
//!    first track ([`centres`]); the shapes are re-measured and the
//!    sequence re-tracked. Optionally
//!    ([`TrackParams::split_bends`]) a leaf link that bends gets the joint
//!    the model missed, and the sequence is tracked once more.
//! 5. **Limbs seen only now** ([`TrackParams::regrow_limbs`]): the
//!    unexplained pieces are looked for once more on the last track (a
//!    forearm folded on an arm that step 3 grew), and the sequence is
//!    re-tracked if a limb grew.
//! 6. **Refine** ([`refine_on_persistent_shapes`]): with the tree final,
//!    the shapes are measured once more only where the body persists in
//!    the joints' frames, every frame's pose is refitted on them from
//!    itself, and each leaf ends where its own voxels do in most frames,
//!    not where another limb's sweep past its tip reached.

pub mod body;
pub mod centres;
pub mod fit;
pub mod limbs;
pub mod live;

use crate::motion::{FrameQuality, Motion, MotionJoint};
use crate::progress::Progress;
use crate::volume::PointVolume;
use body::{segment_parameter, BodyModel, Pose};
use fit::{data_cost, fit_pose, FitParams, FrameData};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the tracking pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackParams {
    /// The per-frame fit.
    pub fit: FitParams,
    /// A joint whose links swing less than this (degrees, 90th percentile
    /// over the sequence, from their mean direction in the parent's frame)
    /// is merged into its parent; default 0 (off: on the real-motion
    /// report 10 degrees merged little and cost accuracy).
    pub merge_below_deg: f64,
    /// Frames used to measure shapes at most (evenly spaced); default 60.
    pub shape_frames: usize,
    /// Capsules along every link (each fitted on its own); default 2.
    pub pieces_per_link: usize,
    /// Track twice: a first track poses every frame to re-measure the
    /// shapes on (the pass-3 poses measure them first); default on. Off
    /// halves the pass's cost; on the real-motion report it raised the
    /// mean leaf error from 3.99 to 4.29 voxels.
    pub refine_shapes: bool,
    /// A limb (leaf chain) whose capsules uniquely explain less than this
    /// share of their own surface in the median frame of the first track
    /// is removed ([`limbs`]); default 0.15, 0 keeps every limb. Needs
    /// `refine_shapes`.
    #[serde(default = "default_min_limb_share")]
    pub min_limb_share: f64,
    /// After the first track, add the limbs the model lacks: pieces of
    /// voxels no capsule explains, seen at one place of the body in most
    /// frames ([`limbs::grow_missing_limbs`]); default on. Needs
    /// `refine_shapes`.
    #[serde(default = "default_true")]
    pub grow_limbs: bool,
    /// After the last track, split every leaf link that bends (a missed
    /// elbow or ankle, [`limbs::split_bent_links`]) and track once more;
    /// default off: on the real-motion report it moved the key joints from
    /// 4.00 to 3.72 voxels and the leaves from 2.48 to 2.46, but also
    /// split links that do not bend (joint count within one of the truth in
    /// 18 clips of 50 instead of 21), at the cost of a third track.
    #[serde(default)]
    pub split_bends: bool,
    /// The same for limbs of a single link only (an arm grown from the
    /// chest, shoulder to hand, lacks its elbow); default on.
    #[serde(default = "default_true")]
    pub split_lone_limbs: bool,
    /// Before the last track, move every joint of an elongated segment to
    /// its functional centre: the point its segment's axis lines meet in
    /// the parent's frame over the first track
    /// ([`centres::move_to_functional_centres`]); default on. Needs
    /// `refine_shapes`.
    #[serde(default = "default_true")]
    pub functional_centres: bool,
    /// After the first track, give a branching point that several links
    /// of one joint end at (a trunk drawn from the pelvis to each
    /// shoulder and the neck) a joint of its own, the chest
    /// ([`limbs::join_shared_branch_points`]: within 2 voxels, at least 4
    /// voxels from their joint), and re-track; default off. On the
    /// real-motion report it made the joint count exact in 13 clips of 50
    /// instead of 10 (all five `02_01` clips gained their spine joint) and
    /// the worst clip's leaf error 6.08 voxels instead of 6.60, but the
    /// mean leaf error rose from 2.36 to 2.53; the humanoid naming then
    /// fails on one more file of ten and the held stick's tip leaves the
    /// 1-voxel bar in its worst frame (1.16 voxels).
    #[serde(default)]
    pub join_branch_points: bool,
    /// After the last track, look once more for missing limbs
    /// ([`limbs::grow_missing_limbs`] on the tracked model: a forearm
    /// folded on an arm that the first track lacked) and re-track if any
    /// grew; default on. Needs `grow_limbs`. On the real-motion report it
    /// grew a limb in 2 clips of 50 (worst leaf error 6.60 -> 6.05 voxels,
    /// 5.92 -> 3.14 in the other), mean leaf error 2.52 -> 2.43.
    #[serde(default = "default_true")]
    pub regrow_limbs: bool,
    /// Shapes are measured only from the voxels where the body persists in
    /// their joint's frame: cells two voxels wide that the voxels (any
    /// joint's) fill in at least this share of the frames
    /// ([`measure_shapes_with`]), so that a limb the model lacks, swinging
    /// past a segment (a runner's forearm past the trunk), does not stretch
    /// the segment's capsules across its sweep; a segment that would lose
    /// more than half its voxels keeps them all. Default 0 (off): on the
    /// real-motion report 0.5 gives a mean leaf error of 1.92 voxels
    /// instead of 2.43 (worst clip 5.79 instead of 6.05), key joints 3.26
    /// instead of 3.52 and the joint count within one of the truth in 28
    /// clips of 50 instead of 27, but the humanoid naming fails on 4 files
    /// of 10 instead of 2 and two held-arm and saved-model tests leave
    /// their bars.
    #[serde(default)]
    pub persistent_share: f64,
    /// The last step ([`refine_on_persistent_shapes`]): once the model's
    /// tree is final, the shapes are measured again only on the voxels
    /// where the body persists in this share of the frames, every frame's
    /// pose is refined on them from its own, and the leaves take their
    /// End Sites; 0 skips it. No limb is added or removed. Default 0.5: on
    /// the real-motion report the mean leaf error falls from 2.43 to 2.15
    /// voxels (worst clip 6.05 to 5.67), every clip's tree unchanged (the
    /// End Sites alone, without refining the poses: 2.23).
    #[serde(default = "default_refine_persistent_share")]
    pub refine_persistent_share: f64,
}

fn default_true() -> bool {
    true
}

fn default_min_limb_share() -> f64 {
    0.15
}

fn default_refine_persistent_share() -> f64 {
    0.5
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            fit: FitParams::default(),
            merge_below_deg: 0.0,
            shape_frames: 60,
            pieces_per_link: 2,
            refine_shapes: true,
            min_limb_share: default_min_limb_share(),
            grow_limbs: true,
            split_bends: false,
            split_lone_limbs: true,
            functional_centres: true,
            join_branch_points: false,
            regrow_limbs: true,
            persistent_share: 0.0,
            refine_persistent_share: default_refine_persistent_share(),
        }
    }
}

impl TrackParams {
    /// Checks every parameter; the message names the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        self.fit.validate()?;
        if !(self.merge_below_deg.is_finite() && (0.0..180.0).contains(&self.merge_below_deg)) {
            return Err(format!(
                "merge_below_deg must be in [0, 180), got {}",
                crate::text::num(self.merge_below_deg)
            ));
        }
        if !(1..=8).contains(&self.pieces_per_link) {
            return Err(format!(
                "pieces_per_link must be in 1..=8, got {}",
                self.pieces_per_link
            ));
        }
        if !(self.min_limb_share.is_finite() && (0.0..=1.0).contains(&self.min_limb_share)) {
            return Err(format!(
                "min_limb_share must be in [0, 1], got {}",
                crate::text::num(self.min_limb_share)
            ));
        }
        if !(self.persistent_share.is_finite() && (0.0..1.0).contains(&self.persistent_share)) {
            return Err(format!(
                "persistent_share must be in [0, 1), got {}",
                crate::text::num(self.persistent_share)
            ));
        }
        if !(self.refine_persistent_share.is_finite()
            && (0.0..1.0).contains(&self.refine_persistent_share))
        {
            return Err(format!(
                "refine_persistent_share must be in [0, 1), got {}",
                crate::text::num(self.refine_persistent_share)
            ));
        }
        if self.shape_frames == 0 {
            return Err("shape_frames must be at least 1".into());
        }
        Ok(())
    }
}

/// Per-frame outcome of the tracker.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FrameFit {
    /// Mean robust data cost per surface voxel (voxels²).
    pub cost: f64,
    /// Share of surface voxels within one voxel of the model's surface.
    pub coverage: f64,
    /// The kept fit started from the frame's own per-frame (pass-3) pose
    /// rather than from the previous frames: the tracker re-seeded.
    pub restarted: bool,
    /// The frame had no voxels: its pose is the prediction.
    pub no_data: bool,
}

/// The surface voxels (an empty 6-neighbour) of `volume`, their centres
/// mapped by `map` (e.g. to a Y-up world).
pub fn surface_data(volume: &PointVolume, map: impl Fn([f64; 3]) -> [f64; 3]) -> FrameData {
    const N6: [[i32; 3]; 6] = [
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, 0, 1],
        [0, 0, -1],
    ];
    let points = volume
        .voxels()
        .iter()
        .filter(|v| {
            N6.iter().any(|d| {
                volume
                    .find([v[0] + d[0], v[1] + d[1], v[2] + d[2]])
                    .is_none()
            })
        })
        .map(|&v| Vector3::from(map(volume.centre_of(v))))
        .collect();
    FrameData::new(
        points,
        volume.voxel_size(),
        volume
            .viewpoints()
            .iter()
            .map(|&c| Vector3::from(map(c)))
            .collect(),
    )
}

/// Evenly spaced frame indices, at most `n`, among those `ok`.
fn spaced(ok: &[bool], n: usize) -> Vec<usize> {
    let idx: Vec<usize> = (0..ok.len()).filter(|&t| ok[t]).collect();
    if idx.len() <= n {
        return idx;
    }
    (0..n).map(|i| idx[i * idx.len() / n]).collect()
}

/// The `q` quantile of `v` (the element of rank `round((n - 1) q)`), in
/// O(n): `v` is reordered, not sorted.
fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    Some(*v.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1)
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
/// they leave unexplained show that limb ([`limbs::grow_missing_limbs`]);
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
/// `persistent_share` of the frames ([`TrackParams::persistent_share`]; 0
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
/// ([`TrackParams::persistent_share`]): every voxel within a joint's reach
/// (its capsules' farthest surface point plus four voxels), carried into
/// the joint's rest frame, marks its cell for that frame.
struct Occupancy {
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

/// Tracks `model` through every frame from `anchor` forward and backward.
///
/// `data[t]` is `None` for a frame without voxels (its pose is predicted);
/// `seeds[t]` is the frame's own independent pose estimate (pass 3), if
/// trusted. Returns one pose and one fit record per frame.
pub fn track_poses(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    seeds: &[Option<Pose>],
    anchor: usize,
    params: &FitParams,
) -> (Vec<Pose>, Vec<FrameFit>) {
    track_poses_observed(model, data, seeds, anchor, params, &Progress::none())
}

/// [`track_poses`], reporting each fitted frame to `progress` (stage
/// "track", `total` the frame count); once cancelled, the remaining
/// frames keep their starting pose unfitted.
pub fn track_poses_observed(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    seeds: &[Option<Pose>],
    anchor: usize,
    params: &FitParams,
    progress: &Progress,
) -> (Vec<Pose>, Vec<FrameFit>) {
    let nt = data.len();
    progress.begin("track", nt);
    let chains = model.chains();
    let mut poses: Vec<Option<Pose>> = vec![None; nt];
    let mut fits = vec![FrameFit::default(); nt];
    let start = seeds[anchor]
        .clone()
        .or_else(|| seeds.iter().flatten().next().cloned())
        .unwrap_or_else(|| Pose::rest(model.joint_count(), Vector3::zeros()));
    let centroid =
        |d: &FrameData| d.points.iter().sum::<Vector3<f64>>() / d.points.len().max(1) as f64;
    // Fits frame `t` from its predecessors in the sweep: `prev` (pose,
    // frame, fit) and the pose before it.
    let visit = |t: usize,
                 prev: Option<(&Pose, usize, &FrameFit)>,
                 prev2: Option<&Pose>|
     -> (Pose, FrameFit) {
        // Constant velocity only from two good fits: a lost fit must not
        // run away.
        let prediction = match (prev, prev2) {
            (Some((a, _, f)), Some(b)) if !f.no_data && f.coverage >= 0.5 => {
                Some(Pose::extrapolate(a, b))
            }
            (Some((a, _, _)), _) => Some(a.clone()),
            _ => None,
        };
        progress.tick("track", nt);
        let Some(d) = data[t].filter(|_| !progress.cancelled()) else {
            let fit = FrameFit {
                no_data: true,
                ..FrameFit::default()
            };
            let pose = prediction
                .or_else(|| seeds[t].clone())
                .unwrap_or_else(|| start.clone());
            return (pose, fit);
        };
        let mut starts: Vec<(Pose, bool)> = Vec::with_capacity(4);
        if let Some(p) = &prediction {
            starts.push((p.clone(), false));
        }
        if let Some((p, u, _)) = prev {
            if prev2.is_some() {
                starts.push((p.clone(), false));
            }
            // The previous pose moved with the voxels' centroid: recovers
            // a fit that slid off the body.
            if let Some(du) = data[u] {
                let mut q = p.clone();
                q.root += centroid(d) - centroid(du);
                starts.push((q, false));
            }
        }
        match &seeds[t] {
            Some(s) => starts.push((s.clone(), true)),
            None if starts.is_empty() => starts.push((start.clone(), true)),
            None => {}
        }
        // Fit the two starts that already explain the voxels best (on two
        // threads when there are two cores).
        let mut ranked: Vec<(f64, Pose, bool)> = starts
            .into_par_iter()
            .map(|(s, r)| (pose_cost(model, &s, d, params), s, r))
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        ranked.truncate(2);
        let fit_from = |s: &Pose| fit_pose(model, &chains, d, s, prediction.as_ref(), params);
        let results: Vec<(fit::FitResult, bool)> = match ranked.as_slice() {
            [(_, a, ra), (_, b, rb)] => {
                let (x, y) = rayon::join(|| fit_from(a), || fit_from(b));
                vec![(x, *ra), (y, *rb)]
            }
            _ => ranked.iter().map(|(_, s, r)| (fit_from(s), *r)).collect(),
        };
        let mut best: Option<(fit::FitResult, bool)> = None;
        for (r, reseed) in results {
            if best.as_ref().is_none_or(|(b, _)| r.cost < b.cost) {
                best = Some((r, reseed));
            }
        }
        let (r, reseed) = best.expect("at least one start");
        let fit = FrameFit {
            cost: r.cost,
            coverage: r.coverage,
            restarted: reseed && prev.is_some(),
            no_data: false,
        };
        (r.pose, fit)
    };
    // One sweep over `order`, each frame from the ones before it (the
    // anchor's result first).
    let sweep = |order: Vec<usize>, first: &(Pose, FrameFit)| -> Vec<(Pose, FrameFit)> {
        let mut out: Vec<(Pose, FrameFit)> = Vec::with_capacity(order.len());
        for (i, &t) in order.iter().enumerate() {
            let (p1, f1, u1) = if i == 0 {
                (&first.0, &first.1, anchor)
            } else {
                (&out[i - 1].0, &out[i - 1].1, order[i - 1])
            };
            let p2 = match i {
                0 => None,
                1 => Some(&first.0),
                _ => Some(&out[i - 2].0),
            };
            let r = visit(t, Some((p1, u1, f1)), p2);
            out.push(r);
        }
        out
    };
    let first = visit(anchor, None, None);
    let forward: Vec<usize> = (anchor + 1..nt).collect();
    let backward: Vec<usize> = (0..anchor).rev().collect();
    let (ahead, behind) = rayon::join(
        || sweep(forward.clone(), &first),
        || sweep(backward.clone(), &first),
    );
    for (t, r) in forward
        .into_iter()
        .zip(ahead)
        .chain(backward.into_iter().zip(behind))
    {
        fits[t] = r.1;
        poses[t] = Some(r.0);
    }
    fits[anchor] = first.1;
    poses[anchor] = Some(first.0);
    (
        poses
            .into_iter()
            .map(|p| p.expect("every frame visited"))
            .collect(),
        fits,
    )
}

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

/// The tracked motion of a sequence with its model.
#[derive(Debug, Clone)]
pub struct Tracked {
    /// The body model, after joint merging and shape refinement.
    pub model: BodyModel,
    /// The motion (unfiltered) over the model's skeleton.
    pub motion: Motion,
    /// Per-frame fit records.
    pub fits: Vec<FrameFit>,
}

fn motion_of(model: &BodyModel, poses: &[Pose], fps: f64, quality: Vec<FrameQuality>) -> Motion {
    Motion {
        joints: model.joints.clone(),
        fps,
        root_positions: poses.iter().map(|p| p.root.into()).collect(),
        rotations: poses.iter().map(|p| p.local.clone()).collect(),
        quality,
    }
}

/// Acquires a shaped model from an initial motion (pass 3) and tracks it
/// through `data` (pass 4). `anchor` is the frame to start from (the
/// reference frame of the common model); `trusted[t]` marks the frames
/// whose initial pose may re-seed the tracker (every track seen).
pub fn acquire_and_track(
    initial: &Motion,
    data: &[Option<&FrameData>],
    trusted: &[bool],
    anchor: usize,
    params: &TrackParams,
) -> Tracked {
    acquire_and_track_observed(initial, data, trusted, anchor, params, &Progress::none())
}

/// [`acquire_and_track`], reporting every tracking sweep to `progress`
/// (see [`track_poses_observed`]); a cancelled result is to be discarded.
pub fn acquire_and_track_observed(
    initial: &Motion,
    data: &[Option<&FrameData>],
    trusted: &[bool],
    anchor: usize,
    params: &TrackParams,
    progress: &Progress,
) -> Tracked {
    let nt = data.len();
    let voxel = data
        .iter()
        .flatten()
        .map(|d| d.voxel_size)
        .next()
        .unwrap_or(20.0);
    let persist = params.persistent_share;
    let rays = params.fit.ray_tolerance_voxels;
    let shapes = |m: &mut BodyModel, poses: &[Pose], frames: &[usize]| {
        measure_shapes_with(m, data, poses, frames, false, persist, rays)
    };
    let bone_shapes = |m: &mut BodyModel, poses: &[Pose], frames: &[usize]| {
        measure_shapes_with(m, data, poses, frames, true, persist, rays)
    };
    let mut model =
        BodyModel::with_link_pieces(initial.joints.clone(), 2.0 * voxel, params.pieces_per_link);
    // Every frame's pass-3 pose is a candidate start (the cost decides);
    // the trusted frames (every track seen) measure the shapes.
    let seeds: Vec<Option<Pose>> = (0..nt)
        .map(|t| data[t].is_some().then(|| BodyModel::pose_of(initial, t)))
        .collect();
    let ok: Vec<bool> = (0..nt).map(|t| trusted[t] && data[t].is_some()).collect();
    let initial_poses: Vec<Pose> = (0..nt).map(|t| BodyModel::pose_of(initial, t)).collect();
    shapes(
        &mut model,
        &initial_poses,
        &spaced(&ok, params.shape_frames),
    );
    let anchor = if data[anchor].is_some() {
        anchor
    } else {
        (0..nt).find(|&t| data[t].is_some()).unwrap_or(0)
    };
    let mut seeds = seeds;
    if params.refine_shapes || params.merge_below_deg > 0.0 {
        let (mut poses, _) =
            track_poses_observed(&model, data, &seeds, anchor, &params.fit, progress);
        // Limbs the voxels do not need (copies, ghosts) go first.
        if params.min_limb_share > 0.0 {
            let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
            let sample = spaced(&all, params.shape_frames);
            limbs::drop_unneeded_limbs(
                &mut model,
                &mut poses,
                &mut seeds,
                data,
                &sample,
                params.min_limb_share,
            );
        }
        if params.grow_limbs {
            let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
            let sample = spaced(&all, params.shape_frames);
            let mut probe = model.clone();
            bone_shapes(&mut probe, &poses, &sample);
            limbs::grow_missing_limbs(
                &probe,
                &mut model,
                &mut poses,
                &mut seeds,
                data,
                &sample,
                &limbs::GrowParams::default(),
            );
        }
        // Limb segments carried rigidly on a trunk get their own joint,
        // and the sequence is re-tracked so that they swing.
        {
            let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
            let sample = spaced(&all, params.shape_frames);
            let mut split = limbs::split_trunk_links(
                &mut model,
                &mut poses,
                &mut seeds,
                data,
                &sample,
                centres::CentreParams::default().min_elongation,
            );
            if params.join_branch_points {
                let voxel = sample
                    .iter()
                    .find_map(|&t| data[t].map(|d| d.voxel_size))
                    .unwrap_or(1.0);
                split += limbs::join_shared_branch_points(
                    &mut model, &mut poses, &mut seeds, voxel, 2.0, 4.0,
                );
            }
            if split > 0 {
                shapes(&mut model, &poses, &sample);
                (poses, _) =
                    track_poses_observed(&model, data, &seeds, anchor, &params.fit, progress);
            }
        }
        // Joints the body never bends at go; shapes are re-measured on the
        // tracked frames and the sequence re-tracked.
        let before = model.joints.clone();
        merge_still_joints(&mut model, &mut poses, params.merge_below_deg);
        if model.joint_count() != before.len() {
            // Re-seed from the merged initial poses too.
            let mut init: Vec<Pose> = seeds.iter().flatten().cloned().collect();
            merge_like(&before, &model, &mut init);
            let mut init = init.into_iter();
            for s in seeds.iter_mut().flatten() {
                *s = init.next().expect("one merged pose per seed");
            }
        }
        let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
        let sample = spaced(&all, params.shape_frames);
        shapes(&mut model, &poses, &sample);
        if params.functional_centres
            && centres::move_to_functional_centres(
                &mut model,
                &poses,
                data,
                &sample,
                &centres::CentreParams::default(),
            ) > 0
        {
            shapes(&mut model, &poses, &sample);
        }
    }
    let (mut poses, mut fits) =
        track_poses_observed(&model, data, &seeds, anchor, &params.fit, progress);
    if params.split_bends || params.split_lone_limbs {
        // Links that bend get the joint the model missed; re-track.
        let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
        let sample = spaced(&all, params.shape_frames);
        if limbs::split_bent_links(
            &mut model,
            &mut poses,
            &mut seeds,
            data,
            &sample,
            !params.split_bends,
        ) > 0
        {
            shapes(&mut model, &poses, &sample);
            (poses, fits) =
                track_poses_observed(&model, data, &seeds, anchor, &params.fit, progress);
        }
    }
    if params.grow_limbs && params.regrow_limbs {
        // Limbs the first round could not see: pieces that attach to a
        // limb grown or tracked only now (a forearm folded on an arm that
        // the first track lacked); re-track.
        let all: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
        let sample = spaced(&all, params.shape_frames);
        let mut probe = model.clone();
        bone_shapes(&mut probe, &poses, &sample);
        if limbs::grow_missing_limbs(
            &probe,
            &mut model,
            &mut poses,
            &mut seeds,
            data,
            &sample,
            &limbs::GrowParams::default(),
        ) > 0
        {
            shapes(&mut model, &poses, &sample);
            (poses, fits) =
                track_poses_observed(&model, data, &seeds, anchor, &params.fit, progress);
        }
    }
    refine_on_persistent_shapes(&mut model, data, &mut poses, &mut fits, params, progress);
    rebase(&mut model, &mut poses, anchor);
    // Grown limbs were appended: the BVH's joint order from here on.
    let order = model.into_depth_first();
    for p in poses.iter_mut() {
        *p = p.reordered(&order);
    }
    let missing = unsupported_tracks(&model, data, &poses, 0.25);
    let quality = (0..nt)
        .map(|t| FrameQuality {
            unsolved: fits[t].no_data,
            missing_tracks: missing[t].clone(),
            ..FrameQuality::default()
        })
        .collect();
    let motion = motion_of(&model, &poses, initial.fps, quality);
    Tracked {
        model,
        motion,
        fits,
    }
}

/// The last step of acquisition: shapes are measured once more, only on
/// the voxels where the body persists
/// ([`TrackParams::refine_persistent_share`] of the sampled frames, see
/// [`measure_shapes_with`]), so that a limb's sweep past a segment (a
/// hand past a foot, a forearm past the head) neither widens the
/// segment's capsules nor stretches a leaf beyond its tip. Every frame's
/// pose is then fitted again on them from its own tracked pose, the
/// temporal prior pulling towards it, so no limb can jump to another's
/// voxels (`fits` get the new cost and coverage), and the leaves take the
/// new End Sites. The model keeps its full capsules (what naming tells the
/// head from the arms by, and what `--model-out` saves). Does nothing at
/// share 0.
pub fn refine_on_persistent_shapes(
    model: &mut BodyModel,
    data: &[Option<&FrameData>],
    poses: &mut [Pose],
    fits: &mut [FrameFit],
    params: &TrackParams,
    progress: &Progress,
) {
    let share = params.refine_persistent_share;
    let nt = data.len();
    if share <= 0.0 || progress.cancelled() {
        return;
    }
    let all: Vec<bool> = data.iter().map(Option::is_some).collect();
    let sample = spaced(&all, params.shape_frames);
    let mut shaped = model.clone();
    measure_shapes_with(
        &mut shaped,
        data,
        poses,
        &sample,
        false,
        share,
        params.fit.ray_tolerance_voxels,
    );
    let chains = shaped.chains();
    // One more sweep of the "track" stage (the C ABI's progress contract).
    progress.begin("track", nt);
    let refined: Vec<Option<fit::FitResult>> = (0..nt)
        .into_par_iter()
        .map(|t| {
            let d = data[t].filter(|_| !progress.cancelled())?;
            let r = fit_pose(&shaped, &chains, d, &poses[t], Some(&poses[t]), &params.fit);
            progress.tick("track", nt);
            Some(r)
        })
        .collect();
    progress.end("track", nt);
    for (t, r) in refined.into_iter().enumerate() {
        if let Some(r) = r {
            poses[t] = r.pose;
            fits[t].cost = r.cost;
            fits[t].coverage = r.coverage;
        }
    }
    for (j, s) in model.joints.iter_mut().zip(&shaped.joints) {
        if j.end_site.is_some() {
            j.end_site = s.end_site;
        }
    }
}

/// The body-model file: an acquired model to track other takes of the
/// same subject with (`voxkin solve --model-out`, `--model`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// Always `"voxkin body model"`.
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Voxel size (mm) of the take the model was acquired from.
    pub voxel_size_mm: f64,
    /// The model (Y-up world, mm; its rest pose is the acquisition take's
    /// reference posture).
    pub model: BodyModel,
}

/// Format name in [`ModelFile::format`].
pub const MODEL_FORMAT: &str = "voxkin body model";

impl ModelFile {
    /// Wraps a model.
    pub fn new(model: BodyModel, voxel_size_mm: f64) -> ModelFile {
        ModelFile {
            format: MODEL_FORMAT.into(),
            version: 1,
            voxel_size_mm,
            model,
        }
    }

    /// Parses and validates a model file's text; the message names what
    /// is wrong.
    pub fn parse(text: &str) -> Result<ModelFile, String> {
        let mut f: ModelFile =
            serde_json::from_str(text).map_err(|e| format!("not a voxkin body model: {e}"))?;
        if f.format != MODEL_FORMAT {
            return Err(format!(
                "format is '{}', expected '{MODEL_FORMAT}'",
                f.format
            ));
        }
        if f.version != 1 {
            return Err(format!("version {} is not supported (1 is)", f.version));
        }
        if !(f.voxel_size_mm.is_finite() && f.voxel_size_mm > 0.0) {
            return Err(format!(
                "voxel_size_mm must be finite and > 0, got {}",
                crate::text::num(f.voxel_size_mm)
            ));
        }
        f.model.validate()?;
        // Older files list grown limbs last; joints in the BVH's order.
        f.model.into_depth_first();
        Ok(f)
    }
}

/// Fits `model` to one frame with no previous pose: from its rest posture
/// placed on the voxels' centroid and turned about the up (Y) axis in
/// steps of 45 degrees, the fit of lowest cost, fitted again from its
/// result while that lowers the cost (up to three times; the first fit
/// starts far from the pose and stops at its iteration limit).
pub fn acquire_pose(
    model: &BodyModel,
    chains: &[Vec<usize>],
    d: &FrameData,
    params: &FitParams,
) -> fit::FitResult {
    let centroid = d.points.iter().sum::<Vector3<f64>>() / d.points.len().max(1) as f64;
    let rest = Pose::rest(model.joint_count(), Vector3::zeros());
    let w = model.world(&rest);
    let axes = model.capsule_axes(&w);
    let body_centre = axes
        .iter()
        .map(|(a, b)| (a + b) * 0.5)
        .sum::<Vector3<f64>>()
        / axes.len().max(1) as f64;
    let mut best: Option<fit::FitResult> = None;
    for k in 0..8 {
        let yaw = UnitQuaternion::from_axis_angle(
            &Vector3::y_axis(),
            k as f64 * std::f64::consts::FRAC_PI_4,
        );
        let mut start = rest.clone();
        start.local[0] = yaw;
        start.root = centroid - yaw * body_centre;
        let r = fit_pose(model, chains, d, &start, None, params);
        if best.as_ref().is_none_or(|b| r.cost < b.cost) {
            best = Some(r);
        }
    }
    let mut r = best.expect("eight starts");
    for _ in 0..3 {
        let next = fit_pose(model, chains, d, &r.pose, None, params);
        if next.cost >= r.cost * (1.0 - 1e-3) {
            break;
        }
        r = next;
    }
    r
}

/// Tracks a given model (acquired from another take) through `data`: the
/// first frame with voxels is fitted from the model's rest posture placed
/// on the voxels' centroid and turned about the up (Y) axis in steps of
/// 45 degrees, keeping the lowest cost; the others are tracked forward
/// and backward from it. Fails with a message when the model explains
/// less than half of the take's surface voxels (another subject, another
/// unit, a wrong file).
pub fn track_with_model(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    fps: f64,
    params: &TrackParams,
) -> Result<Tracked, String> {
    track_with_model_observed(model, data, fps, params, &Progress::none())
}

/// [`track_with_model`], reporting the sweep to `progress`.
pub fn track_with_model_observed(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    fps: f64,
    params: &TrackParams,
    progress: &Progress,
) -> Result<Tracked, String> {
    model.validate()?;
    let nt = data.len();
    let Some(anchor) = (0..nt).find(|&t| data[t].is_some()) else {
        return Err("the take has no voxels to track".into());
    };
    let d = data[anchor].expect("anchor has data");
    let first = acquire_pose(model, &model.chains(), d, &params.fit);
    let mut seeds: Vec<Option<Pose>> = vec![None; nt];
    seeds[anchor] = Some(first.pose);
    let (poses, fits) = track_poses_observed(model, data, &seeds, anchor, &params.fit, progress);
    let with_data: Vec<&FrameFit> = fits.iter().filter(|f| !f.no_data).collect();
    let coverage =
        with_data.iter().map(|f| f.coverage).sum::<f64>() / with_data.len().max(1) as f64;
    if coverage < 0.5 {
        return Err(format!(
            "the model explains only {:.0}% of the take's surface voxels (at least 50% expected): another subject, unit or up axis?",
            100.0 * coverage
        ));
    }
    let missing = unsupported_tracks(model, data, &poses, 0.25);
    let quality = (0..nt)
        .map(|t| FrameQuality {
            unsolved: fits[t].no_data,
            missing_tracks: missing[t].clone(),
            ..FrameQuality::default()
        })
        .collect();
    Ok(Tracked {
        model: model.clone(),
        motion: motion_of(model, &poses, fps, quality),
        fits,
    })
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

/// Per frame, the tracks (branch identities of the joints carrying the
/// capsules) whose capsules explain fewer than `share` of the surface
/// voxels they explain in their median frame: the limb is not in the
/// voxels (hidden, cut away) and its pose there is the tracker's
/// prediction. A voxel counts for the capsule whose surface is nearest,
/// within one voxel. Capsules on the root belong to no track.
pub fn unsupported_tracks(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    poses: &[Pose],
    share: f64,
) -> Vec<Vec<usize>> {
    let nt = data.len();
    let tracks: Vec<Option<usize>> = model
        .capsules
        .iter()
        .map(|c| model.joints[c.joint].track_link.map(|(k, _)| k))
        .collect();
    let nk = tracks.iter().flatten().max().map_or(0, |k| k + 1);
    let mut counts = vec![vec![0usize; nk]; nt];
    for t in 0..nt {
        let Some(d) = data[t] else { continue };
        let world = model.world(&poses[t]);
        let axes = model.capsule_axes(&world);
        for x in &d.points {
            let mut best = (f64::INFINITY, 0usize);
            for (i, ((a, b), c)) in axes.iter().zip(&model.capsules).enumerate() {
                let ab = b - a;
                let s = segment_parameter(x, a, &ab, ab.norm_squared());
                let sd = ((x - (a + ab * s)).norm() - (c.ra + (c.rb - c.ra) * s)).abs();
                if sd < best.0 {
                    best = (sd, i);
                }
            }
            if best.0 <= d.voxel_size {
                if let Some(k) = tracks[best.1] {
                    counts[t][k] += 1;
                }
            }
        }
    }
    let mut out = vec![Vec::new(); nt];
    #[allow(clippy::needless_range_loop)]
    for k in 0..nk {
        let mut c: Vec<f64> = (0..nt)
            .filter(|&t| data[t].is_some())
            .map(|t| counts[t][k] as f64)
            .collect();
        let Some(median) = quantile(&mut c, 0.5) else {
            continue;
        };
        if median <= 0.0 {
            continue;
        }
        for ((o, d), row) in out.iter_mut().zip(data).zip(&counts) {
            if d.is_none() || (row[k] as f64) < share * median {
                o.push(k);
            }
        }
    }
    out
}

/// Carries poses over the skeleton `from` onto `to` (a subset of its
/// joints by name, the others merged into their parents).
fn merge_like(from: &[MotionJoint], to: &BodyModel, poses: &mut [Pose]) {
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

/// Mean data cost of `model` posed by `pose` on `data`.
pub fn pose_cost(model: &BodyModel, pose: &Pose, data: &FrameData, params: &FitParams) -> f64 {
    data_cost(
        model,
        &model.world(pose),
        data,
        params.sigma_voxels,
        params.ray_tolerance_voxels,
    )
    .0
}

/// Rotation angle (degrees) of a unit quaternion.
pub fn angle_deg(q: &UnitQuaternion<f64>) -> f64 {
    q.angle().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::body::Capsule;
    use super::*;
    use crate::volume::PointVolume;

    const VS: f64 = 10.0;

    fn joint(
        name: &str,
        parent: Option<usize>,
        offset: [f64; 3],
        end: Option<[f64; 3]>,
    ) -> MotionJoint {
        MotionJoint {
            name: name.into(),
            parent,
            offset,
            end_site: end,
            track_link: None,
        }
    }

    /// A torso (on the root) with an arm: shoulder and elbow.
    fn arm_model() -> BodyModel {
        let cap = |joint, a, b, r| Capsule {
            joint,
            a,
            b,
            ra: r,
            rb: r,
        };
        BodyModel {
            joints: vec![
                joint("root", None, [0.0; 3], None),
                joint("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                joint("elbow", Some(1), [250.0, 0.0, 0.0], Some([220.0, 0.0, 0.0])),
            ],
            capsules: vec![
                cap(0, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
                cap(1, [0.0; 3], [250.0, 0.0, 0.0], 30.0),
                cap(2, [0.0; 3], [220.0, 0.0, 0.0], 26.0),
            ],
        }
    }

    fn rot(axis: Vector3<f64>, deg: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
    }

    /// The model's voxels in `pose` (centres inside a capsule), plus `extra`
    /// world points (ghosts).
    fn voxelise(model: &BodyModel, pose: &Pose, extra: &[Vector3<f64>]) -> PointVolume {
        let world = model.world(pose);
        let axes = model.capsule_axes(&world);
        let mut pts = Vec::new();
        let n = 70;
        for i in -n..n {
            for j in -n..n {
                for k in -n..n {
                    let x = Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * VS;
                    let inside = axes.iter().zip(&model.capsules).any(|((a, b), c)| {
                        let ab = b - a;
                        let s = segment_parameter(&x, a, &ab, ab.norm_squared());
                        (x - (a + ab * s)).norm() <= c.ra + (c.rb - c.ra) * s
                    });
                    if inside {
                        pts.push([i, j, k]);
                    }
                }
            }
        }
        for e in extra {
            pts.push([
                (e.x / VS).floor() as i32,
                (e.y / VS).floor() as i32,
                (e.z / VS).floor() as i32,
            ]);
        }
        PointVolume::from_indices([0.0; 3], VS, pts).unwrap()
    }

    fn true_pose(shoulder_deg: f64, elbow_deg: f64) -> Pose {
        Pose {
            root: Vector3::new(20.0, 10.0, -5.0),
            local: vec![
                rot(Vector3::y(), 15.0),
                rot(Vector3::z(), shoulder_deg),
                rot(Vector3::new(0.0, 1.0, 0.2), elbow_deg),
            ],
        }
    }

    fn perturbed(p: &Pose) -> Pose {
        let mut q = p.clone();
        q.root += Vector3::new(30.0, -20.0, 15.0);
        q.local[0] = rot(Vector3::x(), 8.0) * q.local[0];
        q.local[1] = rot(Vector3::new(0.3, 0.2, 1.0), 15.0) * q.local[1];
        q.local[2] = rot(Vector3::y(), -20.0) * q.local[2];
        q
    }

    /// Largest distance (voxels) between the joints and End Sites of two poses.
    fn joint_error(model: &BodyModel, a: &Pose, b: &Pose) -> f64 {
        let (wa, wb) = (model.world(a), model.world(b));
        let mut e: f64 = 0.0;
        for j in 0..model.joint_count() {
            e = e.max((wa.positions[j] - wb.positions[j]).norm());
            if let Some(s) = model.joints[j].end_site {
                let s = Vector3::from(s);
                let (pa, pb) = (
                    wa.positions[j] + wa.rotations[j] * s,
                    wb.positions[j] + wb.rotations[j] * s,
                );
                e = e.max((pa - pb).norm());
            }
        }
        e / VS
    }

    fn fit_from(model: &BodyModel, vol: &PointVolume, start: &Pose) -> Pose {
        let data = surface_data(vol, |p| p);
        let params = FitParams {
            max_iterations: 40,
            ..FitParams::default()
        };
        fit_pose(model, &model.chains(), &data, start, None, &params).pose
    }

    #[test]
    fn fit_recovers_a_known_pose_from_a_perturbed_start() {
        let model = arm_model();
        let truth = true_pose(-35.0, 60.0);
        let vol = voxelise(&model, &truth, &[]);
        let start = perturbed(&truth);
        assert!(
            joint_error(&model, &start, &truth) > 2.0,
            "the start is off"
        );
        let got = fit_from(&model, &vol, &start);
        let e = joint_error(&model, &got, &truth);
        assert!(
            e < 0.5,
            "joints and hand within half a voxel, got {e:.2} voxels"
        );
    }

    /// Tracking through a ghost: from the previous frame's pose (the arm
    /// 5 degrees away), a dense ghost blob 7 voxels beyond the hand's
    /// surface does not pull the hand. (From a start 20 degrees off, with
    /// the hand already beside the ghost, the fit can settle on it: that
    /// is what the tracker's several starts are for.)
    #[test]
    fn a_ghost_blob_does_not_pull_the_arm() {
        let model = arm_model();
        let truth = true_pose(-35.0, 60.0);
        // A dense ghost of ~500 voxels 100 mm beyond the hand.
        let w = model.world(&truth);
        let hand = w.positions[2] + w.rotations[2] * Vector3::new(220.0, 0.0, 0.0);
        let mut ghost = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..8 {
                    ghost.push(
                        hand + Vector3::new(100.0 + i as f64 * VS, j as f64 * VS, k as f64 * VS),
                    );
                }
            }
        }
        let vol = voxelise(&model, &truth, &ghost);
        let mut start = true_pose(-30.0, 55.0);
        start.root += Vector3::new(10.0, -10.0, 5.0);
        let got = fit_from(&model, &vol, &start);
        let e = joint_error(&model, &got, &truth);
        assert!(
            e < 0.75,
            "ghost ignored: joints within 0.75 voxel, got {e:.2}"
        );
    }

    #[test]
    fn an_arm_hanging_against_the_torso_stays_where_its_voxels_are() {
        let model = arm_model();
        // Upper arm straight down along the torso's side, touching it.
        let truth = true_pose(-90.0, 10.0);
        let vol = voxelise(&model, &truth, &[]);
        // Start from the previous frame of a slow lowering of the arm.
        let start = true_pose(-80.0, 15.0);
        let got = fit_from(&model, &vol, &start);
        let e = joint_error(&model, &got, &truth);
        assert!(e < 0.75, "arm in contact within 0.75 voxel, got {e:.2}");
    }

    #[test]
    fn merging_a_joint_keeps_the_world_posture() {
        let mut model = arm_model();
        let truth = true_pose(-35.0, 60.0);
        let before = model.world(&truth);
        let hand_before = before.positions[2] + before.rotations[2] * Vector3::new(220.0, 0.0, 0.0);
        let mut poses = vec![truth.clone()];
        // The shoulder has a child: merging it moves the elbow onto the root.
        assert!(merge_joint(&mut model, &mut poses, 1));
        assert_eq!(model.joint_count(), 2);
        assert_eq!(model.joints[1].parent, Some(0));
        assert_eq!(model.capsules[1].joint, 0);
        // The local rotation of the (removed) shoulder is folded into the
        // elbow's; with that posture the elbow and hand stay where they were.
        let after = model.world(&poses[0]);
        let hand_after = after.positions[1] + after.rotations[1] * Vector3::new(220.0, 0.0, 0.0);
        // The shoulder turned the elbow's offset; the merged elbow's offset
        // is the rest sum, so only a still shoulder (identity) preserves it.
        let still = Pose {
            local: vec![truth.local[0], UnitQuaternion::identity(), truth.local[2]],
            ..truth.clone()
        };
        let mut m2 = arm_model();
        let wb = m2.world(&still);
        let hb = wb.positions[2] + wb.rotations[2] * Vector3::new(220.0, 0.0, 0.0);
        let mut p2 = vec![still];
        assert!(merge_joint(&mut m2, &mut p2, 1));
        let wa = m2.world(&p2[0]);
        let ha = wa.positions[1] + wa.rotations[1] * Vector3::new(220.0, 0.0, 0.0);
        assert!(
            (ha - hb).norm() < 1e-9,
            "a still joint merges without moving the hand"
        );
        assert!(
            (hand_after - hand_before).norm() > 1.0,
            "a moving joint does not"
        );
        // A leaf whose parent has other children is never merged.
        let mut m3 = arm_model();
        m3.joints.push(joint(
            "other",
            Some(1),
            [0.0, 50.0, 0.0],
            Some([0.0, 50.0, 0.0]),
        ));
        let mut p3 = vec![Pose::rest(4, Vector3::zeros())];
        assert!(!merge_joint(&mut m3, &mut p3, 2));
    }

    /// A model file written before joints were kept in depth-first order
    /// (a limb grown late listed last) loads in the BVH's order, so that
    /// the motion tracked with it numbers its joints as its BVH does.
    #[test]
    fn a_model_file_with_a_limb_listed_last_loads_in_bvh_order() {
        let cap = |joint, b: [f64; 3]| Capsule {
            joint,
            a: [0.0; 3],
            b,
            ra: 30.0,
            rb: 30.0,
        };
        let out_of_order = BodyModel {
            joints: vec![
                joint("root", None, [0.0; 3], None),
                joint("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                joint(
                    "other",
                    Some(0),
                    [-110.0, 130.0, 0.0],
                    Some([-250.0, 0.0, 0.0]),
                ),
                joint(
                    "forearm",
                    Some(1),
                    [250.0, 0.0, 0.0],
                    Some([220.0, 0.0, 0.0]),
                ),
            ],
            capsules: vec![
                cap(0, [0.0, 150.0, 0.0]),
                cap(1, [250.0, 0.0, 0.0]),
                cap(3, [220.0, 0.0, 0.0]),
                cap(2, [-250.0, 0.0, 0.0]),
            ],
        };
        assert!(out_of_order.validate().is_ok());
        let bvh_names = |m: &BodyModel| -> Vec<String> {
            let motion = motion_of(
                m,
                &[Pose::rest(4, Vector3::zeros())],
                30.0,
                vec![Default::default()],
            );
            crate::bvh::Bvh::from_motion(&motion, 1.0)
                .joints
                .iter()
                .map(|j| j.name.clone())
                .collect()
        };
        let names =
            |m: &BodyModel| -> Vec<String> { m.joints.iter().map(|j| j.name.clone()).collect() };
        // As listed, joint 2 of the model is not joint 2 of its BVH.
        assert_ne!(bvh_names(&out_of_order), names(&out_of_order));
        let text = serde_json::to_string(&ModelFile::new(out_of_order, VS)).unwrap();
        let back = ModelFile::parse(&text).unwrap().model;
        assert_eq!(names(&back), ["root", "shoulder", "forearm", "other"]);
        assert_eq!(bvh_names(&back), names(&back));
        // Each capsule still rides on its joint.
        let carried: Vec<(String, [f64; 3])> = back
            .capsules
            .iter()
            .map(|c| (back.joints[c.joint].name.clone(), c.b))
            .collect();
        assert!(carried.contains(&("forearm".into(), [220.0, 0.0, 0.0])));
        assert!(carried.contains(&("other".into(), [-250.0, 0.0, 0.0])));
    }

    #[test]
    fn rebasing_keeps_every_posture_and_makes_the_reference_the_rest() {
        let mut model = arm_model();
        let mut poses = vec![true_pose(-35.0, 60.0), true_pose(-80.0, 10.0)];
        let before: Vec<_> = poses
            .iter()
            .map(|p| model.capsule_axes(&model.world(p)))
            .collect();
        rebase(&mut model, &mut poses, 1);
        for (p, b) in poses.iter().zip(&before) {
            for ((a0, b0), (a1, b1)) in model.capsule_axes(&model.world(p)).iter().zip(b) {
                assert!((a0 - a1).norm() < 1e-9 && (b0 - b1).norm() < 1e-9);
            }
        }
        for q in &poses[1].local {
            assert!(q.angle() < 1e-9, "frame 1 is the rest pose");
        }
    }

    /// A cylinder of radius 60 seen by one camera in front: its carved
    /// hull keeps the front half of the surface but, behind, a phantom
    /// half-ellipse reaching 100 mm back. Shapes measured on the camera's
    /// rays keep the radius; on every surface voxel the phantom fattens it.
    /// (Held on its bone: one camera's front half alone would pull a free
    /// axis forward.)
    #[test]
    fn shapes_on_a_carved_frame_are_measured_on_the_cameras_rays() {
        let mut points = Vec::new();
        for i in 0..=40 {
            let x = 10.0 * i as f64;
            for k in -18..=18 {
                let th = (5.0 * k as f64).to_radians();
                points.push(Vector3::new(x, 60.0 * th.sin(), 60.0 * th.cos()));
                points.push(Vector3::new(x, 60.0 * th.sin(), -100.0 * th.cos()));
            }
        }
        let camera = Vector3::new(200.0, 0.0, 4000.0);
        let carved = FrameData::new(points.clone(), 10.0, vec![camera]);
        let scan = FrameData::new(points, 10.0, Vec::new());
        let radius = |data: &FrameData, rays: Option<f64>| {
            let mut model = BodyModel {
                joints: vec![joint("root", None, [0.0; 3], Some([400.0, 0.0, 0.0]))],
                capsules: vec![Capsule {
                    joint: 0,
                    a: [0.0; 3],
                    b: [400.0, 0.0, 0.0],
                    ra: 60.0,
                    rb: 60.0,
                }],
            };
            let refs = [Some(data)];
            let poses = [Pose::rest(1, Vector3::zeros())];
            measure_shapes_with(&mut model, &refs, &poses, &[0], true, 0.0, rays);
            let c = model.capsules[0];
            0.5 * (c.ra + c.rb)
        };
        let on_rays = radius(&carved, Some(1.0));
        let every_voxel = radius(&carved, None);
        assert!(
            (on_rays - 60.0).abs() < 10.0,
            "on the rays: {on_rays:.1} mm"
        );
        assert!(every_voxel > 66.0, "every voxel: {every_voxel:.1} mm");
        assert_eq!(radius(&scan, Some(1.0)), every_voxel, "a scan has no rays");
    }

    /// Another limb's sweep passes the forearm's tip in six frames of
    /// eight, each time at another place of the forearm's frame: the full
    /// measure stretches the hand's End Site over it, the last step's
    /// persistent one keeps it where the forearm's own voxels end, and the
    /// refitted poses stay on the truth.
    #[test]
    fn a_sweep_past_a_leaf_tip_does_not_stretch_its_end_site() {
        let model = arm_model();
        let poses: Vec<Pose> = (0..8)
            .map(|i| true_pose(-30.0 + 10.0 * i as f64, 20.0 + 5.0 * i as f64))
            .collect();
        let blob = |p: &Pose, t: usize| {
            let w = model.world(p);
            let r = w.rotations[2];
            let (d, u, v) = (r * Vector3::x(), r * Vector3::y(), r * Vector3::z());
            let mut b = Vec::new();
            for k in 0..4 {
                for a in -1..=1 {
                    for c in -1..=1 {
                        b.push(
                            w.positions[2]
                                + d * (240.0 + 20.0 * k as f64)
                                + u * (15.0 * a as f64 + 30.0 * (t as f64 - 3.0))
                                + v * (15.0 * c as f64),
                        );
                    }
                }
            }
            b
        };
        let frames: Vec<usize> = (0..8).collect();
        let end = |m: &BodyModel| Vector3::from(m.joints[2].end_site.unwrap()).norm();
        let measured = |with_blob: bool| {
            let vols: Vec<PointVolume> = poses
                .iter()
                .enumerate()
                .map(|(t, p)| {
                    let extra = if with_blob && t >= 2 {
                        blob(p, t)
                    } else {
                        Vec::new()
                    };
                    voxelise(&model, p, &extra)
                })
                .collect();
            vols.iter()
                .map(|v| surface_data(v, |p| p))
                .collect::<Vec<FrameData>>()
        };
        let (clean, swept) = (measured(false), measured(true));
        let (clean, swept): (Vec<Option<&FrameData>>, Vec<Option<&FrameData>>) = (
            clean.iter().map(Some).collect(),
            swept.iter().map(Some).collect(),
        );
        // What acquisition measures, on every voxel.
        let mut full = model.clone();
        measure_shapes_with(&mut full, &swept, &poses, &frames, false, 0.0, None);
        let mut reference = model.clone();
        measure_shapes_with(&mut reference, &clean, &poses, &frames, false, 0.0, None);
        // The last step on the full model.
        let mut refined = full.clone();
        let mut ps = poses.clone();
        let mut fits = vec![FrameFit::default(); 8];
        refine_on_persistent_shapes(
            &mut refined,
            &swept,
            &mut ps,
            &mut fits,
            &TrackParams::default(),
            &Progress::none(),
        );
        let (e_full, e_ref, e_refined) = (end(&full), end(&reference), end(&refined));
        assert!(
            e_full > e_ref + 2.0 * VS,
            "the full measure: {e_full:.0} mm, without the sweep {e_ref:.0} mm"
        );
        assert!(
            (e_refined - e_ref).abs() < VS,
            "refined: {e_refined:.0} mm, without the sweep {e_ref:.0} mm"
        );
        assert_eq!(
            refined.capsules, full.capsules,
            "the model keeps its capsules"
        );
        for (t, (p, q)) in ps.iter().zip(&poses).enumerate() {
            let e = joint_error(&refined, p, q);
            assert!(e < 0.5, "frame {t}: {e:.2} voxels off the truth");
            assert!(
                fits[t].coverage > 0.8,
                "frame {t}: coverage {}",
                fits[t].coverage
            );
        }
    }

    /// The trunk of a model that lacks the arm, while the arm swings about
    /// the shoulder: the arm's voxels fill each place of the trunk's frame
    /// in few frames, so the trunk's capsule keeps the trunk's axis and
    /// radius instead of stretching over the arm's sweep.
    #[test]
    fn a_swinging_limb_the_model_lacks_does_not_stretch_the_trunk() {
        let truth_model = arm_model();
        let poses: Vec<Pose> = (0..8)
            .map(|i| Pose {
                root: Vector3::new(20.0, 10.0, -5.0),
                local: vec![
                    rot(Vector3::y(), 15.0),
                    rot(Vector3::y(), -70.0 + 20.0 * i as f64),
                    rot(Vector3::y(), 90.0),
                ],
            })
            .collect();
        let vols: Vec<PointVolume> = poses
            .iter()
            .map(|p| voxelise(&truth_model, p, &[]))
            .collect();
        let data: Vec<FrameData> = vols.iter().map(|v| surface_data(v, |p| p)).collect();
        let refs: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let mut model = BodyModel {
            joints: vec![joint("root", None, [0.0; 3], Some([0.0, 150.0, 0.0]))],
            capsules: vec![Capsule {
                joint: 0,
                a: [0.0, -120.0, 0.0],
                b: [0.0, 120.0, 0.0],
                ra: 40.0,
                rb: 40.0,
            }],
        };
        let trunk_poses: Vec<Pose> = poses
            .iter()
            .map(|p| Pose {
                root: p.root,
                local: vec![p.local[0]],
            })
            .collect();
        let frames: Vec<usize> = (0..8).collect();
        measure_shapes_with(&mut model, &refs, &trunk_poses, &frames, false, 0.5, None);
        let c = model.capsules[0];
        let axis = Vector3::from(c.b) - Vector3::from(c.a);
        let tilt = axis.angle(&Vector3::y()).to_degrees();
        let tilt = tilt.min(180.0 - tilt);
        assert!(tilt < 5.0, "trunk axis {tilt:.1} degrees off its own");
        for r in [c.ra, c.rb] {
            assert!((r - 65.0).abs() < VS, "trunk radius {r:.1} mm, truth 65");
        }
    }

    #[test]
    fn shapes_are_measured_from_the_voxels() {
        let truth_model = arm_model();
        let poses: Vec<Pose> = (0..4)
            .map(|i| true_pose(-20.0 - 10.0 * i as f64, 30.0 + 10.0 * i as f64))
            .collect();
        let vols: Vec<PointVolume> = poses
            .iter()
            .map(|p| voxelise(&truth_model, p, &[]))
            .collect();
        let data: Vec<FrameData> = vols.iter().map(|v| surface_data(v, |p| p)).collect();
        let refs: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        // Start from thin straight capsules; the hand is 40% too long.
        let mut model = BodyModel::with_link_capsules(
            vec![
                joint("root", None, [0.0; 3], None),
                joint("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                joint("elbow", Some(1), [250.0, 0.0, 0.0], Some([310.0, 0.0, 0.0])),
            ],
            2.0 * VS,
        );
        model.capsules.insert(
            0,
            Capsule {
                joint: 0,
                a: [0.0, -120.0, 0.0],
                b: [0.0, 120.0, 0.0],
                ra: 20.0,
                rb: 20.0,
            },
        );
        measure_shapes(&mut model, &refs, &poses, &[0, 1, 2, 3]);
        let forearm = model.capsules.iter().find(|c| c.joint == 2).unwrap();
        for r in [forearm.ra, forearm.rb] {
            assert!(
                (r - 26.0).abs() < 0.7 * VS,
                "forearm radius {r:.1} mm, truth 26"
            );
        }
        let torso = model.capsules[0];
        assert!(
            (0.5 * (torso.ra + torso.rb) - 65.0).abs() < VS,
            "torso radius {:.1}/{:.1}",
            torso.ra,
            torso.rb
        );
        let hand = Vector3::from(model.joints[2].end_site.unwrap());
        assert!(
            (hand - Vector3::new(220.0, 0.0, 0.0)).norm() < 1.5 * VS,
            "hand end at {hand:?}, truth 220 mm along x"
        );
    }
}

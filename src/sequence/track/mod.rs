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
//!    first track ([`centres`]; a centre beyond the trust region, such as
//!    a hip 5–10 voxels from the crotch where the legs part, is reached in
//!    steps, the sample re-tracked between them); the shapes are
//!    re-measured and the sequence re-tracked. Then ([`TrackParams::split_bends`]) a leaf
//!    link that bends gets the joint the model missed, and the sequence is
//!    tracked once more.
//! 5. **Limbs seen only now** ([`TrackParams::regrow_limbs`]): the
//!    unexplained pieces are looked for once more on the last track (a
//!    forearm folded on an arm that step 3 grew), and the sequence is
//!    re-tracked if a limb grew.
//! 6. **Refine** ([`refine_on_persistent_shapes`]): with the tree final,
//!    the shapes are measured once more only where the body persists in
//!    the joints' frames, every frame's pose is refitted on them from
//!    itself, and each leaf ends where its own voxels do in most frames,
//!    not where another limb's sweep past its tip reached.
//!
//! The steps of 3–5 measure only on the frames sampled for shapes
//! ([`TrackParams::shape_frames`]), so the re-tracks that feed them (after
//! step 2, after a split in step 3, after a split or a new limb in steps 4
//! and 5) sweep those frames alone as one shorter sequence (stage
//! "acquire" of the progress); the track after the functional centres
//! sweeps every frame, and so does a last one if the tree changed after
//! it. When every frame with voxels is sampled, every sweep covers every
//! frame.
//!
//! **Files.** `acquire.rs`: steps 1–6 end to end, and tracking a model
//! from another take; `shape.rs`: capsule shapes; `sweep.rs`: the
//! tracking sweep; `joints.rs`: joint swings, merging, rebasing;
//! `model_file.rs`: body model files; [`body`]: the capsule model and its
//! forward kinematics; [`fit`]: the robust per-frame fit; [`centres`]:
//! functional joint centres; [`limbs`]: limbs removed, grown and split;
//! [`live`]: frame-by-frame tracking. This file: the parameters and the
//! tracker's input.

mod acquire;
pub mod body;
pub mod centres;
pub mod fit;
mod joints;
pub mod limbs;
pub mod live;
mod model_file;
mod shape;
mod sweep;

pub use acquire::*;
pub use joints::*;
pub use model_file::*;
pub use shape::*;
pub use sweep::*;

use crate::volume::PointVolume;
use fit::{FitParams, FrameData};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Parameters of the tracking pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackParams {
    /// The per-frame fit.
    pub fit: FitParams,
    /// A joint whose links swing less than this (degrees, 90th percentile
    /// over the sampled frames, from their mean direction in the parent's frame)
    /// is merged into its parent; default 0 (off: on the real-motion
    /// report 10 degrees merged little and cost accuracy; on December 25,
    /// 2026, over the four default lattice phases, key joints 3.03 -> 3.15
    /// voxels, knees 1.80 -> 2.09, the joint count exact in 27 runs of 200
    /// instead of 37 and within one in 92 instead of 101).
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
    /// default on. Over the four lattice phases of the real-motion report
    /// (December 25, 2026) it moved the key joints from 3.36 to 3.19
    /// voxels (elbows 3.97 to 3.31, knees 1.84 to 1.79), the joint count
    /// exact in 42 runs of 200 instead of 36 (within one in 103 instead of
    /// 106), the End Sites right in 131 instead of 128, and the end
    /// effectors from 1.83 to 1.88 voxels (noise level); the presets met
    /// their goals as often (9, 11, 10 and 10 runs of 36 at the four
    /// phases). On the Pose2Sim capture the leaves went from 8 to 10 (two
    /// more limbs grown after the re-track; hands and feet 3.36 voxels
    /// from the keypoints instead of 3.37). When it was first measured
    /// (December 24, before the functional centres fitted tubes) it also
    /// split links whose joint sat off the bend (a foot link starting above
    /// the ankle got a second joint at the ankle) and was off by default.
    /// It costs a third track when a link splits.
    #[serde(default = "default_true")]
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
    /// more than half its voxels keeps them all. Default 0.5: over the
    /// four lattice phases of the real-motion report the mean leaf error
    /// went from 2.35 voxels (0, every voxel) to 1.97 (at 0, 5, 10 and 15
    /// mm: 1.81, 2.06, 1.92, 2.10), key joints 3.50 to 3.35, the End Sites
    /// right in 131 runs of 200 instead of 120; the presets' mean worst
    /// end effector over 36 runs at the four phases 0.87, 1.22, 2.16 and
    /// 1.80 voxels instead of 1.07, 1.31, 3.34 and 1.76. (Until the
    /// humanoid naming took a limb's thickness as the median along it
    /// rather than its tip capsule's, this cost the naming 5 of 40 runs:
    /// one stretched hand capsule looked like a head.)
    #[serde(default = "default_persistent_share")]
    pub persistent_share: f64,
    /// The last step ([`refine_on_persistent_shapes`]): once the model's
    /// tree is final, the shapes are measured again only on the voxels
    /// where the body persists in this share of the frames, every frame's
    /// pose is refined on them from its own, and the leaves take their
    /// End Sites; 0 skips it. No limb is added or removed. Default 0.5: on
    /// the real-motion report the mean leaf error falls from 2.43 to 2.15
    /// voxels (worst clip 6.05 to 5.67), every clip's tree unchanged (the
    /// End Sites alone, without refining the poses: 2.23).
    #[serde(default = "default_persistent_share")]
    pub refine_persistent_share: f64,
    /// The copy of the model that finds the limbs it lacks
    /// ([`limbs::grow_missing_limbs`]) has its capsules measured only
    /// where the body persists in this share of the frames
    /// ([`measure_shapes_with`]); 0 measures them on every voxel. Default
    /// 0.5: a limb the model lacks that swings past the trunk (a runner's
    /// forearm) no longer fattens the trunk's capsules over its sweep, so
    /// its voxels stay unexplained and it grows. Over the four lattice
    /// phases of the real-motion report the mean leaf error went from
    /// 2.42 to 2.35 voxels (the running clips 4.89 to 4.53, the walks of
    /// `07_03` 3.16 to 2.80), key joints 3.53 to 3.50, the joint count
    /// within one of the truth in 105 of 200 runs instead of 99, but the
    /// End Sites right in 120 instead of 127; on the presets at four
    /// phases the goals are met as often as before (7, 7, 7 and 9 of 36).
    #[serde(default = "default_persistent_share")]
    pub grow_persistent_share: f64,
}

fn default_true() -> bool {
    true
}

fn default_min_limb_share() -> f64 {
    0.15
}

fn default_persistent_share() -> f64 {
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
            split_bends: true,
            split_lone_limbs: true,
            functional_centres: true,
            join_branch_points: false,
            regrow_limbs: true,
            persistent_share: default_persistent_share(),
            refine_persistent_share: default_persistent_share(),
            grow_persistent_share: default_persistent_share(),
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
        if !(self.grow_persistent_share.is_finite()
            && (0.0..1.0).contains(&self.grow_persistent_share))
        {
            return Err(format!(
                "grow_persistent_share must be in [0, 1), got {}",
                crate::text::num(self.grow_persistent_share)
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
    let points = volume
        .voxels()
        .iter()
        .zip(volume.surface_mask())
        .filter(|(_, surface)| *surface)
        .map(|(&v, _)| Vector3::from(map(volume.centre_of(v))))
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

/// Rotation angle (degrees) of a unit quaternion.
pub fn angle_deg(q: &UnitQuaternion<f64>) -> f64 {
    q.angle().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::body::{segment_parameter, BodyModel, Capsule, Pose};
    use super::fit::fit_pose;
    use super::*;
    use crate::progress::Progress;
    use crate::sequence::motion::MotionJoint;
    use crate::volume::PointVolume;

    const VS: f64 = 10.0;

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
                MotionJoint::new("root", None, [0.0; 3], None),
                MotionJoint::new("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                MotionJoint::new("elbow", Some(1), [250.0, 0.0, 0.0], Some([220.0, 0.0, 0.0])),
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
        m3.joints.push(MotionJoint::new(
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
                MotionJoint::new("root", None, [0.0; 3], None),
                MotionJoint::new("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                MotionJoint::new(
                    "other",
                    Some(0),
                    [-110.0, 130.0, 0.0],
                    Some([-250.0, 0.0, 0.0]),
                ),
                MotionJoint::new(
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
                joints: vec![MotionJoint::new(
                    "root",
                    None,
                    [0.0; 3],
                    Some([400.0, 0.0, 0.0]),
                )],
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

    /// On a sequence longer than the acquisition sample, the sweeps between
    /// the steps of acquisition track only the sampled frames (stage
    /// "acquire", as many frames as sampled), and the last sweep every
    /// frame (stage "track"): the frames between the samples come out
    /// tracked, on the truth.
    #[test]
    fn acquisition_tracks_the_sample_and_the_last_sweep_every_frame() {
        let model = arm_model();
        let n = 12;
        let poses: Vec<Pose> = (0..n)
            .map(|i| true_pose(-30.0 + 4.0 * i as f64, 20.0 + 3.0 * i as f64))
            .collect();
        let vols: Vec<PointVolume> = poses.iter().map(|p| voxelise(&model, p, &[])).collect();
        let data: Vec<FrameData> = vols.iter().map(|v| surface_data(v, |p| p)).collect();
        let refs: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        // Pass 3's motion: the truth, every frame off by the same error.
        let initial = acquire::motion_of(
            &model,
            &poses.iter().map(perturbed).collect::<Vec<_>>(),
            30.0,
            vec![Default::default(); n],
        );
        let params = TrackParams {
            shape_frames: 4,
            ..TrackParams::default()
        };
        let seen = std::sync::Mutex::new(Vec::new());
        let observe = |s: &str, d: usize, t: usize| {
            seen.lock().unwrap().push((s.to_string(), d, t));
            true
        };
        let tracked = acquire_and_track_observed(
            &initial,
            &refs,
            &vec![true; n],
            5,
            &params,
            &Progress::new(&observe),
        );
        let seen = seen.into_inner().unwrap();
        let sweeps: Vec<(&str, usize)> = seen
            .iter()
            .filter(|c| c.1 == 0)
            .map(|c| (c.0.as_str(), c.2))
            .collect();
        // Four sampled frames (0, 3, 6, 9) and the anchor (5).
        assert!(sweeps.contains(&("acquire", 5)), "{sweeps:?}");
        assert!(
            sweeps
                .iter()
                .all(|&s| s == ("acquire", 5) || s == ("track", n)),
            "{sweeps:?}"
        );
        let last_acquire = sweeps.iter().rposition(|s| s.0 == "acquire").unwrap();
        assert!(
            sweeps[last_acquire..].contains(&("track", n)),
            "a sweep over every frame comes last: {sweeps:?}"
        );
        // Per frame, the hand's distance (voxels) from the nearest End Site.
        let end = Vector3::from(model.joints[2].end_site.unwrap());
        let off: Vec<f64> = (0..n)
            .map(|t| {
                let w = model.world(&poses[t]);
                let hand = w.positions[2] + w.rotations[2] * end;
                let (_, ends) = tracked.motion.world_positions(t);
                ends.iter()
                    .flatten()
                    .map(|e| (Vector3::from(*e) - hand).norm() / VS)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let sampled = [0, 3, 5, 6, 9];
        let worst_sampled = sampled.iter().map(|&t| off[t]).fold(0.0, f64::max);
        for (t, e) in off.iter().enumerate() {
            assert!(*e < 2.0, "frame {t}: hand {e:.2} voxels off ({off:.2?})");
            assert!(
                *e <= worst_sampled + 0.5,
                "frame {t} (not sampled): hand {e:.2} voxels off, sampled frames {worst_sampled:.2}"
            );
        }
    }

    /// A model that lacks the arm, while the arm (hanging, its forearm
    /// folded forward) swings about the shoulder past the trunk: with the
    /// default probe (its trunk measured where the body persists) the arm
    /// grows, from the shoulder. (Here a probe measured on every voxel
    /// grows it too; on the real runs it did not, see
    /// [`TrackParams::grow_persistent_share`].)
    #[test]
    fn an_arm_swinging_past_the_trunk_grows_from_the_shoulder() {
        let truth_model = arm_model();
        let n = 10;
        let poses: Vec<Pose> = (0..n)
            .map(|i| Pose {
                root: Vector3::new(20.0, 10.0, -5.0),
                local: vec![
                    rot(Vector3::y(), 15.0),
                    rot(Vector3::x(), -45.0 + 10.0 * i as f64) * rot(Vector3::z(), -90.0),
                    rot(Vector3::y(), -90.0),
                ],
            })
            .collect();
        let vols: Vec<PointVolume> = poses
            .iter()
            .map(|p| voxelise(&truth_model, p, &[]))
            .collect();
        let data: Vec<FrameData> = vols.iter().map(|v| surface_data(v, |p| p)).collect();
        let refs: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let trunk = BodyModel {
            joints: vec![MotionJoint::new(
                "root",
                None,
                [0.0; 3],
                Some([0.0, 150.0, 0.0]),
            )],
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
        let frames: Vec<usize> = (0..n).collect();
        let grown = |share: f64| {
            let mut probe = trunk.clone();
            measure_shapes_with(&mut probe, &refs, &trunk_poses, &frames, true, share, None);
            let mut model = trunk.clone();
            let mut poses = trunk_poses.clone();
            let mut seeds: Vec<Option<Pose>> = vec![None; n];
            let k = limbs::grow_missing_limbs(
                &probe,
                &mut model,
                &mut poses,
                &mut seeds,
                &refs,
                &frames,
                &limbs::GrowParams::default(),
            );
            (k, model, probe.capsules[0])
        };
        let (k, model, c) = grown(TrackParams::default().grow_persistent_share);
        assert_eq!(k, 1, "the arm grows (trunk capsule {c:?})");
        // It grows from the shoulder (110, 130, 0 in the trunk's frame).
        let base = Vector3::from(model.joints[1].offset);
        assert!(
            (base - Vector3::new(110.0, 130.0, 0.0)).norm() < 6.0 * VS,
            "arm grown at {base:?}"
        );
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
            joints: vec![MotionJoint::new(
                "root",
                None,
                [0.0; 3],
                Some([0.0, 150.0, 0.0]),
            )],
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
                MotionJoint::new("root", None, [0.0; 3], None),
                MotionJoint::new("shoulder", Some(0), [110.0, 130.0, 0.0], None),
                MotionJoint::new("elbow", Some(1), [250.0, 0.0, 0.0], Some([310.0, 0.0, 0.0])),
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

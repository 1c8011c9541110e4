//! Pass 4 end to end: acquire a shaped model from the pass-3 motion and track it (steps 1–6 of the module), or track a model acquired from another take.

use super::body::{segment_parameter, BodyModel, Pose};
use super::fit::{fit_pose, FitParams, FrameData};
use super::joints::{merge_like, merge_still_joints, rebase};
use super::shape::{measure_shapes_with, spaced};
use super::sweep::{track_poses_observed, track_poses_staged};
use super::{centres, fit, limbs, FrameFit, TrackParams};
use crate::algo::stats::quantile;
use crate::progress::Progress;
use crate::sequence::motion::{FrameQuality, Motion};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;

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

pub(super) fn motion_of(
    model: &BodyModel,
    poses: &[Pose],
    fps: f64,
    quality: Vec<FrameQuality>,
) -> Motion {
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
    let model =
        BodyModel::with_link_pieces(initial.joints.clone(), 2.0 * voxel, params.pieces_per_link);
    // Every frame's pass-3 pose is a candidate start (the cost decides).
    let seeds: Vec<Option<Pose>> = (0..nt)
        .map(|t| data[t].is_some().then(|| BodyModel::pose_of(initial, t)))
        .collect();
    let has_data: Vec<bool> = (0..nt).map(|t| data[t].is_some()).collect();
    let anchor = if data[anchor].is_some() {
        anchor
    } else {
        (0..nt).find(|&t| data[t].is_some()).unwrap_or(0)
    };
    let initial_poses: Vec<Pose> = (0..nt).map(|t| BodyModel::pose_of(initial, t)).collect();
    let mut a = Acquisition {
        model,
        poses: initial_poses,
        seeds,
        fits: Vec::new(),
        tracked_whole: false,
        data,
        sample: spaced(&has_data, params.shape_frames),
        anchor,
        params,
        progress,
    };
    // Step 1: the trusted frames (every track seen) measure the shapes.
    let ok: Vec<bool> = (0..nt).map(|t| trusted[t] && data[t].is_some()).collect();
    a.measure_shapes_on(&spaced(&ok, params.shape_frames));
    if params.refine_shapes || params.merge_below_deg > 0.0 {
        a.track_sample();
        // Step 3: limbs the voxels do not need (copies, ghosts) go first,
        // then the missing ones grow.
        if params.min_limb_share > 0.0 {
            limbs::drop_unneeded_limbs(
                &mut a.model,
                &mut a.poses,
                &mut a.seeds,
                data,
                &a.sample,
                params.min_limb_share,
            );
        }
        if params.grow_limbs {
            a.grow_limbs();
        }
        // Limb segments carried rigidly on a trunk get their own joint,
        // and the sequence is re-tracked so that they swing.
        let mut split = limbs::split_trunk_links(
            &mut a.model,
            &mut a.poses,
            &mut a.seeds,
            data,
            &a.sample,
            centres::CentreParams::default().min_elongation,
        );
        if params.join_branch_points {
            let voxel = a
                .sample
                .iter()
                .find_map(|&t| data[t].map(|d| d.voxel_size))
                .unwrap_or(1.0);
            split += limbs::join_shared_branch_points(
                &mut a.model,
                &mut a.poses,
                &mut a.seeds,
                voxel,
                2.0,
                4.0,
            );
        }
        if split > 0 {
            a.reshape_and_track_sample();
        }
        // Step 4: joints the body never bends at go; every segment's
        // joint moves to its functional centre; shapes are re-measured.
        a.merge_still_joints();
        a.measure_shapes();
        if params.functional_centres {
            a.move_to_functional_centres(&centres::CentreParams::default());
        }
    }
    // A sweep over every frame: the output's unless the model changes.
    a.track();
    if params.split_bends || params.split_lone_limbs {
        // Links that bend get the joint the model missed; re-track.
        if limbs::split_bent_links(
            &mut a.model,
            &mut a.poses,
            &mut a.seeds,
            data,
            &a.sample,
            !params.split_bends,
        ) > 0
        {
            a.reshape_and_track_sample();
        }
    }
    // Step 5: limbs the first round could not see: pieces that attach to
    // a limb grown or tracked only now (a forearm folded on an arm that
    // the first track lacked); re-track.
    if params.grow_limbs && params.regrow_limbs && a.grow_limbs() > 0 {
        a.reshape_and_track_sample();
    }
    // The output: every frame tracked with the final model.
    if !a.tracked_whole {
        a.track();
    }
    a.finish(initial.fps)
}

/// Pass 4's state between its steps: the model being acquired, the
/// current poses, tracking starts and fits.
struct Acquisition<'a> {
    model: BodyModel,
    poses: Vec<Pose>,
    /// Each frame's pass-3 pose, a tracking start (`None`: no voxels).
    seeds: Vec<Option<Pose>>,
    /// Fit records of the last sweep over every frame.
    fits: Vec<FrameFit>,
    /// Whether the last sweep covered every frame (not only the sample).
    tracked_whole: bool,
    data: &'a [Option<&'a FrameData>],
    /// The frames shapes and limbs are measured on (evenly spaced).
    sample: Vec<usize>,
    anchor: usize,
    params: &'a TrackParams,
    progress: &'a Progress<'a>,
}

impl Acquisition<'_> {
    /// Measures every capsule on `frames` posed by the current poses.
    fn measure_shapes_on(&mut self, frames: &[usize]) {
        let p = self.params;
        measure_shapes_with(
            &mut self.model,
            self.data,
            &self.poses,
            frames,
            false,
            p.persistent_share,
            p.fit.ray_tolerance_voxels,
        );
    }

    /// Measures every capsule on the sample frames.
    fn measure_shapes(&mut self) {
        let sample = std::mem::take(&mut self.sample);
        self.measure_shapes_on(&sample);
        self.sample = sample;
    }

    /// Tracks the sequence with the current model.
    fn track(&mut self) {
        (self.poses, self.fits) = track_poses_observed(
            &self.model,
            self.data,
            &self.seeds,
            self.anchor,
            &self.params.fit,
            self.progress,
        );
        self.tracked_whole = true;
    }

    /// Tracks the sample frames (and the anchor) with the current model,
    /// as one sequence of their own: the steps between two sweeps measure
    /// only on them. The other frames keep their poses, which only the
    /// last sweep, over every frame, replaces. A sequence whose frames with
    /// voxels are all sampled is tracked whole. Reported to the progress as stage
    /// "acquire".
    ///
    /// On a 300-frame sequence with a 60-frame sample the sweeps of
    /// acquisition cost a fifth of a whole sweep each; the tracker's
    /// constant-velocity prediction then spans the sample's step, and
    /// every sampled frame still starts also from its own pass-3 pose.
    fn track_sample(&mut self) {
        let mut frames = self.sample.clone();
        if !frames.contains(&self.anchor) {
            frames.push(self.anchor);
            frames.sort_unstable();
        }
        let with_data = self.data.iter().filter(|d| d.is_some()).count();
        if frames.len() >= with_data {
            self.track();
            return;
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(|&t| self.data[t]).collect();
        let seeds: Vec<Option<Pose>> = frames.iter().map(|&t| self.seeds[t].clone()).collect();
        let anchor = frames
            .iter()
            .position(|&t| t == self.anchor)
            .expect("the anchor is sampled");
        let (poses, _) = track_poses_staged(
            &self.model,
            &data,
            &seeds,
            anchor,
            &self.params.fit,
            self.progress,
            "acquire",
        );
        for (&t, p) in frames.iter().zip(poses) {
            self.poses[t] = p;
        }
        self.tracked_whole = false;
    }

    /// After a change of the tree: shapes re-measured, the sample frames
    /// re-tracked.
    fn reshape_and_track_sample(&mut self) {
        self.measure_shapes();
        self.track_sample();
    }

    /// Grows the limbs a copy of the model with its capsules held on their
    /// bones leaves voxels for ([`limbs::grow_missing_limbs`]); returns how
    /// many grew.
    fn grow_limbs(&mut self) -> usize {
        let p = self.params;
        let mut probe = self.model.clone();
        measure_shapes_with(
            &mut probe,
            self.data,
            &self.poses,
            &self.sample,
            true,
            p.grow_persistent_share,
            p.fit.ray_tolerance_voxels,
        );
        limbs::grow_missing_limbs(
            &probe,
            &mut self.model,
            &mut self.poses,
            &mut self.seeds,
            self.data,
            &self.sample,
            &limbs::GrowParams::default(),
        )
    }

    /// Merges the joints that never swing by `merge_below_deg` over the
    /// sample frames ([`merge_still_joints`]), every pose and tracking
    /// start alike.
    /// Every joint to its functional centre ([`centres::CentreSearch`]);
    /// shapes are re-measured. A joint that moved by more than half a
    /// voxel, and every joint below it, is measured again on the sample
    /// re-tracked with the moved joints (the poses turned their segments
    /// about the old places), up to [`centres::CentreParams::retracks`]
    /// times: tracking and centring alternate towards a fixed point.
    fn move_to_functional_centres(&mut self, params: &centres::CentreParams) {
        let mut search = centres::CentreSearch::new(&self.model);
        for call in 0..=params.retracks {
            let moves = search.step(
                &mut self.model,
                &self.poses,
                self.data,
                &self.sample,
                params,
            );
            if moves.moved > 0 {
                self.measure_shapes();
            }
            if moves.pending == 0 || call == params.retracks {
                return;
            }
            self.track_sample();
        }
    }

    fn merge_still_joints(&mut self) {
        let before = self.model.joints.clone();
        let mut judged: Vec<Pose> = self.sample.iter().map(|&t| self.poses[t].clone()).collect();
        merge_still_joints(&mut self.model, &mut judged, self.params.merge_below_deg);
        if self.model.joint_count() != before.len() {
            merge_like(&before, &self.model, &mut self.poses);
            let mut init: Vec<Pose> = self.seeds.iter().flatten().cloned().collect();
            merge_like(&before, &self.model, &mut init);
            let mut init = init.into_iter();
            for s in self.seeds.iter_mut().flatten() {
                *s = init.next().expect("one merged pose per seed");
            }
        }
    }

    /// Step 6 and the output: poses refitted on the persistent shapes
    /// ([`refine_on_persistent_shapes`]), the rest pose rebased on the
    /// anchor, joints in depth-first (BVH) order, quality flags.
    fn finish(mut self, fps: f64) -> Tracked {
        refine_on_persistent_shapes(
            &mut self.model,
            self.data,
            &mut self.poses,
            &mut self.fits,
            self.params,
            self.progress,
        );
        let (mut model, mut poses) = (self.model, self.poses);
        rebase(&mut model, &mut poses, self.anchor);
        // Grown limbs were appended: the BVH's joint order from here on.
        let order = model.into_depth_first();
        for p in poses.iter_mut() {
            *p = p.reordered(&order);
        }
        let missing = unsupported_tracks(&model, self.data, &poses, 0.25);
        let quality = (0..poses.len())
            .map(|t| FrameQuality {
                unsolved: self.fits[t].no_data,
                missing_tracks: missing[t].clone(),
                ..FrameQuality::default()
            })
            .collect();
        let motion = motion_of(&model, &poses, fps, quality);
        Tracked {
            model,
            motion,
            fits: self.fits,
        }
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
    // Per frame (frames in parallel): voxels each track explains.
    let counts: Vec<Vec<usize>> = (0..nt)
        .into_par_iter()
        .map(|t| {
            let mut row = vec![0usize; nk];
            let Some(d) = data[t] else { return row };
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
                        row[k] += 1;
                    }
                }
            }
            row
        })
        .collect();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::motion::MotionJoint;
    use crate::sequence::track::body::Capsule;

    /// A torso on the root and an arm (track 0), surface points of both,
    /// or of the torso alone.
    fn torso_and_arm(arm: bool) -> (BodyModel, FrameData) {
        let mut shoulder =
            MotionJoint::new("arm", Some(0), [110.0, 130.0, 0.0], Some([250.0, 0.0, 0.0]));
        shoulder.track_link = Some((0, 0));
        let model = BodyModel {
            joints: vec![MotionJoint::new("root", None, [0.0; 3], None), shoulder],
            capsules: vec![
                Capsule {
                    joint: 0,
                    a: [0.0, -150.0, 0.0],
                    b: [0.0, 150.0, 0.0],
                    ra: 65.0,
                    rb: 65.0,
                },
                Capsule {
                    joint: 1,
                    a: [0.0; 3],
                    b: [250.0, 0.0, 0.0],
                    ra: 30.0,
                    rb: 30.0,
                },
            ],
        };
        let mut points = Vec::new();
        for k in 0..24 {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            for s in 0..15 {
                points.push(Vector3::new(
                    65.0 * a.cos(),
                    -140.0 + 20.0 * s as f64,
                    65.0 * a.sin(),
                ));
                if arm && s < 12 {
                    points.push(Vector3::new(
                        115.0 + 20.0 * s as f64,
                        130.0 + 30.0 * a.cos(),
                        30.0 * a.sin(),
                    ));
                }
            }
        }
        (model, FrameData::new(points, 10.0, Vec::new()))
    }

    #[test]
    fn a_track_without_its_voxels_in_a_frame_is_unsupported_there() {
        let (model, with_arm) = torso_and_arm(true);
        let (_, without) = torso_and_arm(false);
        let data = [Some(&with_arm), Some(&without), Some(&with_arm), None];
        let poses = vec![Pose::rest(2, Vector3::zeros()); 4];
        let missing = unsupported_tracks(&model, &data, &poses, 0.25);
        assert_eq!(missing, vec![vec![], vec![0], vec![], vec![0]]);
    }
}

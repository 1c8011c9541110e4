//! The tracking sweep (step 2): every frame fitted from several starts, forward and backward from the anchor frame.

use super::body::{BodyModel, Pose};
use super::fit::{data_cost, data_cost_with_nearest, fit_pose_knowing, FitParams, FrameData};
use super::{fit, FrameFit};
use crate::progress::Progress;
use nalgebra::Vector3;
use rayon::prelude::*;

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
    track_poses_staged(model, data, seeds, anchor, params, progress, "track")
}

/// [`track_poses_observed`], reporting to `progress` as `stage`.
pub(super) fn track_poses_staged(
    model: &BodyModel,
    data: &[Option<&FrameData>],
    seeds: &[Option<Pose>],
    anchor: usize,
    params: &FitParams,
    progress: &Progress,
    stage: &str,
) -> (Vec<Pose>, Vec<FrameFit>) {
    let nt = data.len();
    progress.begin(stage, nt);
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
        progress.tick(stage, nt);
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
        // Ranking finds every voxel's nearest capsule at each start; the
        // fits from the two best begin with those.
        let mut ranked: Vec<(f64, Pose, bool, Vec<u16>)> = starts
            .into_par_iter()
            .map(|(s, r)| {
                let (cost, _, near) = data_cost_with_nearest(
                    model,
                    &model.world(&s),
                    d,
                    params.sigma_voxels,
                    params.ray_tolerance_voxels,
                );
                (cost, s, r, near)
            })
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        ranked.truncate(2);
        let fit_from = |s: &Pose, near: &[u16]| {
            fit_pose_knowing(
                model,
                &chains,
                d,
                s,
                prediction.as_ref(),
                params,
                Some(near),
            )
        };
        let results: Vec<(fit::FitResult, bool)> = match ranked.as_slice() {
            [(_, a, ra, na), (_, b, rb, nb)] => {
                let (x, y) = rayon::join(|| fit_from(a, na), || fit_from(b, nb));
                vec![(x, *ra), (y, *rb)]
            }
            _ => ranked
                .iter()
                .map(|(_, s, r, n)| (fit_from(s, n), *r))
                .collect(),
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

//! The pose fit of one frame: robust Levenberg–Marquardt with analytic
//! Jacobians.
//!
//! **Objective.** For every surface voxel centre `x_i` (a voxel with an
//! empty 6-neighbour), its signed distance to the union of the capsules,
//! `r_i = min_c (|x_i - q_c(x_i)| - R_c(s))` in voxels (`q_c` the closest
//! axis point, `R_c` the radius there), under the Geman–McClure loss
//! `rho(r) = r^2 / (1 + r^2 / sigma^2)`. The term is one-sided (each voxel
//! is explained by its nearest capsule), so a voxel where two parts touch
//! is explained by either, and ghosts, flipped voxels and a held object
//! are outliers with weights near zero instead of attractors. A temporal
//! prior `lambda |delta - g|^2` pulls every joint's rotation (and the root
//! position) toward a prediction; it also holds the twist of a capsule
//! about its own axis, which its voxels leave free.
//!
//! **Parameters.** A step is the root translation `tau` and one small
//! world-frame rotation vector `delta_j` per joint, applied to that joint's
//! local rotation (`L_j <- exp(W_p^T delta_j) L_j`), which turns the whole
//! subtree about the joint's centre `c_j`. A point `p` carried by joint `k`
//! then moves by `tau + sum_{j in chain(k)} delta_j x (p - c_j)`; moving
//! the capsule so is moving the voxel by the opposite, so the residual's
//! Jacobian blocks are `-g / s` for `tau` and `(g x (x - c_j)) / s` for
//! `delta_j`, `s` the voxel size and `g` the unit normal `n` from the axis
//! to the voxel.
//!
//! On a tapered capsule the exact gradient of the signed distance is
//! `n - R' ab / |ab|^2` (`R'` the taper `R_b - R_a`) where the closest axis
//! point is inside the segment. The fit deliberately uses `n` alone: the
//! exact term lets the fit slide a capsule along its own axis to match
//! its measured taper, which tells nothing about the pose. Measured: with
//! the exact term the real-motion report's mean leaf error rose from 2.36
//! to 2.54 voxels and the presets met their goals in 5 runs of 28 instead
//! of 7. Steps are still accepted only when the true robust cost falls.
//!
//! **Cost per linearisation.** Every block is linear in the 6-vector
//! `phi = (g, g x x) / s`, so points are summed per carrying joint into
//! `sum w phi phi^T` and the normal equations assembled per joint; and
//! each point searches only the capsules listed for it as possibly nearest
//! (`Candidates`), relisted when the model has moved too far for the
//! lists to stay exact.
//!
//! (Graduated non-convexity, widening sigma at the start, was tried and
//! dropped: at 4 sigma a ghost blob beside a hand is an inlier and drags
//! it off; the tracker's several starts do the work of a wide basin.)
//!
//! Iteratively reweighted: the weights `w_i = 1 / (1 + r_i^2/sigma^2)^2` and
//! the nearest capsules are re-picked at every linearisation; a step is
//! kept only when the robust cost falls (LM damping otherwise grows).

use super::body::{segment_parameter, BodyModel, Pose, WorldPose};
use nalgebra::{DMatrix, DVector, Matrix3x6, Matrix6, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Parameters of the per-frame fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitParams {
    /// Geman–McClure scale (voxels); default 2.
    pub sigma_voxels: f64,
    /// Weight of the temporal prior on each joint rotation, in units of
    /// the mean per-voxel data cost per radian²; default 0.2 (a joint 0.1
    /// rad off its prediction costs as much as 0.002 voxel² on every
    /// voxel). It holds the twists the capsules leave free (the root's
    /// about a spine: 0.05 let a jumping-jack root drift 3 degrees).
    pub rotation_prior: f64,
    /// Weight of the temporal prior on the root position, per voxel² of
    /// offset; default 0.01.
    pub translation_prior: f64,
    /// Levenberg–Marquardt iterations at most; default 12.
    pub max_iterations: usize,
    /// On a carved frame ([`RayGroups`]), only the surface voxels within
    /// this many voxels of the nearest to the model on one of their camera
    /// rays count in the data term; default 1. `None` counts every voxel
    /// (as on a scanned frame).
    #[serde(default = "default_ray_tolerance")]
    pub ray_tolerance_voxels: Option<f64>,
}

fn default_ray_tolerance() -> Option<f64> {
    Some(1.0)
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            sigma_voxels: 2.0,
            rotation_prior: 0.2,
            translation_prior: 0.01,
            max_iterations: 12,
            ray_tolerance_voxels: default_ray_tolerance(),
        }
    }
}

impl FitParams {
    /// Checks every parameter; the message names the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !pos(self.sigma_voxels) {
            return Err(format!(
                "sigma must be finite and > 0 voxels, got {}",
                crate::text::num(self.sigma_voxels)
            ));
        }
        if !nonneg(self.rotation_prior) || !nonneg(self.translation_prior) {
            return Err("prior weights must be finite and >= 0".into());
        }
        if let Some(t) = self.ray_tolerance_voxels {
            if !nonneg(t) {
                return Err(format!(
                    "ray_tolerance_voxels must be finite and >= 0, got {}",
                    crate::text::num(t)
                ));
            }
        }
        if self.max_iterations == 0 || self.max_iterations > 1000 {
            return Err(format!(
                "max_iterations must be in 1..=1000, got {}",
                self.max_iterations
            ));
        }
        Ok(())
    }
}

/// The surface voxels of one frame, ready for fitting.
#[derive(Debug, Clone, Default)]
pub struct FrameData {
    /// Surface voxel centres (mm).
    pub points: Vec<Vector3<f64>>,
    /// Voxel size (mm).
    pub voxel_size: f64,
    /// Optical centres (mm) of the cameras that carved the frame, in the
    /// points' frame; empty for a scanned volume.
    pub viewpoints: Vec<Vector3<f64>>,
    /// The cameras' rays through the points (empty for a scanned volume):
    /// see [`RayGroups`].
    pub rays: RayGroups,
}

impl FrameData {
    /// The data of surface voxel centres `points`; with `viewpoints`, also
    /// their [`RayGroups`].
    pub fn new(
        points: Vec<Vector3<f64>>,
        voxel_size: f64,
        viewpoints: Vec<Vector3<f64>>,
    ) -> FrameData {
        let rays = RayGroups::build(&points, &viewpoints, voxel_size);
        FrameData {
            points,
            voxel_size,
            viewpoints,
            rays,
        }
    }
}

/// The surface voxels of a carved frame grouped by the camera ray they lie
/// on: per camera, the points whose directions from its centre fall in one
/// bin one voxel wide at the subject's distance.
///
/// A carved hull is larger than the body (the wedges that few cameras
/// cannot carve away), so "every surface voxel lies on the model" pulls
/// the model into the phantom volume. What the images do say is that
/// every silhouette pixel's ray meets the body: **one** point of each
/// ray's stretch of hull surface is on the body, not all. With groups, a
/// surface voxel counts in the data term only if it is, on at least one
/// of its rays, the point nearest the model or within a voxel of it
/// (`|r_i| ≤ min_{k ∈ ray} |r_k| + 1`, [`FitParams::ray_tolerance_voxels`]):
/// a phantom facet voxel, whose ray also touches the real body's contour,
/// then costs nothing, while on a hull close to the body (many cameras)
/// nearly every voxel still counts. This is exact for the rays that graze
/// the hull (a silhouette's contour, where the body touches the hull's
/// surface); a ray that crosses the hull meets the body inside it, so its
/// nearest surface voxel overstates its distance (the exact term, the
/// distance of the ray's line to the capsules, is not implemented).
/// Stored as CSR:
/// ray `g` holds `members[start[g]..start[g + 1]]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RayGroups {
    /// Offsets into `members`, one more than there are rays (or empty).
    pub start: Vec<u32>,
    /// Point indices, ray after ray.
    pub members: Vec<u32>,
}

impl RayGroups {
    /// Groups `points` by ray from every viewpoint (none without
    /// viewpoints). A viewpoint's bins are square in its gnomonic image
    /// about the direction of the points' centroid, `voxel / distance`
    /// wide; points behind a viewpoint are left out of its rays.
    pub fn build(points: &[Vector3<f64>], viewpoints: &[Vector3<f64>], voxel: f64) -> RayGroups {
        let mut g = RayGroups::default();
        if points.is_empty() || viewpoints.is_empty() {
            return g;
        }
        let centroid = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
        g.start.push(0);
        let mut bins: std::collections::HashMap<(i64, i64), Vec<u32>> =
            std::collections::HashMap::new();
        for c in viewpoints {
            let axis = centroid - c;
            let dist = axis.norm();
            if dist.is_nan() || dist <= voxel {
                continue;
            }
            let e0 = axis / dist;
            let helper = if e0.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let e1 = e0.cross(&helper).normalize();
            let e2 = e0.cross(&e1);
            let bin = voxel / dist;
            bins.clear();
            for (i, x) in points.iter().enumerate() {
                let u = x - c;
                let z = u.dot(&e0);
                if z <= 0.0 {
                    continue;
                }
                let key = (
                    (u.dot(&e1) / z / bin).floor() as i64,
                    (u.dot(&e2) / z / bin).floor() as i64,
                );
                bins.entry(key).or_default().push(i as u32);
            }
            let mut keys: Vec<_> = bins.keys().copied().collect();
            keys.sort_unstable();
            for k in keys {
                g.members.extend_from_slice(&bins[&k]);
                g.start.push(g.members.len() as u32);
            }
        }
        if g.members.is_empty() {
            g.start.clear();
        }
        g
    }

    /// Number of rays.
    pub fn len(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    /// No rays (a scanned frame).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Per point, its weight in the data term (1 or 0), and the number of
/// terms: every point, or with `rays`, the points within `tolerance`
/// voxels of the smallest `|r|` on at least one of their rays (the point
/// nearest the model, and the points a voxel's quantisation cannot tell
/// from it).
pub(crate) fn term_weights(
    residuals: &[f64],
    rays: Option<&RayGroups>,
    tolerance: f64,
) -> (Vec<f64>, f64) {
    match rays {
        Some(g) if !g.is_empty() => {
            let mut w = vec![0.0; residuals.len()];
            for k in 0..g.len() {
                let members = &g.members[g.start[k] as usize..g.start[k + 1] as usize];
                let best = members
                    .iter()
                    .map(|&i| residuals[i as usize].abs())
                    .fold(f64::INFINITY, f64::min);
                for &i in members {
                    if residuals[i as usize].abs() <= best + tolerance {
                        w[i as usize] = 1.0;
                    }
                }
            }
            let n = w.iter().sum::<f64>();
            (w, n)
        }
        _ => (vec![1.0; residuals.len()], residuals.len() as f64),
    }
}

/// Outcome of one fit.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// The fitted pose.
    pub pose: Pose,
    /// Mean robust data cost per voxel (voxels²); lower is better.
    pub cost: f64,
    /// Share of surface voxels within one voxel of the model's surface.
    pub coverage: f64,
    /// Iterations taken.
    pub iterations: usize,
}

/// Per-capsule quantities of one linearisation.
struct Axis {
    a: Vector3<f64>,
    ab: Vector3<f64>,
    ab2: f64,
    ra: f64,
    dr: f64,
    centre: Vector3<f64>,
    /// Half the axis length plus the larger radius: no point of the
    /// capsule is farther than this from `centre`.
    slack: f64,
    joint: usize,
}

fn axes(model: &BodyModel, world: &WorldPose) -> Vec<Axis> {
    model
        .capsule_axes(world)
        .into_iter()
        .zip(&model.capsules)
        .map(|((a, b), c)| {
            let ab = b - a;
            Axis {
                a,
                ab,
                ab2: ab.norm_squared(),
                ra: c.ra,
                dr: c.rb - c.ra,
                centre: (a + b) * 0.5,
                slack: ab.norm() * 0.5 + c.ra.max(c.rb),
                joint: c.joint,
            }
        })
        .collect()
}

/// Signed distance (mm) of `x` to the union of capsules: (distance,
/// capsule, closest axis point). `hint` is tried first and prunes the rest
/// by their bounding spheres; ties go to the lower index.
#[inline]
fn nearest(x: &Vector3<f64>, axes: &[Axis], hint: usize) -> (f64, usize, Vector3<f64>) {
    let eval = |c: &Axis| signed_distance(x, c);
    let h = hint.min(axes.len() - 1);
    let (mut best, mut q_best) = eval(&axes[h]);
    let mut best_c = h;
    for (i, c) in axes.iter().enumerate() {
        if i == h {
            continue;
        }
        // The signed distance is at least |x - centre| - slack: skip
        // the capsule when that cannot beat `best` (squared, no root).
        let t = best + c.slack;
        if t <= 0.0 || (x - c.centre).norm_squared() >= t * t {
            continue;
        }
        let (d, q) = eval(c);
        // Ties go to the lower index, as in a plain scan over the capsules.
        if d < best || (d == best && i < best_c) {
            best = d;
            best_c = i;
            q_best = q;
        }
    }
    (best, best_c, q_best)
}

/// The capsules that can be nearest to each point while the model stays
/// near the pose they were listed at.
///
/// A capsule's signed distance at `x` lies between `e - r_max` and
/// `e - r_min`, `e` the distance from `x` to its axis segment. At listing,
/// with `h` the nearest capsule, point `x` keeps every capsule `c` with
/// `e_c - r_max,c <= e_h - r_min,h + margin`. If no axis end has moved by
/// more than `delta` since (so no segment point has, and every `e` has
/// changed by at most `delta`), a capsule left out is still farther than
/// the nearest while `2 delta < margin`: the search over the short list is
/// exact, and the lists are rebuilt when a step moves the model farther.
struct Candidates {
    /// Capsule axis ends at listing.
    ends: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// `list[start[i]..start[i + 1]]`: point `i`'s capsules, nearest first.
    start: Vec<u32>,
    list: Vec<u16>,
    margin: f64,
}

impl Candidates {
    fn new(margin: f64) -> Candidates {
        Candidates {
            ends: Vec::new(),
            start: Vec::new(),
            list: Vec::new(),
            margin,
        }
    }

    /// Lists again unless every capsule of `ax` is within `margin / 2` of
    /// where it was listed.
    fn refresh(&mut self, ax: &[Axis], points: &[Vector3<f64>]) {
        self.refresh_knowing(ax, points, None)
    }

    /// [`Candidates::refresh`], given each point's nearest capsule at `ax`
    /// when known (`nearest[i]`, as [`nearest`] finds it in scan order).
    fn refresh_knowing(&mut self, ax: &[Axis], points: &[Vector3<f64>], known: Option<&[u16]>) {
        let known = known.filter(|k| k.len() == points.len());
        let valid = self.ends.len() == ax.len()
            && self.start.len() == points.len() + 1
            && ax.iter().zip(&self.ends).all(|(c, (a0, b0))| {
                let m = (c.a - a0).norm().max((c.a + c.ab - b0).norm());
                2.0 * m < self.margin
            });
        if valid {
            return;
        }
        debug_assert!(ax.len() <= usize::from(u16::MAX));
        self.ends = ax.iter().map(|c| (c.a, c.a + c.ab)).collect();
        self.start.clear();
        self.list.clear();
        self.start.push(0);
        let axis_distance = |x: &Vector3<f64>, c: &Axis| {
            let s = segment_parameter(x, &c.a, &c.ab, c.ab2);
            (x - (c.a + c.ab * s)).norm()
        };
        let mut hint = 0;
        for (i, x) in points.iter().enumerate() {
            let h = match known {
                Some(k) => k[i] as usize,
                None => nearest(x, ax, hint).1,
            };
            hint = h;
            self.list.push(h as u16);
            let c = &ax[h];
            let reach = axis_distance(x, c) - c.ra.min(c.ra + c.dr) + self.margin;
            for (i, a) in ax.iter().enumerate() {
                if i == h {
                    continue;
                }
                // `|x - centre| - slack` is a lower bound of `e - r_max`.
                let t = reach + a.slack;
                if t <= 0.0 || (x - a.centre).norm_squared() >= t * t {
                    continue;
                }
                if axis_distance(x, a) - a.ra.max(a.ra + a.dr) <= reach {
                    self.list.push(i as u16);
                }
            }
            self.start.push(self.list.len() as u32);
        }
    }

    /// The nearest capsule to point `i` (`x`): as [`nearest`].
    #[inline]
    fn nearest(&self, i: usize, x: &Vector3<f64>, ax: &[Axis]) -> (f64, usize, Vector3<f64>) {
        let list = &self.list[self.start[i] as usize..self.start[i + 1] as usize];
        let mut best_c = list[0] as usize;
        let (mut best, mut q_best) = signed_distance(x, &ax[best_c]);
        for &c in &list[1..] {
            let (d, q) = signed_distance(x, &ax[c as usize]);
            if d < best || (d == best && (c as usize) < best_c) {
                (best, best_c, q_best) = (d, c as usize, q);
            }
        }
        (best, best_c, q_best)
    }
}

/// Signed distance (mm) of `x` to one capsule, and the closest axis point.
#[inline]
fn signed_distance(x: &Vector3<f64>, c: &Axis) -> (f64, Vector3<f64>) {
    let s = segment_parameter(x, &c.a, &c.ab, c.ab2);
    let q = c.a + c.ab * s;
    ((x - q).norm() - (c.ra + c.dr * s), q)
}

/// The nearest capsule (index into `model.capsules`) and the signed
/// distance (mm) to it of every point at `world`: the exact minimum over
/// the capsules, pruned by their bounding spheres (points in scan order
/// start from the previous point's nearest). Empty if the model has no
/// capsules.
pub fn nearest_capsules(
    model: &BodyModel,
    world: &WorldPose,
    points: &[Vector3<f64>],
) -> Vec<(f64, usize)> {
    let ax = axes(model, world);
    if ax.is_empty() {
        return Vec::new();
    }
    let mut hint = 0;
    points
        .iter()
        .map(|x| {
            let (d, c, _) = nearest(x, &ax, hint);
            hint = c;
            (d, c)
        })
        .collect()
}

/// Robust data cost per point at `world`, and the share of points within
/// one voxel of the model's surface. Points come in scan order, so each
/// point's search starts from the previous point's nearest capsule.
pub fn data_cost(
    model: &BodyModel,
    world: &WorldPose,
    data: &FrameData,
    sigma_voxels: f64,
    ray_tolerance: Option<f64>,
) -> (f64, f64) {
    let (cost, coverage, _) =
        data_cost_with_nearest(model, world, data, sigma_voxels, ray_tolerance);
    (cost, coverage)
}

/// [`data_cost`] and every point's nearest capsule (empty without
/// capsules), which a fit from the same pose can start from
/// ([`fit_pose_knowing`]) instead of finding them again.
pub fn data_cost_with_nearest(
    model: &BodyModel,
    world: &WorldPose,
    data: &FrameData,
    sigma_voxels: f64,
    ray_tolerance: Option<f64>,
) -> (f64, f64, Vec<u16>) {
    let ax = axes(model, world);
    if ax.is_empty() {
        return (0.0, 0.0, Vec::new());
    }
    debug_assert!(ax.len() <= usize::from(u16::MAX));
    let inv = 1.0 / data.voxel_size;
    let mut hint = 0;
    let mut near = Vec::with_capacity(data.points.len());
    let r: Vec<f64> = data
        .points
        .iter()
        .map(|x| {
            let (d, c, _) = nearest(x, &ax, hint);
            hint = c;
            near.push(c as u16);
            d * inv
        })
        .collect();
    let (cost, coverage) = cost_and_coverage(&r, data, sigma_voxels, ray_tolerance);
    (cost, coverage, near)
}

/// Robust cost per term and the share of terms within one voxel of the
/// model, from the points' residuals `r` (voxels).
fn cost_and_coverage(
    r: &[f64],
    data: &FrameData,
    sigma_voxels: f64,
    ray_tolerance: Option<f64>,
) -> (f64, f64) {
    let s2 = sigma_voxels * sigma_voxels;
    let (w, n) = term_weights(
        r,
        ray_tolerance.map(|_| &data.rays),
        ray_tolerance.unwrap_or(0.0),
    );
    let (mut cost, mut covered) = (0.0, 0.0);
    for (r, w) in r.iter().zip(&w) {
        cost += w * r * r / (1.0 + r * r / s2);
        if r.abs() <= 1.0 {
            covered += w;
        }
    }
    let n = n.max(1.0);
    (cost / n, covered / n)
}

/// The prior's target step for every parameter block at `pose`: the
/// translation and rotation vectors that would carry `pose` onto `prior`.
fn prior_targets(
    pose: &Pose,
    world: &WorldPose,
    prior: &Pose,
    model: &BodyModel,
) -> Vec<Vector3<f64>> {
    let mut g = Vec::with_capacity(1 + pose.local.len());
    g.push(prior.root - pose.root);
    for (j, mj) in model.joints.iter().enumerate() {
        let diff = (prior.local[j] * pose.local[j].inverse()).scaled_axis();
        g.push(match mj.parent {
            Some(p) => world.rotations[p] * diff,
            None => diff,
        });
    }
    g
}

/// The Gauss–Newton system of the fit at one pose.
struct Linearised {
    /// `J^T W J` (with the prior's diagonal).
    h: DMatrix<f64>,
    /// `-J^T W r` (with the prior's pull).
    b: DVector<f64>,
    /// Total cost: the data term's and the prior's.
    cost: f64,
    /// The data term alone (mean robust cost per term, as [`data_cost`]).
    data_cost: f64,
    /// The share of terms within one voxel of the model's surface.
    coverage: f64,
}

/// Builds the Gauss–Newton system at `pose` over the data term and the
/// prior.
fn linearise(
    model: &BodyModel,
    chains: &[Vec<usize>],
    pose: &Pose,
    data: &FrameData,
    prior: Option<&Pose>,
    params: &FitParams,
    cands: &mut Candidates,
) -> Linearised {
    let nj = model.joints.len();
    let np = 3 + 3 * nj;
    let world = model.world(pose);
    let ax = axes(model, &world);
    let inv = 1.0 / data.voxel_size;
    let s2 = params.sigma_voxels * params.sigma_voxels;
    // Every Jacobian block of a point is linear in one 6-vector
    // `phi = (g, g x x) / s` (`g` the unit normal): the
    // root's is `-g / s` and joint `j`'s is
    // `(g x (x - c_j)) / s = [c_j]x g / s + (g x x) / s`. So the points
    // are summed per carrying joint into `M = sum w phi phi^T` and
    // `g = sum w r phi` (6x6 and 6), and the blocks of `J^T W J` are
    // assembled once per joint at the end: O(36) per point instead of
    // O(chain^2).
    let mut moments = vec![Matrix6::<f64>::zeros(); nj];
    let mut forces = vec![Vector6::<f64>::zeros(); nj];
    let (mut cost, mut covered) = (0.0, 0.0);
    cands.refresh(&ax, &data.points);
    let near: Vec<(f64, usize, Vector3<f64>)> = data
        .points
        .iter()
        .enumerate()
        .map(|(i, x)| cands.nearest(i, x, &ax))
        .collect();
    let residuals: Vec<f64> = near.iter().map(|n| n.0 * inv).collect();
    let (terms, n_terms) = term_weights(
        &residuals,
        params.ray_tolerance_voxels.map(|_| &data.rays),
        params.ray_tolerance_voxels.unwrap_or(0.0),
    );
    for (i, x) in data.points.iter().enumerate() {
        let wt = terms[i];
        if wt == 0.0 {
            continue;
        }
        let (_, c, q) = near[i];
        let diff = x - q;
        let dist = diff.norm();
        let r = residuals[i];
        let rr = r * r;
        cost += wt * rr / (1.0 + rr / s2);
        if r.abs() <= 1.0 {
            covered += wt;
        }
        if dist < 1e-9 {
            continue;
        }
        let w = wt / ((1.0 + rr / s2) * (1.0 + rr / s2));
        // The unit normal stands for the signed distance's gradient: the
        // taper's slope along the axis is left out (see the module doc).
        let g = diff * (inv / dist);
        let m = g.cross(x);
        let phi = Vector6::new(g.x, g.y, g.z, m.x, m.y, m.z);
        let k = ax[c].joint;
        moments[k].ger(w, &phi, &phi, 1.0);
        forces[k].axpy(w * r, &phi, 1.0);
    }
    let mut h = DMatrix::<f64>::zeros(np, np);
    let mut b = DVector::<f64>::zeros(np);
    // Block maps `A` with `J_block = A phi`: `[-I 0]` for the root
    // translation, `[[c_j]x I]` for joint `j`.
    let map = |j: Option<usize>| -> Matrix3x6<f64> {
        let mut a = Matrix3x6::<f64>::zeros();
        match j {
            None => a.fixed_view_mut::<3, 3>(0, 0).fill_with_identity(),
            Some(j) => {
                a.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&world.positions[j].cross_matrix());
                a.fixed_view_mut::<3, 3>(0, 3).fill_with_identity();
            }
        }
        if j.is_none() {
            a.neg_mut();
        }
        a
    };
    let mut blocks: Vec<(usize, Matrix3x6<f64>)> = Vec::with_capacity(16);
    for k in 0..nj {
        if forces[k] == Vector6::zeros() && moments[k] == Matrix6::zeros() {
            continue;
        }
        blocks.clear();
        blocks.push((0, map(None)));
        for &j in &chains[k] {
            blocks.push((3 + 3 * j, map(Some(j))));
        }
        for (bi, (i0, ai)) in blocks.iter().enumerate() {
            let am = ai * moments[k];
            let gi = ai * forces[k];
            for v in 0..3 {
                b[i0 + v] -= gi[v];
            }
            for (k0, ak) in &blocks[bi..] {
                let blk = am * ak.transpose();
                let mut view = h.fixed_view_mut::<3, 3>(*i0, *k0);
                view += blk;
            }
        }
    }
    // Mirror the upper block triangle (blocks come in increasing
    // parameter order along a chain).
    for i in 0..np {
        for k in 0..i {
            h[(i, k)] = h[(k, i)];
        }
    }
    // Averaged over terms: the prior weights stay comparable across
    // voxel counts.
    let n = n_terms.max(1.0);
    h /= n;
    b /= n;
    cost /= n;
    let data_cost = cost;
    if let Some(prior) = prior {
        let g = prior_targets(pose, &world, prior, model);
        for (blk, gv) in g.iter().enumerate() {
            let (lam, gv) = if blk == 0 {
                (params.translation_prior * inv * inv, *gv)
            } else {
                (params.rotation_prior, *gv)
            };
            for k in 0..3 {
                h[(3 * blk + k, 3 * blk + k)] += lam;
                b[3 * blk + k] += lam * gv[k];
            }
            cost += lam * gv.norm_squared();
        }
    }
    Linearised {
        h,
        b,
        cost,
        data_cost,
        coverage: covered / n,
    }
}

/// Applies a step to `pose`.
fn apply(model: &BodyModel, pose: &Pose, step: &DVector<f64>) -> Pose {
    let world = model.world(pose);
    let mut out = pose.clone();
    out.root += Vector3::new(step[0], step[1], step[2]);
    for (j, mj) in model.joints.iter().enumerate() {
        let d = Vector3::new(step[3 + 3 * j], step[4 + 3 * j], step[5 + 3 * j]);
        let local = match mj.parent {
            Some(p) => world.rotations[p].inverse() * d,
            None => d,
        };
        out.local[j] = UnitQuaternion::from_scaled_axis(local) * pose.local[j];
    }
    out
}

/// Capsules are listed as candidates per point within this many voxels of
/// the nearest (so the list stays exact until a capsule moves by half), at
/// least.
const CANDIDATE_MARGIN_VOXELS: f64 = 2.0;

/// A fit lists candidates within this share of the body's span (the
/// diagonal of its capsule ends' bounding box) when that is more: a fit's
/// steps scale with the body, not with the voxels, and a margin too small
/// for them rebuilds the lists at every step. Any margin gives the same
/// nearest capsules, so the output does not change. For a human (span
/// about 2 m, 60 mm) the one-core fit (`cargo bench --bench track`,
/// median of four alternating runs) went from 32.6 to 21.4 ms at 10 mm and
/// stayed at 2.7 ms at 20 mm, where 2 voxels are 40 mm.
const CANDIDATE_MARGIN_OF_SPAN: f64 = 0.03;

/// The candidate margin (mm) of a fit of `model` from `pose`.
fn candidate_margin(model: &BodyModel, pose: &Pose, voxel_size: f64) -> f64 {
    let floor = CANDIDATE_MARGIN_VOXELS * voxel_size;
    let ends = model.capsule_axes(&model.world(pose));
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for (a, b) in &ends {
        lo = lo.inf(a).inf(b);
        hi = hi.sup(a).sup(b);
    }
    let m = CANDIDATE_MARGIN_OF_SPAN * (hi - lo).norm();
    if m.is_finite() {
        m.max(floor)
    } else {
        floor
    }
}

/// Fits `model` to `data` from `start`, with an optional temporal prior.
pub fn fit_pose(
    model: &BodyModel,
    chains: &[Vec<usize>],
    data: &FrameData,
    start: &Pose,
    prior: Option<&Pose>,
    params: &FitParams,
) -> FitResult {
    fit_pose_knowing(model, chains, data, start, prior, params, None)
}

/// [`fit_pose`], given every point's nearest capsule at `start` when known
/// (from [`data_cost_with_nearest`] at the same pose): the same result,
/// one search over the capsules fewer.
pub fn fit_pose_knowing(
    model: &BodyModel,
    chains: &[Vec<usize>],
    data: &FrameData,
    start: &Pose,
    prior: Option<&Pose>,
    params: &FitParams,
    start_nearest: Option<&[u16]>,
) -> FitResult {
    let mut pose = start.clone();
    let mut iterations = 0;
    if data.points.is_empty() || model.capsules.is_empty() {
        let world = model.world(&pose);
        let (cost, coverage) = data_cost(
            model,
            &world,
            data,
            params.sigma_voxels,
            params.ray_tolerance_voxels,
        );
        return FitResult {
            pose,
            cost,
            coverage,
            iterations,
        };
    }
    let mut cands = Candidates::new(candidate_margin(model, &pose, data.voxel_size));
    if let Some(known) = start_nearest {
        cands.refresh_knowing(&axes(model, &model.world(&pose)), &data.points, Some(known));
    }
    let mut lin = linearise(model, chains, &pose, data, prior, params, &mut cands);
    let mut mu = 1e-4;
    while iterations < params.max_iterations {
        iterations += 1;
        let mut damped = lin.h.clone();
        for i in 0..damped.nrows() {
            damped[(i, i)] += mu * (lin.h[(i, i)] + 1e-6);
        }
        let Some(chol) = damped.cholesky() else {
            mu *= 10.0;
            continue;
        };
        let step = chol.solve(&lin.b);
        let trial = apply(model, &pose, &step);
        // The trial's linearisation carries its cost: one pass over the
        // voxels per iteration.
        let trial_lin = linearise(model, chains, &trial, data, prior, params, &mut cands);
        if trial_lin.cost < lin.cost {
            let gain = lin.cost - trial_lin.cost;
            pose = trial;
            lin = trial_lin;
            mu = (mu / 3.0).max(1e-7);
            if gain < 1e-4 * lin.cost.max(1e-9) || step.norm() < 1e-6 {
                break;
            }
        } else {
            mu *= 4.0;
            if mu > 1e4 {
                break;
            }
        }
    }
    // The data term alone at the fitted pose, and its coverage.
    // (kept from its linearisation, which summed them in the same order).
    FitResult {
        pose,
        cost: lin.data_cost,
        coverage: lin.coverage,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::motion::MotionJoint;

    /// A bent three-link chain with a capsule per link (optionally
    /// tapered), and points on a grid around it (every 7 mm in a box that holds the chain).
    fn chain(tapered: bool) -> (BodyModel, Vec<Vec<usize>>, FrameData, Pose) {
        let j = |name: &str, parent, offset, end| MotionJoint {
            name: String::from(name),
            parent,
            offset,
            end_site: end,
            track_link: None,
        };
        let joints = vec![
            j("root", None, [0.0; 3], None),
            j("a", Some(0), [100.0, 0.0, 0.0], None),
            j("b", Some(1), [80.0, 30.0, 0.0], Some([60.0, -20.0, 10.0])),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 18.0);
        // Tapered, some wider at the far end and some at the near end.
        for (i, c) in model.capsules.iter_mut().enumerate().filter(|_| tapered) {
            c.ra = 10.0 + 9.0 * i as f64;
            c.rb = 30.0 - 8.0 * i as f64;
        }
        let chains = model.chains();
        let mut points = Vec::new();
        for x in -40..=40 {
            for y in -10..=10 {
                for z in -6..=6 {
                    points.push(Vector3::new(x as f64, y as f64, z as f64) * 7.0);
                }
            }
        }
        let pose = Pose {
            root: Vector3::new(5.0, -3.0, 2.0),
            local: vec![
                UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.2, -0.1)),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.5)),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.0)),
            ],
        };
        let data = FrameData {
            points,
            voxel_size: 10.0,
            viewpoints: Vec::new(),
            rays: Default::default(),
        };
        (model, chains, data, pose)
    }

    /// A ball of radius 60 mm 3 m in front of a camera at the origin,
    /// and per ray through it three points: where the ray meets the ball
    /// and 20 and 40 mm farther on (the phantom stretch of a hull).
    fn ball_and_rays() -> (BodyModel, FrameData) {
        let joints = vec![MotionJoint {
            name: "ball".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        }];
        let mut model = BodyModel::with_link_capsules(joints, 60.0);
        model.capsules = vec![super::super::body::Capsule {
            joint: 0,
            a: [0.0, 0.0, 3000.0],
            b: [0.0, 0.0, 3000.0],
            ra: 60.0,
            rb: 60.0,
        }];
        let voxel = 10.0;
        let c = Vector3::zeros();
        // Rays at the centres of the bins of a block about the axis that
        // covers the ball's image; those that miss it carry no point.
        let mut first = Vec::new();
        let mut dirs = Vec::new();
        for i in -8..8 {
            for j in -8..8 {
                dirs.push(Vector3::new(i as f64, j as f64, 0.0));
            }
        }
        // The points' centroid sits on the axis (the block is symmetric),
        // at a distance the bins are measured from; iterate it once.
        let mut dist = 3000.0;
        let mut points = Vec::new();
        for _ in 0..3 {
            let bin = voxel / dist;
            points.clear();
            first.clear();
            for d in &dirs {
                let ray = Vector3::new((d.x + 0.5) * bin, (d.y + 0.5) * bin, 1.0).normalize();
                // |c + t ray - centre| = 60 at the nearer root.
                let centre = Vector3::new(0.0, 0.0, 3000.0);
                let b = ray.dot(&(c - centre));
                let disc = b * b - ((c - centre).norm_squared() - 3600.0);
                if disc <= 0.0 {
                    continue;
                }
                let t = -b - disc.sqrt();
                first.push(points.len());
                for extra in [0.0, 20.0, 40.0] {
                    points.push(c + ray * (t + extra));
                }
            }
            let centroid = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
            dist = centroid.norm();
        }
        (model, FrameData::new(points, voxel, vec![c]))
    }

    #[test]
    fn one_residual_per_ray_ignores_the_phantom_stretch_behind_the_body() {
        let (model, data) = ball_and_rays();
        let rays = data.points.len() / 3;
        assert!(rays > 100, "{rays} rays meet the ball");
        assert_eq!(data.rays.len(), rays, "one ray per bin");
        for k in 0..data.rays.len() {
            let m =
                &data.rays.members[data.rays.start[k] as usize..data.rays.start[k + 1] as usize];
            assert_eq!(m.len(), 3, "the three points of a ray share its bin");
        }
        let world = model.world(&Pose::rest(1, Vector3::zeros()));
        let (per_voxel, cov_voxel) = data_cost(&model, &world, &data, 2.0, None);
        // One point per ray (the stretch's points are 2 voxels apart).
        let (per_ray, cov_ray) = data_cost(&model, &world, &data, 2.0, Some(0.0));
        assert!(per_ray < 1e-9, "every ray meets the ball: {per_ray}");
        assert!((cov_ray - 1.0).abs() < 1e-12);
        assert!(
            per_voxel > 0.5,
            "the stretch behind is up to 4 voxels off: {per_voxel}"
        );
        assert!(cov_voxel < 0.6, "{cov_voxel}");
        // Without viewpoints there are no rays and both terms agree.
        let scan = FrameData::new(data.points.clone(), data.voxel_size, Vec::new());
        assert!(scan.rays.is_empty());
        assert_eq!(
            data_cost(&model, &world, &scan, 2.0, Some(1.0)),
            (per_voxel, cov_voxel)
        );
        // A tolerance wider than the stretch counts every point again.
        assert_eq!(
            data_cost(&model, &world, &data, 2.0, Some(10.0)),
            (per_voxel, cov_voxel)
        );
    }

    #[test]
    fn the_ray_fit_puts_the_body_where_every_ray_meets_it() {
        // Started 3 voxels sideways, the per-ray fit moves the ball back
        // onto the rays' nearest points; the per-voxel fit is pulled
        // deeper, into the phantom stretch.
        let (model, data) = ball_and_rays();
        let chains = model.chains();
        let start = Pose::rest(1, Vector3::new(30.0, 0.0, 0.0));
        let fitted = |ray_tolerance_voxels: Option<f64>| {
            let params = FitParams {
                ray_tolerance_voxels,
                max_iterations: 50,
                ..FitParams::default()
            };
            let pose = fit_pose(&model, &chains, &data, &start, None, &params).pose;
            // The ball's centre (the root may turn as well as move).
            model.capsule_axes(&model.world(&pose))[0].0 - Vector3::new(0.0, 0.0, 3000.0)
        };
        // The stretch's points are 2 voxels apart: a tolerance under that
        // keeps only the nearest point of each ray.
        let by_ray = fitted(Some(0.5));
        assert!(by_ray.norm() < 1.0, "per ray: {by_ray:?}");
        let by_voxel = fitted(None);
        assert!(by_voxel.z > 5.0, "per voxel, pulled behind: {by_voxel:?}");
    }

    #[test]
    fn the_candidate_lists_give_the_exact_nearest_capsule() {
        let (model, _, data, pose) = chain(true);
        let floor = CANDIDATE_MARGIN_VOXELS * data.voxel_size;
        let span_margin = candidate_margin(&model, &pose, data.voxel_size);
        assert!(span_margin >= floor);
        // Whatever the margin (the floor, the body's, a wide one), small
        // steps keep the lists, a large one rebuilds them, and every
        // point's nearest capsule and distance are exact.
        for margin in [floor, span_margin, 5.0 * floor] {
            let mut cands = Candidates::new(margin);
            let ax0 = axes(&model, &model.world(&pose));
            cands.refresh(&ax0, &data.points);
            let listed = cands.list.len();
            for (k, scale) in [0.02, 0.05, 0.08, 0.5, 0.01].into_iter().enumerate() {
                let step = DVector::from_fn(12, |i, _| {
                    let v = ((i * 7 + k * 3) % 5) as f64 - 2.0;
                    if i < 3 {
                        v * scale * 10.0
                    } else {
                        v * scale
                    }
                });
                let moved = apply(&model, &pose, &step);
                let ax = axes(&model, &model.world(&moved));
                cands.refresh(&ax, &data.points);
                for (i, x) in data.points.iter().enumerate() {
                    let (d, c, _) = cands.nearest(i, x, &ax);
                    let (d0, c0, _) = nearest(x, &ax, 0);
                    assert!((d - d0).abs() < 1e-9, "point {i} step {k}: {d} vs {d0}");
                    assert!(c == c0 || (d - d0).abs() < 1e-12);
                }
            }
            if margin == floor {
                // The lists are short: most points have one candidate.
                assert!(listed < 2 * data.points.len(), "{listed} candidates");
            }
        }
    }

    #[test]
    fn the_candidate_margin_scales_with_the_body_not_the_voxels() {
        let (model, _, _, pose) = chain(true);
        let ends = model.capsule_axes(&model.world(&pose));
        let pts: Vec<Vector3<f64>> = ends.iter().flat_map(|(a, b)| [*a, *b]).collect();
        let diag = Vector3::from_fn(|k, _| {
            let (lo, hi) = pts
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                    (l.min(p[k]), h.max(p[k]))
                });
            hi - lo
        })
        .norm();
        assert!(diag > 0.0);
        // Fine voxels: 3 % of the body's bounding-box diagonal, the same
        // for any voxel size under it.
        for vs in [1e-3, 1e-2] {
            let m = candidate_margin(&model, &pose, vs);
            assert!(
                (m - CANDIDATE_MARGIN_OF_SPAN * diag).abs() < 1e-9,
                "{m} vs {diag}"
            );
        }
        // Coarse voxels: the floor of 2 voxels.
        let coarse = diag;
        assert_eq!(candidate_margin(&model, &pose, coarse), 2.0 * coarse);
        // A model with no capsules keeps the floor.
        let empty = BodyModel {
            capsules: Vec::new(),
            ..model.clone()
        };
        assert_eq!(candidate_margin(&empty, &pose, 10.0), 20.0);
    }

    #[test]
    fn a_fit_knowing_its_start_nearest_capsules_is_the_same_fit() {
        let (model, chains, data, pose) = chain(true);
        let params = FitParams::default();
        // Start away from the fitted pose so that the fit iterates.
        let mut start = pose.clone();
        start.root += Vector3::new(9.0, -6.0, 4.0);
        start.local[1] = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2) * start.local[1];
        let (cost, coverage, near) = data_cost_with_nearest(
            &model,
            &model.world(&start),
            &data,
            params.sigma_voxels,
            params.ray_tolerance_voxels,
        );
        assert_eq!(
            (cost, coverage),
            data_cost(
                &model,
                &model.world(&start),
                &data,
                params.sigma_voxels,
                params.ray_tolerance_voxels
            )
        );
        assert_eq!(near.len(), data.points.len());
        let plain = fit_pose(&model, &chains, &data, &start, Some(&start), &params);
        let knowing = fit_pose_knowing(
            &model,
            &chains,
            &data,
            &start,
            Some(&start),
            &params,
            Some(&near),
        );
        assert!(plain.iterations > 1);
        assert_eq!(plain.iterations, knowing.iterations);
        assert_eq!(plain.cost, knowing.cost);
        assert_eq!(plain.pose.root, knowing.pose.root);
        assert_eq!(plain.pose.local, knowing.pose.local);
    }

    #[test]
    fn the_gauss_newton_gradient_is_the_robust_cost_gradient() {
        // b = -sum w J r / n and d/dp sum rho(r) / n = 2 sum w r J / n for
        // the Geman-McClure loss, so b = -grad / 2 (no prior). Exact on
        // untapered capsules (on tapered ones the Jacobian leaves the
        // taper's slope out on purpose).
        let (model, chains, data, pose) = chain(false);
        let params = FitParams::default();
        let mut cands = Candidates::new(CANDIDATE_MARGIN_VOXELS * data.voxel_size);
        let lin = linearise(&model, &chains, &pose, &data, None, &params, &mut cands);
        let (h, b, cost) = (lin.h, lin.b, lin.cost);
        let cost_at = |step: &DVector<f64>| {
            let p = apply(&model, &pose, step);
            data_cost(
                &model,
                &model.world(&p),
                &data,
                params.sigma_voxels,
                params.ray_tolerance_voxels,
            )
        };
        // Without a prior the total is the data term, and the data term
        // and coverage it keeps are `data_cost`'s (to the last bit: a fit
        // reports them from its last linearisation).
        let (cost0, coverage0) = cost_at(&DVector::zeros(12));
        assert!((cost - cost0).abs() < 1e-12);
        assert_eq!(lin.data_cost, cost0);
        assert_eq!(lin.coverage, coverage0);
        let cost_at = |step: &DVector<f64>| cost_at(step).0;
        for k in 0..12 {
            let eps = if k < 3 { 1e-4 } else { 1e-6 };
            let mut e = DVector::zeros(12);
            e[k] = eps;
            let plus = cost_at(&e);
            e[k] = -eps;
            let minus = cost_at(&e);
            let numeric = (plus - minus) / (2.0 * eps);
            assert!(
                (numeric + 2.0 * b[k]).abs() < 1e-4 * (1.0 + numeric.abs()),
                "parameter {k}: numeric {numeric}, analytic {}",
                -2.0 * b[k]
            );
        }
        // H is symmetric positive semi-definite.
        assert!((&h - h.transpose()).abs().max() < 1e-9);
        assert!(h.symmetric_eigenvalues().min() > -1e-9);
    }
}

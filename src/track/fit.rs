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
//! then moves by `tau + sum_{j in chain(k)} delta_j x (p - c_j)`, so the
//! residual's Jacobian blocks are `-n / s` for `tau` and
//! `(n x (q - c_j)) / s` for `delta_j` (`n` the unit normal from the axis
//! to the voxel, `s` the voxel size).
//!
//! (Graduated non-convexity, widening sigma at the start, was tried and
//! dropped: at 4 sigma a ghost blob beside a hand is an inlier and drags
//! it off; the tracker's several starts do the work of a wide basin.)
//!
//! Iteratively reweighted: the weights `w_i = 1 / (1 + r_i^2/sigma^2)^2` and
//! the nearest capsules are re-picked at every linearisation; a step is
//! kept only when the robust cost falls (LM damping otherwise grows).

use super::body::{segment_parameter, BodyModel, Pose, WorldPose};
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};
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
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            sigma_voxels: 2.0,
            rotation_prior: 0.2,
            translation_prior: 0.01,
            max_iterations: 12,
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
/// by their bounding spheres.
#[inline]
fn nearest(x: &Vector3<f64>, axes: &[Axis], hint: usize) -> (f64, usize, Vector3<f64>) {
    let eval = |c: &Axis| {
        let s = segment_parameter(x, &c.a, &c.ab, c.ab2);
        let q = c.a + c.ab * s;
        ((x - q).norm() - (c.ra + c.dr * s), q)
    };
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
        if d < best {
            best = d;
            best_c = i;
            q_best = q;
        }
    }
    (best, best_c, q_best)
}

/// Robust data cost per point at `world` (and the nearest capsule of every
/// point in `hints`).
pub fn data_cost(
    model: &BodyModel,
    world: &WorldPose,
    data: &FrameData,
    sigma_voxels: f64,
    hints: &mut [usize],
) -> (f64, f64) {
    let ax = axes(model, world);
    let inv = 1.0 / data.voxel_size;
    let s2 = sigma_voxels * sigma_voxels;
    let (mut cost, mut covered) = (0.0, 0usize);
    for (x, h) in data.points.iter().zip(hints.iter_mut()) {
        let (d, c, _) = nearest(x, &ax, *h);
        *h = c;
        let r = d * inv;
        cost += r * r / (1.0 + r * r / s2);
        covered += usize::from(r.abs() <= 1.0);
    }
    let n = data.points.len().max(1) as f64;
    (cost / n, covered as f64 / n)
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

/// Builds the Gauss–Newton system at `pose`: returns (H, -gradient, total
/// cost) over the data term and the prior.
fn linearise(
    model: &BodyModel,
    chains: &[Vec<usize>],
    pose: &Pose,
    data: &FrameData,
    prior: Option<&Pose>,
    params: &FitParams,
    hints: &mut [usize],
) -> (DMatrix<f64>, DVector<f64>, f64) {
    let nj = model.joints.len();
    let np = 3 + 3 * nj;
    let world = model.world(pose);
    let ax = axes(model, &world);
    let inv = 1.0 / data.voxel_size;
    let s2 = params.sigma_voxels * params.sigma_voxels;
    let mut h = DMatrix::<f64>::zeros(np, np);
    let mut b = DVector::<f64>::zeros(np);
    let mut cost = 0.0;
    let mut blocks: Vec<(usize, Vector3<f64>)> = Vec::with_capacity(16);
    for (x, hint) in data.points.iter().zip(hints.iter_mut()) {
        let (d, c, q) = nearest(x, &ax, *hint);
        *hint = c;
        let diff = x - q;
        let dist = diff.norm();
        let r = d * inv;
        let rr = r * r;
        cost += rr / (1.0 + rr / s2);
        if dist < 1e-9 {
            continue;
        }
        let w = 1.0 / ((1.0 + rr / s2) * (1.0 + rr / s2));
        let n = diff / dist;
        blocks.clear();
        blocks.push((0, -n * inv));
        for &j in &chains[ax[c].joint] {
            blocks.push((3 + 3 * j, n.cross(&(q - world.positions[j])) * inv));
        }
        // Upper block triangle of w J^T J, straight into the column-major
        // storage (blocks come in increasing parameter order).
        let hs = h.as_mut_slice();
        for (bi, &(i0, ji)) in blocks.iter().enumerate() {
            let wj = ji * w;
            b[i0] -= wj.x * r;
            b[i0 + 1] -= wj.y * r;
            b[i0 + 2] -= wj.z * r;
            for &(k0, jk) in &blocks[bi..] {
                for v in 0..3 {
                    let col = (k0 + v) * np + i0;
                    let c = jk[v];
                    hs[col] += wj.x * c;
                    hs[col + 1] += wj.y * c;
                    hs[col + 2] += wj.z * c;
                }
            }
        }
    }
    // Mirror the upper block triangle.
    for i in 0..np {
        for k in 0..i {
            h[(i, k)] = h[(k, i)];
        }
    }
    // Averaged over points: the prior weights stay comparable across
    // voxel counts.
    let n = data.points.len().max(1) as f64;
    h /= n;
    b /= n;
    cost /= n;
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
    (h, b, cost)
}

/// Total cost (data + prior) at `pose`.
#[allow(dead_code)]
fn total_cost(
    model: &BodyModel,
    pose: &Pose,
    data: &FrameData,
    prior: Option<&Pose>,
    params: &FitParams,
    hints: &mut [usize],
) -> f64 {
    let world = model.world(pose);
    let (mut cost, _) = data_cost(model, &world, data, params.sigma_voxels, hints);
    if let Some(prior) = prior {
        let inv = 1.0 / data.voxel_size;
        for (blk, gv) in prior_targets(pose, &world, prior, model).iter().enumerate() {
            let lam = if blk == 0 {
                params.translation_prior * inv * inv
            } else {
                params.rotation_prior
            };
            cost += lam * gv.norm_squared();
        }
    }
    cost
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

/// Fits `model` to `data` from `start`, with an optional temporal prior.
pub fn fit_pose(
    model: &BodyModel,
    chains: &[Vec<usize>],
    data: &FrameData,
    start: &Pose,
    prior: Option<&Pose>,
    params: &FitParams,
) -> FitResult {
    let mut hints = vec![0usize; data.points.len()];
    let mut pose = start.clone();
    let mut iterations = 0;
    if !data.points.is_empty() && !model.capsules.is_empty() {
        {
            let stage_params = *params;
            let budget = params.max_iterations;
            let (mut h, mut b, mut cost) =
                linearise(model, chains, &pose, data, prior, &stage_params, &mut hints);
            let mut mu = 1e-4;
            while iterations < budget.min(params.max_iterations) {
                iterations += 1;
                let mut damped = h.clone();
                for i in 0..damped.nrows() {
                    damped[(i, i)] += mu * (h[(i, i)] + 1e-6);
                }
                let Some(chol) = damped.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let step = chol.solve(&b);
                let trial = apply(model, &pose, &step);
                // The trial's linearisation carries its cost: one pass over
                // the voxels per iteration.
                let mut trial_hints = hints.clone();
                let (th, tb, trial_cost) = linearise(
                    model,
                    chains,
                    &trial,
                    data,
                    prior,
                    &stage_params,
                    &mut trial_hints,
                );
                if trial_cost < cost {
                    let gain = cost - trial_cost;
                    pose = trial;
                    hints = trial_hints;
                    (h, b, cost) = (th, tb, trial_cost);
                    mu = (mu / 3.0).max(1e-7);
                    if gain < 1e-4 * cost.max(1e-9) || step.norm() < 1e-6 {
                        break;
                    }
                } else {
                    mu *= 4.0;
                    if mu > 1e4 {
                        break;
                    }
                }
            }
        }
    }
    let world = model.world(&pose);
    let (cost, coverage) = data_cost(model, &world, data, params.sigma_voxels, &mut hints);
    FitResult {
        pose,
        cost,
        coverage,
        iterations,
    }
}

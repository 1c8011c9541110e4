//! Functional joint centres: each joint moved to the point its link turns
//! about over the sequence.
//!
//! A limb segment's axis passes through the joint it hangs from, so in the
//! frame of a body part rigid with its parent the segment's axis lines of all frames meet at that
//! joint, wherever the model first put it. Per sampled frame, the surface
//! voxels nearest the segment's capsules (its joint regions, the first 25 %
//! and the last 15 % of its length, left out) give an axis line independent of the
//! joint: the axis of the tube they form (`tube_axis`: a point `o_t` and
//! direction `d_t`), carried into the
//! rest frame of the joint's nearest trustworthy ancestor (the root, or an
//! elongated segment: not a short link such as a pelvis drawn from the
//! waist to the crotch, whose tracked rotation follows whatever voxels it
//! holds; the trunk carries the hips rigidly), or, where the lines do not
//! meet there, of a nearer ancestor (a trunk tracked as one rigid part
//! while the spine bends wobbles about the pelvis; the pelvis link then
//! carries the hips). The centre is the least-squares meeting point of
//! those lines with a Tikhonov pull towards the current joint `x0`,
//!
//! `x = argmin Σ_t |(I − d_t d_tᵀ)(x − o_t)|² + λ |x − x0|²`,
//! `(Σ_t (I − d_t d_tᵀ) + λ I) x = Σ_t (I − d_t d_tᵀ) o_t + λ x0`,
//!
//! with `λ = n sin²(10°)`: a direction the lines pin down only when the
//! segment turns by more than about ten degrees about it. A joint the
//! sequence barely turns therefore stays where it is, and a hinge keeps its
//! position along its axis. This is the sphere-fit/SCoRE idea of
//! biomechanics (Ehrig et al. 2006) with the segment's own voxels standing
//! in for markers.
//!
//! The lines are measured on poses tracked with the joints where they
//! were: a joint moved far changes how its descendants' segments turn, so
//! each call moves a joint by at most a trust region and leaves the
//! joints below a moved one for the next call, which acquisition makes
//! after re-tracking the sample (Gauss–Newton-like alternation of
//! centring and tracking).

use super::body::{BodyModel, Pose};
use super::fit::FrameData;
use nalgebra::{Matrix3, Vector3};

/// Limits of [`move_to_functional_centres`].
///
/// (Measured, December 25, 2026: a segment drawn from a branching point
/// short of its joint, an arm from the base of the neck, holds near its
/// joint the shoulder girdle's voxels, which stay with the trunk; the
/// tube they form with the arm's turns about a point pulled towards them,
/// or about none. Axis lines from the segment's distal half alone (0.5 to
/// 0.85 of its span) are free of them: taking their meeting point where
/// the whole segment's lines do not meet brought the folded-arms preset's
/// shoulder from 8.7 voxels to 0.7, and on the real-motion report (four
/// default phases) moved end effectors 2.02 -> 2.03, key joints 3.03 ->
/// 3.01; taking it also where the two meeting points lie more than a
/// voxel apart: 2.02 -> 1.96 and 3.03 -> 3.00 at the default phases but
/// 2.19 -> 2.32 (worst clip 7.49 -> 8.26) and 3.07 -> 3.08 at the phases
/// 2.5, 7.5, 12.5 and 17.5 mm. Not landed: within the noise of the
/// lattice phase.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreParams {
    /// A segment's bone must be at least this many times longer than its
    /// capsules' mean diameter to have a usable axis (a torso or a head
    /// does not).
    pub min_elongation: f64,
    /// Largest move of one joint in one step of the search (voxels): a
    /// trust region about its place when the step began. A centre farther
    /// away, where the lines still meet (a thigh drawn from the crotch has
    /// its hip 5 to 10 voxels away, its lines meeting there within about a
    /// voxel), moves the joint to the region's edge; the next step, after
    /// a re-track, goes on from there ([`CentreParams::retracks`]).
    /// (Measured, December 25, 2026, real-motion report, 200 clip runs at
    /// each of two sets of four lattice phases, against one step with a
    /// region of 4 voxels that refused a centre beyond it: key joints 3.22
    /// -> 3.03 and 3.24 -> 3.07 voxels, hips 4.34 -> 3.81 and 4.36 ->
    /// 3.84, knees 1.88 -> 1.80 and 1.76 -> 1.68; end effectors 1.96 ->
    /// 2.02 and 2.17 -> 2.19, within the noise. An 8-voxel region in one
    /// step alone had moved hips 4.32 -> 4.20 only: the joints below a
    /// moved one were re-centred on poses that turned them about its old
    /// place.)
    pub max_shift_voxels: f64,
    /// Frames with a usable axis needed per joint (and at least half the
    /// sampled frames with voxels).
    pub min_frames: usize,
    /// Largest root-mean-square distance (voxels) of the axis lines from
    /// their meeting point: lines farther apart do not meet at a joint,
    /// and the joint stays. (Measured alternatives, December 25, 2026, on
    /// the same report: a Huber meeting point, iteratively reweighted at
    /// a scale of one voxel, gated by the lines' median distance instead
    /// of their rms, at 1 voxel: end effectors 1.88 -> 1.97, worst clip
    /// 5.95 -> 8.23, key joints 3.19 -> 3.17; the same at 1.5 voxels with
    /// an 8-voxel trust region: end effectors 1.90, worst 6.91, key
    /// joints 3.16, hips 4.32 -> 3.87 but elbows 3.31 -> 3.50 and knees
    /// 1.79 -> 1.96. Neither landed. Also measured, the same day: lines
    /// that miss by more yet pass at most half as far from their meeting
    /// point as from the joint's place also meeting (a runner's thighs,
    /// rms 1.7 and 2.0 voxels about points 8 to 9 voxels off, 4.5 and 5.4
    /// about the crotch), only for a joint that roots an unbranched limb
    /// and only where no candidate frame meets by the rms: hips 3.81 ->
    /// 3.48 and key joints 3.03 -> 2.96, but end effectors 2.02 -> 2.15,
    /// hands 2.86 -> 3.11 and feet 1.75 -> 1.84, worst clip 6.19 -> 7.11;
    /// for every joint, the gain tried in each candidate frame in turn,
    /// key joints 2.94 and end effectors 2.14, and at the other four
    /// phases 2.19 -> 2.34 (worst 7.49 -> 9.43): spine joints moved, and
    /// an arm the model had grown was not grown. Not landed.)
    pub max_rms_voxels: f64,
    /// Rounds of assignment and centring at most.
    pub rounds: usize,
    /// Re-tracks at most, in acquisition, between steps of the search
    /// ([`CentreSearch`]): after a step that moved joints by more than
    /// half a voxel, the sample is re-tracked and their centres measured
    /// again. (Within a step's first round every joint is measured on the
    /// same poses. Measured alternative, December 25, 2026, real-motion
    /// report at the four default phases: a joint below one moved by more
    /// than half a voxel in that round waits for the re-track, together
    /// with lines from a segment's distal half where they meet apart from
    /// the whole segment's (below): end effectors 2.02 -> 2.05, key joints
    /// 3.03 -> 3.11, the joint count within one of the truth in 94 runs of
    /// 200 instead of 101. Not landed.)
    pub retracks: usize,
}

impl Default for CentreParams {
    fn default() -> Self {
        CentreParams {
            min_elongation: 2.5,
            max_shift_voxels: 8.0,
            min_frames: 8,
            max_rms_voxels: 1.0,
            rounds: 6,
            retracks: 2,
        }
    }
}

/// An axis line of one segment in one frame, in the rest frame of its
/// joint's reference (see `centre_round`).
struct Line {
    origin: Vector3<f64>,
    dir: Vector3<f64>,
}

/// The axis of a tube whose surface points are `pts`: the line (a point on
/// it, unit direction) from which their distances vary least, with the
/// tube's radius, found by Gauss–Newton from the line through `pts`'
/// centroid along `dir0` (a segment's tracked axis).
///
/// Per point, `ρ_i = |(I − d dᵀ)(x_i − p)|` is its distance from the line;
/// the residual is `ρ_i − R`. With `u_i` the unit vector from the line to
/// the point and `s_i = d·(x_i − p)` its place along the line (`p` the
/// points' centroid projected on the line, so that tilt and offset
/// decouple), a tilt `δd = a e₁ + b e₂` moves `ρ_i` by `−s_i u_i·δd`, an
/// offset `δp = α e₁ + β e₂` by `−u_i·δp`, and `R` by `−1`. Unlike the
/// principal direction, this does not need the points to be longer than
/// wide: a thigh's surface voxels between hip and knee spread about as
/// much across it as along it (on `cmu_16_36_run` their principal
/// direction was 52° from the tracked thigh axis on average, the tube's
/// axis 24°, the shins' 4° and 3°). `None` when the points do not pin a
/// line down (fewer than 12, or a singular normal matrix).
fn tube_axis(
    pts: &[Vector3<f64>],
    dir0: &Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    if pts.len() < 12 || dir0.norm() < 1e-12 {
        return None;
    }
    let n = pts.len() as f64;
    let centroid = pts.iter().sum::<Vector3<f64>>() / n;
    let mut d = dir0.normalize();
    let mut p = centroid;
    let mut radius = 0.0;
    for _ in 0..8 {
        // The pivot: the centroid's foot on the line.
        p += d * (centroid - p).dot(&d);
        let e1 = d.cross(&if d.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        });
        let e1 = e1.normalize();
        let e2 = d.cross(&e1);
        let rho: Vec<(f64, f64, Vector3<f64>)> = pts
            .iter()
            .map(|x| {
                let w = x - p;
                let s = w.dot(&d);
                let r = w - d * s;
                let rn = r.norm();
                let u = if rn > 1e-12 { r / rn } else { e1 };
                (rn, s, u)
            })
            .collect();
        radius = rho.iter().map(|r| r.0).sum::<f64>() / n;
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for &(rn, s, u) in &rho {
            let (u1, u2) = (u.dot(&e1), u.dot(&e2));
            let jac = nalgebra::Vector5::new(-s * u1, -s * u2, -u1, -u2, -1.0);
            jtj += jac * jac.transpose();
            jtr += jac * (rn - radius);
        }
        let step = jtj.cholesky()?.solve(&(-jtr));
        if !step.iter().all(|v| v.is_finite()) {
            return None;
        }
        d = (d + e1 * step[0] + e2 * step[1]).normalize();
        p += e1 * step[2] + e2 * step[3];
        let small = step[0].hypot(step[1]) < 1e-4;
        if small && step[2].hypot(step[3]) < 1e-3 * radius.max(1e-9) {
            break;
        }
    }
    p += d * (centroid - p).dot(&d);
    Some((p, d, radius))
}

/// The least-squares meeting point of `lines`, pulled towards `x0` with
/// weight `lambda`.
fn meeting_point(lines: &[Line], x0: Vector3<f64>, lambda: f64) -> Option<Vector3<f64>> {
    let mut a = Matrix3::identity() * lambda;
    let mut b = x0 * lambda;
    for l in lines {
        let p = Matrix3::identity() - l.dir * l.dir.transpose();
        a += p;
        b += p * l.origin;
    }
    a.cholesky().map(|c| c.solve(&b))
}

/// Root-mean-square distance of `p` from `lines`.
fn rms(lines: &[Line], p: Vector3<f64>) -> f64 {
    (lines
        .iter()
        .map(|l| {
            ((Matrix3::identity() - l.dir * l.dir.transpose()) * (p - l.origin)).norm_squared()
        })
        .sum::<f64>()
        / lines.len().max(1) as f64)
        .sqrt()
}

/// Moves every joint whose link is an elongated segment to its functional
/// centre (module docs), measured on the tracked `poses` of `frames`: one
/// [`CentreSearch::step`] of a new search.
pub fn move_to_functional_centres(
    model: &mut BodyModel,
    poses: &[Pose],
    data: &[Option<&FrameData>],
    frames: &[usize],
    params: &CentreParams,
) -> CentreMoves {
    CentreSearch::new(model).step(model, poses, data, frames, params)
}

/// A search for the functional centres over several steps, the caller
/// re-tracking between them (a Levenberg–Marquardt-like alternation: each
/// step's trust region and pull `λ` are about the joints' places when the
/// step begins). A joint whose lines do not meet stays where the step
/// before put it (the last place measured on fresh poses), for good. The
/// model's joints must not change between steps.
#[derive(Debug, Clone)]
pub struct CentreSearch {
    /// Per joint, where the search stands.
    state: Vec<JointState>,
}

/// A joint's place in a [`CentreSearch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JointState {
    /// Measured in this step's rounds.
    Free,
    /// Moved by more than half a voxel in this step, or below one that
    /// did: measured again in the next step, after a re-track.
    Pending,
    /// Its lines did not meet: it stays.
    Frozen,
}

impl CentreSearch {
    /// A search from `model`'s joints as they are.
    pub fn new(model: &BodyModel) -> Self {
        CentreSearch {
            state: vec![JointState::Free; model.joint_count()],
        }
    }

    /// One step on the tracked `poses` of `frames`. The moved joint's
    /// children, End Site and capsules keep their rest places; local
    /// rotations are kept. A joint whose lines meet beyond the trust region
    /// moves to its edge. Once a joint has moved by more than half a voxel,
    /// it and the joints below it are left where they are for the rest of
    /// the step: the poses turn their segments about its old place, so
    /// their voxels and lines no longer fit the model; they are counted
    /// [`CentreMoves::pending`], and the caller re-tracks and steps again.
    pub fn step(
        &mut self,
        model: &mut BodyModel,
        poses: &[Pose],
        data: &[Option<&FrameData>],
        frames: &[usize],
        params: &CentreParams,
    ) -> CentreMoves {
        let nj = model.joint_count();
        assert_eq!(nj, self.state.len(), "the model's joints changed");
        for s in self.state.iter_mut() {
            if *s == JointState::Pending {
                *s = JointState::Free;
            }
        }
        // The voxels are assigned to segments by the model itself, so a
        // joint far off first takes some of its neighbour's voxels: a few
        // rounds re-assign them from the moved joints.
        let before = rest_positions(model);
        let voxel = frames
            .iter()
            .find_map(|&t| data[t].map(|d| d.voxel_size))
            .unwrap_or(1.0);
        for _ in 0..params.rounds {
            let round = centre_round(model, poses, data, frames, params, &before, &mut self.state);
            if round == 0 {
                break;
            }
            let now = rest_positions(model);
            let moved_far = |q: usize| (now[q] - before[q]).norm() > 0.5 * voxel;
            for (j, s) in self.state.iter_mut().enumerate() {
                let mut a = Some(j);
                while let Some(q) = a {
                    if *s == JointState::Free && moved_far(q) {
                        *s = JointState::Pending;
                    }
                    a = model.joints[q].parent;
                }
            }
        }
        let now = rest_positions(model);
        CentreMoves {
            moved: (0..nj)
                .filter(|&j| (now[j] - before[j]).norm() > 0.1 * voxel)
                .count(),
            pending: self
                .state
                .iter()
                .filter(|&&s| s == JointState::Pending)
                .count(),
        }
    }
}

/// What one step of a [`CentreSearch`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CentreMoves {
    /// Joints moved by more than a tenth of a voxel.
    pub moved: usize,
    /// Joints that moved by more than half a voxel, or below one that
    /// did: their lines are measured again after a re-track.
    pub pending: usize,
}

/// Every joint's place in the rest pose (the root's frame; rest rotations
/// are the identity, so the offsets add up).
fn rest_positions(model: &BodyModel) -> Vec<Vector3<f64>> {
    let mut out: Vec<Vector3<f64>> = Vec::with_capacity(model.joint_count());
    for j in &model.joints {
        let base = j.parent.map_or_else(Vector3::zeros, |p| out[p]);
        out.push(base + Vector3::from(j.offset));
    }
    out
}

/// One round of a [`CentreSearch`] step; `start` holds the joints' rest
/// places when the step began (the trust region's centre). A joint whose
/// lines do not meet goes back to its start and is frozen from then on;
/// only free joints are measured ([`JointState`]). (Joints are moved by
/// [`shift_joint`], which keeps every other joint's rest place, so the
/// places of a round's start stay valid through the round.)
fn centre_round(
    model: &mut BodyModel,
    poses: &[Pose],
    data: &[Option<&FrameData>],
    frames: &[usize],
    params: &CentreParams,
    start: &[Vector3<f64>],
    state: &mut [JointState],
) -> usize {
    let nj = model.joint_count();
    let Some(voxel) = frames.iter().find_map(|&t| data[t].map(|d| d.voxel_size)) else {
        return 0;
    };
    // A segment is elongated when its bone (the joint to its child joint
    // or End Site, the longest) is long for its capsules' mean radius.
    let children = model.children();
    let elongated: Vec<bool> = (0..nj)
        .map(|j| {
            let caps: Vec<_> = model.capsules.iter().filter(|c| c.joint == j).collect();
            if caps.is_empty() {
                return false;
            }
            let bone = children[j]
                .iter()
                .map(|&k| Vector3::from(model.joints[k].offset).norm())
                .chain(model.joints[j].end_site.map(|e| Vector3::from(e).norm()))
                .fold(0.0, f64::max);
            let r = caps.iter().map(|c| 0.5 * (c.ra + c.rb)).sum::<f64>() / caps.len() as f64;
            bone >= params.min_elongation * 2.0 * r.max(0.5 * voxel)
        })
        .collect();
    // A joint's centre is fixed in the frame of the body part rigid with
    // its parent bone: its parent's, unless that is a short link which
    // turns with whatever voxels it holds (a pelvis drawn from the waist
    // to the crotch, a shoulder girdle), where the frame of an ancestor
    // carries it better. The candidates are the ancestors from the parent
    // up to the nearest trustworthy one (the root, or an elongated
    // segment); the lines decide between them below.
    let candidates: Vec<Vec<usize>> = (0..nj)
        .map(|j| {
            let mut out = Vec::new();
            let mut a = model.joints[j].parent;
            while let Some(q) = a {
                out.push(q);
                if elongated[q] {
                    break;
                }
                a = model.joints[q].parent;
            }
            out
        })
        .collect();
    // A joint may move when its segment is elongated. A limb of one link
    // (a leaf hanging from a fork or the root) may hide a joint the model
    // lacks (a straight-ish arm's elbow); its axis lines then miss its
    // root, so it stays.
    let lone_leaf = |j: usize, p: usize| {
        children[j].is_empty() && (model.joints[p].parent.is_none() || children[p].len() > 1)
    };
    let movable: Vec<bool> = (0..nj)
        .map(|j| match model.joints[j].parent {
            None => false,
            Some(p) => elongated[j] && !lone_leaf(j, p),
        })
        .collect();
    // Rest places at the round's start: the lines below are measured from
    // the parents' places then.
    let rest = rest_positions(model);
    if !movable.iter().any(|&m| m) {
        return 0;
    }
    // Per joint and candidate reference, one axis line per frame.
    let mut lines: Vec<Vec<Vec<Line>>> = candidates
        .iter()
        .map(|c| c.iter().map(|_| Vec::new()).collect())
        .collect();
    let mut members: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); nj];
    for &t in frames {
        let Some(d) = data[t] else { continue };
        let world = model.world(&poses[t]);
        let axes = model.capsule_axes(&world);
        for m in members.iter_mut() {
            m.clear();
        }
        let near = super::fit::nearest_capsules(model, &world, &d.points);
        for (x, &(sd, c)) in d.points.iter().zip(&near) {
            if sd > 2.0 * voxel {
                continue;
            }
            let j = model.capsules[c].joint;
            if movable[j] {
                members[j].push(*x);
            }
        }
        for j in 0..nj {
            if !movable[j] || members[j].is_empty() {
                continue;
            }
            // The segment's span along its tracked axis: the joint to the
            // far end of its capsules.
            let pj = world.positions[j];
            let (far, _) = axes
                .iter()
                .zip(&model.capsules)
                .filter(|(_, c)| c.joint == j)
                .flat_map(|((a, b), _)| [*a, *b])
                .map(|e| (e, (e - pj).norm()))
                .fold((pj, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc });
            let span = far - pj;
            let span2 = span.norm_squared();
            if span2 <= voxel * voxel {
                continue;
            }
            let inner: Vec<Vector3<f64>> = members[j]
                .iter()
                .filter(|x| {
                    let s = (*x - pj).dot(&span) / span2;
                    (0.25..=0.85).contains(&s)
                })
                .copied()
                .collect();
            let Some((c, dir, _)) = tube_axis(&inner, &span) else {
                continue;
            };
            for (k, &p) in candidates[j].iter().enumerate() {
                let inv = world.rotations[p].inverse();
                lines[j][k].push(Line {
                    origin: inv * (c - world.positions[p]),
                    dir: (inv * dir).normalize(),
                });
            }
        }
    }
    let lambda_per_line = (10f64.to_radians()).sin().powi(2);
    let with_data = frames.iter().filter(|&&t| data[t].is_some()).count();
    let needed = params.min_frames.max(with_data / 2);
    let mut moved = 0;
    for j in 0..nj {
        if !movable[j] || state[j] != JointState::Free {
            continue;
        }
        let mut give_up = |model: &mut BodyModel| {
            state[j] = JointState::Frozen;
            let back = start[j] - rest[j];
            if back.norm() > 0.0 {
                shift_joint(model, j, back);
            }
        };
        if lines[j].first().is_none_or(|l| l.len() < needed) {
            give_up(model);
            continue;
        }
        // Per candidate reference, in its rest frame from its place at the
        // round's start (rest rotations are the identity: the frames are
        // parallel), the pulled meeting point within the trust region. The
        // trustworthy ancestor's frame comes first; a nearer one only when
        // the lines do not meet there (a trunk tracked as one rigid part
        // while the spine bends: the pelvis link then carries the hip).
        let lambda = lambda_per_line * lines[j][0].len() as f64;
        let cap = params.max_shift_voxels * voxel;
        let meeting = (0..candidates[j].len()).rev().find_map(|k| {
            let x0 = start[j] - rest[candidates[j][k]];
            let mut x = meeting_point(&lines[j][k], x0, lambda)?;
            if rms(&lines[j][k], x) > params.max_rms_voxels * voxel {
                return None;
            }
            if (x - x0).norm() > cap {
                x = x0 + (x - x0) * (cap / (x - x0).norm());
            }
            Some((k, x))
        });
        let Some((k, x)) = meeting else {
            // The segment's axis lines do not meet (within the trust
            // region) in any candidate frame: not a limb turning about
            // this joint.
            give_up(model);
            continue;
        };
        let from = rest[candidates[j][k]];
        let delta = from + x - rest[j];
        if !delta.iter().all(|v| v.is_finite()) || delta.norm() < 0.05 * voxel {
            continue;
        }
        shift_joint(model, j, delta);
        moved += 1;
    }
    moved
}

/// Moves joint `j` by `delta` (its parent's rest axes) while its children,
/// End Site and capsules keep their rest places.
fn shift_joint(model: &mut BodyModel, j: usize, delta: Vector3<f64>) {
    let add = |v: &mut [f64; 3], d: Vector3<f64>| *v = (Vector3::from(*v) + d).into();
    add(&mut model.joints[j].offset, delta);
    for k in 0..model.joint_count() {
        if model.joints[k].parent == Some(j) {
            add(&mut model.joints[k].offset, -delta);
        }
    }
    if let Some(e) = model.joints[j].end_site.as_mut() {
        add(e, -delta);
    }
    for c in model.capsules.iter_mut().filter(|c| c.joint == j) {
        add(&mut c.a, -delta);
        add(&mut c.b, -delta);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::motion::MotionJoint;
    use nalgebra::UnitQuaternion;

    /// Surface points of a capsule from `a` to `b` of radius `r`.
    fn capsule_surface(a: Vector3<f64>, b: Vector3<f64>, r: f64, step: f64) -> Vec<Vector3<f64>> {
        let ax = b - a;
        let len = ax.norm();
        let u = ax / len;
        let e1 = u
            .cross(&Vector3::x())
            .try_normalize(1e-9)
            .unwrap_or_else(|| u.cross(&Vector3::y()).normalize());
        let e2 = u.cross(&e1);
        let mut out = Vec::new();
        let rings = (len / step).ceil() as usize;
        let around = ((2.0 * std::f64::consts::PI * r) / step).ceil() as usize;
        for i in 0..=rings {
            let s = len * i as f64 / rings as f64;
            for k in 0..around {
                let phi = 2.0 * std::f64::consts::PI * k as f64 / around as f64;
                out.push(a + u * s + (e1 * phi.cos() + e2 * phi.sin()) * r);
            }
        }
        out
    }

    /// Principal line of `pts` (centroid, unit direction), if they are spread
    /// along one direction.
    fn principal_line(pts: &[Vector3<f64>]) -> Option<(Vector3<f64>, Vector3<f64>)> {
        if pts.len() < 12 {
            return None;
        }
        let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let mut cov = Matrix3::zeros();
        for p in pts {
            let d = p - c;
            cov += d * d.transpose();
        }
        let eig = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        // Clearly longer than wide.
        if eig.eigenvalues[order[0]] < 1.5 * eig.eigenvalues[order[1]] {
            return None;
        }
        Some((c, eig.eigenvectors.column(order[0]).into()))
    }

    /// A thigh-like tube, shorter than twice its diameter, whose surface
    /// is only seen over 240° of its circumference (the inner side against
    /// the other thigh) and on a 20 mm lattice: its principal direction is
    /// far off the axis, the tube fit started 25° off finds it within 2°
    /// and within a fifth of a voxel.
    #[test]
    fn a_short_fat_tube_gets_its_axis_where_the_principal_direction_fails() {
        let voxel = 20.0;
        let axis = Vector3::new(0.2, -1.0, 0.1).normalize();
        let a = Vector3::new(30.0, 500.0, -40.0);
        let (len, r) = (160.0, 70.0);
        let e1 = axis.cross(&Vector3::x()).normalize();
        let snap = |x: Vector3<f64>| x.map(|c| (c / voxel).round() * voxel);
        let pts: Vec<Vector3<f64>> = capsule_surface(a, a + axis * len, r, 8.0)
            .into_iter()
            // Drop the ring's inner third (and the caps' points beyond the
            // ends, which `capsule_surface` does not make anyway).
            .filter(|x| {
                let w = x - a;
                let radial = w - axis * w.dot(&axis);
                radial.normalize().dot(&e1) < 0.5
            })
            .map(snap)
            .collect();
        let principal = principal_line(&pts).map(|(_, d)| d.angle(&axis).to_degrees());
        assert!(
            principal.is_none_or(|deg| deg.min(180.0 - deg) > 20.0),
            "the principal direction should miss this tube: {principal:?}"
        );
        let rot =
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(e1), 25f64.to_radians());
        let (p, d, radius) = tube_axis(&pts, &(rot * axis)).expect("an axis");
        let deg = d.angle(&axis).to_degrees();
        assert!(deg < 2.0, "axis {deg:.2}° off");
        let w = p - a;
        let off = (w - axis * w.dot(&axis)).norm();
        assert!(off < 0.2 * voxel, "axis {off:.1} mm off");
        assert!((radius - r).abs() < 0.5 * voxel, "radius {radius:.1}");
    }

    /// A two-link arm whose elbow truly sits 300 mm below the shoulder,
    /// bending 0–90 degrees, while the model puts the elbow 60 mm (three
    /// voxels) too low: the functional centre brings it back within half a
    /// voxel, and the forearm's End Site stays where it was in the rest pose.
    #[test]
    fn a_misplaced_elbow_moves_to_where_the_forearm_turns() {
        let voxel = 20.0;
        let (upper, fore) = (300.0, 260.0);
        let err = 60.0;
        // The trunk (root) carries the shoulder; the elbow hangs from it.
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("shoulder", Some(0), [0.0; 3], None),
            MotionJoint::new(
                "elbow",
                Some(1),
                [0.0, -(upper + err), 0.0],
                Some([0.0, -(fore - err), 0.0]),
            ),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 40.0);
        let n = 24;
        let mut poses = Vec::new();
        let mut frames = Vec::new();
        for t in 0..n {
            // The upper arm swings a little about z; the elbow bends about x.
            let swing = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2 * (t as f64 * 0.7).sin());
            let bend =
                UnitQuaternion::from_euler_angles(-(t as f64 / (n - 1) as f64) * 1.5, 0.0, 0.0);
            let root = Vector3::new(0.0, 1400.0, 0.0);
            // Truth: elbow at `upper` below the shoulder.
            let elbow = root + swing * Vector3::new(0.0, -upper, 0.0);
            let hand = elbow + swing * bend * Vector3::new(0.0, -fore, 0.0);
            let mut pts = capsule_surface(root, elbow, 40.0, voxel);
            pts.extend(capsule_surface(elbow, hand, 35.0, voxel));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose {
                root,
                local: vec![UnitQuaternion::identity(), swing, bend],
            });
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..n).collect();
        let before_end = Vector3::from(model.joints[2].offset)
            + Vector3::from(model.joints[2].end_site.unwrap());
        let moved = move_to_functional_centres(
            &mut model,
            &poses,
            &data,
            &sample,
            &CentreParams::default(),
        )
        .moved;
        assert!(moved >= 1);
        // The shoulder, where the upper arm turns, stays within half a
        // voxel; the elbow comes within half a voxel of the truth.
        let shoulder = Vector3::from(model.joints[1].offset);
        assert!(shoulder.norm() < 0.5 * voxel, "shoulder at {shoulder:?}");
        let elbow = Vector3::from(model.joints[2].offset);
        assert!(
            (shoulder + elbow - Vector3::new(0.0, -upper, 0.0)).norm() < 0.5 * voxel,
            "elbow at {:?}",
            shoulder + elbow
        );
        // The End Site keeps its rest place (in the trunk's frame).
        let after_end = shoulder + elbow + Vector3::from(model.joints[2].end_site.unwrap());
        assert!((after_end - before_end).norm() < 1e-9);
    }

    /// A joint whose axis lines do not meet keeps its rest place even when
    /// its parent moves in the same round: a hand that slides 30 mm to
    /// either side of the forearm's axis from frame to frame gives parallel
    /// lines 1.5 voxels apart, while the misplaced elbow above it moves 3
    /// voxels up. (It used to get back its offset from before the round,
    /// measured from the elbow's old place, and so moved with the elbow.)
    #[test]
    fn a_joint_that_gives_up_keeps_its_place_when_its_parent_moves() {
        let voxel = 20.0;
        let (upper, fore, hand) = (300.0, 260.0, 200.0);
        let err = 60.0;
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("shoulder", Some(0), [0.0; 3], None),
            MotionJoint::new("elbow", Some(1), [0.0, -(upper + err), 0.0], None),
            MotionJoint::new(
                "wrist",
                Some(2),
                [0.0, -(fore - err), 0.0],
                Some([0.0, -hand, 0.0]),
            ),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 40.0);
        let n = 24;
        let mut poses = Vec::new();
        let mut frames = Vec::new();
        for t in 0..n {
            let swing = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2 * (t as f64 * 0.7).sin());
            let bend =
                UnitQuaternion::from_euler_angles(-(t as f64 / (n - 1) as f64) * 1.5, 0.0, 0.0);
            let root = Vector3::new(0.0, 1400.0, 0.0);
            let elbow = root + swing * Vector3::new(0.0, -upper, 0.0);
            let turn = swing * bend;
            let wrist = elbow + turn * Vector3::new(0.0, -fore, 0.0);
            let slide = turn * Vector3::new(if t % 2 == 0 { 30.0 } else { -30.0 }, 0.0, 0.0);
            let mut pts = capsule_surface(root, elbow, 40.0, voxel);
            pts.extend(capsule_surface(elbow, wrist, 35.0, voxel));
            pts.extend(capsule_surface(
                wrist + slide,
                wrist + slide + turn * Vector3::new(0.0, -hand, 0.0),
                30.0,
                voxel,
            ));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose {
                root,
                local: vec![
                    UnitQuaternion::identity(),
                    swing,
                    bend,
                    UnitQuaternion::identity(),
                ],
            });
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..n).collect();
        let before = rest_positions(&model);
        move_to_functional_centres(&mut model, &poses, &data, &sample, &CentreParams::default());
        let after = rest_positions(&model);
        assert!(
            (after[2] - Vector3::new(0.0, -upper, 0.0)).norm() < 0.5 * voxel,
            "elbow at {:?}",
            after[2]
        );
        assert!(
            (after[3] - before[3]).norm() < 0.1 * voxel,
            "wrist moved from {:?} to {:?}",
            before[3],
            after[3]
        );
    }

    /// A thigh hanging from a short pelvis link (the trunk drawn from the
    /// waist to the crotch, where the legs part) swings about a hip 60 mm
    /// (three voxels) to the side of the crotch, where the model puts its
    /// joint. The pelvis link's tracked rotation wobbles from frame to
    /// frame (a short link turns with whatever voxels it holds), so in its
    /// frame the thigh's axis lines scatter; in the trunk's, to which the
    /// pelvis is rigid, they meet at the hip, and the joint moves there.
    #[test]
    fn a_thigh_below_a_short_pelvis_link_moves_to_its_hip() {
        let voxel = 20.0;
        let (crotch, hip, thigh) = (
            Vector3::new(0.0, -100.0, 0.0),
            Vector3::new(60.0, -100.0, 0.0),
            400.0,
        );
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("pelvis", Some(0), [0.0; 3], None),
            MotionJoint::new("thigh", Some(1), crotch.into(), Some([0.0, -thigh, 0.0])),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 45.0);
        // The thigh's capsule as its shape measurement leaves it: on the
        // thigh's voxels, to the side of the joint.
        for c in model.capsules.iter_mut().filter(|c| c.joint == 2) {
            let side = hip - crotch;
            c.a = side.into();
            c.b = (side + Vector3::new(0.0, -thigh, 0.0)).into();
            (c.ra, c.rb) = (55.0, 55.0);
        }
        let n = 30;
        let root = Vector3::new(0.0, 1000.0, 0.0);
        let (mut frames, mut poses) = (Vec::new(), Vec::new());
        for t in 0..n {
            let s = t as f64;
            // Flexion and abduction of the thigh about the hip.
            let swing = UnitQuaternion::from_euler_angles(
                0.5 * (0.4 * s).sin(),
                0.0,
                0.25 * (0.9 * s).cos(),
            );
            // The pelvis link's tracked rotation: 8 degrees of wobble.
            let wobble = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.14 * (2.3 * s).sin());
            let top = root + hip;
            let knee = top + swing * Vector3::new(0.0, -thigh, 0.0);
            let mut pts = capsule_surface(root, root + Vector3::new(0.0, 400.0, 0.0), 110.0, voxel);
            pts.extend(capsule_surface(top, knee, 55.0, voxel));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose {
                root,
                local: vec![UnitQuaternion::identity(), wobble, wobble.inverse() * swing],
            });
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..n).collect();
        move_to_functional_centres(&mut model, &poses, &data, &sample, &CentreParams::default());
        let at = rest_positions(&model)[2];
        assert!(
            (at - hip).norm() < 0.5 * voxel,
            "thigh joint at {at:?}, hip at {hip:?}"
        );
    }

    /// A hip 7 voxels from the crotch: one step takes the thigh's joint
    /// there and reports it pending, the next (after a re-track, here the
    /// same true rotations) settles it on the hip. With a trust region of 4 voxels
    /// the first step stops at its edge, and the next goes on to the hip.
    #[test]
    fn a_far_hip_is_reached_within_the_trust_region_of_the_search() {
        let voxel = 20.0;
        let (crotch, hip, thigh) = (
            Vector3::new(0.0, -100.0, 0.0),
            Vector3::new(140.0, -60.0, 0.0),
            400.0,
        );
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("pelvis", Some(0), [0.0; 3], None),
            MotionJoint::new("thigh", Some(1), crotch.into(), Some([0.0, -thigh, 0.0])),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 45.0);
        for c in model.capsules.iter_mut().filter(|c| c.joint == 2) {
            let side = hip - crotch;
            c.a = side.into();
            c.b = (side + Vector3::new(0.0, -thigh, 0.0)).into();
            (c.ra, c.rb) = (55.0, 55.0);
        }
        let n = 30;
        let root = Vector3::new(0.0, 1000.0, 0.0);
        let (mut frames, mut poses) = (Vec::new(), Vec::new());
        for t in 0..n {
            let s = t as f64;
            let swing = UnitQuaternion::from_euler_angles(
                0.5 * (0.4 * s).sin(),
                0.0,
                0.25 * (0.9 * s).cos(),
            );
            let top = root + hip;
            let knee = top + swing * Vector3::new(0.0, -thigh, 0.0);
            let mut pts = capsule_surface(root, root + Vector3::new(0.0, 400.0, 0.0), 110.0, voxel);
            pts.extend(capsule_surface(top, knee, 55.0, voxel));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose {
                root,
                local: vec![
                    UnitQuaternion::identity(),
                    UnitQuaternion::identity(),
                    swing,
                ],
            });
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..n).collect();
        let run = |max_shift_voxels: f64| {
            let params = CentreParams {
                max_shift_voxels,
                ..CentreParams::default()
            };
            let mut model = model.clone();
            let mut search = CentreSearch::new(&model);
            let first = search.step(&mut model, &poses, &data, &sample, &params);
            let after_first = rest_positions(&model)[2];
            let second = search.step(&mut model, &poses, &data, &sample, &params);
            (first, after_first, second, rest_positions(&model)[2])
        };
        let (first, at, second, again) = run(CentreParams::default().max_shift_voxels);
        assert_eq!((first.moved, first.pending), (1, 1));
        assert!(
            (at - hip).norm() < 0.5 * voxel,
            "thigh joint at {at:?}, hip at {hip:?}"
        );
        // The second step, pulled towards the first's place rather than
        // the crotch, takes out the pull's bias.
        assert_eq!(second.pending, 0);
        assert!(
            (again - hip).norm() < 0.1 * voxel,
            "thigh joint at {again:?} after two steps"
        );
        let (first, at, second, again) = run(4.0);
        assert_eq!((first.moved, first.pending), (1, 1));
        assert!(
            ((at - crotch).norm() - 4.0 * voxel).abs() < 0.05 * voxel,
            "at {at:?}: not at the trust region's edge"
        );
        assert_eq!((second.moved, second.pending), (1, 1));
        assert!(
            (again - hip).norm() < 0.5 * voxel,
            "thigh joint at {again:?} after two steps, hip at {hip:?}"
        );
    }

    /// The other case of a short link: a trunk tracked as one rigid part
    /// while the spine bends, so that its rotation wobbles about the
    /// pelvis, and a pelvis link that holds still. The thigh's lines
    /// scatter in the trunk's frame and meet in the pelvis link's, where
    /// the hip is fixed: the joint moves there (in the trunk's frame
    /// alone it stayed at the crotch, 60 mm off).
    #[test]
    fn a_thigh_below_a_wobbling_trunk_moves_to_its_hip_in_the_pelvis_frame() {
        let voxel = 20.0;
        let (crotch, hip, thigh) = (
            Vector3::new(0.0, -100.0, 0.0),
            Vector3::new(60.0, -100.0, 0.0),
            400.0,
        );
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("pelvis", Some(0), [0.0; 3], None),
            MotionJoint::new("thigh", Some(1), crotch.into(), Some([0.0, -thigh, 0.0])),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 45.0);
        for c in model.capsules.iter_mut().filter(|c| c.joint == 2) {
            let side = hip - crotch;
            c.a = side.into();
            c.b = (side + Vector3::new(0.0, -thigh, 0.0)).into();
            (c.ra, c.rb) = (55.0, 55.0);
        }
        let n = 30;
        let root = Vector3::new(0.0, 1000.0, 0.0);
        let (mut frames, mut poses) = (Vec::new(), Vec::new());
        for t in 0..n {
            let s = t as f64;
            let swing = UnitQuaternion::from_euler_angles(
                0.5 * (0.4 * s).sin(),
                0.0,
                0.25 * (0.9 * s).cos(),
            );
            // The trunk's tracked rotation: 20 degrees of wobble about
            // the waist; the pelvis link turns back by as much.
            let wobble = UnitQuaternion::from_euler_angles(0.35 * (2.3 * s).sin(), 0.0, 0.0);
            let top = root + hip;
            let knee = top + swing * Vector3::new(0.0, -thigh, 0.0);
            let mut pts = capsule_surface(root, root + Vector3::new(0.0, 400.0, 0.0), 110.0, voxel);
            pts.extend(capsule_surface(top, knee, 55.0, voxel));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose {
                root,
                local: vec![wobble, wobble.inverse(), swing],
            });
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..n).collect();
        move_to_functional_centres(&mut model, &poses, &data, &sample, &CentreParams::default());
        let at = rest_positions(&model)[2];
        assert!(
            (at - hip).norm() < 0.5 * voxel,
            "thigh joint at {at:?}, hip at {hip:?}"
        );
    }

    /// A joint that never turns keeps its place: the lines are all
    /// parallel, and the pull towards the current joint decides along them.
    #[test]
    fn a_joint_the_sequence_never_turns_stays() {
        let voxel = 20.0;
        let joints = vec![
            MotionJoint::new("trunk", None, [0.0; 3], None),
            MotionJoint::new("shoulder", Some(0), [0.0; 3], None),
            MotionJoint::new(
                "elbow",
                Some(1),
                [0.0, -340.0, 0.0],
                Some([0.0, -220.0, 0.0]),
            ),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 40.0);
        let root = Vector3::new(0.0, 1400.0, 0.0);
        let mut frames = Vec::new();
        let mut poses = Vec::new();
        for _ in 0..12 {
            let mut pts = capsule_surface(root, root - Vector3::y() * 300.0, 40.0, voxel);
            pts.extend(capsule_surface(
                root - Vector3::y() * 300.0,
                root - Vector3::y() * 560.0,
                35.0,
                voxel,
            ));
            frames.push(FrameData {
                points: pts,
                voxel_size: voxel,
                viewpoints: Vec::new(),
                rays: Default::default(),
            });
            poses.push(Pose::rest(3, root));
        }
        let data: Vec<Option<&FrameData>> = frames.iter().map(Some).collect();
        let sample: Vec<usize> = (0..12).collect();
        move_to_functional_centres(&mut model, &poses, &data, &sample, &CentreParams::default());
        let elbow = Vector3::from(model.joints[2].offset);
        assert!((elbow.y + 340.0).abs() < 0.5 * voxel, "elbow at {elbow:?}");
        assert!(elbow.x.abs() < 0.5 * voxel && elbow.z.abs() < 0.5 * voxel);
    }
}

//! Limb selection: a limb of the acquired model stays only if the voxels
//! need it.
//!
//! Pass 2 keeps a branch track that enough frames show; some such tracks
//! are not limbs: a second copy of a limb (the head seen once from a root
//! at the hips and once from a root at the chest), a ghost next to the
//! body, the loop a hand closes on a hip. After a first track, each
//! **limb** (the chain of joints from a leaf up to the first branching
//! joint) is scored by the surface voxels it alone explains:
//!
//! `share(L, t) = #{x : |d_L(x)| ≤ v, min_{G≠L} |d_G(x)| > 2v} / A_L`
//!
//! where `d_G` is the signed distance to the nearest capsule surface of
//! group `G` (a limb, or the rest of the body), `v` the voxel size and
//! `A_L = Σ 2π r̄ ℓ / v²` the surface voxels the limb's capsules would show
//! on their own. A real limb explains a good part of its own surface in a
//! typical frame even when it lies against the body (its outer side); a
//! copy explains nothing the original does not, and a ghost's capsules are
//! empty in most frames. The limb with the lowest median share goes first
//! while that median is under the threshold, and the scores are recomputed
//! after every removal (of two copies, one stays).

use super::body::{segment_parameter, BodyModel, Pose};
use super::fit::FrameData;
use nalgebra::Vector3;

/// A leaf chain of a model: its joints (top first) and its capsules.
#[derive(Debug, Clone, PartialEq)]
pub struct Limb {
    /// Joints from the top (whose parent branches or is the root) to the
    /// leaf.
    pub joints: Vec<usize>,
    /// Capsules on the limb: those its joints carry, and those of the
    /// parent's link to the top.
    pub capsules: Vec<usize>,
}

/// The link (child joint) of `joint` that a capsule carried by `joint`
/// lies along: the nearest by axis midpoint, if the midpoint is past the
/// first quarter of that link (a trunk capsule around the joint itself
/// belongs to no link); `None` also for the End Site's link.
fn capsule_link(model: &BodyModel, children: &[Vec<usize>], capsule: usize) -> Option<usize> {
    let c = &model.capsules[capsule];
    let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
    let along = |end: Vector3<f64>| {
        let s = segment_parameter(&mid, &Vector3::zeros(), &end, end.norm_squared());
        ((mid - end * s).norm(), s)
    };
    let mut best: (f64, f64, Option<usize>) = (f64::INFINITY, 0.0, None);
    for &k in &children[c.joint] {
        let (d, s) = along(Vector3::from(model.joints[k].offset));
        if d < best.0 {
            best = (d, s, Some(k));
        }
    }
    if let Some(e) = model.joints[c.joint].end_site {
        if along(Vector3::from(e)).0 < best.0 {
            return None;
        }
    }
    best.2.filter(|_| best.1 >= 0.25)
}

/// Every limb of `model` that could be removed: the parent of its top
/// keeps another child (so no joint is left without children or End Site).
pub fn limbs(model: &BodyModel) -> Vec<Limb> {
    let children = model.children();
    let link: Vec<Option<usize>> = (0..model.capsules.len())
        .map(|i| capsule_link(model, &children, i))
        .collect();
    let mut out = Vec::new();
    for leaf in 0..model.joint_count() {
        if !children[leaf].is_empty() || model.joints[leaf].end_site.is_none() {
            continue;
        }
        let mut chain = vec![leaf];
        let mut top = leaf;
        while let Some(p) = model.joints[top].parent {
            if children[p].len() != 1 || model.joints[p].parent.is_none() {
                break;
            }
            top = p;
            chain.push(p);
        }
        let Some(parent) = model.joints[top].parent else {
            continue;
        };
        if children[parent].len() < 2 {
            continue;
        }
        chain.reverse();
        let capsules = (0..model.capsules.len())
            .filter(|&i| {
                let j = model.capsules[i].joint;
                chain.contains(&j) || (j == parent && link[i] == Some(top))
            })
            .collect();
        out.push(Limb {
            joints: chain,
            capsules,
        });
    }
    out
}

/// Surface voxels a limb's capsules would show alone: `Σ 2π r̄ ℓ / v²`.
fn expected_surface(model: &BodyModel, limb: &Limb, voxel: f64) -> f64 {
    limb.capsules
        .iter()
        .map(|&i| {
            let c = &model.capsules[i];
            std::f64::consts::TAU * 0.5 * (c.ra + c.rb) * c.length()
        })
        .sum::<f64>()
        / (voxel * voxel)
}

/// Median over `frames` of each limb's uniquely explained share (module
/// docs).
pub fn limb_shares(
    model: &BodyModel,
    limbs: &[Limb],
    data: &[Option<&FrameData>],
    poses: &[Pose],
    frames: &[usize],
) -> Vec<f64> {
    let nl = limbs.len();
    let mut group = vec![nl; model.capsules.len()];
    for (l, limb) in limbs.iter().enumerate() {
        for &i in &limb.capsules {
            group[i] = l;
        }
    }
    let mut per_frame: Vec<Vec<f64>> = vec![Vec::new(); nl];
    let mut best = vec![f64::INFINITY; nl + 1];
    for &t in frames {
        let Some(d) = data[t] else { continue };
        let v = d.voxel_size;
        let expected: Vec<f64> = limbs
            .iter()
            .map(|l| expected_surface(model, l, v).max(1.0))
            .collect();
        let world = model.world(&poses[t]);
        let axes = model.capsule_axes(&world);
        let mut unique = vec![0usize; nl];
        for x in &d.points {
            best.iter_mut().for_each(|b| *b = f64::INFINITY);
            for (i, ((a, b), c)) in axes.iter().zip(&model.capsules).enumerate() {
                let ab = b - a;
                let s = segment_parameter(x, a, &ab, ab.norm_squared());
                let sd = ((x - (a + ab * s)).norm() - (c.ra + (c.rb - c.ra) * s)).abs();
                let g = group[i];
                if sd < best[g] {
                    best[g] = sd;
                }
            }
            for l in 0..nl {
                if best[l] <= v && best.iter().enumerate().all(|(g, &b)| g == l || b > 2.0 * v) {
                    unique[l] += 1;
                }
            }
        }
        for l in 0..nl {
            per_frame[l].push(unique[l] as f64 / expected[l]);
        }
    }
    per_frame
        .into_iter()
        .map(|mut s| {
            if s.is_empty() {
                return f64::INFINITY;
            }
            s.sort_by(|a, b| a.total_cmp(b));
            s[s.len() / 2]
        })
        .collect()
}

/// Removes `joints` (a leaf chain) and `capsules` from `model`, and the
/// joints' rotations from every pose in `poses`.
pub fn remove_limb(model: &mut BodyModel, poses: &mut [&mut Pose], limb: &Limb) {
    let mut idx = 0;
    model.capsules.retain(|_| {
        let keep = !limb.capsules.contains(&idx);
        idx += 1;
        keep
    });
    let mut gone: Vec<usize> = limb.joints.clone();
    gone.sort_unstable();
    for &j in gone.iter().rev() {
        model.joints.remove(j);
        for p in poses.iter_mut() {
            p.local.remove(j);
        }
    }
    let shift = |i: usize| i - gone.iter().filter(|&&g| g < i).count();
    for mj in model.joints.iter_mut() {
        mj.parent = mj.parent.map(shift);
    }
    for c in model.capsules.iter_mut() {
        c.joint = shift(c.joint);
    }
}

/// Removes, one at a time and the least needed first, every limb whose
/// median uniquely explained share is under `min_share`, re-scoring after
/// each removal; `poses` (per frame) and `seeds` follow. Returns the number
/// of limbs removed.
pub fn drop_unneeded_limbs(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    data: &[Option<&FrameData>],
    frames: &[usize],
    min_share: f64,
) -> usize {
    let mut removed = 0;
    loop {
        let ls = limbs(model);
        if ls.is_empty() {
            return removed;
        }
        let shares = limb_shares(model, &ls, data, poses, frames);
        let (l, &s) = shares
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("at least one limb");
        if s >= min_share {
            return removed;
        }
        let mut all: Vec<&mut Pose> = poses.iter_mut().chain(seeds.iter_mut().flatten()).collect();
        remove_limb(model, &mut all, &ls[l]);
        removed += 1;
    }
}

/// Parameters of [`grow_missing_limbs`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrowParams {
    /// A surface voxel farther than this (voxels) outside every capsule is
    /// unexplained; default 2.
    pub outside_voxels: f64,
    /// Unexplained surface voxels a connected piece needs to be a limb
    /// candidate in one frame; default 30 (the surface of a limb 3 voxels
    /// thick and 3 long).
    pub min_points: usize,
    /// Share of the frames a candidate must be seen in, at one place of its
    /// parent, to become a limb; default 0.5: the majority of frames. (On a
    /// real four-camera capture, visual-hull wedges stuck to the body were
    /// seen at one place in 30–40% of the frames and grew four false limbs
    /// at 0.3; an arm hanging against the body is apart from the torso's
    /// bone-held capsule in most frames.)
    pub min_support: f64,
    /// Share of a candidate's pieces that must bend (an arm with its
    /// forearm folded, seen whole) for it to grow as two links, upper arm
    /// and forearm; default 1/3. The forearm of a folded arm often lies
    /// against the body, where the torso explains it and the piece is the
    /// upper arm alone, so a third of the frames is enough evidence of a
    /// bend; a straight limb's pieces never bend by the measure's margin.
    pub min_bend_share: f64,
}

impl Default for GrowParams {
    fn default() -> Self {
        GrowParams {
            outside_voxels: 2.0,
            min_points: 30,
            min_support: 0.5,
            min_bend_share: 1.0 / 3.0,
        }
    }
}

/// A connected piece of one frame's unexplained voxels, in the rest frame
/// of the joint whose capsule it touches.
#[derive(Debug, Clone, Copy)]
struct Piece {
    parent: usize,
    /// The piece's point nearest the model, in the parent's frame.
    base: Vector3<f64>,
    /// The piece's point farthest from `base`, in the parent's frame.
    tip: Vector3<f64>,
    /// A piece that bends (an arm whose forearm lies folded back): its
    /// point farthest from `base` (the elbow) and the point farthest from
    /// the line between them (the hand), in the parent's frame.
    bend: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// Connected pieces (26-neighbours on the voxel lattice) of `points`.
fn connected_pieces(points: &[Vector3<f64>], voxel: f64) -> Vec<Vec<usize>> {
    // Lattice cells counted from the first point: voxel centres sit at
    // half-integer multiples of the voxel size when the grid's origin is a
    // multiple of it, where rounding each coordinate on its own would
    // leave a gap of two cells across every coordinate plane.
    let o = points.first().copied().unwrap_or_else(Vector3::zeros);
    let key = |x: &Vector3<f64>| {
        [
            ((x.x - o.x) / voxel).round() as i64,
            ((x.y - o.y) / voxel).round() as i64,
            ((x.z - o.z) / voxel).round() as i64,
        ]
    };
    let cells: std::collections::HashMap<[i64; 3], usize> = points
        .iter()
        .enumerate()
        .map(|(i, x)| (key(x), i))
        .collect();
    let mut piece = vec![usize::MAX; points.len()];
    let mut out: Vec<Vec<usize>> = Vec::new();
    for start in 0..points.len() {
        if piece[start] != usize::MAX {
            continue;
        }
        let id = out.len();
        let mut members = vec![start];
        piece[start] = id;
        let mut i = 0;
        while i < members.len() {
            let k = key(&points[members[i]]);
            i += 1;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(&n) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            if piece[n] == usize::MAX {
                                piece[n] = id;
                                members.push(n);
                            }
                        }
                    }
                }
            }
        }
        out.push(members);
    }
    out
}

/// Steps (26-neighbour moves through `points`, a piece of lattice points)
/// from `points[from]` to every point; `usize::MAX` for points it does not
/// reach.
fn steps_within(points: &[Vector3<f64>], from: usize, voxel: f64) -> Vec<usize> {
    let o = points[from];
    let key = |x: &Vector3<f64>| {
        [
            ((x.x - o.x) / voxel).round() as i64,
            ((x.y - o.y) / voxel).round() as i64,
            ((x.z - o.z) / voxel).round() as i64,
        ]
    };
    let cells: std::collections::HashMap<[i64; 3], usize> = points
        .iter()
        .enumerate()
        .map(|(i, x)| (key(x), i))
        .collect();
    let mut steps = vec![usize::MAX; points.len()];
    steps[from] = 0;
    let mut queue = std::collections::VecDeque::from([from]);
    while let Some(i) = queue.pop_front() {
        let k = key(&points[i]);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&n) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        if steps[n] == usize::MAX {
                            steps[n] = steps[i] + 1;
                            queue.push_back(n);
                        }
                    }
                }
            }
        }
    }
    steps
}

/// The pieces of unexplained surface voxels in one frame (module docs of
/// [`grow_missing_limbs`]).
fn unexplained_pieces(
    model: &BodyModel,
    pose: &Pose,
    data: &FrameData,
    params: &GrowParams,
) -> Vec<Piece> {
    let v = data.voxel_size;
    let world = model.world(pose);
    let near = super::fit::nearest_capsules(model, &world, &data.points);
    let mut far: Vec<(Vector3<f64>, f64, usize)> = Vec::new();
    for (x, &(d, i)) in data.points.iter().zip(&near) {
        if d > params.outside_voxels * v {
            far.push((*x, d, i));
        }
    }
    let pts: Vec<Vector3<f64>> = far.iter().map(|f| f.0).collect();
    connected_pieces(&pts, v)
        .into_iter()
        .filter(|m| m.len() >= params.min_points)
        .map(|m| {
            // The piece's two ends along its principal line; the one nearer
            // the model's surface is where it joins the body.
            let c = m.iter().map(|&i| far[i].0).sum::<Vector3<f64>>() / m.len() as f64;
            let mut cov = nalgebra::Matrix3::<f64>::zeros();
            for &i in &m {
                let d = far[i].0 - c;
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let u: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imax()).into();
            let along = |i: &usize| (far[*i].0 - c).dot(&u);
            let &lo = m
                .iter()
                .min_by(|a, b| along(a).total_cmp(&along(b)))
                .expect("points");
            let &hi = m
                .iter()
                .max_by(|a, b| along(a).total_cmp(&along(b)))
                .expect("points");
            let (b, t) = if far[lo].1 <= far[hi].1 {
                (lo, hi)
            } else {
                (hi, lo)
            };
            let base = far[b].0;
            let parent = model.capsules[far[b].2].joint;
            let to_rest =
                |x: Vector3<f64>| world.rotations[parent].inverse() * (x - world.positions[parent]);
            // A bend: the point farthest from the base, and the point
            // farthest from the segment between them, well off it.
            // A bend: the point farthest from the base (`a`) and the
            // point farthest from the segment between them (`c`), well off
            // it. Of the two, the one farther from the base in steps
            // through the piece is the hand: `a` for an arm bent at a right
            // angle, `c` for one folded back.
            let member_points: Vec<Vector3<f64>> = m.iter().map(|&i| far[i].0).collect();
            let from = m.iter().position(|&i| i == b).unwrap_or(0);
            let farthest = |x: &Vector3<f64>| (x - base).norm();
            let ia = (0..m.len())
                .max_by(|&i, &k| {
                    farthest(&member_points[i]).total_cmp(&farthest(&member_points[k]))
                })
                .expect("points");
            let seg = member_points[ia] - base;
            let off = |x: &Vector3<f64>| {
                let s = segment_parameter(x, &base, &seg, seg.norm_squared());
                (x - (base + seg * s)).norm()
            };
            let ic = (0..m.len())
                .max_by(|&i, &k| off(&member_points[i]).total_cmp(&off(&member_points[k])))
                .expect("points");
            let bend = (seg.norm() >= 4.0 * v
                && off(&member_points[ic]) >= (5.0 * v).max(0.3 * seg.norm()))
            .then(|| {
                let steps = steps_within(&member_points, from, v);
                let (elbow, hand) = if steps[ic] > steps[ia] {
                    (ia, ic)
                } else {
                    (ic, ia)
                };
                (to_rest(member_points[elbow]), to_rest(member_points[hand]))
            });
            Piece {
                parent,
                base: to_rest(base),
                tip: to_rest(far[t].0),
                bend,
            }
        })
        .collect()
}

/// Adds the limbs `model` lacks: a piece of surface voxels that no
/// capsule of `probe` (the same skeleton, shaped by
/// [`super::measure_bone_shapes`]) explains (farther than `outside_voxels` outside every one),
/// seen in at least `min_support` (default: most) of `frames` at one place
/// of one joint's frame, becomes a new one-link limb on that joint. This is how a limb
/// that pass 2 never saw as its own branch often enough (an arm that hangs
/// against the body in most frames and is seen apart only now and then,
/// or alternately with the head) or a held object enters the model, while
/// ghosts and flipped voxels, which sit at no fixed place of the body, do
/// not.
///
/// Per frame the pieces are the 26-connected sets of unexplained surface
/// voxels with at least `min_points` members; each is carried into the
/// rest frame of the joint whose capsule is nearest its base (its point
/// nearest the model). Pieces of one joint with an end (either: a hand
/// held against the body makes the hand's end the nearer one) within four
/// voxels of a seed piece's end form a candidate; a candidate seen in
/// enough frames becomes a joint at the median base, with an End Site at
/// the median direction and the 90th-percentile length (a limb is seen
/// shortened where it touches the body), two capsules along it, and no
/// rotation (its direction in the rest pose) in every pose and seed; the
/// caller measures its shape and tracks it. A candidate whose pieces bend
/// in at least `min_bend_share` of them (a piece's point farthest from its
/// base and the point farthest from that segment, 5 voxels and 30 % of its
/// length off it: elbow and hand, ordered by steps through the piece)
/// grows as two links instead, `g{k}_l0` to the median elbow and `g{k}_l1`
/// on to the hand (90th-percentile length). A parent that had an End Site
/// keeps it on a joint of its own (`{parent}_end`, where the new limbs'
/// bases end along the End Site's axis, with the capsules beyond), since a
/// BVH joint with children has no End Site; a limb that starts at the End
/// Site replaces it instead. Returns the number of limbs added; their
/// joints are named `g{k}_l0`.
pub fn grow_missing_limbs(
    probe: &BodyModel,
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    data: &[Option<&FrameData>],
    frames: &[usize],
    params: &GrowParams,
) -> usize {
    let mut pieces: Vec<(usize, Piece)> = Vec::new();
    let mut seen_frames = 0usize;
    let mut voxel = 0.0;
    for &t in frames {
        let Some(d) = data[t] else { continue };
        seen_frames += 1;
        voxel = d.voxel_size;
        pieces.extend(
            unexplained_pieces(probe, &poses[t], d, params)
                .into_iter()
                .map(|p| (t, p)),
        );
    }
    if pieces.is_empty() || seen_frames == 0 {
        return 0;
    }
    let need = ((params.min_support * seen_frames as f64).ceil() as usize).max(2);
    let new_limbs = attachments(&pieces, need, voxel, params.min_bend_share);
    let first_track = model
        .joints
        .iter()
        .filter_map(|j| j.track_link.map(|(k, _)| k + 1))
        .max()
        .unwrap_or(0);
    for (k, limb) in new_limbs.iter().enumerate() {
        let links: Vec<(Vector3<f64>, Vector3<f64>)> = std::iter::once((limb.base, limb.end))
            .chain(limb.second.map(|s| (limb.end, s)))
            .collect();
        for (i, &(offset, end)) in links.iter().enumerate() {
            let j = model.joints.len();
            let last = i + 1 == links.len();
            model.joints.push(crate::sequence::motion::MotionJoint {
                name: format!("g{k}_l{i}"),
                parent: Some(if i == 0 { limb.parent } else { j - 1 }),
                offset: offset.into(),
                end_site: last.then(|| end.into()),
                track_link: Some((first_track + k, i)),
            });
            for piece in 0..2 {
                model.capsules.push(super::body::Capsule {
                    joint: j,
                    a: (end * (piece as f64 / 2.0)).into(),
                    b: (end * ((piece + 1) as f64 / 2.0)).into(),
                    ra: 1.5 * voxel,
                    rb: 1.5 * voxel,
                });
            }
            for p in poses.iter_mut().chain(seeds.iter_mut().flatten()) {
                p.local.push(nalgebra::UnitQuaternion::identity());
            }
        }
    }
    // A joint that gained a limb and had an End Site (a chest whose link
    // ran on to the head) keeps that end as a segment of its own: a joint
    // where the new limbs' bases end along the End Site's axis, which
    // takes the End Site and the capsules beyond it (a BVH joint with
    // children has no End Site), unless a new limb starts at the End Site.
    let mut parents: Vec<usize> = new_limbs.iter().map(|l| l.parent).collect();
    parents.sort_unstable();
    parents.dedup();
    for p in parents {
        let Some(end) = model.joints[p].end_site.map(Vector3::from) else {
            continue;
        };
        let len = end.norm();
        if len < 1e-9 {
            continue;
        }
        // A limb grown at the End Site continues the chain (a forearm on
        // an upper arm): it replaces the End Site.
        if new_limbs
            .iter()
            .any(|l| l.parent == p && (l.base - end).norm() <= 3.0 * voxel)
        {
            model.joints[p].end_site = None;
            continue;
        }
        let unit = end / len;
        let reach = new_limbs
            .iter()
            .filter(|l| l.parent == p)
            .map(|l| l.base.dot(&unit))
            .fold(0.0, f64::max);
        let cut = unit * reach.clamp(0.0, 0.8 * len);
        let k = model.joints.len();
        let track_link = model.joints[p].track_link.map(|(t, i)| (t, i + 1));
        model.joints[p].end_site = None;
        model.joints.push(crate::sequence::motion::MotionJoint {
            name: format!("{}_end", model.joints[p].name),
            parent: Some(p),
            offset: cut.into(),
            end_site: Some((end - cut).into()),
            track_link,
        });
        for c in model.capsules.iter_mut().filter(|c| c.joint == p) {
            let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
            if mid.dot(&unit) > cut.norm() {
                c.joint = k;
                c.a = (Vector3::from(c.a) - cut).into();
                c.b = (Vector3::from(c.b) - cut).into();
            }
        }
        for pose in poses.iter_mut().chain(seeds.iter_mut().flatten()) {
            pose.local.push(nalgebra::UnitQuaternion::identity());
        }
    }
    new_limbs.len()
}

/// Clusters the pieces `(frame, piece)` of [`grow_missing_limbs`] into
/// limbs: `(parent joint, base, base → end)` in the parent's frame, for
/// each place of a joint where pieces of at least `need` frames attach.
///
/// Each limb is grown on its own. (Measured alternative, December 25,
/// 2026: a runner's bent arm can grow as two limbs in one call, the upper
/// arm on the chest and the forearm, swinging in front of the hip, on the
/// pelvis. Joining a one-link limb to another whose free end its piece
/// starts from within 6 voxels in most common frames, the one whose base
/// scatters more in its parent's frame as the continuation, fixed that
/// clip (`cmu_16_36_run` from a third in, 5 mm phase: end effectors 4.01
/// -> 2.75 voxels, the left hand 12.1 -> 1.9) but over the four lattice
/// phases of the real-motion report changed 4 runs of 200, one of them a
/// walk whose two wrong limbs it joined into a 540 mm arm (1.95 -> 5.20
/// voxels): mean end effectors 1.88 either way. At 3 voxels it joined
/// nothing: the pieces are 2 to 7 voxels apart, the elbow between them
/// explained by the trunk.)
fn attachments(
    pieces: &[(usize, Piece)],
    need: usize,
    voxel: f64,
    min_bend_share: f64,
) -> Vec<Attachment> {
    let radius = 4.0 * voxel;
    // Either end of a piece may be where the limb joins the body: the end
    // nearer the model usually is, but a hand held against the chest makes
    // the hand's end the nearer one while the shoulder's end is free. A
    // piece supports an attachment point when one of its ends lies within
    // `radius` of it; that end is its base for this limb.
    let ends = |p: &Piece| [(p.base, p.tip), (p.tip, p.base)];
    let mut used = vec![false; pieces.len()];
    let mut new_limbs: Vec<Attachment> = Vec::new();
    // Seeds in order of how many frames they gather: the densest first.
    loop {
        // (frames, members as (piece, its base, its tip)).
        type Members = Vec<(usize, Vector3<f64>, Vector3<f64>)>;
        let mut best: Option<(usize, Members)> = None;
        for (i, (_, p)) in pieces.iter().enumerate() {
            if used[i] {
                continue;
            }
            for (seed, _) in ends(p) {
                let mut members: Members = Vec::new();
                let mut frames_in: Vec<usize> = Vec::new();
                for (j, (tj, q)) in pieces.iter().enumerate() {
                    if used[j] || q.parent != p.parent {
                        continue;
                    }
                    let near = ends(q)
                        .into_iter()
                        .map(|(b, t)| ((b - seed).norm(), b, t))
                        .min_by(|a, b| a.0.total_cmp(&b.0))
                        .expect("two ends");
                    if near.0 <= radius {
                        members.push((j, near.1, near.2));
                        frames_in.push(*tj);
                    }
                }
                frames_in.sort_unstable();
                frames_in.dedup();
                let n = frames_in.len();
                if n >= need && best.as_ref().is_none_or(|(m, _)| n > *m) {
                    best = Some((n, members));
                }
            }
        }
        let Some((_, members)) = best else { break };
        for &(j, _, _) in &members {
            used[j] = true;
        }
        let parent = pieces[members[0].0].1.parent;
        let med = |f: &dyn Fn(&Vector3<f64>) -> f64| {
            let mut v: Vec<f64> = members.iter().map(|m| f(&m.1)).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        };
        let base = Vector3::new(med(&|b| b.x), med(&|b| b.y), med(&|b| b.z));
        let dir = members
            .iter()
            .map(|(_, b, t)| (t - b).normalize())
            .sum::<Vector3<f64>>();
        let mut lengths: Vec<f64> = members.iter().map(|(_, b, t)| (t - b).norm()).collect();
        lengths.sort_by(|a, b| a.total_cmp(b));
        let length = lengths[((lengths.len() - 1) as f64 * 0.9).round() as usize];
        if dir.norm() < 1e-9 || length < 2.0 * voxel {
            continue;
        }
        // Most members bend (seen from their own base): an upper arm to
        // the elbow and a forearm from there, each at its median direction,
        // the upper arm at its median length, the forearm at its 90th
        // percentile (it is seen shortened where it touches the body).
        let bends: Vec<(Vector3<f64>, Vector3<f64>)> = members
            .iter()
            .filter_map(|&(j, b, _)| {
                let p = &pieces[j].1;
                p.bend
                    .filter(|_| (b - p.base).norm() < 1e-9)
                    .map(|(e, h)| (e - b, h - e))
            })
            .collect();
        let median_vector = |v: &[Vector3<f64>], q: f64| {
            let dir: Vector3<f64> = v.iter().map(|x| x.normalize()).sum();
            let mut len: Vec<f64> = v.iter().map(|x| x.norm()).collect();
            len.sort_by(|a, b| a.total_cmp(b));
            (dir.norm() > 1e-9)
                .then(|| dir.normalize() * len[((len.len() - 1) as f64 * q).round() as usize])
        };
        if bends.len() as f64 >= min_bend_share * members.len() as f64 {
            let upper: Vec<Vector3<f64>> = bends.iter().map(|b| b.0).collect();
            let fore: Vec<Vector3<f64>> = bends.iter().map(|b| b.1).collect();
            if let (Some(end), Some(fore)) = (median_vector(&upper, 0.5), median_vector(&fore, 0.9))
            {
                new_limbs.push(Attachment {
                    parent,
                    base,
                    end,
                    second: Some(fore),
                });
                continue;
            }
        }
        new_limbs.push(Attachment {
            parent,
            base,
            end: dir.normalize() * length,
            second: None,
        });
    }
    new_limbs
}

/// A limb to grow ([`attachments`]), in its parent's rest frame.
#[derive(Debug, Clone, Copy)]
struct Attachment {
    parent: usize,
    /// Where it joins the parent.
    base: Vector3<f64>,
    /// Base to the end of its first link.
    end: Vector3<f64>,
    /// Its second link (a bent arm's forearm), from `end`.
    second: Option<Vector3<f64>>,
}

/// Variance of the distances of `pts` from the line through `origin` along
/// `dir` (unit), or from the nearer of two such rays when `second` is
/// given: `(split point, direction)` continues the first ray from the split.
fn radial_variance(
    pts: &[Vector3<f64>],
    dir: &Vector3<f64>,
    second: Option<(Vector3<f64>, Vector3<f64>)>,
) -> f64 {
    let dist = |y: &Vector3<f64>| {
        let along = y.dot(dir);
        let first = (y - dir * along).norm();
        match second {
            None => first,
            Some((p, d)) => {
                let a = (y - p).dot(&d).max(0.0);
                let second = (y - p - d * a).norm();
                if along <= p.norm() {
                    first.min(second)
                } else {
                    second
                }
            }
        }
    };
    let n = pts.len() as f64;
    let mean = pts.iter().map(dist).sum::<f64>() / n;
    pts.iter().map(|y| (dist(y) - mean).powi(2)).sum::<f64>() / n
}

/// The principal direction of `pts` about `origin` (a line through it),
/// oriented along `hint`.
fn direction_about(
    pts: &[Vector3<f64>],
    origin: &Vector3<f64>,
    hint: &Vector3<f64>,
) -> Vector3<f64> {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for y in pts {
        let d = y - origin;
        m += d * d.transpose();
    }
    let eig = m.symmetric_eigen();
    let d: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imax()).into();
    if d.dot(hint) < 0.0 {
        -d
    } else {
        d
    }
}

/// Splits every leaf link that bends: a joint the model missed (an elbow
/// on a grown arm, an ankle). Per sampled frame, the surface voxels of the
/// link's capsules (nearest to them, at most 1.5 voxels outside) are carried into the link's
/// frame and fitted by one ray from the joint and by two rays meeting at a
/// fraction `u ∈ {0.3, 0.4, …, 1.0}` of the link (1.0: a forearm folded
/// beyond an End Site that sits at the elbow); the measure is the
/// variance of the voxels' distances from the rays (a straight tube has
/// one radius; a bent tube fitted straight does not). A link whose median
/// two-ray variance is under half its median one-ray variance, with the
/// rays bent by more than 20° in the median frame, gets a joint at the
/// rays' meeting point for the best `u` (the median over frames, in the
/// link's frame; its name the link's with `_2`), which takes the capsules
/// beyond it (at least the outermost) and an End Site at the second ray's
/// reach (the median over frames of its voxels' 98th-percentile
/// projection less their median distance from it); poses and seeds get no
/// rotation there. With
/// `lone_only`, only limbs of one link are tried (a grown arm: shoulder to
/// hand). Returns the number of links split.
pub fn split_bent_links(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    data: &[Option<&FrameData>],
    frames: &[usize],
    lone_only: bool,
) -> usize {
    const FRACTIONS: [f64; 8] = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];
    let children = model.children();
    let lone = |j: usize| match model.joints[j].parent {
        None => true,
        Some(p) => model.joints[p].parent.is_none() || children[p].len() > 1,
    };
    let leaves: Vec<usize> = (0..model.joint_count())
        .filter(|&j| children[j].is_empty() && model.joints[j].end_site.is_some())
        .filter(|&j| !lone_only || lone(j))
        .collect();
    // Per leaf: per frame, its voxels in its own frame.
    let mut local: Vec<Vec<Vec<Vector3<f64>>>> = vec![Vec::new(); leaves.len()];
    for &t in frames {
        let Some(d) = data[t] else { continue };
        let v = d.voxel_size;
        let world = model.world(&poses[t]);
        let mut mine: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); leaves.len()];
        let near = super::fit::nearest_capsules(model, &world, &d.points);
        for (x, &(sd, c)) in d.points.iter().zip(&near) {
            if sd > 1.5 * v {
                continue;
            }
            let j = model.capsules[c].joint;
            if let Some(l) = leaves.iter().position(|&x| x == j) {
                mine[l].push(world.rotations[j].inverse() * (x - world.positions[j]));
            }
        }
        for (l, pts) in mine.into_iter().enumerate() {
            if pts.len() >= 20 {
                local[l].push(pts);
            }
        }
    }
    let median = |mut v: Vec<f64>| -> f64 {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let mut splits: Vec<(usize, Vector3<f64>, Vector3<f64>)> = Vec::new();
    for (l, &j) in leaves.iter().enumerate() {
        let per_frame = &local[l];
        if per_frame.len() < 3 {
            continue;
        }
        let e = Vector3::from(model.joints[j].end_site.expect("a leaf"));
        let len = e.norm();
        if len < 1e-9 {
            continue;
        }
        let zero = Vector3::zeros();
        let one: Vec<f64> = per_frame
            .iter()
            .map(|pts| radial_variance(pts, &direction_about(pts, &zero, &e), None))
            .collect();
        // (variance, bend, split points, far ends) of the best fraction.
        type Best = (f64, f64, Vec<Vector3<f64>>, Vec<Vector3<f64>>);
        let mut best: Option<Best> = None;
        for u in FRACTIONS {
            let mut var = Vec::with_capacity(per_frame.len());
            let mut bend = Vec::with_capacity(per_frame.len());
            let mut at = Vec::with_capacity(per_frame.len());
            let mut ends = Vec::with_capacity(per_frame.len());
            for pts in per_frame {
                let d0 = direction_about(pts, &zero, &e);
                let (near, far): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) =
                    pts.iter().partition(|y| y.dot(&d0) <= u * len);
                if near.len() < 8 || far.len() < 8 {
                    var.push(f64::INFINITY);
                    bend.push(0.0);
                    continue;
                }
                let da = direction_about(&near, &zero, &d0);
                let p = da * (u * len);
                let db = direction_about(&far, &p, &da);
                var.push(radial_variance(pts, &da, Some((p, db))));
                bend.push(da.angle(&db).to_degrees());
                at.push(p);
                // The far ray's end: its voxels' 98th-percentile reach
                // less their median distance from it (the cap's radius).
                let mut reach: Vec<f64> = far.iter().map(|y| (y - p).dot(&db)).collect();
                let mut radius: Vec<f64> = far
                    .iter()
                    .map(|y| {
                        let d = y - p;
                        (d - db * d.dot(&db)).norm()
                    })
                    .collect();
                let r = crate::algo::stats::quantile(&mut reach, 0.98).unwrap_or(0.0)
                    - crate::algo::stats::quantile(&mut radius, 0.5).unwrap_or(0.0);
                ends.push(p + db * r.max(0.0));
            }
            let (v, b) = (median(var), median(bend));
            if best.as_ref().is_none_or(|x| v < x.0) {
                best = Some((v, b, at, ends));
            }
        }
        let Some((v2, bend, at, ends)) = best else {
            continue;
        };
        if v2 < 0.5 * median(one) && bend > 20.0 && !at.is_empty() {
            let c = |v: &[Vector3<f64>], k: usize| median(v.iter().map(|p| p[k]).collect());
            let cut = Vector3::new(c(&at, 0), c(&at, 1), c(&at, 2));
            let end = Vector3::new(c(&ends, 0), c(&ends, 1), c(&ends, 2));
            splits.push((j, cut, end));
        }
    }
    for &(j, cut, e) in &splits {
        let k = model.joints.len();
        let name = format!("{}_2", model.joints[j].name);
        let track_link = model.joints[j].track_link.map(|(t, i)| (t, i + 1));
        model.joints[j].end_site = None;
        model.joints.push(crate::sequence::motion::MotionJoint {
            name,
            parent: Some(j),
            offset: cut.into(),
            end_site: Some((e - cut).into()),
            track_link,
        });
        let unit = cut / cut.norm();
        let mut moved = false;
        for c in model.capsules.iter_mut().filter(|c| c.joint == j) {
            let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
            if mid.dot(&unit) > cut.norm() {
                c.joint = k;
                c.a = (Vector3::from(c.a) - cut).into();
                c.b = (Vector3::from(c.b) - cut).into();
                moved = true;
            }
        }
        if !moved {
            // A bend at the link's end (a forearm beyond an End Site at
            // the elbow): its outermost capsule goes along the new link.
            let along = |c: &super::body::Capsule| {
                (0.5 * (Vector3::from(c.a) + Vector3::from(c.b))).dot(&unit)
            };
            if let Some(c) = model
                .capsules
                .iter_mut()
                .filter(|c| c.joint == j)
                .max_by(|a, b| along(a).total_cmp(&along(b)))
            {
                c.joint = k;
                c.a = [0.0; 3];
                c.b = (e - cut).into();
            }
        }
        for p in poses.iter_mut().chain(seeds.iter_mut().flatten()) {
            p.local.push(nalgebra::UnitQuaternion::identity());
        }
    }
    splits.len()
}

/// Inserts a joint before joint `c` (between it and its parent), at
/// `offset` in the parent's rest axes: `c` and the capsules of the
/// parent's link to `c` (`link_capsules`) move to the new joint's frame.
/// Joints keep parents before children (the new joint takes index `c`);
/// poses and seeds get no rotation there. Returns the new joint's index.
fn insert_joint_before(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    c: usize,
    offset: Vector3<f64>,
    link_capsules: &[usize],
) -> usize {
    let p = model.joints[c].parent.expect("a joint with a parent");
    let name = format!("{}_0", model.joints[c].name);
    for (i, cap) in model.capsules.iter_mut().enumerate() {
        if link_capsules.contains(&i) {
            cap.joint = c;
            cap.a = (Vector3::from(cap.a) - offset).into();
            cap.b = (Vector3::from(cap.b) - offset).into();
        } else if cap.joint >= c {
            cap.joint += 1;
        }
    }
    for j in model.joints.iter_mut() {
        if let Some(q) = j.parent.as_mut() {
            if *q >= c {
                *q += 1;
            }
        }
    }
    let old = &mut model.joints[c];
    old.offset = (Vector3::from(old.offset) - offset).into();
    old.parent = Some(c);
    model.joints.insert(
        c,
        crate::sequence::motion::MotionJoint {
            name,
            parent: Some(p),
            offset: offset.into(),
            end_site: None,
            track_link: None,
        },
    );
    for pose in poses.iter_mut().chain(seeds.iter_mut().flatten()) {
        pose.local.insert(c, nalgebra::UnitQuaternion::identity());
    }
    c
}

/// Gives a shared branching point its own joint: when several links of
/// joint `p` end at one place (their joints within `radius_voxels` of
/// their mean, which lies at least `min_link_voxels` from `p`), as pass 2
/// draws a trunk from the pelvis to each shoulder and to the neck, the
/// branching point becomes one joint (a chest) carrying those links, so
/// the trunk can bend there. The capsules of `p` along those links past
/// half-way move with it. Returns the joints inserted.
pub fn join_shared_branch_points(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    voxel: f64,
    radius_voxels: f64,
    min_link_voxels: f64,
) -> usize {
    let mut inserted = 0;
    // One branching point at a time: indices shift with every insertion.
    'again: loop {
        let children = model.children();
        for p in 0..model.joint_count() {
            let kids = &children[p];
            if kids.len() < 2 {
                continue;
            }
            let off = |k: usize| Vector3::from(model.joints[k].offset);
            // The largest group of children within the radius of its mean
            // (grown from each child's nearest neighbours).
            let mut best: Vec<usize> = Vec::new();
            for &k in kids {
                let mut group: Vec<usize> = kids
                    .iter()
                    .copied()
                    .filter(|&i| (off(i) - off(k)).norm() <= 2.0 * radius_voxels * voxel)
                    .collect();
                loop {
                    let mean =
                        group.iter().map(|&i| off(i)).sum::<Vector3<f64>>() / group.len() as f64;
                    let Some((worst, d)) = group
                        .iter()
                        .map(|&i| (i, (off(i) - mean).norm()))
                        .max_by(|a, b| a.1.total_cmp(&b.1))
                    else {
                        break;
                    };
                    if d <= radius_voxels * voxel {
                        break;
                    }
                    group.retain(|&i| i != worst);
                }
                if group.len() > best.len() {
                    best = group;
                }
            }
            if best.len() < 2 {
                continue;
            }
            let mean = best.iter().map(|&i| off(i)).sum::<Vector3<f64>>() / best.len() as f64;
            if mean.norm() < min_link_voxels * voxel {
                continue;
            }
            let link: Vec<Option<usize>> = (0..model.capsules.len())
                .map(|i| capsule_link(model, &children, i))
                .collect();
            let unit = mean.normalize();
            let caps: Vec<usize> = (0..model.capsules.len())
                .filter(|&i| {
                    let c = &model.capsules[i];
                    let mid = 0.5 * (Vector3::from(c.a) + Vector3::from(c.b));
                    c.joint == p
                        && link[i].is_some_and(|k| best.contains(&k))
                        && mid.dot(&unit) > 0.5 * mean.norm()
                })
                .collect();
            let first = *best.iter().min().expect("two children");
            let k = insert_joint_before(model, poses, seeds, first, mean, &caps);
            for &c in &best {
                // Indices at or past the insertion moved up by one.
                let c = if c >= first { c + 1 } else { c };
                if c == k + 1 && model.joints[c].parent == Some(k) {
                    continue;
                }
                let j = &mut model.joints[c];
                j.offset = (Vector3::from(j.offset) - mean).into();
                j.parent = Some(k);
            }
            inserted += 1;
            continue 'again;
        }
        break;
    }
    inserted
}

/// Gives every limb segment that the model carries rigidly on a trunk its
/// own joint: a link from the root, or from a joint with several links,
/// that is long for its thickness (`min_elongation` times its capsules'
/// mean diameter) is a thigh or an upper arm whose hip or shoulder pass 2
/// missed, so the segment cannot swing against the trunk. The new joint
/// goes where the segment's own voxels begin along its axis (their 5th
/// percentile, in the sampled frames of the tracked `poses`): where the
/// limb leaves the trunk; the functional-centre step then moves it to where
/// the segment turns. Returns the joints inserted.
pub fn split_trunk_links(
    model: &mut BodyModel,
    poses: &mut [Pose],
    seeds: &mut [Option<Pose>],
    data: &[Option<&FrameData>],
    frames: &[usize],
    min_elongation: f64,
) -> usize {
    let Some(voxel) = frames.iter().find_map(|&t| data[t].map(|d| d.voxel_size)) else {
        return 0;
    };
    let children = model.children();
    let link: Vec<Option<usize>> = (0..model.capsules.len())
        .map(|i| capsule_link(model, &children, i))
        .collect();
    // Candidate links: (child joint, its capsules on the parent).
    let mut candidates: Vec<(usize, Vec<usize>)> = Vec::new();
    for c in 0..model.joint_count() {
        let Some(p) = model.joints[c].parent else {
            continue;
        };
        if model.joints[p].parent.is_some() && children[p].len() < 2 {
            continue;
        }
        let caps: Vec<usize> = (0..model.capsules.len())
            .filter(|&i| model.capsules[i].joint == p && link[i] == Some(c))
            .collect();
        if caps.is_empty() {
            continue;
        }
        let len = Vector3::from(model.joints[c].offset).norm();
        let r = caps
            .iter()
            .map(|&i| 0.5 * (model.capsules[i].ra + model.capsules[i].rb))
            .sum::<f64>()
            / caps.len() as f64;
        if len < min_elongation * 2.0 * r.max(0.5 * voxel) {
            continue;
        }
        // A limb segment is drawn along its link: capsules that run
        // across it cover a trunk (a spine drawn from the pelvis to each
        // shoulder, its capsules fitted to the chest around it).
        let off = Vector3::from(model.joints[c].offset);
        let u = off / len;
        let along_link = caps.iter().all(|&i| {
            let cap = &model.capsules[i];
            let d = Vector3::from(cap.b) - Vector3::from(cap.a);
            d.norm() > 1e-9 && d.normalize().dot(&u).abs() >= 30f64.to_radians().cos()
        });
        let covered: f64 = caps.iter().map(|&i| model.capsules[i].length()).sum();
        if along_link && covered >= 0.4 * len {
            candidates.push((c, caps));
        }
    }
    if candidates.is_empty() {
        return 0;
    }
    // Per candidate, the positions along its axis of the voxels nearest
    // its capsules, in the parent's frame.
    let mut along: Vec<Vec<f64>> = vec![Vec::new(); candidates.len()];
    for &t in frames {
        let Some(d) = data[t] else { continue };
        let world = model.world(&poses[t]);
        let near = super::fit::nearest_capsules(model, &world, &d.points);
        for (x, &(sd, nc)) in d.points.iter().zip(&near) {
            if sd > 1.5 * voxel {
                continue;
            }
            if let Some(k) = candidates.iter().position(|(_, caps)| caps.contains(&nc)) {
                let c = candidates[k].0;
                let p = model.joints[c].parent.expect("candidates have parents");
                let y = world.rotations[p].inverse() * (x - world.positions[p]);
                let u = Vector3::from(model.joints[c].offset).normalize();
                along[k].push(y.dot(&u));
            }
        }
    }
    // Insert from the highest index down so earlier indices stay valid.
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by_key(|&k| std::cmp::Reverse(candidates[k].0));
    let mut inserted = 0;
    for k in order {
        let (c, caps) = &candidates[k];
        let s = &mut along[k];
        if s.len() < 20 {
            continue;
        }
        s.sort_by(|a, b| a.total_cmp(b));
        let off = Vector3::from(model.joints[*c].offset);
        let len = off.norm();
        let start = s[s.len() / 20].clamp(0.0, 0.5 * len);
        insert_joint_before(model, poses, seeds, *c, off * (start / len), caps);
        inserted += 1;
    }
    inserted
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::motion::MotionJoint;
    use crate::sequence::track::body::Capsule;
    use crate::sequence::track::surface_data;
    use crate::volume::PointVolume;
    use nalgebra::UnitQuaternion;

    const VS: f64 = 10.0;

    fn joint(name: &str, offset: [f64; 3], end: [f64; 3]) -> MotionJoint {
        MotionJoint {
            name: name.into(),
            parent: Some(0),
            offset,
            end_site: Some(end),
            track_link: None,
        }
    }

    fn cap(joint: usize, a: [f64; 3], b: [f64; 3], r: f64) -> Capsule {
        Capsule {
            joint,
            a,
            b,
            ra: r,
            rb: r,
        }
    }

    /// A torso with two arms, plus a copy of the right arm and a ghost limb
    /// pointing forward from the hips: only the torso and the two arms are
    /// in the voxels.
    fn model() -> BodyModel {
        BodyModel {
            joints: vec![
                MotionJoint {
                    name: "root".into(),
                    parent: None,
                    offset: [0.0; 3],
                    end_site: None,
                    track_link: None,
                },
                joint("left", [110.0, 130.0, 0.0], [250.0, 0.0, 0.0]),
                joint("right", [-110.0, 130.0, 0.0], [-250.0, 0.0, 0.0]),
                joint("copy", [-110.0, 130.0, 0.0], [-245.0, 5.0, 0.0]),
                joint("ghost", [0.0, -120.0, 60.0], [0.0, 0.0, 300.0]),
            ],
            capsules: vec![
                cap(0, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
                cap(1, [0.0; 3], [250.0, 0.0, 0.0], 30.0),
                cap(2, [0.0; 3], [-250.0, 0.0, 0.0], 30.0),
                cap(3, [0.0; 3], [-245.0, 5.0, 0.0], 30.0),
                cap(4, [0.0; 3], [0.0, 0.0, 300.0], 30.0),
            ],
        }
    }

    /// Voxels of capsules `real` of `m` at `pose`.
    fn voxelise(m: &BodyModel, pose: &Pose, real: &[usize]) -> PointVolume {
        let world = m.world(pose);
        let axes = m.capsule_axes(&world);
        let mut pts = Vec::new();
        for i in -50..50 {
            for j in -50..50 {
                for k in -50..50 {
                    let x = Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * VS;
                    let inside = real.iter().any(|&c| {
                        let (a, b) = &axes[c];
                        let ab = b - a;
                        let s = segment_parameter(&x, a, &ab, ab.norm_squared());
                        (x - (a + ab * s)).norm() <= m.capsules[c].ra
                    });
                    if inside {
                        pts.push([i, j, k]);
                    }
                }
            }
        }
        PointVolume::from_indices([0.0; 3], VS, pts).unwrap()
    }

    fn pose(deg: f64) -> Pose {
        let mut p = Pose::rest(5, Vector3::new(0.0, 0.0, 0.0));
        p.local[1] = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (deg - 30.0).to_radians());
        p.local[2] = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (30.0 - deg).to_radians());
        p.local[3] = p.local[2];
        p
    }

    #[test]
    fn limbs_are_the_leaf_chains_with_their_capsules() {
        let ls = limbs(&model());
        assert_eq!(ls.len(), 4);
        for (l, j) in ls.iter().zip(1..) {
            assert_eq!(l.joints, vec![j]);
            assert_eq!(l.capsules, vec![j], "the torso belongs to no limb");
        }
    }

    #[test]
    fn a_copy_and_a_ghost_go_and_the_arms_stay() {
        let m = model();
        let mut poses: Vec<Pose> = (0..4).map(|t| pose(20.0 * t as f64)).collect();
        let vols: Vec<PointVolume> = poses.iter().map(|p| voxelise(&m, p, &[0, 1, 2])).collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let frames = [0, 1, 2, 3];
        let shares = limb_shares(&m, &limbs(&m), &data, &poses, &frames);
        assert!(
            shares[0] > 0.4,
            "a real arm explains its surface: {shares:?}"
        );
        assert!(shares[3] < 0.05, "the ghost explains nothing: {shares:?}");
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None, None, None];
        let mut m2 = m.clone();
        let removed = drop_unneeded_limbs(&mut m2, &mut poses, &mut seeds, &data, &frames, 0.15);
        assert_eq!(removed, 2);
        let names: Vec<&str> = m2.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names.len(), 3);
        assert!(names.contains(&"left"));
        assert!(names.contains(&"right") ^ names.contains(&"copy"));
        assert!(poses.iter().all(|p| p.local.len() == 3));
        assert_eq!(seeds[0].as_ref().unwrap().local.len(), 3);
        assert_eq!(m2.capsules.len(), 3);
        assert!(m2.capsules.iter().all(|c| c.joint < 3));
        m2.validate().unwrap();
        // The threshold 0 keeps everything.
        let mut m3 = m.clone();
        let mut p3: Vec<Pose> = (0..4).map(|t| pose(20.0 * t as f64)).collect();
        assert_eq!(
            drop_unneeded_limbs(&mut m3, &mut p3, &mut [], &data, &frames, 0.0),
            0
        );
    }

    #[test]
    fn a_limb_the_model_lacks_is_grown_where_its_voxels_are_and_a_ghost_is_not() {
        // The truth: torso and both arms; the model: torso and left arm.
        let truth = model();
        let mut m = model();
        for j in [4, 3, 2] {
            let l = limbs(&m).into_iter().find(|l| l.joints == vec![j]).unwrap();
            remove_limb(&mut m, &mut [], &l);
        }
        assert_eq!(m.joint_count(), 2);
        let frames: Vec<usize> = (0..6).collect();
        let true_poses: Vec<Pose> = frames.iter().map(|&t| pose(6.0 * t as f64)).collect();
        // A ghost blob at a different place of the body in every frame.
        let vols: Vec<PointVolume> = true_poses
            .iter()
            .enumerate()
            .map(|(t, p)| {
                let v = voxelise(&truth, p, &[0, 1, 2]);
                let mut pts: Vec<[i32; 3]> = v.voxels().to_vec();
                let c = [-30 + 12 * t as i32, -35, 15 - 6 * t as i32];
                // 4 × 4 × 4 voxels: 56 on its surface, a piece big enough.
                for d in 0..64 {
                    pts.push([c[0] + d % 4, c[1] + (d / 4) % 4, c[2] + d / 16]);
                }
                PointVolume::from_indices([0.0; 3], VS, pts).unwrap()
            })
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let mut poses: Vec<Pose> = true_poses
            .iter()
            .map(|p| Pose {
                root: p.root,
                local: p.local[..2].to_vec(),
            })
            .collect();
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None];
        let probe = m.clone();
        let grown = grow_missing_limbs(
            &probe,
            &mut m,
            &mut poses,
            &mut seeds,
            &data,
            &frames,
            &GrowParams::default(),
        );
        assert_eq!(grown, 1, "the right arm, and not the ghost");
        m.validate().unwrap();
        let g = m.joint_count() - 1;
        assert_eq!(m.joints[g].name, "g0_l0");
        assert_eq!(m.joints[g].parent, Some(0));
        assert!(poses.iter().all(|p| p.local.len() == 3));
        assert_eq!(seeds[0].as_ref().unwrap().local.len(), 3);
        // With no rotation of its own, the grown limb points along the
        // arm's median direction: its end lies near the true hand there.
        let mid = &true_poses[3];
        let tw = truth.world(mid);
        let hand = tw.positions[2] + tw.rotations[2] * Vector3::new(-250.0, 0.0, 0.0);
        let w = m.world(&poses[3]);
        let end = w.positions[g] + w.rotations[g] * Vector3::from(m.joints[g].end_site.unwrap());
        assert!(
            (end - hand).norm() < 4.0 * VS,
            "grown end {end:?} against the hand {hand:?}"
        );
    }

    #[test]
    fn a_bent_arm_the_model_lacks_grows_as_upper_arm_and_forearm() {
        // The truth: torso, left arm, and a right arm folded at the elbow
        // (upper arm 250 mm outwards, forearm 200 mm forwards and up, 110°
        // of flexion); the model: torso and left arm.
        let mut truth = model();
        truth.joints.truncate(3);
        truth.capsules.truncate(3);
        truth.joints[2].end_site = None;
        let fore = Vector3::new(
            0.0,
            200.0 * 20f64.to_radians().sin(),
            200.0 * 20f64.to_radians().cos(),
        );
        truth.joints.push(MotionJoint {
            name: "right_fore".into(),
            parent: Some(2),
            offset: [-250.0, 0.0, 0.0],
            end_site: Some(fore.into()),
            track_link: None,
        });
        truth.capsules.push(cap(3, [0.0; 3], fore.into(), 28.0));
        let mut m = model();
        for j in [4, 3, 2] {
            let l = limbs(&m).into_iter().find(|l| l.joints == vec![j]).unwrap();
            remove_limb(&mut m, &mut [], &l);
        }
        let frames: Vec<usize> = (0..6).collect();
        let true_poses: Vec<Pose> = frames
            .iter()
            .map(|&t| {
                let mut p = pose(6.0 * t as f64);
                p.local.truncate(4);
                p.local[3] = UnitQuaternion::identity();
                p
            })
            .collect();
        let vols: Vec<PointVolume> = true_poses
            .iter()
            .map(|p| voxelise(&truth, p, &[0, 1, 2, 3]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let mut poses: Vec<Pose> = true_poses
            .iter()
            .map(|p| Pose {
                root: p.root,
                local: p.local[..2].to_vec(),
            })
            .collect();
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None];
        let probe = m.clone();
        let grown = grow_missing_limbs(
            &probe,
            &mut m,
            &mut poses,
            &mut seeds,
            &data,
            &frames,
            &GrowParams::default(),
        );
        assert_eq!(grown, 1);
        m.validate().unwrap();
        let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["root", "left", "g0_l0", "g0_l1"]);
        assert_eq!(m.joints[3].parent, Some(2));
        assert!(m.joints[2].end_site.is_none());
        assert!(poses.iter().all(|p| p.local.len() == 4));
        // Unrotated, the grown chain lies along the arm's median posture:
        // its elbow and hand near the truth's.
        let (tw, w) = (truth.world(&true_poses[3]), m.world(&poses[3]));
        let hand = tw.positions[3] + tw.rotations[3] * fore;
        let end = w.positions[3] + w.rotations[3] * Vector3::from(m.joints[3].end_site.unwrap());
        assert!(
            (w.positions[3] - tw.positions[3]).norm() < 4.0 * VS,
            "elbow {:?} against {:?}",
            w.positions[3],
            tw.positions[3]
        );
        assert!(
            (end - hand).norm() < 4.0 * VS,
            "hand {end:?} against {hand:?}"
        );
        // A straight arm grows as one link (the test above): a bend is
        // needed for the second.
    }

    #[test]
    fn a_limb_whose_hand_touches_the_body_attaches_at_its_free_end() {
        // An arm of 300 mm from a shoulder at S, seen in 7 frames: in 3 the
        // hand is free (the shoulder end is nearer the body); in 4 the hand
        // lies on the chest at a different place each time, so the piece's
        // end nearer the body is the hand and its far end the shoulder.
        let s = Vector3::new(-100.0, 120.0, 0.0);
        let hand = |t: usize| {
            let a = (20.0 * t as f64).to_radians();
            s + Vector3::new(-300.0 * a.cos(), -300.0 * a.sin(), 10.0 * t as f64)
        };
        let jitter = |t: usize| Vector3::new(0.0, 0.0, 5.0 * t as f64 - 15.0);
        let pieces: Vec<(usize, Piece)> = (0..7)
            .map(|t| {
                let (base, tip) = if t < 3 {
                    (s + jitter(t), hand(t))
                } else {
                    (hand(t), s + jitter(t))
                };
                (
                    t,
                    Piece {
                        parent: 0,
                        base,
                        tip,
                        bend: None,
                    },
                )
            })
            .collect();
        // Most frames (4 of 7) are needed: the shoulder gathers all 7.
        let limbs = attachments(&pieces, 4, VS * 2.0, 1.0 / 3.0);
        assert_eq!(limbs.len(), 1, "{limbs:?}");
        let Attachment {
            parent, base, end, ..
        } = limbs[0];
        assert_eq!(parent, 0);
        assert!(
            (base - s).norm() < 20.0,
            "attached at {base:?}, not at {s:?}"
        );
        assert!((end.norm() - 300.0).abs() < 30.0, "length {}", end.norm());
        assert!(
            end.x < -150.0,
            "it points from the shoulder outwards: {end:?}"
        );
        // The hands' places alone (each seen once) make no limb.
        let hands: Vec<(usize, Piece)> = pieces[3..].to_vec();
        assert!(attachments(&hands, 2, VS * 2.0, 1.0 / 3.0)
            .iter()
            .all(|l| (l.base - s).norm() < 20.0));
    }

    #[test]
    fn a_straight_link_over_a_bent_arm_gets_its_elbow_and_a_straight_one_does_not() {
        // Truth: the left arm bends 40° at its middle (an elbow at 130 mm);
        // the model has one straight link with a wide capsule over it.
        let mut truth = model();
        truth.joints.truncate(2);
        truth.capsules.truncate(2);
        truth.joints[1].end_site = None;
        truth.joints.push(MotionJoint {
            name: "elbow".into(),
            parent: Some(1),
            offset: [130.0, 0.0, 0.0],
            end_site: Some([130.0, 0.0, 0.0]),
            track_link: None,
        });
        truth.capsules[1] = cap(1, [0.0; 3], [130.0, 0.0, 0.0], 30.0);
        truth
            .capsules
            .push(cap(2, [0.0; 3], [130.0, 0.0, 0.0], 30.0));
        let bend = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-40.0f64).to_radians());
        let frames: Vec<usize> = (0..5).collect();
        let true_poses: Vec<Pose> = frames
            .iter()
            .map(|&t| {
                let mut p = Pose::rest(3, Vector3::zeros());
                p.local[1] = UnitQuaternion::from_axis_angle(
                    &Vector3::z_axis(),
                    (10.0 * t as f64 + 20.0).to_radians(),
                );
                p.local[2] = bend;
                p
            })
            .collect();
        let vols: Vec<PointVolume> = true_poses
            .iter()
            .map(|p| voxelise(&truth, p, &[0, 1, 2]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        // The straight model, its link along the chord of the bent arm.
        let mut m = model();
        m.joints.truncate(2);
        m.capsules.truncate(2);
        m.capsules[1] = cap(1, [0.0; 3], [250.0, 0.0, 0.0], 50.0);
        let chord = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-20.0f64).to_radians());
        let mut poses: Vec<Pose> = true_poses
            .iter()
            .map(|p| Pose {
                root: p.root,
                local: vec![p.local[0], p.local[1] * chord],
            })
            .collect();
        let mut seeds: Vec<Option<Pose>> = vec![None; 5];
        let n = split_bent_links(&mut m, &mut poses, &mut seeds, &data, &frames, false);
        assert_eq!(n, 1);
        m.validate().unwrap();
        assert_eq!(m.joint_count(), 3);
        assert_eq!(m.joints[2].name, "left_2");
        assert_eq!(m.joints[2].parent, Some(1));
        assert!(m.joints[1].end_site.is_none() && m.joints[2].end_site.is_some());
        // The new joint sits near the true elbow (within two voxels).
        let elbow_truth = truth.world(&true_poses[2]).positions[2];
        let elbow = m.world(&poses[2]).positions[2];
        assert!(
            (elbow - elbow_truth).norm() < 2.0 * VS,
            "elbow {elbow:?} against {elbow_truth:?}"
        );
        assert!(poses.iter().all(|p| p.local.len() == 3));
        // A straight arm under a straight link is left alone.
        let straight = model();
        let sp: Vec<Pose> = frames.iter().map(|&t| pose(10.0 * t as f64)).collect();
        let vols: Vec<PointVolume> = sp
            .iter()
            .map(|p| voxelise(&straight, p, &[0, 1, 2]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let mut m2 = straight.clone();
        let mut sp2 = sp.clone();
        assert_eq!(
            split_bent_links(&mut m2, &mut sp2, &mut [], &data, &frames, false),
            0
        );
        assert_eq!(m2, straight);
    }

    /// A foot link whose joint sits above the ankle (the shin's lower end,
    /// then the foot across it): the split puts a joint below the link's
    /// joint and the new End Site at the toe.
    #[test]
    fn a_foot_across_its_link_gets_its_end_site_at_the_toe() {
        let toe = [0.0, -40.0, 150.0];
        let mut truth = model();
        truth.joints.truncate(2);
        truth.joints[1].end_site = Some(toe);
        truth.capsules = vec![
            cap(0, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
            cap(1, [0.0; 3], [0.0, -90.0, 0.0], 30.0),
            cap(1, [0.0, -90.0, 0.0], toe, 30.0),
        ];
        let frames: Vec<usize> = (0..5).collect();
        let poses_truth: Vec<Pose> = frames
            .iter()
            .map(|&t| {
                let mut p = Pose::rest(2, Vector3::zeros());
                p.local[1] = UnitQuaternion::from_axis_angle(
                    &Vector3::x_axis(),
                    (8.0 * t as f64 - 16.0).to_radians(),
                );
                p
            })
            .collect();
        let vols: Vec<PointVolume> = poses_truth
            .iter()
            .map(|p| voxelise(&truth, p, &[0, 1, 2]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        // The model: one straight link from the joint to the toe.
        let mut m = truth.clone();
        m.capsules = vec![
            cap(0, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
            cap(1, [0.0; 3], toe, 45.0),
        ];
        let mut poses = poses_truth.clone();
        let n = split_bent_links(&mut m, &mut poses, &mut [], &data, &frames, false);
        assert_eq!(n, 1);
        m.validate().unwrap();
        let (tip, ankle) = (Vector3::from(toe), Vector3::new(0.0f64, -90.0, 0.0));
        let cut = Vector3::from(m.joints[2].offset);
        // Below the joint, towards the ankle.
        assert!(
            cut.y < -0.3 * ankle.y.abs() && cut.y > ankle.y - 2.0 * VS,
            "cut at {cut:?}"
        );
        let end = cut + Vector3::from(m.joints[2].end_site.expect("the new leaf's End Site"));
        assert!(
            (end - tip).norm() < 2.0 * VS,
            "End Site at {end:?}, toe {tip:?}"
        );
    }

    /// A forearm folded at a fixed right angle (a runner's), which the
    /// model carries rigidly on the upper arm's link: its End Site at the
    /// elbow, its outer capsule along the forearm. The bend sits at the
    /// link's end; the split puts the elbow there and the new End Site at
    /// the hand.
    #[test]
    fn a_forearm_folded_beyond_the_end_site_gets_its_elbow_and_hand() {
        let mut truth = model();
        truth.joints.truncate(2);
        truth.capsules.truncate(2);
        truth.joints[1].end_site = None;
        truth.joints.push(MotionJoint {
            name: "elbow".into(),
            parent: Some(1),
            offset: [160.0, 0.0, 0.0],
            end_site: Some([120.0, 0.0, 0.0]),
            track_link: None,
        });
        truth.capsules[1] = cap(1, [0.0; 3], [160.0, 0.0, 0.0], 30.0);
        truth
            .capsules
            .push(cap(2, [0.0; 3], [120.0, 0.0, 0.0], 30.0));
        let fold = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-90.0f64).to_radians());
        let frames: Vec<usize> = (0..5).collect();
        let true_poses: Vec<Pose> = frames
            .iter()
            .map(|&t| {
                let mut p = Pose::rest(3, Vector3::zeros());
                p.local[1] = UnitQuaternion::from_axis_angle(
                    &Vector3::z_axis(),
                    (10.0 * t as f64 + 20.0).to_radians(),
                );
                p.local[2] = fold;
                p
            })
            .collect();
        let vols: Vec<PointVolume> = true_poses
            .iter()
            .map(|p| voxelise(&truth, p, &[0, 1, 2]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        // The rigid model: one link, End Site at the elbow, the forearm
        // covered by the link's outer capsule.
        let mut m = model();
        m.joints.truncate(2);
        m.capsules.truncate(2);
        m.joints[1].end_site = Some([160.0, 0.0, 0.0]);
        m.capsules[1] = cap(1, [0.0; 3], [160.0, 0.0, 0.0], 30.0);
        m.capsules
            .push(cap(1, [160.0, 0.0, 0.0], [160.0, -120.0, 0.0], 30.0));
        let mut poses: Vec<Pose> = true_poses
            .iter()
            .map(|p| Pose {
                root: p.root,
                local: vec![p.local[0], p.local[1]],
            })
            .collect();
        let n = split_bent_links(&mut m, &mut poses, &mut [], &data, &frames, true);
        assert_eq!(n, 1);
        m.validate().unwrap();
        assert_eq!(m.joint_count(), 3);
        assert_eq!(m.joints[2].parent, Some(1));
        assert!(
            m.capsules.iter().any(|c| c.joint == 2),
            "the new link carries a capsule"
        );
        let world = m.world(&poses[2]);
        let truth_world = truth.world(&true_poses[2]);
        let elbow = world.positions[2];
        assert!(
            (elbow - truth_world.positions[2]).norm() < 2.0 * VS,
            "elbow {elbow:?} against {:?}",
            truth_world.positions[2]
        );
        let hand = world.positions[2]
            + world.rotations[2] * Vector3::from(m.joints[2].end_site.expect("a leaf"));
        let hand_truth =
            truth_world.positions[2] + truth_world.rotations[2] * Vector3::new(120.0, 0.0, 0.0);
        assert!(
            (hand - hand_truth).norm() < 2.0 * VS,
            "hand {hand:?} against {hand_truth:?}"
        );
    }

    /// A thigh that pass 2 drew from the pelvis to the knee, carried on the
    /// trunk: it gets its own joint where its voxels leave the trunk, the
    /// knee and every capsule keep their rest places, and the trunk's own
    /// short link to an arm is left alone.
    #[test]
    fn a_limb_segment_carried_on_the_trunk_gets_its_own_joint() {
        let root = MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        };
        let thigh = [60.0, -300.0, 0.0];
        let mut m = BodyModel {
            joints: vec![
                root.clone(),
                joint("knee", thigh, [0.0, -180.0, 0.0]),
                joint("arm", [120.0, 150.0, 0.0], [250.0, 0.0, 0.0]),
            ],
            capsules: vec![
                cap(0, [0.0, -60.0, 0.0], [0.0, 200.0, 0.0], 60.0),
                cap(0, [0.0; 3], [30.0, -150.0, 0.0], 35.0),
                cap(0, [30.0, -150.0, 0.0], thigh, 35.0),
                cap(1, [0.0; 3], [0.0, -180.0, 0.0], 30.0),
                cap(2, [0.0; 3], [250.0, 0.0, 0.0], 30.0),
            ],
        };
        // The body itself: the trunk, a thigh from the hip below it, the
        // shank and the arm.
        let truth = BodyModel {
            joints: m.joints.clone(),
            capsules: vec![
                m.capsules[0],
                cap(0, [55.0, -110.0, 0.0], thigh, 35.0),
                m.capsules[3],
                m.capsules[4],
            ],
        };
        let mut poses: Vec<Pose> = (0..3).map(|_| Pose::rest(3, Vector3::zeros())).collect();
        let vols: Vec<PointVolume> = poses
            .iter()
            .map(|p| voxelise(&truth, p, &[0, 1, 2, 3]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let rest_caps = m.capsule_axes(&m.world(&poses[0]));
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None, None];
        let split = split_trunk_links(&mut m, &mut poses, &mut seeds, &data, &[0, 1, 2], 2.5);
        assert_eq!(split, 1);
        m.validate().unwrap();
        let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["root", "knee_0", "knee", "arm"]);
        assert_eq!(m.joints[1].parent, Some(0));
        assert_eq!(m.joints[2].parent, Some(1));
        assert_eq!(m.joints[3].parent, Some(0), "the arm stays on the trunk");
        // Where the thigh's voxels begin below the trunk: about 110-150 mm
        // along the link.
        let hip = Vector3::from(m.joints[1].offset);
        assert!((80.0..=200.0).contains(&hip.norm()), "new joint at {hip:?}");
        assert!(hip.normalize().dot(&Vector3::from(thigh).normalize()) > 0.999);
        // Nothing moved in the rest pose: the knee, the thigh's capsules.
        for p in poses.iter().chain(seeds.iter().flatten()) {
            assert_eq!(p.local.len(), 4);
        }
        let world = m.world(&poses[0]);
        assert!((world.positions[2] - Vector3::from(thigh)).norm() < 1e-9);
        let axes = m.capsule_axes(&world);
        for (a, b) in axes.iter().zip(&rest_caps) {
            assert!((a.0 - b.0).norm() < 1e-9 && (a.1 - b.1).norm() < 1e-9);
        }
        assert_eq!(m.capsules[1].joint, 1);
        assert_eq!(m.capsules[2].joint, 1);
        assert_eq!(m.capsules[3].joint, 2);
        assert_eq!(m.capsules[4].joint, 3);
        // A second call finds nothing more to split.
        assert_eq!(
            split_trunk_links(&mut m, &mut poses, &mut seeds, &data, &[0, 1, 2], 2.5),
            0
        );
    }

    /// A trunk drawn from the pelvis to each shoulder and to the neck (three
    /// links ending within a voxel of one another) gets one chest joint
    /// carrying all three; the legs, far apart at the hips, stay.
    #[test]
    fn links_ending_at_one_place_share_a_new_joint_there() {
        let root = MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        };
        let mut m = BodyModel {
            joints: vec![
                root,
                joint("l_leg", [90.0, -100.0, 0.0], [0.0, -800.0, 0.0]),
                joint("l_arm", [10.0, 400.0, -10.0], [300.0, 0.0, 0.0]),
                joint("r_leg", [-90.0, -100.0, 0.0], [0.0, -800.0, 0.0]),
                joint("r_arm", [-8.0, 395.0, 5.0], [-300.0, 0.0, 0.0]),
                joint("head", [0.0, 410.0, 2.0], [0.0, 250.0, 0.0]),
            ],
            capsules: vec![
                cap(0, [0.0, -50.0, 0.0], [0.0, 180.0, 0.0], 110.0),
                cap(0, [0.0, 180.0, 0.0], [0.0, 400.0, 0.0], 120.0),
                cap(1, [0.0; 3], [0.0, -800.0, 0.0], 60.0),
                cap(2, [0.0; 3], [300.0, 0.0, 0.0], 40.0),
                cap(3, [0.0; 3], [0.0, -800.0, 0.0], 60.0),
                cap(4, [0.0; 3], [-300.0, 0.0, 0.0], 40.0),
                cap(5, [0.0; 3], [0.0, 250.0, 0.0], 80.0),
            ],
        };
        let turn = |deg: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians());
        let mut poses = vec![Pose {
            root: Vector3::new(5.0, 900.0, -3.0),
            local: vec![
                turn(10.0),
                turn(-5.0),
                turn(30.0),
                turn(4.0),
                turn(-20.0),
                turn(7.0),
            ],
        }];
        let before = m.world(&poses[0]);
        let axes_before = m.capsule_axes(&before);
        let mut seeds = vec![Some(poses[0].clone())];
        let joined = join_shared_branch_points(&mut m, &mut poses, &mut seeds, 20.0, 2.0, 4.0);
        assert_eq!(joined, 1);
        m.validate().unwrap();
        let parents: Vec<Option<usize>> = m.joints.iter().map(|j| j.parent).collect();
        // root, l_leg, chest (before l_arm), l_arm, r_leg, r_arm, head.
        assert_eq!(
            parents,
            [None, Some(0), Some(0), Some(2), Some(0), Some(2), Some(2)]
        );
        let chest = Vector3::from(m.joints[2].offset);
        assert!((chest - Vector3::new(2.0 / 3.0, 1205.0 / 3.0, -1.0)).norm() < 1e-9);
        // Nothing moved: the joints and the capsules stay where they were.
        let after = m.world(&poses[0]);
        for (old, new) in [(0, 0), (1, 1), (2, 3), (3, 4), (4, 5), (5, 6)] {
            assert!((before.positions[old] - after.positions[new]).norm() < 1e-9);
        }
        for (a, b) in m.capsule_axes(&after).iter().zip(&axes_before) {
            assert!((a.0 - b.0).norm() < 1e-9 && (a.1 - b.1).norm() < 1e-9);
        }
        // The upper torso rides on the chest; the pelvis stays on the root.
        assert_eq!(m.capsules[0].joint, 0);
        assert_eq!(m.capsules[1].joint, 2);
        assert_eq!(seeds[0].as_ref().unwrap().local.len(), 7);
        // Once joined, nothing more to join.
        assert_eq!(
            join_shared_branch_points(&mut m, &mut poses, &mut seeds, 20.0, 2.0, 4.0),
            0
        );
    }

    /// A limb grown on a joint whose link ran on to an End Site (an arm on
    /// a chest that carried the head): the head becomes a joint of its own
    /// above the arm's base, with the End Site and the head's capsule, so
    /// that a BVH, whose joints with children have no End Site, keeps it.
    #[test]
    fn a_limb_grown_on_a_leaf_keeps_the_leaf_end_as_a_segment() {
        let root = MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        };
        let mut chest = joint("chest", [0.0; 3], [0.0, 250.0, 0.0]);
        chest.parent = Some(0);
        let mut arm = joint("arm", [-110.0, 130.0, 0.0], [-250.0, 0.0, 0.0]);
        arm.parent = Some(1);
        let truth = BodyModel {
            joints: vec![root.clone(), chest.clone(), arm],
            capsules: vec![
                cap(1, [0.0, -150.0, 0.0], [0.0, 150.0, 0.0], 65.0),
                cap(1, [0.0, 150.0, 0.0], [0.0, 250.0, 0.0], 45.0),
                cap(2, [0.0; 3], [-250.0, 0.0, 0.0], 30.0),
            ],
        };
        let mut m = BodyModel {
            joints: vec![root, chest],
            capsules: truth.capsules[..2].to_vec(),
        };
        let frames: Vec<usize> = (0..4).collect();
        let vols: Vec<PointVolume> = frames
            .iter()
            .map(|_| voxelise(&truth, &Pose::rest(3, Vector3::zeros()), &[0, 1, 2]))
            .collect();
        let data: Vec<_> = vols.iter().map(|v| surface_data(v, |x| x)).collect();
        let data: Vec<Option<&FrameData>> = data.iter().map(Some).collect();
        let mut poses: Vec<Pose> = frames
            .iter()
            .map(|_| Pose::rest(2, Vector3::zeros()))
            .collect();
        let mut seeds: Vec<Option<Pose>> = vec![Some(poses[0].clone()), None, None, None];
        let probe = m.clone();
        let grown = grow_missing_limbs(
            &probe,
            &mut m,
            &mut poses,
            &mut seeds,
            &data,
            &frames,
            &GrowParams::default(),
        );
        assert_eq!(grown, 1);
        m.validate().unwrap();
        let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["root", "chest", "g0_l0", "chest_end"]);
        assert_eq!(m.joints[2].parent, Some(1), "the arm grows on the chest");
        assert_eq!(m.joints[3].parent, Some(1));
        let children = m.children();
        for (j, mj) in m.joints.iter().enumerate() {
            assert!(
                children[j].is_empty() || mj.end_site.is_none(),
                "{} has both children and an End Site",
                mj.name
            );
        }
        // The head's joint sits between the arm's base and the head, and
        // the head end and capsules keep their rest places.
        let cut = Vector3::from(m.joints[3].offset);
        assert!(
            (80.0..=200.0).contains(&cut.y) && cut.x.abs() < 1e-9,
            "{cut:?}"
        );
        let end = cut + Vector3::from(m.joints[3].end_site.unwrap());
        assert!((end - Vector3::new(0.0, 250.0, 0.0)).norm() < 1e-9);
        assert_eq!(m.capsules[0].joint, 1, "the torso stays on the chest");
        assert_eq!(m.capsules[1].joint, 3, "the head moves to its joint");
        let w = m.world(&poses[0]);
        let (a, b) = m.capsule_axes(&w)[1];
        assert!((a - Vector3::new(0.0, 150.0, 0.0)).norm() < 1e-9);
        assert!((b - Vector3::new(0.0, 250.0, 0.0)).norm() < 1e-9);
        assert!(poses.iter().all(|p| p.local.len() == 4));
        assert_eq!(seeds[0].as_ref().unwrap().local.len(), 4);
    }
}

//! Motion (paper section 4, third pass): the common model fitted to every
//! frame, joint frames, local rotations, low-pass filtering.
//!
//! **Skeleton.** The BVH skeleton has a root joint at the skeleton curve's
//! root and one joint at the start of every link of every track (branch
//! identity) of the [`CommonModel`]. Tracks of the root body contribute no
//! joint for their first link: it is rigid with the root. Joint names are
//! `root` and `b<track>_l<link>`, stable for a given model.
//!
//! **Limbs hinged on the root body.** A limb's branch leaves the skeleton
//! curve at the body's axis (an arm joins the spine, not the shoulder) and
//! the curve rounds the corner, but the limb's axis passes through the joint
//! it turns about in every frame. Its joint is the least-squares meeting
//! point of those axes in the root's frame ([`pivot_of_lines`]) when they
//! meet within 4% of the link's length (RMS). When the axes of a limb's
//! second link meet so, its first link (spine to shoulder) is rigid with the
//! body and adds no joint. When the root body's points lie on one line (a
//! spine), the pivots, held on their limbs' axes, also fix the root's twist
//! about it, which the body's own points leave free. A limb whose first
//! link is part of the root body (pelvis to hip) has its first joint at its
//! median position in the root's frame.
//!
//! **Stars.** When three or more limbs and nothing else leave the root (a
//! round body with legs, which has no branch of its own), each limb's first
//! joint sits where its branch leaves the root's voxels
//! ([`crate::model::ModelBranch::exit`], a hip at the body's rim) rather
//! than at the skeleton root, absorbing a joint found just beyond it; the
//! root turns with the least-squares fit of all limbs at those exits.
//!
//! **Rest pose.** The zero-rotation pose is the posture of the model's
//! reference frame (the first frame with every track present), translated
//! so that the root sits at the origin: OFFSETs are that frame's vectors
//! from parent to child joint, in world axes, with the common model's mean
//! link lengths.
//!
//! **Joint frames** (as the paper states). Each joint's frame has Z along
//! its link, `Y = Z x X_parent`, `X = Y x Z`; the root's frame is aligned
//! with the world in the rest pose and turns with the root body (the rigid
//! links at the root, fitted by least squares, Kabsch). For frame `t`, a
//! joint's world rotation is `Q_t = F_t F_ref^T` (its frame now against its
//! frame at rest) and its local rotation, the BVH channel, is
//! `L_t = Q_t(parent)^T Q_t`, in the parent's frame.
//!
//! **Missing branches.** A frame where a track is absent gets that joint's
//! local rotation interpolated (slerp) from the nearest frames that have
//! it, and is flagged.
//!
//! **Filtering.** Root positions and local rotations (as hemisphere-aligned
//! quaternion components, renormalised) pass a zero-phase Butterworth
//! low-pass filter of order 4 (forward-backward, so order 8 in magnitude, no
//! lag); the raw motion stays available.

use crate::model::FrameModel;
use crate::normalise::{is_star, track_point, CommonModel};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// One joint of the output skeleton.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MotionJoint {
    /// Stable ASCII name.
    pub name: String,
    /// Parent joint (`None` for the root).
    pub parent: Option<usize>,
    /// Rest offset from the parent (mm, world axes of the rest pose).
    pub offset: [f64; 3],
    /// End Site offset for joints without children (mm).
    pub end_site: Option<[f64; 3]>,
    /// Track (branch identity) and link index; `None` for the root.
    pub track_link: Option<(usize, usize)>,
}

/// Quality flags of one frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct FrameQuality {
    /// Tracks absent in this frame (their joints were interpolated).
    pub missing_tracks: Vec<usize>,
    /// Branches of the frame model that matched no track (ghosts, noise).
    pub extra_branches: usize,
    /// The frame could not be solved; everything in it is interpolated.
    pub unsolved: bool,
}

/// A skeleton with per-frame root positions and local rotations.
#[derive(Debug, Clone)]
pub struct Motion {
    /// Joints, parents before children; 0 is the root.
    pub joints: Vec<MotionJoint>,
    /// Frames per second.
    pub fps: f64,
    /// World root position per frame (mm).
    pub root_positions: Vec<[f64; 3]>,
    /// Local rotation of every joint per frame (`[frame][joint]`).
    pub rotations: Vec<Vec<UnitQuaternion<f64>>>,
    /// Quality flags per frame.
    pub quality: Vec<FrameQuality>,
}

fn v3(p: [f64; 3]) -> Vector3<f64> {
    Vector3::from(p)
}

/// The paper's joint frame: Z along `z`, `Y = Z x X_parent`, `X = Y x Z`;
/// falls back to `prev_x` (then any perpendicular) when `z` is parallel to
/// the parent's X.
fn joint_frame(
    z: Vector3<f64>,
    parent_x: Vector3<f64>,
    prev_x: Option<Vector3<f64>>,
) -> Matrix3<f64> {
    let z = z.normalize();
    let mut y = z.cross(&parent_x);
    if y.norm() < 1e-6 {
        let alt = prev_x.unwrap_or_else(|| {
            if z.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            }
        });
        y = z.cross(&alt);
        if y.norm() < 1e-6 {
            y = z.cross(&Vector3::z());
        }
    }
    let y = y.normalize();
    let x = y.cross(&z);
    Matrix3::from_columns(&[x, y, z])
}

/// Rotation `R` minimising `sum |R a_i - b_i|^2`, biased towards `prior`
/// (which settles the twist when the `a_i` are collinear).
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>], prior: &Matrix3<f64>) -> Matrix3<f64> {
    let mut h = Matrix3::zeros();
    let mut scale = 0.0;
    for (p, q) in a.iter().zip(b) {
        h += q * p.transpose();
        scale += p.norm() * q.norm();
    }
    h += prior * (1e-3 * scale.max(1e-9));
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * vt
}

/// The centroid of `points` (not empty) and the eigen-decomposition of
/// their scatter matrix.
fn scatter(points: &[Vector3<f64>]) -> (Vector3<f64>, nalgebra::SymmetricEigen<f64, nalgebra::U3>) {
    let m = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let mut c = Matrix3::zeros();
    for p in points {
        let d = p - m;
        c += d * d.transpose();
    }
    (m, c.symmetric_eigen())
}

/// The axis of a link in one frame: the centroid and principal direction
/// of curve points sampled along it.
fn axis_line(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if points.len() < 2 {
        return None;
    }
    let (m, e) = scatter(points);
    let i = e.eigenvalues.imax();
    (e.eigenvalues[i] > 0.0).then(|| (m, e.eigenvectors.column(i).into()))
}

/// The point nearest to a set of lines `(point, unit direction)` in the
/// least-squares sense, `argmin_c sum_t |(I - d_t d_t^T)(c - m_t)|^2 +
/// lambda n |c - prior|^2`: where a link's axis passes through in every
/// frame, i.e. the centre it turns about. The small pull to `prior` settles
/// directions the lines leave open (along the axis when it barely turns).
/// Returns the point and the RMS distance of the lines from it.
pub fn pivot_of_lines(
    lines: &[(Vector3<f64>, Vector3<f64>)],
    prior: Vector3<f64>,
    lambda: f64,
) -> Option<(Vector3<f64>, f64)> {
    if lines.is_empty() {
        return None;
    }
    let n = lines.len() as f64;
    let mut a = Matrix3::identity() * (lambda * n);
    let mut b = prior * (lambda * n);
    for (m, d) in lines {
        let p = Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * m;
    }
    let c = a.cholesky()?.solve(&b);
    let ms = lines
        .iter()
        .map(|(m, d)| {
            let r = c - m;
            (r - d * r.dot(d)).norm_squared()
        })
        .sum::<f64>()
        / n;
    Some((c, ms.sqrt()))
}

/// A hinged link's axis in one frame is fitted to its curve between these
/// fractions of the link: past the corner the curve rounds at the joint,
/// before any unmodelled bend further out (an elbow bent a little).
const AXIS_FROM: f64 = 0.15;
const AXIS_TO: f64 = 0.45;

/// A root body whose points spread across its axis by less than this
/// (second over first eigenvalue of their scatter; a spine alone is near
/// 0.0003, a spine with the hips a hand's width off it 0.005) is thin: its
/// twist comes from the limbs' pivots.
const THIN_BODY: f64 = 0.002;

/// Weight of the prior in [`pivot_of_lines`] for links hinged on the root.
const PIVOT_PRIOR: f64 = 0.01;

/// A link hinged on the root body takes the centre its axis turns about
/// as its joint when the axis lines pass within this fraction of the
/// link's length of one point (RMS).
const PIVOT_TOLERANCE: f64 = 0.04;

/// A line `(point, unit direction)`.
type Line = (Vector3<f64>, Vector3<f64>);

/// A link of a limb hinged on the root body, as a candidate for the joint
/// the limb turns about.
struct Candidate {
    /// Link index in its track (0 or 1).
    link: usize,
    /// World axis line per frame.
    lines: Vec<Option<Line>>,
    /// World position of the link's start on the curve per frame.
    start: Vec<Option<Vector3<f64>>>,
    /// Model length of the link (mm).
    length: f64,
}

impl Candidate {
    /// The pivot of the link's axes in root-rest coordinates given the
    /// root's rotation and position per frame, and the RMS distance of the
    /// axes from it; the pull is to the mean start on the curve.
    fn pivot(
        &self,
        rot: &[Option<Matrix3<f64>>],
        pos: &[Option<Vector3<f64>>],
        ref_root: Vector3<f64>,
    ) -> Option<(Vector3<f64>, f64)> {
        let mut lines = Vec::new();
        let (mut prior, mut seen) = (Vector3::zeros(), 0.0f64);
        for t in 0..self.lines.len() {
            let (Some(rt), Some(rp), Some((m, d)), Some(s)) =
                (rot[t], pos[t], self.lines[t], self.start[t])
            else {
                continue;
            };
            let back = rt.transpose();
            lines.push((ref_root + back * (m - rp), back * d));
            prior += ref_root + back * (s - rp);
            seen += 1.0;
        }
        pivot_of_lines(&lines, prior / seen.max(1.0), PIVOT_PRIOR)
    }
}

/// Internal joints closer than this (fraction of the branch) to a limb's
/// exit pivot merge into it: the smallest profile window of the normaliser.
const EXIT_MERGE: f64 = 1.0 / 6.0;

/// Where every joint of `model` is observed in each frame.
struct Observed {
    /// `[frame][joint]` world position of the joint's start point.
    start: Vec<Vec<Option<Vector3<f64>>>>,
    /// `[frame][joint]` world position of the joint's link end.
    end: Vec<Vec<Option<Vector3<f64>>>>,
}

/// The root's rotation and position in one frame: a rigid fit of the
/// root body's points `now` to their rest positions `rest` (about their
/// centroids, and as directions from the skeleton root, `rest_root` at rest
/// and `root` now), biased towards `prior`. With `limbs` (pivots in rest
/// coordinates and their limbs' axis lines now), four rounds of
/// point-to-line ICP also put each pivot on its axis. `None` when no body
/// point is seen in both.
fn fit_root_frame(
    rest: &[Option<Vector3<f64>>],
    now: &[Option<Vector3<f64>>],
    rest_root: Vector3<f64>,
    root: Vector3<f64>,
    limbs: &[(Vector3<f64>, Line)],
    prior: &Matrix3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let pairs: Vec<(Vector3<f64>, Vector3<f64>)> = rest
        .iter()
        .zip(now)
        .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
        .collect();
    if pairs.is_empty() {
        return None;
    }
    let k = pairs.len() as f64;
    let ca = pairs.iter().map(|p| p.0).sum::<Vector3<f64>>() / k;
    let cb = pairs.iter().map(|p| p.1).sum::<Vector3<f64>>() / k;
    let mut a = Vec::new();
    let mut b = Vec::new();
    for (x, y) in &pairs {
        a.push(x - ca);
        b.push(y - cb);
        a.push(x - rest_root);
        b.push(y - root);
    }
    let mut rot = kabsch(&a, &b, prior);
    let body = a.len();
    for _ in 0..if limbs.is_empty() { 0 } else { 4 } {
        let pos = cb + rot * (rest_root - ca);
        a.truncate(body);
        b.truncate(body);
        for (p, (m, d)) in limbs {
            let w = pos + rot * (p - rest_root);
            let y = m + d * d.dot(&(w - m));
            a.push(p - ca);
            b.push(y - cb);
            a.push(p - rest_root);
            b.push(y - root);
        }
        rot = kabsch(&a, &b, prior);
    }
    Some((rot, cb + rot * (rest_root - ca)))
}

/// Fits the common model to every frame (pass 3) without filtering.
///
/// `frames[t]` is `None` where the frame could not be solved.
pub fn fit(model: &CommonModel, frames: &[Option<FrameModel>], fps: f64) -> Motion {
    let nt = frames.len();
    let tracks = &model.tracks;
    let r = model.reference_frame;
    // Point of track `k` at model fraction `u` in frame `t`.
    let point = |t: usize, k: usize, u: f64| -> Option<Vector3<f64>> {
        let fm = frames[t].as_ref()?;
        let b = model.branch_of[t][k]?;
        let tr = &tracks[k];
        Some(v3(track_point(
            &fm.branches[b].points,
            u,
            tr.is_leaf,
            tr.mean_length,
        )))
    };
    let skeleton_root: Vec<Option<Vector3<f64>>> = frames
        .iter()
        .map(|f| {
            f.as_ref()
                .and_then(|fm| fm.joints.first().map(|j| v3(j.position)))
        })
        .collect();
    // ---- Root: a rigid fit of the root body. Features: the body-fixed end
    // of the first link of every root-body track (its first joint, or its
    // branching end). Rotation from the features about their centroid and
    // their directions from the skeleton root; position = where the fit
    // carries the reference root (the skeleton root itself slides along the
    // body as the volume's mean moves).
    // Where each track leaves the body around its start (model fraction,
    // mean over the frames that see it): a limb of a star pivots there
    // (a hip at the rim of a round body), not at the skeleton root.
    let exit_of = |k: usize| -> f64 {
        let tr = &tracks[k];
        let ex: Vec<f64> = (0..nt)
            .filter_map(|t| {
                let br = &frames[t].as_ref()?.branches[model.branch_of[t][k]?];
                Some(if tr.is_leaf && tr.mean_length > 0.0 {
                    1.0 - (1.0 - br.exit) * br.length / tr.mean_length
                } else {
                    br.exit
                })
            })
            .collect();
        let u = ex.iter().sum::<f64>() / ex.len().max(1) as f64;
        let last = tr.joints.last().copied().unwrap_or(1.0);
        if u > 0.0 && u < last - EXIT_MERGE {
            u
        } else {
            0.0
        }
    };
    // A star (limbs around a body without a branch, see `is_star`) has no
    // root-body tracks: the root turns with the least-squares fit of all
    // its limbs at their exits, whose swings largely cancel, and stays at
    // the skeleton root.
    let star = is_star(tracks);
    let exits: Vec<f64> = (0..tracks.len())
        .map(|k| {
            if star && tracks[k].parent.is_none() {
                exit_of(k)
            } else {
                0.0
            }
        })
        .collect();
    let body_tracks: Vec<usize> = (0..tracks.len())
        .filter(|&k| {
            if star {
                tracks[k].parent.is_none()
            } else {
                tracks[k].root_body
            }
        })
        .collect();
    let body_points = |t: usize| -> Vec<Option<Vector3<f64>>> {
        body_tracks
            .iter()
            .map(|&k| {
                let first = tracks[k].joints.first().copied().unwrap_or(1.0);
                // A star's limbs are sampled where they leave the body,
                // which swings least with them.
                let exit = exits[k];
                point(t, k, if exit > 0.0 { exit } else { first })
            })
            .collect()
    };
    let ref_root = skeleton_root[r].unwrap_or_else(Vector3::zeros);
    // The root body's points in every frame, once for all the root passes.
    let body_now: Vec<Vec<Option<Vector3<f64>>>> = (0..nt).map(body_points).collect();
    let ref_body = &body_now[r];
    // Knots of each track: its start (or a star limb's exit), the joints
    // kept, its end.
    let knots_of: Vec<Vec<f64>> = tracks
        .iter()
        .enumerate()
        .map(|(k, tr)| {
            let start = exits[k];
            // The pivot at the exit takes the place of a joint found just
            // beyond it (within the normaliser's profile window).
            let mut knots = vec![start];
            knots.extend(
                tr.joints
                    .iter()
                    .filter(|&&u| start == 0.0 || u > start + EXIT_MERGE),
            );
            knots.push(1.0);
            knots
        })
        .collect();
    // ---- Limbs hinged on the root body. The skeleton curve rounds the
    // corner where a limb leaves the body (an arm's branch joins the spine,
    // not the shoulder), but the limb's axis passes through the joint it
    // turns about in every frame: the least-squares meeting point of its
    // axis lines in the root's frame (`pivot_of_lines`) is that joint. When
    // the second link's axes meet at one point, the first link (a shoulder
    // girdle from the spine to the shoulder) is rigid with the body and
    // adds no joint. The pivots also hold the root's twist about a thin
    // body's axis, which the body's own points leave free: the root is
    // refitted with each pivot on its limb's axis lines (point-to-line ICP).
    let hinged: Vec<usize> = (0..tracks.len())
        .filter(|&k| {
            !star
                && !body_tracks.is_empty()
                && !tracks[k].root_body
                && tracks[k].parent.is_none_or(|p| tracks[p].root_body)
        })
        .collect();
    // Per hinged track, its pivot candidates: the second link, then the first.
    let candidates: Vec<Vec<Candidate>> = hinged
        .iter()
        .map(|&k| {
            let kn = &knots_of[k];
            [1, 0]
                .into_iter()
                .filter(|&i| i + 1 < kn.len())
                .map(|i| {
                    let (a, b) = (kn[i], kn[i + 1]);
                    let lines = (0..nt)
                        .map(|t| {
                            let pts: Option<Vec<Vector3<f64>>> = (0..9)
                                .map(|g| {
                                    point(
                                        t,
                                        k,
                                        a + (b - a)
                                            * (AXIS_FROM + (AXIS_TO - AXIS_FROM) * g as f64 / 8.0),
                                    )
                                })
                                .collect();
                            axis_line(&pts?)
                        })
                        .collect();
                    Candidate {
                        link: i,
                        lines,
                        start: (0..nt).map(|t| point(t, k, a)).collect(),
                        length: tracks[k].mean_length * (b - a),
                    }
                })
                .collect()
        })
        .collect();
    // The candidate a hinged track takes: the second link when its axes
    // meet within `tolerance` (fraction of its length), else the first.
    let choose = |cands: &[Candidate],
                  rot: &[Option<Matrix3<f64>>],
                  pos: &[Option<Vector3<f64>>],
                  tolerance: f64|
     -> Option<(usize, Vector3<f64>)> {
        cands.iter().enumerate().find_map(|(i, c)| {
            let (p, rms) = c.pivot(rot, pos, ref_root)?;
            (rms < tolerance * c.length).then_some((i, p))
        })
    };
    let mut root_rot: Vec<Option<Matrix3<f64>>> = vec![None; nt];
    let mut root_pos: Vec<Option<Vector3<f64>>> = skeleton_root.clone();
    // The body's own points leave the twist about their axis free when they
    // lie on one line (a spine, the root body being its upper and lower
    // halves); only then do the limbs' pivots turn the root.
    let thin_body = {
        let pts: Vec<Vector3<f64>> = ref_body
            .iter()
            .flatten()
            .copied()
            .chain([ref_root])
            .collect();
        let mut e: Vec<f64> = scatter(&pts).1.eigenvalues.iter().copied().collect();
        e.sort_by(|a, b| b.total_cmp(a));
        e[1] < THIN_BODY * e[0]
    };
    let passes = if hinged.is_empty() || !thin_body {
        1
    } else {
        3
    };
    for pass in 0..passes {
        // Pivots of the previous pass, with their axis lines.
        let features: Vec<(Vector3<f64>, &Vec<Option<Line>>)> = if pass == 0 {
            Vec::new()
        } else {
            candidates
                .iter()
                .filter_map(|c| {
                    let (i, p) = choose(c, &root_rot, &root_pos, 2.5 * PIVOT_TOLERANCE)?;
                    Some((p, &c[i].lines))
                })
                .collect()
        };
        let mut prior = Matrix3::identity();
        for t in 0..nt {
            if body_tracks.is_empty() {
                root_rot[t] = Some(Matrix3::identity());
                continue;
            }
            let Some(rp) = skeleton_root[t] else { continue };
            let limbs: Vec<(Vector3<f64>, Line)> = features
                .iter()
                .filter_map(|(p, lines)| Some((*p, lines[t]?)))
                .collect();
            let Some((rot, pos)) =
                fit_root_frame(ref_body, &body_now[t], ref_root, rp, &limbs, &prior)
            else {
                root_pos[t] = None;
                continue;
            };
            prior = rot;
            root_rot[t] = Some(rot);
            if !star {
                root_pos[t] = Some(pos);
            }
        }
        // The rest pose is the reference frame's: its root turns by nothing.
        if let Some(g) = root_rot[r] {
            for x in root_rot.iter_mut().flatten() {
                *x *= g.transpose();
            }
        }
    }
    let mut fused = vec![false; tracks.len()];
    let mut pivot: Vec<Option<Vector3<f64>>> = vec![None; tracks.len()];
    for (c, &k) in candidates.iter().zip(&hinged) {
        if let Some((i, p)) = choose(c, &root_rot, &root_pos, PIVOT_TOLERANCE) {
            fused[k] = c[i].link == 1;
            pivot[k] = Some(p);
        }
    }
    // A root-body limb (a leg whose first link, pelvis to hip, is rigid with
    // the body) has its first joint fixed in the root's frame: its median
    // position there. On the curve it slides as the branch's length changes
    // from frame to frame (a leaf track is measured from its tip), which
    // left the rest offset of one frame and the motion of another.
    // Root-rest coordinates of a world point of frame `t`, and back.
    let to_rest = |t: usize, x: Vector3<f64>| -> Option<Vector3<f64>> {
        Some(ref_root + root_rot[t]?.transpose() * (x - root_pos[t]?))
    };
    let from_rest = |t: usize, x: Vector3<f64>| -> Option<Vector3<f64>> {
        Some(root_pos[t]? + root_rot[t]? * (x - ref_root))
    };
    for k in (0..tracks.len()).filter(|&k| !star && tracks[k].root_body && knots_of[k].len() >= 3) {
        let rest: Vec<Vector3<f64>> = (0..nt)
            .filter_map(|t| to_rest(t, point(t, k, knots_of[k][1])?))
            .collect();
        if !rest.is_empty() {
            // Component-wise median: frames where the track holds another
            // limb's branch do not pull it.
            pivot[k] = Some(Vector3::from_fn(|a, _| {
                let mut v: Vec<f64> = rest.iter().map(|x| x[a]).collect();
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            }));
        }
    }
    // ---- Skeleton topology.
    let mut joints = vec![MotionJoint {
        name: "root".into(),
        parent: None,
        offset: [0.0; 3],
        end_site: None,
        track_link: None,
    }];
    // Joint of the last link of each track (where children attach), or the root.
    let mut attach: Vec<usize> = vec![0; tracks.len()];
    // First joint of each track, if it has one.
    let mut first_joint: Vec<Option<usize>> = vec![None; tracks.len()];
    // (joint, track, knot start, knot end)
    let mut links: Vec<(usize, usize, f64, f64)> = Vec::new();
    for (k, tr) in tracks.iter().enumerate() {
        let knots = &knots_of[k];
        let mut parent = tr.parent.map_or(0, |p| attach[p]);
        for i in 0..knots.len() - 1 {
            if i == 0 && (tr.root_body || fused[k]) {
                continue;
            }
            let j = joints.len();
            joints.push(MotionJoint {
                name: format!("b{k}_l{i}"),
                parent: Some(parent),
                offset: [0.0; 3],
                end_site: None,
                track_link: Some((k, i)),
            });
            links.push((j, k, knots[i], knots[i + 1]));
            first_joint[k].get_or_insert(j);
            parent = j;
        }
        attach[k] = parent;
    }
    let nj = joints.len();
    let mut obs = Observed {
        start: vec![vec![None; nj]; nt],
        end: vec![vec![None; nj]; nt],
    };
    for t in 0..nt {
        for &(j, k, a, b) in &links {
            obs.start[t][j] = point(t, k, a);
            obs.end[t][j] = point(t, k, b);
        }
        for (k, c) in pivot.iter().enumerate() {
            if let (Some(c), Some(j)) = (c, first_joint[k]) {
                if obs.start[t][j].is_some() {
                    obs.start[t][j] = from_rest(t, *c);
                }
            }
        }
    }
    // ---- Rest offsets from the reference frame (falling back to the first
    // frame that has the joint, carried into the root's rest frame).
    let first_with = |j: usize| (0..nt).find(|&t| obs.start[t][j].is_some());
    let rest_of = |j: usize, which: &Vec<Vec<Option<Vector3<f64>>>>| -> Vector3<f64> {
        if j == 0 {
            return ref_root;
        }
        let t = if which[r][j].is_some() {
            r
        } else {
            first_with(j).unwrap_or(r)
        };
        which[t][j].map_or(ref_root, |x| to_rest(t, x).unwrap_or(x))
    };
    let rest_start: Vec<Vector3<f64>> = (0..nj).map(|j| rest_of(j, &obs.start)).collect();
    let rest_end: Vec<Vector3<f64>> = (0..nj).map(|j| rest_of(j, &obs.end)).collect();
    let mut has_child = vec![false; nj];
    for j in 1..nj {
        let p = joints[j].parent.unwrap();
        has_child[p] = true;
        joints[j].offset = (rest_start[j] - rest_start[p]).into();
    }
    // Link lengths: the mean chord length of each link over the frames that
    // see it, along the rest direction.
    for j in 1..nj {
        let chords: Vec<f64> = (0..nt)
            .filter_map(|t| Some((obs.end[t][j]? - obs.start[t][j]?).norm()))
            .collect();
        let len = if chords.is_empty() {
            (rest_end[j] - rest_start[j]).norm()
        } else {
            chords.iter().sum::<f64>() / chords.len() as f64
        };
        let dir = (rest_end[j] - rest_start[j])
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::y);
        for child in joints.iter_mut().skip(1) {
            if child.parent == Some(j) {
                child.offset = (dir * len).into();
            }
        }
        if !has_child[j] {
            joints[j].end_site = Some((dir * len.max(1.0)).into());
        }
    }
    // ---- Rest frames.
    let mut f_ref: Vec<Matrix3<f64>> = vec![Matrix3::identity(); nj];
    for j in 1..nj {
        let p = joints[j].parent.unwrap();
        let z = rest_end[j] - rest_start[j];
        let z = if z.norm() > 1e-9 { z } else { Vector3::y() };
        f_ref[j] = joint_frame(z, f_ref[p].column(0).into(), None);
    }
    // ---- World and local rotations per frame.
    let mut q: Vec<Vec<Matrix3<f64>>> = vec![vec![Matrix3::identity(); nj]; nt];
    let mut f_now: Vec<Vec<Matrix3<f64>>> = vec![vec![Matrix3::identity(); nj]; nt];
    let mut local: Vec<Vec<Option<UnitQuaternion<f64>>>> = vec![vec![None; nj]; nt];
    for t in 0..nt {
        local[t][0] = root_rot[t]
            .map(|m| UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)));
    }
    interpolate_column(&mut local, 0);
    for t in 0..nt {
        let r0 = local[t][0].unwrap().to_rotation_matrix().into_inner();
        q[t][0] = r0;
        f_now[t][0] = r0;
    }
    for j in 1..nj {
        let p = joints[j].parent.unwrap();
        let mut prev_x = None;
        for t in 0..nt {
            if let (Some(s), Some(e)) = (obs.start[t][j], obs.end[t][j]) {
                let z = e - s;
                if z.norm() > 1e-9 {
                    let f = joint_frame(z, f_now[t][p].column(0).into(), prev_x);
                    prev_x = Some(f.column(0).into());
                    let qj = f * f_ref[j].transpose();
                    let l = q[t][p].transpose() * qj;
                    local[t][j] = Some(UnitQuaternion::from_rotation_matrix(
                        &Rotation3::from_matrix_unchecked(l),
                    ));
                }
            }
        }
        interpolate_column(&mut local, j);
        for t in 0..nt {
            let l = local[t][j].unwrap().to_rotation_matrix().into_inner();
            q[t][j] = q[t][p] * l;
            f_now[t][j] = q[t][j] * f_ref[j];
        }
    }
    // ---- Root positions (interpolated where unsolved).
    let mut root_positions: Vec<Option<[f64; 3]>> =
        root_pos.iter().map(|p| p.map(|v| v.into())).collect();
    interpolate_positions(&mut root_positions);
    let quality = (0..nt)
        .map(|t| {
            let matched = model.branch_of[t].iter().filter(|b| b.is_some()).count();
            FrameQuality {
                missing_tracks: (0..tracks.len())
                    .filter(|&k| model.branch_of[t][k].is_none())
                    .collect(),
                extra_branches: frames[t]
                    .as_ref()
                    .map_or(0, |f| f.branches.len().saturating_sub(matched)),
                unsolved: frames[t].is_none(),
            }
        })
        .collect();
    Motion {
        joints,
        fps,
        root_positions: root_positions
            .into_iter()
            .map(|p| p.unwrap_or([0.0; 3]))
            .collect(),
        rotations: local
            .into_iter()
            .map(|row| row.into_iter().map(|x| x.unwrap()).collect())
            .collect(),
        quality,
    }
}

/// Fills `None` entries of column `j` by slerp between the nearest known
/// frames (holding at the ends; identity if the column is empty).
fn interpolate_column(m: &mut [Vec<Option<UnitQuaternion<f64>>>], j: usize) {
    let known: Vec<usize> = (0..m.len()).filter(|&t| m[t][j].is_some()).collect();
    if known.is_empty() {
        for row in m.iter_mut() {
            row[j] = Some(UnitQuaternion::identity());
        }
        return;
    }
    for t in 0..m.len() {
        if m[t][j].is_some() {
            continue;
        }
        let after = known.iter().position(|&k| k > t);
        let v = match after {
            None => m[*known.last().unwrap()][j].unwrap(),
            Some(0) => m[known[0]][j].unwrap(),
            Some(i) => {
                let (a, b) = (known[i - 1], known[i]);
                let f = (t - a) as f64 / (b - a) as f64;
                let qa = m[a][j].unwrap();
                let qb = m[b][j].unwrap();
                qa.try_slerp(&qb, f, 1e-9).unwrap_or(qa)
            }
        };
        m[t][j] = Some(v);
    }
}

fn interpolate_positions(p: &mut [Option<[f64; 3]>]) {
    let known: Vec<usize> = (0..p.len()).filter(|&t| p[t].is_some()).collect();
    if known.is_empty() {
        return;
    }
    for t in 0..p.len() {
        if p[t].is_some() {
            continue;
        }
        let after = known.iter().position(|&k| k > t);
        p[t] = Some(match after {
            None => p[*known.last().unwrap()].unwrap(),
            Some(0) => p[known[0]].unwrap(),
            Some(i) => {
                let (a, b) = (known[i - 1], known[i]);
                let f = (t - a) as f64 / (b - a) as f64;
                let (pa, pb) = (p[a].unwrap(), p[b].unwrap());
                std::array::from_fn(|k| pa[k] + f * (pb[k] - pa[k]))
            }
        });
    }
}

/// A second-order IIR section `y = (b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2)`.
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Butterworth low-pass section with quality `q` (bilinear transform
    /// with pre-warping).
    fn lowpass(cutoff_hz: f64, fs: f64, q: f64) -> Self {
        let w0 = 2.0 * std::f64::consts::PI * cutoff_hz / fs;
        let (s, c) = w0.sin_cos();
        let alpha = s / (2.0 * q);
        let a0 = 1.0 + alpha;
        Biquad {
            b: [(1.0 - c) / 2.0 / a0, (1.0 - c) / a0, (1.0 - c) / 2.0 / a0],
            a: [-2.0 * c / a0, (1.0 - alpha) / a0],
        }
    }

    fn run(&self, x: &mut [f64]) {
        // Start in steady state for the first sample (DC gain 1).
        let (mut x1, mut x2, mut y1, mut y2) = (x[0], x[0], x[0], x[0]);
        for v in x.iter_mut() {
            let y =
                self.b[0] * *v + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            x2 = x1;
            x1 = *v;
            y2 = y1;
            y1 = y;
            *v = y;
        }
    }
}

/// Zero-phase 4th-order Butterworth low-pass (two biquads, run forward and
/// backward over the signal padded by odd reflection). Signals shorter
/// than 4 samples, or a cut-off at or above Nyquist, pass unchanged.
pub fn butterworth_filtfilt(x: &[f64], cutoff_hz: f64, fs: f64) -> Vec<f64> {
    let n = x.len();
    if n < 4 || !(cutoff_hz > 0.0 && cutoff_hz < 0.5 * fs) {
        return x.to_vec();
    }
    // Q of the two sections of a 4th-order Butterworth.
    let sections = [
        Biquad::lowpass(cutoff_hz, fs, 0.541_196_100_146_197),
        Biquad::lowpass(cutoff_hz, fs, 1.306_562_964_876_376_5),
    ];
    let pad = (3 * 4 * 2).min(n - 1);
    let mut y = Vec::with_capacity(n + 2 * pad);
    for i in (1..=pad).rev() {
        y.push(2.0 * x[0] - x[i]);
    }
    y.extend_from_slice(x);
    for i in 1..=pad {
        y.push(2.0 * x[n - 1] - x[n - 1 - i]);
    }
    for s in &sections {
        s.run(&mut y);
    }
    y.reverse();
    for s in &sections {
        s.run(&mut y);
    }
    y.reverse();
    y[pad..pad + n].to_vec()
}

/// The posture a motion's zero rotations show.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum RestPose {
    /// The sequence's reference frame (the frame the model was taken from).
    #[default]
    Reference,
    /// Every segment at its mean orientation over the sequence (limbs along
    /// their mean directions).
    Mean,
}

impl std::str::FromStr for RestPose {
    type Err = String;
    /// `reference` or `mean`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "reference" => Ok(RestPose::Reference),
            "mean" => Ok(RestPose::Mean),
            other => Err(format!("'{other}' is not reference or mean")),
        }
    }
}

impl std::fmt::Display for RestPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RestPose::Reference => "reference",
            RestPose::Mean => "mean",
        })
    }
}

/// The chordal mean of unit quaternions (sign-aligned to the first).
fn mean_rotation(qs: impl Iterator<Item = UnitQuaternion<f64>>) -> UnitQuaternion<f64> {
    let mut sum = nalgebra::Vector4::zeros();
    let mut first: Option<nalgebra::Vector4<f64>> = None;
    for q in qs {
        let v = q.coords;
        let f = *first.get_or_insert(v);
        sum += if f.dot(&v) < 0.0 { -v } else { v };
    }
    match sum.try_normalize(1e-12) {
        Some(v) => UnitQuaternion::new_normalize(nalgebra::Quaternion::from(v)),
        None => UnitQuaternion::identity(),
    }
}

impl Motion {
    /// The same motion over a rest pose in which every segment has its mean
    /// orientation over the sequence.
    ///
    /// With `W_j(t)` joint `j`'s world rotation and `C_j` its mean, the new
    /// offsets are `o'_j = C_p o_j` (`p` the parent; End Sites likewise with
    /// `C_j`), the new world rotations `W'_j = W_j C_j⁻¹` and the local ones
    /// `L'_j = C_p L_j C_j⁻¹` (`L'_0 = W_0 C_0⁻¹` at the root): forward
    /// kinematics gives the same world positions in every frame.
    pub fn with_mean_rest_pose(&self) -> Motion {
        let nj = self.joints.len();
        let nt = self.frame_count();
        if nt == 0 {
            return self.clone();
        }
        let world: Vec<Vec<UnitQuaternion<f64>>> = (0..nt)
            .map(|t| {
                let mut w: Vec<UnitQuaternion<f64>> = Vec::with_capacity(nj);
                for j in 0..nj {
                    let r = self.rotations[t][j];
                    w.push(match self.joints[j].parent {
                        None => r,
                        Some(p) => w[p] * r,
                    });
                }
                w
            })
            .collect();
        let c: Vec<UnitQuaternion<f64>> = (0..nj)
            .map(|j| mean_rotation((0..nt).map(|t| world[t][j])))
            .collect();
        let mut out = self.clone();
        for (j, joint) in out.joints.iter_mut().enumerate() {
            if let Some(p) = joint.parent {
                joint.offset = (c[p] * v3(joint.offset)).into();
            }
            if let Some(e) = joint.end_site {
                joint.end_site = Some((c[j] * v3(e)).into());
            }
        }
        for ((row, w), orig) in out.rotations.iter_mut().zip(&world).zip(&self.rotations) {
            for j in 0..nj {
                row[j] = match self.joints[j].parent {
                    None => w[j] * c[j].inverse(),
                    Some(p) => c[p] * orig[j] * c[j].inverse(),
                };
            }
        }
        out
    }

    /// A low-pass filtered copy (cut-off in Hz).
    pub fn filtered(&self, cutoff_hz: f64) -> Motion {
        let mut out = self.clone();
        let nt = self.root_positions.len();
        for a in 0..3 {
            let x: Vec<f64> = self.root_positions.iter().map(|p| p[a]).collect();
            let y = butterworth_filtfilt(&x, cutoff_hz, self.fps);
            for (p, v) in out.root_positions.iter_mut().zip(&y) {
                p[a] = *v;
            }
        }
        for j in 0..self.joints.len() {
            // Hemisphere-align so components vary smoothly.
            let mut comps: Vec<[f64; 4]> = Vec::with_capacity(nt);
            let mut prev: Option<[f64; 4]> = None;
            for t in 0..nt {
                let c = self.rotations[t][j].coords;
                let mut v = [c.x, c.y, c.z, c.w];
                if let Some(p) = prev {
                    if p.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                        v = v.map(|x| -x);
                    }
                }
                prev = Some(v);
                comps.push(v);
            }
            let mut f = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
            for (k, fk) in f.iter_mut().enumerate() {
                let x: Vec<f64> = comps.iter().map(|c| c[k]).collect();
                *fk = butterworth_filtfilt(&x, cutoff_hz, self.fps);
            }
            for (t, row) in out.rotations.iter_mut().enumerate() {
                let qv = nalgebra::Quaternion::new(f[3][t], f[0][t], f[1][t], f[2][t]);
                row[j] = UnitQuaternion::new_normalize(qv);
            }
        }
        out
    }

    /// World positions of every joint (and End Site, appended per joint in
    /// joint order) in frame `t` by this motion's own forward kinematics.
    pub fn world_positions(&self, t: usize) -> (Vec<[f64; 3]>, Vec<Option<[f64; 3]>>) {
        let nj = self.joints.len();
        let mut rot: Vec<UnitQuaternion<f64>> = Vec::with_capacity(nj);
        let mut pos: Vec<Vector3<f64>> = Vec::with_capacity(nj);
        for j in 0..nj {
            match self.joints[j].parent {
                None => {
                    rot.push(self.rotations[t][0]);
                    pos.push(v3(self.root_positions[t]));
                }
                Some(p) => {
                    pos.push(pos[p] + rot[p] * v3(self.joints[j].offset));
                    rot.push(rot[p] * self.rotations[t][j]);
                }
            }
        }
        let ends = (0..nj)
            .map(|j| {
                self.joints[j]
                    .end_site
                    .map(|e| (pos[j] + rot[j] * v3(e)).into())
            })
            .collect();
        (pos.into_iter().map(Into::into).collect(), ends)
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.root_positions.len()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_mean_rest_pose_keeps_every_position_and_centres_the_rotations() {
        use nalgebra::{UnitQuaternion, Vector3};
        let joints = vec![
            super::MotionJoint {
                name: "root".into(),
                parent: None,
                offset: [0.0; 3],
                end_site: None,
                track_link: None,
            },
            super::MotionJoint {
                name: "a".into(),
                parent: Some(0),
                offset: [0.0, 100.0, 0.0],
                end_site: None,
                track_link: Some((0, 0)),
            },
            super::MotionJoint {
                name: "b".into(),
                parent: Some(1),
                offset: [0.0, 80.0, 0.0],
                end_site: Some([0.0, 50.0, 0.0]),
                track_link: Some((0, 1)),
            },
        ];
        let nt = 20;
        let rotations: Vec<Vec<UnitQuaternion<f64>>> = (0..nt)
            .map(|t| {
                let a = t as f64 * 0.05;
                vec![
                    UnitQuaternion::from_euler_angles(0.0, a, 0.0),
                    UnitQuaternion::from_euler_angles(0.4 + a, 0.0, 0.2),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.9 - 2.0 * a),
                ]
            })
            .collect();
        let m = super::Motion {
            joints,
            fps: 30.0,
            root_positions: (0..nt).map(|t| [t as f64, 900.0, 0.0]).collect(),
            rotations,
            quality: vec![Default::default(); nt],
        };
        let r = m.with_mean_rest_pose();
        for t in 0..nt {
            let (p0, e0) = m.world_positions(t);
            let (p1, e1) = r.world_positions(t);
            for (a, b) in p0
                .iter()
                .chain(e0.iter().flatten())
                .zip(p1.iter().chain(e1.iter().flatten()))
            {
                assert!(
                    (Vector3::from(*a) - Vector3::from(*b)).norm() < 1e-9,
                    "frame {t}"
                );
            }
        }
        // Bone lengths are kept, and each segment's world rotation now
        // averages to the identity: the rest pose is the mean posture.
        for (a, b) in m.joints.iter().zip(&r.joints) {
            assert!((Vector3::from(a.offset).norm() - Vector3::from(b.offset).norm()).abs() < 1e-9);
        }
        let mut w = [UnitQuaternion::identity(); 3];
        let mut sum = [nalgebra::Vector4::zeros(); 3];
        for t in 0..nt {
            for j in 0..3 {
                w[j] = match r.joints[j].parent {
                    None => r.rotations[t][j],
                    Some(p) => w[p] * r.rotations[t][j],
                };
                let v = w[j].coords;
                sum[j] += if v.w < 0.0 { -v } else { v };
            }
        }
        for s in sum {
            let q = s.normalize();
            assert!(q.w.abs() > 1.0 - 1e-9, "mean world rotation {q:?}");
        }
        assert_ne!(
            m.joints[2].offset, r.joints[2].offset,
            "the rest pose changed"
        );
    }

    use super::*;

    #[test]
    fn root_fit_recovers_a_known_motion_and_limbs_fix_a_spines_twist() {
        let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians()).into_inner()
            * Rotation3::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians()).into_inner();
        let shift = Vector3::new(50.0, -20.0, 300.0);
        let rest_root = Vector3::new(0.0, 1000.0, 0.0);
        let moved = |x: Vector3<f64>| rest_root + shift + turn * (x - rest_root);
        // A spine: points on one line through the root, twist left free.
        let spine: Vec<Option<Vector3<f64>>> = [300.0, -250.0, 480.0]
            .iter()
            .map(|&dy| Some(rest_root + Vector3::new(0.0, dy, 0.0)))
            .collect();
        let now: Vec<Option<Vector3<f64>>> = spine.iter().map(|p| p.map(moved)).collect();
        let root = moved(rest_root);
        let (rot, pos) =
            fit_root_frame(&spine, &now, rest_root, root, &[], &Matrix3::identity()).unwrap();
        assert!((pos - root).norm() < 0.5, "{pos:?}");
        let axis = turn * Vector3::y();
        let e = (rot * Vector3::y() - axis).norm();
        assert!(e < 1e-3, "the spine's direction: {e}");
        let twist_error = |r: &Matrix3<f64>| (r * Vector3::x() - turn * Vector3::x()).norm();
        assert!(
            twist_error(&rot) > 0.3,
            "the twist is the prior's, not the truth"
        );
        // Two shoulders on their arms' axes: the twist comes out.
        let limbs: Vec<(Vector3<f64>, Line)> = [1.0, -1.0]
            .iter()
            .map(|&side| {
                let pivot = rest_root + Vector3::new(side * 200.0, 400.0, 0.0);
                let d = turn * Vector3::new(side * 0.6, -0.8, 0.0);
                (pivot, (moved(pivot) + d * 250.0, d))
            })
            .collect();
        let (rot, pos) =
            fit_root_frame(&spine, &now, rest_root, root, &limbs, &Matrix3::identity()).unwrap();
        assert!(twist_error(&rot) < 0.02, "{}", twist_error(&rot));
        assert!((pos - root).norm() < 1.0, "{pos:?}");
        assert!(fit_root_frame(&[None], &[None], rest_root, root, &[], &rot).is_none());
    }

    #[test]
    fn pivot_of_lines_finds_the_centre_the_axes_turn_about() {
        // A limb swinging 90 degrees in the x-y plane about (200, 1300, 0);
        // each frame's axis is sampled 100-300 mm out, i.e. it never
        // reaches the pivot.
        let c = Vector3::new(200.0, 1300.0, 0.0);
        let lines: Vec<Line> = (0..10)
            .map(|i| {
                let a = (i as f64 * 10.0 - 90.0).to_radians();
                let d = Vector3::new(a.cos(), a.sin(), 0.0);
                (c + d * 200.0, d)
            })
            .collect();
        let prior = Vector3::new(0.0, 1400.0, 0.0);
        let (p, rms) = pivot_of_lines(&lines, prior, 0.0).unwrap();
        assert!((p - c).norm() < 1e-9 && rms < 1e-9, "{p:?} {rms}");
        // The small pull moves it little: by lambda / (lambda + 0.18) of the
        // way to a prior 224 mm off (0.18: the smallest eigenvalue of the
        // mean projector of axes spread over 90 degrees), about 11 mm.
        let (p, _) = pivot_of_lines(&lines, prior, PIVOT_PRIOR).unwrap();
        assert!((p - c).norm() < 12.0, "{p:?}");
        // Parallel axes leave the position along them to the prior.
        let d = Vector3::new(0.0, -1.0, 0.0);
        let par = vec![(Vector3::new(100.0, 500.0, 0.0), d); 5];
        let (p, rms) = pivot_of_lines(&par, Vector3::new(0.0, 800.0, 30.0), PIVOT_PRIOR).unwrap();
        assert!((p - Vector3::new(100.0, 800.0, 0.0)).norm() < 3.0, "{p:?}");
        assert!(rms < 3.0);
        // Axes that meet nowhere: the RMS distance says so.
        let skew = vec![
            (Vector3::new(0.0, 0.0, 0.0), Vector3::x()),
            (Vector3::new(0.0, 0.0, 100.0), Vector3::y()),
        ];
        let (p, rms) = pivot_of_lines(&skew, Vector3::zeros(), 0.0).unwrap();
        assert!((p - Vector3::new(0.0, 0.0, 50.0)).norm() < 1e-9 && (rms - 50.0).abs() < 1e-9);
        assert!(pivot_of_lines(&[], prior, PIVOT_PRIOR).is_none());
    }

    #[test]
    fn butterworth_passes_slow_and_stops_fast() {
        let fs = 120.0;
        let slow: Vec<f64> = (0..600)
            .map(|i| (2.0 * std::f64::consts::PI * 1.0 * i as f64 / fs).sin())
            .collect();
        let fast: Vec<f64> = (0..600)
            .map(|i| (2.0 * std::f64::consts::PI * 30.0 * i as f64 / fs).sin())
            .collect();
        let ys = butterworth_filtfilt(&slow, 6.0, fs);
        let yf = butterworth_filtfilt(&fast, 6.0, fs);
        let err = ys
            .iter()
            .zip(&slow)
            .skip(50)
            .take(500)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.01, "1 Hz passes: {err}");
        let amp = yf
            .iter()
            .skip(50)
            .take(500)
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        assert!(amp < 0.01, "30 Hz is stopped: {amp}");
        // Zero phase: the filtered slow sine peaks where the input does.
        let peak_in = (100..220)
            .max_by(|&a, &b| slow[a].total_cmp(&slow[b]))
            .unwrap();
        let peak_out = (100..220).max_by(|&a, &b| ys[a].total_cmp(&ys[b])).unwrap();
        assert_eq!(peak_in, peak_out);
        // A constant stays constant.
        let c = butterworth_filtfilt(&[5.0; 40], 6.0, fs);
        assert!(c.iter().all(|v| (v - 5.0).abs() < 1e-9));
    }

    #[test]
    fn kabsch_recovers_a_rotation_and_joint_frames_are_orthonormal() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let a = vec![
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 2.0, 0.0),
            Vector3::new(0.5, 0.5, 3.0),
        ];
        let b: Vec<_> = a.iter().map(|p| r * p).collect();
        // The prior only nudges (weight 1e-3): a well-posed fit is near exact.
        let k = kabsch(&a, &b, &Matrix3::identity());
        assert!((k - r).norm() < 1e-2, "{}", (k - r).norm());
        assert!((kabsch(&a, &b, &r) - r).norm() < 1e-9);
        // Collinear features leave the twist to the prior.
        let line = vec![Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 2.0, 0.0)];
        let k = kabsch(&line, &line, &r);
        assert!((k * Vector3::y() - Vector3::y()).norm() < 1e-2);
        let f = joint_frame(Vector3::new(0.2, 1.0, 0.1), Vector3::x(), None);
        assert!((f.transpose() * f - Matrix3::identity()).norm() < 1e-12);
        assert!((f.determinant() - 1.0).abs() < 1e-12);
        assert!((f.column(2) - Vector3::new(0.2, 1.0, 0.1).normalize()).norm() < 1e-12);
    }
}

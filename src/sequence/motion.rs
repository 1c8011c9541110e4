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

use crate::algo::filter::butterworth_filtfilt;
use crate::algo::lines::pivot_of_lines;
use crate::algo::rotation::{kabsch, mean_rotation};
use crate::algo::stats::quantile;
use crate::model::FrameModel;
use crate::sequence::normalise::{is_star, track_point, CommonModel, Track};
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

impl MotionJoint {
    /// A joint named `name` hanging from `parent` at `offset` (mm, rest
    /// axes), with an End Site at `end_site` (mm from the joint) or none,
    /// and no track: a joint of a model built by hand.
    pub fn new(
        name: &str,
        parent: Option<usize>,
        offset: [f64; 3],
        end_site: Option<[f64; 3]>,
    ) -> MotionJoint {
        MotionJoint {
            name: name.into(),
            parent,
            offset,
            end_site,
            track_link: None,
        }
    }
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
/// `frames[t]` is `None` where the frame could not be solved. The steps,
/// in order (private functions, each documented where it is defined):
/// where star limbs leave the body (`limb_exits`) and the knots that cut
/// every track into links (`link_knots`); the root's motion
/// (`fit_root`); the pivots of the limbs hinged on the root body
/// (`hinge_pivots`, `body_limb_pivots`); the skeleton (`Skeleton::build`);
/// every joint's observed link per frame (`observe`); the rest pose
/// (`rest_pose`); the joint rotations (`joint_rotations`).
pub fn fit(model: &CommonModel, frames: &[Option<FrameModel>], fps: f64) -> Motion {
    let view = TrackView { model, frames };
    let tracks = &model.tracks;
    let star = is_star(tracks);
    let exits = limb_exits(&view, star);
    let knots = link_knots(tracks, &exits);
    let body = root_body_tracks(tracks, star);
    let hinged: Vec<usize> = (0..tracks.len())
        .filter(|&k| {
            !star
                && !body.is_empty()
                && !tracks[k].root_body
                && tracks[k].parent.is_none_or(|p| tracks[p].root_body)
        })
        .collect();
    let candidates: Vec<Vec<Candidate>> = hinged
        .iter()
        .map(|&k| hinge_candidates(&view, k, &knots[k]))
        .collect();
    let root = fit_root(&view, &body, &exits, &candidates, star);
    let mut fused = vec![false; tracks.len()];
    let mut pivot: Vec<Option<Vector3<f64>>> = vec![None; tracks.len()];
    for (c, &k) in candidates.iter().zip(&hinged) {
        if let Some((i, p)) = choose_pivot(c, &root, PIVOT_TOLERANCE) {
            fused[k] = c[i].link == 1;
            pivot[k] = Some(p);
        }
    }
    if !star {
        body_limb_pivots(&view, &root, &knots, &mut pivot);
    }
    let skeleton = Skeleton::build(tracks, &knots, &fused);
    let obs = observe(&view, &skeleton, &pivot, &root);
    let mut joints = skeleton.joints;
    let f_ref = rest_pose(&mut joints, &obs, &root, model.reference_frame);
    let rotations = joint_rotations(&joints, &obs, &f_ref, &root.rot);
    let mut root_positions: Vec<Option<[f64; 3]>> =
        root.pos.iter().map(|p| p.map(|v| v.into())).collect();
    interpolate_positions(&mut root_positions);
    Motion {
        joints,
        fps,
        root_positions: root_positions
            .into_iter()
            .map(|p| p.unwrap_or([0.0; 3]))
            .collect(),
        rotations,
        quality: frame_quality(model, frames),
    }
}

/// The frames seen through the common model's tracks.
struct TrackView<'a> {
    model: &'a CommonModel,
    frames: &'a [Option<FrameModel>],
}

impl TrackView<'_> {
    /// Number of frames.
    fn len(&self) -> usize {
        self.frames.len()
    }

    /// Point of track `k` at model fraction `u` in frame `t`
    /// ([`track_point`]); `None` where the frame does not see the track.
    fn point(&self, t: usize, k: usize, u: f64) -> Option<Vector3<f64>> {
        let fm = self.frames[t].as_ref()?;
        let b = self.model.branch_of[t][k]?;
        let tr = &self.model.tracks[k];
        Some(v3(track_point(
            &fm.branches[b].points,
            u,
            tr.is_leaf,
            tr.mean_length,
        )))
    }

    /// Frame `t`'s skeleton root.
    fn skeleton_root(&self, t: usize) -> Option<Vector3<f64>> {
        self.frames[t]
            .as_ref()
            .and_then(|fm| fm.joints.first().map(|j| v3(j.position)))
    }
}

/// Where each root-level limb of a star leaves the body around its start
/// (model fraction, mean over the frames that see it; 0 for every other
/// track, and where the exit is not before the limb's last joint): a limb
/// of a star pivots there (a hip at the rim of a round body), not at the
/// skeleton root.
fn limb_exits(view: &TrackView, star: bool) -> Vec<f64> {
    let (model, tracks) = (view.model, &view.model.tracks);
    let exit_of = |k: usize| -> f64 {
        let tr = &tracks[k];
        let ex: Vec<f64> = (0..view.len())
            .filter_map(|t| {
                let br = &view.frames[t].as_ref()?.branches[model.branch_of[t][k]?];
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
    (0..tracks.len())
        .map(|k| {
            if star && tracks[k].parent.is_none() {
                exit_of(k)
            } else {
                0.0
            }
        })
        .collect()
}

/// Knots of each track (model fractions): its start (or a star limb's
/// exit, which takes the place of a joint found just beyond it, within the
/// normaliser's profile window), the joints kept, its end.
fn link_knots(tracks: &[Track], exits: &[f64]) -> Vec<Vec<f64>> {
    tracks
        .iter()
        .zip(exits)
        .map(|(tr, &start)| {
            let mut knots = vec![start];
            knots.extend(
                tr.joints
                    .iter()
                    .filter(|&&u| start == 0.0 || u > start + EXIT_MERGE),
            );
            knots.push(1.0);
            knots
        })
        .collect()
}

/// The tracks whose points carry the root: the root body's, or every
/// root-level limb of a star (whose swings largely cancel).
fn root_body_tracks(tracks: &[Track], star: bool) -> Vec<usize> {
    (0..tracks.len())
        .filter(|&k| {
            if star {
                tracks[k].parent.is_none()
            } else {
                tracks[k].root_body
            }
        })
        .collect()
}

/// A hinged track's pivot candidates: its second link, then its first
/// (those it has), each with its axis line per frame fitted to the curve
/// between `AXIS_FROM` and `AXIS_TO` of the link.
fn hinge_candidates(view: &TrackView, k: usize, knots: &[f64]) -> Vec<Candidate> {
    let nt = view.len();
    [1, 0]
        .into_iter()
        .filter(|&i| i + 1 < knots.len())
        .map(|i| {
            let (a, b) = (knots[i], knots[i + 1]);
            let lines = (0..nt)
                .map(|t| {
                    let pts: Option<Vec<Vector3<f64>>> = (0..9)
                        .map(|g| {
                            view.point(
                                t,
                                k,
                                a + (b - a) * (AXIS_FROM + (AXIS_TO - AXIS_FROM) * g as f64 / 8.0),
                            )
                        })
                        .collect();
                    axis_line(&pts?)
                })
                .collect();
            Candidate {
                link: i,
                lines,
                start: (0..nt).map(|t| view.point(t, k, a)).collect(),
                length: view.model.tracks[k].mean_length * (b - a),
            }
        })
        .collect()
}

/// The candidate a hinged track takes, and its pivot in root-rest
/// coordinates: the first (the second link) whose axes meet within
/// `tolerance` of its length, RMS.
fn choose_pivot(
    cands: &[Candidate],
    root: &RootMotion,
    tolerance: f64,
) -> Option<(usize, Vector3<f64>)> {
    cands.iter().enumerate().find_map(|(i, c)| {
        let (p, rms) = c.pivot(&root.rot, &root.pos, root.ref_root)?;
        (rms < tolerance * c.length).then_some((i, p))
    })
}

/// The root's motion: its rotation and position per frame (`None` where
/// unknown) against the rest pose, whose root is `ref_root` (the reference
/// frame's skeleton root).
struct RootMotion {
    rot: Vec<Option<Matrix3<f64>>>,
    pos: Vec<Option<Vector3<f64>>>,
    ref_root: Vector3<f64>,
}

impl RootMotion {
    /// Root-rest coordinates of a world point of frame `t`.
    fn to_rest(&self, t: usize, x: Vector3<f64>) -> Option<Vector3<f64>> {
        Some(self.ref_root + self.rot[t]?.transpose() * (x - self.pos[t]?))
    }

    /// The world point of frame `t` at root-rest coordinates `x`.
    fn to_world(&self, t: usize, x: Vector3<f64>) -> Option<Vector3<f64>> {
        Some(self.pos[t]? + self.rot[t]? * (x - self.ref_root))
    }
}

/// The root's motion: a rigid fit of the root body per frame
/// ([`fit_root_frame`]). Features: the body-fixed end of the first link of
/// every root-body track (its first joint, or its branching end; a star's
/// limbs at their exits). Its position is where the fit carries the
/// reference root (the skeleton root itself slides along the body as the
/// volume's mean moves); a star's root stays at the skeleton root. The
/// body's own points leave the twist about their axis free when they lie
/// on one line (a spine): then two more passes refit the root with each
/// hinged limb's pivot of the previous pass on its axis lines
/// (point-to-line ICP). The reference frame's root turns by nothing.
fn fit_root(
    view: &TrackView,
    body: &[usize],
    exits: &[f64],
    candidates: &[Vec<Candidate>],
    star: bool,
) -> RootMotion {
    let nt = view.len();
    let tracks = &view.model.tracks;
    let r = view.model.reference_frame;
    let skeleton_root: Vec<Option<Vector3<f64>>> = (0..nt).map(|t| view.skeleton_root(t)).collect();
    let body_points = |t: usize| -> Vec<Option<Vector3<f64>>> {
        body.iter()
            .map(|&k| {
                let first = tracks[k].joints.first().copied().unwrap_or(1.0);
                // A star's limbs are sampled where they leave the body,
                // which swings least with them.
                let exit = exits[k];
                view.point(t, k, if exit > 0.0 { exit } else { first })
            })
            .collect()
    };
    let ref_root = skeleton_root[r].unwrap_or_else(Vector3::zeros);
    let body_now: Vec<Vec<Option<Vector3<f64>>>> = (0..nt).map(body_points).collect();
    let ref_body = &body_now[r];
    let mut root = RootMotion {
        rot: vec![None; nt],
        pos: skeleton_root.clone(),
        ref_root,
    };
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
    let passes = if candidates.is_empty() || !thin_body {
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
                    let (i, p) = choose_pivot(c, &root, 2.5 * PIVOT_TOLERANCE)?;
                    Some((p, &c[i].lines))
                })
                .collect()
        };
        let mut prior = Matrix3::identity();
        for t in 0..nt {
            if body.is_empty() {
                root.rot[t] = Some(Matrix3::identity());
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
                root.pos[t] = None;
                continue;
            };
            prior = rot;
            root.rot[t] = Some(rot);
            if !star {
                root.pos[t] = Some(pos);
            }
        }
        if let Some(g) = root.rot[r] {
            for x in root.rot.iter_mut().flatten() {
                *x *= g.transpose();
            }
        }
    }
    root
}

/// A root-body limb (a leg whose first link, pelvis to hip, is rigid with
/// the body) has its first joint fixed in the root's frame: its
/// component-wise median position there (frames where the track holds
/// another limb's branch do not pull it). On the curve it slides as the
/// branch's length changes from frame to frame (a leaf track is measured
/// from its tip), which left the rest offset of one frame and the motion
/// of another.
fn body_limb_pivots(
    view: &TrackView,
    root: &RootMotion,
    knots: &[Vec<f64>],
    pivot: &mut [Option<Vector3<f64>>],
) {
    let tracks = &view.model.tracks;
    for k in (0..tracks.len()).filter(|&k| tracks[k].root_body && knots[k].len() >= 3) {
        let rest: Vec<Vector3<f64>> = (0..view.len())
            .filter_map(|t| root.to_rest(t, view.point(t, k, knots[k][1])?))
            .collect();
        if !rest.is_empty() {
            pivot[k] = Some(Vector3::from_fn(|a, _| {
                let mut v: Vec<f64> = rest.iter().map(|x| x[a]).collect();
                quantile(&mut v, 0.5).unwrap_or(0.0)
            }));
        }
    }
}

/// The motion's joint tree: a root, then one joint per link of every
/// track, except a root-body track's first link and a hinged track's
/// first link fused with the body (rigid with the root).
struct Skeleton {
    joints: Vec<MotionJoint>,
    /// First joint of each track, if it has one.
    first_joint: Vec<Option<usize>>,
    /// `(joint, track, knot start, knot end)` of every link.
    links: Vec<(usize, usize, f64, f64)>,
}

impl Skeleton {
    /// The tree, joints named `root` and `b<track>_l<link>`; each track's
    /// first joint hangs from its parent track's last.
    fn build(tracks: &[Track], knots: &[Vec<f64>], fused: &[bool]) -> Skeleton {
        let mut joints = vec![MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        }];
        let mut attach: Vec<usize> = vec![0; tracks.len()];
        let mut first_joint: Vec<Option<usize>> = vec![None; tracks.len()];
        let mut links: Vec<(usize, usize, f64, f64)> = Vec::new();
        for (k, tr) in tracks.iter().enumerate() {
            let knots = &knots[k];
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
        Skeleton {
            joints,
            first_joint,
            links,
        }
    }
}

/// Where every joint's link starts and ends in each frame: on the curve at
/// its knots, a pivoted first joint at its pivot carried by the root.
fn observe(
    view: &TrackView,
    skeleton: &Skeleton,
    pivot: &[Option<Vector3<f64>>],
    root: &RootMotion,
) -> Observed {
    let (nt, nj) = (view.len(), skeleton.joints.len());
    let mut obs = Observed {
        start: vec![vec![None; nj]; nt],
        end: vec![vec![None; nj]; nt],
    };
    for t in 0..nt {
        for &(j, k, a, b) in &skeleton.links {
            obs.start[t][j] = view.point(t, k, a);
            obs.end[t][j] = view.point(t, k, b);
        }
        for (k, c) in pivot.iter().enumerate() {
            if let (Some(c), Some(j)) = (c, skeleton.first_joint[k]) {
                if obs.start[t][j].is_some() {
                    obs.start[t][j] = root.to_world(t, *c);
                }
            }
        }
    }
    obs
}

/// The rest pose: offsets from the reference frame `r` (falling back to
/// the first frame that has the joint, carried into the root's rest frame)
/// scaled to each link's mean chord length over the frames that see it,
/// End Sites on childless joints; returns every joint's rest frame (the
/// paper's, [`joint_frame`]).
fn rest_pose(
    joints: &mut [MotionJoint],
    obs: &Observed,
    root: &RootMotion,
    r: usize,
) -> Vec<Matrix3<f64>> {
    let (nt, nj) = (obs.start.len(), joints.len());
    let ref_root = root.ref_root;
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
        which[t][j].map_or(ref_root, |x| root.to_rest(t, x).unwrap_or(x))
    };
    let rest_start: Vec<Vector3<f64>> = (0..nj).map(|j| rest_of(j, &obs.start)).collect();
    let rest_end: Vec<Vector3<f64>> = (0..nj).map(|j| rest_of(j, &obs.end)).collect();
    let mut has_child = vec![false; nj];
    for j in 1..nj {
        let p = joints[j].parent.unwrap();
        has_child[p] = true;
        joints[j].offset = (rest_start[j] - rest_start[p]).into();
    }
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
    let mut f_ref: Vec<Matrix3<f64>> = vec![Matrix3::identity(); nj];
    for j in 1..nj {
        let p = joints[j].parent.unwrap();
        let z = rest_end[j] - rest_start[j];
        let z = if z.norm() > 1e-9 { z } else { Vector3::y() };
        f_ref[j] = joint_frame(z, f_ref[p].column(0).into(), None);
    }
    f_ref
}

/// Local rotations `[frame][joint]`: the root's from its fit, each other
/// joint's `L_t = Q_t(parent)^T Q_t` with `Q_t = F_t F_ref^T` (the module's
/// joint frames); interpolated (slerp) where a frame does not see it.
fn joint_rotations(
    joints: &[MotionJoint],
    obs: &Observed,
    f_ref: &[Matrix3<f64>],
    root_rot: &[Option<Matrix3<f64>>],
) -> Vec<Vec<UnitQuaternion<f64>>> {
    let (nt, nj) = (obs.start.len(), joints.len());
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
    local
        .into_iter()
        .map(|row| row.into_iter().map(|x| x.unwrap()).collect())
        .collect()
}

/// Per frame: the tracks it does not see, its branches no track took, and
/// whether pass 1 solved it.
fn frame_quality(model: &CommonModel, frames: &[Option<FrameModel>]) -> Vec<FrameQuality> {
    (0..frames.len())
        .map(|t| {
            let matched = model.branch_of[t].iter().filter(|b| b.is_some()).count();
            FrameQuality {
                missing_tracks: (0..model.tracks.len())
                    .filter(|&k| model.branch_of[t][k].is_none())
                    .collect(),
                extra_branches: frames[t]
                    .as_ref()
                    .map_or(0, |f| f.branches.len().saturating_sub(matched)),
                unsolved: frames[t].is_none(),
            }
        })
        .collect()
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
    fn joint_frames_are_orthonormal() {
        let f = joint_frame(Vector3::new(0.2, 1.0, 0.1), Vector3::x(), None);
        assert!((f.transpose() * f - Matrix3::identity()).norm() < 1e-12);
        assert!((f.determinant() - 1.0).abs() < 1e-12);
        assert!((f.column(2) - Vector3::new(0.2, 1.0, 0.1).normalize()).norm() < 1e-12);
    }

    fn track(parent: Option<usize>, joints: &[f64], root_body: bool) -> Track {
        Track {
            parent,
            is_leaf: true,
            mean_length: 500.0,
            mean_links: joints.len() as f64 + 1.0,
            joints: joints.to_vec(),
            support: 10,
            root_body,
        }
    }

    #[test]
    fn knots_cut_tracks_at_their_joints_and_an_exit_absorbs_a_joint_just_beyond() {
        let tracks = [track(None, &[0.5], false), track(None, &[0.3, 0.7], false)];
        // The second limb leaves the body at 0.2: its joint at 0.3 lies
        // within the profile window beyond the exit and goes.
        let knots = link_knots(&tracks, &[0.0, 0.2]);
        assert_eq!(knots, vec![vec![0.0, 0.5, 1.0], vec![0.2, 0.7, 1.0]]);
    }

    #[test]
    fn the_skeleton_has_a_joint_per_link_but_none_for_links_rigid_with_the_root() {
        // Two root-level tracks, a trunk in the root body and an arm whose
        // first link is fused with the body, and a hand track on the arm.
        let tracks = [
            track(None, &[0.5], true),
            track(None, &[0.4], false),
            track(Some(1), &[], false),
        ];
        let knots = link_knots(&tracks, &[0.0; 3]);
        let sk = Skeleton::build(&tracks, &knots, &[false, true, false]);
        let names: Vec<&str> = sk.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["root", "b0_l1", "b1_l1", "b2_l0"]);
        let parents: Vec<Option<usize>> = sk.joints.iter().map(|j| j.parent).collect();
        assert_eq!(parents, [None, Some(0), Some(0), Some(2)]);
        assert_eq!(sk.first_joint, vec![Some(1), Some(2), Some(3)]);
        assert_eq!(
            sk.links,
            vec![(1, 0, 0.5, 1.0), (2, 1, 0.4, 1.0), (3, 2, 0.0, 1.0)]
        );
        // Unfused, the arm's first link is a joint of its own.
        let sk = Skeleton::build(&tracks, &knots, &[false; 3]);
        assert_eq!(sk.joints.len(), 5);
        assert_eq!(sk.joints[2].name, "b1_l0");
        assert_eq!(
            sk.joints[4].parent,
            Some(3),
            "the hand hangs from the arm's last joint"
        );
    }

    #[test]
    fn frame_quality_names_missing_tracks_and_extra_branches() {
        let model = CommonModel {
            tracks: vec![track(None, &[], false), track(None, &[], false)],
            branch_of: vec![
                vec![Some(0), Some(1)],
                vec![Some(2), None],
                vec![None, None],
            ],
            reference_frame: 0,
        };
        let frame = |n: usize| {
            let mut f = FrameModel::default();
            for _ in 0..n {
                f.branches.push(crate::model::ModelBranch {
                    start_joint: 0,
                    end_joint: 0,
                    parent_branch: None,
                    points: vec![[0.0; 3]],
                    length: 0.0,
                    cuts: Vec::new(),
                    segment_joints: Vec::new(),
                    exit: 0.0,
                });
            }
            f
        };
        let q = frame_quality(&model, &[Some(frame(2)), Some(frame(3)), None]);
        assert!(q[0].missing_tracks.is_empty() && q[0].extra_branches == 0 && !q[0].unsolved);
        assert_eq!(
            (q[1].missing_tracks.clone(), q[1].extra_branches),
            (vec![1], 2)
        );
        assert!(q[2].unsolved && q[2].missing_tracks == vec![0, 1]);
    }
}

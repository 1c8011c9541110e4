//! The sequence normaliser (paper section 4, second pass): one common
//! kinematic model for a whole volume sequence.
//!
//! 1. **Alignment.** Branches of consecutive frame models are put in
//!    correspondence by the paper's matching cost,
//!
//!    ```text
//!    cost(b, k) = |p_b - p_k|^2 / L^2 + (angle(d_b, d_k) / 60 deg)^2
//!                 + (l_b - l_k)^2 / L^2 + [parent(b) != parent(k)]
//!                 + min(1, |e_b - e_k|^2 / (L/4)^2) + min(1, |n_b - n_k|^2 / (L/4)^2)
//!                 + [leaf(b) != leaf(k)],
//!    ```
//!
//!    with `p` the branch's parent (start) point, `d` its chord direction,
//!    `l` its length and `L` the frame's mean branch length, and the mapping
//!    of least total cost (Hungarian assignment). Beyond the paper, the end
//!    point `e`, the point a fifth along `n` (positions relative to the
//!    frame's skeleton root) and the leaf flag tell apart limbs that leave
//!    one node the same way: legs crossing in a stride, a hidden leg's
//!    track and an arm hanging beside it. The parent term, of
//!    weight one, uses a first, purely geometric assignment, so a limb still
//!    matches when the branch tree differs between frames (limbs leaving
//!    one branching node in one frame, two in the next); a track's parent
//!    is the parent it had most often. Each identity ("track") keeps
//!    its last seen descriptors, so a branch missing for some frames (a limb
//!    touching the body, a ghost) resumes its identity when it reappears; a
//!    branch costing more than [`NormaliseParams::new_track_cost`] against
//!    every track starts a new one.
//! 2. **Joints.** Tracks seen in fewer than `min_support` of the frames are
//!    dropped (ghost and noise branches), and leaf tracks beyond the
//!    persistent leaf count go, the least seen in clean frames first: frames
//!    that show that many leaves and no loop the solver had to cut
//!    ([`FrameModel::loops`]), each at about its track's median length
//!    (a limb in a contact loop is cut at a different place in each frame,
//!    see `steady_frames`). Per track, the cut positions of
//!    all frames (fractions of the branch length, paper figure 3) form a
//!    1-D sample; a Gaussian kernel density estimate places candidate
//!    joints at its peaks.
//! 3. **No over-segmentation.** A candidate stays a joint only if the
//!    rotation profile ([`rotation_profile`]) at it reaches
//!    `min_joint_rotation_deg`: a
//!    joint appears only where the sequence shows rotation about it; it is
//!    then placed at the curve's corner between its neighbours (the point
//!    farthest from their chord, averaged over frames by that distance). A
//!    joint whose bend changes at random between consecutive frames rather
//!    than smoothly ([`bend_incoherence`] above 0.75) is carving noise at a
//!    limb's tip and is dropped. The
//!    branches leaving the root that stay rigid relative to each other form
//!    the root body, so the root (often mid-link, paper section 5) and
//!    branching nodes inside the body add no joints. A star (three or more
//!    limbs and nothing else at the root) has no root-body branch: every
//!    limb keeps its joint at the root, placed by the motion pass.

use crate::algo::assignment::hungarian;
use crate::algo::polyline::{self, point_at};
use crate::algo::stats::{density_peaks, quantile};
use crate::model::FrameModel;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use thiserror::Error;

/// Errors of the normaliser.
#[derive(Debug, Error, PartialEq)]
pub enum NormaliseError {
    /// No frames.
    #[error("the sequence has no frames")]
    NoFrames,
    /// No frame has a branch.
    #[error("no frame has a skeleton branch; the volumes may be too small or blob-like")]
    NoBranches,
    /// A parameter broke its rule.
    #[error("invalid normaliser parameter: {0}")]
    BadParameter(String),
}

/// Parameters of the normaliser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormaliseParams {
    /// Matching cost above which a branch starts a new track; default 2 (a
    /// stale track is not handed to a branch that only half resembles it;
    /// broken identities rejoin in a later step).
    pub new_track_cost: f64,
    /// Fraction of frames a track must be seen in to enter the model; default
    /// 0.3 (a limb that touches the body most of the time is still a limb:
    /// its motion is interpolated where it is hidden).
    pub min_support: f64,
    /// Kernel bandwidth of the joint density, as a fraction of branch length; default 0.05.
    pub bandwidth: f64,
    /// Fraction of frames that must cut near a peak for it to be a candidate; default 0.1.
    pub min_peak_mass: f64,
    /// Bend-angle variation (10th to 90th percentile) a joint needs; default 15 degrees.
    pub min_joint_rotation_deg: f64,
}

impl Default for NormaliseParams {
    fn default() -> Self {
        NormaliseParams {
            new_track_cost: 2.0,
            min_support: 0.3,
            bandwidth: 0.05,
            min_peak_mass: 0.1,
            min_joint_rotation_deg: 15.0,
        }
    }
}

impl NormaliseParams {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), NormaliseError> {
        let bad = |m: String| Err(NormaliseError::BadParameter(m));
        if !(self.new_track_cost.is_finite() && self.new_track_cost > 0.0) {
            return bad(format!(
                "new_track_cost must be finite and > 0, got {}",
                crate::text::num(self.new_track_cost)
            ));
        }
        if !(0.0..=1.0).contains(&self.min_support) {
            return bad(format!(
                "min_support must be in [0, 1], got {}",
                crate::text::num(self.min_support)
            ));
        }
        if !(self.bandwidth > 0.0 && self.bandwidth < 1.0) {
            return bad(format!(
                "bandwidth must be in (0, 1), got {}",
                crate::text::num(self.bandwidth)
            ));
        }
        if !(0.0..=1.0).contains(&self.min_peak_mass) {
            return bad(format!(
                "min_peak_mass must be in [0, 1], got {}",
                crate::text::num(self.min_peak_mass)
            ));
        }
        if !(self.min_joint_rotation_deg >= 0.0 && self.min_joint_rotation_deg < 180.0) {
            return bad(format!(
                "min_joint_rotation_deg must be in [0, 180), got {}",
                crate::text::num(self.min_joint_rotation_deg)
            ));
        }
        Ok(())
    }
}

/// One branch identity of the common model.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Track {
    /// Parent track; `None` for branches leaving the root.
    pub parent: Option<usize>,
    /// True when the branch ends at a leaf.
    pub is_leaf: bool,
    /// Mean length over the frames it was seen in (mm).
    pub mean_length: f64,
    /// Mean number of links per frame (cuts + 1).
    pub mean_links: f64,
    /// Internal joints as fractions of the branch length, increasing.
    pub joints: Vec<f64>,
    /// Frames the track was seen in.
    pub support: usize,
    /// Part of the root body (rigid with the root; adds no joint at the root).
    pub root_body: bool,
}

/// True for a star: three or more limbs (leaf tracks) leave the root and
/// nothing else does. Its tracks never form a root body.
pub fn is_star(tracks: &[Track]) -> bool {
    let mut roots = tracks.iter().filter(|t| t.parent.is_none()).peekable();
    roots.clone().count() >= 3 && roots.all(|t| t.is_leaf)
}

/// The common kinematic model of a sequence and the branch correspondence.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CommonModel {
    /// Tracks kept in the model, parents before children.
    pub tracks: Vec<Track>,
    /// `branch_of[t][k]`: index of track `k`'s branch in frame `t`'s model.
    pub branch_of: Vec<Vec<Option<usize>>>,
    /// The frame whose posture is the model's rest pose: the first frame in
    /// which every track is present (else the frame with most tracks).
    pub reference_frame: usize,
}

#[derive(Clone, Copy)]
struct Descriptor {
    start: [f64; 3],
    /// The point a fifth of the way along (where a limb leaves the body).
    near: [f64; 3],
    end: [f64; 3],
    dir: [f64; 3],
    length: f64,
}

/// A branch's descriptor, positions relative to `origin` (the frame's
/// skeleton root: a walking subject's limbs do not drift away from their
/// tracks while they are hidden).
fn descriptor(points: &[[f64; 3]], length: f64, origin: [f64; 3]) -> Descriptor {
    let rel = |p: [f64; 3]| [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
    let a = rel(points[0]);
    let b = rel(points[points.len() - 1]);
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
    Descriptor {
        start: a,
        near: rel(point_at(points, 0.2)),
        end: b,
        dir: d.map(|x| x / n),
        length,
    }
}

/// The paper's matching cost between two branch descriptors: start
/// distance, chord angle (60 degrees costs 1) and length difference, with
/// lengths in units of `scale`.
fn paper_cost(x: &Descriptor, y: &Descriptor, scale: f64) -> f64 {
    let dp: f64 = (0..3)
        .map(|a| (x.start[a] - y.start[a]).powi(2))
        .sum::<f64>()
        / (scale * scale);
    let da = (angle(x.dir, y.dir) / 60f64.to_radians()).powi(2);
    let dl = ((x.length - y.length) / scale).powi(2);
    dp + da + dl
}

/// The frame's skeleton root, the origin of its branch descriptors.
fn frame_origin(model: &FrameModel) -> [f64; 3] {
    model.joints.first().map_or([0.0; 3], |j| j.position)
}

fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .clamp(-1.0, 1.0)
        .acos()
}

/// Scale of the end-point terms of the matching cost, as a fraction of the
/// frame's mean branch length: a quarter of a branch costs 1.
const END_SCALE: f64 = 0.25;

/// Point of a track's polyline at model fraction `u`. Leaf tracks are
/// measured from their leaf end, a fixed body point (their start, the root
/// or a branching node, slides along the body from frame to frame): the
/// point lies `(1 - u) * mean_length` before the end. Other tracks use the
/// plain arc-length fraction.
pub fn track_point(points: &[[f64; 3]], u: f64, leaf: bool, mean_length: f64) -> [f64; 3] {
    if !leaf || mean_length <= 0.0 {
        return point_at(points, u);
    }
    let total = polyline::length(points);
    if total <= 0.0 {
        return points[0];
    }
    let from_start = (total - (1.0 - u) * mean_length).clamp(0.0, total);
    point_at(points, from_start / total)
}

/// Builds the common model of a sequence of frame models, by the steps of
/// the module's documentation (private functions, each with its own
/// tests): `align` the branches into tracks, `rejoin_broken_tracks`,
/// `select_tracks` (support and the persistent topology), place each kept
/// track's joints (`track_joints`), then `mark_root_body`.
pub fn normalise(
    frames: &[FrameModel],
    params: &NormaliseParams,
) -> Result<CommonModel, NormaliseError> {
    params.validate()?;
    if frames.is_empty() {
        return Err(NormaliseError::NoFrames);
    }
    if frames.iter().all(|f| f.branches.is_empty()) {
        return Err(NormaliseError::NoBranches);
    }
    let mut alignment = align(frames, params.new_track_cost);
    rejoin_broken_tracks(frames, &mut alignment, params.new_track_cost);
    let selection = select_tracks(frames, &alignment, params.min_support)?;
    let reference_frame = reference_frame(frames, &selection.branch_of);
    let mut tracks: Vec<Track> = selection
        .kept
        .iter()
        .enumerate()
        .map(|(ki, &k)| {
            let seen: Vec<(usize, usize)> = (0..frames.len())
                .filter_map(|t| selection.branch_of[t][ki].map(|b| (t, b)))
                .collect();
            let is_leaf = alignment.live[k].is_leaf;
            let mean_length = seen
                .iter()
                .map(|&(t, b)| frames[t].branches[b].length)
                .sum::<f64>()
                / seen.len() as f64;
            let mean_links = seen
                .iter()
                .map(|&(t, b)| frames[t].branches[b].cuts.len() as f64 + 1.0)
                .sum::<f64>()
                / seen.len() as f64;
            Track {
                parent: selection.parent[ki],
                is_leaf,
                mean_length,
                mean_links,
                joints: track_joints(&seen, frames, is_leaf, mean_length, params),
                support: selection.support[k],
                root_body: false,
            }
        })
        .collect();
    mark_root_body(
        &mut tracks,
        &selection.branch_of,
        frames,
        params.min_joint_rotation_deg,
    );
    Ok(CommonModel {
        tracks,
        branch_of: selection.branch_of,
        reference_frame,
    })
}

/// A track while the frames are aligned: its last seen branch.
struct LiveTrack {
    desc: Descriptor,
    is_leaf: bool,
}

/// Branch identities after alignment: one entry per track.
struct Alignment {
    /// Each track's last observation.
    live: Vec<LiveTrack>,
    /// `assign[t][b]`: the track of frame `t`'s branch `b`.
    assign: Vec<Vec<Option<usize>>>,
    /// Per track: how often each parent track (`None`: the root) was seen.
    parent_votes: Vec<HashMap<Option<usize>, usize>>,
}

impl Alignment {
    /// Each track's parent by majority of the frames so far (ties to the
    /// root, then to the lowest track).
    fn voted_parents(&self) -> Vec<Option<usize>> {
        self.parent_votes
            .iter()
            .map(|v| {
                v.iter()
                    .max_by_key(|(p, n)| (**n, std::cmp::Reverse(p.map_or(0, |x| x + 1))))
                    .and_then(|(p, _)| *p)
            })
            .collect()
    }

    /// `(frame, branch)` of every observation of track `k`.
    fn observations(&self, k: usize) -> Vec<(usize, usize)> {
        self.assign
            .iter()
            .enumerate()
            .filter_map(|(t, a)| a.iter().position(|x| *x == Some(k)).map(|b| (t, b)))
            .collect()
    }
}

/// Step 1: the frames' branches put in correspondence, frame after frame,
/// by the matching cost of the module's documentation. A branch costing
/// more than `new_track_cost` against every track starts a new one.
fn align(frames: &[FrameModel], new_track_cost: f64) -> Alignment {
    let mut al = Alignment {
        live: Vec::new(),
        assign: Vec::with_capacity(frames.len()),
        parent_votes: Vec::new(),
    };
    for model in frames {
        let nb = model.branches.len();
        let mut track_of: Vec<Option<usize>> = vec![None; nb];
        if nb == 0 {
            al.assign.push(track_of);
            continue;
        }
        let origin = frame_origin(model);
        let descs: Vec<Descriptor> = model
            .branches
            .iter()
            .map(|b| descriptor(&b.points, b.length, origin))
            .collect();
        let leaf_branch: Vec<bool> = model
            .branches
            .iter()
            .map(|b| model.joints[b.end_joint].kind == crate::model::JointKind::Leaf)
            .collect();
        let assign = match_branches(
            model,
            &descs,
            &leaf_branch,
            &al.live,
            &al.voted_parents(),
            new_track_cost,
        );
        for b in 0..nb {
            let (d, is_leaf) = (descs[b], leaf_branch[b]);
            match assign[b] {
                Some(k) => {
                    al.live[k].desc = d;
                    al.live[k].is_leaf = is_leaf;
                    track_of[b] = Some(k);
                }
                None => {
                    track_of[b] = Some(al.live.len());
                    al.live.push(LiveTrack { desc: d, is_leaf });
                    al.parent_votes.push(HashMap::new());
                }
            }
        }
        // Parents are counted in track order after the whole frame is assigned.
        for b in 0..nb {
            let k = track_of[b].unwrap();
            let p = model.branches[b].parent_branch.and_then(|p| track_of[p]);
            *al.parent_votes[k].entry(p).or_insert(0) += 1;
        }
        al.assign.push(track_of);
    }
    al
}

/// The track of each of one frame's branches (`None`: a new track), by
/// minimum-cost assignment against the `live` tracks, whose parents by
/// vote are `track_parent`. Two rounds: geometry alone, then with the
/// parent term computed from the first round's identities (branch trees
/// can differ between frames, e.g. limbs leaving one branching node or
/// two).
fn match_branches(
    model: &FrameModel,
    descs: &[Descriptor],
    leaf_branch: &[bool],
    live: &[LiveTrack],
    track_parent: &[Option<usize>],
    new_track_cost: f64,
) -> Vec<Option<usize>> {
    let nb = descs.len();
    let scale = (model.branches.iter().map(|b| b.length).sum::<f64>() / nb as f64).max(1e-6);
    let geometric = |b: usize, k: usize| {
        let d = &descs[b];
        let t = &live[k].desc;
        // Where the limb's end and its first fifth moved since the
        // track's last observation, each capped at 1: two limbs leaving
        // one node the same way (legs crossing in a stride, a leg
        // gone into the other and an arm hanging beside it) keep their
        // own identities, while one large move (a fast limb, frames far
        // apart) costs no more than a changed direction.
        let moved = |now: [f64; 3], last: [f64; 3]| -> f64 {
            let d2: f64 = (0..3).map(|a| (now[a] - last[a]).powi(2)).sum();
            (d2 / (END_SCALE * scale).powi(2)).min(1.0)
        };
        paper_cost(d, t, scale) + moved(d.end, t.end) + moved(d.near, t.near)
    };
    let k_live = live.len();
    let mut assign: Vec<Option<usize>> = vec![None; nb];
    for round in 0..2 {
        let m = k_live + nb;
        let cost: Vec<Vec<f64>> = (0..nb)
            .map(|b| {
                (0..m)
                    .map(|j| {
                        if j >= k_live {
                            return new_track_cost;
                        }
                        let mut c = geometric(b, j);
                        // A limb's end is a leaf; a piece of it that
                        // ends at a spurious branching is not the limb.
                        if leaf_branch[b] != live[j].is_leaf {
                            c += 1.0;
                        }
                        if round == 1 {
                            let pb = model.branches[b].parent_branch.and_then(|p| assign[p]);
                            if pb != track_parent[j] {
                                c += 1.0;
                            }
                        }
                        c
                    })
                    .collect()
            })
            .collect();
        let sol = hungarian(&cost);
        for (b, &j) in sol.iter().enumerate() {
            assign[b] = (j < k_live && cost[b][j] <= new_track_cost).then_some(j);
        }
    }
    assign
}

/// Share of the shorter of two tracks' frames that they may both be seen
/// in and still be one identity ([`rejoin_broken_tracks`]). (On the
/// real-motion report over four lattice phases, 0.1 gave a mean leaf
/// error of 1.89 voxels where 0.05 gives 1.83, worst clip 6.42 and 5.90.)
const REJOIN_SHARED_SHARE: f64 = 0.05;

/// Step 1b: rejoins broken identities. A limb that moved too far between
/// two frames starts a new track, so one limb can own several tracks that
/// (almost) never appear in the same frame. Two such tracks with the same
/// parent and leaf-ness merge when their branches at the frames where one
/// ends and the other begins are alike (the paper's cost against twice
/// `new_track_cost`); closest pairs first. They may share a few frames
/// (at most [`REJOIN_SHARED_SHARE`] of the shorter track's): where the
/// identity changes hands, a frame can match one branch to the old track
/// and another (a limb's neighbour, a piece of the body) to the new one;
/// there the merged track keeps the branch of the track seen more often,
/// and the other branch is left unassigned. (A dancer's trunk split in two
/// tracks of 91 and 94 frames, sharing one, became two trunks carrying
/// one arm each.)
fn rejoin_broken_tracks(frames: &[FrameModel], al: &mut Alignment, new_track_cost: f64) {
    loop {
        let nt = al.live.len();
        let voted = al.voted_parents();
        let seen: Vec<Vec<(usize, usize)>> = (0..nt).map(|k| al.observations(k)).collect();
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..nt {
            for b in a + 1..nt {
                if seen[a].is_empty()
                    || seen[b].is_empty()
                    || voted[a] != voted[b]
                    || al.live[a].is_leaf != al.live[b].is_leaf
                {
                    continue;
                }
                let Some(c) = handover_cost(frames, &seen[a], &seen[b]) else {
                    continue;
                };
                if c <= 2.0 * new_track_cost && best.is_none_or(|bst| c < bst.0) {
                    best = Some((c, a, b));
                }
            }
        }
        let Some((_, a, b)) = best else { break };
        // Merge b into a: frames, votes, children. In a frame both are
        // seen in, the branch of the track seen more often stays.
        let b_wins = seen[b].len() > seen[a].len();
        for row in al.assign.iter_mut() {
            let both = row.contains(&Some(a)) && row.contains(&Some(b));
            for x in row.iter_mut() {
                if both && *x == Some(if b_wins { a } else { b }) {
                    *x = None;
                } else if *x == Some(b) {
                    *x = Some(a);
                }
            }
        }
        let votes_b = std::mem::take(&mut al.parent_votes[b]);
        for (p, n) in votes_b {
            *al.parent_votes[a].entry(p).or_insert(0) += n;
        }
        for v in al.parent_votes.iter_mut() {
            if let Some(n) = v.remove(&Some(b)) {
                *v.entry(Some(a)).or_insert(0) += n;
            }
        }
    }
}

/// The paper's matching cost between two tracks' observations closest in
/// time (`(frame, branch)` lists) outside the frames they share; `None`
/// when they share more than [`REJOIN_SHARED_SHARE`] of the shorter
/// one's frames.
fn handover_cost(
    frames: &[FrameModel],
    seen_a: &[(usize, usize)],
    seen_b: &[(usize, usize)],
) -> Option<f64> {
    let ta: HashSet<usize> = seen_a.iter().map(|x| x.0).collect();
    let tb: HashSet<usize> = seen_b.iter().map(|x| x.0).collect();
    let shared = tb.intersection(&ta).count();
    let shorter = ta.len().min(tb.len());
    if shared as f64 > REJOIN_SHARED_SHARE * shorter as f64 || shared == shorter {
        return None;
    }
    let (mut gap, mut pair) = (usize::MAX, ((0, 0), (0, 0)));
    for &x in seen_a.iter().filter(|x| !tb.contains(&x.0)) {
        for &y in seen_b.iter().filter(|y| !ta.contains(&y.0)) {
            let g = x.0.abs_diff(y.0);
            if g < gap {
                gap = g;
                pair = (x, y);
            }
        }
    }
    let ((t1, b1), (t2, b2)) = pair;
    let d1 = &frames[t1].branches[b1];
    let d2 = &frames[t2].branches[b2];
    let (x, y) = (
        descriptor(&d1.points, d1.length, frame_origin(&frames[t1])),
        descriptor(&d2.points, d2.length, frame_origin(&frames[t2])),
    );
    Some(paper_cost(&x, &y, 0.5 * (d1.length + d2.length).max(1e-6)))
}

/// The tracks that enter the model.
struct Selection {
    /// Kept tracks (indices into the alignment), parents first.
    kept: Vec<usize>,
    /// Each kept track's parent, as an index into `kept`.
    parent: Vec<Option<usize>>,
    /// `branch_of[t][i]`: frame `t`'s branch of kept track `i`.
    branch_of: Vec<Vec<Option<usize>>>,
    /// Frames each aligned track is seen in.
    support: Vec<usize>,
}

/// Step 2: keeps the tracks seen in at least `min_support` of the frames
/// and, of those, no more leaves than the persistent topology has
/// ([`persistent_leaf_count`], [`drop_surplus_leaves`]); each track's
/// parent is its most frequent parent, moved up past dropped tracks.
fn select_tracks(
    frames: &[FrameModel],
    al: &Alignment,
    min_support: f64,
) -> Result<Selection, NormaliseError> {
    let nt = al.live.len();
    let mut support = vec![0usize; nt];
    for a in &al.assign {
        for k in a.iter().flatten() {
            support[*k] += 1;
        }
    }
    let need = ((min_support * frames.len() as f64).ceil() as usize).max(1);
    let mut keep: Vec<bool> = (0..nt).map(|k| support[k] >= need).collect();
    let voted = al.voted_parents();
    if let Some(mode) = persistent_leaf_count(frames, need) {
        drop_surplus_leaves(frames, al, &voted, &support, mode, &mut keep);
    }
    let kept_parent = |k: usize| -> Option<usize> {
        let mut p = voted[k];
        let mut guard = 0;
        while let Some(q) = p {
            if keep[q] || guard > nt {
                break;
            }
            p = voted[q];
            guard += 1;
        }
        p.filter(|&q| keep[q] && q != k)
    };
    let kept = parents_first(&keep, kept_parent);
    if kept.is_empty() {
        return Err(NormaliseError::NoBranches);
    }
    let mut remap = vec![usize::MAX; nt];
    for (i, &k) in kept.iter().enumerate() {
        remap[k] = i;
    }
    let branch_of: Vec<Vec<Option<usize>>> = al
        .assign
        .iter()
        .map(|a| {
            let mut row = vec![None; kept.len()];
            for (b, k) in a.iter().enumerate() {
                if let Some(k) = k {
                    if remap[*k] != usize::MAX {
                        row[remap[*k]] = Some(b);
                    }
                }
            }
            row
        })
        .collect();
    let parent = kept
        .iter()
        .enumerate()
        .map(|(ki, &k)| kept_parent(k).map(|p| remap[p]).filter(|&p| p < ki))
        .collect();
    Ok(Selection {
        kept,
        parent,
        branch_of,
        support,
    })
}

/// The persistent topology's leaf count: the largest count that at least
/// `need` of the solved frames show (at least that many leaves).
fn persistent_leaf_count(frames: &[FrameModel], need: usize) -> Option<usize> {
    let solved: Vec<usize> = frames
        .iter()
        .filter(|f| !f.branches.is_empty())
        .map(|f| f.leaf_count())
        .collect();
    (1..=solved.iter().copied().max().unwrap_or(0))
        .rev()
        .find(|&c| solved.iter().filter(|&&n| n >= c).count() >= need)
}

/// Drops kept leaf tracks until no more than `mode` (the persistent leaf
/// count) remain. A branch seen now and then beside the true limbs (a
/// contact loop, a limb seen twice) goes, the least seen in the clean
/// frames first (then the least seen at all): the frames showing that many
/// leaves, no loop cut open ([`FrameModel::loops`]: where limbs touch, the
/// branches end where the cut fell) and each branch at its usual length
/// ([`steady_frames`]). A track seen only
/// while limbs merge into the body (a trunk and head drawn as one limb
/// while both arms hang against it, or rest their hands on the hips and
/// close loops cut at changing places) is no limb of the clean frames,
/// however many frames it has, while a limb hidden against the body in
/// most frames but seen apart in a good share of them stays.
fn drop_surplus_leaves(
    frames: &[FrameModel],
    al: &Alignment,
    voted: &[Option<usize>],
    support: &[usize],
    mode: usize,
    keep: &mut [bool],
) {
    let nt = keep.len();
    let steady = steady_frames(frames, al, keep);
    let mut clean_support = vec![0usize; nt];
    for ((f, a), &steady) in frames.iter().zip(&al.assign).zip(&steady) {
        if steady && f.loops == 0 && !f.branches.is_empty() && f.leaf_count() >= mode {
            for k in a.iter().flatten() {
                clean_support[*k] += 1;
            }
        }
    }
    loop {
        let has_child = |k: usize| (0..nt).any(|c| keep[c] && c != k && voted[c] == Some(k));
        let leaves: Vec<usize> = (0..nt).filter(|&k| keep[k] && !has_child(k)).collect();
        if leaves.len() <= mode.max(1) {
            break;
        }
        let weakest = *leaves
            .iter()
            .min_by_key(|&&k| (clean_support[k], support[k]))
            .unwrap();
        keep[weakest] = false;
    }
}

/// A branch whose length differs from its track's median by more than
/// this (natural log of the ratio: about 28 % longer or 22 % shorter)
/// makes its frame unsteady ([`steady_frames`]).
const STEADY_LOG_LENGTH: f64 = 0.25;

/// Whether each frame shows every branch on a kept track at about its
/// track's median length over the sequence (within
/// [`STEADY_LOG_LENGTH`]). Limbs are rigid, so such a frame shows them
/// apart; where a limb touches the body, its branch ends where the
/// contact loop happens to be cut (an arm resting on the hip: 370 to 730
/// mm from frame to frame, for a 450 mm median), and the frame is not
/// clean. (With a tolerance of 0.18 the humanoid naming of the real
/// motions fails on one more file of ten.)
fn steady_frames(frames: &[FrameModel], al: &Alignment, keep: &[bool]) -> Vec<bool> {
    let nt = keep.len();
    let mut lengths: Vec<Vec<f64>> = vec![Vec::new(); nt];
    for (f, a) in frames.iter().zip(&al.assign) {
        for (b, k) in a.iter().enumerate() {
            if let Some(k) = *k {
                lengths[k].push(f.branches[b].length);
            }
        }
    }
    let median: Vec<f64> = lengths
        .iter_mut()
        .map(|l| quantile(l, 0.5).unwrap_or(0.0))
        .collect();
    frames
        .iter()
        .zip(&al.assign)
        .map(|(f, a)| {
            a.iter().enumerate().all(|(b, k)| match *k {
                Some(k) if keep[k] => {
                    let l = f.branches[b].length;
                    l > 0.0 && median[k] > 0.0 && (l / median[k]).ln().abs() <= STEADY_LOG_LENGTH
                }
                _ => true,
            })
        })
        .collect()
}

/// The kept tracks ordered parents first (a parent may have been created
/// after its child); tracks in a parent cycle come last and hang from the
/// root.
fn parents_first(keep: &[bool], parent: impl Fn(usize) -> Option<usize>) -> Vec<usize> {
    let nt = keep.len();
    let mut kept: Vec<usize> = Vec::new();
    let mut placed = vec![false; nt];
    let mut progress = true;
    while progress {
        progress = false;
        for k in 0..nt {
            if keep[k] && !placed[k] && parent(k).is_none_or(|p| placed[p]) {
                placed[k] = true;
                kept.push(k);
                progress = true;
            }
        }
    }
    for k in 0..nt {
        if keep[k] && !placed[k] {
            placed[k] = true;
            kept.push(k);
        }
    }
    kept
}

/// Step 3: a track's internal joints (fractions of its length) from its
/// observations `seen` (`(frame, branch)`): peaks of the cut density that
/// the sequence rotates about ([`rotating_joints`]), moved to the curve's
/// corner ([`corner_refined`]), kept when their bend is coherent from
/// frame to frame ([`bend_incoherence`]).
fn track_joints(
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    leaf: bool,
    mean_length: f64,
    params: &NormaliseParams,
) -> Vec<f64> {
    let cuts = track_cuts(seen, frames, leaf, mean_length);
    let candidates = density_peaks(
        &cuts,
        params.bandwidth,
        params.min_peak_mass * seen.len() as f64,
    );
    // Profile window: a sixth of the branch, at least three voxel-sized
    // skeleton steps (estimated from the branch's point spacing).
    let spacing = seen
        .iter()
        .map(|&(t, b)| {
            frames[t].branches[b].length / (frames[t].branches[b].points.len().max(2) - 1) as f64
        })
        .sum::<f64>()
        / seen.len() as f64;
    let window = (2.0 * spacing / mean_length.max(1e-9)).clamp(1.0 / 6.0, 0.3);
    let joints = rotating_joints(
        candidates,
        seen,
        frames,
        params.min_joint_rotation_deg,
        params.bandwidth,
        window,
        leaf,
        mean_length,
    );
    // Profile peaks lag a bend by part of a window; the bend itself
    // is the curve's corner.
    let joints = corner_refined(joints, seen, frames, leaf, mean_length);
    // Noise turns a curve at random from frame to frame; a joint turns
    // it smoothly. Two joints the refinement brought within a window
    // are one.
    let mut coherent: Vec<f64> = Vec::new();
    for u in joints {
        let inc = bend_incoherence(seen, frames, u, window, leaf, mean_length);
        if inc.is_some_and(|x| x < MAX_BEND_INCOHERENCE)
            && coherent.last().is_none_or(|&p| u - p > 0.5 * window)
        {
            coherent.push(u);
        }
    }
    coherent
}

/// The root body: the largest group of root-level tracks rigid relative
/// to each other (their first links' angle varies by less than
/// `min_rotation_deg`, 10th to 90th percentile; greedy, longest first).
/// A leaf track without internal joints is one link hinged at the root: it
/// keeps its joint and never joins. A star has a root body with no
/// skeleton branch of its own (a thorax, a round body): limbs swinging in
/// phase only look rigid together, so none joins and each keeps its hip.
fn mark_root_body(
    tracks: &mut [Track],
    branch_of: &[Vec<Option<usize>>],
    frames: &[FrameModel],
    min_rotation_deg: f64,
) {
    let roots: Vec<usize> = (0..tracks.len())
        .filter(|&k| tracks[k].parent.is_none())
        .collect();
    let first_dir = |t: usize, k: usize| -> Option<[f64; 3]> {
        let b = branch_of[t][k]?;
        let pts = &frames[t].branches[b].points;
        let tr = &tracks[k];
        let u = tr.joints.first().copied().unwrap_or(1.0);
        let a = pts[0];
        let c = track_point(pts, u, tr.is_leaf, tr.mean_length);
        let d = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        (n > 0.0).then(|| d.map(|x| x / n))
    };
    let rigid = |i: usize, j: usize| -> bool {
        let mut ang: Vec<f64> = (0..frames.len())
            .filter_map(|t| Some(angle(first_dir(t, i)?, first_dir(t, j)?).to_degrees()))
            .collect();
        if ang.len() < 2 {
            return ang.len() == 1;
        }
        let lo = quantile(&mut ang, 0.1).unwrap_or(0.0);
        let hi = quantile(&mut ang, 0.9).unwrap_or(0.0);
        hi - lo < min_rotation_deg
    };
    let mut order: Vec<usize> = roots
        .iter()
        .copied()
        .filter(|&k| !tracks[k].is_leaf || !tracks[k].joints.is_empty())
        .collect();
    order.sort_by(|&a, &b| tracks[b].mean_length.total_cmp(&tracks[a].mean_length));
    let mut body: Vec<usize> = Vec::new();
    for &k in &order {
        if body.iter().all(|&j| rigid(j, k)) {
            body.push(k);
        }
    }
    if !is_star(tracks) && (body.len() >= 2 || roots.len() == 1) {
        for &k in &body {
            tracks[k].root_body = true;
        }
    }
}

/// The frame the common model's geometry is taken from: the one whose
/// branches best agree with their tracks. Each track seen in frame `t`
/// scores `exp(-(ln(l_t / l̃))² / (2·0.15²))`, `l̃` the track's median
/// length, so a frame where every track is seen at its usual length scores
/// the track count, and one where a limb's track holds a stub (the limb
/// itself left unassigned, or merged into the body) scores less. Ties go to
/// the earliest frame.
fn reference_frame(frames: &[FrameModel], branch_of: &[Vec<Option<usize>>]) -> usize {
    let tracks = branch_of.first().map_or(0, Vec::len);
    let median: Vec<f64> = (0..tracks)
        .map(|k| {
            let mut l: Vec<f64> = branch_of
                .iter()
                .enumerate()
                .filter_map(|(t, row)| row[k].map(|b| frames[t].branches[b].length))
                .collect();
            if l.is_empty() {
                return 0.0;
            }
            quantile(&mut l, 0.5).unwrap_or(0.0)
        })
        .collect();
    let score = |t: usize| -> f64 {
        branch_of[t]
            .iter()
            .enumerate()
            .filter_map(|(k, b)| {
                let l = frames[t].branches[(*b)?].length;
                (l > 0.0 && median[k] > 0.0).then(|| {
                    let r = (l / median[k]).ln() / 0.15;
                    (-0.5 * r * r).exp()
                })
            })
            .sum()
    };
    let mut best = (0, f64::NEG_INFINITY);
    for t in 0..frames.len() {
        let s = score(t);
        if s > best.1 + 1e-9 {
            best = (t, s);
        }
    }
    best.0
}

/// Each joint moved to the bend of the curve between its neighbours: per
/// frame, the point of the track between the neighbouring knots farthest
/// from their chord, averaged over frames weighted by that distance; kept
/// within 0.1 of the profile's estimate.
fn corner_refined(
    joints: Vec<f64>,
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    leaf: bool,
    mean_length: f64,
) -> Vec<f64> {
    use nalgebra::Vector3;
    let mut out = joints.clone();
    for i in 0..joints.len() {
        let lo = if i == 0 { 0.0 } else { joints[i - 1] };
        let hi = joints.get(i + 1).copied().unwrap_or(1.0);
        let (mut wsum, mut usum) = (0.0, 0.0);
        for &(t, b) in seen {
            let pts = &frames[t].branches[b].points;
            let at = |u: f64| Vector3::from(track_point(pts, u, leaf, mean_length));
            let (a, c) = (at(lo), at(hi));
            let Some(d) = (c - a).try_normalize(1e-9) else {
                continue;
            };
            let (best_u, best_d) = (1..40)
                .map(|g| {
                    let u = lo + (hi - lo) * g as f64 / 40.0;
                    let r = at(u) - a;
                    (u, (r - d * r.dot(&d)).norm())
                })
                .max_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            wsum += best_d;
            usum += best_d * best_u;
        }
        if wsum > 0.0 {
            let u = usum / wsum;
            if (u - joints[i]).abs() <= 0.1 {
                out[i] = u;
            }
        }
    }
    out
}

/// Joints whose bend changes more at random than this between frames
/// ([`bend_incoherence`]) are noise. Measured on the noisy presets: real
/// hips and knees 0.27-0.62, spurious tip joints 0.83-1.07.
const MAX_BEND_INCOHERENCE: f64 = 0.75;

/// Per frame, the direction of the track after `u` (to `u + w`) turned by
/// the minimal rotation that takes the direction before it (from `u - w`)
/// to that of the first frame: the bend at `u` with the proximal link's
/// own motion taken out. Frames whose segments are degenerate are skipped.
fn aligned_bends(
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    u: f64,
    w: f64,
    leaf: bool,
    mean_length: f64,
) -> Vec<(usize, nalgebra::Vector3<f64>)> {
    use nalgebra::{UnitQuaternion, Vector3};
    let (ua, uc) = ((u - w).max(0.0), (u + w).min(1.0));
    let mut a_ref: Option<Vector3<f64>> = None;
    let mut out = Vec::with_capacity(seen.len());
    for &(t, b) in seen {
        let pts = &frames[t].branches[b].points;
        let at = |x: f64| Vector3::from(track_point(pts, x, leaf, mean_length));
        let (p0, p1, p2) = (at(ua), at(u), at(uc));
        let (Some(a), Some(c)) = ((p1 - p0).try_normalize(1e-9), (p2 - p1).try_normalize(1e-9))
        else {
            continue;
        };
        let ar = *a_ref.get_or_insert(a);
        let r = UnitQuaternion::rotation_between(&a, &ar).unwrap_or_else(UnitQuaternion::identity);
        out.push((t, r * c));
    }
    out
}

/// How much of the bend at `u` changes at random between consecutive
/// frames: with `c_t` the aligned bend direction (`aligned_bends`), `mean |c_t - c_(t-1)|^2 /
/// (2 var(c))` over consecutive frames, i.e. one minus the lag-one
/// autocorrelation: near 0 for a joint moving smoothly, near 1 for noise.
/// `None` with fewer than three consecutive pairs or no variation.
pub fn bend_incoherence(
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    u: f64,
    w: f64,
    leaf: bool,
    mean_length: f64,
) -> Option<f64> {
    use nalgebra::Vector3;
    let series = aligned_bends(seen, frames, u, w, leaf, mean_length);
    let n = series.len() as f64;
    let mean = series.iter().map(|x| x.1).sum::<Vector3<f64>>() / n.max(1.0);
    let var = series
        .iter()
        .map(|x| (x.1 - mean).norm_squared())
        .sum::<f64>()
        / n.max(1.0);
    let steps: Vec<f64> = series
        .windows(2)
        .filter(|p| p[1].0 == p[0].0 + 1)
        .map(|p| (p[1].1 - p[0].1).norm_squared())
        .collect();
    if steps.len() < 3 || var <= 0.0 {
        return None;
    }
    Some(steps.iter().sum::<f64>() / steps.len() as f64 / (2.0 * var))
}

/// The per-frame cuts of a track's branches (`seen`: frame, branch) as
/// fractions in the track's parametrisation: from the base, or for a leaf
/// track from its end (`1 - (1 - c) l / mean_length`), kept within [0, 1].
pub fn track_cuts(
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    leaf: bool,
    mean_length: f64,
) -> Vec<f64> {
    seen.iter()
        .flat_map(|&(t, b)| {
            let l = frames[t].branches[b].length;
            frames[t].branches[b].cuts.iter().map(move |&c| {
                if leaf && mean_length > 0.0 {
                    1.0 - (1.0 - c) * l / mean_length
                } else {
                    c
                }
            })
        })
        .filter(|c| (0.0..=1.0).contains(c))
        .collect()
}

/// Rotation profile of a track: for fractions `u` on a grid, how much the
/// direction after `u` turns relative to the direction before it over the
/// sequence. Per frame, the segment `[u - w, u]` is aligned to its
/// reference direction by the minimal rotation, which is then applied to
/// `[u, u + w]`; the profile is the 90th percentile of the aligned after-
/// directions' angle from their mean (degrees). A straight or rigidly bent
/// region scores near 0; a joint that moves scores its motion range.
pub fn rotation_profile(
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    w: f64,
    grid: usize,
    leaf: bool,
    mean_length: f64,
) -> Vec<(f64, f64)> {
    use nalgebra::Vector3;
    let mut out = Vec::new();
    if seen.len() < 2 || w <= 0.0 || w >= 0.5 {
        return out;
    }
    // Grid from half a window to one minus half a window; near the ends the
    // before/after segments are shortened (never below half a window).
    for g in 0..=grid {
        let u = 0.5 * w + (1.0 - w) * g as f64 / grid as f64;
        let aligned: Vec<Vector3<f64>> = aligned_bends(seen, frames, u, w, leaf, mean_length)
            .into_iter()
            .map(|(_, c)| c)
            .collect();
        if aligned.len() < 2 {
            continue;
        }
        let mean = aligned
            .iter()
            .sum::<Vector3<f64>>()
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::z);
        let mut ang: Vec<f64> = aligned
            .iter()
            .map(|c| c.dot(&mean).clamp(-1.0, 1.0).acos().to_degrees())
            .collect();
        out.push((u, quantile(&mut ang, 0.9).unwrap_or(0.0)));
    }
    out
}

/// Joints of a track: the density-peak candidates, each moved to the
/// highest point of the rotation profile within two bandwidths and kept
/// when that point turns by at least `min_deg`; then strong profile peaks
/// (twice `min_deg`) that no candidate explains. Joints closer than the
/// profile window merge into the stronger one.
#[allow(clippy::too_many_arguments)]
fn rotating_joints(
    candidates: Vec<f64>,
    seen: &[(usize, usize)],
    frames: &[FrameModel],
    min_deg: f64,
    bandwidth: f64,
    window: f64,
    leaf: bool,
    mean_length: f64,
) -> Vec<f64> {
    let profile = rotation_profile(seen, frames, window, 60, leaf, mean_length);
    if profile.is_empty() {
        return Vec::new();
    }
    let best_near = |x: f64, radius: f64| {
        profile
            .iter()
            .filter(|(u, _)| (u - x).abs() <= radius)
            .copied()
            .max_by(|a, b| a.1.total_cmp(&b.1))
    };
    let mut picks: Vec<(f64, f64)> = candidates
        .iter()
        .filter_map(|&c| best_near(c, 2.0 * bandwidth))
        .filter(|&(_, s)| s >= min_deg)
        .collect();
    // Local maxima of the profile the per-frame cuts missed.
    for i in 1..profile.len().saturating_sub(1) {
        let (u, s) = profile[i];
        if s >= 2.0 * min_deg
            && s >= profile[i - 1].1
            && s >= profile[i + 1].1
            && picks.iter().all(|p| (p.0 - u).abs() > window)
        {
            picks.push((u, s));
        }
    }
    // Non-maximum suppression within the window.
    picks.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut kept: Vec<(f64, f64)> = Vec::new();
    for p in picks {
        if kept.iter().all(|k| (k.0 - p.0).abs() > window) {
            kept.push(p);
        }
    }
    let mut joints: Vec<f64> = kept.into_iter().map(|p| p.0).collect();
    joints.sort_by(|a, b| a.total_cmp(b));
    joints
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leaf_tracks_are_measured_from_their_leaf_end() {
        // A 100 mm branch whose track is 80 mm long on average: a leaf's
        // point at u lies (1 - u) 80 mm before the end, whatever the start.
        let pts = [[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]];
        assert_eq!(track_point(&pts, 0.5, true, 80.0), [60.0, 0.0, 0.0]);
        assert_eq!(track_point(&pts, 1.0, true, 80.0), [100.0, 0.0, 0.0]);
        // Longer than the branch: clamped to its start.
        assert_eq!(track_point(&pts, 0.0, true, 150.0), [0.0, 0.0, 0.0]);
        // Other tracks take the plain arc-length fraction.
        assert_eq!(track_point(&pts, 0.5, false, 80.0), [50.0, 0.0, 0.0]);
    }

    /// A frame whose root at the origin has one straight leaf branch to
    /// each of `ends` (mm), in that order.
    fn star(ends: &[[f64; 3]]) -> FrameModel {
        use crate::model::{JointKind, ModelBranch, ModelJoint};
        let mut m = FrameModel::default();
        m.joints.push(ModelJoint {
            position: [0.0; 3],
            parent: None,
            kind: JointKind::Root,
            branch: None,
        });
        for (b, e) in ends.iter().enumerate() {
            m.joints.push(ModelJoint {
                position: *e,
                parent: Some(0),
                kind: JointKind::Leaf,
                branch: Some(b),
            });
            m.branches.push(ModelBranch {
                start_joint: 0,
                end_joint: b + 1,
                parent_branch: None,
                points: (0..=10).map(|i| e.map(|x| x * i as f64 / 10.0)).collect(),
                length: polyline::length(&[[0.0; 3], *e]),
                cuts: Vec::new(),
                segment_joints: Vec::new(),
                exit: 0.0,
            });
        }
        m
    }

    const UP: [f64; 3] = [0.0, 500.0, 0.0];
    const LEFT: [f64; 3] = [-400.0, -300.0, 0.0];
    const RIGHT: [f64; 3] = [400.0, -300.0, 0.0];

    #[test]
    fn alignment_follows_each_limb_whatever_the_branch_order() {
        let frames = [
            star(&[UP, LEFT, RIGHT]),
            star(&[
                [420.0, -280.0, 10.0],
                [0.0, 510.0, 0.0],
                [-390.0, -310.0, 0.0],
            ]),
        ];
        let al = align(&frames, 2.0);
        assert_eq!(al.live.len(), 3);
        assert_eq!(al.assign[0], vec![Some(0), Some(1), Some(2)]);
        assert_eq!(al.assign[1], vec![Some(2), Some(0), Some(1)]);
        assert_eq!(al.voted_parents(), vec![None; 3]);
        assert_eq!(al.observations(2), vec![(0, 2), (1, 0)]);
    }

    #[test]
    fn a_limb_that_jumps_is_rejoined_into_one_track() {
        // The up limb swings 90 degrees forward between frames 1 and 2:
        // too far for the frame-to-frame match, alike enough end to end.
        let fwd = [0.0, 0.0, 500.0];
        let frames = [
            star(&[UP, LEFT]),
            star(&[UP, LEFT]),
            star(&[fwd, LEFT]),
            star(&[fwd, LEFT]),
        ];
        let mut al = align(&frames, 2.0);
        assert_eq!(al.live.len(), 3, "a new track at the jump");
        assert_eq!(al.assign[2][0], Some(2));
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        let limb = al.assign[0][0].unwrap();
        assert_eq!(al.observations(limb).len(), 4, "{:?}", al.assign);
        assert!(al.observations(2).is_empty());
        // A limb turned right round is not the same limb.
        let back = [0.0, -500.0, 0.0];
        let frames = [star(&[UP, LEFT]), star(&[back, LEFT])];
        let mut al = align(&frames, 2.0);
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        assert_eq!(al.observations(0).len(), 1);
        assert_eq!(al.observations(2).len(), 1);
    }

    #[test]
    fn a_limb_handed_over_in_a_shared_frame_is_rejoined() {
        // The up limb swings forward at frame 20, where its old track also
        // matches a stray branch next to where it was: the two tracks share
        // that one frame of 21 each. They are one identity; in the shared
        // frame the merged track keeps one branch and the other is left
        // unassigned.
        let fwd = [0.0, 0.0, 500.0];
        let stray = [30.0, 480.0, 0.0];
        let frames: Vec<FrameModel> = (0..=40)
            .map(|t| match t {
                0..=19 => star(&[UP, LEFT]),
                20 => star(&[stray, LEFT, fwd]),
                _ => star(&[fwd, LEFT]),
            })
            .collect();
        let mut al = align(&frames, 2.0);
        assert_eq!(al.live.len(), 3, "a new track at the jump");
        let (old, new) = (al.assign[0][0].unwrap(), al.assign[20][2].unwrap());
        assert_ne!(old, new);
        assert_eq!(
            al.assign[20][0],
            Some(old),
            "the stray branch keeps the old track"
        );
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        let limb = al.assign[0][0].unwrap();
        assert_eq!(al.assign[40][0], Some(limb), "{:?}", al.assign);
        assert_eq!(al.observations(limb).len(), 41);
        let at_handover: Vec<_> = al.assign[20].iter().filter(|x| **x == Some(limb)).collect();
        assert_eq!(at_handover.len(), 1, "one branch per track and frame");
        // Sharing more than a few frames is two limbs, not one.
        let frames: Vec<FrameModel> = (0..=40)
            .map(|t| match t {
                0..=17 => star(&[UP, LEFT]),
                18..=20 => star(&[stray, LEFT, fwd]),
                _ => star(&[fwd, LEFT]),
            })
            .collect();
        let mut al = align(&frames, 2.0);
        let (old, new) = (al.assign[0][0].unwrap(), al.assign[40][0].unwrap());
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        assert_ne!(
            al.assign[0][0], al.assign[40][0],
            "{old} {new}: {:?}",
            al.assign
        );
    }

    #[test]
    fn a_limb_seen_in_two_places_never_at_once_is_one_leaf() {
        // The third limb is seen up in frames 0-4 and straight down in
        // frames 5-9: two tracks, each in half the frames (support enough),
        // never together and too unlike to rejoin. The frames never show
        // more than three leaves, so one of the two goes.
        let down = [0.0, -500.0, 0.0];
        let frames: Vec<FrameModel> = (0..10)
            .map(|t| star(&[LEFT, RIGHT, if t < 5 { UP } else { down }]))
            .collect();
        let mut al = align(&frames, 2.0);
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        assert_eq!(al.live.len(), 4);
        assert_eq!(persistent_leaf_count(&frames, 3), Some(3));
        let sel = select_tracks(&frames, &al, 0.3).unwrap();
        assert_eq!(sel.support, vec![10, 10, 5, 5]);
        // A tie (support and clean support alike) drops the older track.
        assert_eq!(sel.kept, vec![0, 1, 3]);
        assert!(sel.parent.iter().all(Option::is_none));
        assert_eq!(sel.branch_of[0], vec![Some(0), Some(1), None]);
        assert_eq!(sel.branch_of[9], vec![Some(0), Some(1), Some(2)]);
    }

    #[test]
    fn a_limb_seen_at_its_usual_length_outranks_one_cut_anywhere() {
        // The third limb is seen up, 500 mm long, in frames 0-3, and down
        // in frames 4-9 at 300 to 680 mm (an arm in a contact loop, cut
        // where the loop opens). Both have support enough; the frames
        // never show more than three leaves, so one goes: the down one,
        // seen in more frames but at its usual length in few.
        let down_lengths = [300.0, 650.0, 320.0, 680.0, 350.0, 620.0];
        let frames: Vec<FrameModel> = (0..10)
            .map(|t| {
                let third = if t < 4 {
                    UP
                } else {
                    [0.0, -down_lengths[t - 4], 0.0]
                };
                star(&[LEFT, RIGHT, third])
            })
            .collect();
        let mut al = align(&frames, 2.0);
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        let up = al.assign[0][2].unwrap();
        let down = al.assign[4][2].unwrap();
        assert_ne!(up, down);
        assert!(
            (5..10).all(|t| al.assign[t][2] == Some(down)),
            "{:?}",
            al.assign
        );
        // Steady: the up frames, and the down frames within a quarter (in
        // log) of the down track's median (620 mm): 650 and 680 mm.
        let steady = steady_frames(&frames, &al, &vec![true; al.live.len()]);
        let want = [
            true, true, true, true, false, true, false, true, false, true,
        ];
        assert_eq!(steady, want);
        let sel = select_tracks(&frames, &al, 0.3).unwrap();
        assert_eq!(sel.support[up], 4);
        assert_eq!(sel.support[down], 6);
        assert!(
            sel.kept.contains(&up) && !sel.kept.contains(&down),
            "{:?}",
            sel.kept
        );
    }

    #[test]
    fn a_limb_seen_only_in_frames_with_a_cut_loop_loses_to_one_seen_without() {
        // The third limb is up, 500 mm, in frames 0-3, and down, 400 mm,
        // in frames 4-9, every branch at its usual length in every frame,
        // but frames 4-9 had a loop cut open (a hand resting on the hip:
        // where the loop opens decides the branch). The down track has
        // more frames and as steady ones; it goes, since no frame without
        // a loop shows it.
        let frames: Vec<FrameModel> = (0..10)
            .map(|t| {
                let mut f = star(&[LEFT, RIGHT, if t < 4 { UP } else { [0.0, -400.0, 0.0] }]);
                f.loops = usize::from(t >= 4);
                f
            })
            .collect();
        let mut al = align(&frames, 2.0);
        rejoin_broken_tracks(&frames, &mut al, 2.0);
        let up = al.assign[0][2].unwrap();
        let down = al.assign[4][2].unwrap();
        assert_ne!(up, down);
        assert!(steady_frames(&frames, &al, &vec![true; al.live.len()])
            .iter()
            .all(|&s| s));
        let sel = select_tracks(&frames, &al, 0.3).unwrap();
        assert_eq!((sel.support[up], sel.support[down]), (4, 6));
        assert!(
            sel.kept.contains(&up) && !sel.kept.contains(&down),
            "{:?}",
            sel.kept
        );
        // Without the loops the better-seen track stays.
        let open: Vec<FrameModel> = frames
            .iter()
            .cloned()
            .map(|mut f| {
                f.loops = 0;
                f
            })
            .collect();
        let sel = select_tracks(&open, &al, 0.3).unwrap();
        assert!(
            sel.kept.contains(&down) && !sel.kept.contains(&up),
            "{:?}",
            sel.kept
        );
    }

    #[test]
    fn the_persistent_leaf_count_is_what_enough_frames_show() {
        let ends = [UP, LEFT, RIGHT];
        let frames: Vec<FrameModel> = [2, 2, 3, 3, 3, 1, 0]
            .iter()
            .map(|&n| star(&ends[..n]))
            .collect();
        assert_eq!(persistent_leaf_count(&frames, 3), Some(3));
        assert_eq!(persistent_leaf_count(&frames, 4), Some(2));
        assert_eq!(
            persistent_leaf_count(&frames, 7),
            None,
            "the empty frame counts for nothing"
        );
    }

    #[test]
    fn kept_tracks_come_parents_first_and_cycles_last() {
        let parent = [Some(2), None, Some(1), Some(4), Some(3), None];
        let keep = [true, true, true, true, true, false];
        assert_eq!(parents_first(&keep, |k| parent[k]), vec![1, 2, 0, 3, 4]);
    }
}

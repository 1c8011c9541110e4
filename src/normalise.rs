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
//!    dropped (ghost and noise branches). Per track, the cut positions of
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

use crate::model::FrameModel;
use serde::{Deserialize, Serialize};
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

/// Minimum-cost assignment of rows to columns (Hungarian algorithm with
/// potentials, O(n^2 m)); `cost` is `rows x cols` with `rows <= cols`.
/// Returns the column of each row.
pub fn hungarian(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    if n == 0 {
        return Vec::new();
    }
    let m = cost[0].len();
    assert!(n <= m, "hungarian needs rows <= cols");
    let inf = f64::INFINITY;
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0usize; n];
    for j in 1..=m {
        if p[j] != 0 {
            out[p[j] - 1] = j - 1;
        }
    }
    out
}

/// Point at arc-length fraction `u` of a polyline.
pub fn point_at(points: &[[f64; 3]], u: f64) -> [f64; 3] {
    if points.len() == 1 {
        return points[0];
    }
    let seg: Vec<f64> = points
        .windows(2)
        .map(|w| {
            (0..3)
                .map(|a| (w[1][a] - w[0][a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let total: f64 = seg.iter().sum();
    if total <= 0.0 {
        return points[0];
    }
    let mut target = u.clamp(0.0, 1.0) * total;
    for (i, &l) in seg.iter().enumerate() {
        if target <= l || i == seg.len() - 1 {
            let f = if l > 0.0 { (target / l).min(1.0) } else { 0.0 };
            return std::array::from_fn(|a| points[i][a] + f * (points[i + 1][a] - points[i][a]));
        }
        target -= l;
    }
    points[points.len() - 1]
}

/// Point of a track's polyline at model fraction `u`. Leaf tracks are
/// measured from their leaf end, a fixed body point (their start, the root
/// or a branching node, slides along the body from frame to frame): the
/// point lies `(1 - u) * mean_length` before the end. Other tracks use the
/// plain arc-length fraction.
pub fn track_point(points: &[[f64; 3]], u: f64, leaf: bool, mean_length: f64) -> [f64; 3] {
    if !leaf || mean_length <= 0.0 {
        return point_at(points, u);
    }
    let total: f64 = points
        .windows(2)
        .map(|w| {
            (0..3)
                .map(|a| (w[1][a] - w[0][a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    if total <= 0.0 {
        return points[0];
    }
    let from_start = (total - (1.0 - u) * mean_length).clamp(0.0, total);
    point_at(points, from_start / total)
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    v[k]
}

/// Builds the common model of a sequence of frame models.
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
    // ---- 1. Alignment into tracks.
    struct Live {
        desc: Descriptor,
        is_leaf: bool,
    }
    let mut live: Vec<Live> = Vec::new();
    // Per frame: branch -> track.
    let mut raw_assign: Vec<Vec<Option<usize>>> = Vec::with_capacity(frames.len());
    // Per track: how often each parent track (None = root) was seen.
    let mut parent_votes: Vec<std::collections::HashMap<Option<usize>, usize>> = Vec::new();
    for model in frames {
        let nb = model.branches.len();
        let mut track_of: Vec<Option<usize>> = vec![None; nb];
        if nb == 0 {
            raw_assign.push(track_of);
            continue;
        }
        let scale = (model.branches.iter().map(|b| b.length).sum::<f64>() / nb as f64).max(1e-6);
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
        // Parent track of each live track, by majority so far.
        let track_parent: Vec<Option<usize>> = parent_votes
            .iter()
            .map(|v| {
                v.iter()
                    .max_by_key(|(p, n)| (**n, std::cmp::Reverse(p.map_or(0, |x| x + 1))))
                    .and_then(|(p, _)| *p)
            })
            .collect();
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
        // Two rounds: geometry alone, then with the parent term computed
        // from the first round's identities (branch trees can differ
        // between frames, e.g. limbs leaving one branching node or two).
        let k_live = live.len();
        let mut assign: Vec<Option<usize>> = vec![None; nb];
        for round in 0..2 {
            let m = k_live + nb;
            let cost: Vec<Vec<f64>> = (0..nb)
                .map(|b| {
                    (0..m)
                        .map(|j| {
                            if j >= k_live {
                                return params.new_track_cost;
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
                assign[b] = (j < k_live && cost[b][j] <= params.new_track_cost).then_some(j);
            }
        }
        for b in 0..nb {
            let (d, is_leaf) = (descs[b], leaf_branch[b]);
            match assign[b] {
                Some(k) => {
                    live[k].desc = d;
                    live[k].is_leaf = is_leaf;
                    track_of[b] = Some(k);
                }
                None => {
                    track_of[b] = Some(live.len());
                    live.push(Live { desc: d, is_leaf });
                    parent_votes.push(std::collections::HashMap::new());
                }
            }
        }
        // Parents are counted in track order after the whole frame is assigned.
        for b in 0..nb {
            let k = track_of[b].unwrap();
            let p = model.branches[b].parent_branch.and_then(|p| track_of[p]);
            *parent_votes[k].entry(p).or_insert(0) += 1;
        }
        raw_assign.push(track_of);
    }
    // ---- 1b. Rejoin broken identities: a limb that moved too far between
    // two frames starts a new track, so one limb can own several tracks
    // that never appear in the same frame. Two such tracks with the same
    // parent and leaf-ness merge when their descriptors at the frames where
    // one ends and the other begins are alike (same cost as the matching,
    // against twice the new-track threshold); closest pairs first.
    let frames_of = |k: usize, assign: &[Vec<Option<usize>>]| -> Vec<(usize, usize)> {
        assign
            .iter()
            .enumerate()
            .filter_map(|(t, a)| a.iter().position(|x| *x == Some(k)).map(|b| (t, b)))
            .collect()
    };
    loop {
        let nt = live.len();
        let voted: Vec<Option<usize>> = parent_votes
            .iter()
            .map(|v| {
                v.iter()
                    .max_by_key(|(p, n)| (**n, std::cmp::Reverse(p.map_or(0, |x| x + 1))))
                    .and_then(|(p, _)| *p)
            })
            .collect();
        let seen: Vec<Vec<(usize, usize)>> = (0..nt).map(|k| frames_of(k, &raw_assign)).collect();
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..nt {
            for b in a + 1..nt {
                if seen[a].is_empty()
                    || seen[b].is_empty()
                    || voted[a] != voted[b]
                    || live[a].is_leaf != live[b].is_leaf
                {
                    continue;
                }
                let ta: std::collections::HashSet<usize> = seen[a].iter().map(|x| x.0).collect();
                if seen[b].iter().any(|x| ta.contains(&x.0)) {
                    continue;
                }
                // The two observations closest in time.
                let (mut gap, mut pair) = (usize::MAX, ((0, 0), (0, 0)));
                for &x in &seen[a] {
                    for &y in &seen[b] {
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
                let c = paper_cost(&x, &y, 0.5 * (d1.length + d2.length).max(1e-6));
                if c <= 2.0 * params.new_track_cost && best.is_none_or(|bst| c < bst.0) {
                    best = Some((c, a, b));
                }
            }
        }
        let Some((_, a, b)) = best else { break };
        // Merge b into a: frames, votes, children.
        for row in raw_assign.iter_mut() {
            for x in row.iter_mut() {
                if *x == Some(b) {
                    *x = Some(a);
                }
            }
        }
        let votes_b = std::mem::take(&mut parent_votes[b]);
        for (p, n) in votes_b {
            *parent_votes[a].entry(p).or_insert(0) += n;
        }
        for v in parent_votes.iter_mut() {
            if let Some(n) = v.remove(&Some(b)) {
                *v.entry(Some(a)).or_insert(0) += n;
            }
        }
    }
    // ---- 2. Keep supported tracks; each track's parent is its most
    // frequent parent, moved up past dropped tracks.
    let nt = live.len();
    let mut support = vec![0usize; nt];
    for a in &raw_assign {
        for k in a.iter().flatten() {
            support[*k] += 1;
        }
    }
    let need = ((params.min_support * frames.len() as f64).ceil() as usize).max(1);
    let mut keep: Vec<bool> = (0..nt).map(|k| support[k] >= need).collect();
    let voted: Vec<Option<usize>> = parent_votes
        .iter()
        .map(|v| {
            v.iter()
                .max_by_key(|(p, n)| (**n, std::cmp::Reverse(p.map_or(0, |x| x + 1))))
                .and_then(|(p, _)| *p)
        })
        .collect();
    // The persistent topology: no more leaf tracks than the largest leaf
    // count that at least `min_support` of the frames show (at least that
    // many leaves). A branch seen now and then beside the true limbs (a
    // contact loop, a limb seen twice) goes, the least seen in the frames
    // showing that many leaves first (then the least seen at all); a limb
    // hidden against the body in most frames but seen apart in a good share
    // of them stays.
    let solved: Vec<usize> = frames
        .iter()
        .filter(|f| !f.branches.is_empty())
        .map(|f| f.leaf_count())
        .collect();
    let persistent = (1..=solved.iter().copied().max().unwrap_or(0))
        .rev()
        .find(|&c| solved.iter().filter(|&&n| n >= c).count() >= need);
    if let Some(mode) = persistent {
        // Support in the frames that show the persistent topology (at least
        // `mode` leaves): a track seen only while limbs merge into the body
        // (a trunk and head drawn as one limb while both arms hang against
        // it) is no limb of the clean frames, however many frames it has.
        let mut clean_support = vec![0usize; nt];
        for (f, a) in frames.iter().zip(&raw_assign) {
            if !f.branches.is_empty() && f.leaf_count() >= mode {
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
    // Order kept tracks parents first (a parent may have been created later).
    let mut kept: Vec<usize> = Vec::new();
    let mut placed = vec![false; nt];
    let mut progress = true;
    while progress {
        progress = false;
        for k in 0..nt {
            if keep[k] && !placed[k] && kept_parent(k).is_none_or(|p| placed[p]) {
                placed[k] = true;
                kept.push(k);
                progress = true;
            }
        }
    }
    // Tracks in a parent cycle (never placed) hang from the root.
    for k in 0..nt {
        if keep[k] && !placed[k] {
            placed[k] = true;
            kept.push(k);
        }
    }
    let mut remap = vec![usize::MAX; nt];
    for (i, &k) in kept.iter().enumerate() {
        remap[k] = i;
    }
    if kept.is_empty() {
        return Err(NormaliseError::NoBranches);
    }
    let branch_of: Vec<Vec<Option<usize>>> = raw_assign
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
    let reference_frame = reference_frame(frames, &branch_of);
    // ---- 3. Joints per track.
    let mut tracks: Vec<Track> = Vec::with_capacity(kept.len());
    for (ki, &k) in kept.iter().enumerate() {
        let seen: Vec<(usize, usize)> = (0..frames.len())
            .filter_map(|t| branch_of[t][ki].map(|b| (t, b)))
            .collect();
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
        let leaf = live[k].is_leaf;
        let cuts = track_cuts(&seen, frames, leaf, mean_length);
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
                frames[t].branches[b].length
                    / (frames[t].branches[b].points.len().max(2) - 1) as f64
            })
            .sum::<f64>()
            / seen.len() as f64;
        let window = (2.0 * spacing / mean_length.max(1e-9)).clamp(1.0 / 6.0, 0.3);
        let joints = rotating_joints(
            candidates,
            &seen,
            frames,
            params.min_joint_rotation_deg,
            params.bandwidth,
            window,
            leaf,
            mean_length,
        );
        // Profile peaks lag a bend by part of a window; the bend itself
        // is the curve's corner.
        let joints = corner_refined(joints, &seen, frames, leaf, mean_length);
        // Noise turns a curve at random from frame to frame; a joint turns
        // it smoothly. Two joints the refinement brought within a window
        // are one.
        let mut coherent: Vec<f64> = Vec::new();
        for u in joints {
            let inc = bend_incoherence(&seen, frames, u, window, leaf, mean_length);
            if inc.is_some_and(|x| x < MAX_BEND_INCOHERENCE)
                && coherent.last().is_none_or(|&p| u - p > 0.5 * window)
            {
                coherent.push(u);
            }
        }
        let joints = coherent;
        let parent = kept_parent(k).map(|p| remap[p]).filter(|&p| p < ki);
        tracks.push(Track {
            parent,
            is_leaf: live[k].is_leaf,
            mean_length,
            mean_links,
            joints,
            support: support[k],
            root_body: false,
        });
    }
    // ---- Root body: root-level tracks rigid relative to each other.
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
        let lo = percentile(&mut ang, 0.1);
        let hi = percentile(&mut ang, 0.9);
        hi - lo < params.min_joint_rotation_deg
    };
    // Largest group of mutually rigid root tracks (greedy, longest first).
    // A leaf track without internal joints is one link hinged at the root:
    // it must keep its joint, so it never joins the root body.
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
    // A star has a root body with no skeleton branch of its own (a thorax,
    // a round body): limbs swinging in phase only look rigid together, so
    // none joins the root body and each keeps its hip.
    if !is_star(&tracks) && (body.len() >= 2 || roots.len() == 1) {
        for &k in &body {
            tracks[k].root_body = true;
        }
    }
    Ok(CommonModel {
        tracks,
        branch_of,
        reference_frame,
    })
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
            percentile(&mut l, 0.5)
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

/// Peaks of a Gaussian kernel density of `samples` on [0, 1] with the given
/// bandwidth, keeping peaks whose kernel mass (samples within one bandwidth)
/// is at least `min_mass`.
pub fn density_peaks(samples: &[f64], bandwidth: f64, min_mass: f64) -> Vec<f64> {
    if samples.is_empty() {
        return Vec::new();
    }
    const GRID: usize = 400;
    let dens: Vec<f64> = (0..=GRID)
        .map(|i| {
            let x = i as f64 / GRID as f64;
            samples
                .iter()
                .map(|&s| (-0.5 * ((x - s) / bandwidth).powi(2)).exp())
                .sum()
        })
        .collect();
    let mut peaks = Vec::new();
    for i in 1..GRID {
        if dens[i] > dens[i - 1] && dens[i] >= dens[i + 1] {
            let x = i as f64 / GRID as f64;
            let mass = samples
                .iter()
                .filter(|&&s| (s - x).abs() <= bandwidth)
                .count() as f64;
            if mass >= min_mass.max(1.0) && x > 0.02 && x < 0.98 {
                peaks.push(x);
            }
        }
    }
    peaks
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
        out.push((u, percentile(&mut ang, 0.9)));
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
    fn hungarian_finds_the_optimum() {
        let c = vec![
            vec![4.0, 1.0, 3.0],
            vec![2.0, 0.0, 5.0],
            vec![3.0, 2.0, 2.0],
        ];
        let a = hungarian(&c);
        let total: f64 = a.iter().enumerate().map(|(i, &j)| c[i][j]).sum();
        assert_eq!(total, 5.0); // 1 + 2 + 2
                                // Rectangular: 2 rows, 4 columns.
        let c = vec![vec![9.0, 9.0, 1.0, 9.0], vec![9.0, 2.0, 9.0, 9.0]];
        assert_eq!(hungarian(&c), vec![2, 1]);
    }

    #[test]
    fn density_peaks_find_three_clusters() {
        let mut s = Vec::new();
        for k in 0..30 {
            let j = (k % 7) as f64 * 0.004;
            s.extend([0.25 + j, 0.5 - j, 0.75 + j]);
        }
        s.push(0.9); // one outlier
        let p = density_peaks(&s, 0.03, 5.0);
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(
            (p[0] - 0.26).abs() < 0.02 && (p[1] - 0.49).abs() < 0.02 && (p[2] - 0.76).abs() < 0.02,
            "{p:?}"
        );
    }

    #[test]
    fn point_at_walks_arc_length() {
        let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 30.0, 0.0]];
        assert_eq!(point_at(&pts, 0.25), [10.0, 0.0, 0.0]);
        assert_eq!(point_at(&pts, 1.0), [10.0, 30.0, 0.0]);
        assert_eq!(point_at(&pts, 0.5), [10.0, 10.0, 0.0]);
    }
}

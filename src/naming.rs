//! Joint names an animator can use: when a motion's tree is humanoid, its
//! joints get the common humanoid scheme (`Hips, Spine, Neck, Head,
//! LeftShoulder, LeftArm, LeftForeArm, LeftHand, LeftUpLeg, LeftLeg,
//! LeftFoot, LeftToeBase`, and `Right...`), which retargeting tools map by
//! name; any other tree keeps its structural names.
//!
//! **Recognition** (from geometry only; the motion is Y-up): the tree has
//! at least five End Sites; the two whose median height over the sequence
//! (relative to the root) is lowest are the legs, and both lie below the
//! root; of the others, the head is the thickest (when the tracker's
//! capsules are known) and the arms the best-matched pair by length (own
//! joints and End Site), the head favoured when it sits higher; the head
//! lies above the root. Further leaves (a held object, a tail)
//! keep their structural names.
//!
//! **Left and right** come from the facing direction, estimated per frame
//! from anatomy that bends one way: knees flex forward (a knee's offset
//! from its hip–ankle line points ahead; a short first link, a shoulder
//! girdle or a pelvis link, is left out of the line), elbows flex
//! backward, feet point
//! ahead (a leg's last link when it is closer to horizontal than vertical),
//! and people mostly walk forwards (root velocity). With
//! `f` that direction and `up` the Y axis, the body's left is `up × f`:
//! limb `A` of a pair is the left one when `Σ_t (up × f_t)·(c_A − c_B) > 0`,
//! with `c` the centroid of the proximal half of the limb's points (its own
//! joints and End Site, from the trunk out) in frame `t`: hips and
//! shoulders never swap sides, feet and hands do (a cross-step). A weak prior
//! (as strong as a 5 mm knee bend) has the subject face +Z, BVH's
//! convention, when nothing else tells.
//!
//! **Names** along each limb, from the trunk outwards: legs `UpLeg, Leg,
//! Foot, ToeBase`; arms `Shoulder, Arm, ForeArm, Hand` (the `Shoulder`
//! girdle only when the first link is short, under a quarter of the arm);
//! head `Neck, Head` (a single joint is `Head`). Joints shared by several
//! limbs are `Spine, Spine1, ...` above the root towards the head, `Chest`
//! where only the arms meet, `Pelvis` where only the legs meet; the root is
//! `Hips`. Extra joints get a number.

use crate::sequence::motion::Motion;
use nalgebra::Vector3;

/// How joints are named.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Naming {
    /// The humanoid scheme when the tree is recognised as humanoid, else
    /// structural names.
    #[default]
    Humanoid,
    /// `root`, `b<branch>_l<link>` (stable across takes of one model).
    Structural,
}

impl std::str::FromStr for Naming {
    type Err = String;
    /// `humanoid` or `structural`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "humanoid" => Ok(Naming::Humanoid),
            "structural" => Ok(Naming::Structural),
            other => Err(format!("'{other}' is not humanoid or structural")),
        }
    }
}

impl std::fmt::Display for Naming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Naming::Humanoid => "humanoid",
            Naming::Structural => "structural",
        })
    }
}

/// What a humanoid limb is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limb {
    /// Neck and head.
    Head,
    /// The subject's left arm.
    LeftArm,
    /// The subject's right arm.
    RightArm,
    /// The subject's left leg.
    LeftLeg,
    /// The subject's right leg.
    RightLeg,
}

/// The weak prior on the facing direction: +Z, as strong as a knee bent by
/// this many millimetres in one frame.
const FACING_PRIOR_MM: f64 = 5.0;

/// World joint positions and End Sites of one frame.
type Pose = (Vec<[f64; 3]>, Vec<Option<[f64; 3]>>);

fn v3(p: [f64; 3]) -> Vector3<f64> {
    Vector3::from(p)
}

/// The upper median of `v`; 0 when empty.
fn median(mut v: Vec<f64>) -> f64 {
    crate::algo::stats::quantile(&mut v, 0.5).unwrap_or(0.0)
}

/// The humanoid limb of each End Site-carrying joint (`[joint] -> limb`),
/// or `None` when the tree is not humanoid. `thickness[j]`, when known (for
/// a leaf joint `j`, the median radius of the tracker's capsules along its
/// limb, mm), tells the head from the arms by far the most surely: it is
/// about twice as thick.
pub fn humanoid_limbs(motion: &Motion, thickness: Option<&[f64]>) -> Option<Vec<(usize, Limb)>> {
    let nj = motion.joints.len();
    let nt = motion.frame_count();
    if nt == 0 {
        return None;
    }
    let leaves: Vec<usize> = (0..nj)
        .filter(|&j| motion.joints[j].end_site.is_some())
        .collect();
    if leaves.len() < 5 {
        return None;
    }
    let nl = leaves.len();
    // Path from the root to each leaf joint; a limb's own joints are those
    // on no other leaf's path.
    let path = |mut j: usize| {
        let mut p = vec![j];
        while let Some(q) = motion.joints[j].parent {
            p.push(q);
            j = q;
        }
        p.reverse();
        p
    };
    let paths: Vec<Vec<usize>> = leaves.iter().map(|&l| path(l)).collect();
    let own: Vec<Vec<usize>> = paths
        .iter()
        .enumerate()
        .map(|(i, p)| {
            p.iter()
                .copied()
                .filter(|j| {
                    paths
                        .iter()
                        .enumerate()
                        .all(|(k, q)| k == i || !q.contains(j))
                })
                .collect()
        })
        .collect();
    // Frames sampled (at most 400) for the statistics.
    let frames: Vec<usize> = (0..nt).step_by((nt / 400).max(1)).collect();
    let poses: Vec<Pose> = frames.iter().map(|&t| motion.world_positions(t)).collect();
    let height = |i: usize| {
        median(
            poses
                .iter()
                .map(|(pos, ends)| ends[leaves[i]].map_or(0.0, |e| e[1]) - pos[0][1])
                .collect(),
        )
    };
    let heights: Vec<f64> = (0..nl).map(height).collect();
    let mut order: Vec<usize> = (0..nl).collect();
    order.sort_by(|&a, &b| heights[a].total_cmp(&heights[b]));
    let legs = [order[0], order[1]];
    // A limb's own length: its own joints and End Site, median over frames.
    let reach = |i: usize| {
        median(
            poses
                .iter()
                .map(|(pos, ends)| {
                    let mut pts: Vec<Vector3<f64>> = own[i].iter().map(|&j| v3(pos[j])).collect();
                    if let Some(e) = ends[leaves[i]] {
                        pts.push(v3(e));
                    }
                    pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum::<f64>()
                })
                .collect(),
        )
    };
    // Body scale: the median spread of the End Sites' heights.
    let scale = median(
        poses
            .iter()
            .map(|(_, ends)| {
                let ys = ends.iter().flatten().map(|e| e[1]);
                let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), y| {
                    (l.min(y), h.max(y))
                });
                hi - lo
            })
            .collect(),
    )
    .max(1e-9);
    // Head and arms among the upper leaves: the arms are a matched pair
    // (equal lengths), the head sits high; the odd one out of the best
    // pair, favoured when it is the higher, is the head. Further leaves
    // (a held object, a grown piece) keep their structural names.
    let upper: Vec<usize> = order[2..].to_vec();
    let reaches: Vec<f64> = (0..nl)
        .map(|i| if upper.contains(&i) { reach(i) } else { 0.0 })
        .collect();
    let mut best: Option<(f64, usize, [usize; 2])> = None;
    for &h in &upper {
        for &a in &upper {
            for &b in &upper {
                if a >= b || a == h || b == h {
                    continue;
                }
                let asym = (reaches[a] - reaches[b]).abs() / reaches[a].max(reaches[b]).max(1e-9);
                let lift = (heights[h] - 0.5 * (heights[a] + heights[b])) / scale;
                // Extra leaves besides the five: the shortest are the extras.
                let extra: f64 = upper
                    .iter()
                    .filter(|&&x| x != h && x != a && x != b)
                    .map(|&x| reaches[x] / reaches[a].min(reaches[b]).max(1e-9))
                    .sum();
                // The head is about twice as thick as an arm.
                let thick = thickness.map_or(0.0, |r| {
                    let (rh, ra, rb) = (r[leaves[h]], r[leaves[a]], r[leaves[b]]);
                    if rh > 0.0 && ra > 0.0 && rb > 0.0 {
                        (rh / (0.5 * (ra + rb))).ln()
                    } else {
                        0.0
                    }
                });
                let cost = asym - 0.5 * lift + 0.5 * extra - 2.0 * thick;
                if best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, h, [a, b]));
                }
            }
        }
    }
    let (_, head, arms) = best?;
    if !(heights[legs[1]] < 0.0 && heights[head] > 0.0) {
        return None;
    }
    // A limb's points in one frame: its own joints and its End Site.
    let chain = |i: usize, pose: &Pose| -> Vec<Vector3<f64>> {
        let mut c: Vec<Vector3<f64>> = own[i].iter().map(|&j| v3(pose.0[j])).collect();
        if let Some(e) = pose.1[leaves[i]] {
            c.push(v3(e));
        }
        c
    };
    let horizontal = |v: Vector3<f64>| Vector3::new(v.x, 0.0, v.z);
    // Offsets of a chain's inner points from the line through its first
    // point and its last (legs: the last joint, not the toe, when there is one).
    // A short first link (a shoulder girdle from the chest, a pelvis link
    // from the fork of the legs to the hip) is not the limb: it can bend at
    // the shoulder or hip either way, so the line starts past it.
    let bend = |c: &[Vector3<f64>], skip_toe: bool| -> Vector3<f64> {
        let total: f64 = c.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let c = if c.len() >= 3 && (c[1] - c[0]).norm() < 0.25 * total {
            &c[1..]
        } else {
            c
        };
        let end = if skip_toe && c.len() >= 4 {
            c.len() - 2
        } else {
            c.len() - 1
        };
        if end < 2 {
            return Vector3::zeros();
        }
        let (a, b) = (c[0], c[end]);
        let d = (b - a).try_normalize(1e-9).unwrap_or_else(Vector3::y);
        (1..end)
            .map(|k| {
                let p = c[k] - a;
                horizontal(p - d * p.dot(&d))
            })
            .sum()
    };
    let up = Vector3::y();
    let fps = motion.fps.max(1e-9);
    let mut side_legs = 0.0;
    let mut side_arms = 0.0;
    for (s, pose) in poses.iter().enumerate() {
        let t = frames[s];
        let legs_c: Vec<Vec<Vector3<f64>>> = legs.iter().map(|&i| chain(i, pose)).collect();
        let arms_c: Vec<Vec<Vector3<f64>>> = arms.iter().map(|&i| chain(i, pose)).collect();
        // With no anatomical evidence the subject faces +Z, BVH's convention.
        let mut f = Vector3::new(0.0, 0.0, FACING_PRIOR_MM);
        for c in &legs_c {
            f += bend(c, true);
            if c.len() >= 3 {
                // A foot: a last link closer to horizontal than vertical
                // points ahead.
                let foot = c[c.len() - 1] - c[c.len() - 2];
                if horizontal(foot).norm() > foot.y.abs() {
                    f += horizontal(foot);
                }
            }
        }
        for c in &arms_c {
            f -= 0.5 * bend(c, false);
        }
        // Walking direction over +-5 frames, as a displacement over 0.1 s.
        let (a, b) = (t.saturating_sub(5), (t + 5).min(nt - 1));
        if b > a {
            let v = (v3(motion.root_positions[b]) - v3(motion.root_positions[a])) * fps
                / (b - a) as f64;
            f += 0.1 * horizontal(v);
        }
        let left = up.cross(&f);
        // The limb's proximal half: hips and shoulders keep their sides
        // where feet and hands cross over (a dance's cross-step).
        let centroid = |c: &[Vector3<f64>]| {
            let c = &c[..c.len().div_ceil(2)];
            c.iter().sum::<Vector3<f64>>() / c.len().max(1) as f64
        };
        side_legs += left.dot(&(centroid(&legs_c[0]) - centroid(&legs_c[1])));
        side_arms += left.dot(&(centroid(&arms_c[0]) - centroid(&arms_c[1])));
    }
    let pair = |p: [usize; 2], s: f64, l: Limb, r: Limb| {
        if s >= 0.0 {
            [(leaves[p[0]], l), (leaves[p[1]], r)]
        } else {
            [(leaves[p[0]], r), (leaves[p[1]], l)]
        }
    };
    let mut out = vec![(leaves[head], Limb::Head)];
    out.extend(pair(legs, side_legs, Limb::LeftLeg, Limb::RightLeg));
    out.extend(pair(arms, side_arms, Limb::LeftArm, Limb::RightArm));
    Some(out)
}

/// Humanoid names for every joint of `motion`, or `None` when it is not
/// humanoid (see the module documentation and [`humanoid_limbs`]).
pub fn humanoid_names(motion: &Motion, thickness: Option<&[f64]>) -> Option<Vec<String>> {
    let limbs = humanoid_limbs(motion, thickness)?;
    let nj = motion.joints.len();
    let mut limb_of_leaf = vec![None; nj];
    for &(j, l) in &limbs {
        limb_of_leaf[j] = Some(l);
    }
    // Which limbs each joint leads to.
    let mut reaches: Vec<Vec<Limb>> = vec![Vec::new(); nj];
    for &(leaf, l) in &limbs {
        let mut j = leaf;
        loop {
            reaches[j].push(l);
            match motion.joints[j].parent {
                Some(p) => j = p,
                None => break,
            }
        }
    }
    let pos = motion.world_positions(0).0;
    let mut names: Vec<String> = vec![String::new(); nj];
    names[0] = "Hips".into();
    let mut spine = 0usize;
    let mut chest = 0usize;
    let mut pelvis = 0usize;
    let numbered = |base: &str, k: usize| {
        if k == 0 {
            base.to_string()
        } else {
            format!("{base}{k}")
        }
    };
    // Shared joints, in tree order (parents first).
    for j in 1..nj {
        let r = &reaches[j];
        if r.len() < 2 {
            continue;
        }
        names[j] = if r.contains(&Limb::Head) {
            spine += 1;
            numbered("Spine", spine - 1)
        } else if r
            .iter()
            .all(|l| matches!(l, Limb::LeftArm | Limb::RightArm))
        {
            chest += 1;
            numbered("Chest", chest - 1)
        } else if r
            .iter()
            .all(|l| matches!(l, Limb::LeftLeg | Limb::RightLeg))
        {
            pelvis += 1;
            numbered("Pelvis", pelvis - 1)
        } else {
            spine += 1;
            numbered("Spine", spine - 1)
        };
    }
    // Each limb's own joints, from the trunk outwards.
    for &(leaf, limb) in &limbs {
        let mut own = Vec::new();
        let mut j = leaf;
        while reaches[j].len() == 1 {
            own.push(j);
            match motion.joints[j].parent {
                Some(p) => j = p,
                None => break,
            }
        }
        own.retain(|&j| j != 0);
        own.reverse();
        let side = match limb {
            Limb::LeftArm | Limb::LeftLeg => "Left",
            Limb::RightArm | Limb::RightLeg => "Right",
            Limb::Head => "",
        };
        let n = own.len();
        let scheme: Vec<&str> = match limb {
            Limb::Head => match n {
                0 => vec![],
                1 => vec!["Head"],
                _ => {
                    let mut v = vec!["Neck"; n - 1];
                    v.push("Head");
                    v
                }
            },
            Limb::LeftLeg | Limb::RightLeg => vec!["UpLeg", "Leg", "Foot", "ToeBase"],
            Limb::LeftArm | Limb::RightArm => {
                // The girdle is there when the first link is short.
                let first = if n >= 2 {
                    (v3(pos[own[1]]) - v3(pos[own[0]])).norm()
                } else {
                    f64::INFINITY
                };
                let end = motion.world_positions(0).1[leaf]
                    .map(v3)
                    .unwrap_or_else(|| v3(pos[leaf]));
                let total: f64 = (0..n)
                    .map(|k| {
                        let next = if k + 1 < n { v3(pos[own[k + 1]]) } else { end };
                        (next - v3(pos[own[k]])).norm()
                    })
                    .sum();
                if n >= 4 || (n >= 2 && first < 0.25 * total) {
                    vec!["Shoulder", "Arm", "ForeArm", "Hand"]
                } else {
                    vec!["Arm", "ForeArm", "Hand"]
                }
            }
        };
        let mut used: std::collections::HashMap<&str, usize> = Default::default();
        for (k, &j) in own.iter().enumerate() {
            let base = scheme
                .get(k)
                .copied()
                .unwrap_or_else(|| scheme.last().copied().unwrap_or("Joint"));
            let c = used.entry(base).or_insert(0);
            names[j] = if *c == 0 {
                format!("{side}{base}")
            } else {
                format!("{side}{base}{c}")
            };
            *c += 1;
        }
    }
    // Anything left (cannot happen in a tree with these five limbs) keeps
    // its structural name; names stay unique.
    for (n, joint) in names.iter_mut().zip(&motion.joints) {
        if n.is_empty() {
            *n = joint.name.clone();
        }
    }
    let mut seen = std::collections::HashSet::new();
    for n in &mut names {
        let base = n.clone();
        let mut k = 1;
        while !seen.insert(n.clone()) {
            *n = format!("{base}_{k}");
            k += 1;
        }
    }
    Some(names)
}

/// Renames the joints of `motion` by `naming` (`thickness` as in
/// [`humanoid_limbs`]); returns true when the humanoid scheme was applied.
pub fn apply(motion: &mut Motion, naming: Naming, thickness: Option<&[f64]>) -> bool {
    if naming == Naming::Structural {
        return false;
    }
    match humanoid_names(motion, thickness) {
        Some(names) => {
            for (j, n) in motion.joints.iter_mut().zip(names) {
                j.name = n;
            }
            true
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::motion::{FrameQuality, MotionJoint};
    use nalgebra::UnitQuaternion;

    fn joint(name: &str, parent: usize, offset: [f64; 3], end: Option<[f64; 3]>) -> MotionJoint {
        MotionJoint {
            name: name.into(),
            parent: Some(parent),
            offset,
            end_site: end,
            track_link: None,
        }
    }

    /// A standing figure facing +Z (knees bent forward, elbows back, feet
    /// ahead) whose feet have crossed over: the left ankle is on the right
    /// of the body (-X, since the subject's left is `up × +Z = +X`) and
    /// the right ankle on the left, as in a dance's cross-step. Measured
    /// on the whole leg, the left leg's centroid lies on the right.
    fn cross_step() -> Motion {
        let mut joints = vec![MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        }];
        for side in [1.0, -1.0] {
            // Hip at ±100, knee at the middle, ankle at ∓150.
            let hip = joints.len();
            joints.push(joint("hip", 0, [100.0 * side, -50.0, 0.0], None));
            joints.push(joint("knee", hip, [-100.0 * side, -450.0, 40.0], None));
            joints.push(joint(
                "ankle",
                hip + 1,
                [-150.0 * side, -420.0, -40.0],
                Some([0.0, -30.0, 120.0]),
            ));
        }
        joints.push(joint("spine", 0, [0.0, 300.0, 0.0], None));
        for side in [1.0, -1.0] {
            let shoulder = joints.len();
            joints.push(joint("shoulder", 7, [180.0 * side, 0.0, 0.0], None));
            joints.push(joint(
                "elbow",
                shoulder,
                [20.0 * side, -280.0, -40.0],
                Some([0.0, -250.0, 40.0]),
            ));
        }
        joints.push(joint("neck", 7, [0.0, 150.0, 0.0], Some([0.0, 200.0, 0.0])));
        let n = 10;
        Motion {
            rotations: vec![vec![UnitQuaternion::identity(); joints.len()]; n],
            joints,
            fps: 30.0,
            root_positions: vec![[0.0, 1000.0, 0.0]; n],
            quality: vec![FrameQuality::default(); n],
        }
    }

    #[test]
    fn crossed_feet_keep_their_legs_sides() {
        let m = cross_step();
        let limbs = humanoid_limbs(&m, None).expect("a humanoid");
        let of = |j: usize| limbs.iter().find(|(l, _)| *l == j).map(|(_, k)| *k);
        // Joints: 0 root; 1-3 the leg on +X (the subject's left), 4-6 the
        // one on -X; 7 spine; 8-9 the arm on +X, 10-11 on -X; 12 neck.
        assert_eq!(of(3), Some(Limb::LeftLeg));
        assert_eq!(of(6), Some(Limb::RightLeg));
        assert_eq!(of(9), Some(Limb::LeftArm));
        assert_eq!(of(11), Some(Limb::RightArm));
        assert_eq!(of(12), Some(Limb::Head));
    }

    /// A figure facing +Z whose arms hang straight, without elbows, from
    /// girdle joints at the chest, which lies behind the shoulders (as a
    /// tracked model of arms held against the torso has them): the bend at
    /// the shoulder points forward, the way a knee does, but it is no
    /// elbow. Left out of the line, the knees (bent forward by 20 mm) tell
    /// the facing, and the sides do not swap.
    #[test]
    fn a_shoulder_girdle_is_not_read_as_an_elbow() {
        let mut joints = vec![MotionJoint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            end_site: None,
            track_link: None,
        }];
        for side in [1.0, -1.0] {
            let hip = joints.len();
            joints.push(joint("hip", 0, [100.0 * side, -50.0, 0.0], None));
            joints.push(joint(
                "knee",
                hip,
                [0.0, -450.0, 20.0],
                Some([0.0, -420.0, -20.0]),
            ));
        }
        joints.push(joint("chest", 0, [0.0, 300.0, -60.0], None));
        for side in [1.0, -1.0] {
            let girdle = joints.len();
            joints.push(joint("girdle", 5, [0.0; 3], None));
            joints.push(joint(
                "shoulder",
                girdle,
                [150.0 * side, 0.0, 60.0],
                Some([0.0, -550.0, 0.0]),
            ));
        }
        joints.push(joint(
            "neck",
            5,
            [0.0, 150.0, 60.0],
            Some([0.0, 200.0, 0.0]),
        ));
        let n = 10;
        let m = Motion {
            rotations: vec![vec![UnitQuaternion::identity(); joints.len()]; n],
            joints,
            fps: 30.0,
            root_positions: vec![[0.0, 1000.0, 0.0]; n],
            quality: vec![FrameQuality::default(); n],
        };
        let limbs = humanoid_limbs(&m, None).expect("a humanoid");
        let of = |j: usize| limbs.iter().find(|(l, _)| *l == j).map(|(_, k)| *k);
        // Joints: 0 root; 1-2 the leg on +X (the subject's left), 3-4 on
        // -X; 5 chest; 6-7 the arm on +X, 8-9 on -X; 10 neck.
        assert_eq!(of(2), Some(Limb::LeftLeg));
        assert_eq!(of(4), Some(Limb::RightLeg));
        assert_eq!(of(7), Some(Limb::LeftArm));
        assert_eq!(of(9), Some(Limb::RightArm));
        assert_eq!(of(10), Some(Limb::Head));
    }
}

//! A synthetic human driven by real captured motion (BVH).
//!
//! The BVH skeleton is reduced to its major bones: fingers, thumbs, eyes and
//! everything below a toe joint are ignored, and zero-length joints (CMU's
//! `LHipJoint`, `LeftShoulder`, ...) are merged into their parents. What
//! remains must be a tree with five terminal points; in the rest pose the
//! highest is the head, the two lowest the feet, the other two the hands.
//! Each bone becomes a capsule whose radius is a fixed fraction of the
//! subject's height, chosen by its place in its limb chain (counted from the
//! terminal end, so the three naming styles of `shared/data/motions` need no
//! name tables): forearm, upper arm, girdle; foot, shin, thigh, pelvis;
//! head, neck; torso for the trunk.
//!
//! Units: the rest-pose height (head end to lowest foot point) picks the
//! length unit from mm, cm, m, inch and CMU's unit (1/0.45 inch = 56.44 mm)
//! as the one that makes the subject closest to 1.6 m tall, unless given.
//!
//! Ground-truth joint positions are the BVH's own forward kinematics scaled
//! to mm.

use super::{Body, Shape, Subject, SynthError, TruthJoint};
use crate::bvh::Bvh;
use nalgebra::{Isometry3, Translation3, Vector3};

/// Length unit of a BVH file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BvhUnits {
    /// Choose from the rest-pose height.
    Auto,
    /// Millimetres per file unit.
    MmPerUnit(f64),
}

impl BvhUnits {
    /// Parses `auto`, `mm`, `cm`, `m`, `inch` or `cmu`.
    pub fn parse(s: &str) -> Result<Self, String> {
        Ok(match s {
            "auto" => BvhUnits::Auto,
            "mm" => BvhUnits::MmPerUnit(1.0),
            "cm" => BvhUnits::MmPerUnit(10.0),
            "m" => BvhUnits::MmPerUnit(1000.0),
            "inch" => BvhUnits::MmPerUnit(25.4),
            "cmu" => BvhUnits::MmPerUnit(CMU_UNIT_MM),
            _ => {
                return Err(format!(
                    "unknown BVH unit '{s}'; use auto, mm, cm, m, inch or cmu"
                ))
            }
        })
    }
}

/// CMU's length unit: (1 / 0.45) inch.
pub const CMU_UNIT_MM: f64 = 25.4 / 0.45;

const CANDIDATE_UNITS: [f64; 5] = [1.0, 10.0, 1000.0, 25.4, CMU_UNIT_MM];

fn is_ignored(name: &str) -> bool {
    let n = name.to_ascii_lowercase();
    [
        "thumb", "index", "mid", "ring", "pinky", "finger", "eye", "nub",
    ]
    .iter()
    .any(|k| n.contains(k))
}

/// How a BVH file was mapped onto a synthetic human.
#[derive(Debug, Clone)]
pub struct BvhMapping {
    /// Millimetres per file unit used.
    pub mm_per_unit: f64,
    /// Rest-pose height (mm).
    pub height_mm: f64,
    /// BVH joint index behind each ground-truth joint (`None` for an End Site
    /// or a synthesised head end, which hang off the listed frame).
    pub bvh_joint: Vec<Option<usize>>,
}

/// Builds a capsule human driven by `bvh`. BVH is Y-up; a file whose rest
/// pose stands along +Z instead (a Z-up export) is turned to Y-up first
/// ([`Bvh::z_up_to_y_up`]), so the subject and its truth are Y-up.
pub fn subject_from_bvh(
    bvh: &Bvh,
    name: &str,
    units: BvhUnits,
) -> Result<(Subject, BvhMapping), SynthError> {
    subject_from_oriented_bvh(bvh, name, units, true)
}

fn subject_from_oriented_bvh(
    bvh: &Bvh,
    name: &str,
    units: BvhUnits,
    may_turn: bool,
) -> Result<(Subject, BvhMapping), SynthError> {
    let nb = bvh.joints.len();
    let err = |m: String| SynthError::BvhMapping(format!("{name}: {m}"));
    // 1. Drop fingers, eyes and what hangs below toes.
    let mut dropped = vec![false; nb];
    for (j, joint) in bvh.joints.iter().enumerate() {
        let parent_drops = joint
            .parent
            .is_some_and(|p| dropped[p] || bvh.joints[p].name.to_ascii_lowercase().contains("toe"));
        dropped[j] = parent_drops || is_ignored(&joint.name);
    }
    if dropped[0] {
        return Err(err("the root joint itself would be ignored".into()));
    }
    // 2. Merge zero-length joints into their parents.
    let mut rep = vec![usize::MAX; nb]; // truth index representing each kept BVH joint
    let mut joints: Vec<TruthJoint> = Vec::new();
    let mut bvh_joint: Vec<Option<usize>> = Vec::new();
    let mut incoming: Vec<Option<(usize, [f64; 3])>> = Vec::new(); // (frame, offset) of the bone into a truth joint
    for (j, joint) in bvh.joints.iter().enumerate() {
        if dropped[j] {
            continue;
        }
        match joint.parent {
            None => {
                rep[j] = joints.len();
                joints.push(TruthJoint {
                    name: joint.name.clone(),
                    parent: None,
                    frame: j,
                    local: [0.0; 3],
                });
                bvh_joint.push(Some(j));
                incoming.push(None);
            }
            Some(p) => {
                let len = Vector3::from(joint.offset).norm();
                if len < 1e-9 {
                    rep[j] = rep[p];
                } else {
                    rep[j] = joints.len();
                    joints.push(TruthJoint {
                        name: joint.name.clone(),
                        parent: Some(rep[p]),
                        frame: j,
                        local: [0.0; 3],
                    });
                    bvh_joint.push(Some(j));
                    incoming.push(Some((p, joint.offset)));
                }
            }
        }
    }
    // 3. End Sites of terminal joints (not of toes: toes are ignored beyond the joint).
    let mut has_child = vec![false; joints.len()];
    for j in &joints {
        if let Some(p) = j.parent {
            has_child[p] = true;
        }
    }
    let terminal_count = has_child.iter().filter(|&&c| !c).count();
    for t in 0..has_child.len() {
        if has_child[t] {
            continue;
        }
        let b = joints[t].frame;
        // An End Site may sit on a merged zero-length child of this joint.
        let site = (0..nb)
            .filter(|&k| !dropped[k] && rep[k] == t)
            .find_map(|k| bvh.joints[k].end_site.map(|e| (k, e)));
        if bvh.joints[b].name.to_ascii_lowercase().contains("toe") {
            continue;
        }
        if let Some((k, e)) = site.filter(|(_, e)| Vector3::from(*e).norm() > 1e-9) {
            joints.push(TruthJoint {
                name: format!("{}_end", joints[t].name),
                parent: Some(t),
                frame: k,
                local: e,
            });
            bvh_joint.push(None);
            incoming.push(Some((k, e)));
        }
    }
    if terminal_count != 5 {
        return Err(err(format!(
            "expected 5 limb ends (head, hands, feet) after ignoring fingers, toes and eyes, found {terminal_count}"
        )));
    }
    // 4. Rest pose, terminals, height and units.
    let rest_bvh = bvh.rest_positions();
    let rest: Vec<Vector3<f64>> = joints
        .iter()
        .map(|j| Vector3::from(rest_bvh[j.frame]) + Vector3::from(j.local))
        .collect();
    let mut children = vec![Vec::new(); joints.len()];
    for (i, j) in joints.iter().enumerate() {
        if let Some(p) = j.parent {
            children[p].push(i);
        }
    }
    let mut terminals: Vec<usize> = (0..joints.len())
        .filter(|&i| children[i].is_empty())
        .collect();
    terminals.sort_by(|&a, &b| rest[b].y.total_cmp(&rest[a].y));
    let head = terminals[0];
    let feet = [terminals[3], terminals[4]];
    // BVH is Y-up: a rest pose standing along another axis would pick a
    // hand for the head and scale the body by its depth. One standing along
    // +Z (a Z-up export) is turned; any other is refused.
    let up = rest[head] - 0.5 * (rest[feet[0]] + rest[feet[1]]);
    if up.y.is_nan() || up.y <= 0.7 * up.norm() {
        let mut by_z = terminals.clone();
        by_z.sort_by(|&a, &b| rest[b].z.total_cmp(&rest[a].z));
        let up_z = rest[by_z[0]] - 0.5 * (rest[by_z[3]] + rest[by_z[4]]);
        if may_turn && up_z.z > 0.7 * up_z.norm() {
            return subject_from_oriented_bvh(&bvh.z_up_to_y_up(), name, units, false);
        }
        return Err(err(format!(
            "the rest pose stands neither along +Y nor along +Z (its highest limb end minus its two lowest is ({:.1}, {:.1}, {:.1}) file units); BVH is Y-up",
            up.x, up.y, up.z
        )));
    }
    let mut height = rest[head].y - rest[feet[0]].y.min(rest[feet[1]].y);
    let head_has_end = joints[head].parent.is_some() && bvh_joint[head].is_none();
    if !head_has_end {
        // Synthesise the top of the head along the bone into the head joint.
        let (_, off) = incoming[head].ok_or_else(|| err("the head is the root".into()))?;
        let dir = Vector3::from(off).normalize();
        let extra = 0.11 * height;
        joints.push(TruthJoint {
            name: format!("{}_end", joints[head].name),
            parent: Some(head),
            frame: joints[head].frame,
            local: (dir * extra).into(),
        });
        bvh_joint.push(None);
        incoming.push(Some((joints[head].frame, (dir * extra).into())));
        height += extra * dir.y;
    }
    if !(height.is_finite() && height > 0.0) {
        return Err(err(format!(
            "rest pose has no height ({height}); is the file Y-up?"
        )));
    }
    let mm = match units {
        BvhUnits::MmPerUnit(f) => f,
        BvhUnits::Auto => *CANDIDATE_UNITS
            .iter()
            .min_by(|a, b| {
                let ea = (height * *a / 1600.0).ln().abs();
                let eb = (height * *b / 1600.0).ln().abs();
                ea.total_cmp(&eb)
            })
            .unwrap(),
    };
    let h = height * mm;
    // 5. Capsules by place in the limb chain.
    let n = joints.len();
    let mut children = vec![Vec::new(); n];
    for (i, j) in joints.iter().enumerate() {
        if let Some(p) = j.parent {
            children[p].push(i);
        }
    }
    let mut radius = vec![0.075 * h; n]; // radius of the bone into joint i
    for t in (0..n).filter(|&i| children[i].is_empty()) {
        // Chain from the terminal up to (not including) the first branching joint.
        let mut chain = vec![t];
        let mut c = t;
        while let Some(p) = joints[c].parent {
            if children[p].len() > 1 || joints[p].parent.is_none() {
                break;
            }
            chain.push(p);
            c = p;
        }
        let is_head = chain.contains(&head);
        let is_foot = chain.contains(&feet[0]) || chain.contains(&feet[1]);
        let fractions: &[f64] = if is_head {
            &[0.052, 0.03, 0.045]
        } else if is_foot {
            &[0.024, 0.03, 0.042, 0.05]
        } else {
            &[0.02, 0.025, 0.035]
        };
        for (k, &j) in chain.iter().enumerate() {
            radius[j] = fractions[k.min(fractions.len() - 1)] * h;
        }
    }
    let bodies: Vec<Body> = (0..n)
        .filter_map(|i| {
            let (frame, off) = incoming[i]?;
            Some(Body {
                frame,
                a: [0.0; 3],
                b: off.map(|v| v * mm),
                radius: radius[i],
                shape: Shape::Capsule,
                joints: vec![joints[i].parent?, i],
            })
        })
        .collect();
    for j in &mut joints {
        j.local = j.local.map(|v| v * mm);
    }
    let poses = (0..bvh.frame_count)
        .map(|f| {
            bvh.world_transforms(f)
                .into_iter()
                .map(|x| {
                    Isometry3::from_parts(Translation3::from(x.translation.vector * mm), x.rotation)
                })
                .collect()
        })
        .collect();
    let rest = rest_bvh
        .iter()
        .map(|p| {
            Isometry3::from_parts(
                Translation3::from(Vector3::from(*p) * mm),
                Default::default(),
            )
        })
        .collect();
    let subject = Subject {
        name: name.into(),
        fps: 1.0 / bvh.frame_time,
        joints,
        bodies,
        poses,
        rest,
    };
    Ok((
        subject,
        BvhMapping {
            mm_per_unit: mm,
            height_mm: h,
            bvh_joint,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A small humanoid: hips, a spine to the head, two arms from the
    /// spine, two legs with the feet forward (cm, Y-up); `map` turns every
    /// offset.
    fn humanoid(map: impl Fn([f64; 3]) -> [f64; 3]) -> Bvh {
        let o = |v: [f64; 3]| {
            let m = map(v);
            format!("OFFSET {} {} {}", m[0], m[1], m[2])
        };
        let limb = |name: &str, root: [f64; 3], a: [f64; 3], b: [f64; 3]| {
            format!(
                "JOINT {name}1 {{ {} CHANNELS 3 Zrotation Xrotation Yrotation JOINT {name}2 {{ {} CHANNELS 3 Zrotation Xrotation Yrotation End Site {{ {} }} }} }}",
                o(root), o(a), o(b)
            )
        };
        let text = format!(
            "HIERARCHY ROOT hips {{ OFFSET 0 0 0 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation \
             JOINT spine {{ {} CHANNELS 3 Zrotation Xrotation Yrotation \
             JOINT neck {{ {} CHANNELS 3 Zrotation Xrotation Yrotation End Site {{ {} }} }} {} {} }} {} {} }} \
             MOTION Frames: 1 Frame Time: 0.04 {}",
            o([0.0, 25.0, 0.0]),
            o([0.0, 30.0, 0.0]),
            o([0.0, 20.0, 0.0]),
            limb("larm", [18.0, 25.0, 0.0], [28.0, 0.0, 0.0], [25.0, 0.0, 0.0]),
            limb("rarm", [-18.0, 25.0, 0.0], [-28.0, 0.0, 0.0], [-25.0, 0.0, 0.0]),
            limb("lleg", [9.0, -5.0, 0.0], [0.0, -42.0, 0.0], [0.0, -40.0, 12.0]),
            limb("rleg", [-9.0, -5.0, 0.0], [0.0, -42.0, 0.0], [0.0, -40.0, 12.0]),
            ["0"; 6 + 3 * 10].join(" ")
        );
        Bvh::parse(Path::new("humanoid.bvh"), &text).unwrap()
    }

    #[test]
    fn a_z_up_file_builds_its_y_up_twin() {
        let y_up = humanoid(|v| v);
        let (subject, mapping) = subject_from_bvh(&y_up, "y_up", BvhUnits::Auto).unwrap();
        assert_eq!(mapping.mm_per_unit, 10.0);
        // The same body turned a quarter about X: up is +Z.
        let z_up = humanoid(|[x, y, z]| [x, -z, y]);
        let (turned, m2) = subject_from_bvh(&z_up, "z_up", BvhUnits::Auto).unwrap();
        assert_eq!(m2.mm_per_unit, 10.0);
        let (a, b) = (subject.joint_positions(0), turned.joint_positions(0));
        assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(&b) {
            assert!(
                (Vector3::from(*p) - Vector3::from(*q)).norm() < 1e-9,
                "{p:?} vs {q:?}"
            );
        }
    }

    /// The turn is the world's: every joint of the turned file, in every
    /// frame of a motion on all channels, is where the original's is, turned
    /// (`C (x, y, z) = (x, z, -y)`).
    #[test]
    fn turning_a_z_up_file_turns_its_forward_kinematics() {
        let mut b = humanoid(|v| v);
        let n = b.motion.len();
        b.motion = (0..n).map(|i| ((i * 37 % 11) as f64 - 5.0) * 7.0).collect();
        let turned = b.z_up_to_y_up();
        let (p, q) = (b.world_positions(0), turned.world_positions(0));
        for (p, q) in p.iter().zip(&q) {
            let want = Vector3::new(p[0], p[2], -p[1]);
            assert!(
                (want - Vector3::from(*q)).norm() < 1e-9,
                "{want:?} vs {q:?}"
            );
        }
    }
}

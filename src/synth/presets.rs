//! Preset subjects with designed kinematics and joint-angle trajectories.
//!
//! | preset | topology | terminal joints |
//! |---|---|---|
//! | `human_waving` | torso, head, two 2-link arms, two 2-link legs; right arm waves | 5 |
//! | `human_jumping_jacks` | same human doing jumping jacks | 5 |
//! | `hexapod_walker` | round body, six 2-link legs, tripod gait | 6 |
//! | `chain5` | a chain of 5 links, base at one end, snake-like bending | 2 |
//! | `tripod_tail` | a body with three 2-link legs and a 3-link tail | 4 |
//! | `human_arms_down` | the human; raised arms lowered against the torso | 5 |
//! | `human_holding_stick` | the waving human holding a stick in its right hand | 5 |
//!
//! Each joint's local frame is world-aligned in the rest pose (all rotations
//! identity; the human stands in a T-pose, arms along +-X, facing +Z); a
//! joint's rotation turns every body below it. Bones are
//! capsules from a joint to each child.

use super::{Body, Shape, Subject, SynthError, TruthJoint};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// Names of the presets, for `--help` and errors.
pub const PRESET_NAMES: &[&str] = &[
    "human_waving",
    "human_jumping_jacks",
    "hexapod_walker",
    "chain5",
    "tripod_tail",
];

/// Presets with self-contact: limbs that touch the body for part of the
/// sequence (no model-free per-frame skeleton gets their topology right
/// in those frames). `human_arms_down` lowers its raised arms until they
/// hang against the torso, hands by the thighs, for the second half.
/// `human_holding_stick` waves holding a 45 cm stick (20 mm radius) in its
/// right hand, across the hand, pointing forward: the stick is a limb of
/// its own (terminal `stick_tip`). `human_hands_on_hips` lowers its raised
/// arms to rest the hands on the hips, elbows out (akimbo), for the second
/// half. `human_arms_folded` brings its raised arms down and folds them
/// across the chest for the second half: upper arms against the torso's
/// sides and front, forearms crossed in front of it (the right one above),
/// each hand short of the other arm's elbow.
pub const CONTACT_PRESET_NAMES: &[&str] = &[
    "human_arms_down",
    "human_holding_stick",
    "human_hands_on_hips",
    "human_arms_folded",
];

/// Default number of frames of a preset (one or two full motion cycles).
pub const DEFAULT_FRAMES: usize = 60;

/// Frame rate of the presets.
pub const PRESET_FPS: f64 = 30.0;

/// Builds the preset `name` with `frames` time frames.
pub fn preset(name: &str, frames: usize) -> Result<Subject, SynthError> {
    if frames == 0 {
        return Err(SynthError::BadParameter(
            "a preset needs at least one frame".into(),
        ));
    }
    match name {
        "human_waving" => Ok(human(Motion::Waving, frames)),
        "human_jumping_jacks" => Ok(human(Motion::JumpingJacks, frames)),
        "human_arms_down" => Ok(human(Motion::ArmsDown, frames)),
        "human_hands_on_hips" => Ok(human(Motion::HandsOnHips, frames)),
        "human_arms_folded" => Ok(human(Motion::ArmsFolded, frames)),
        "human_holding_stick" => Ok(human(Motion::HoldingStick, frames)),
        "hexapod_walker" => Ok(hexapod(frames)),
        "chain5" => Ok(chain(frames)),
        "tripod_tail" => Ok(tripod_tail(frames)),
        _ => Err(SynthError::UnknownPreset(
            name.into(),
            [PRESET_NAMES, CONTACT_PRESET_NAMES].concat().join(", "),
        )),
    }
}

/// A joint tree with rest offsets, bones and per-frame local rotations.
struct Rig {
    names: Vec<String>,
    parents: Vec<Option<usize>>,
    offsets: Vec<Vector3<f64>>,
    bodies: Vec<Body>,
}

impl Rig {
    fn new(root: &str) -> Self {
        Rig {
            names: vec![root.into()],
            parents: vec![None],
            offsets: vec![Vector3::zeros()],
            bodies: Vec::new(),
        }
    }

    /// Adds joint `name` at `offset` (mm, parent frame) and a capsule bone of
    /// `radius` from the parent to it.
    fn bone(&mut self, name: &str, parent: usize, offset: [f64; 3], radius: f64) -> usize {
        let j = self.names.len();
        self.names.push(name.into());
        self.parents.push(Some(parent));
        self.offsets.push(Vector3::from(offset));
        self.bodies.push(Body {
            frame: parent,
            a: [0.0; 3],
            b: offset,
            radius,
            shape: Shape::Capsule,
            joints: vec![parent, j],
        });
        j
    }

    fn blob(&mut self, joint: usize, a: [f64; 3], b: [f64; 3], radius: f64) {
        self.bodies.push(Body {
            frame: joint,
            a,
            b,
            radius,
            shape: Shape::Capsule,
            joints: vec![joint],
        });
    }

    /// Forward kinematics for every frame: `pose(t)` gives the root
    /// translation and the local rotation of every joint.
    fn animate(
        self,
        name: &str,
        frames: usize,
        pose: impl Fn(f64) -> (Vector3<f64>, Vec<UnitQuaternion<f64>>),
    ) -> Subject {
        let n = self.names.len();
        let mut rest: Vec<Isometry3<f64>> = Vec::with_capacity(n);
        for j in 0..n {
            let x = match self.parents[j] {
                None => Isometry3::identity(),
                Some(p) => rest[p] * Translation3::from(self.offsets[j]),
            };
            rest.push(x);
        }
        let poses = (0..frames)
            .map(|f| {
                let (root, rot) = pose(f as f64 / PRESET_FPS);
                assert_eq!(rot.len(), n);
                let mut world: Vec<Isometry3<f64>> = Vec::with_capacity(n);
                for (j, r) in rot.iter().enumerate() {
                    let x = match self.parents[j] {
                        None => Isometry3::from_parts(Translation3::from(root), *r),
                        Some(p) => {
                            world[p]
                                * Isometry3::from_parts(Translation3::from(self.offsets[j]), *r)
                        }
                    };
                    world.push(x);
                }
                world
            })
            .collect();
        let joints = (0..n)
            .map(|j| TruthJoint {
                name: self.names[j].clone(),
                parent: self.parents[j],
                frame: j,
                local: [0.0; 3],
            })
            .collect();
        Subject {
            name: name.into(),
            fps: PRESET_FPS,
            joints,
            bodies: self.bodies,
            poses,
            rest,
        }
    }
}

fn rot(axis: Vector3<f64>, deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
}

fn rz(deg: f64) -> UnitQuaternion<f64> {
    rot(Vector3::z(), deg)
}
fn rx(deg: f64) -> UnitQuaternion<f64> {
    rot(Vector3::x(), deg)
}
fn ry(deg: f64) -> UnitQuaternion<f64> {
    rot(Vector3::y(), deg)
}

enum Motion {
    Waving,
    JumpingJacks,
    ArmsDown,
    HoldingStick,
    HandsOnHips,
    ArmsFolded,
}

/// Joint indices of the preset human, in tree order.
pub mod human_joints {
    /// Pelvis (root).
    pub const PELVIS: usize = 0;
    /// Base of the neck.
    pub const NECK: usize = 1;
    /// Top of the head (terminal).
    pub const HEAD_TOP: usize = 2;
}

fn human(motion: Motion, frames: usize) -> Subject {
    // A 1.75 m subject, pelvis 950 mm above the floor, facing +Z.
    let mut r = Rig::new("pelvis");
    let neck = r.bone("neck", 0, [0.0, 480.0, 0.0], 125.0);
    let _head = r.bone("head_top", neck, [0.0, 240.0, 0.0], 85.0);
    let arm = |r: &mut Rig, side: f64, tag: &str| {
        let sh = r.bone(
            &format!("{tag}_shoulder"),
            neck,
            [side * 185.0, -40.0, 0.0],
            50.0,
        );
        let el = r.bone(&format!("{tag}_elbow"), sh, [side * 290.0, 0.0, 0.0], 42.0);
        r.bone(&format!("{tag}_hand"), el, [side * 280.0, 0.0, 0.0], 36.0);
        (sh, el)
    };
    let (lsh, lel) = arm(&mut r, 1.0, "l");
    let (rsh, rel) = arm(&mut r, -1.0, "r");
    if matches!(motion, Motion::HoldingStick) {
        // The stick rides on the right hand (the joint after r_elbow).
        let hand = rel + 1;
        r.bone("stick_tip", hand, [0.0, 0.0, 450.0], 20.0);
    }
    let leg = |r: &mut Rig, side: f64, tag: &str| {
        let hip = r.bone(&format!("{tag}_hip"), 0, [side * 100.0, -60.0, 0.0], 80.0);
        let knee = r.bone(&format!("{tag}_knee"), hip, [0.0, -440.0, 0.0], 62.0);
        r.bone(&format!("{tag}_foot"), knee, [0.0, -420.0, 0.0], 46.0);
        (hip, knee)
    };
    let (lhip, lknee) = leg(&mut r, 1.0, "l");
    let (rhip, rknee) = leg(&mut r, -1.0, "r");
    let n = r.names.len();
    match motion {
        Motion::Waving | Motion::HoldingStick => {
            let name = if matches!(motion, Motion::Waving) {
                "human_waving"
            } else {
                "human_holding_stick"
            };
            r.animate(name, frames, move |t| {
                let w = 2.0 * PI * 1.2 * t; // 1.2 Hz wave
                let mut q = vec![UnitQuaternion::identity(); n];
                q[0] = ry(15.0 * (0.5 * w).sin()) * rz(3.0 * (0.5 * w).sin());
                q[neck] = rx(5.0 * (0.5 * w).cos());
                q[lsh] = rz(38.0 + 6.0 * (0.5 * w).sin() - 90.0) * rx(-10.0);
                q[lel] = ry(-25.0); // the forearm forward, as elbows bend
                q[rsh] = rz(-125.0 + 90.0);
                q[rel] = rz(-35.0 * w.sin() - 15.0) * ry(20.0);
                q[lhip] = rz(9.0);
                q[rhip] = rz(-9.0);
                q[lknee] = rx(8.0);
                q[rknee] = rx(8.0 + 6.0 * (0.5 * w).sin().max(0.0));
                (Vector3::new(0.0, 950.0, 0.0), q)
            })
        }
        Motion::ArmsDown => {
            let total = frames.max(2) as f64 / PRESET_FPS;
            r.animate("human_arms_down", frames, move |t| {
                // Arms raised 70 degrees from the body, lowered over the
                // second quarter to hang 3 degrees inward (against the
                // torso) for the second half; stepping in place throughout.
                let u = ((t / total - 0.25) / 0.25).clamp(0.0, 1.0);
                let ease = 0.5 - 0.5 * (PI * u).cos();
                let arm = 70.0 - 73.0 * ease;
                let w = 2.0 * PI * 1.0 * t;
                let mut q = vec![UnitQuaternion::identity(); n];
                q[lsh] = rz(arm - 90.0);
                q[rsh] = rz(90.0 - arm);
                q[lel] = ry(-12.0);
                q[rel] = ry(12.0);
                q[lhip] = rx(-25.0 * w.sin().max(0.0));
                q[rhip] = rx(-25.0 * (-w.sin()).max(0.0));
                q[lknee] = rx(40.0 * w.sin().max(0.0));
                q[rknee] = rx(40.0 * (-w.sin()).max(0.0));
                (Vector3::new(0.0, 950.0, 0.0), q)
            })
        }
        Motion::HandsOnHips => {
            let total = frames.max(2) as f64 / PRESET_FPS;
            r.animate("human_hands_on_hips", frames, move |t| {
                // Arms raised 70 degrees from the body, brought down over
                // the second quarter to rest the hands on the hips for the
                // second half: upper arms 35 degrees out, elbows bent 75
                // degrees in the frontal plane (hands at x = +-170 mm,
                // 940 mm high, against the pelvis); stepping in place.
                let u = ((t / total - 0.25) / 0.25).clamp(0.0, 1.0);
                let ease = 0.5 - 0.5 * (PI * u).cos();
                let arm = 70.0 - 35.0 * ease;
                let elbow = 75.3 * ease;
                let w = 2.0 * PI * 1.0 * t;
                let mut q = vec![UnitQuaternion::identity(); n];
                q[lsh] = rz(arm - 90.0);
                q[rsh] = rz(90.0 - arm);
                q[lel] = rz(-elbow) * ry(-12.0 * (1.0 - ease));
                q[rel] = rz(elbow) * ry(12.0 * (1.0 - ease));
                q[lhip] = rx(-25.0 * w.sin().max(0.0));
                q[rhip] = rx(-25.0 * (-w.sin()).max(0.0));
                q[lknee] = rx(40.0 * w.sin().max(0.0));
                q[rknee] = rx(40.0 * (-w.sin()).max(0.0));
                (Vector3::new(0.0, 950.0, 0.0), q)
            })
        }
        Motion::ArmsFolded => {
            let total = frames.max(2) as f64 / PRESET_FPS;
            // Folded: each upper arm hangs 36 degrees forward of the
            // vertical (its elbow in front of the chest, 170 mm forward of
            // the shoulders' line), the left forearm points straight across
            // to the right, the right one across to the left rising 15
            // degrees (so it lies on the left one where they cross).
            // Forearm rotations are relative to the upper arm: the one
            // that carries the rest direction (along x) onto the world
            // direction wanted.
            let fold = |side: f64, forward: f64, rise: f64| {
                let upper = rx(-forward) * rz(-side * 90.0);
                let rest = Vector3::new(side, 0.0, 0.0);
                let across = Vector3::new(
                    -side * rise.to_radians().cos(),
                    rise.to_radians().sin(),
                    0.0,
                );
                let fore = UnitQuaternion::rotation_between(&rest, &(upper.inverse() * across))
                    .unwrap_or_else(UnitQuaternion::identity);
                (upper, fore)
            };
            let (l_up, l_fore) = fold(1.0, 36.0, 0.0);
            let (r_up, r_fore) = fold(-1.0, 36.0, 15.0);
            r.animate("human_arms_folded", frames, move |t| {
                // Arms raised 70 degrees from the body (as the other
                // contact presets), folded over the second quarter, held
                // folded for the second half; stepping in place.
                let u = ((t / total - 0.25) / 0.25).clamp(0.0, 1.0);
                let ease = 0.5 - 0.5 * (PI * u).cos();
                let w = 2.0 * PI * 1.0 * t;
                let mut q = vec![UnitQuaternion::identity(); n];
                q[lsh] = rz(-20.0).slerp(&l_up, ease);
                q[rsh] = rz(20.0).slerp(&r_up, ease);
                q[lel] = ry(-12.0).slerp(&l_fore, ease);
                q[rel] = ry(12.0).slerp(&r_fore, ease);
                q[lhip] = rx(-25.0 * w.sin().max(0.0));
                q[rhip] = rx(-25.0 * (-w.sin()).max(0.0));
                q[lknee] = rx(40.0 * w.sin().max(0.0));
                q[rknee] = rx(40.0 * (-w.sin()).max(0.0));
                (Vector3::new(0.0, 950.0, 0.0), q)
            })
        }
        Motion::JumpingJacks => r.animate("human_jumping_jacks", frames, move |t| {
            let w = 2.0 * PI * 1.0 * t;
            let phase = 0.5 - 0.5 * w.cos(); // 0 closed .. 1 open
            let mut q = vec![UnitQuaternion::identity(); n];
            let arm = 32.0 + 128.0 * phase;
            let legs = 8.0 + 20.0 * phase;
            q[lsh] = rz(arm - 90.0);
            q[rsh] = rz(90.0 - arm);
            q[lel] = rz(10.0 * phase);
            q[rel] = rz(-10.0 * phase);
            q[lhip] = rz(legs);
            q[rhip] = rz(-legs);
            q[lknee] = rx(10.0 * (1.0 - phase));
            q[rknee] = rx(10.0 * (1.0 - phase));
            let hop = 60.0 * (2.0 * w).sin().abs() - 30.0 * (1.0 - phase);
            (Vector3::new(0.0, 950.0 + hop, 0.0), q)
        }),
    }
}

fn hexapod(frames: usize) -> Subject {
    let mut r = Rig::new("thorax");
    r.blob(0, [0.0, 0.0, -20.0], [0.0, 0.0, 20.0], 120.0);
    let mut legs = Vec::new();
    for (i, &phi) in [-60.0f64, 0.0, 60.0].iter().enumerate() {
        for (side, tag) in [(1.0, "l"), (-1.0, "r")] {
            // Hip on the body's rim, leg pointing outward at angle phi.
            let dir = Vector3::new(side * phi.to_radians().cos(), 0.0, phi.to_radians().sin());
            let hip = r.bone(&format!("{tag}{i}_hip"), 0, (dir * 100.0).into(), 25.0);
            let out = dir * 230.0 + Vector3::new(0.0, 70.0, 0.0);
            let knee = r.bone(&format!("{tag}{i}_knee"), hip, out.into(), 25.0);
            let down = dir * 110.0 + Vector3::new(0.0, -330.0, 0.0);
            r.bone(&format!("{tag}{i}_foot"), knee, down.into(), 20.0);
            legs.push((hip, knee, side, (i + usize::from(side < 0.0)) % 2));
        }
    }
    let n = r.names.len();
    r.animate("hexapod_walker", frames, move |t| {
        let w = 2.0 * PI * 0.8 * t;
        let mut q = vec![UnitQuaternion::identity(); n];
        q[0] = ry(5.0 * w.sin());
        for &(hip, knee, side, tripod) in &legs {
            let ph = if tripod == 0 { w } else { w + PI };
            // Swing about the vertical, lift in the leg's vertical plane.
            q[hip] =
                ry(16.0 * ph.sin()) * rot(Vector3::new(0.0, 0.0, side), 14.0 * ph.cos().max(0.0));
            q[knee] = rot(Vector3::new(0.0, 0.0, side), -22.0 * ph.cos());
        }
        (Vector3::new(120.0 * t, 340.0, 0.0), q)
    })
}

fn chain(frames: usize) -> Subject {
    let mut r = Rig::new("base");
    let mut prev = 0;
    let mut links = vec![0];
    for i in 1..=5 {
        let name = if i == 5 {
            "tip".to_string()
        } else {
            format!("link{i}")
        };
        prev = r.bone(&name, prev, [210.0, 0.0, 0.0], 40.0);
        if i < 5 {
            links.push(prev);
        }
    }
    let n = r.names.len();
    r.animate("chain5", frames, move |t| {
        let w = 2.0 * PI * 0.7 * t;
        let mut q = vec![UnitQuaternion::identity(); n];
        for (k, &j) in links.iter().enumerate() {
            let ph = w - 1.1 * k as f64;
            q[j] = rz(32.0 * ph.sin())
                * ry(if k == 0 {
                    20.0 * (0.5 * w).cos()
                } else {
                    12.0 * ph.cos()
                });
        }
        (Vector3::new(0.0, 300.0, 0.0), q)
    })
}

fn tripod_tail(frames: usize) -> Subject {
    let mut r = Rig::new("body");
    r.blob(0, [0.0, 0.0, -30.0], [0.0, 0.0, 30.0], 110.0);
    let mut legs = Vec::new();
    for (i, &phi) in [90.0f64, 210.0, 330.0].iter().enumerate() {
        let dir = Vector3::new(phi.to_radians().cos(), 0.0, phi.to_radians().sin());
        let hip = r.bone(&format!("leg{i}_hip"), 0, (dir * 90.0).into(), 28.0);
        let knee = r.bone(
            &format!("leg{i}_knee"),
            hip,
            (dir * 240.0 + Vector3::new(0.0, 60.0, 0.0)).into(),
            28.0,
        );
        r.bone(
            &format!("leg{i}_foot"),
            knee,
            (dir * 90.0 + Vector3::new(0.0, -320.0, 0.0)).into(),
            22.0,
        );
        legs.push((hip, knee, dir));
    }
    // Tail upward and backward between the rear legs.
    let t1 = r.bone("tail1", 0, [0.0, 110.0, 0.0], 30.0);
    let t2 = r.bone("tail2", t1, [0.0, 180.0, 0.0], 26.0);
    let _t3 = r.bone("tail_tip", t2, [0.0, 170.0, 0.0], 22.0);
    let n = r.names.len();
    r.animate("tripod_tail", frames, move |t| {
        let w = 2.0 * PI * 0.6 * t;
        let mut q = vec![UnitQuaternion::identity(); n];
        for (k, &(hip, knee, dir)) in legs.iter().enumerate() {
            let ph = w + 2.0 * PI * k as f64 / 3.0;
            let side = Vector3::new(-dir.z, 0.0, dir.x);
            q[hip] = ry(18.0 * ph.sin()) * rot(side, 10.0 * ph.cos());
            q[knee] = rot(side, -22.0 * ph.cos());
        }
        q[t1] = rz(25.0 * w.sin()) * rx(-20.0);
        q[t2] = rz(35.0 * (w - 0.8).sin());
        (Vector3::new(0.0, 330.0, 0.0), q)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_their_designed_trees() {
        let expect = [
            ("human_waving", 5, 15),
            ("human_jumping_jacks", 5, 15),
            ("hexapod_walker", 6, 19),
            ("chain5", 2, 6),
            ("tripod_tail", 4, 13),
            ("human_arms_down", 5, 15),
            ("human_hands_on_hips", 5, 15),
            ("human_arms_folded", 5, 15),
        ];
        for (name, leaves, joints) in expect {
            let s = preset(name, 10).unwrap();
            assert_eq!(s.leaves().len(), leaves, "{name}");
            assert_eq!(s.joints.len(), joints, "{name}");
            assert_eq!(s.frame_count(), 10);
            for (i, j) in s.joints.iter().enumerate() {
                if let Some(p) = j.parent {
                    assert!(p < i, "{name}: parents come first");
                }
            }
        }
        let h = preset("human_waving", 1).unwrap();
        let names: Vec<_> = h
            .leaves()
            .iter()
            .map(|&l| h.joints[l].name.clone())
            .collect();
        assert_eq!(names, ["head_top", "l_hand", "r_hand", "l_foot", "r_foot"]);
        assert!(preset("nope", 3).is_err());
    }

    #[test]
    fn folded_arms_cross_in_front_of_the_chest() {
        let n = 60;
        let s = preset("human_arms_folded", n).unwrap();
        let at = |t: usize, name: &str| {
            let j = s.joints.iter().position(|j| j.name == name).unwrap();
            Vector3::from(s.joint_positions(t)[j])
        };
        // Raised and apart at first; folded and touching for the second half.
        assert!(s.clearance(0) > 40.0, "{}", s.clearance(0));
        assert!(at(0, "l_hand").x > at(0, "l_elbow").x + 200.0);
        for t in n / 2..n {
            assert!(s.clearance(t) < 0.0, "frame {t}: {}", s.clearance(t));
            let (l, r) = (at(t, "l_hand"), at(t, "r_hand"));
            // Each hand across the midline, in front of the torso (radius
            // 125 mm), below the shoulders; the right forearm above the left.
            assert!(l.x < -50.0 && r.x > 50.0, "{l:?} {r:?}");
            assert!(l.z > 125.0 && r.z > 125.0, "{l:?} {r:?}");
            assert!(l.y < at(t, "l_shoulder").y && r.y > l.y + 40.0);
            for side in ["l", "r"] {
                let e = at(t, &format!("{side}_elbow"));
                assert!((e.z - 170.0).abs() < 1.0, "{side} elbow {e:?}");
            }
        }
    }

    #[test]
    fn preset_link_lengths_are_constant() {
        for name in PRESET_NAMES.iter().chain(CONTACT_PRESET_NAMES) {
            let s = preset(name, 40).unwrap();
            let p0 = s.joint_positions(0);
            for t in 1..40 {
                let p = s.joint_positions(t);
                for (i, j) in s.joints.iter().enumerate() {
                    if let Some(par) = j.parent {
                        let l0 = (Vector3::from(p0[i]) - Vector3::from(p0[par])).norm();
                        let l = (Vector3::from(p[i]) - Vector3::from(p[par])).norm();
                        assert!((l - l0).abs() < 1e-9, "{name} joint {i}");
                    }
                }
            }
        }
    }
}

//! The acquired body model: a kinematic tree with a (tapered) capsule on
//! every link, a pose of it, and its forward kinematics.
//!
//! The tree is the BVH skeleton of [`crate::sequence::motion::Motion`]: joint `j` sits
//! at `P_j = P_p + W_p o_j` (`o_j` its rest offset, `W_p` the parent's world
//! rotation) and turns with `W_j = W_p L_j` (`L_j` its local rotation). A
//! capsule rides on one joint's frame: its axis runs from `a` to `b` (mm, in
//! that joint's rest axes, relative to the joint) and its radius goes
//! linearly from `ra` at `a` to `rb` at `b`. Its world axis in a pose is
//! `P_j + W_j a .. P_j + W_j b`.

use crate::sequence::motion::{Motion, MotionJoint};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A tapered capsule fixed in one joint's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capsule {
    /// Joint whose frame carries the capsule.
    pub joint: usize,
    /// Axis start in the joint's rest axes, relative to the joint (mm).
    pub a: [f64; 3],
    /// Axis end (mm).
    pub b: [f64; 3],
    /// Radius at `a` (mm).
    pub ra: f64,
    /// Radius at `b` (mm).
    pub rb: f64,
}

impl Capsule {
    /// Axis length (mm).
    pub fn length(&self) -> f64 {
        (Vector3::from(self.b) - Vector3::from(self.a)).norm()
    }
}

/// A kinematic tree with a shape on every link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyModel {
    /// Joints, parents before children; 0 is the root.
    pub joints: Vec<MotionJoint>,
    /// Link shapes.
    pub capsules: Vec<Capsule>,
}

/// One posture of a [`BodyModel`].
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// World position of the root joint (mm).
    pub root: Vector3<f64>,
    /// Local rotation of every joint (the root's is its world rotation).
    pub local: Vec<UnitQuaternion<f64>>,
}

/// World joint positions and rotations of a pose.
#[derive(Debug, Clone)]
pub struct WorldPose {
    /// Joint positions (mm).
    pub positions: Vec<Vector3<f64>>,
    /// Joint world rotations.
    pub rotations: Vec<UnitQuaternion<f64>>,
}

impl BodyModel {
    /// A model with one capsule per link of `joints` (joint to child joint,
    /// joint to End Site), every radius `radius`.
    pub fn with_link_capsules(joints: Vec<MotionJoint>, radius: f64) -> BodyModel {
        Self::with_link_pieces(joints, radius, 1)
    }

    /// A model with `pieces` equal capsules along every link (a thigh and a
    /// shin on one link that never bends), every radius `radius`.
    pub fn with_link_pieces(joints: Vec<MotionJoint>, radius: f64, pieces: usize) -> BodyModel {
        let pieces = pieces.max(1);
        let mut capsules = Vec::new();
        let mut push = |joint: usize, end: [f64; 3]| {
            let e = Vector3::from(end);
            for k in 0..pieces {
                capsules.push(Capsule {
                    joint,
                    a: (e * (k as f64 / pieces as f64)).into(),
                    b: (e * ((k + 1) as f64 / pieces as f64)).into(),
                    ra: radius,
                    rb: radius,
                });
            }
        };
        for (j, mj) in joints.iter().enumerate() {
            if let Some(p) = mj.parent {
                push(p, mj.offset);
            }
            if let Some(e) = mj.end_site {
                push(j, e);
            }
        }
        // Zero-length links (a joint on its parent) carry no shape.
        capsules.retain(|c| c.length() > 1e-9);
        BodyModel { joints, capsules }
    }

    /// Number of joints.
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }

    /// Children of every joint.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut c = vec![Vec::new(); self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                c[p].push(i);
            }
        }
        c
    }

    /// Every joint's chain from the root to itself (inclusive).
    pub fn chains(&self) -> Vec<Vec<usize>> {
        let mut out: Vec<Vec<usize>> = Vec::with_capacity(self.joints.len());
        for (j, mj) in self.joints.iter().enumerate() {
            let mut c = match mj.parent {
                Some(p) => out[p].clone(),
                None => Vec::new(),
            };
            c.push(j);
            out.push(c);
        }
        out
    }

    /// Forward kinematics of `pose`.
    pub fn world(&self, pose: &Pose) -> WorldPose {
        let n = self.joints.len();
        let mut positions = Vec::with_capacity(n);
        let mut rotations: Vec<UnitQuaternion<f64>> = Vec::with_capacity(n);
        for (j, mj) in self.joints.iter().enumerate() {
            match mj.parent {
                None => {
                    positions.push(pose.root);
                    rotations.push(pose.local[j]);
                }
                Some(p) => {
                    positions.push(positions[p] + rotations[p] * Vector3::from(mj.offset));
                    rotations.push(rotations[p] * pose.local[j]);
                }
            }
        }
        WorldPose {
            positions,
            rotations,
        }
    }

    /// World axis ends of every capsule in `world`.
    pub fn capsule_axes(&self, world: &WorldPose) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        self.capsules
            .iter()
            .map(|c| {
                let (p, r) = (world.positions[c.joint], world.rotations[c.joint]);
                (p + r * Vector3::from(c.a), p + r * Vector3::from(c.b))
            })
            .collect()
    }

    /// The pose of frame `t` of a motion over the same skeleton.
    pub fn pose_of(motion: &Motion, t: usize) -> Pose {
        Pose {
            root: Vector3::from(motion.root_positions[t]),
            local: motion.rotations[t].clone(),
        }
    }

    /// Puts the joints in depth-first order (each joint's subtree right
    /// after it, children in their present order), the order a BVH file
    /// lists them in, so that joint `j` of the model, of its motion and of
    /// the BVH written from it are one joint. Returns the old index of each
    /// new joint (identity when already in that order); re-index poses with
    /// [`Pose::reordered`].
    pub fn into_depth_first(&mut self) -> Vec<usize> {
        let nj = self.joints.len();
        let mut children = vec![Vec::new(); nj];
        for (j, mj) in self.joints.iter().enumerate() {
            if let Some(p) = mj.parent {
                children[p].push(j);
            }
        }
        let mut order = Vec::with_capacity(nj);
        let mut stack = vec![0usize];
        while let Some(j) = stack.pop() {
            order.push(j);
            stack.extend(children[j].iter().rev());
        }
        if order.len() != nj || order.iter().enumerate().all(|(i, &j)| i == j) {
            return (0..nj).collect();
        }
        let mut new_of = vec![0usize; nj];
        for (i, &j) in order.iter().enumerate() {
            new_of[j] = i;
        }
        self.joints = order
            .iter()
            .map(|&j| {
                let mut mj = self.joints[j].clone();
                mj.parent = mj.parent.map(|p| new_of[p]);
                mj
            })
            .collect();
        for c in &mut self.capsules {
            c.joint = new_of[c.joint];
        }
        self.capsules.sort_by_key(|c| c.joint);
        order
    }

    /// Checks the model's own consistency: a tree with parents before
    /// children, finite offsets, capsules on existing joints with finite,
    /// positive radii. The message names the first fault.
    pub fn validate(&self) -> Result<(), String> {
        if self.joints.is_empty() {
            return Err("the model has no joints".into());
        }
        if self.joints[0].parent.is_some() {
            return Err("joint 0 must be the root (no parent)".into());
        }
        for (j, mj) in self.joints.iter().enumerate().skip(1) {
            match mj.parent {
                Some(p) if p < j => {}
                Some(p) => {
                    return Err(format!(
                        "joint {j} ('{}') has parent {p}, which does not come before it",
                        mj.name
                    ))
                }
                None => return Err(format!("joint {j} ('{}') is a second root", mj.name)),
            }
            let finite = mj.offset.iter().all(|x| x.is_finite())
                && mj.end_site.is_none_or(|e| e.iter().all(|x| x.is_finite()));
            if !finite || Vector3::from(mj.offset).norm() > 1e5 {
                return Err(format!(
                    "joint {j} ('{}') has a non-finite or implausible offset",
                    mj.name
                ));
            }
        }
        if self.capsules.is_empty() {
            return Err("the model has no shapes (capsules)".into());
        }
        for (i, c) in self.capsules.iter().enumerate() {
            if c.joint >= self.joints.len() {
                return Err(format!(
                    "capsule {i} is on joint {}, but the model has {} joints",
                    c.joint,
                    self.joints.len()
                ));
            }
            let ok = |r: f64| r.is_finite() && r > 0.0 && r < 1e4;
            if !ok(c.ra) || !ok(c.rb) {
                return Err(format!(
                    "capsule {i} has radii {} and {} mm; they must be finite, > 0 and < 10 m",
                    c.ra, c.rb
                ));
            }
            if !c
                .a
                .iter()
                .chain(&c.b)
                .all(|x| x.is_finite() && x.abs() < 1e5)
            {
                return Err(format!("capsule {i} has a non-finite or implausible axis"));
            }
        }
        Ok(())
    }
}

impl Pose {
    /// This pose for the joints re-indexed by `order` (the old index of
    /// each new joint, as [`BodyModel::into_depth_first`] returns).
    pub fn reordered(&self, order: &[usize]) -> Pose {
        Pose {
            root: self.root,
            local: order.iter().map(|&j| self.local[j]).collect(),
        }
    }

    /// The zero pose (rest posture) with the root at `root`.
    pub fn rest(joints: usize, root: Vector3<f64>) -> Pose {
        Pose {
            root,
            local: vec![UnitQuaternion::identity(); joints],
        }
    }

    /// Constant-velocity extrapolation from the two previous poses
    /// (`prev` at t-1, `prev2` at t-2): `x_t = x_{t-1} + (x_{t-1} - x_{t-2})`,
    /// `L_t = L_{t-1} (L_{t-2}^-1 L_{t-1})`.
    pub fn extrapolate(prev: &Pose, prev2: &Pose) -> Pose {
        Pose {
            root: prev.root * 2.0 - prev2.root,
            local: prev
                .local
                .iter()
                .zip(&prev2.local)
                .map(|(a, b)| a * (b.inverse() * a))
                .collect(),
        }
    }
}

/// Closest point on segment `a b` to `x`: its parameter in `[0, 1]`.
#[inline]
pub fn segment_parameter(x: &Vector3<f64>, a: &Vector3<f64>, ab: &Vector3<f64>, ab2: f64) -> f64 {
    if ab2 <= 0.0 {
        return 0.0;
    }
    ((x - a).dot(ab) / ab2).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_kinematics_of_a_bent_chain() {
        let joints = vec![
            MotionJoint::new("root", None, [0.0; 3], None),
            MotionJoint::new("a", Some(0), [100.0, 0.0, 0.0], Some([0.0, 50.0, 0.0])),
        ];
        let model = BodyModel::with_link_capsules(joints, 10.0);
        assert_eq!(model.capsules.len(), 2);
        let quarter =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let pose = Pose {
            root: Vector3::new(1.0, 2.0, 3.0),
            local: vec![quarter, quarter],
        };
        let w = model.world(&pose);
        // Root turned 90 deg about z: the x offset points along +y.
        assert!((w.positions[1] - Vector3::new(1.0, 102.0, 3.0)).norm() < 1e-9);
        // The end site (+y at rest) turned 180 deg: along -y.
        let axes = model.capsule_axes(&w);
        assert!((axes[1].1 - Vector3::new(1.0, 52.0, 3.0)).norm() < 1e-9);
        assert!(model.validate().is_ok());
    }

    #[test]
    fn validate_names_the_fault() {
        let mut model = BodyModel::with_link_capsules(
            vec![
                MotionJoint::new("root", None, [0.0; 3], None),
                MotionJoint::new("a", Some(0), [100.0, 0.0, 0.0], None),
            ],
            10.0,
        );
        model.capsules[0].ra = -1.0;
        assert!(model.validate().unwrap_err().contains("radii"));
        model.capsules[0].ra = 1.0;
        model.joints[1].parent = Some(5);
        assert!(model.validate().unwrap_err().contains("parent 5"));
    }

    #[test]
    fn a_limb_appended_last_moves_into_depth_first_order_with_the_same_world_pose() {
        // root -> a -> a2 (End Site), root -> b (End Site), and a grown
        // piece on a listed last: depth-first is root, a, a2, c, b.
        let joints = vec![
            MotionJoint::new("root", None, [0.0; 3], None),
            MotionJoint::new("a", Some(0), [100.0, 0.0, 0.0], None),
            MotionJoint::new("b", Some(0), [-100.0, 0.0, 0.0], Some([-50.0, 0.0, 0.0])),
            MotionJoint::new("a2", Some(1), [100.0, 0.0, 0.0], Some([50.0, 0.0, 0.0])),
            MotionJoint::new("c", Some(1), [0.0, 80.0, 0.0], Some([0.0, 30.0, 0.0])),
        ];
        let mut model = BodyModel::with_link_capsules(joints, 10.0);
        let r = |deg: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians());
        let pose = Pose {
            root: Vector3::new(1.0, 2.0, 3.0),
            local: vec![r(10.0), r(20.0), r(30.0), r(40.0), r(50.0)],
        };
        let before = model.clone();
        let w0 = before.world(&pose);
        let order = model.into_depth_first();
        assert_eq!(order, vec![0, 1, 3, 4, 2]);
        let names: Vec<&str> = model.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["root", "a", "a2", "c", "b"]);
        let parents: Vec<Option<usize>> = model.joints.iter().map(|j| j.parent).collect();
        assert_eq!(parents, [None, Some(0), Some(1), Some(1), Some(0)]);
        assert!(model.validate().is_ok());
        let w1 = model.world(&pose.reordered(&order));
        for (new, &old) in order.iter().enumerate() {
            assert!((w1.positions[new] - w0.positions[old]).norm() < 1e-9);
        }
        // Every capsule rides on the same joint, now under its new index.
        let axes = |m: &BodyModel, w: &WorldPose| {
            let mut v: Vec<[i64; 6]> = m
                .capsule_axes(w)
                .iter()
                .map(|(a, b)| {
                    let q = |x: f64| (x * 1e6).round() as i64;
                    [q(a.x), q(a.y), q(a.z), q(b.x), q(b.y), q(b.z)]
                })
                .collect();
            v.sort();
            v
        };
        assert_eq!(axes(&model, &w1), axes(&before, &w0));
        // Already in order: nothing moves.
        let again = model.clone();
        assert_eq!(model.into_depth_first(), vec![0, 1, 2, 3, 4]);
        assert_eq!(model, again);
    }

    #[test]
    fn constant_velocity_extrapolation() {
        let r = |deg: f64| UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians());
        let p2 = Pose {
            root: Vector3::new(0.0, 0.0, 0.0),
            local: vec![r(10.0)],
        };
        let p1 = Pose {
            root: Vector3::new(5.0, 0.0, 0.0),
            local: vec![r(25.0)],
        };
        let p = Pose::extrapolate(&p1, &p2);
        assert!((p.root - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-12);
        assert!(p.local[0].angle_to(&r(40.0)) < 1e-9);
    }
}

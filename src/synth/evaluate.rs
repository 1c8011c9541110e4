//! A captured motion against a synthetic subject's ground truth.
//!
//! The measures are the ones the tests and `voxkin demo` report:
//! - **end effectors**: for every true terminal joint, the mean over frames
//!   of the distance to the nearest End Site of the motion's own forward
//!   kinematics (the End Sites its BVH holds: of joints without children);
//! - **moving joints**: for every true inner joint whose local rotation
//!   varies by more than [`MOVING_DEGREES`] over the sequence, the mean
//!   distance to the nearest joint of the motion;
//! - **counts**: inner joints and terminals of the truth against the
//!   motion's joints and End Sites.

use super::Subject;
use crate::sequence::motion::Motion;
use nalgebra::Vector3;
use serde::Serialize;

/// A true joint whose local rotation varies by more than this (degrees)
/// is a moving joint, one a motion must reproduce.
pub const MOVING_DEGREES: f64 = 20.0;

/// Mean error of one true joint (mm).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointError {
    /// The true joint's name.
    pub name: String,
    /// Mean distance over frames (mm).
    pub mean_mm: f64,
    /// Largest distance in any frame (mm).
    pub worst_mm: f64,
}

/// How well a motion reproduces a subject.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// One entry per true terminal.
    pub end_effectors: Vec<JointError>,
    /// One entry per moving inner joint.
    pub moving_joints: Vec<JointError>,
    /// True joints with children (the root included).
    pub truth_joints: usize,
    /// True terminals.
    pub truth_terminals: usize,
    /// Joints of the motion (the root included).
    pub found_joints: usize,
    /// End Sites of the motion's BVH (of joints without children).
    pub found_terminals: usize,
}

impl Evaluation {
    /// Mean of the end-effector errors (mm).
    pub fn mean_end_effector_mm(&self) -> f64 {
        mean(&self.end_effectors)
    }

    /// Mean of the moving-joint errors (mm); 0 when no joint moves.
    pub fn mean_moving_joint_mm(&self) -> f64 {
        mean(&self.moving_joints)
    }
}

fn mean(e: &[JointError]) -> f64 {
    if e.is_empty() {
        0.0
    } else {
        e.iter().map(|x| x.mean_mm).sum::<f64>() / e.len() as f64
    }
}

/// Compares `motion` (frame `t` against the subject's time frame `t`) with
/// the subject's ground truth. Panics if the frame counts differ.
pub fn evaluate(subject: &Subject, motion: &Motion) -> Evaluation {
    let n = subject.frame_count();
    assert_eq!(n, motion.frame_count(), "motion and subject frame counts");
    let children = subject.children();
    let moving: Vec<usize> = (0..subject.joints.len())
        .filter(|&j| {
            let tj = &subject.joints[j];
            if children[j].is_empty() || tj.parent.is_none() {
                return false;
            }
            let rel = |t: usize| {
                let par = tj
                    .parent
                    .map(|p| subject.poses[t][subject.joints[p].frame].rotation)
                    .unwrap_or_default();
                par.inverse() * subject.poses[t][tj.frame].rotation
            };
            (0..n).any(|t| rel(t).angle_to(&rel(0)).to_degrees() > MOVING_DEGREES)
        })
        .collect();
    let leaves = subject.leaves();
    // The End Sites a BVH file holds: those of joints without children.
    let childless: Vec<bool> = (0..motion.joints.len())
        .map(|j| !motion.joints.iter().any(|k| k.parent == Some(j)))
        .collect();
    let mut ee = vec![(0.0, 0.0f64); leaves.len()];
    let mut mj = vec![(0.0, 0.0f64); moving.len()];
    for t in 0..n {
        let truth = subject.joint_positions(t);
        let (pos, ends) = motion.world_positions(t);
        let nearest = |set: &mut dyn Iterator<Item = [f64; 3]>, p: [f64; 3]| {
            set.map(|q| (Vector3::from(q) - Vector3::from(p)).norm())
                .fold(f64::INFINITY, f64::min)
        };
        for (k, &l) in leaves.iter().enumerate() {
            let d = nearest(
                &mut ends
                    .iter()
                    .zip(&childless)
                    .filter_map(|(e, &c)| e.filter(|_| c)),
                truth[l],
            );
            ee[k].0 += d / n as f64;
            ee[k].1 = ee[k].1.max(d);
        }
        for (k, &j) in moving.iter().enumerate() {
            let d = nearest(&mut pos.iter().copied(), truth[j]);
            mj[k].0 += d / n as f64;
            mj[k].1 = mj[k].1.max(d);
        }
    }
    let named = |idx: &[usize], e: Vec<(f64, f64)>| -> Vec<JointError> {
        idx.iter()
            .zip(e)
            .map(|(&j, (m, w))| JointError {
                name: subject.joints[j].name.clone(),
                mean_mm: m,
                worst_mm: w,
            })
            .collect()
    };
    Evaluation {
        end_effectors: named(&leaves, ee),
        moving_joints: named(&moving, mj),
        truth_joints: children.iter().filter(|c| !c.is_empty()).count(),
        truth_terminals: leaves.len(),
        found_joints: motion.joints.len(),
        found_terminals: motion
            .joints
            .iter()
            .zip(&childless)
            .filter(|(j, &c)| c && j.end_site.is_some())
            .count(),
    }
}

//! The frame kinematic model (paper section 4, first pass).
//!
//! Every branch of the refined skeleton curve, from an indicator node (root
//! or branching) to the next (branching or leaf), is a link; root and
//! branching nodes are joints. A branch is cut into further links where its
//! volume stops being straight: starting at the branch's first node, skeleton
//! points are included one by one; for the line from the first to the last
//! included point, the perpendicular displacements `d_i` of the included
//! nodes' voxels are measured, and the inclusion stops when their
//! normalised asymmetry (skewness of the cross-section about the line)
//!
//! ```text
//! skew = |mean(d_i)| / sqrt(mean(|d_i|^2))
//! ```
//!
//! exceeds the threshold: a joint is placed at the last point that passed,
//! and the search restarts from there. For a straight cylinder the
//! displacements are symmetric about the axis and `skew` is near 0; a bend
//! moves the voxels of the far link to one side of the chord.

use crate::skeleton::{NodeKind, SkeletonCurve};
use serde::{Deserialize, Serialize};

/// Role of a model joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JointKind {
    /// The root joint.
    Root,
    /// Where branches separate.
    Branching,
    /// A joint cut inside a branch by the straightness test.
    Segment,
    /// A branch's terminal point (an end effector, not a rotating joint).
    Leaf,
}

/// One joint of a frame model.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModelJoint {
    /// World position (mm).
    pub position: [f64; 3],
    /// Parent joint; `None` for the root.
    pub parent: Option<usize>,
    /// Role.
    pub kind: JointKind,
    /// Branch this joint ends or lies on (`None` for the root).
    pub branch: Option<usize>,
}

/// One branch of a frame model: a path between indicator nodes.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModelBranch {
    /// Joint the branch starts at (root or branching).
    pub start_joint: usize,
    /// Joint the branch ends at (branching or leaf).
    pub end_joint: usize,
    /// Parent branch (`None` for branches leaving the root).
    pub parent_branch: Option<usize>,
    /// Skeleton-curve points along the branch (mm), start to end.
    pub points: Vec<[f64; 3]>,
    /// Polyline length (mm).
    pub length: f64,
    /// Positions of the segment joints cut inside the branch, as fractions
    /// of `length` from the start, increasing.
    pub cuts: Vec<f64>,
    /// The segment joints, in order from the start.
    pub segment_joints: Vec<usize>,
    /// Where the branch leaves the body around its start joint, as a
    /// fraction of `length`: the extent of the start node's voxels (the
    /// root or a merged branching node) along the branch's first step,
    /// 90th percentile within a 35-degree cone; 0 when unknown.
    #[serde(default)]
    pub exit: f64,
}

/// A kinematic model and posture for one frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct FrameModel {
    /// Joints; 0 is the root, parents precede children.
    pub joints: Vec<ModelJoint>,
    /// Branches in depth-first order.
    pub branches: Vec<ModelBranch>,
    /// Loops the solver found in the frame's shell tree (genus above 0: a
    /// hand resting on the hip, arms folded): the tree was cut open there,
    /// so its branches show where the cut fell, not the body's limbs.
    #[serde(default)]
    pub loops: usize,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Normalised asymmetry of `points` about the line through `a` and `b`.
pub fn line_skewness(points: impl Iterator<Item = [f64; 3]>, a: [f64; 3], b: [f64; 3]) -> f64 {
    let ab = sub(b, a);
    let l = norm(ab);
    if l <= 0.0 {
        return 0.0;
    }
    let u = ab.map(|x| x / l);
    let mut mean = [0.0; 3];
    let mut sq = 0.0;
    let mut n = 0usize;
    for p in points {
        let d = sub(p, a);
        let t = dot(d, u);
        let perp = [d[0] - t * u[0], d[1] - t * u[1], d[2] - t * u[2]];
        for k in 0..3 {
            mean[k] += perp[k];
        }
        sq += dot(perp, perp);
        n += 1;
    }
    if n == 0 || sq <= 0.0 {
        return 0.0;
    }
    let m = mean.map(|x| x / n as f64);
    norm(m) / (sq / n as f64).sqrt()
}

/// The end of a limb's axis, from its last three skeleton points, the
/// voxels of the leaf node and of the node before it: the limb's tip (the
/// farthest voxel along the end direction `d`) moved back by the limb's
/// radius, estimated from the cross-section before the tip as
/// `r = sqrt(2 * mean(rho^2))` (a disc of radius `r` has `mean(rho^2) = r^2 / 2`).
/// The leaf cluster's mean lies between the axis end and the tip; for a
/// round end (a head) the axis end is where the joint is. Returns the end
/// and the unit end direction; `None` for degenerate input or when the end
/// would fall behind the first of the three points.
pub fn axis_end(
    last3: &[[f64; 3]],
    leaf_voxels: &[u32],
    before_voxels: &[u32],
    centres: &[[f64; 3]],
) -> Option<([f64; 3], [f64; 3])> {
    let p = last3[2];
    let q = last3[0];
    let dv = sub(p, q);
    let l = norm(dv);
    if l <= 0.0 || leaf_voxels.is_empty() || before_voxels.is_empty() {
        return None;
    }
    let d = dv.map(|x| x / l);
    let tip = leaf_voxels
        .iter()
        .map(|&v| dot(sub(centres[v as usize], p), d))
        .fold(f64::NEG_INFINITY, f64::max);
    let b = last3[1];
    let mean_rho2 = before_voxels
        .iter()
        .map(|&v| {
            let x = sub(centres[v as usize], b);
            let t = dot(x, d);
            dot(x, x) - t * t
        })
        .sum::<f64>()
        / before_voxels.len() as f64;
    let r = (2.0 * mean_rho2).sqrt();
    let along = tip - r; // from the leaf point p, along d
    if along <= -l {
        return None;
    }
    Some((
        [
            p[0] + along * d[0],
            p[1] + along * d[1],
            p[2] + along * d[2],
        ],
        d,
    ))
}

/// Fraction of the branch (`points`, cumulative lengths `cum`) at which it
/// leaves the voxels of its start node (see [`ModelBranch::exit`]).
fn exit_fraction(
    start_voxels: &[u32],
    centres: &[[f64; 3]],
    points: &[[f64; 3]],
    cum: &[f64],
) -> f64 {
    let length = *cum.last().unwrap_or(&0.0);
    if points.len() < 2 || length <= 0.0 || start_voxels.is_empty() {
        return 0.0;
    }
    let o = points[0];
    let d = sub(points[1], o);
    let n = norm(d);
    if n <= 0.0 {
        return 0.0;
    }
    let d = [d[0] / n, d[1] / n, d[2] / n];
    let cos_cone = 35f64.to_radians().cos();
    let mut along: Vec<f64> = start_voxels
        .iter()
        .filter_map(|&v| {
            let r = sub(centres[v as usize], o);
            let a = dot(r, d);
            (a > 0.0 && a >= cos_cone * norm(r)).then_some(a)
        })
        .collect();
    if along.len() < 5 {
        return 0.0;
    }
    along.sort_by(f64::total_cmp);
    let e = along[((along.len() - 1) as f64 * 0.9).round() as usize];
    (e / length).clamp(0.0, 0.45)
}

impl FrameModel {
    /// Derives the frame model from a refined skeleton curve; `centres` are
    /// the Euclidean voxel centres the nodes' voxel lists index.
    pub fn from_skeleton(
        skeleton: &SkeletonCurve,
        centres: &[[f64; 3]],
        skew_threshold: f64,
    ) -> Self {
        let mut model = FrameModel::default();
        if skeleton.nodes.is_empty() {
            return model;
        }
        let ch = skeleton.children();
        model.joints.push(ModelJoint {
            position: skeleton.nodes[0].position,
            parent: None,
            kind: JointKind::Root,
            branch: None,
        });
        // (indicator node, its joint, the branch that ended there)
        let mut stack: Vec<(usize, usize, Option<usize>)> = vec![(0, 0, None)];
        while let Some((node, joint, parent_branch)) = stack.pop() {
            for &first in ch[node].iter().rev() {
                let mut path = vec![node, first];
                let mut c = first;
                while ch[c].len() == 1 {
                    c = ch[c][0];
                    path.push(c);
                }
                let mut points: Vec<[f64; 3]> =
                    path.iter().map(|&i| skeleton.nodes[i].position).collect();
                if ch[*path.last().unwrap()].is_empty() && path.len() >= 3 {
                    let n = path.len();
                    let leaf = &skeleton.nodes[path[n - 1]].voxels;
                    let before = &skeleton.nodes[path[n - 2]].voxels;
                    if let Some((end, d)) = axis_end(&points[n - 3..], leaf, before, centres) {
                        // Drop skeleton points at or beyond the axis end.
                        let p = points[n - 1];
                        let along = dot(sub(end, p), d);
                        while points.len() > 2 && dot(sub(points[points.len() - 2], p), d) >= along
                        {
                            points.pop();
                            let last = path.pop().unwrap();
                            *path.last_mut().unwrap() = last;
                        }
                        *points.last_mut().unwrap() = end;
                    }
                }
                let cum: Vec<f64> = std::iter::once(0.0)
                    .chain(points.windows(2).scan(0.0, |s, w| {
                        *s += norm(sub(w[1], w[0]));
                        Some(*s)
                    }))
                    .collect();
                let length = *cum.last().unwrap();
                let exit = exit_fraction(&skeleton.nodes[node].voxels, centres, &points, &cum);
                // Straightness cuts.
                let mut cut_idx = Vec::new();
                let mut a = 0usize;
                let mut b = a + 2;
                while b < path.len() {
                    let vox = path[a + 1..=b].iter().flat_map(|&i| {
                        skeleton.nodes[i]
                            .voxels
                            .iter()
                            .map(|&v| centres[v as usize])
                    });
                    if line_skewness(vox, points[a], points[b]) > skew_threshold {
                        cut_idx.push(b - 1);
                        a = b - 1;
                        b = a + 2;
                    } else {
                        b += 1;
                    }
                }
                let branch_id = model.branches.len();
                let mut prev = joint;
                let mut segment_joints = Vec::new();
                for &k in &cut_idx {
                    model.joints.push(ModelJoint {
                        position: points[k],
                        parent: Some(prev),
                        kind: JointKind::Segment,
                        branch: Some(branch_id),
                    });
                    prev = model.joints.len() - 1;
                    segment_joints.push(prev);
                }
                let end = *path.last().unwrap();
                let kind = if skeleton.nodes[end].kind == NodeKind::Leaf {
                    JointKind::Leaf
                } else {
                    JointKind::Branching
                };
                model.joints.push(ModelJoint {
                    position: points[points.len() - 1],
                    parent: Some(prev),
                    kind,
                    branch: Some(branch_id),
                });
                let end_joint = model.joints.len() - 1;
                model.branches.push(ModelBranch {
                    start_joint: joint,
                    end_joint,
                    parent_branch,
                    cuts: cut_idx
                        .iter()
                        .map(|&k| if length > 0.0 { cum[k] / length } else { 0.0 })
                        .collect(),
                    points,
                    length,
                    segment_joints,
                    exit,
                });
                if kind == JointKind::Branching {
                    stack.push((end, end_joint, Some(branch_id)));
                }
            }
        }
        model
    }

    /// Number of leaf joints.
    pub fn leaf_count(&self) -> usize {
        self.joints
            .iter()
            .filter(|j| j.kind == JointKind::Leaf)
            .count()
    }
}

impl FrameModel {
    /// The model with every position mapped by `f` (e.g. a change of world axes).
    pub fn mapped(&self, f: impl Fn([f64; 3]) -> [f64; 3]) -> FrameModel {
        let mut m = self.clone();
        for j in &mut m.joints {
            j.position = f(j.position);
        }
        for b in &mut m.branches {
            for p in &mut b.points {
                *p = f(*p);
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skewness_of_straight_and_bent_clouds() {
        // A straight ring of points about the x axis: symmetric.
        let ring: Vec<[f64; 3]> = (0..360)
            .map(|i| {
                let t = (i as f64).to_radians();
                [i as f64, 10.0 * t.cos(), 10.0 * t.sin()]
            })
            .collect();
        assert!(line_skewness(ring.iter().copied(), [0.0; 3], [359.0, 0.0, 0.0]) < 0.05);
        // An L: half the points are 50 mm off the chord on one side.
        let l: Vec<[f64; 3]> = (0..100)
            .map(|i| {
                if i < 50 {
                    [i as f64, 0.0, 0.0]
                } else {
                    [50.0, (i - 50) as f64, 0.0]
                }
            })
            .collect();
        assert!(line_skewness(l.iter().copied(), [0.0; 3], [50.0, 49.0, 0.0]) > 0.5);
    }
}

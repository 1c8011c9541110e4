//! Synthetic articulated subjects with known kinematics: the paper's own test
//! method (section 2).
//!
//! A [`Subject`] is a tree of joints whose world positions are known in every
//! frame, and a set of rigid bodies (capsules or cylinders) attached to
//! moving frames. Scan conversion ([`Subject::scan`]) turns one time frame
//! into a [`PointVolume`]: a voxel is occupied when its centre lies inside
//! any body. [`noise`] adds the artefacts carving leaves. [`presets`] holds
//! humans and non-human topologies with ground truth; [`bvh_subject`] drives a
//! human from real captured motion.
//!
//! All lengths are mm in a right-handed world, Y up unless the subject was
//! built with [`Up::Z`].

pub mod bvh_subject;
pub mod evaluate;
pub mod noise;
pub mod presets;
pub mod render;

use crate::volume::PointVolume;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from building or scanning synthetic subjects.
#[derive(Debug, Error)]
pub enum SynthError {
    /// No preset by that name.
    #[error("unknown preset '{0}'; known presets: {1}")]
    UnknownPreset(String, String),
    /// An invalid parameter.
    #[error("{0}")]
    BadParameter(String),
    /// The BVH could not be mapped to a human.
    #[error("{0}")]
    BvhMapping(String),
    /// Building the volume failed.
    #[error(transparent)]
    Volume(#[from] crate::volume::VolumeError),
}

/// Which world axis points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Up {
    /// +Y up (BVH, Blender's importer default).
    #[default]
    Y,
    /// +Z up (most calibration rigs).
    Z,
}

impl std::str::FromStr for Up {
    type Err = String;
    /// `y` or `z` (either case).
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "y" | "Y" => Ok(Up::Y),
            "z" | "Z" => Ok(Up::Z),
            other => Err(format!("'{other}' is not y or z")),
        }
    }
}

impl std::fmt::Display for Up {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Up::Y => "y",
            Up::Z => "z",
        })
    }
}

impl Up {
    /// Rotation taking Y-up world coordinates to this convention:
    /// identity for Y, `(x, y, z) -> (x, -z, y)` for Z.
    pub fn from_y_up(self) -> UnitQuaternion<f64> {
        match self {
            Up::Y => UnitQuaternion::identity(),
            Up::Z => {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
            }
        }
    }
}

/// Shape of a rigid body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// Points within `radius` of the segment `a b` (a cylinder with
    /// hemispherical caps). Volume `pi r^2 L + 4/3 pi r^3`.
    Capsule,
    /// Points within `radius` of the line `a b` whose projection falls
    /// between `a` and `b` (flat caps). Volume `pi r^2 L`.
    Cylinder,
}

/// A rigid body attached to a moving frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Body {
    /// Index of the moving frame the body is attached to.
    pub frame: usize,
    /// Segment end in the frame's coordinates (mm).
    pub a: [f64; 3],
    /// Other segment end in the frame's coordinates (mm).
    pub b: [f64; 3],
    /// Radius (mm).
    pub radius: f64,
    /// Capsule or cylinder.
    pub shape: Shape,
    /// The ground-truth joints this body spans (one for a blob on a joint).
    pub joints: Vec<usize>,
}

impl Body {
    /// Analytic volume (mm^3).
    pub fn volume(&self) -> f64 {
        let l = (Vector3::from(self.a) - Vector3::from(self.b)).norm();
        let r = self.radius;
        let cyl = std::f64::consts::PI * r * r * l;
        match self.shape {
            Shape::Capsule => cyl + 4.0 / 3.0 * std::f64::consts::PI * r.powi(3),
            Shape::Cylinder => cyl,
        }
    }
}

/// A ground-truth joint: a named point fixed in one moving frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthJoint {
    /// Stable name.
    pub name: String,
    /// Parent joint; `None` for the root.
    pub parent: Option<usize>,
    /// Moving frame the joint is fixed in.
    pub frame: usize,
    /// Position in that frame (mm).
    pub local: [f64; 3],
}

/// An articulated subject moving over time.
#[derive(Debug, Clone)]
pub struct Subject {
    /// Preset or source name.
    pub name: String,
    /// Frames per second of the motion.
    pub fps: f64,
    /// Ground-truth kinematic tree (parents before children).
    pub joints: Vec<TruthJoint>,
    /// Rigid bodies.
    pub bodies: Vec<Body>,
    /// World transform of every moving frame, per time frame (mm).
    pub poses: Vec<Vec<Isometry3<f64>>>,
    /// World transform of every moving frame in the rest pose (all joint
    /// rotations zero). Bodies that touch in the rest pose are anatomically
    /// joined and never count as self-contact.
    pub rest: Vec<Isometry3<f64>>,
}

impl Subject {
    /// Number of time frames.
    pub fn frame_count(&self) -> usize {
        self.poses.len()
    }

    /// World positions of the ground-truth joints in time frame `t`.
    pub fn joint_positions(&self, t: usize) -> Vec<[f64; 3]> {
        self.joints
            .iter()
            .map(|j| {
                let p = self.poses[t][j.frame] * Point3::from(j.local);
                [p.x, p.y, p.z]
            })
            .collect()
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

    /// Terminal joints: degree one in the undirected joint tree (a root with
    /// one child counts; these are the volume's extremities).
    pub fn leaves(&self) -> Vec<usize> {
        let children = self.children();
        (0..self.joints.len())
            .filter(|&i| {
                let degree = children[i].len() + usize::from(self.joints[i].parent.is_some());
                degree == 1
            })
            .collect()
    }

    /// World end points of body `b` in time frame `t`.
    pub fn body_segment(&self, t: usize, b: usize) -> (Vector3<f64>, Vector3<f64>) {
        let body = &self.bodies[b];
        let x = self.poses[t][body.frame];
        (
            (x * Point3::from(body.a)).coords,
            (x * Point3::from(body.b)).coords,
        )
    }

    /// Smallest surface clearance (mm) in time frame `t` over the pairs of
    /// [`Subject::contact_pairs`]. Negative when they overlap; `+inf` when no
    /// such pair exists. A frame whose clearance exceeds two voxels has its
    /// limbs standing apart.
    pub fn clearance(&self, t: usize) -> f64 {
        self.closest_pair(t).map_or(f64::INFINITY, |c| c.0)
    }

    /// The clearance of [`Subject::clearance`] with the two bodies that give
    /// it, or `None` when no pair of bodies is compared.
    pub fn closest_pair(&self, t: usize) -> Option<(f64, usize, usize)> {
        let segs: Vec<_> = (0..self.bodies.len())
            .map(|b| self.body_segment(t, b))
            .collect();
        let mut best: Option<(f64, usize, usize)> = None;
        for (i, k) in self.contact_pairs() {
            let d =
                segment_distance(segs[i], segs[k]) - self.bodies[i].radius - self.bodies[k].radius;
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, i, k));
            }
        }
        best
    }

    /// The body pairs whose contact is self-contact: their joint sets are at
    /// least two tree edges apart and they are not joined in the rest pose
    /// (axis distance above [`JOINED_AT_REST`] times the summed radii).
    pub fn contact_pairs(&self) -> Vec<(usize, usize)> {
        let dist = self.tree_distances();
        let rest_seg = |b: usize| {
            let body = &self.bodies[b];
            let x = self.rest[body.frame];
            (
                (x * Point3::from(body.a)).coords,
                (x * Point3::from(body.b)).coords,
            )
        };
        let mut out = Vec::new();
        for i in 0..self.bodies.len() {
            for k in i + 1..self.bodies.len() {
                let near = self.bodies[i]
                    .joints
                    .iter()
                    .any(|&a| self.bodies[k].joints.iter().any(|&b| dist[a][b] <= 1));
                let joined_at_rest = segment_distance(rest_seg(i), rest_seg(k))
                    <= JOINED_AT_REST * (self.bodies[i].radius + self.bodies[k].radius);
                if !near && !joined_at_rest {
                    out.push((i, k));
                }
            }
        }
        out
    }

    /// A readable name of body `b`: the joints it spans, joined by `-`.
    pub fn body_name(&self, b: usize) -> String {
        self.bodies[b]
            .joints
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect::<Vec<_>>()
            .join("-")
    }

    fn tree_distances(&self) -> Vec<Vec<usize>> {
        let n = self.joints.len();
        let mut adj = vec![Vec::new(); n];
        for (i, j) in self.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                adj[i].push(p);
                adj[p].push(i);
            }
        }
        (0..n)
            .map(|s| {
                let mut d = vec![usize::MAX; n];
                d[s] = 0;
                let mut q = std::collections::VecDeque::from([s]);
                while let Some(u) = q.pop_front() {
                    for &v in &adj[u] {
                        if d[v] == usize::MAX {
                            d[v] = d[u] + 1;
                            q.push_back(v);
                        }
                    }
                }
                d
            })
            .collect()
    }

    /// Sum of the bodies' analytic volumes (mm^3; overlaps counted twice).
    pub fn summed_body_volume(&self) -> f64 {
        self.bodies.iter().map(Body::volume).sum()
    }

    /// Scan-converts time frame `t` on the lattice with corner at the world
    /// origin and `voxel_size` mm voxels: a voxel is occupied when its
    /// centre lies inside any body.
    ///
    /// Complexity: O(sum over bodies of the voxels in their bounding boxes).
    pub fn scan(&self, t: usize, voxel_size: f64) -> Result<PointVolume, SynthError> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(SynthError::BadParameter(format!(
                "voxel_size must be finite and > 0, got {}",
                crate::text::num(voxel_size)
            )));
        }
        let segs: Vec<_> = (0..self.bodies.len())
            .map(|b| self.body_segment(t, b))
            .collect();
        let s = voxel_size;
        // The grid is sized in floating point first, so that a tiny voxel
        // cannot overflow the integer arithmetic below, then checked against
        // the memory limit for one grid per worker thread.
        let mut span = [f64::INFINITY, f64::NEG_INFINITY];
        let mut extent = [0.0f64; 3];
        for a in 0..3 {
            let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
            for ((p, q), b) in segs.iter().zip(&self.bodies) {
                mn = mn.min(p[a].min(q[a]) - b.radius);
                mx = mx.max(p[a].max(q[a]) + b.radius);
            }
            extent[a] = if self.bodies.is_empty() {
                0.0
            } else {
                (mx - mn) / s + 3.0
            };
            span = [span[0].min(mn / s), span[1].max(mx / s)];
        }
        let cells_f = extent.iter().product::<f64>();
        if !self.bodies.is_empty() {
            let reach = span[0].abs().max(span[1].abs());
            if !(cells_f.is_finite() && reach.is_finite() && reach < i32::MAX as f64 / 2.0) {
                return Err(SynthError::BadParameter(format!(
                    "{} mm voxels are too small for this subject: its lattice indices overflow",
                    crate::text::num(s)
                )));
            }
            // Per worker: the occupancy grid (1 byte a cell) and, per occupied
            // voxel, its indices, the volume, the noisy and cropped copies
            // and the PLY bytes (about 64 bytes together).
            let occupied: f64 = segs
                .iter()
                .zip(&self.bodies)
                .map(|((p, q), b)| {
                    let r = b.radius;
                    std::f64::consts::PI * r * r * ((q - p).norm() + 4.0 / 3.0 * r)
                })
                .sum::<f64>()
                / (s * s * s);
            let bytes = cells_f + 64.0 * occupied;
            crate::limits::check(
                &format!("scanning at {} mm voxels", crate::text::num(s)),
                &[bytes.ceil() as u64, rayon::current_num_threads() as u64],
            )
            .map_err(|e| SynthError::BadParameter(e.to_string()))?;
        }
        let mut lo = [i64::MAX; 3];
        let mut hi = [i64::MIN; 3];
        let boxes: Vec<([i64; 3], [i64; 3])> = segs
            .iter()
            .zip(&self.bodies)
            .map(|((p, q), b)| {
                let l: [i64; 3] =
                    std::array::from_fn(|a| ((p[a].min(q[a]) - b.radius) / s).floor() as i64 - 1);
                let h: [i64; 3] =
                    std::array::from_fn(|a| ((p[a].max(q[a]) + b.radius) / s).ceil() as i64 + 1);
                (l, h)
            })
            .collect();
        for (l, h) in &boxes {
            for a in 0..3 {
                lo[a] = lo[a].min(l[a]);
                hi[a] = hi[a].max(h[a]);
            }
        }
        if self.bodies.is_empty() {
            return Ok(PointVolume::from_indices([0.0; 3], s, Vec::new())?);
        }
        let dims: [usize; 3] = std::array::from_fn(|a| (hi[a] - lo[a] + 1) as usize);
        let cells = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .ok_or_else(|| {
                SynthError::BadParameter(format!(
                    "scan grid {dims:?} at {} mm is too large",
                    crate::text::num(s)
                ))
            })?;
        let mut occ = vec![0u8; cells];
        for (((p, q), body), (l, h)) in segs.iter().zip(&self.bodies).zip(&boxes) {
            let axis = q - p;
            let len2 = axis.norm_squared();
            let r2 = body.radius * body.radius;
            for k in l[2]..=h[2] {
                let z = (k as f64 + 0.5) * s;
                for j in l[1]..=h[1] {
                    let y = (j as f64 + 0.5) * s;
                    let row = ((j - lo[1]) as usize + dims[1] * (k - lo[2]) as usize) * dims[0];
                    for i in l[0]..=h[0] {
                        let c = Vector3::new((i as f64 + 0.5) * s, y, z);
                        let d = c - p;
                        let tt = if len2 > 0.0 { d.dot(&axis) / len2 } else { 0.0 };
                        let inside = match body.shape {
                            Shape::Capsule => {
                                let tc = tt.clamp(0.0, 1.0);
                                (d - axis * tc).norm_squared() <= r2
                            }
                            Shape::Cylinder => {
                                (0.0..=1.0).contains(&tt) && (d - axis * tt).norm_squared() <= r2
                            }
                        };
                        if inside {
                            occ[row + (i - lo[0]) as usize] = 1;
                        }
                    }
                }
            }
        }
        let mut voxels = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    if occ[i + dims[0] * (j + dims[1] * k)] != 0 {
                        voxels.push([
                            (i as i64 + lo[0]) as i32,
                            (j as i64 + lo[1]) as i32,
                            (k as i64 + lo[2]) as i32,
                        ]);
                    }
                }
            }
        }
        Ok(PointVolume::from_indices([0.0; 3], s, voxels)?)
    }

    /// Rotates the whole subject so that its Y-up world becomes `up`.
    pub fn with_up(mut self, up: Up) -> Self {
        let r = Isometry3::from_parts(nalgebra::Translation3::identity(), up.from_y_up());
        for x in &mut self.rest {
            *x = r * *x;
        }
        for pose in &mut self.poses {
            for x in pose.iter_mut() {
                *x = r * *x;
            }
        }
        self
    }

    /// Keeps the time frames `start, start + step, ...`, at most `count` of them.
    pub fn resample(
        mut self,
        start: usize,
        step: usize,
        count: Option<usize>,
    ) -> Result<Self, SynthError> {
        if step == 0 {
            return Err(SynthError::BadParameter("frame step must be >= 1".into()));
        }
        if start >= self.poses.len() {
            return Err(SynthError::BadParameter(format!(
                "start frame {start} is past the motion's {} frames",
                self.poses.len()
            )));
        }
        let poses: Vec<_> = self.poses.drain(..).skip(start).step_by(step).collect();
        let n = count.unwrap_or(poses.len()).min(poses.len());
        self.poses = poses.into_iter().take(n).collect();
        self.fps /= step as f64;
        Ok(self)
    }
}

/// Bodies whose axes come within this multiple of their summed radii in the
/// rest pose are treated as one anatomical junction.
pub const JOINED_AT_REST: f64 = 1.25;

/// Distance between segments `(p1, q1)` and `(p2, q2)`.
pub fn segment_distance(s1: (Vector3<f64>, Vector3<f64>), s2: (Vector3<f64>, Vector3<f64>)) -> f64 {
    let (p1, q1) = s1;
    let (p2, q2) = s2;
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let eps = 1e-12;
    let (s, t);
    if a <= eps && e <= eps {
        return r.norm();
    }
    if a <= eps {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

/// Ground truth written next to a synthetic sequence (`truth.json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct GroundTruth {
    /// Subject name.
    pub subject: String,
    /// Frames per second.
    pub fps: f64,
    /// Voxel edge length (mm).
    pub voxel_size: f64,
    /// Length unit of every position: always "mm".
    pub units: String,
    /// World up axis.
    pub up: Up,
    /// Joint names, in tree order.
    pub joint_names: Vec<String>,
    /// Parent index per joint (`null` for the root).
    pub parents: Vec<Option<usize>>,
    /// Terminal joints (degree one in the undirected tree).
    pub leaves: Vec<usize>,
    /// Per-frame records.
    pub frames: Vec<TruthFrame>,
}

/// Ground truth of one frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthFrame {
    /// The PLY file of the frame (relative to the directory).
    pub file: String,
    /// World joint positions (mm), in joint order.
    pub joints: Vec<[f64; 3]>,
    /// Smallest clearance between non-neighbouring bodies (mm); see
    /// [`Subject::clearance`]; `null` when no pair of bodies is far enough
    /// apart in the tree to be compared.
    pub clearance_mm: Option<f64>,
    /// The two bodies that give `clearance_mm`.
    pub closest_bodies: Option<[String; 2]>,
    /// True when `clearance_mm` exceeds two voxels.
    pub limbs_apart: bool,
    /// Occupied voxels in the written volume.
    pub voxel_count: usize,
}

impl GroundTruth {
    /// An empty ground-truth record for `subject`.
    pub fn new(subject: &Subject, voxel_size: f64, up: Up) -> Self {
        GroundTruth {
            subject: subject.name.clone(),
            fps: subject.fps,
            voxel_size,
            units: "mm".into(),
            up,
            joint_names: subject.joints.iter().map(|j| j.name.clone()).collect(),
            parents: subject.joints.iter().map(|j| j.parent).collect(),
            leaves: subject.leaves(),
            frames: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn single(shape: Shape, axis: Vector3<f64>, r: f64, len: f64) -> Subject {
        let a = Vector3::new(3.3, 101.7, -47.1);
        let b = a + axis.normalize() * len;
        Subject {
            name: "one".into(),
            fps: 30.0,
            joints: vec![TruthJoint {
                name: "a".into(),
                parent: None,
                frame: 0,
                local: a.into(),
            }],
            bodies: vec![Body {
                frame: 0,
                a: a.into(),
                b: b.into(),
                radius: r,
                shape,
                joints: vec![0],
            }],
            poses: vec![vec![Isometry3::identity()]],
            rest: vec![Isometry3::identity()],
        }
    }

    #[test]
    fn capsule_scan_volume_within_two_percent_at_10mm() {
        for axis in [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.3, 1.0, -0.7),
            Vector3::new(1.0, 1.0, 1.0),
        ] {
            for (r, len) in [(50.0, 300.0), (40.0, 320.0), (60.0, 440.0), (125.0, 480.0)] {
                let s = single(Shape::Capsule, axis, r, len);
                let v = s.scan(0, 10.0).unwrap();
                let rel = (v.occupied_volume() - s.bodies[0].volume()).abs() / s.bodies[0].volume();
                assert!(
                    rel < 0.02,
                    "capsule r={r} L={len} axis={axis:?}: rel err {rel}"
                );
                let c = single(Shape::Cylinder, axis, r, len);
                let v = c.scan(0, 10.0).unwrap();
                let rel = (v.occupied_volume() - c.bodies[0].volume()).abs() / c.bodies[0].volume();
                assert!(rel < 0.03, "cylinder rel err {rel}");
            }
        }
    }

    #[test]
    fn segment_distance_known_cases() {
        let v = |x: f64, y: f64, z: f64| Vector3::new(x, y, z);
        assert!(
            (segment_distance(
                (v(0., 0., 0.), v(1., 0., 0.)),
                (v(0., 1., 0.), v(1., 1., 0.))
            ) - 1.0)
                .abs()
                < 1e-12
        );
        assert!(
            (segment_distance(
                (v(0., 0., 0.), v(1., 0., 0.)),
                (v(0.5, -1., 2.), v(0.5, 1., 2.))
            ) - 2.0)
                .abs()
                < 1e-12
        );
        assert!(
            (segment_distance(
                (v(0., 0., 0.), v(1., 0., 0.)),
                (v(3., 0., 0.), v(4., 0., 0.))
            ) - 2.0)
                .abs()
                < 1e-12
        );
        assert!(
            (segment_distance(
                (v(0., 0., 0.), v(0., 0., 0.)),
                (v(3., 4., 0.), v(3., 4., 0.))
            ) - 5.0)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn up_z_maps_y_to_z() {
        let s = single(Shape::Capsule, Vector3::y(), 10.0, 100.0).with_up(Up::Z);
        let (p, q) = s.body_segment(0, 0);
        let d = (q - p).normalize();
        assert!((d - Vector3::z()).norm() < 1e-12, "{d:?}");
    }
}

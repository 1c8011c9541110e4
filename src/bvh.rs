//! Biovision BVH motion files: reader and forward kinematics.
//!
//! The reader accepts what real files contain: any whitespace (tabs, spaces,
//! CRLF, LF and mixed line endings, a UTF-8 byte-order mark), any channel
//! subset and order per joint, `End Site` blocks, `Frame Time` written as
//! `.0083333`, `Frames:40` without a space.
//!
//! Conventions: a joint's local transform is `T(offset + position
//! channels) * R`, or `T(position channels) * R` on a joint whose position
//! values stay at its offset rather than at zero (the translation channels
//! that Blender's and MotionBuilder's exports write on every joint, and
//! which Blender's importer reads as the joint's translation; see
//! [`BvhJoint::positions_replace_offset`]; a root at offset zero reads alike
//! either way),
//! where `R` is the product of the rotation channels *in the order listed*,
//! e.g. `Zrotation Xrotation Yrotation` gives `R = Rz(z) * Rx(x) * Ry(y)`
//! (intrinsic rotations applied to column vectors), angles in degrees. A
//! joint's world transform is its parent's world transform times its local
//! transform.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What was wrong with a BVH file.
#[derive(Debug, Error)]
pub enum BvhError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The file is malformed.
    #[error("{path}: {problem}")]
    Format {
        /// File concerned.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

/// One BVH channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Translation along x.
    Xposition,
    /// Translation along y.
    Yposition,
    /// Translation along z.
    Zposition,
    /// Rotation about x (degrees).
    Xrotation,
    /// Rotation about y (degrees).
    Yrotation,
    /// Rotation about z (degrees).
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    /// The channel's name as written in files.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }
}

/// One joint of a BVH hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    /// Joint name.
    pub name: String,
    /// Parent joint index; `None` for the root.
    pub parent: Option<usize>,
    /// Offset from the parent joint in the parent's frame (file units).
    pub offset: [f64; 3],
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// Offset of the `End Site`, if the joint has one.
    pub end_site: Option<[f64; 3]>,
    /// Index of this joint's first channel in a motion row.
    pub channel_start: usize,
    /// Whether the joint's position channels give its translation from the
    /// parent (they replace `offset`, as Blender and MotionBuilder write
    /// them on every joint) rather than a displacement added to `offset`.
    /// Decided per joint from the motion when the file is read: the
    /// translation is the reading under which the values stay nearer the
    /// offset ([`Bvh::parse`]).
    pub positions_replace_offset: bool,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// Joints in file order (parents before children).
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Channel values, `frame_count * channel_count`, row-major.
    pub motion: Vec<f64>,
    /// Number of frames.
    pub frame_count: usize,
}

/// Whitespace-separated words of the text, with the byte position reached.
struct Words<'a> {
    text: &'a str,
    pos: usize,
}

impl<'a> Words<'a> {
    fn span(&self) -> Option<(usize, usize)> {
        let b = self.text.as_bytes();
        let mut i = self.pos;
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i == b.len() {
            return None;
        }
        let mut j = i;
        while j < b.len() && !b[j].is_ascii_whitespace() {
            j += 1;
        }
        Some((i, j))
    }
    fn peek(&self) -> Option<&'a str> {
        self.span().map(|(i, j)| &self.text[i..j])
    }
    fn next(&mut self) -> Option<&'a str> {
        let (i, j) = self.span()?;
        self.pos = j;
        Some(&self.text[i..j])
    }
}

struct Tokens<'a> {
    path: &'a Path,
    words: Words<'a>,
}

impl<'a> Tokens<'a> {
    fn err(&self, problem: impl Into<String>) -> BvhError {
        BvhError::Format {
            path: self.path.to_path_buf(),
            problem: problem.into(),
        }
    }
    fn next(&mut self, what: &str) -> Result<&'a str, BvhError> {
        self.words
            .next()
            .ok_or_else(|| self.err(format!("file ends where {what} was expected")))
    }
    fn expect(&mut self, word: &str) -> Result<(), BvhError> {
        let w = self.next(&format!("'{word}'"))?;
        if w.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            Err(self.err(format!("expected '{word}', found '{w}'")))
        }
    }
    fn number(&mut self, what: &str) -> Result<f64, BvhError> {
        let w = self.next(what)?;
        let v: f64 = w
            .parse()
            .map_err(|_| self.err(format!("{what}: '{w}' is not a number")))?;
        if !v.is_finite() {
            return Err(self.err(format!("{what}: '{w}' is not finite")));
        }
        Ok(v)
    }
    /// The number after `label` (`Frames:`), written as the next word or
    /// run on to the label (`Frames:40`).
    fn labelled_number(&mut self, label: &str, what: &str) -> Result<f64, BvhError> {
        let w = self.next(&format!("'{label}'"))?;
        let rest = match w.get(..label.len()) {
            Some(head) if head.eq_ignore_ascii_case(label) => &w[label.len()..],
            _ => return Err(self.err(format!("expected '{label}', found '{w}'"))),
        };
        if rest.is_empty() {
            return self.number(what);
        }
        let v: f64 = rest
            .parse()
            .map_err(|_| self.err(format!("{what}: '{rest}' is not a number")))?;
        if !v.is_finite() {
            return Err(self.err(format!("{what}: '{rest}' is not finite")));
        }
        Ok(v)
    }
    fn vec3(&mut self, what: &str) -> Result<[f64; 3], BvhError> {
        Ok([self.number(what)?, self.number(what)?, self.number(what)?])
    }
}

/// The BVH's `Zrotation Yrotation Xrotation` angles `[z, y, x]` (degrees)
/// of `q`, with `q = Rz(z) Ry(y) Rx(x)`.
///
/// From the matrix `R` of `q`: `y = atan2(-r20, hypot(r00, r10))`,
/// `z = atan2(r10, r00)`, `x = atan2(r21, r22)`. In gimbal lock
/// (`|y| = 90°`, `cos y < 1e-9`) only `z ∓ x` is defined: `x = 0` and
/// `z = atan2(-r01, r11)`. (nalgebra's `euler_angles` returns a rotation
/// 180° away from `q` close to that lock, so it is not used.)
pub fn euler_zyx_degrees(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let r = q.to_rotation_matrix().into_inner();
    let c = r[(0, 0)].hypot(r[(1, 0)]);
    let y = (-r[(2, 0)]).atan2(c);
    let (z, x) = if c > 1e-9 {
        (r[(1, 0)].atan2(r[(0, 0)]), r[(2, 1)].atan2(r[(2, 2)]))
    } else {
        ((-r[(0, 1)]).atan2(r[(1, 1)]), 0.0)
    };
    [z.to_degrees(), y.to_degrees(), x.to_degrees()]
}

/// Most frames a BVH file may declare (about 23 hours at 120 fps).
pub const MAX_FRAMES: usize = 10_000_000;

impl Bvh {
    /// Reads and parses a BVH file.
    pub fn read(path: &Path) -> Result<Self, BvhError> {
        let bytes = std::fs::read(path).map_err(|source| BvhError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let text = String::from_utf8_lossy(&bytes);
        Self::parse(path, &text)
    }

    /// Parses BVH text; `path` only names the source in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, BvhError> {
        // A byte-order mark, as Windows tools write one.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut t = Tokens {
            path,
            words: Words { text, pos: 0 },
        };
        t.expect("HIERARCHY")?;
        t.expect("ROOT")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut channel_count = 0usize;
        let root_name = t.next("the root's name")?.to_string();
        // Stack of open joints; `None` marks an open End Site block.
        let mut stack: Vec<Option<usize>> = Vec::new();
        let mut pending: Option<(String, Option<usize>)> = Some((root_name, None));
        loop {
            if let Some((name, parent)) = pending.take() {
                t.expect("{")?;
                t.expect("OFFSET")?;
                let offset = t.vec3(&format!("OFFSET of joint '{name}'"))?;
                let mut channels = Vec::new();
                if t.words
                    .peek()
                    .is_some_and(|w: &str| w.eq_ignore_ascii_case("CHANNELS"))
                {
                    t.next("CHANNELS")?;
                    let n = t.number(&format!("channel count of joint '{name}'"))?;
                    if !((0.0..=6.0).contains(&n) && n.fract() == 0.0) {
                        return Err(t.err(format!(
                            "joint '{name}' declares {n} channels; 0 to 6 allowed"
                        )));
                    }
                    for _ in 0..n as usize {
                        let w = t.next("a channel name")?;
                        channels.push(Channel::parse(w).ok_or_else(|| {
                            t.err(format!("joint '{name}': unknown channel '{w}'"))
                        })?);
                    }
                }
                let idx = joints.len();
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset,
                    channel_start: channel_count,
                    channels,
                    end_site: None,
                    positions_replace_offset: false,
                });
                channel_count += joints[idx].channels.len();
                stack.push(Some(idx));
            }
            let w = t.next("a joint, End Site or '}'")?;
            if w == "}" {
                stack.pop();
                if stack.is_empty() {
                    break;
                }
                continue;
            }
            let Some(Some(current)) = stack.last().copied() else {
                return Err(t.err(format!("unexpected '{w}' inside an End Site")));
            };
            if w.eq_ignore_ascii_case("JOINT") {
                let name = t.next("a joint name")?.to_string();
                pending = Some((name, Some(current)));
            } else if w.eq_ignore_ascii_case("End") {
                t.expect("Site")?;
                t.expect("{")?;
                t.expect("OFFSET")?;
                let off = t.vec3("End Site OFFSET")?;
                t.expect("}")?;
                if joints[current].end_site.is_some() {
                    return Err(t.err(format!(
                        "joint '{}' has two End Sites",
                        joints[current].name
                    )));
                }
                joints[current].end_site = Some(off);
            } else {
                return Err(t.err(format!("expected JOINT, End Site or '}}', found '{w}'")));
            }
        }
        let w = t.next("MOTION")?;
        if w.eq_ignore_ascii_case("ROOT") {
            return Err(t.err("more than one ROOT is not supported"));
        }
        if !w.eq_ignore_ascii_case("MOTION") {
            return Err(t.err(format!("expected 'MOTION', found '{w}'")));
        }
        let frames = t.labelled_number("Frames:", "frame count")?;
        if !(frames >= 0.0 && frames.fract() == 0.0) {
            return Err(t.err(format!("frame count {frames} is not a whole number")));
        }
        t.expect("Frame")?;
        let frame_time = t.labelled_number("Time:", "Frame Time")?;
        // 1 µs to 10000 s a frame: what a capture can mean, and what the
        // writer's 8 decimals keep.
        if !(1e-6..=1e4).contains(&frame_time) {
            return Err(t.err(format!(
                "Frame Time must be between 1e-6 and 10000 s, got {}",
                crate::text::num(frame_time)
            )));
        }
        if channel_count == 0 {
            return Err(t.err("the hierarchy declares no channels, so there is no motion to read"));
        }
        if frames > MAX_FRAMES as f64 {
            return Err(t.err(format!(
                "{} frames is more than the limit of {MAX_FRAMES}",
                crate::text::num(frames)
            )));
        }
        let frame_count = frames as usize;
        let total = frame_count
            .checked_mul(channel_count)
            .filter(|&n| n <= text.len())
            .ok_or_else(|| {
                t.err(format!(
                    "{frame_count} frames of {channel_count} channels cannot fit in the file"
                ))
            })?;
        crate::limits::check("the BVH motion", &[total as u64, 8])
            .map_err(|e| t.err(e.to_string()))?;
        // Frame rows are lines: each holds exactly one value per channel, so
        // a row with a value too many or too few is an error, not a shift of
        // every later frame.
        let rest = &text[t.words.pos..];
        let rest = match rest.split_once('\n') {
            Some((head, tail)) if head.trim().is_empty() => tail,
            // Values on the Frame Time line itself are the first row.
            _ => rest,
        };
        let mut motion = Vec::with_capacity(total);
        let mut rows = 0usize;
        let mut lines = rest
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .peekable();
        while let Some(line) = lines.next() {
            if rows == frame_count {
                return Err(t.err(format!(
                    "MOTION holds more rows than the {frame_count} frames it declares"
                )));
            }
            let before = motion.len();
            for v in line.split_ascii_whitespace() {
                let x: f64 = v.parse().map_err(|_| {
                    t.err(format!(
                        "frame {rows}: '{}' is not a number",
                        crate::text::escape(v)
                    ))
                })?;
                if !x.is_finite() {
                    return Err(t.err(format!(
                        "frame {rows}: '{}' is not finite",
                        crate::text::escape(v)
                    )));
                }
                if motion.len() - before == channel_count {
                    return Err(t.err(format!(
                        "frame {rows} holds more than the {channel_count} values of the hierarchy's channels"
                    )));
                }
                motion.push(x);
            }
            let got = motion.len() - before;
            if got < channel_count && lines.peek().is_none() {
                return Err(t.err(format!(
                    "MOTION is truncated: frame {rows} holds {got} of {channel_count} values"
                )));
            }
            if got != channel_count {
                return Err(t.err(format!(
                    "frame {rows} holds {got} values, not the {channel_count} of the hierarchy's channels"
                )));
            }
            rows += 1;
        }
        if rows < frame_count {
            return Err(t.err(format!(
                "MOTION holds {rows} of {frame_count} frames (truncated)"
            )));
        }
        // Position channels on a joint are read one of two ways in files in
        // the wild: as the joint's translation from its parent (Blender's
        // and MotionBuilder's exports put them on every joint, their values
        // at the offset plus any motion), or as a displacement added to the
        // offset (zeros at rest). Per joint, the reading under which the
        // values stay nearer the offset, on average over the frames, is
        // the one the file was written with (a root whose offset is zero
        // reads alike either way).
        for j in joints.iter_mut() {
            let comps: Vec<(usize, usize)> = j
                .channels
                .iter()
                .enumerate()
                .filter_map(|(k, c)| match c {
                    Channel::Xposition => Some((k, 0)),
                    Channel::Yposition => Some((k, 1)),
                    Channel::Zposition => Some((k, 2)),
                    _ => None,
                })
                .collect();
            if comps.is_empty() || frame_count == 0 {
                continue;
            }
            let (mut as_translation, mut as_displacement) = (0.0, 0.0);
            for f in 0..frame_count {
                let row = &motion[f * channel_count + j.channel_start..];
                let (mut dt, mut dd) = (0.0, 0.0);
                for &(k, axis) in &comps {
                    dt += (row[k] - j.offset[axis]).powi(2);
                    dd += row[k].powi(2);
                }
                as_translation += dt.sqrt();
                as_displacement += dd.sqrt();
            }
            j.positions_replace_offset = as_translation < as_displacement;
        }
        Ok(Bvh {
            joints,
            frame_time,
            motion,
            frame_count,
        })
    }

    /// Total channels per frame.
    pub fn channel_count(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Channel values of frame `f`.
    pub fn frame(&self, f: usize) -> &[f64] {
        let c = self.channel_count();
        &self.motion[f * c..(f + 1) * c]
    }

    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Local transform of joint `j` in frame `f`: `T(offset + p) * R`, or
    /// `T(p) * R` where the position channels replace the offset.
    pub fn local_transform(&self, j: usize, f: usize) -> Isometry3<f64> {
        let joint = &self.joints[j];
        let row = &self.frame(f)[joint.channel_start..joint.channel_start + joint.channels.len()];
        let mut t = Vector3::from(joint.offset);
        let mut r = UnitQuaternion::identity();
        let keep = if joint.positions_replace_offset {
            0.0
        } else {
            1.0
        };
        for (c, &v) in joint.channels.iter().zip(row) {
            match c {
                Channel::Xposition => t.x = keep * t.x + v,
                Channel::Yposition => t.y = keep * t.y + v,
                Channel::Zposition => t.z = keep * t.z + v,
                Channel::Xrotation => {
                    r *= UnitQuaternion::from_axis_angle(&Vector3::x_axis(), v.to_radians())
                }
                Channel::Yrotation => {
                    r *= UnitQuaternion::from_axis_angle(&Vector3::y_axis(), v.to_radians())
                }
                Channel::Zrotation => {
                    r *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), v.to_radians())
                }
            }
        }
        Isometry3::from_parts(Translation3::from(t), r)
    }

    /// World transforms of every joint in frame `f` (file units).
    pub fn world_transforms(&self, f: usize) -> Vec<Isometry3<f64>> {
        let mut out: Vec<Isometry3<f64>> = Vec::with_capacity(self.joints.len());
        for j in 0..self.joints.len() {
            let local = self.local_transform(j, f);
            let world = match self.joints[j].parent {
                Some(p) => out[p] * local,
                None => local,
            };
            out.push(world);
        }
        out
    }

    /// World positions of every joint in frame `f` (file units).
    pub fn world_positions(&self, f: usize) -> Vec<[f64; 3]> {
        self.world_transforms(f)
            .iter()
            .map(|w| w.translation.vector.into())
            .collect()
    }

    /// Positions of the joints in the rest pose (all channels zero).
    pub fn rest_positions(&self) -> Vec<[f64; 3]> {
        let mut out: Vec<[f64; 3]> = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let p = match j.parent {
                Some(p) => std::array::from_fn(|a| out[p][a] + j.offset[a]),
                None => j.offset,
            };
            out.push(p);
        }
        out
    }

    /// The same motion in a Y-up world, from a Z-up file: the world turned
    /// by `C`, a quarter turn about X taking +Z to +Y (`C (x, y, z) = (x, z,
    /// -y)`). Every transform becomes `C W C^T`: offsets and End Sites are
    /// turned, and each channel is relabelled in place, so the order of a
    /// joint's rotations is kept (`C Rz(a) C^T = Ry(a)`, `C Ry(a) C^T =
    /// Rz(-a)`, `C Rx(a) C^T = Rx(a)`; `Yposition` becomes a negated
    /// `Zposition`, `Zposition` a `Yposition`).
    pub fn z_up_to_y_up(&self) -> Bvh {
        let turn = |v: [f64; 3]| [v[0], v[2], -v[1]];
        let mut out = self.clone();
        let channel_count = self.joints.iter().map(|j| j.channels.len()).sum::<usize>();
        for j in out.joints.iter_mut() {
            j.offset = turn(j.offset);
            j.end_site = j.end_site.map(turn);
            for (k, c) in j.channels.iter_mut().enumerate() {
                let (label, negate) = match c {
                    Channel::Xposition => (Channel::Xposition, false),
                    Channel::Yposition => (Channel::Zposition, true),
                    Channel::Zposition => (Channel::Yposition, false),
                    Channel::Xrotation => (Channel::Xrotation, false),
                    Channel::Yrotation => (Channel::Zrotation, true),
                    Channel::Zrotation => (Channel::Yrotation, false),
                };
                *c = label;
                if negate {
                    for f in 0..out.frame_count {
                        let v = &mut out.motion[f * channel_count + j.channel_start + k];
                        *v = -*v;
                    }
                }
            }
        }
        out
    }
}

/// Writing: a [`crate::sequence::motion::Motion`] as BVH.
///
/// Layout: one `ROOT root` with `Xposition Yposition Zposition Zrotation
/// Yrotation Xrotation`, every other joint `Zrotation Yrotation Xrotation`
/// (intrinsic, `R = Rz * Ry * Rx`, degrees, relative to the parent's frame),
/// root OFFSET 0 0 0, an End Site of non-zero length on every leaf, joints
/// in depth-first order, `.` decimals. Lengths are divided by `mm_per_unit`.
impl Bvh {
    /// Builds the BVH of `motion` with lengths in units of `mm_per_unit` mm.
    pub fn from_motion(motion: &crate::sequence::motion::Motion, mm_per_unit: f64) -> Bvh {
        let nj = motion.joints.len();
        let mut children = vec![Vec::new(); nj];
        for (j, mj) in motion.joints.iter().enumerate() {
            if let Some(p) = mj.parent {
                children[p].push(j);
            }
        }
        // Depth-first order.
        let mut order = Vec::with_capacity(nj);
        let mut stack = vec![0usize];
        while let Some(j) = stack.pop() {
            order.push(j);
            for &c in children[j].iter().rev() {
                stack.push(c);
            }
        }
        let mut index_of = vec![0usize; nj];
        for (i, &j) in order.iter().enumerate() {
            index_of[j] = i;
        }
        let rot = [Channel::Zrotation, Channel::Yrotation, Channel::Xrotation];
        let mut joints = Vec::with_capacity(nj);
        let mut channel_start = 0;
        for &j in &order {
            let mj = &motion.joints[j];
            let channels: Vec<Channel> = if mj.parent.is_none() {
                vec![
                    Channel::Xposition,
                    Channel::Yposition,
                    Channel::Zposition,
                    rot[0],
                    rot[1],
                    rot[2],
                ]
            } else {
                rot.to_vec()
            };
            let offset = if mj.parent.is_none() {
                [0.0; 3]
            } else {
                mj.offset.map(|v| v / mm_per_unit)
            };
            let end_site = if children[j].is_empty() {
                let e = mj.end_site.unwrap_or([0.0, 10.0, 0.0]);
                let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
                // Never zero length: importers drop zero-length End Sites.
                Some(if n > 1e-6 {
                    e.map(|v| v / mm_per_unit)
                } else {
                    [0.0, 1.0 / mm_per_unit, 0.0]
                })
            } else {
                None
            };
            joints.push(BvhJoint {
                name: mj.name.clone(),
                parent: mj.parent.map(|p| index_of[p]),
                offset,
                channels: channels.clone(),
                end_site,
                channel_start,
                positions_replace_offset: false,
            });
            channel_start += channels.len();
        }
        let nt = motion.frame_count();
        let mut motion_data = Vec::with_capacity(nt * channel_start);
        let mut prev: Vec<[f64; 3]> = vec![[0.0; 3]; nj];
        for t in 0..nt {
            for (i, &j) in order.iter().enumerate() {
                if motion.joints[j].parent.is_none() {
                    motion_data.extend(motion.root_positions[t].map(|v| v / mm_per_unit));
                }
                let mut e = euler_zyx_degrees(&motion.rotations[t][j]);
                if t > 0 {
                    // Unwrap: stay within 180 degrees of the previous frame.
                    for (k, v) in e.iter_mut().enumerate() {
                        while *v - prev[i][k] > 180.0 {
                            *v -= 360.0;
                        }
                        while *v - prev[i][k] < -180.0 {
                            *v += 360.0;
                        }
                    }
                }
                prev[i] = e;
                motion_data.extend(e);
            }
        }
        Bvh {
            joints,
            frame_time: 1.0 / motion.fps,
            motion: motion_data,
            frame_count: nt,
        }
    }

    /// The file text.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::from("HIERARCHY\n");
        let n = self.joints.len();
        let mut children = vec![Vec::new(); n];
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                children[p].push(j);
            }
        }
        fn num(v: f64) -> String {
            let v = if v.abs() < 5e-7 { 0.0 } else { v };
            format!("{v:.6}")
        }
        fn write_joint(s: &mut String, b: &Bvh, children: &[Vec<usize>], j: usize, depth: usize) {
            let ind = "\t".repeat(depth);
            let joint = &b.joints[j];
            let kw = if joint.parent.is_none() {
                "ROOT"
            } else {
                "JOINT"
            };
            let _ = writeln!(s, "{ind}{kw} {}", joint.name);
            let _ = writeln!(s, "{ind}{{");
            let o = joint.offset;
            let _ = writeln!(s, "{ind}\tOFFSET {} {} {}", num(o[0]), num(o[1]), num(o[2]));
            let names: Vec<&str> = joint.channels.iter().map(|c| c.name()).collect();
            let _ = writeln!(s, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
            for &c in &children[j] {
                write_joint(s, b, children, c, depth + 1);
            }
            if let Some(e) = joint.end_site {
                let _ = writeln!(
                    s,
                    "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {} {} {}\n{ind}\t}}",
                    num(e[0]),
                    num(e[1]),
                    num(e[2])
                );
            }
            let _ = writeln!(s, "{ind}}}");
        }
        write_joint(&mut s, self, &children, 0, 0);
        let _ = writeln!(
            s,
            "MOTION\nFrames: {}\nFrame Time: {:.8}",
            self.frame_count, self.frame_time
        );
        let c = self.channel_count();
        for t in 0..self.frame_count {
            let row: Vec<String> = self.motion[t * c..(t + 1) * c]
                .iter()
                .map(|&v| num(v))
                .collect();
            s.push_str(&row.join(" "));
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINK: &str = "HIERARCHY\r\nROOT base\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\
        \tJOINT elbow\n\t{\n\t\tOFFSET 0 10 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n\t}\n}\n\
        MOTION\r\nFrames: 2\nFrame Time: .0333333\n1 2 3 0 0 0 0 0 0\r\n0 0 0 90 0 0 -90 0 0\n";

    #[test]
    fn two_link_arm_known_positions() {
        let b = Bvh::parse(Path::new("arm.bvh"), TWO_LINK).unwrap();
        assert_eq!(b.joints.len(), 2);
        assert_eq!(b.frame_count, 2);
        assert!((b.frame_time - 0.0333333).abs() < 1e-12);
        let p = b.world_positions(0);
        assert_eq!(p[0], [1.0, 2.0, 3.0]);
        assert!((p[1][1] - 12.0).abs() < 1e-12);
        // Frame 1: base rotated +90 about z sends +y to -x; elbow -90 brings the
        // end site back to +y direction.
        let w = b.world_transforms(1);
        let elbow = w[1].translation.vector;
        assert!((elbow - Vector3::new(-10.0, 0.0, 0.0)).norm() < 1e-9);
        let end = w[1] * nalgebra::Point3::from(Vector3::new(0.0, 5.0, 0.0));
        assert!((end.coords - Vector3::new(-10.0, 5.0, 0.0)).norm() < 1e-9);
    }

    /// Position channels on every joint, as Blender and MotionBuilder
    /// write them (the child's values at its offset, moving by 1 in frame
    /// 1), read as the joint's translation; the same file with the values
    /// written as displacements (zeros at rest) reads the same.
    #[test]
    fn position_channels_on_every_joint_read_as_translation_or_displacement() {
        let file = |child: [&str; 2]| {
            format!(
                "HIERARCHY\nROOT base\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\
                 \tJOINT elbow\n\t{{\n\t\tOFFSET 0 10 0\n\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\
                 \t\tEnd Site\n\t\t{{\n\t\t\tOFFSET 0 5 0\n\t\t}}\n\t}}\n}}\n\
                 MOTION\nFrames: 2\nFrame Time: .0333333\n1 2 3 0 0 0 {} 0 0 0\n1 2 3 0 0 0 {} 0 0 0\n",
                child[0], child[1]
            )
        };
        for (text, replaces) in [
            (file(["0 10 0", "1 10 0"]), true),
            (file(["0 0 0", "1 0 0"]), false),
        ] {
            let b = Bvh::parse(Path::new("arm.bvh"), &text).unwrap();
            assert_eq!(b.joints[1].positions_replace_offset, replaces);
            assert!(!b.joints[0].positions_replace_offset);
            let p = b.world_positions(0);
            assert!(
                (Vector3::from(p[1]) - Vector3::new(1.0, 12.0, 3.0)).norm() < 1e-12,
                "{p:?}"
            );
            let p = b.world_positions(1);
            assert!(
                (Vector3::from(p[1]) - Vector3::new(2.0, 12.0, 3.0)).norm() < 1e-12,
                "{p:?}"
            );
        }
    }

    /// A byte-order mark and labels run on to their numbers, as some
    /// Windows tools write them, read as the plain file.
    #[test]
    fn a_byte_order_mark_and_run_on_labels_read_as_the_plain_file() {
        let plain = Bvh::parse(Path::new("arm.bvh"), TWO_LINK).unwrap();
        let odd = format!(
            "\u{feff}{}",
            TWO_LINK
                .replace("Frames: 2", "Frames:2")
                .replace("Frame Time: .0333333", "Frame Time:.0333333")
        );
        assert_eq!(Bvh::parse(Path::new("arm.bvh"), &odd).unwrap(), plain);
        let bad = TWO_LINK.replace("Frames: 2", "Frames:two");
        let e = Bvh::parse(Path::new("arm.bvh"), &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame count: 'two' is not a number"), "{e}");
    }

    #[test]
    fn rotation_order_is_as_listed() {
        // Z then X (intrinsic): Rz(90) * Rx(90) applied to +y.
        let txt = "HIERARCHY ROOT a { OFFSET 0 0 0 CHANNELS 3 Zrotation Xrotation Yrotation \
                   JOINT b { OFFSET 0 1 0 End Site { OFFSET 0 1 0 } } } MOTION Frames: 1 Frame Time: 0.1 90 90 0";
        let txt = txt.replace(
            "JOINT b { OFFSET 0 1 0",
            "JOINT b { OFFSET 0 1 0 CHANNELS 0",
        );
        let b = Bvh::parse(Path::new("x"), &txt).unwrap();
        let p = b.world_positions(0)[1];
        // Rx(90) y -> z ; Rz(90) z -> z.
        assert!(
            (Vector3::from(p) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-9,
            "{p:?}"
        );
    }

    #[test]
    fn truncated_and_corrupt_files_fail_clearly() {
        let cut = &TWO_LINK[..TWO_LINK.len() - 8];
        let e = Bvh::parse(Path::new("a.bvh"), cut).unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("a.bvh"), "{e}");
        for n in (0..TWO_LINK.len()).step_by(7) {
            let _ = Bvh::parse(Path::new("a.bvh"), &TWO_LINK[..n]);
        }
        let bad = TWO_LINK.replace(
            "Zrotation Xrotation Yrotation\n\t\tEnd",
            "Zrotation Qrotation Yrotation\n\t\tEnd",
        );
        assert!(Bvh::parse(Path::new("a"), &bad)
            .unwrap_err()
            .to_string()
            .contains("Qrotation"));
        let nan = TWO_LINK.replace("-90 0 0\n", "nan 0 0\n");
        assert!(Bvh::parse(Path::new("a"), &nan).is_err());
        // A row with one value too many is refused, not shifted into the next frame.
        let extra = TWO_LINK.replace("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0 0 7");
        let e = Bvh::parse(Path::new("a"), &extra).unwrap_err().to_string();
        assert!(e.contains("frame 0 holds more than the 9 values"), "{e}");
        let short = TWO_LINK.replace("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0");
        let e = Bvh::parse(Path::new("a"), &short).unwrap_err().to_string();
        assert!(e.contains("frame 0 holds 8 values, not the 9"), "{e}");
        let more = format!("{TWO_LINK}0 0 0 0 0 0 0 0 0\n");
        let e = Bvh::parse(Path::new("a"), &more).unwrap_err().to_string();
        assert!(e.contains("more rows than the 2 frames"), "{e}");
        // Found by fuzzing: a frame time too small for the writer to keep.
        for ft in ["1e-12", "0", "-1", "1e300"] {
            let odd = TWO_LINK.replace("Frame Time: .0333333", &format!("Frame Time: {ft}"));
            let e = Bvh::parse(Path::new("a"), &odd).unwrap_err().to_string();
            assert!(e.contains("Frame Time must be between"), "{e}");
        }
    }

    #[test]
    fn euler_angles_hold_close_to_gimbal_lock() {
        // nalgebra's euler_angles() gives (0, 90°, 180°) here: 180° off.
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            0.7071067785716071,
            6.0811874482424866e-5,
            0.7071067785716071,
            -6.0811874482424866e-5,
        ));
        for q in [
            q,
            q.inverse(),
            UnitQuaternion::from_euler_angles(0.3, -std::f64::consts::FRAC_PI_2, 1.2),
        ] {
            let [z, y, x] = euler_zyx_degrees(&q);
            let back = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), z.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), y.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), x.to_radians());
            assert!(back.angle_to(&q) < 1e-7, "{} rad off", back.angle_to(&q));
        }
    }

    #[test]
    fn declared_sizes_are_bounded_before_allocation() {
        // No channels at all but ten trillion frames: refused, not allocated.
        let no_channels = "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 0\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 10000000000000\nFrame Time: 0.01\n";
        let e = Bvh::parse(Path::new("a"), no_channels)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no channels"), "{e}");
        let huge = TWO_LINK.replace("Frames: 2", "Frames: 10000000000000");
        let e = Bvh::parse(Path::new("a"), &huge).unwrap_err().to_string();
        assert!(e.contains("more than the limit"), "{e}");
        let big = TWO_LINK.replace("Frames: 2", "Frames: 1000000");
        let e = Bvh::parse(Path::new("a"), &big).unwrap_err().to_string();
        assert!(e.contains("cannot fit in the file"), "{e}");
    }
}

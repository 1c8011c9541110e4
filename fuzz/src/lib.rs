//! Structure-aware generators for the fuzz targets: each renders an
//! `arbitrary` description into the text of a file format, with the counts
//! and sizes the fuzzer picks (including absurd ones), so that the readers'
//! size checks are reached and not only their first syntax error.

use arbitrary::Arbitrary;
use std::fmt::Write as _;

/// A number as a header may spell it: small, huge, negative or not a number.
#[derive(Arbitrary, Debug, Clone, Copy)]
pub enum Count {
    Small(u8),
    Any(u64),
    Negative(i32),
    Float(f64),
    Word,
}

impl Count {
    pub fn text(self) -> String {
        match self {
            Count::Small(n) => n.to_string(),
            Count::Any(n) => n.to_string(),
            Count::Negative(n) => (-(n.unsigned_abs() as i64)).to_string(),
            Count::Float(x) => format!("{x}"),
            Count::Word => "many".into(),
        }
    }
}

/// One BVH joint of a generated hierarchy.
#[derive(Arbitrary, Debug)]
pub struct BvhJointSpec {
    pub parent_pick: u8,
    pub channels: Count,
    pub channel_names: Vec<u8>,
    pub offset: [f32; 3],
    pub end_site: bool,
}

/// A whole generated BVH file.
#[derive(Arbitrary, Debug)]
pub struct BvhSpec {
    pub joints: Vec<BvhJointSpec>,
    pub frames: Count,
    pub frame_time: f64,
    pub rows: Vec<Vec<f32>>,
    pub tail: Vec<u8>,
}

const CHANNELS: [&str; 7] = [
    "Xposition",
    "Yposition",
    "Zposition",
    "Xrotation",
    "Yrotation",
    "Zrotation",
    "Wrotation",
];

impl BvhSpec {
    pub fn render(&self) -> String {
        let joints = &self.joints[..self.joints.len().min(24)];
        let mut s = String::from("HIERARCHY\n");
        // Children of joint k are the later joints whose pick lands on k.
        fn emit(s: &mut String, joints: &[BvhJointSpec], k: usize, depth: usize) {
            let j = &joints[k];
            let pad = "  ".repeat(depth);
            let kw = if k == 0 { "ROOT" } else { "JOINT" };
            let _ = writeln!(s, "{pad}{kw} j{k}\n{pad}{{");
            let _ = writeln!(
                s,
                "{pad}  OFFSET {} {} {}",
                j.offset[0], j.offset[1], j.offset[2]
            );
            let _ = write!(s, "{pad}  CHANNELS {}", j.channels.text());
            for &c in j.channel_names.iter().take(8) {
                let _ = write!(s, " {}", CHANNELS[c as usize % CHANNELS.len()]);
            }
            s.push('\n');
            for c in (k + 1)..joints.len() {
                if joints[c].parent_pick as usize % c == k {
                    emit(s, joints, c, depth + 1);
                }
            }
            if j.end_site {
                let _ = writeln!(
                    s,
                    "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0 1 0\n{pad}  }}"
                );
            }
            let _ = writeln!(s, "{pad}}}");
        }
        if !joints.is_empty() {
            emit(&mut s, joints, 0, 0);
        }
        let _ = writeln!(
            s,
            "MOTION\nFrames: {}\nFrame Time: {}",
            self.frames.text(),
            self.frame_time
        );
        for row in self.rows.iter().take(64) {
            let vals: Vec<String> = row.iter().take(64).map(|v| v.to_string()).collect();
            let _ = writeln!(s, "{}", vals.join(" "));
        }
        s.push_str(&String::from_utf8_lossy(&self.tail));
        s
    }
}

/// A PLY header with fuzzer-chosen element counts and property types.
#[derive(Arbitrary, Debug)]
pub struct PlySpec {
    pub format: u8,
    pub vertex_count: Count,
    pub properties: Vec<(u8, u8)>,
    pub voxel_size: Option<Count>,
    pub extra_elements: Vec<(Count, u8)>,
    pub body: Vec<u8>,
}

const TYPES: [&str; 10] = [
    "float",
    "double",
    "uchar",
    "int",
    "uint",
    "short",
    "float32",
    "float64",
    "list uchar int",
    "bogus",
];
const NAMES: [&str; 5] = ["x", "y", "z", "red", "vertex_indices"];

impl PlySpec {
    pub fn render(&self) -> Vec<u8> {
        let fmt = [
            "ascii",
            "binary_little_endian",
            "binary_big_endian",
            "other",
        ][self.format as usize % 4];
        let mut s = format!("ply\nformat {fmt} 1.0\n");
        if let Some(v) = self.voxel_size {
            let _ = writeln!(s, "comment voxel_size {}", v.text());
        }
        let _ = writeln!(s, "element vertex {}", self.vertex_count.text());
        for &(t, n) in self.properties.iter().take(12) {
            let _ = writeln!(
                s,
                "property {} {}",
                TYPES[t as usize % TYPES.len()],
                NAMES[n as usize % NAMES.len()]
            );
        }
        for &(c, t) in self.extra_elements.iter().take(3) {
            let _ = writeln!(
                s,
                "element face {}\nproperty {} vertex_indices",
                c.text(),
                TYPES[t as usize % TYPES.len()]
            );
        }
        s.push_str("end_header\n");
        let mut out = s.into_bytes();
        out.extend_from_slice(&self.body);
        out
    }
}

/// One `!!opencv-matrix` entry or plain number of a FileStorage file.
#[derive(Arbitrary, Debug)]
pub struct YamlEntry {
    pub kind: u8,
    pub camera: u8,
    pub rows: Count,
    pub cols: Count,
    pub data: Vec<f64>,
    pub empty_data: bool,
}

/// An EasyMocap intri/extri pair.
#[derive(Arbitrary, Debug)]
pub struct EasyMocapSpec {
    pub names: Vec<u8>,
    pub intri: Vec<YamlEntry>,
    pub extri: Vec<YamlEntry>,
}

const INTRI_KEYS: [&str; 4] = ["K", "dist", "H", "W"];
const EXTRI_KEYS: [&str; 3] = ["R", "Rot", "T"];

fn render_yaml(names: &[u8], entries: &[YamlEntry], keys: &[&str]) -> String {
    let mut s = String::from("%YAML:1.0\n---\nnames:\n");
    for n in names.iter().take(4) {
        let _ = writeln!(s, "   - \"{}\"", n % 4);
    }
    for e in entries.iter().take(16) {
        let key = keys[e.kind as usize % keys.len()];
        if e.kind >= 200 {
            let _ = writeln!(
                s,
                "{key}_{}: {}",
                e.camera % 4,
                e.data.first().copied().unwrap_or(0.0)
            );
            continue;
        }
        let _ = writeln!(
            s,
            "{key}_{}: !!opencv-matrix\n   rows: {}\n   cols: {}\n   dt: d",
            e.camera % 4,
            e.rows.text(),
            e.cols.text()
        );
        if e.empty_data {
            s.push_str("   data: [ ]\n");
        } else {
            let vals: Vec<String> = e.data.iter().take(20).map(|v| v.to_string()).collect();
            let _ = writeln!(s, "   data: [ {} ]", vals.join(", "));
        }
    }
    s
}

impl EasyMocapSpec {
    pub fn render(&self) -> (String, String) {
        (
            render_yaml(&self.names, &self.intri, &INTRI_KEYS),
            render_yaml(&self.names, &self.extri, &EXTRI_KEYS),
        )
    }
}

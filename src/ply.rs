//! PLY point clouds of occupied voxel centres.
//!
//! Reads `ascii`, `binary_little_endian` and `binary_big_endian` files with
//! `float`/`double` (or integer) `x`, `y`, `z` vertex properties; other
//! properties and elements are skipped. Writes `binary_little_endian` with
//! `double` coordinates, so a written volume reads back bit for bit, and a
//! `comment voxel_size <mm>` header line.
//!
//! The voxel size of a file read back comes from, in order: that header
//! comment, the caller's override (the CLI's `--voxel-size`), inference from
//! the point spacing (the smallest coordinate step, checked against every
//! point).
//!
//! Every malformed input gives a [`PlyError`] naming the file and the
//! problem; no input makes the reader panic or allocate more than the file
//! can justify.

use crate::volume::{PointVolume, VolumeError};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What was wrong with a PLY file.
#[derive(Debug, Error)]
pub enum PlyError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The file's content is malformed.
    #[error("{path}: {problem}")]
    Format {
        /// File concerned.
        path: PathBuf,
        /// What is wrong, in words.
        problem: String,
    },
    /// The points do not form a valid volume.
    #[error("{path}: {source}")]
    Volume {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        source: VolumeError,
    },
}

/// A parsed PLY point cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyCloud {
    /// Vertex positions (file units, mm for voxkin files).
    pub points: Vec<[f64; 3]>,
    /// The voxel size from a `comment voxel_size` header line, if any.
    pub voxel_size: Option<f64>,
    /// Camera centres from `comment viewpoint <x> <y> <z>` header lines
    /// (written by `voxkin carve`).
    pub viewpoints: Vec<[f64; 3]>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read(self, b: &[u8], enc: Encoding) -> f64 {
        macro_rules! rd {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().unwrap();
                (if enc == Encoding::BigEndian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => rd!(i16, 2),
            Scalar::U16 => rd!(u16, 2),
            Scalar::I32 => rd!(i32, 4),
            Scalar::U32 => rd!(u32, 4),
            Scalar::F32 => rd!(f32, 4),
            Scalar::F64 => rd!(f64, 8),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    voxel_size: Option<f64>,
    viewpoints: Vec<[f64; 3]>,
    body_start: usize,
}

fn format_err(path: &Path, problem: impl Into<String>) -> PlyError {
    PlyError::Format {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, PlyError> {
    let fe = |p: String| format_err(path, p);
    if !bytes.starts_with(b"ply") || !matches!(bytes.get(3), Some(b'\n') | Some(b'\r')) {
        return Err(fe(
            "not a PLY file (it does not start with the line 'ply')".into()
        ));
    }
    let end = find_subslice(bytes, b"end_header").ok_or_else(|| {
        fe("header has no 'end_header' line (truncated or not a PLY file)".into())
    })?;
    let mut body_start = end + b"end_header".len();
    // The header ends with the newline after end_header (LF or CRLF).
    match bytes.get(body_start) {
        Some(b'\r') if bytes.get(body_start + 1) == Some(&b'\n') => body_start += 2,
        Some(b'\n') | Some(b'\r') => body_start += 1,
        None => {}
        Some(_) => return Err(fe("'end_header' is not followed by a newline".into())),
    }
    let text =
        std::str::from_utf8(&bytes[..end]).map_err(|_| fe("header is not ASCII text".into()))?;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut voxel_size = None;
    let mut viewpoints = Vec::new();
    for (n, raw) in text.lines().enumerate().skip(1) {
        let line = raw.trim();
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let at = |msg: &str| fe(format!("header line {}: {msg}: '{line}'", n + 1));
        match key {
            "format" => {
                encoding = Some(match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::LittleEndian,
                    Some("binary_big_endian") => Encoding::BigEndian,
                    _ => return Err(at("unknown format")),
                });
            }
            "comment" => {
                let what = words.next();
                if what == Some("viewpoint") {
                    let xyz: Vec<f64> = words
                        .by_ref()
                        .take(3)
                        .filter_map(|w| w.parse().ok())
                        .collect();
                    if xyz.len() != 3 || !xyz.iter().all(|v| v.is_finite()) {
                        return Err(at("viewpoint comment needs three finite numbers"));
                    }
                    viewpoints.push([xyz[0], xyz[1], xyz[2]]);
                } else if what == Some("voxel_size") {
                    let v: f64 = words
                        .next()
                        .and_then(|w| w.parse().ok())
                        .ok_or_else(|| at("voxel_size comment needs a number"))?;
                    if !(v.is_finite() && v > 0.0) {
                        return Err(at("voxel_size must be finite and > 0"));
                    }
                    voxel_size = Some(v);
                }
            }
            "obj_info" => {}
            "element" => {
                let name = words.next().ok_or_else(|| at("element without a name"))?;
                let count: u64 = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| at("element count is not a non-negative integer"))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| at("property before any element"))?;
                let ty = words.next().ok_or_else(|| at("property without a type"))?;
                if ty == "list" {
                    let count = words
                        .next()
                        .and_then(Scalar::parse)
                        .ok_or_else(|| at("bad list count type"))?;
                    let item = words
                        .next()
                        .and_then(Scalar::parse)
                        .ok_or_else(|| at("bad list item type"))?;
                    if matches!(count, Scalar::F32 | Scalar::F64) {
                        return Err(at("list count type must be an integer"));
                    }
                    el.properties.push(Property::List { count, item });
                } else {
                    let ty = Scalar::parse(ty).ok_or_else(|| at("unknown property type"))?;
                    let name = words.next().ok_or_else(|| at("property without a name"))?;
                    el.properties.push(Property::Scalar {
                        name: name.to_string(),
                        ty,
                    });
                }
            }
            _ => return Err(at("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| fe("header has no 'format' line".into()))?;
    Ok(Header {
        encoding,
        elements,
        voxel_size,
        viewpoints,
        body_start,
    })
}

fn find_subslice(hay: &[u8], needle: &[u8]) -> Option<usize> {
    // Header text is short; bound the search so a binary blob is not scanned whole.
    let limit = hay.len().min(1 << 20);
    hay[..limit].windows(needle.len()).position(|w| w == needle)
}

/// Reads a PLY file's vertices.
pub fn read_ply(path: &Path) -> Result<PlyCloud, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_ply(path, &bytes)
}

/// Parses PLY bytes; `path` only names the source in errors.
pub fn parse_ply(path: &Path, bytes: &[u8]) -> Result<PlyCloud, PlyError> {
    let header = parse_header(path, bytes)?;
    let vertex_pos = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| format_err(path, "no 'vertex' element"))?;
    let vertex = &header.elements[vertex_pos];
    let find = |axis: &str| {
        vertex
            .properties
            .iter()
            .position(|p| matches!(p, Property::Scalar { name, .. } if name == axis))
    };
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(format_err(
            path,
            "vertex element lacks one of the properties x, y, z",
        ));
    };
    let body = &bytes[header.body_start..];
    let mut reader = BodyReader {
        path,
        enc: header.encoding,
        body,
        pos: 0,
    };
    // Skip elements stored before the vertices.
    for el in &header.elements[..vertex_pos] {
        for _ in 0..el.count {
            reader.skip_row(el)?;
        }
    }
    // Every vertex row takes at least this many bytes; refuse absurd counts
    // before allocating.
    let min_row = match header.encoding {
        Encoding::Ascii => 2 * vertex.properties.len() as u64,
        _ => vertex
            .properties
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => ty.size() as u64,
                Property::List { count, .. } => count.size() as u64,
            })
            .sum(),
    };
    let remaining = (body.len() - reader.pos) as u64;
    if vertex.count.saturating_mul(min_row.max(1)) > remaining + 1 {
        return Err(format_err(
            path,
            format!(
                "header declares {} vertices but the file holds at most {} (truncated data)",
                vertex.count,
                remaining / min_row.max(1)
            ),
        ));
    }
    let mut points = Vec::with_capacity(vertex.count as usize);
    let mut row = vec![0.0f64; vertex.properties.len()];
    for k in 0..vertex.count {
        reader.read_row(vertex, &mut row)?;
        let p = [row[ix], row[iy], row[iz]];
        if p.iter().any(|v| !v.is_finite()) {
            return Err(format_err(
                path,
                format!("vertex {k} has a NaN or infinite coordinate {p:?}"),
            ));
        }
        points.push(p);
    }
    Ok(PlyCloud {
        points,
        voxel_size: header.voxel_size,
        viewpoints: header.viewpoints,
    })
}

struct BodyReader<'a> {
    path: &'a Path,
    enc: Encoding,
    body: &'a [u8],
    pos: usize,
}

impl BodyReader<'_> {
    fn truncated(&self) -> PlyError {
        format_err(
            self.path,
            "data ends before the header's element counts are met (truncated data)",
        )
    }

    fn take(&mut self, n: usize) -> Result<&[u8], PlyError> {
        if self.body.len() - self.pos < n {
            return Err(self.truncated());
        }
        let s = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn ascii_token(&mut self) -> Result<&str, PlyError> {
        let b = self.body;
        while self.pos < b.len() && b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < b.len() && !b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if start == self.pos {
            return Err(self.truncated());
        }
        std::str::from_utf8(&b[start..self.pos])
            .map_err(|_| format_err(self.path, "ascii data holds a non-text byte"))
    }

    fn scalar(&mut self, ty: Scalar) -> Result<f64, PlyError> {
        match self.enc {
            Encoding::Ascii => {
                let tok = self.ascii_token()?;
                let tok_owned = tok.to_string();
                let v: f64 = tok_owned.parse().map_err(|_| {
                    format_err(
                        self.path,
                        format!("ascii value '{tok_owned}' is not a number"),
                    )
                })?;
                Ok(v)
            }
            enc => {
                let b = self.take(ty.size())?;
                Ok(ty.read(b, enc))
            }
        }
    }

    fn list_len(&mut self, count: Scalar) -> Result<usize, PlyError> {
        let n = self.scalar(count)?;
        if !(n >= 0.0 && n.fract() == 0.0 && n <= (self.body.len() - self.pos) as f64) {
            return Err(format_err(
                self.path,
                format!("list length {n} is invalid or exceeds the data"),
            ));
        }
        Ok(n as usize)
    }

    fn skip_row(&mut self, el: &Element) -> Result<(), PlyError> {
        for p in &el.properties {
            match p {
                Property::Scalar { ty, .. } => {
                    self.scalar(*ty)?;
                }
                Property::List { count, item } => {
                    let n = self.list_len(*count)?;
                    for _ in 0..n {
                        self.scalar(*item)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn read_row(&mut self, el: &Element, row: &mut [f64]) -> Result<(), PlyError> {
        for (slot, p) in row.iter_mut().zip(&el.properties) {
            match p {
                Property::Scalar { ty, .. } => *slot = self.scalar(*ty)?,
                Property::List { count, item } => {
                    let n = self.list_len(*count)?;
                    for _ in 0..n {
                        self.scalar(*item)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Infers the lattice spacing of voxel-centre points: the smallest positive
/// step between sorted distinct coordinates on any axis, accepted only when
/// every point lies on that lattice within 1% of a voxel.
pub fn infer_voxel_size(points: &[[f64; 3]]) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let mut best = f64::INFINITY;
    let mut span = 0.0f64;
    for a in 0..3 {
        let mut c: Vec<f64> = points.iter().map(|p| p[a]).collect();
        c.sort_by(|x, y| x.total_cmp(y));
        span = span.max(c[c.len() - 1] - c[0]);
        let tol = 1e-9 * (c[c.len() - 1] - c[0]).abs().max(1.0);
        for w in c.windows(2) {
            let d = w[1] - w[0];
            if d > tol {
                best = best.min(d);
            }
        }
    }
    if !best.is_finite() || best <= 0.0 {
        return None;
    }
    let p0 = points[0];
    let on_lattice = points.iter().all(|p| {
        (0..3).all(|a| {
            let f = (p[a] - p0[a]) / best;
            (f - f.round()).abs() < 0.01
        })
    });
    let _ = span;
    on_lattice.then_some(best)
}

/// Reads a PLY file as a volume. The voxel size is the header's
/// `comment voxel_size`, else `voxel_size_override`, else inferred from the
/// point spacing; a file with no points is an error.
pub fn read_volume(path: &Path, voxel_size_override: Option<f64>) -> Result<PointVolume, PlyError> {
    volume_of(path, read_ply(path)?, voxel_size_override)
}

/// [`read_volume`] of PLY bytes held in memory (`path` names them in errors).
pub fn parse_volume(
    path: &Path,
    bytes: &[u8],
    voxel_size_override: Option<f64>,
) -> Result<PointVolume, PlyError> {
    volume_of(path, parse_ply(path, bytes)?, voxel_size_override)
}

fn volume_of(
    path: &Path,
    cloud: PlyCloud,
    voxel_size_override: Option<f64>,
) -> Result<PointVolume, PlyError> {
    if cloud.points.is_empty() {
        return Err(format_err(path, "file holds no points"));
    }
    let size = match cloud.voxel_size.or(voxel_size_override) {
        Some(s) => s,
        None => infer_voxel_size(&cloud.points).ok_or_else(|| {
            format_err(
                path,
                "no 'comment voxel_size' in the header and the points are not on a regular lattice; pass --voxel-size",
            )
        })?,
    };
    PointVolume::from_world_points(&cloud.points, size, None)
        .and_then(|v| v.with_viewpoints(cloud.viewpoints))
        .map_err(|source| PlyError::Volume {
            path: path.to_path_buf(),
            source,
        })
}

/// Like [`read_volume`], but a file with no points (a frame whose subject
/// left the capture volume) is an empty volume instead of an error; its
/// voxel size must then come from the header or `voxel_size_override`.
pub fn read_volume_allow_empty(
    path: &Path,
    voxel_size_override: Option<f64>,
) -> Result<PointVolume, PlyError> {
    let cloud = read_ply(path)?;
    if !cloud.points.is_empty() {
        return volume_of(path, cloud, voxel_size_override);
    }
    let size = cloud.voxel_size.or(voxel_size_override).ok_or_else(|| {
        format_err(
            path,
            "file holds no points and states no voxel size; pass --voxel-size",
        )
    })?;
    PointVolume::from_indices([0.0; 3], size, Vec::new())
        .and_then(|v| v.with_viewpoints(cloud.viewpoints))
        .map_err(|source| PlyError::Volume {
            path: path.to_path_buf(),
            source,
        })
}

/// Serialises voxel centres as `binary_little_endian` PLY with double x/y/z.
pub fn encode_volume(volume: &PointVolume) -> Vec<u8> {
    let centres = volume.centres();
    let mut out = Vec::with_capacity(200 + centres.len() * 24);
    let _ = write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment voxkin occupied voxel centres, mm\n\
         comment voxel_size {}\n",
        volume.voxel_size(),
    );
    for c in volume.viewpoints() {
        let _ = writeln!(out, "comment viewpoint {} {} {}", c[0], c[1], c[2]);
    }
    let _ = write!(
        out,
        "element vertex {}\nproperty double x\nproperty double y\n\
         property double z\nend_header\n",
        centres.len()
    );
    for p in &centres {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes `volume` to `path` atomically (a temporary file renamed into place).
pub fn write_volume(path: &Path, volume: &PointVolume) -> Result<(), PlyError> {
    crate::fsutil::write_atomic(path, &encode_volume(volume)).map_err(|source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.ply")
    }

    #[test]
    fn ascii_with_extra_properties_and_faces() {
        let txt = "ply\r\nformat ascii 1.0\r\ncomment voxel_size 20\r\nelement vertex 2\r\n\
                   property float nx\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                   property uchar red\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\n\
                   end_header\r\n0 1 2 3 255\r\n0 -4.5 5 6e1 0\r\n3 0 1 1\r\n";
        let c = parse_ply(p(), txt.as_bytes()).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [-4.5, 5.0, 60.0]]);
        assert_eq!(c.voxel_size, Some(20.0));
    }

    #[test]
    fn big_endian_after_a_leading_element() {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement camera 1\nproperty list uchar short v\n\
                      element vertex 1\nproperty double x\nproperty double y\nproperty float z\nend_header\n"
            .to_vec();
        b.extend_from_slice(&[2, 0, 1, 0, 2]);
        b.extend_from_slice(&1.5f64.to_be_bytes());
        b.extend_from_slice(&(-2.0f64).to_be_bytes());
        b.extend_from_slice(&7.25f32.to_be_bytes());
        let c = parse_ply(p(), &b).unwrap();
        assert_eq!(c.points, vec![[1.5, -2.0, 7.25]]);
    }

    #[test]
    fn viewpoint_comments_are_read_and_checked() {
        let txt = "ply\nformat ascii 1.0\ncomment voxel_size 20\ncomment viewpoint 1 -2.5 3e3\n\
                   comment viewpoint 0 0 0\nelement vertex 1\nproperty float x\nproperty float y\n\
                   property float z\nend_header\n10 10 10\n";
        let c = parse_ply(p(), txt.as_bytes()).unwrap();
        assert_eq!(c.viewpoints, vec![[1.0, -2.5, 3000.0], [0.0; 3]]);
        let v = parse_volume(p(), txt.as_bytes(), None).unwrap();
        assert_eq!(v.viewpoints(), &[[1.0, -2.5, 3000.0], [0.0; 3]]);
        for bad in [
            "comment viewpoint 1 2",
            "comment viewpoint 1 2 nan",
            "comment viewpoint a b c",
        ] {
            let t = txt.replace("comment viewpoint 0 0 0", bad);
            let e = parse_ply(p(), t.as_bytes()).unwrap_err().to_string();
            assert!(
                e.contains("viewpoint comment needs three finite numbers"),
                "{e}"
            );
        }
        // Written back, the comments come first in the header.
        let out = String::from_utf8_lossy(&encode_volume(&v)).into_owned();
        assert!(
            out.contains(
                "comment viewpoint 1 -2.5 3000\ncomment viewpoint 0 0 0\nelement vertex 1"
            ),
            "{out}"
        );
    }

    #[test]
    fn voxel_size_inference() {
        let pts: Vec<[f64; 3]> = (0..5)
            .map(|i| [3.0 + 20.0 * i as f64, 1.0, 40.0 * (i % 2) as f64])
            .collect();
        assert!((infer_voxel_size(&pts).unwrap() - 20.0).abs() < 1e-9);
        assert_eq!(
            infer_voxel_size(&[[0.0; 3], [1.0, 0.0, 0.0], [1.37, 0.0, 0.0]]),
            None
        );
    }

    #[test]
    fn absurd_counts_do_not_allocate() {
        let b = b"ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
                  property float x\nproperty float y\nproperty float z\nend_header\n";
        let e = parse_ply(p(), b).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
    }
}

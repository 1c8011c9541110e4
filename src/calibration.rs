//! Calibration files people already have, read into [`Camera`]s in mm.
//!
//! | format | file | units of `t` (default) |
//! |---|---|---|
//! | anipose / aniposelib TOML | `[cam_N]` tables: `name`, `size = [w, h]`, `matrix`, `distortions`, Rodrigues `rotation`, `translation` | mm |
//! | FreeMoCap TOML | as anipose, with `[metadata] charuco_square_size` | mm |
//! | Pose2Sim `Calib*.toml` | as anipose, with `fisheye` per camera | m |
//! | EasyMocap OpenCV YAML | `intri.yml` (`K_<cam>`, `dist_<cam>`) and `extri.yml` (`R_<cam>` Rodrigues or `Rot_<cam>`, `T_<cam>`) | m |
//! | Middlebury `*_par.txt` | `count`, then `name k11..k33 r11..r33 t1 t2 t3` per image (P = K [R t]); image sizes from the images beside it | m |
//!
//! Every error names the file, the camera and the field.

use crate::camera::{rodrigues, Camera, Projection};
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What was wrong with a calibration.
#[derive(Debug, Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The file is malformed.
    #[error("{path}: {problem}")]
    Format {
        /// File.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A camera has a bad field.
    #[error("{path}: camera '{camera}': {field}: {problem}")]
    Field {
        /// File.
        path: PathBuf,
        /// Camera name.
        camera: String,
        /// Field name.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

/// Calibration file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CalibFormat {
    /// anipose / aniposelib TOML.
    Anipose,
    /// FreeMoCap TOML.
    FreeMocap,
    /// Pose2Sim TOML.
    Pose2Sim,
    /// EasyMocap OpenCV FileStorage YAML pair.
    EasyMocap,
    /// Middlebury multi-view `*_par.txt`.
    Middlebury,
    /// Built in memory ([`rig_from_parts`], `voxkin_rig_new`), in mm.
    Memory,
}

impl CalibFormat {
    /// Millimetres per unit of translation the format writes.
    pub fn default_mm_per_unit(self) -> f64 {
        match self {
            CalibFormat::Anipose | CalibFormat::FreeMocap => 1.0,
            CalibFormat::Pose2Sim | CalibFormat::EasyMocap | CalibFormat::Middlebury => 1000.0,
            CalibFormat::Memory => 1.0,
        }
    }
}

/// Parses `mm`, `cm` or `m` into millimetres per unit.
pub fn parse_units(s: &str) -> Result<f64, String> {
    match s {
        "mm" => Ok(1.0),
        "cm" => Ok(10.0),
        "m" => Ok(1000.0),
        _ => Err(format!("unknown unit '{s}'; use mm, cm or m")),
    }
}

/// A calibrated rig.
#[derive(Debug, Clone)]
pub struct Rig {
    /// Cameras in file order.
    pub cameras: Vec<Camera>,
    /// The format read.
    pub format: CalibFormat,
    /// Millimetres per file unit applied to translations.
    pub mm_per_unit: f64,
}

struct Ctx<'a> {
    path: &'a Path,
    camera: String,
}

impl Ctx<'_> {
    fn field(&self, field: &str, problem: impl Into<String>) -> CalibError {
        CalibError::Field {
            path: self.path.to_path_buf(),
            camera: self.camera.clone(),
            field: field.into(),
            problem: problem.into(),
        }
    }
}

fn finite(ctx: &Ctx, field: &str, v: &[f64]) -> Result<(), CalibError> {
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(ctx.field(
            field,
            format!("value {} is not finite", crate::text::num(*x)),
        ));
    }
    Ok(())
}

/// Builds a validated pinhole camera.
fn pinhole(
    ctx: &Ctx,
    size: [f64; 2],
    k: [f64; 9],
    dist: &[f64],
    r: Matrix3<f64>,
    t: [f64; 3],
    mm: f64,
) -> Result<Camera, CalibError> {
    finite(ctx, "size", &size)?;
    finite(ctx, "matrix", &k)?;
    finite(ctx, "distortions", dist)?;
    finite(ctx, "translation", &t)?;
    if !(size[0] >= 1.0
        && size[1] >= 1.0
        && size[0] <= 65536.0
        && size[1] <= 65536.0
        && size.iter().all(|s| s.fract() == 0.0))
    {
        return Err(ctx.field(
            "size",
            format!(
                "must be two whole numbers in 1..=65536, got {}",
                crate::text::nums(&size)
            ),
        ));
    }
    let km = Matrix3::from_row_slice(&k);
    if !(km[(0, 0)] > 0.0 && km[(1, 1)] > 0.0)
        || km[(1, 0)] != 0.0
        || km[(2, 0)] != 0.0
        || km[(2, 1)] != 0.0
        || km[(2, 2)] != 1.0
    {
        return Err(ctx.field(
            "matrix",
            format!(
                "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {}",
                crate::text::nums(&k)
            ),
        ));
    }
    if !matches!(dist.len(), 0 | 4 | 5 | 8 | 12 | 14) {
        return Err(ctx.field(
            "distortions",
            format!(
                "expected 4, 5 (k1 k2 p1 p2 k3) or more coefficients, got {}",
                dist.len()
            ),
        ));
    }
    if dist.len() > 5 && dist[5..].iter().any(|&x| x != 0.0) {
        return Err(ctx.field(
            "distortions",
            "rational and thin-prism terms (k4..) are not supported; only k1 k2 p1 p2 k3",
        ));
    }
    // Files print rotations to a few digits: accept small deviations and
    // use the nearest rotation (polar decomposition by SVD).
    let orth = (r.transpose() * r - Matrix3::identity()).norm();
    if !(orth < 1e-3 && (r.determinant() - 1.0).abs() < 1e-3) {
        return Err(ctx.field(
            "rotation",
            format!(
                "is not a rotation (|R^T R - I| = {orth:.2e}, det {:.6})",
                r.determinant()
            ),
        ));
    }
    let svd = r.svd(true, true);
    let r = svd.u.unwrap() * svd.v_t.unwrap();
    let mut d = [0.0; 5];
    for (i, x) in dist.iter().take(5).enumerate() {
        d[i] = *x;
    }
    Ok(Camera {
        name: ctx.camera.clone(),
        width: size[0] as u32,
        height: size[1] as u32,
        projection: Projection::Pinhole {
            k: km,
            dist: d,
            r,
            t: Vector3::from(t) * mm,
        },
    })
}

/// One camera given in memory (OpenCV's model; lengths in mm).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraParts {
    /// Camera name (unique in the rig).
    pub name: String,
    /// Image size in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`, row-major.
    pub k: [f64; 9],
    /// `k1, k2, p1, p2, k3`.
    pub dist: [f64; 5],
    /// World-to-camera rotation, row-major (`x_cam = R X + t`).
    pub r: [f64; 9],
    /// World-to-camera translation (mm).
    pub t: [f64; 3],
}

/// A rig from cameras given in memory, checked like a file's: sizes, the
/// intrinsic matrix's form, finite numbers, a rotation matrix, and names
/// that are unique and not empty. Errors name the camera (by index when
/// its name is the problem).
pub fn rig_from_parts(parts: &[CameraParts]) -> Result<Rig, CalibError> {
    let path = Path::new("<memory>");
    let mut cameras = Vec::with_capacity(parts.len());
    for (i, p) in parts.iter().enumerate() {
        let ctx = Ctx {
            path,
            camera: if p.name.is_empty() {
                format!("#{i}")
            } else {
                p.name.clone()
            },
        };
        if p.name.is_empty() {
            return Err(ctx.field("name", "is empty"));
        }
        if parts[..i].iter().any(|q| q.name == p.name) {
            return Err(ctx.field("name", "is used by an earlier camera"));
        }
        let r = Matrix3::from_row_slice(&p.r);
        finite(&ctx, "rotation", &p.r)?;
        cameras.push(pinhole(
            &ctx,
            [p.width as f64, p.height as f64],
            p.k,
            &p.dist,
            r,
            p.t,
            1.0,
        )?);
    }
    if cameras.is_empty() {
        return Err(CalibError::Format {
            path: path.to_path_buf(),
            problem: "no cameras".into(),
        });
    }
    Ok(Rig {
        cameras,
        format: CalibFormat::Memory,
        mm_per_unit: 1.0,
    })
}

fn read_text(path: &Path) -> Result<String, CalibError> {
    std::fs::read_to_string(path).map_err(|source| CalibError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Loads a rig from `path`; `mm_per_unit` overrides the format's default
/// unit of translation (`--calib-units`).
pub fn load_rig(path: &Path, mm_per_unit: Option<f64>) -> Result<Rig, CalibError> {
    check_units(path, mm_per_unit)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if path.is_dir() || name.ends_with(".yml") || name.ends_with(".yaml") {
        return load_easymocap(path, mm_per_unit);
    }
    if name.ends_with("_par.txt") {
        return load_middlebury(path, mm_per_unit);
    }
    load_toml(path, mm_per_unit)
}

/// Refuses a unit override that is not a finite, positive length.
fn check_units(path: &Path, mm_per_unit: Option<f64>) -> Result<(), CalibError> {
    match mm_per_unit {
        Some(mm) if !(mm.is_finite() && mm > 0.0) => Err(CalibError::Format {
            path: path.to_path_buf(),
            problem: format!(
                "millimetres per calibration unit must be finite and > 0, got {}",
                crate::text::num(mm)
            ),
        }),
        _ => Ok(()),
    }
}

fn num(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn nums(
    ctx: &Ctx,
    table: &toml::Table,
    field: &str,
    n: Option<usize>,
) -> Result<Vec<f64>, CalibError> {
    let v = table
        .get(field)
        .ok_or_else(|| ctx.field(field, "missing"))?;
    let arr = v
        .as_array()
        .ok_or_else(|| ctx.field(field, "not an array"))?;
    let mut out = Vec::new();
    for x in arr {
        match x {
            toml::Value::Array(row) => {
                for y in row {
                    out.push(
                        num(y).ok_or_else(|| {
                            ctx.field(field, "holds a value that is not a number")
                        })?,
                    );
                }
            }
            _ => out.push(
                num(x).ok_or_else(|| ctx.field(field, "holds a value that is not a number"))?,
            ),
        }
    }
    if let Some(n) = n {
        if out.len() != n {
            return Err(ctx.field(field, format!("expected {n} numbers, got {}", out.len())));
        }
    }
    Ok(out)
}

fn load_toml(path: &Path, mm_per_unit: Option<f64>) -> Result<Rig, CalibError> {
    parse_toml_rig(path, &read_text(path)?, mm_per_unit)
}

/// Parses an anipose, FreeMoCap or Pose2Sim TOML calibration held in `text`
/// (`path` names it in errors).
pub fn parse_toml_rig(
    path: &Path,
    text: &str,
    mm_per_unit: Option<f64>,
) -> Result<Rig, CalibError> {
    check_units(path, mm_per_unit)?;
    let head = text.trim_start();
    let lower = path.to_string_lossy().to_ascii_lowercase();
    if lower.ends_with(".qca.txt") || lower.ends_with(".qca") || head.starts_with("<?xml") {
        return Err(CalibError::Format {
            path: path.to_path_buf(),
            problem: "a Qualisys QTM (XML) calibration is not read; convert it to a Pose2Sim TOML (Pose2Sim's calibration step does) and pass that".into(),
        });
    }
    let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let at = e
            .span()
            .map(|sp| {
                let upto = &text[..sp.start.min(text.len())];
                let line = upto.matches('\n').count() + 1;
                let col = upto.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                format!("line {line}, column {col}: ")
            })
            .unwrap_or_default();
        CalibError::Format {
            path: path.to_path_buf(),
            problem: format!("not a TOML calibration: {at}{}", e.message().trim_end()),
        }
    })?;
    let meta = doc.get("metadata").and_then(|m| m.as_table());
    let mut format = CalibFormat::Anipose;
    if meta.is_some_and(|m| m.contains_key("charuco_square_size")) {
        format = CalibFormat::FreeMocap;
    }
    let cams: Vec<(&String, &toml::Table)> = doc
        .iter()
        .filter(|(k, _)| k.as_str() != "metadata")
        .filter_map(|(k, v)| v.as_table().map(|t| (k, t)))
        .collect();
    if cams.iter().any(|(_, t)| t.contains_key("fisheye")) {
        format = CalibFormat::Pose2Sim;
    }
    let mm = mm_per_unit.unwrap_or(format.default_mm_per_unit());
    let mut cameras = Vec::new();
    for (key, t) in cams {
        let name = t
            .get("name")
            .and_then(|n| n.as_str())
            .unwrap_or(key)
            .to_string();
        let ctx = Ctx { path, camera: name };
        if t.get("fisheye").and_then(|f| f.as_bool()) == Some(true) {
            return Err(ctx.field("fisheye", "fisheye cameras are not supported"));
        }
        let size = nums(&ctx, t, "size", Some(2))?;
        let k = nums(&ctx, t, "matrix", Some(9))?;
        let dist = nums(&ctx, t, "distortions", None)?;
        let rot = nums(&ctx, t, "rotation", None)?;
        finite(&ctx, "rotation", &rot)?;
        let r = match rot.len() {
            3 => rodrigues([rot[0], rot[1], rot[2]]),
            9 => Matrix3::from_row_slice(&rot),
            n => {
                return Err(ctx.field(
                    "rotation",
                    format!("expected a Rodrigues vector (3) or a matrix (9), got {n} numbers"),
                ))
            }
        };
        let tr = nums(&ctx, t, "translation", Some(3))?;
        cameras.push(pinhole(
            &ctx,
            [size[0], size[1]],
            k.try_into().unwrap(),
            &dist,
            r,
            [tr[0], tr[1], tr[2]],
            mm,
        )?);
    }
    if cameras.is_empty() {
        return Err(CalibError::Format {
            path: path.to_path_buf(),
            problem: "no camera tables (with a 'matrix') found".into(),
        });
    }
    Ok(Rig {
        cameras,
        format,
        mm_per_unit: mm,
    })
}

/// Matrices of a FileStorage file: name -> (rows, cols, row-major data).
type YamlMatrices = BTreeMap<String, (usize, usize, Vec<f64>)>;

/// A minimal reader of OpenCV FileStorage YAML: `names` lists and
/// `!!opencv-matrix` entries (rows, cols, data), plus plain numbers.
fn parse_opencv_yaml(path: &Path, text: &str) -> Result<(Vec<String>, YamlMatrices), CalibError> {
    let ferr = |line: usize, p: &str| CalibError::Format {
        path: path.to_path_buf(),
        problem: format!("line {line}: {p}"),
    };
    let lines: Vec<&str> = text.lines().collect();
    if !lines
        .first()
        .is_some_and(|l| l.trim_start().starts_with("%YAML"))
    {
        return Err(ferr(
            1,
            "not an OpenCV FileStorage YAML file (no %YAML header)",
        ));
    }
    let mut names = Vec::new();
    let mut mats = BTreeMap::new();
    let mut i = 1;
    while i < lines.len() {
        let line = lines[i].trim_end();
        let t = line.trim();
        if t.is_empty() || t == "---" || t.starts_with('#') {
            i += 1;
            continue;
        }
        if line.starts_with(' ') {
            i += 1;
            continue;
        }
        let Some((key, rest)) = t.split_once(':') else {
            return Err(ferr(i + 1, &format!("expected 'key: value', got '{t}'")));
        };
        let key = key.trim().to_string();
        let rest = rest.trim();
        if key == "names" {
            i += 1;
            while i < lines.len() && lines[i].trim_start().starts_with('-') {
                names.push(
                    lines[i].trim_start()[1..]
                        .trim()
                        .trim_matches('"')
                        .to_string(),
                );
                i += 1;
            }
            continue;
        }
        if rest.starts_with("!!opencv-matrix") {
            let mut rows = None;
            let mut cols = None;
            let mut data = String::new();
            i += 1;
            while i < lines.len() && lines[i].starts_with(' ') {
                let l = lines[i].trim();
                if let Some(v) = l.strip_prefix("rows:") {
                    rows = v.trim().parse::<usize>().ok();
                } else if let Some(v) = l.strip_prefix("cols:") {
                    cols = v.trim().parse::<usize>().ok();
                } else if let Some(v) = l.strip_prefix("data:") {
                    data.push_str(v);
                    while !data.contains(']') && i + 1 < lines.len() {
                        i += 1;
                        data.push(' ');
                        data.push_str(lines[i].trim());
                    }
                }
                i += 1;
            }
            let (Some(r), Some(c)) = (rows, cols) else {
                return Err(ferr(i, &format!("matrix '{key}' lacks rows or cols")));
            };
            // A calibration matrix is small; a declared size is checked before
            // it is trusted (rows × cols must not wrap, nor be absurd).
            const MAX_MATRIX_VALUES: usize = 1 << 16;
            if r.checked_mul(c).is_none_or(|n| n > MAX_MATRIX_VALUES) {
                return Err(ferr(
                    i,
                    &format!(
                        "matrix '{key}' declares {r}x{c} values, more than the {MAX_MATRIX_VALUES} a calibration matrix may hold"
                    ),
                ));
            }
            let inner = data.trim().trim_start_matches('[').trim_end_matches(']');
            let vals: Result<Vec<f64>, _> = inner
                .split(',')
                .map(|s| s.trim())
                .filter(|s| !s.is_empty())
                .map(|s| s.parse::<f64>())
                .collect();
            let vals = vals.map_err(|_| {
                ferr(
                    i,
                    &format!("matrix '{key}' has a value that is not a number"),
                )
            })?;
            if vals.len() != r * c {
                return Err(ferr(
                    i,
                    &format!(
                        "matrix '{key}' declares {r}x{c} but holds {} values",
                        vals.len()
                    ),
                ));
            }
            mats.insert(key, (r, c, vals));
            continue;
        }
        if let Ok(v) = rest.parse::<f64>() {
            mats.insert(key, (1, 1, vec![v]));
        }
        i += 1;
    }
    Ok((names, mats))
}

fn load_easymocap(path: &Path, mm_per_unit: Option<f64>) -> Result<Rig, CalibError> {
    let dir = if path.is_dir() {
        path.to_path_buf()
    } else {
        path.parent().unwrap_or(Path::new(".")).to_path_buf()
    };
    let intri_path = dir.join("intri.yml");
    let extri_path = dir.join("extri.yml");
    parse_easymocap_rig(
        (&intri_path, &read_text(&intri_path)?),
        (&extri_path, &read_text(&extri_path)?),
        mm_per_unit,
    )
}

/// Parses an EasyMocap `intri.yml` / `extri.yml` pair, each given as
/// (path for errors, text).
pub fn parse_easymocap_rig(
    intri: (&Path, &str),
    extri: (&Path, &str),
    mm_per_unit: Option<f64>,
) -> Result<Rig, CalibError> {
    let (intri_path, extri_path) = (intri.0.to_path_buf(), extri.0.to_path_buf());
    check_units(&intri_path, mm_per_unit)?;
    let (names, intri) = parse_opencv_yaml(&intri_path, intri.1)?;
    let (_, extri) = parse_opencv_yaml(&extri_path, extri.1)?;
    if names.is_empty() {
        return Err(CalibError::Format {
            path: intri_path,
            problem: "no 'names' list of cameras".into(),
        });
    }
    let mm = mm_per_unit.unwrap_or(CalibFormat::EasyMocap.default_mm_per_unit());
    let mut cameras = Vec::new();
    for n in &names {
        let ctx = Ctx {
            path: &intri_path,
            camera: n.clone(),
        };
        let get = |m: &YamlMatrices, key: &str, ctx: &Ctx| {
            m.get(key)
                .map(|x| x.2.clone())
                .ok_or_else(|| ctx.field(key, "missing"))
        };
        let k = get(&intri, &format!("K_{n}"), &ctx)?;
        if k.len() != 9 {
            return Err(ctx.field(&format!("K_{n}"), "must be 3x3"));
        }
        let dist = get(&intri, &format!("dist_{n}"), &ctx)?;
        // Image size: H_/W_ when present, else twice the principal point.
        let scalar = |key: String, fallback: f64| match intri.get(&key) {
            None => Ok(fallback),
            Some((_, _, v)) if v.len() == 1 => Ok(v[0]),
            Some(_) => Err(ctx.field(&key, "must hold exactly one number")),
        };
        let w = scalar(format!("W_{n}"), (2.0 * k[2]).round())?;
        let h = scalar(format!("H_{n}"), (2.0 * k[5]).round())?;
        let ectx = Ctx {
            path: &extri_path,
            camera: n.clone(),
        };
        let r = match extri.get(&format!("Rot_{n}")) {
            Some((3, 3, v)) => Matrix3::from_row_slice(v),
            _ => {
                let rv = get(&extri, &format!("R_{n}"), &ectx)?;
                if rv.len() != 3 {
                    return Err(ectx.field(&format!("R_{n}"), "must be a 3-vector (Rodrigues)"));
                }
                finite(&ectx, &format!("R_{n}"), &rv)?;
                rodrigues([rv[0], rv[1], rv[2]])
            }
        };
        let t = get(&extri, &format!("T_{n}"), &ectx)?;
        if t.len() != 3 {
            return Err(ectx.field(&format!("T_{n}"), "must be a 3-vector"));
        }
        cameras.push(pinhole(
            &ctx,
            [w, h],
            k.try_into().unwrap(),
            &dist,
            r,
            [t[0], t[1], t[2]],
            mm,
        )?);
    }
    Ok(Rig {
        cameras,
        format: CalibFormat::EasyMocap,
        mm_per_unit: mm,
    })
}

fn load_middlebury(path: &Path, mm_per_unit: Option<f64>) -> Result<Rig, CalibError> {
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    parse_middlebury_rig(path, &read_text(path)?, mm_per_unit, |file| {
        let img = dir.join(file);
        image::image_dimensions(&img).map_err(|e| format!("{}: {e}", img.display()))
    })
}

/// Parses a Middlebury `*_par.txt` held in `text`; `image_size` gives the
/// (width, height) of the image a line names.
pub fn parse_middlebury_rig(
    path: &Path,
    text: &str,
    mm_per_unit: Option<f64>,
    image_size: impl Fn(&str) -> Result<(u32, u32), String>,
) -> Result<Rig, CalibError> {
    check_units(path, mm_per_unit)?;
    let mm = mm_per_unit.unwrap_or(CalibFormat::Middlebury.default_mm_per_unit());
    let ferr = |p: String| CalibError::Format {
        path: path.to_path_buf(),
        problem: p,
    };
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let count: usize = lines
        .next()
        .and_then(|l| l.trim().parse().ok())
        .ok_or_else(|| ferr("first line must be the image count".into()))?;
    let mut cameras = Vec::new();
    for (i, line) in lines.enumerate() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() != 22 {
            return Err(ferr(format!(
                "line {}: expected name and 21 numbers, got {} fields",
                i + 2,
                w.len()
            )));
        }
        let name = w[0].trim_end_matches(".png").to_string();
        let v: Result<Vec<f64>, _> = w[1..].iter().map(|s| s.parse::<f64>()).collect();
        let v = v.map_err(|_| ferr(format!("line {}: a value is not a number", i + 2)))?;
        let ctx = Ctx {
            path,
            camera: name.clone(),
        };
        let (iw, ih) = image_size(w[0]).map_err(|e| ctx.field("image", e))?;
        let r = Matrix3::from_row_slice(&v[9..18]);
        cameras.push(pinhole(
            &ctx,
            [iw as f64, ih as f64],
            v[0..9].try_into().unwrap(),
            &[],
            r,
            [v[18], v[19], v[20]],
            mm,
        )?);
    }
    if cameras.len() != count {
        return Err(ferr(format!(
            "declares {count} images but lists {}",
            cameras.len()
        )));
    }
    Ok(Rig {
        cameras,
        format: CalibFormat::Middlebury,
        mm_per_unit: mm,
    })
}

/// Writes pinhole cameras as anipose-style TOML (translations in mm),
/// readable by [`load_rig`] and by anipose. Projection-matrix cameras are
/// skipped.
pub fn to_anipose_toml(cameras: &[Camera]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for (i, c) in cameras.iter().enumerate() {
        let Projection::Pinhole { k, dist, r, t } = &c.projection else {
            continue;
        };
        let rv = nalgebra::Rotation3::from_matrix_unchecked(*r).scaled_axis();
        let _ = writeln!(
            s,
            "[cam_{i}]\nname = \"{}\"\nsize = [ {}, {},]",
            c.name, c.width, c.height
        );
        let _ = writeln!(
            s,
            "matrix = [ [ {:?}, {:?}, {:?},], [ 0.0, {:?}, {:?},], [ 0.0, 0.0, 1.0,],]",
            k[(0, 0)],
            k[(0, 1)],
            k[(0, 2)],
            k[(1, 1)],
            k[(1, 2)]
        );
        let _ = writeln!(
            s,
            "distortions = [ {:?}, {:?}, {:?}, {:?}, {:?},]",
            dist[0], dist[1], dist[2], dist[3], dist[4]
        );
        let _ = writeln!(s, "rotation = [ {:?}, {:?}, {:?},]", rv.x, rv.y, rv.z);
        let _ = writeln!(s, "translation = [ {:?}, {:?}, {:?},]\n", t.x, t.y, t.z);
    }
    s.push_str("[metadata]\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_matrices_span_lines() {
        let y = "%YAML:1.0\n---\nnames:\n   - \"a\"\nK_a: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 2.,\n       0., 1., 3., 0., 0., 1. ]\nH_a: 480\n";
        let (names, m) = parse_opencv_yaml(Path::new("x.yml"), y).unwrap();
        assert_eq!(names, ["a"]);
        assert_eq!(
            m["K_a"].2,
            vec![1.0, 0.0, 2.0, 0.0, 1.0, 3.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(m["H_a"].2, vec![480.0]);
        assert!(parse_opencv_yaml(Path::new("x.yml"), "K: 1").is_err());
    }
}

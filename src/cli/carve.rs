//! `voxkin calib show`, `voxkin carve`, `voxkin capture`, `voxkin segment`.

use super::options::OptionFlags;
use super::{parse_bounds, parse_positive_mm, progress, CliError};
use clap::{Args, Subcommand};
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use voxkin::calibration::{load_rig, parse_units, Rig};
use voxkin::carve::{CarveParams, Carver, MaskView};
use voxkin::fsutil::natural_cmp;
use voxkin::grid::VoxelGrid;

#[derive(Subcommand)]
pub enum CalibCommand {
    /// Prints each camera's centre, viewing direction and image size (mm, world axes).
    Show(ShowArgs),
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct ShowArgs {
    /// Calibration: anipose/Pose2Sim/FreeMoCap TOML, EasyMocap intri.yml/extri.yml (or their folder), Middlebury *_par.txt.
    file: PathBuf,
    /// Unit of the file's translations [default: by format: mm for anipose/FreeMoCap, m for Pose2Sim/EasyMocap/Middlebury].
    #[arg(long, value_name = "UNIT", value_parser = parse_units)]
    calib_units: Option<f64>,
    /// Also project these world points (mm), as X,Y,Z; repeatable.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    project: Vec<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let v = super::parse_numbers(s)?;
    if v.len() != 3 {
        return Err(format!("a point needs 3 finite numbers X,Y,Z, got '{s}'"));
    }
    Ok([v[0], v[1], v[2]])
}

/// What a user should know about a rig: duplicated cameras, and the world's
/// up axis as the cameras' image "up" directions suggest.
fn rig_warnings(rig: &Rig) -> Vec<String> {
    use voxkin::camera::Projection;
    let mut out = Vec::new();
    for (i, a) in rig.cameras.iter().enumerate() {
        for b in &rig.cameras[i + 1..] {
            if let (
                Projection::Pinhole {
                    k: ka,
                    dist: da,
                    r: ra,
                    t: ta,
                },
                Projection::Pinhole {
                    k: kb,
                    dist: db,
                    r: rb,
                    t: tb,
                },
            ) = (&a.projection, &b.projection)
            {
                let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs()));
                let same = ka.iter().zip(kb.iter()).all(|(x, y)| close(*x, *y))
                    && da.iter().zip(db.iter()).all(|(x, y)| close(*x, *y))
                    && ra.iter().zip(rb.iter()).all(|(x, y)| close(*x, *y))
                    && ta.iter().zip(tb.iter()).all(|(x, y)| close(*x, *y));
                if same {
                    out.push(format!(
                        "warning: cameras '{}' and '{}' are identical (same intrinsics and pose); one is probably a copy, and carving gains nothing from it",
                        voxkin::text::escape(&a.name),
                        voxkin::text::escape(&b.name)
                    ));
                }
            }
        }
    }
    // Image rows grow downwards: minus the mean camera y axis is the world's up.
    let mut up = nalgebra::Vector3::zeros();
    for c in &rig.cameras {
        if let Projection::Pinhole { r, .. } = &c.projection {
            up -= r.row(1).transpose();
        }
    }
    if up.norm() > 0.5 * rig.cameras.len() as f64 {
        let u = up.normalize();
        let (axis, v) = [("x", u.x), ("y", u.y), ("z", u.z)]
            .into_iter()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .unwrap_or(("y", 1.0));
        if axis != "y" || v < 0.0 {
            let sign = if v < 0.0 { "-" } else { "+" };
            let hint = match (axis, sign) {
                ("z", "+") => "; pass --up z to solve and capture",
                _ => "; solve and capture assume +Y or +Z up",
            };
            out.push(format!(
                "note: the cameras' image 'up' points along {sign}{}{hint}",
                axis.to_uppercase()
            ));
        }
    }
    out
}

pub fn run_calib(cmd: CalibCommand) -> Result<(), CliError> {
    let CalibCommand::Show(args) = cmd;
    let rig = load_rig(&args.file, args.calib_units)?;
    let warnings = rig_warnings(&rig);
    let points: Vec<[f64; 3]> = args
        .project
        .iter()
        .map(|s| parse_point(s))
        .collect::<Result<_, _>>()?;
    let cams: Vec<serde_json::Value> = rig
        .cameras
        .iter()
        .map(|c| {
            let p = c.pose();
            json!({
                "name": p.name, "centre_mm": p.centre, "direction": p.direction, "size": p.size,
                "projections": points.iter().map(|x| c.project(*x)).collect::<Vec<_>>(),
            })
        })
        .collect();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &json!({"format": rig.format, "mm_per_unit": rig.mm_per_unit, "cameras": cams, "warnings": warnings})
            )?
        );
        return Ok(());
    }
    println!(
        "{}: {:?} calibration, {} cameras, translations in {} mm units",
        args.file.display(),
        rig.format,
        rig.cameras.len(),
        rig.mm_per_unit
    );
    println!(
        "{:<24} {:>30} {:>26} {:>11}",
        "camera", "centre (mm)", "viewing direction", "size"
    );
    for c in &rig.cameras {
        let p = c.pose();
        println!(
            "{:<24} {:>9.1} {:>9.1} {:>9.1}   {:>7.3} {:>7.3} {:>7.3}   {:>5}x{}",
            p.name,
            p.centre[0],
            p.centre[1],
            p.centre[2],
            p.direction[0],
            p.direction[1],
            p.direction[2],
            p.size[0],
            p.size[1]
        );
        for (x, uv) in points.iter().zip(points.iter().map(|x| c.project(*x))) {
            match uv {
                Some([u, v]) => println!("    {x:?} -> ({u:.4}, {v:.4}) px"),
                None => println!("    {x:?} -> behind the camera"),
            }
        }
    }
    for w in &warnings {
        eprintln!("{w}");
    }
    Ok(())
}

#[derive(Args, Clone)]
#[command(allow_negative_numbers = true)]
pub struct CarveArgs {
    /// Calibration file (see `voxkin calib show --help`).
    #[arg(long, value_name = "FILE")]
    calib: PathBuf,
    /// Unit of the calibration's translations [default: by format].
    #[arg(long, value_name = "UNIT", value_parser = parse_units)]
    calib_units: Option<f64>,
    /// Masks: DIR/<camera name>/<frame>.png (or .jpg), matched across cameras by sorted file name.
    #[arg(long, value_name = "DIR")]
    masks: PathBuf,
    /// Capture volume x0,y0,z0,x1,y1,z1 in mm (world axes of the calibration).
    #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", allow_hyphen_values = true, value_parser = parse_bounds)]
    bounds: ([f64; 3], [f64; 3]),
    /// Voxel edge length in mm.
    #[arg(long, value_name = "MM", value_parser = parse_positive_mm)]
    voxel_size: f64,
    /// Frames per second of the cameras (recorded with the volumes; `solve`
    /// and `capture` assume 30, and say so, when it is not given).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub(crate) threads: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    #[command(next_help_heading = "Carver options")]
    options: OptionFlags<CarveParams>,
}

#[derive(Args)]
pub struct CarveCmd {
    #[command(flatten)]
    carve: CarveArgs,
    /// Output directory of PLY frames (new or empty; --force replaces an earlier run's).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace the output folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
}

fn list_pngs(dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let rd = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: cannot read mask folder: {e}", dir.display()))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| {
                ["png", "jpg", "jpeg"].contains(&x.to_ascii_lowercase().to_str().unwrap_or(""))
            })
        })
        .collect();
    v.sort_by(|a, b| {
        natural_cmp(
            &a.file_name().unwrap().to_string_lossy(),
            &b.file_name().unwrap().to_string_lossy(),
        )
    });
    Ok(v)
}

/// Mask files per camera, checked for equal frame counts.
fn mask_frames(rig: &Rig, dir: &Path) -> Result<Vec<Vec<PathBuf>>, CliError> {
    let mut per_cam = Vec::new();
    for c in &rig.cameras {
        let d = dir.join(&c.name);
        if !d.is_dir() {
            return Err(format!("{}: no mask folder for camera '{}'", d.display(), c.name).into());
        }
        per_cam.push(list_pngs(&d)?);
    }
    let n = per_cam[0].len();
    if n == 0 {
        return Err(format!(
            "{}: no .png or .jpg masks for camera '{}'",
            dir.join(&rig.cameras[0].name).display(),
            rig.cameras[0].name
        )
        .into());
    }
    for (c, f) in rig.cameras.iter().zip(&per_cam) {
        if f.len() != n {
            return Err(format!(
                "camera '{}' has {} mask frames but '{}' has {n}",
                c.name,
                f.len(),
                rig.cameras[0].name
            )
            .into());
        }
    }
    Ok(per_cam)
}

fn load_mask(path: &Path) -> Result<(Vec<u8>, usize, usize), CliError> {
    let img = image::open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?
        .to_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}

/// Carves every frame; calls `sink(frame, volume)` in frame order.
pub fn carve_all(
    args: &CarveArgs,
    mut sink: impl FnMut(usize, voxkin::volume::PointVolume) -> Result<(), CliError>,
) -> Result<usize, CliError> {
    let rig = load_rig(&args.calib, args.calib_units)?;
    let (lo, hi) = args.bounds;
    let grid = VoxelGrid::from_bounds(lo, hi, args.voxel_size)?;
    let frames = mask_frames(&rig, &args.masks)?;
    let params = args.options.apply(CarveParams::default())?;
    let min_seen = params.min_seen;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(voxkin::limits::check_threads(args.threads)?)
        .build()?;
    let carver = pool.install(|| Carver::new(&rig.cameras, grid, params))?;
    if !args.quiet {
        let few = carver.share_seen_by_fewer_than(2);
        eprintln!(
            "{:.1}% of the bounds is seen by fewer than two cameras{}",
            100.0 * few,
            if min_seen >= 2 {
                " and stays empty"
            } else {
                ""
            }
        );
    }
    let n = frames[0].len();
    let pb = progress(n as u64, args.quiet, "carve");
    for t in 0..n {
        let masks: Vec<(Vec<u8>, usize, usize)> = pool.install(|| {
            frames
                .par_iter()
                .map(|f| load_mask(&f[t]))
                .collect::<Result<_, _>>()
        })?;
        let views: Vec<MaskView> = masks
            .iter()
            .map(|(d, w, h)| MaskView::packed(d, *w, *h))
            .collect();
        let vol = pool
            .install(|| carver.carve(&views))
            .map_err(|e| format!("frame {} ({}): {e}", t, frames[0][t].display()))?;
        sink(t, vol)?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(n)
}

pub fn run_carve(cmd: CarveCmd) -> Result<(), CliError> {
    if let Some(f) = cmd.carve.fps {
        super::solve::check_fps(f)?;
    }
    // Frames go to a temporary folder that replaces --out only when every
    // frame is carved: an error leaves the old folder (or none) behind.
    let out_dir = voxkin::fsutil::OutputDir::create(&cmd.out, cmd.force)?;
    let out = out_dir.path().to_path_buf();
    let mut total = 0usize;
    let n = carve_all(&cmd.carve, |t, vol| {
        total += vol.len();
        voxkin::ply::write_volume(&out.join(format!("frame_{t:04}.ply")), &vol)?;
        Ok(())
    })?;
    // What the frames are, for `solve`: the frame rate among it.
    let meta = json!({
        "written_by": "voxkin carve",
        "frames": n,
        "fps": cmd.carve.fps,
        "voxel_size_mm": cmd.carve.voxel_size,
        "bounds_mm": [cmd.carve.bounds.0, cmd.carve.bounds.1],
        "calibration": cmd.carve.calib.display().to_string(),
    });
    voxkin::fsutil::write_atomic(
        &out.join(super::solve::SEQUENCE_META),
        &serde_json::to_vec_pretty(&meta)?,
    )?;
    out_dir
        .commit("carve")
        .map_err(|e| format!("{}: {e}", cmd.out.display()))?;
    let out = cmd.out.clone();
    if !cmd.carve.quiet {
        eprintln!(
            "carved {n} frames ({:.0} voxels a frame) into {}",
            total as f64 / n as f64,
            out.display()
        );
    }
    Ok(())
}

#[derive(Args)]
pub struct SegmentCmd {
    /// Images: DIR/<camera>/<frame>.png (or .jpg), one folder per camera.
    #[arg(long, value_name = "DIR")]
    images: PathBuf,
    /// Empty-scene images in the same layout; default: the temporal median of the sequence.
    #[arg(long, value_name = "DIR")]
    background: Option<PathBuf>,
    /// RGB distance above which a pixel is foreground.
    #[arg(long, default_value_t = 40.0)]
    threshold: f32,
    /// Remove foreground blobs smaller than this many pixels.
    #[arg(long, default_value_t = 50)]
    min_blob: usize,
    /// Fill holes smaller than this many pixels.
    #[arg(long, default_value_t = 5000)]
    max_hole: usize,
    /// Output masks: DIR/<camera>/<frame>.png.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// No progress bar or summary.
    #[arg(long)]
    quiet: bool,
    /// Replace the output folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
}

pub fn run_segment(cmd: SegmentCmd) -> Result<(), CliError> {
    use voxkin::segment::{Background, SegmentParams};
    let params = SegmentParams {
        threshold: cmd.threshold,
        min_blob: cmd.min_blob,
        max_hole: cmd.max_hole,
    };
    let mut cams: Vec<PathBuf> = std::fs::read_dir(&cmd.images)
        .map_err(|e| format!("{}: {e}", cmd.images.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    cams.sort();
    if cams.is_empty() {
        return Err(format!("{}: no camera folders", cmd.images.display()).into());
    }
    let images_in = |d: &Path| -> Result<Vec<PathBuf>, CliError> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| format!("{}: {e}", d.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().is_some_and(|x| {
                    ["png", "jpg", "jpeg"].contains(&x.to_ascii_lowercase().to_str().unwrap_or(""))
                })
            })
            .collect();
        v.sort_by(|a, b| {
            natural_cmp(
                &a.file_name().unwrap().to_string_lossy(),
                &b.file_name().unwrap().to_string_lossy(),
            )
        });
        Ok(v)
    };
    let load = |p: &PathBuf| {
        image::open(p)
            .map(|i| i.to_rgb8())
            .map_err(|e| format!("{}: {e}", p.display()))
    };
    let out_dir = voxkin::fsutil::OutputDir::create(&cmd.out, cmd.force)?;
    let pb = progress(cams.len() as u64, cmd.quiet, "segment");
    let mut written = 0usize;
    for cam in &cams {
        let name = cam.file_name().unwrap();
        let files = images_in(cam)?;
        // The median background holds every frame of a camera (twice with
        // its copy): estimated and checked before anything is decoded.
        if let Some(first) = files.first() {
            let (w, h) =
                image::image_dimensions(first).map_err(|e| format!("{}: {e}", first.display()))?;
            voxkin::limits::check(
                &format!(
                    "segmenting {} frames of camera {}",
                    files.len(),
                    name.to_string_lossy()
                ),
                &[files.len() as u64, w as u64, h as u64, 3, 2],
            )?;
        }
        let frames: Vec<image::RgbImage> = files.iter().map(load).collect::<Result<_, _>>()?;
        let bg_frames = match &cmd.background {
            Some(b) => images_in(&b.join(name))?
                .iter()
                .map(load)
                .collect::<Result<Vec<_>, _>>()?,
            None => frames.clone(),
        };
        let bg = Background::median(&bg_frames)
            .map_err(|e| format!("camera {}: {e}", name.to_string_lossy()))?;
        let out = out_dir.path().join(name);
        std::fs::create_dir_all(&out)?;
        for (f, img) in files.iter().zip(&frames) {
            let m = bg
                .segment(img, &params)
                .map_err(|e| format!("{}: {e}", f.display()))?;
            let mask = image::GrayImage::from_raw(img.width(), img.height(), m).unwrap();
            let target = out.join(f.with_extension("png").file_name().unwrap());
            mask.save(&target)
                .map_err(|e| format!("{}: {e}", target.display()))?;
            written += 1;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    out_dir
        .commit("segment")
        .map_err(|e| format!("{}: {e}", cmd.out.display()))?;
    if !cmd.quiet {
        eprintln!(
            "segmented {written} images of {} cameras into {}",
            cams.len(),
            cmd.out.display()
        );
    }
    Ok(())
}

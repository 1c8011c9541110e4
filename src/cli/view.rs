//! `voxkin view`: a BVH motion as one self-contained HTML page.

use super::CliError;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct ViewArgs {
    /// The BVH motion to view.
    bvh: PathBuf,
    /// Solve sidecar whose skeleton curves are drawn over the motion
    /// [default: the BVH path with .json, when it exists].
    #[arg(long, value_name = "FILE")]
    sidecar: Option<PathBuf>,
    /// Draw the motion alone, without the sidecar's skeleton curves.
    #[arg(long, conflicts_with = "sidecar")]
    no_curves: bool,
    /// Folder of the PLY volumes the BVH was solved from: each frame's
    /// voxels are drawn too (surface voxels, at most 4000 a frame).
    #[arg(long, value_name = "DIR")]
    volumes: Option<PathBuf>,
    /// Up axis of those volumes' world [default: the sidecar's, else y].
    #[arg(long, value_name = "y|z")]
    up: Option<voxkin::synth::Up>,
    /// Output HTML page [default: the BVH path with .html].
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Do not open the page in a browser.
    #[arg(long)]
    no_open: bool,
    /// Print nothing.
    #[arg(long)]
    quiet: bool,
}

/// Opens `page` with the desktop's browser when there is a desktop.
fn open_in_browser(page: &std::path::Path) -> bool {
    let opener = if cfg!(target_os = "macos") {
        "open"
    } else if cfg!(windows) {
        "explorer"
    } else if std::env::var_os("DISPLAY").is_some() || std::env::var_os("WAYLAND_DISPLAY").is_some()
    {
        "xdg-open"
    } else {
        return false;
    };
    std::process::Command::new(opener)
        .arg(page)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .is_ok()
}

/// Each frame's surface voxels (at most 4000, evenly thinned) in the BVH's
/// units and Y-up axes.
fn load_voxels(
    dir: &std::path::Path,
    args: &ViewArgs,
    sidecar: Option<&std::path::Path>,
    frames: usize,
) -> Result<Vec<Vec<[f64; 3]>>, CliError> {
    let side: Option<serde_json::Value> = sidecar
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|b| serde_json::from_slice(&b).ok());
    let z_up = match args.up {
        Some(voxkin::synth::Up::Z) => true,
        Some(voxkin::synth::Up::Y) => false,
        None => side.as_ref().is_some_and(|s| s["input_up"] == "z"),
    };
    let mm_per_unit = mm_per_unit(side.as_ref().and_then(|s| s["bvh_units"].as_str()))?;
    let files = voxkin::frames::list_frames(dir)?;
    if files.len() != frames {
        return Err(format!(
            "{}: {} volumes, but the BVH has {frames} frames",
            dir.display(),
            files.len()
        )
        .into());
    }
    files
        .iter()
        .map(|f| -> Result<Vec<[f64; 3]>, CliError> {
            let v = voxkin::ply::read_volume_allow_empty(f, None)?;
            let up = if z_up {
                voxkin::synth::Up::Z
            } else {
                voxkin::synth::Up::Y
            };
            let surface = voxkin::sequence::frame_data(&v, up).points;
            let step = surface.len().div_ceil(4000).max(1);
            Ok(surface
                .iter()
                .step_by(step)
                .map(|p| [p.x / mm_per_unit, p.y / mm_per_unit, p.z / mm_per_unit])
                .collect())
        })
        .collect()
}

pub fn run(args: ViewArgs) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&args.bvh)
        .map_err(|e| format!("{}: cannot read: {e}", args.bvh.display()))?;
    // Parsed here too, so a file the page could not play is refused now.
    let bvh = voxkin::bvh::Bvh::parse(&args.bvh, &text)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.bvh.with_extension("html"));
    if out == args.bvh {
        return Err("--out would overwrite the BVH".into());
    }
    let sidecar = match (&args.sidecar, args.no_curves) {
        (_, true) => None,
        (Some(p), _) => Some(p.clone()),
        (None, _) => Some(args.bvh.with_extension("json")).filter(|p| p.is_file()),
    };
    let curves = match &sidecar {
        None => None,
        Some(p) => {
            let bytes =
                std::fs::read(p).map_err(|e| format!("{}: cannot read: {e}", p.display()))?;
            let v: serde_json::Value = serde_json::from_slice(&bytes)
                .map_err(|e| format!("{}: not a JSON sidecar: {e}", p.display()))?;
            let c = voxkin::viewer::curves_from_sidecar(&v)
                .map_err(|e| format!("{}: {e}", p.display()))?;
            if c.len() != bvh.frame_count {
                return Err(format!(
                    "{}: {} frames, but the BVH has {}",
                    p.display(),
                    c.len(),
                    bvh.frame_count
                )
                .into());
            }
            Some(c)
        }
    };
    let voxels = match &args.volumes {
        None => None,
        Some(dir) => Some(load_voxels(
            dir,
            &args,
            sidecar.as_deref(),
            bvh.frame_count,
        )?),
    };
    let title = args
        .bvh
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let page =
        voxkin::viewer::html_with_voxels(&text, &title, curves.as_deref(), voxels.as_deref());
    voxkin::fsutil::write_atomic(&out, page.as_bytes())
        .map_err(|e| format!("{}: {e}", out.display()))?;
    let opened = !args.no_open && open_in_browser(&out);
    if !args.quiet {
        eprintln!(
            "wrote {} ({} frames, {} joints{}){}",
            out.display(),
            bvh.frame_count,
            bvh.joints.len(),
            if curves.is_some() {
                ", skeleton curves"
            } else {
                ""
            },
            if opened {
                "; opened in the browser"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Millimetres per BVH unit from the sidecar's `bvh_units`: "mm", "cm",
/// "m" (also when absent), or "<number> mm" (what a sidecar written
/// through the C ABI with another unit says, e.g. "25.4 mm" for inches).
fn mm_per_unit(units: Option<&str>) -> Result<f64, String> {
    match units {
        Some("mm") => Ok(1.0),
        Some("cm") => Ok(10.0),
        Some("m") | None => Ok(1000.0),
        Some(u) => u
            .strip_suffix(" mm")
            .and_then(|x| x.trim().parse::<f64>().ok())
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| {
                format!("unknown bvh_units '{u}' in the sidecar (mm, cm, m or '<number> mm')")
            }),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn sidecar_units_by_name_or_as_millimetres() {
        use super::mm_per_unit;
        assert_eq!(mm_per_unit(Some("cm")), Ok(10.0));
        assert_eq!(mm_per_unit(None), Ok(1000.0));
        assert_eq!(mm_per_unit(Some("25.4 mm")), Ok(25.4));
        assert!(mm_per_unit(Some("-1 mm")).is_err());
        assert!(mm_per_unit(Some("furlong"))
            .unwrap_err()
            .contains("furlong"));
    }
}

//! `voxkin skeleton`: the per-frame NSS solver over a PLY sequence.

use super::options::OptionFlags;
use super::{parse_positive_mm, progress, CliError};
use clap::Args;
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use voxkin::frames::list_frames;
use voxkin::model::FrameModel;
use voxkin::skeleton::SkeletonCurve;
use voxkin::solver::{NssParams, StageTimings};

#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct SkeletonArgs {
    /// Directory of PLY frames (natural file-name order).
    voldir: PathBuf,
    /// Output JSON file with every frame's skeleton curve and frame model.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Voxel size in mm for files whose header does not state it [default: inferred].
    #[arg(long, value_name = "MM", value_parser = parse_positive_mm)]
    voxel_size: Option<f64>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    #[command(next_help_heading = "Solver options")]
    solver: OptionFlags<NssParams>,
}

#[derive(Serialize)]
struct FrameOut {
    file: String,
    voxels: usize,
    dropped_voxels: usize,
    leaves: usize,
    loops: usize,
    skeleton: SkeletonCurve,
    model: FrameModel,
    timings: StageTimings,
}

pub fn run(args: SkeletonArgs) -> Result<(), CliError> {
    let params = args.solver.apply(NssParams::default())?;
    let solver = params.validate()?;
    let files = list_frames(&args.voldir)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(voxkin::limits::check_threads(args.threads)?)
        .build()?;
    let pb = progress(files.len() as u64, args.quiet, "skeleton");
    let frames: Vec<FrameOut> = pool.install(|| {
        files
            .par_iter()
            .map(|f| -> Result<FrameOut, CliError> {
                let v = voxkin::ply::read_volume(f, args.voxel_size)?;
                let sol = solver
                    .solve(&v)
                    .map_err(|e| format!("{}: {e}", f.display()))?;
                pb.inc(1);
                Ok(FrameOut {
                    file: f.file_name().unwrap().to_string_lossy().into_owned(),
                    voxels: v.len(),
                    dropped_voxels: sol.dropped_voxels,
                    leaves: sol.skeleton.leaves().len(),
                    loops: sol.loops,
                    skeleton: sol.skeleton,
                    model: sol.model,
                    timings: sol.timings,
                })
            })
            .collect::<Result<_, _>>()
    })?;
    pb.finish_and_clear();
    let json = serde_json::to_vec_pretty(&serde_json::json!({ "units": "mm", "frames": frames }))?;
    voxkin::fsutil::write_atomic(&args.out, &json)
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    if !args.quiet {
        let leaves: Vec<usize> = frames.iter().map(|f| f.leaves).collect();
        let mean_ms = frames
            .iter()
            .map(|f| f.timings.graph + f.timings.isomap + f.timings.shells + f.timings.skeleton)
            .sum::<f64>()
            / frames.len() as f64
            * 1e3;
        eprintln!(
            "solved {} frames ({:.1} ms a frame); leaf counts: min {} max {}; wrote {}",
            frames.len(),
            mean_ms,
            leaves.iter().min().unwrap(),
            leaves.iter().max().unwrap(),
            args.out.display()
        );
    }
    Ok(())
}

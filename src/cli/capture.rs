//! `voxkin capture`: carve every frame and solve the sequence to BVH, with
//! no intermediate directory.

use super::carve::{carve_all, CarveArgs};
use super::options::OptionFlags;
use super::CliError;
use clap::Args;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::progress::Progress;
use voxkin::sequence::{Sequence, SequenceFrame, SequenceParams};
use voxkin::solver::{FrameSolution, NssParams, SolveError};

#[derive(Args)]
pub struct CaptureCmd {
    #[command(flatten)]
    carve: CarveArgs,
    /// Output BVH.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Sidecar JSON [default: the BVH path with .json].
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Also write PNG figures of every stage into this folder.
    #[arg(long, value_name = "DIR")]
    figures: Option<PathBuf>,
    /// Replace the --figures folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
    /// BVH length unit.
    #[arg(long, value_enum, default_value = "m")]
    units: super::solve::Units,
    /// Write the motion unfiltered (as --cutoff-hz off).
    #[arg(long)]
    no_filter: bool,
    /// Stop at the paper's pass 3: no model-based tracking (pass 4).
    #[arg(long)]
    no_track: bool,
    #[command(flatten)]
    #[command(next_help_heading = "Sequence options (passes 2-4; up is the calibration world's)")]
    sequence: OptionFlags<SequenceParams>,
    #[command(flatten)]
    #[command(next_help_heading = "Per-frame solver options (pass 1)")]
    solver: OptionFlags<NssParams>,
}

pub fn run(cmd: CaptureCmd) -> Result<(), CliError> {
    let (fps, note) = super::solve::fps_or_assumed(cmd.carve.fps, None, cmd.carve.quiet)?;
    // Every parameter and output path is checked before any carving.
    let mut params = cmd.sequence.apply(SequenceParams {
        fps,
        track: (!cmd.no_track).then(voxkin::sequence::track::TrackParams::default),
        ..SequenceParams::default()
    })?;
    if cmd.no_filter {
        params.cutoff_hz = None;
    }
    params
        .validate()
        .map_err(|e| format!("--cutoff-hz/--fps: {e}"))?;
    let up = params.up;
    let solver = cmd.solver.apply(NssParams::default())?.validate()?;
    if let Some(n) = note {
        eprintln!("{n}");
    }
    let report_path = cmd
        .report
        .clone()
        .unwrap_or_else(|| cmd.out.with_extension("json"));
    let mut outputs =
        voxkin::fsutil::OutputFiles::new(&[("--out", &cmd.out), ("--report", &report_path)])?;
    let figures = cmd
        .figures
        .as_ref()
        .map(|d| voxkin::fsutil::OutputDir::create(d, cmd.force))
        .transpose()?;
    let t_start = std::time::Instant::now();
    // Every pass on `--threads` workers.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(voxkin::limits::check_threads(cmd.carve.threads)?)
        .build()?;
    // Each carved frame is solved and only what passes 2-4 need is kept
    // (the frame model and surface voxels); whole solutions only for
    // --figures.
    let keep_solutions = figures.is_some();
    let mut frames: Vec<SequenceFrame> = Vec::new();
    let mut results: Vec<Result<FrameSolution, SolveError>> = Vec::new();
    let n = pool.install(|| {
        carve_all(&cmd.carve, |_, vol| {
            let r = solver.solve(&vol);
            frames.push(SequenceFrame::of(format!("frame_{:04}", frames.len()), &r));
            if keep_solutions {
                results.push(r);
            }
            Ok(())
        })
    })?;
    let t_pass1 = t_start.elapsed().as_secs_f64();
    if frames.iter().all(|f| f.record().result.is_err()) {
        return Err("no carved frame could be solved (empty or degenerate volumes); check bounds, masks and calibration".into());
    }
    let mut sequence = Sequence::new(params.clone())?;
    let out = pool.install(|| -> Result<_, CliError> {
        sequence.extend(frames)?;
        Ok(sequence.finish(&Progress::none())?)
    })?;
    let motion = &out.motion;
    let text = Bvh::from_motion(motion, cmd.units.mm_per_unit()).to_text();
    outputs.write(0, text.as_bytes())?;
    let report = voxkin::sequence::report::sidecar(
        &sequence.records(),
        &out,
        &voxkin::sequence::report::SidecarMeta {
            fps,
            bvh_mm_per_unit: cmd.units.mm_per_unit(),
            rest_pose: params.rest_pose,
            up,
            cutoff_hz: params.cutoff_hz,
            timings: serde_json::json!({
                "carve_and_pass1": t_pass1, "pass2_normalise": out.timings.normalise,
                "pass3_motion": out.timings.motion, "pass4_track": out.timings.track,
            }),
        },
    );
    outputs.write(1, &serde_json::to_vec_pretty(&report)?)?;
    super::commit_sequence_outputs(
        outputs,
        figures,
        cmd.figures.as_deref(),
        "capture",
        &results,
        up,
        &out,
        &sequence.frame_models(),
        params.normalise.bandwidth,
    )?;
    if !cmd.carve.quiet {
        eprintln!(
            "captured {n} frames -> {} joints; wrote {} ({}) and {}",
            motion.joints.len(),
            cmd.out.display(),
            super::solve::units_note(cmd.units),
            report_path.display()
        );
    }
    Ok(())
}

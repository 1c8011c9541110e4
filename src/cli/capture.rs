//! `voxkin capture`: carve every frame and solve the sequence to BVH, with
//! no intermediate directory.

use super::carve::{carve_all, CarveArgs};
use super::CliError;
use clap::Args;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::model::FrameModel;
use voxkin::sequence::{frame_data, model_and_motion, to_y_up, SequenceParams};
use voxkin::solver::{FrameSolution, NssParams, SolveError};
use voxkin::synth::Up;
use voxkin::track::fit::FrameData;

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
    /// Joint names: humanoid (Hips, Spine, Head, LeftArm, ... when the tree
    /// is a humanoid's) or structural (root, b<branch>_l<link>).
    #[arg(long, value_enum, default_value = "humanoid")]
    names: super::solve::NamesArg,
    /// Rest pose (all rotations zero): the reference frame's posture, or
    /// every segment at its mean orientation over the sequence.
    #[arg(long, value_enum, default_value = "reference")]
    rest_pose: super::solve::RestPoseArg,
    /// Also write PNG figures of every stage into this folder.
    #[arg(long, value_name = "DIR")]
    figures: Option<PathBuf>,
    /// Replace the --figures folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
    /// BVH length unit.
    #[arg(long, value_enum, default_value = "m")]
    units: super::solve::Units,
    /// Up axis of the calibration's world (the BVH is always Y-up).
    #[arg(long, value_enum, default_value = "y")]
    up: super::solve::UpArg,
    /// Low-pass cut-off in Hz (zero-phase Butterworth, order 4).
    #[arg(long, value_name = "HZ", default_value_t = 6.0)]
    cutoff: f64,
    /// Write the motion unfiltered.
    #[arg(long)]
    no_filter: bool,
    /// Stop at the paper's pass 3: no model-based tracking (pass 4).
    #[arg(long)]
    no_track: bool,
}

pub fn run(cmd: CaptureCmd) -> Result<(), CliError> {
    let (fps, note) = super::solve::fps_or_assumed(cmd.carve.fps, None, cmd.carve.quiet)?;
    let up = match cmd.up {
        super::solve::UpArg::Y => Up::Y,
        super::solve::UpArg::Z => Up::Z,
    };
    let params = SequenceParams {
        fps,
        cutoff_hz: (!cmd.no_filter).then_some(cmd.cutoff),
        track: (!cmd.no_track).then(voxkin::track::TrackParams::default),
        up,
        naming: cmd.names.naming(),
        rest_pose: cmd.rest_pose.rest_pose(),
        ..SequenceParams::default()
    };
    // Every parameter and output path is checked before any carving.
    params
        .validate()
        .map_err(|e| format!("--cutoff/--fps: {e}"))?;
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
    let solver = NssParams::default().validate()?;
    let t_start = std::time::Instant::now();
    let mut results: Vec<Result<FrameSolution, SolveError>> = Vec::new();
    let n = carve_all(&cmd.carve, |_, vol| {
        results.push(solver.solve(&vol));
        Ok(())
    })?;
    let t_pass1 = t_start.elapsed().as_secs_f64();
    if results.iter().all(|r| r.is_err()) {
        return Err("no carved frame could be solved (empty or degenerate volumes); check bounds, masks and calibration".into());
    }
    let models: Vec<Option<FrameModel>> = results
        .iter()
        .map(|r| r.as_ref().ok().map(|s| s.model.mapped(|p| to_y_up(up, p))))
        .collect();
    let data: Vec<Option<FrameData>> = results
        .iter()
        .map(|r| r.as_ref().ok().map(|s| frame_data(&s.volume, up)))
        .collect();
    let out = model_and_motion(&models, &data, &params)?;
    let motion = &out.motion;
    let text = Bvh::from_motion(motion, cmd.units.mm_per_unit()).to_text();
    outputs.write(0, text.as_bytes())?;
    let names: Vec<String> = (0..n).map(|t| format!("frame_{t:04}")).collect();
    let report = voxkin::report::sidecar(
        &super::solve::records(&names, &results),
        &out,
        &voxkin::report::SidecarMeta {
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
    if let Some(dir) = &figures {
        let figs = voxkin::figures::sequence_figures(
            &results,
            up,
            &out,
            &models,
            params.normalise.bandwidth,
        );
        let index = voxkin::figures::write_figures(dir.path(), &figs)?;
        voxkin::fsutil::write_atomic(
            &dir.path().join("index.json"),
            &serde_json::to_vec_pretty(&index)?,
        )?;
    }
    outputs.commit()?;
    if let (Some(dir), Some(target)) = (figures, &cmd.figures) {
        dir.commit("capture --figures")
            .map_err(|e| format!("{}: {e}", target.display()))?;
    }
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

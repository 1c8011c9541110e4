//! `voxkin capture`: carve every frame and solve the sequence to BVH, with
//! no intermediate directory.

use super::carve::{carve_all, CarveArgs};
use super::CliError;
use clap::Args;
use std::path::PathBuf;
use voxkin::bvh::Bvh;
use voxkin::model::FrameModel;
use voxkin::sequence::{frame_data, model_and_motion, to_y_up, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::Up;
use voxkin::track::fit::FrameData;

#[derive(Args)]
pub struct CaptureCmd {
    #[command(flatten)]
    carve: CarveArgs,
    /// Output BVH.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Frames per second of the cameras.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// BVH length unit.
    #[arg(long, value_enum, default_value = "mm")]
    units: super::solve::Units,
    /// Up axis of the calibration's world (the BVH is always Y-up).
    #[arg(long, value_enum, default_value = "y")]
    up: super::solve::UpArg,
    /// Low-pass cut-off in Hz.
    #[arg(long, default_value_t = 6.0)]
    cutoff: f64,
    /// Write the motion unfiltered.
    #[arg(long)]
    no_filter: bool,
    /// Stop at the paper's pass 3: no model-based tracking (pass 4).
    #[arg(long)]
    no_track: bool,
}

pub fn run(cmd: CaptureCmd) -> Result<(), CliError> {
    if !(cmd.fps.is_finite() && cmd.fps > 0.0) {
        return Err(format!(
            "--fps must be finite and > 0, got {}",
            voxkin::text::num(cmd.fps)
        )
        .into());
    }
    let up = match cmd.up {
        super::solve::UpArg::Y => Up::Y,
        super::solve::UpArg::Z => Up::Z,
    };
    let params = SequenceParams {
        fps: cmd.fps,
        cutoff_hz: (!cmd.no_filter).then_some(cmd.cutoff),
        track: (!cmd.no_track).then(voxkin::track::TrackParams::default),
        up,
        ..SequenceParams::default()
    };
    // Every parameter and the output path are checked before any carving.
    params
        .validate()
        .map_err(|e| format!("--cutoff/--fps: {e}"))?;
    let mut outputs = voxkin::fsutil::OutputFiles::new(&[("--out", &cmd.out)])?;
    let solver = NssParams::default().validate()?;
    let mut models: Vec<Option<FrameModel>> = Vec::new();
    let mut data: Vec<Option<FrameData>> = Vec::new();
    let n = carve_all(&cmd.carve, |_, vol| {
        let sol = solver.solve(&vol).ok();
        models.push(sol.as_ref().map(|s| s.model.mapped(|p| to_y_up(up, p))));
        data.push(sol.as_ref().map(|s| frame_data(&s.volume, up)));
        Ok(())
    })?;
    if models.iter().all(|m| m.is_none()) {
        return Err("no carved frame could be solved (empty or degenerate volumes); check bounds, masks and calibration".into());
    }
    let motion = model_and_motion(&models, &data, &params)?.motion;
    let text = Bvh::from_motion(&motion, cmd.units.mm_per_unit()).to_text();
    outputs.write(0, text.as_bytes())?;
    outputs.commit()?;
    if !cmd.carve.quiet {
        eprintln!(
            "captured {n} frames -> {} joints; wrote {}",
            motion.joints.len(),
            cmd.out.display()
        );
    }
    Ok(())
}

//! Sub-commands of the `voxkin` tool and the argument parsers they share.

pub mod capture;
pub mod carve;
pub mod demo;
pub mod options;
pub mod skeleton;
pub mod solve;
pub mod synth;
pub mod view;

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::Path;
use voxkin::fsutil::{OutputDir, OutputFiles};
use voxkin::model::FrameModel;
use voxkin::sequence::ModelAndMotion;
use voxkin::solver::{FrameSolution, SolveError};
use voxkin::synth::Up;

/// A boxed error with a human-readable message.
pub type CliError = Box<dyn std::error::Error + Send + Sync>;

/// Parses comma-separated finite numbers.
pub fn parse_numbers(s: &str) -> Result<Vec<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .map_err(|_| format!("'{p}' is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(format!("{} is not finite", voxkin::text::num(*x)));
    }
    Ok(v)
}

/// Parses `x0,y0,z0,x1,y1,z1` (mm) into a min and max corner.
pub fn parse_bounds(s: &str) -> Result<([f64; 3], [f64; 3]), String> {
    let v = parse_numbers(s)?;
    if v.len() != 6 {
        return Err(format!(
            "bounds need 6 numbers x0,y0,z0,x1,y1,z1, got {}",
            v.len()
        ));
    }
    let (lo, hi) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
    if (0..3).any(|a| lo[a] >= hi[a]) {
        return Err(format!(
            "bounds need min < max on every axis, got min {} max {}",
            voxkin::text::nums(&lo),
            voxkin::text::nums(&hi)
        ));
    }
    Ok((lo, hi))
}

/// Parses a strictly positive, finite length in mm.
pub fn parse_positive_mm(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!(
            "must be finite and > 0, got {}",
            voxkin::text::escape(s)
        ));
    }
    Ok(v)
}

/// A progress bar on stderr when it is a terminal and `quiet` is off.
pub fn progress(len: u64, quiet: bool, what: &str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// The last step of `solve` and `capture`: the figures (when asked for)
/// written into their staging folder, then the outputs committed, then the
/// figures' folder (`target`, `--figures`) moved into place, so that no
/// output appears before every one is complete. `command` names the
/// sub-command in the figures' commit message.
#[allow(clippy::too_many_arguments)]
pub fn commit_sequence_outputs(
    outputs: OutputFiles,
    figures: Option<OutputDir>,
    target: Option<&Path>,
    command: &str,
    results: &[Result<FrameSolution, SolveError>],
    up: Up,
    out: &ModelAndMotion,
    frame_models: &[Option<FrameModel>],
    bandwidth: f64,
) -> Result<(), CliError> {
    if let Some(dir) = &figures {
        let figs = voxkin::figures::sequence_figures(results, up, out, frame_models, bandwidth);
        let index = voxkin::figures::write_figures(dir.path(), &figs)?;
        voxkin::fsutil::write_atomic(
            &dir.path().join("index.json"),
            &serde_json::to_vec_pretty(&index)?,
        )?;
    }
    outputs.commit()?;
    if let (Some(dir), Some(target)) = (figures, target) {
        dir.commit(&format!("{command} --figures"))
            .map_err(|e| format!("{}: {e}", target.display()))?;
    }
    Ok(())
}

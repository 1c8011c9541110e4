//! The whole model-and-motion capture of a volume sequence (paper section
//! 4): pass 1 (per-frame NSS, frames in parallel), pass 2 (normaliser),
//! pass 3 (motion), with per-stage timings.

use crate::model::FrameModel;
use crate::motion::{fit, Motion};
use crate::normalise::{normalise, CommonModel, NormaliseError, NormaliseParams};
use crate::solver::{FrameSolution, NssSolver, SolveError};
use crate::synth::Up;
use crate::volume::PointVolume;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use thiserror::Error;

/// Errors of the sequence pipeline.
#[derive(Debug, Error, PartialEq)]
pub enum SequenceError {
    /// No frame at all.
    #[error("the sequence has no frames")]
    NoFrames,
    /// Every frame failed to solve.
    #[error("no frame could be solved; first error (frame {frame}): {error}")]
    NothingSolved {
        /// First failing frame.
        frame: usize,
        /// Its error.
        error: SolveError,
    },
    /// The normaliser failed.
    #[error(transparent)]
    Normalise(#[from] NormaliseError),
    /// A parameter broke its rule.
    #[error("invalid parameter: {0}")]
    BadParameter(String),
}

/// Parameters of the sequence pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceParams {
    /// Pass 2 parameters.
    pub normalise: NormaliseParams,
    /// Frames per second of the sequence; default 30.
    pub fps: f64,
    /// Low-pass cut-off in Hz; `None` turns filtering off; default 6.
    pub cutoff_hz: Option<f64>,
    /// Up axis of the input world; the output is always Y-up.
    pub up: Up,
}

impl Default for SequenceParams {
    fn default() -> Self {
        SequenceParams {
            normalise: NormaliseParams::default(),
            fps: 30.0,
            cutoff_hz: Some(6.0),
            up: Up::Y,
        }
    }
}

/// Wall-clock seconds of each pass.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct PassTimings {
    /// Pass 1: per-frame NSS (all frames).
    pub per_frame: f64,
    /// Pass 2: normaliser.
    pub normalise: f64,
    /// Pass 3: motion fit and filtering.
    pub motion: f64,
}

/// Everything the pipeline produces.
#[derive(Debug)]
pub struct SequenceSolution {
    /// Per-frame results (an error where a frame could not be solved).
    pub frames: Vec<Result<FrameSolution, SolveError>>,
    /// Frame models in the output (Y-up) world.
    pub frame_models: Vec<Option<FrameModel>>,
    /// The common kinematic model.
    pub model: CommonModel,
    /// Unfiltered motion.
    pub raw: Motion,
    /// Filtered motion (equal to `raw` when filtering is off).
    pub motion: Motion,
    /// Pass timings.
    pub timings: PassTimings,
}

/// Y-up coordinates of a point given in the `up` convention.
pub fn to_y_up(up: Up, p: [f64; 3]) -> [f64; 3] {
    match up {
        Up::Y => p,
        Up::Z => [p[0], p[2], -p[1]],
    }
}

/// Runs passes 2 and 3 on solved frame models (already Y-up).
pub fn model_and_motion(
    frame_models: &[Option<FrameModel>],
    params: &SequenceParams,
) -> Result<(CommonModel, Motion, Motion, f64, f64), SequenceError> {
    let t0 = Instant::now();
    let present: Vec<FrameModel> = frame_models
        .iter()
        .map(|m| m.clone().unwrap_or_default())
        .collect();
    let model = normalise(&present, &params.normalise)?;
    let t1 = Instant::now();
    let raw = fit(&model, frame_models, params.fps);
    let motion = match params.cutoff_hz {
        Some(c) => raw.filtered(c),
        None => raw.clone(),
    };
    let t2 = Instant::now();
    Ok((
        model,
        raw,
        motion,
        (t1 - t0).as_secs_f64(),
        (t2 - t1).as_secs_f64(),
    ))
}

/// Solves a whole sequence: every frame with `solver` (in parallel on the
/// current rayon pool), then the common model and the motion.
pub fn solve_sequence(
    volumes: &[PointVolume],
    solver: &NssSolver,
    params: &SequenceParams,
) -> Result<SequenceSolution, SequenceError> {
    if volumes.is_empty() {
        return Err(SequenceError::NoFrames);
    }
    if !(params.fps.is_finite() && params.fps > 0.0) {
        return Err(SequenceError::BadParameter(format!(
            "fps must be finite and > 0, got {}",
            params.fps
        )));
    }
    if let Some(c) = params.cutoff_hz {
        if !(c.is_finite() && c > 0.0) {
            return Err(SequenceError::BadParameter(format!(
                "cut-off must be finite and > 0 Hz, got {c}"
            )));
        }
    }
    let t0 = Instant::now();
    let frames: Vec<Result<FrameSolution, SolveError>> =
        volumes.par_iter().map(|v| solver.solve(v)).collect();
    let per_frame = t0.elapsed().as_secs_f64();
    if frames.iter().all(|f| f.is_err()) {
        let error = frames[0].as_ref().unwrap_err().clone();
        return Err(SequenceError::NothingSolved { frame: 0, error });
    }
    let up = params.up;
    let frame_models: Vec<Option<FrameModel>> = frames
        .iter()
        .map(|f| f.as_ref().ok().map(|s| s.model.mapped(|p| to_y_up(up, p))))
        .collect();
    let (model, raw, motion, t_norm, t_motion) = model_and_motion(&frame_models, params)?;
    Ok(SequenceSolution {
        frames,
        frame_models,
        model,
        raw,
        motion,
        timings: PassTimings {
            per_frame,
            normalise: t_norm,
            motion: t_motion,
        },
    })
}

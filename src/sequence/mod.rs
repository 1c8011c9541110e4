//! The sequence stage (paper section 4 and beyond): passes 2–4 over the
//! per-frame models of pass 1, driven by [`Sequence`] (push each frame's
//! pass-1 result, then finish; the CLI, `capture` and the C ABI all use
//! it), with per-pass timings.
//!
//! | step | module |
//! |---|---|
//! | pass 2: branch tracks and the common kinematic model | [`mod@normalise`] |
//! | pass 3: joint frames, rotations, the paper's motion; Butterworth | [`motion`] |
//! | pass 4: shapes, the robust pose fit, tracking, functional joint centres, limb growth and removal, reusable body models | [`track`] |
//! | the sidecar report | [`report`] |
//!
//! Generic numerics (Hungarian, Kabsch, filters, quantiles) live in
//! [`crate::algo`].

pub mod motion;
pub mod normalise;
pub mod report;
pub mod track;

use crate::model::FrameModel;
use crate::naming::Naming;
use crate::progress::Progress;
use crate::sequence::motion::{fit, Motion};
use crate::sequence::normalise::{normalise, CommonModel, NormaliseError, NormaliseParams};
use crate::sequence::report::{FrameRecord, FrameSummary};
use crate::sequence::track::body::BodyModel;
use crate::sequence::track::fit::FrameData;
use crate::sequence::track::{
    acquire_and_track_observed, surface_data, track_with_model_observed, TrackParams, Tracked,
};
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
    #[error("no frame could be solved; first error (frame {frame}): {reason}")]
    NothingSolved {
        /// First failing frame.
        frame: usize,
        /// Why it failed.
        reason: String,
    },
    /// A pushed frame's voxels are not the size of the first frame's.
    #[error("frame {frame}: voxel size {} mm differs from {} mm of the first frame", crate::text::num(*got), crate::text::num(*expected))]
    VoxelSizeMismatch {
        /// The frame's index.
        frame: usize,
        /// Its voxel size (mm).
        got: f64,
        /// The first solved frame's (mm).
        expected: f64,
    },
    /// Memory for one more frame could not be reserved.
    #[error("out of memory for frame {0}")]
    OutOfMemory(usize),
    /// The normaliser failed.
    #[error(transparent)]
    Normalise(#[from] NormaliseError),
    /// A parameter broke its rule.
    #[error("invalid parameter: {0}")]
    BadParameter(String),
    /// The progress observer asked to stop ([`crate::progress`]).
    #[error("cancelled by the progress callback")]
    Cancelled,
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
    /// Pass 4 (model-based tracking, on by default); `None` stops at the
    /// paper's pass 3.
    pub track: Option<TrackParams>,
    /// A body model acquired from another take (see
    /// [`crate::sequence::track::ModelFile`]): pass 4 tracks it instead of acquiring
    /// one (needs `track`).
    pub body_model: Option<BodyModel>,
    /// Joint names of the output motion: humanoid when the tree is one
    /// (default), else structural; see [`crate::naming`].
    #[serde(default)]
    pub naming: Naming,
    /// The posture of the output's zero rotations: the reference frame
    /// (default) or every segment at its mean orientation.
    #[serde(default)]
    pub rest_pose: crate::sequence::motion::RestPose,
}

impl Default for SequenceParams {
    fn default() -> Self {
        SequenceParams {
            normalise: NormaliseParams::default(),
            fps: 30.0,
            cutoff_hz: Some(6.0),
            up: Up::Y,
            track: Some(TrackParams::default()),
            body_model: None,
            naming: Naming::default(),
            rest_pose: crate::sequence::motion::RestPose::default(),
        }
    }
}

impl SequenceParams {
    /// Checks every parameter; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SequenceError> {
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1e6) {
            return Err(SequenceError::BadParameter(format!(
                "fps must be in (0, 1e6] (a BVH frame time of at least 1 µs), got {}",
                crate::text::num(self.fps)
            )));
        }
        if let Some(c) = self.cutoff_hz {
            if !(c.is_finite() && c > 0.0 && c < 0.5 * self.fps) {
                return Err(SequenceError::BadParameter(format!(
                    "cut-off must be finite, > 0 and below the Nyquist frequency ({} Hz at {} fps), got {}",
                    crate::text::num(0.5 * self.fps),
                    crate::text::num(self.fps),
                    crate::text::num(c)
                )));
            }
        }
        if let Some(t) = &self.track {
            t.validate().map_err(SequenceError::BadParameter)?;
        }
        if let Some(m) = &self.body_model {
            if self.track.is_none() {
                return Err(SequenceError::BadParameter(
                    "a body model needs tracking on".into(),
                ));
            }
            m.validate()
                .map_err(|e| SequenceError::BadParameter(format!("body model: {e}")))?;
        }
        self.normalise.validate()?;
        Ok(())
    }
}

impl crate::options::Options for SequenceParams {
    const TABLE: &'static str = "sequence";

    fn table() -> &'static [crate::options::OptionSpec<Self>] {
        use crate::options::{number, on_off, parsed, show, switch, OptionSpec, SetError};
        const T: &[OptionSpec<SequenceParams>] = &[
            OptionSpec {
                key: "fps",
                values: "a number in (0, 1e6]",
                help: "frames per second (the BVH's Frame Time is 1/fps)",
                cli: false,
                get: |p| show(p.fps),
                set: |p, v| {
                    p.fps = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "cutoff_hz",
                values: "a number in (0, fps/2) | off",
                help: "low-pass cut-off of the joint angles (zero-phase Butterworth, order 4); off writes them unfiltered",
                cli: true,
                get: |p| p.cutoff_hz.map_or("off".into(), show),
                set: |p, v| {
                    p.cutoff_hz = match v {
                        "off" => None,
                        // Range and finiteness are validate()'s (one message).
                        x => Some(
                            x.parse::<f64>()
                                .map_err(|_| format!("'{x}' is not a number or off"))?,
                        ),
                    };
                    Ok(())
                },
            },
            OptionSpec {
                key: "up",
                values: "y | z",
                help: "up axis of the input world (the BVH is always Y-up)",
                cli: true,
                get: |p| p.up.to_string(),
                set: |p, v| {
                    p.up = parsed(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track",
                values: "on | off",
                help: "pass 4, model-based tracking of the frames' voxels; off stops at the paper's pass 3",
                cli: false,
                get: |p| on_off(p.track.is_some()),
                set: |p, v| {
                    p.track = if switch(v)? {
                        Some(p.track.unwrap_or_default())
                    } else {
                        None
                    };
                    Ok(())
                },
            },
            OptionSpec {
                key: "body_model",
                values: "a path | none",
                help: "track this body model (written by --model-out or voxkin_sequence_write_model) instead of acquiring one",
                cli: false,
                get: |p| if p.body_model.is_some() { "loaded" } else { "none" }.into(),
                set: |p, v| {
                    p.body_model = match v {
                        "none" | "" => None,
                        path => {
                            let text = std::fs::read_to_string(path)
                                .map_err(|e| SetError::Io(format!("{path}: {e}")))?;
                            let f = crate::sequence::track::ModelFile::parse(&text)
                                .map_err(|e| SetError::Invalid(format!("{path}: {e}")))?;
                            Some(f.model)
                        }
                    };
                    Ok(())
                },
            },
            OptionSpec {
                key: "names",
                values: "humanoid | structural",
                help: "joint names: humanoid (Hips, Spine, LeftArm, ...) when the tree is a humanoid's, or structural (root, b<branch>_l<link>)",
                cli: true,
                get: |p| p.naming.to_string(),
                set: |p, v| {
                    p.naming = parsed(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "rest_pose",
                values: "reference | mean",
                help: "the posture of zero rotations: the reference frame's, or every segment at its mean orientation",
                cli: true,
                get: |p| p.rest_pose.to_string(),
                set: |p, v| {
                    p.rest_pose = parsed(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "new_track_cost",
                values: "a number > 0",
                help: "pass 2: matching cost above which a branch starts a new track",
                cli: true,
                get: |p| show(p.normalise.new_track_cost),
                set: |p, v| {
                    p.normalise.new_track_cost = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_support",
                values: "a number in (0, 1]",
                help: "pass 2: share of frames a branch track must be seen in to enter the model",
                cli: true,
                get: |p| show(p.normalise.min_support),
                set: |p, v| {
                    p.normalise.min_support = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "bandwidth",
                values: "a number > 0",
                help: "pass 2: kernel bandwidth of the joint density, as a share of the branch length",
                cli: true,
                get: |p| show(p.normalise.bandwidth),
                set: |p, v| {
                    p.normalise.bandwidth = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_peak_mass",
                values: "a number in (0, 1]",
                help: "pass 2: share of frames that must cut near a density peak for it to be a joint",
                cli: true,
                get: |p| show(p.normalise.min_peak_mass),
                set: |p, v| {
                    p.normalise.min_peak_mass = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_joint_rotation_deg",
                values: "a number >= 0",
                help: "pass 2: bend-angle variation (10th to 90th percentile, degrees) a joint needs",
                cli: true,
                get: |p| show(p.normalise.min_joint_rotation_deg),
                set: |p, v| {
                    p.normalise.min_joint_rotation_deg = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_sigma",
                values: "a number > 0 (voxels)",
                help: "pass 4: scale of the robust (Geman-McClure) loss of the pose fit; a voxel this far outside every capsule weighs a quarter",
                cli: true,
                get: |p| show(tracker_or_default(p).fit.sigma_voxels),
                set: |p, v| {
                    tracker(p)?.fit.sigma_voxels = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_ray_tolerance",
                values: "a number >= 0 (voxels) | off",
                help: "pass 4, carved frames: only the surface voxels within this of the nearest to the model on one of their camera rays count in the fit; off counts every voxel",
                cli: true,
                get: |p| tracker_or_default(p).fit.ray_tolerance_voxels.map_or("off".into(), show),
                set: |p, v| {
                    tracker(p)?.fit.ray_tolerance_voxels = match v {
                        "off" => None,
                        x => Some(number(x)?),
                    };
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_min_limb_share",
                values: "a number in [0, 1]",
                help: "pass 4: a limb whose capsules alone explain less than this share of their surface in the median frame is removed (a copy, a ghost); 0 keeps every limb",
                cli: true,
                get: |p| show(tracker_or_default(p).min_limb_share),
                set: |p, v| {
                    tracker(p)?.min_limb_share = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_grow_limbs",
                values: "on | off",
                help: "pass 4: grow the limbs pass 2 missed where voxels no capsule explains sit at one place of the body in most frames",
                cli: true,
                get: |p| on_off(tracker_or_default(p).grow_limbs),
                set: |p, v| {
                    tracker(p)?.grow_limbs = switch(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_split_bends",
                values: "on | off",
                help: "pass 4: after the last track, give every leaf link that bends the joint the model missed (an elbow, an ankle) and track once more",
                cli: true,
                get: |p| on_off(tracker_or_default(p).split_bends),
                set: |p, v| {
                    tracker(p)?.split_bends = switch(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_persistent_share",
                values: "a number in [0, 1)",
                help: "pass 4: measure each capsule only on the voxels where the body persists in its joint's frame in this share of frames (0: every voxel)",
                cli: true,
                get: |p| show(tracker_or_default(p).persistent_share),
                set: |p, v| {
                    tracker(p)?.persistent_share = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_refine_persistent_share",
                values: "a number in [0, 1)",
                help: "pass 4's last step: refit every pose on capsules measured where the body persists in this share of frames, and end each leaf where its voxels do (no limb added or removed); 0 skips it",
                cli: true,
                get: |p| show(tracker_or_default(p).refine_persistent_share),
                set: |p, v| {
                    tracker(p)?.refine_persistent_share = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "track_grow_persistent_share",
                values: "a number in [0, 1)",
                help: "pass 4: look for the limbs the model lacks with capsules measured where the body persists in this share of frames, so that a limb swinging past the trunk is not taken for trunk (0: on every voxel)",
                cli: true,
                get: |p| show(tracker_or_default(p).grow_persistent_share),
                set: |p, v| {
                    tracker(p)?.grow_persistent_share = number(v)?;
                    Ok(())
                },
            },
        ];
        T
    }

    fn check(&self) -> Result<(), String> {
        self.validate().map_err(|e| e.to_string())
    }
}

/// The tracker's parameters, for an option that sets one: refused while
/// tracking is off (a value that would do nothing).
fn tracker(p: &mut SequenceParams) -> Result<&mut TrackParams, crate::options::SetError> {
    p.track.as_mut().ok_or_else(|| {
        crate::options::SetError::Invalid("tracking is off (track = off): nothing to tune".into())
    })
}

/// The tracker's parameters, or the defaults while tracking is off.
fn tracker_or_default(p: &SequenceParams) -> TrackParams {
    p.track.unwrap_or_default()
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
    /// Pass 4: shapes and tracking.
    pub track: f64,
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
    /// The pass-3 motion (the paper's, unfiltered).
    pub initial: Motion,
    /// Pass 4: the shaped model and its per-frame fits (`None` when
    /// tracking is off).
    pub tracked: Option<Tracked>,
    /// Unfiltered motion (the tracked one when tracking is on).
    pub raw: Motion,
    /// Filtered motion (equal to `raw` when filtering is off).
    pub motion: Motion,
    /// Pass timings.
    pub timings: PassTimings,
}

/// What passes 2–4 produce.
#[derive(Debug, Clone)]
pub struct ModelAndMotion {
    /// The common kinematic model (pass 2).
    pub model: CommonModel,
    /// The pass-3 motion (unfiltered).
    pub initial: Motion,
    /// Pass 4 (`None` when tracking is off).
    pub tracked: Option<Tracked>,
    /// Unfiltered output motion.
    pub raw: Motion,
    /// Filtered output motion.
    pub motion: Motion,
    /// Timings of passes 2–4 (pass 1 left at 0).
    pub timings: PassTimings,
}

impl ModelAndMotion {
    /// The acquired body model (pass 4) with the output's joint names
    /// (humanoid ones when the naming gave them), as `--model-out` and
    /// `voxkin_sequence_write_model` save it; `None` when tracking is off.
    pub fn body_model(&self) -> Option<BodyModel> {
        let tr = self.tracked.as_ref()?;
        let mut model = tr.model.clone();
        if self.raw.joints.len() == model.joints.len() {
            for (j, named) in model.joints.iter_mut().zip(&self.raw.joints) {
                j.name = named.name.clone();
            }
        }
        Some(model)
    }
}

/// The tracker's input for one solved frame: its surface voxels in the
/// output (Y-up) world.
pub fn frame_data(volume: &PointVolume, up: Up) -> FrameData {
    surface_data(volume, |p| to_y_up(up, p))
}

/// Y-up coordinates of a point given in the `up` convention.
pub fn to_y_up(up: Up, p: [f64; 3]) -> [f64; 3] {
    match up {
        Up::Y => p,
        Up::Z => [p[0], p[2], -p[1]],
    }
}

/// Runs passes 2–4 on solved frame models (already Y-up) and, for pass
/// 4, the frames' surface voxels (`data[t]`, Y-up; `None` where a frame
/// has none): the engine under [`Sequence::finish`], which most callers
/// want instead.
pub fn model_and_motion(
    frame_models: &[Option<FrameModel>],
    data: &[Option<FrameData>],
    params: &SequenceParams,
) -> Result<ModelAndMotion, SequenceError> {
    model_and_motion_observed(frame_models, data, params, &Progress::none())
}

/// [`model_and_motion`], reporting to `progress` (stages "normalise",
/// "motion", then "acquire" once per sweep over the frames sampled for
/// acquiring the model, on sequences longer than that sample, and "track"
/// once per sweep over every frame) and returning
/// [`SequenceError::Cancelled`] when its observer asks to stop.
pub fn model_and_motion_observed(
    frame_models: &[Option<FrameModel>],
    data: &[Option<FrameData>],
    params: &SequenceParams,
    progress: &Progress,
) -> Result<ModelAndMotion, SequenceError> {
    params.validate()?;
    let check = || {
        if progress.cancelled() {
            Err(SequenceError::Cancelled)
        } else {
            Ok(())
        }
    };
    progress.begin("normalise", 1);
    check()?;
    if data.len() != frame_models.len() {
        return Err(SequenceError::BadParameter(format!(
            "{} frame models but {} frames of voxels",
            frame_models.len(),
            data.len()
        )));
    }
    let t0 = Instant::now();
    let present: Vec<FrameModel> = frame_models
        .iter()
        .map(|m| m.clone().unwrap_or_default())
        .collect();
    let model = normalise(&present, &params.normalise)?;
    progress.end("normalise", 1);
    check()?;
    let t1 = Instant::now();
    progress.begin("motion", 1);
    let initial = fit(&model, frame_models, params.fps);
    progress.end("motion", 1);
    check()?;
    let t2 = Instant::now();
    let tracked = match params.track.as_ref() {
        None => None,
        Some(tp) => {
            let refs: Vec<Option<&FrameData>> = data
                .iter()
                .map(|d| d.as_ref().filter(|d| !d.points.is_empty()))
                .collect();
            Some(match &params.body_model {
                Some(m) => track_with_model_observed(m, &refs, params.fps, tp, progress)
                    .map_err(|e| SequenceError::BadParameter(format!("body model: {e}")))?,
                None => {
                    let trusted: Vec<bool> = initial
                        .quality
                        .iter()
                        .map(|q| q.missing_tracks.is_empty() && !q.unsolved)
                        .collect();
                    acquire_and_track_observed(
                        &initial,
                        &refs,
                        &trusted,
                        model.reference_frame,
                        tp,
                        progress,
                    )
                }
            })
        }
    };
    check()?;
    let mut raw = match &tracked {
        Some(t) => t.motion.clone(),
        None => initial.clone(),
    };
    // Each leaf's thickness: the median of the mean radii of the capsules
    // along its limb (the leaf's joint and its ancestors up to the first
    // branching joint). A head is thick all along, an arm thin; one
    // capsule stretched over whatever its link takes in (a hand's, over
    // a sweep) does not decide.
    let thickness: Option<Vec<f64>> = tracked.as_ref().map(|t| {
        let joints = &t.motion.joints;
        let mut children = vec![0usize; joints.len()];
        for j in joints {
            if let Some(p) = j.parent {
                children[p] += 1;
            }
        }
        let mut radii: Vec<Vec<f64>> = vec![Vec::new(); joints.len()];
        for c in &t.model.capsules {
            if let Some(r) = radii.get_mut(c.joint) {
                r.push(0.5 * (c.ra + c.rb));
            }
        }
        (0..joints.len())
            .map(|leaf| {
                let mut along: Vec<f64> = Vec::new();
                let mut j = leaf;
                loop {
                    along.extend(&radii[j]);
                    match joints[j].parent {
                        Some(p) if children[p] == 1 && joints[p].parent.is_some() => j = p,
                        _ => break,
                    }
                }
                if along.is_empty() {
                    return 0.0;
                }
                along.sort_by(|a, b| a.total_cmp(b));
                along[along.len() / 2]
            })
            .collect()
    });
    crate::naming::apply(&mut raw, params.naming, thickness.as_deref());
    if params.rest_pose == crate::sequence::motion::RestPose::Mean {
        raw = raw.with_mean_rest_pose();
    }
    let motion = match params.cutoff_hz {
        Some(c) => raw.filtered(c),
        None => raw.clone(),
    };
    let t3 = Instant::now();
    Ok(ModelAndMotion {
        model,
        initial,
        tracked,
        raw,
        motion,
        timings: PassTimings {
            per_frame: 0.0,
            normalise: (t1 - t0).as_secs_f64(),
            motion: (t2 - t1).as_secs_f64(),
            track: (t3 - t2).as_secs_f64(),
        },
    })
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
    params.validate()?;
    let t0 = Instant::now();
    let frames: Vec<Result<FrameSolution, SolveError>> =
        volumes.par_iter().map(|v| solver.solve(v)).collect();
    let per_frame = t0.elapsed().as_secs_f64();
    let mut sequence = Sequence::new(params.clone())?;
    sequence.extend(
        frames
            .par_iter()
            .enumerate()
            .map(|(t, f)| SequenceFrame::of(format!("frame_{t:04}"), f))
            .collect(),
    )?;
    let out = sequence.finish(&Progress::none())?;
    Ok(SequenceSolution {
        frame_models: sequence.frame_models(),
        frames,
        model: out.model,
        initial: out.initial,
        tracked: out.tracked,
        raw: out.raw,
        motion: out.motion,
        timings: PassTimings {
            per_frame,
            ..out.timings
        },
    })
}

/// One frame for [`Sequence::push`]: what passes 2–4 need of its pass-1
/// result (the frame model and the surface voxels, in the input world)
/// and what the sidecar keeps of it. Cheap to build on worker threads.
#[derive(Debug, Clone)]
pub struct SequenceFrame {
    record: FrameRecord,
    solved: Option<SolvedFrame>,
}

/// The parts of a solved frame the sequence keeps.
#[derive(Debug, Clone)]
struct SolvedFrame {
    model: FrameModel,
    /// Surface voxel centres (input world).
    surface: Vec<[f64; 3]>,
    /// Camera centres of a carved frame (input world).
    viewpoints: Vec<[f64; 3]>,
    voxel_size: f64,
}

impl SequenceFrame {
    /// A solved frame named `name` (e.g. its file stem).
    pub fn solved(name: impl Into<String>, frame: &FrameSolution) -> SequenceFrame {
        let d = surface_data(&frame.volume, |p| p);
        SequenceFrame {
            record: FrameRecord {
                name: name.into(),
                result: Ok(FrameSummary::of(frame)),
            },
            solved: Some(SolvedFrame {
                model: frame.model.clone(),
                surface: d.points.iter().map(|p| (*p).into()).collect(),
                viewpoints: d.viewpoints.iter().map(|p| (*p).into()).collect(),
                voxel_size: d.voxel_size,
            }),
        }
    }

    /// A frame pass 1 could not solve, and why: passes 3–4 interpolate
    /// its pose and flag it.
    pub fn unsolved(name: impl Into<String>, reason: impl Into<String>) -> SequenceFrame {
        SequenceFrame {
            record: FrameRecord {
                name: name.into(),
                result: Err(reason.into()),
            },
            solved: None,
        }
    }

    /// A pass-1 result, solved or not.
    pub fn of(
        name: impl Into<String>,
        result: &Result<FrameSolution, SolveError>,
    ) -> SequenceFrame {
        match result {
            Ok(f) => SequenceFrame::solved(name, f),
            Err(e) => SequenceFrame::unsolved(name, e.to_string()),
        }
    }

    /// What the sidecar records of the frame: its name, and its summary
    /// or why pass 1 could not solve it.
    pub fn record(&self) -> &FrameRecord {
        &self.record
    }
}

/// The sequence stage (passes 2–4) as one driver: push every frame's
/// pass-1 result in order, then [`finish`](Sequence::finish). The CLI's
/// `solve` and `capture`, the demo and the C ABI's `voxkin_sequence` all
/// drive it. Frames are kept in the input world; `finish` maps them to
/// the Y-up output world by the `up` parameter of that moment. Memory:
/// each frame's model and surface voxels.
#[derive(Debug, Clone)]
pub struct Sequence {
    params: SequenceParams,
    frames: Vec<SequenceFrame>,
}

impl Sequence {
    /// An empty sequence; `params` are checked ([`SequenceParams::validate`]).
    pub fn new(params: SequenceParams) -> Result<Sequence, SequenceError> {
        params.validate()?;
        Ok(Sequence {
            params,
            frames: Vec::new(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &SequenceParams {
        &self.params
    }

    /// Sets one parameter by name (the `sequence` option table of
    /// [`crate::options`]); the sequence is unchanged when it is refused.
    pub fn set_option(
        &mut self,
        key: &str,
        value: &str,
    ) -> Result<(), crate::options::OptionError> {
        use crate::options::Options;
        self.params.set_option(key, value)
    }

    /// One parameter's current value as text.
    pub fn get_option(&self, key: &str) -> Result<String, crate::options::OptionError> {
        use crate::options::Options;
        self.params.get_option(key)
    }

    /// Frames pushed so far.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// No frame pushed yet.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Voxel size (mm) of the first solved frame.
    pub fn voxel_size(&self) -> Option<f64> {
        self.frames
            .iter()
            .find_map(|f| f.solved.as_ref().map(|s| s.voxel_size))
    }

    /// Appends the next frame. Refused, leaving the sequence unchanged,
    /// when its voxels are not the size of the first solved frame's.
    pub fn push(&mut self, frame: SequenceFrame) -> Result<(), SequenceError> {
        let t = self.frames.len();
        if let (Some(f), Some(expected)) = (&frame.solved, self.voxel_size()) {
            if (f.voxel_size - expected).abs() > 1e-9 * expected {
                return Err(SequenceError::VoxelSizeMismatch {
                    frame: t,
                    got: f.voxel_size,
                    expected,
                });
            }
        }
        self.frames
            .try_reserve(1)
            .map_err(|_| SequenceError::OutOfMemory(t))?;
        self.frames.push(frame);
        Ok(())
    }

    /// Appends frames in order ([`push`](Sequence::push) each); on an
    /// error the frames before the refused one stay pushed.
    pub fn extend(&mut self, frames: Vec<SequenceFrame>) -> Result<(), SequenceError> {
        frames.into_iter().try_for_each(|f| self.push(f))
    }

    /// What the sidecar records of each pushed frame.
    pub fn records(&self) -> Vec<FrameRecord> {
        self.frames.iter().map(|f| f.record.clone()).collect()
    }

    /// The pushed frames' models in the output (Y-up) world.
    pub fn frame_models(&self) -> Vec<Option<FrameModel>> {
        let up = self.params.up;
        self.frames
            .iter()
            .map(|f| {
                f.solved
                    .as_ref()
                    .map(|s| s.model.mapped(|p| to_y_up(up, p)))
            })
            .collect()
    }

    /// Runs passes 2–4 on the frames pushed so far (on the current rayon
    /// pool), reporting to `progress`. The sequence is kept: more frames
    /// or other parameters can follow and `finish` run again.
    pub fn finish(&self, progress: &Progress) -> Result<ModelAndMotion, SequenceError> {
        if self.frames.is_empty() {
            return Err(SequenceError::NoFrames);
        }
        if self.frames.iter().all(|f| f.solved.is_none()) {
            let reason = match &self.frames[0].record.result {
                Err(e) => e.clone(),
                Ok(_) => unreachable!("frame 0 is unsolved"),
            };
            return Err(SequenceError::NothingSolved { frame: 0, reason });
        }
        let up = self.params.up;
        let data: Vec<Option<FrameData>> = self
            .frames
            .par_iter()
            .map(|f| {
                f.solved.as_ref().map(|s| {
                    let map = |p: &[f64; 3]| nalgebra::Vector3::from(to_y_up(up, *p));
                    FrameData::new(
                        s.surface.iter().map(map).collect(),
                        s.voxel_size,
                        s.viewpoints.iter().map(map).collect(),
                    )
                })
            })
            .collect();
        model_and_motion_observed(&self.frame_models(), &data, &self.params, progress)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::options::Options;

    #[test]
    fn tracker_options_set_pass_4_and_are_refused_while_tracking_is_off() {
        let mut p = SequenceParams::default();
        p.set_option("track_persistent_share", "0.5").unwrap();
        p.set_option("track_sigma", "3").unwrap();
        p.set_option("track_ray_tolerance", "off").unwrap();
        p.set_option("track_min_limb_share", "0").unwrap();
        p.set_option("track_grow_limbs", "off").unwrap();
        p.set_option("track_split_bends", "off").unwrap();
        p.set_option("track_refine_persistent_share", "0").unwrap();
        let t = p.track.unwrap();
        assert_eq!(t.refine_persistent_share, 0.0);
        assert_eq!(t.persistent_share, 0.5);
        assert_eq!(t.fit.sigma_voxels, 3.0);
        assert_eq!(t.fit.ray_tolerance_voxels, None);
        assert_eq!(t.min_limb_share, 0.0);
        assert!(!t.grow_limbs);
        assert!(!t.split_bends);
        assert_eq!(p.get_option("track_ray_tolerance").unwrap(), "off");
        p.set_option("track_ray_tolerance", "1.5").unwrap();
        assert_eq!(p.track.unwrap().fit.ray_tolerance_voxels, Some(1.5));
        // The tracker's own rules refuse a value and leave it as it was.
        let e = p.set_option("track_persistent_share", "1").unwrap_err();
        assert!(
            e.to_string().contains("persistent_share must be in [0, 1)"),
            "{e}"
        );
        assert_eq!(p.track.unwrap().persistent_share, 0.5);
        let e = p.set_option("track_sigma", "-2").unwrap_err();
        assert!(e.to_string().contains("track_sigma"), "{e}");
        // A tracker value with tracking off would do nothing: refused.
        p.set_option("track", "off").unwrap();
        let e = p.set_option("track_sigma", "2").unwrap_err();
        assert!(e.to_string().contains("tracking is off"), "{e}");
        assert!(p.track.is_none());
        assert_eq!(
            p.get_option("track_sigma").unwrap(),
            "2",
            "the default shows"
        );
    }

    fn waving(frames: usize, voxel_mm: f64) -> Vec<PointVolume> {
        let s = crate::synth::presets::preset("human_waving", frames).unwrap();
        (0..frames).map(|t| s.scan(t, voxel_mm).unwrap()).collect()
    }

    #[test]
    fn the_driver_pushed_frame_by_frame_gives_the_batch_result() {
        let vols = waving(16, 20.0);
        let solver = crate::solver::NssParams::default().validate().unwrap();
        let params = SequenceParams {
            naming: Naming::Structural,
            ..SequenceParams::default()
        };
        let batch = solve_sequence(&vols, &solver, &params).unwrap();
        // Pushed one at a time, one unsolved, an option set after the pushes.
        let mut seq = Sequence::new(SequenceParams::default()).unwrap();
        for (t, v) in vols.iter().enumerate() {
            let name = format!("f{t}");
            let frame = if t == 5 {
                SequenceFrame::unsolved(name, "lost")
            } else {
                SequenceFrame::solved(name, &solver.solve(v).unwrap())
            };
            seq.push(frame).unwrap();
        }
        seq.set_option("names", "structural").unwrap();
        assert_eq!(seq.len(), 16);
        let out = seq.finish(&Progress::none()).unwrap();
        let records = seq.records();
        assert_eq!(records[5].result.as_ref().unwrap_err(), "lost");
        assert_eq!(records[6].name, "f6");
        assert!(out.motion.quality[5].unsolved && !out.motion.quality[4].unsolved);
        assert_eq!(out.motion.joints[0].name, "root");
        // Every frame pushed solved: the same run as the batch call.
        let mut full = Sequence::new(params).unwrap();
        for (t, v) in vols.iter().enumerate() {
            full.push(SequenceFrame::of(format!("f{t}"), &solver.solve(v)))
                .unwrap();
        }
        let again = full.finish(&Progress::none()).unwrap();
        let bvh = |m: &Motion| crate::bvh::Bvh::from_motion(m, 1.0).to_text();
        assert_eq!(bvh(&again.motion), bvh(&batch.motion));
        assert_eq!(full.frame_models(), batch.frame_models);
        // finish keeps the frames: it can run again.
        assert_eq!(
            bvh(&full.finish(&Progress::none()).unwrap().motion),
            bvh(&batch.motion)
        );
    }

    #[test]
    fn the_driver_refuses_a_frame_of_another_voxel_size_and_an_empty_finish() {
        let solver = crate::solver::NssParams::default().validate().unwrap();
        let mut seq = Sequence::new(SequenceParams::default()).unwrap();
        assert_eq!(
            seq.finish(&Progress::none()).unwrap_err(),
            SequenceError::NoFrames
        );
        seq.push(SequenceFrame::unsolved("a", "empty volume"))
            .unwrap();
        assert_eq!(
            seq.finish(&Progress::none()).unwrap_err(),
            SequenceError::NothingSolved {
                frame: 0,
                reason: "empty volume".into()
            }
        );
        let f20 = solver.solve(&waving(1, 20.0)[0]).unwrap();
        let f30 = solver.solve(&waving(1, 30.0)[0]).unwrap();
        seq.push(SequenceFrame::solved("b", &f20)).unwrap();
        let e = seq.push(SequenceFrame::solved("c", &f30)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "frame 2: voxel size 30 mm differs from 20 mm of the first frame"
        );
        assert_eq!(seq.len(), 2, "the refused frame is not kept");
        assert_eq!(seq.voxel_size(), Some(20.0));
        // A bad parameter is refused up front.
        let bad = SequenceParams {
            cutoff_hz: Some(20.0),
            ..SequenceParams::default()
        };
        assert!(matches!(
            Sequence::new(bad),
            Err(SequenceError::BadParameter(_))
        ));
    }
}

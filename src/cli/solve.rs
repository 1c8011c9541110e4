//! `voxkin solve`: PLY sequence in, BVH motion and sidecar JSON out.

use super::options::OptionFlags;
use super::{parse_positive_mm, progress, CliError};
use clap::{Args, ValueEnum};
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;
use voxkin::bvh::Bvh;
use voxkin::frames::list_frames;
use voxkin::progress::Progress;
use voxkin::sequence::track::{ModelFile, TrackParams};
use voxkin::sequence::{Sequence, SequenceFrame, SequenceParams};
use voxkin::solver::{FrameSolution, NssParams, SolveError};

#[derive(Clone, Copy, ValueEnum)]
pub enum Units {
    Mm,
    Cm,
    M,
}

impl Units {
    pub fn mm_per_unit(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::Cm => 10.0,
            Units::M => 1000.0,
        }
    }
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct SolveArgs {
    /// Directory of PLY frames (natural file-name order).
    voldir: PathBuf,
    /// Output BVH file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Frames per second of the sequence (sets Frame Time = 1/fps)
    /// [default: the fps recorded by `synth` (truth.json) or `carve --fps`
    /// (sequence.json), else 30 with a warning].
    #[arg(long)]
    fps: Option<f64>,
    /// Sidecar JSON [default: the BVH path with .json].
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Length unit of the BVH OFFSETs and root positions (metres: Blender's
    /// and bvhio's default imports show the subject life-size; cm for MotionBuilder).
    #[arg(long, value_enum, default_value = "m")]
    units: Units,
    /// Also write PNG figures of every stage into this folder.
    #[arg(long, value_name = "DIR")]
    figures: Option<PathBuf>,
    /// Replace the --figures folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
    /// Write the motion unfiltered (as --cutoff-hz off).
    #[arg(long)]
    no_filter: bool,
    /// Also write the unfiltered motion to this BVH.
    #[arg(long, value_name = "FILE")]
    raw_out: Option<PathBuf>,
    /// Voxel size in mm for files whose header does not state it [default: inferred].
    #[arg(long, value_name = "MM", value_parser = parse_positive_mm)]
    voxel_size: Option<f64>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Stop at the paper's pass 3: no model-based tracking (pass 4).
    #[arg(long)]
    no_track: bool,
    /// Write the acquired body model (tree, offsets, capsules) to FILE, to
    /// track other takes of the same subject with `--model`.
    #[arg(long, value_name = "FILE")]
    model_out: Option<PathBuf>,
    /// Track this body model (from `--model-out`) instead of acquiring one.
    #[arg(long, value_name = "FILE", conflicts_with = "no_track")]
    model: Option<PathBuf>,
    /// No progress bar or summary.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    #[command(next_help_heading = "Sequence options (passes 2-4)")]
    sequence: OptionFlags<SequenceParams>,
    #[command(flatten)]
    #[command(next_help_heading = "Per-frame solver options (pass 1)")]
    solver: OptionFlags<NssParams>,
}

/// True when `a` and `b` name the same existing or future file.
fn identity_eq(a: &std::path::Path, b: &std::path::Path) -> bool {
    let norm = |p: &std::path::Path| {
        let dir = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        dir.canonicalize()
            .ok()
            .map(|d| d.join(p.file_name().unwrap_or_default()))
    };
    match (norm(a), norm(b)) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    }
}

/// What `carve` writes beside its frames (frame rate, voxel size, bounds).
pub const SEQUENCE_META: &str = "sequence.json";

/// The frame rate recorded with a folder of volumes: `synth`'s truth.json
/// or `carve`'s sequence.json, if any.
fn recorded_fps(dir: &std::path::Path) -> Option<f64> {
    [SEQUENCE_META, "truth.json"].iter().find_map(|name| {
        let text = std::fs::read(dir.join(name)).ok()?;
        let v: serde_json::Value = serde_json::from_slice(&text).ok()?;
        v["fps"].as_f64().filter(|f| f.is_finite() && *f > 0.0)
    })
}

/// The frame rate assumed when none is given or recorded.
pub const ASSUMED_FPS: f64 = 30.0;

/// Checks a frame rate given on the command line.
pub fn check_fps(fps: f64) -> Result<(), CliError> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 1e6) {
        return Err(format!(
            "--fps must be finite and in (0, 1e6], got {}",
            voxkin::text::num(fps)
        )
        .into());
    }
    Ok(())
}

/// The frame rate to write: `--fps`, else the recorded one, else
/// [`ASSUMED_FPS`], with the note to print once the other arguments are
/// checked (a warning when assumed, a note when `--fps` differs from the
/// recorded rate).
pub fn fps_or_assumed(
    given: Option<f64>,
    recorded: Option<f64>,
    quiet: bool,
) -> Result<(f64, Option<String>), CliError> {
    if let Some(f) = given {
        check_fps(f)?;
    }
    let (fps, note) = match (given, recorded) {
        (Some(f), Some(r)) => (
            f,
            ((f - r).abs() > 1e-6 * r).then(|| {
                format!(
                    "note: --fps {} differs from the {} fps recorded with the volumes",
                    voxkin::text::num(f),
                    voxkin::text::num(r)
                )
            }),
        ),
        (Some(f), None) => (f, None),
        (None, Some(r)) => (r, None),
        (None, None) => (
            ASSUMED_FPS,
            Some(format!(
                "warning: no frame rate given or recorded; assuming {ASSUMED_FPS} fps (pass --fps)"
            )),
        ),
    };
    Ok((fps, note.filter(|_| !quiet)))
}

/// How the BVH's lengths read, for the summary line.
pub fn units_note(units: Units) -> &'static str {
    match units {
        Units::M => "lengths in metres: Blender's and bvhio's default imports show it life-size",
        Units::Cm => "lengths in centimetres: MotionBuilder's unit; Blender needs scale 0.01",
        Units::Mm => "lengths in millimetres; Blender needs scale 0.001",
    }
}

pub fn run(mut args: SolveArgs) -> Result<(), CliError> {
    let (fps, note) = fps_or_assumed(args.fps, recorded_fps(&args.voldir), args.quiet)?;
    args.fps = Some(fps);
    let mut params = args.sequence.apply(SequenceParams {
        fps,
        track: (!args.no_track).then(TrackParams::default),
        ..SequenceParams::default()
    })?;
    if args.no_filter {
        params.cutoff_hz = None;
    }
    let nss = args.solver.apply(NssParams::default())?;
    let report_path = args
        .report
        .clone()
        .unwrap_or_else(|| args.out.with_extension("json"));
    if let Some(p) = &args.model {
        let outs = [
            Some(&args.out),
            Some(&report_path),
            args.raw_out.as_ref(),
            args.model_out.as_ref(),
        ];
        for (label, t) in ["--out", "--report", "--raw-out", "--model-out"]
            .iter()
            .zip(outs)
        {
            if t.is_some_and(|t| identity_eq(p, t)) {
                return Err(
                    format!("{label} would overwrite the --model file {}", p.display()).into(),
                );
            }
        }
    }
    let body_model = match &args.model {
        None => None,
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| format!("{}: cannot read the body model: {e}", p.display()))?;
            Some(
                ModelFile::parse(&text)
                    .map_err(|e| format!("{}: {e}", p.display()))?
                    .model,
            )
        }
    };
    if args.model_out.is_some() && args.no_track {
        return Err("--model-out needs tracking (drop --no-track)".into());
    }
    let params = SequenceParams {
        body_model,
        ..params
    };
    params.validate()?;
    if let Some(n) = note {
        eprintln!("{n}");
    }
    let solver = nss.validate()?;
    let up = params.up;
    let threads = voxkin::limits::check_threads(args.threads)?;
    // Every output is checked now, written under a temporary name, and
    // renamed only when all of them are written (the BVH last).
    let mut targets: Vec<(&str, &std::path::Path)> =
        vec![("--out", &args.out), ("--report", &report_path)];
    if let Some(p) = &args.raw_out {
        targets.push(("--raw-out", p));
    }
    if let Some(p) = &args.model_out {
        targets.push(("--model-out", p));
    }
    let mut outputs = voxkin::fsutil::OutputFiles::new(&targets)?;
    let figures = args
        .figures
        .as_ref()
        .map(|d| voxkin::fsutil::OutputDir::create(d, args.force))
        .transpose()?;
    let t_start = Instant::now();
    let files = list_frames(&args.voldir)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let pb = progress(files.len() as u64, args.quiet, "solve");
    // Pass 1, streaming: each worker reads and solves its frame and keeps
    // only what passes 2-4 need (the frame model and surface voxels); the
    // whole solutions stay only for --figures.
    let first_size = voxkin::ply::read_volume_allow_empty(&files[0], args.voxel_size)?.voxel_size();
    let names: Vec<String> = files
        .iter()
        .map(|f| {
            f.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let keep_solutions = figures.is_some();
    type Solved = (SequenceFrame, Option<Result<FrameSolution, SolveError>>);
    let solved: Vec<Solved> = pool.install(|| {
        files
            .par_iter()
            .zip(&names)
            .map(|(f, name)| -> Result<Solved, CliError> {
                let v = voxkin::ply::read_volume_allow_empty(f, args.voxel_size)?;
                if (v.voxel_size() - first_size).abs() > 1e-9 * first_size {
                    return Err(format!(
                        "{}: voxel size {} mm differs from {} mm of the first frame",
                        f.display(),
                        voxkin::text::num(v.voxel_size()),
                        voxkin::text::num(first_size)
                    )
                    .into());
                }
                let r = solver.solve(&v);
                pb.inc(1);
                Ok((
                    SequenceFrame::of(name.clone(), &r),
                    keep_solutions.then_some(r),
                ))
            })
            .collect::<Result<Vec<_>, CliError>>()
    })?;
    pb.finish_and_clear();
    let t_pass1 = t_start.elapsed().as_secs_f64();
    let (frames, results): (Vec<SequenceFrame>, Vec<_>) = solved.into_iter().unzip();
    let results: Vec<Result<FrameSolution, SolveError>> = results.into_iter().flatten().collect();
    let unsolved = frames.iter().filter(|f| f.record().result.is_err()).count();
    if unsolved == frames.len() {
        let e = frames[0]
            .record()
            .result
            .as_ref()
            .err()
            .cloned()
            .unwrap_or_default();
        return Err(format!("no frame could be solved; {}: {e}", files[0].display()).into());
    }
    // Passes 2 to 4 on the same workers (`--threads` bounds the whole run).
    let mut sequence = Sequence::new(params.clone())?;
    let out = pool.install(|| -> Result<_, CliError> {
        sequence.extend(frames)?;
        Ok(sequence.finish(&Progress::none())?)
    })?;
    let (model, raw, motion) = (&out.model, &out.raw, &out.motion);
    let (t_norm, t_motion, t_track) =
        (out.timings.normalise, out.timings.motion, out.timings.track);
    let t_write0 = Instant::now();
    let mm = args.units.mm_per_unit();
    let bvh = Bvh::from_motion(motion, mm);
    outputs.write(0, bvh.to_text().as_bytes())?;
    let mut next = 2;
    if args.raw_out.is_some() {
        let text = Bvh::from_motion(raw, mm).to_text();
        outputs.write(next, text.as_bytes())?;
        next += 1;
    }
    if args.model_out.is_some() {
        let model = out
            .body_model()
            .ok_or("--model-out: tracking produced no model")?;
        let file = ModelFile::new(model, first_size);
        outputs.write(next, &serde_json::to_vec_pretty(&file)?)?;
    }
    let report = voxkin::sequence::report::sidecar(
        &sequence.records(),
        &out,
        &voxkin::sequence::report::SidecarMeta {
            fps,
            bvh_mm_per_unit: args.units.mm_per_unit(),
            rest_pose: params.rest_pose,
            up,
            cutoff_hz: params.cutoff_hz,
            timings: json!({"pass1_per_frame_total": t_pass1, "pass2_normalise": t_norm, "pass3_motion": t_motion, "pass4_track": t_track, "write": t_write0.elapsed().as_secs_f64()}),
        },
    );
    outputs.write(1, &serde_json::to_vec_pretty(&report)?)?;
    super::commit_sequence_outputs(
        outputs,
        figures,
        args.figures.as_deref(),
        "solve",
        &results,
        up,
        &out,
        &sequence.frame_models(),
        params.normalise.bandwidth,
    )?;
    if !args.quiet {
        let interp = motion
            .quality
            .iter()
            .filter(|q| !q.missing_tracks.is_empty())
            .count();
        eprintln!(
            "{} frames -> {} joints on {} branches ({} frames interpolated, {} unsolved) in {:.2} s; wrote {} ({}) and {}",
            files.len(),
            motion.joints.len(),
            model.tracks.len(),
            interp,
            unsolved,
            t_start.elapsed().as_secs_f64(),
            args.out.display(),
            units_note(args.units),
            report_path.display()
        );
    }
    Ok(())
}

//! `voxkin demo`: the whole pipeline on built-in synthetic captures, with no
//! input and no network.
//!
//! Each subject (a human doing jumping jacks and a six-legged walker) is
//! seen by a virtual ring of calibrated cameras; its exact silhouettes are
//! rendered, carved by the calibrated carver, solved frame by frame (NSS),
//! normalised into one model, tracked, and written as BVH with its sidecar,
//! figures and a viewer page. The summary compares the result with the
//! subject's ground truth.

use super::solve::Units;
use super::CliError;
use clap::Args;
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;
use voxkin::bvh::Bvh;
use voxkin::carve::{CarveParams, Carver, MaskView};
use voxkin::grid::VoxelGrid;
use voxkin::progress::Progress;
use voxkin::sequence::track::TrackParams;
use voxkin::sequence::{Sequence, SequenceFrame, SequenceParams};
use voxkin::solver::{FrameSolution, NssParams, SolveError};
use voxkin::synth::evaluate::{evaluate, Evaluation};
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;
use voxkin::synth::{GroundTruth, Subject, TruthFrame, Up};

/// The demo's subjects: output folder and preset.
pub const DEMO_SUBJECTS: &[(&str, &str)] = &[
    ("human", "human_jumping_jacks"),
    ("hexapod", "hexapod_walker"),
];

/// Voxel edge (mm) of the demo's carve.
pub const DEMO_VOXEL_MM: f64 = 20.0;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder: one sub-folder per subject (motion.bvh, motion.json,
    /// truth.json, figures/, viewer.html) and summary.json. An existing folder
    /// must be empty or an earlier demo's (replaced), or written by another
    /// voxkin command and --force given.
    #[arg(long, value_name = "DIR", default_value = "voxkin-demo")]
    out: PathBuf,
    /// Frames per subject (at 30 fps).
    #[arg(long, value_name = "N", default_value_t = 60)]
    frames: usize,
    /// Cameras in the virtual ring.
    #[arg(long, value_name = "N", default_value_t = 8)]
    cameras: usize,
    /// No summary.
    #[arg(long)]
    quiet: bool,
    /// Replace the output folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
}

/// Wall-clock seconds of each stage of one subject.
#[derive(Default, serde::Serialize)]
struct StageSeconds {
    render: f64,
    carve: f64,
    pass1_nss: f64,
    passes2_4: f64,
    write: f64,
}

/// World bounds (mm) of every body over the whole motion, grown by `margin`.
fn motion_bounds(s: &Subject, margin: f64) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for t in 0..s.frame_count() {
        for (b, body) in s.bodies.iter().enumerate() {
            let (a, c) = s.body_segment(t, b);
            for p in [a, c] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - body.radius - margin);
                    hi[k] = hi[k].max(p[k] + body.radius + margin);
                }
            }
        }
    }
    (lo, hi)
}

/// A ring of `n` cameras around the bounds, the subject filling about two
/// thirds of a 640x480 image.
fn ring_for(lo: [f64; 3], hi: [f64; 3], n: usize) -> RingRig {
    let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let diag = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>().sqrt();
    let radius = (2.0 * diag).max(2000.0);
    RingRig {
        cameras: n,
        radius,
        height: centre[1] + diag,
        target: centre,
        focal: 0.7 * 480.0 * radius / diag,
        width: 640,
        image_height: 480,
        k1: -0.05,
    }
}

/// Everything one subject's run produced.
struct SubjectRun {
    folder: String,
    preset: String,
    frames: usize,
    mean_voxels: f64,
    evaluation: Evaluation,
    /// The output got humanoid joint names.
    humanoid: bool,
    seconds: StageSeconds,
}

fn run_subject(
    folder: &str,
    preset_name: &str,
    args: &DemoArgs,
    dir: &Path,
) -> Result<SubjectRun, CliError> {
    let subject = preset(preset_name, args.frames)?;
    let n = subject.frame_count();
    let vs = DEMO_VOXEL_MM;
    let mut seconds = StageSeconds::default();
    let (lo, hi) = motion_bounds(&subject, 2.0 * vs);
    let rig = ring_for(lo, hi, args.cameras);
    let cameras = rig.build();
    let grid = VoxelGrid::from_bounds(lo, hi, vs)?;
    let carver = Carver::new(&cameras, grid, CarveParams::default())?;
    // Render and carve frame by frame: masks are dropped once carved.
    let volumes: Vec<(voxkin::volume::PointVolume, f64, f64)> = (0..n)
        .into_par_iter()
        .map(|t| -> Result<_, CliError> {
            let t0 = Instant::now();
            let masks: Vec<Vec<u8>> = cameras.iter().map(|c| subject.silhouette(t, c)).collect();
            let t1 = Instant::now();
            let views: Vec<MaskView> = masks
                .iter()
                .map(|m| MaskView::packed(m, rig.width as usize, rig.image_height as usize))
                .collect();
            let v = carver.carve(&views)?;
            Ok((v, (t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()))
        })
        .collect::<Result<_, _>>()?;
    // Per-frame work ran in parallel: report its share of the wall clock.
    let busy_render: f64 = volumes.iter().map(|v| v.1).sum();
    let busy_carve: f64 = volumes.iter().map(|v| v.2).sum();
    let threads = rayon::current_num_threads() as f64;
    seconds.render = busy_render / threads;
    seconds.carve = busy_carve / threads;
    let t0 = Instant::now();
    let solver = NssParams::default().validate()?;
    let results: Vec<Result<FrameSolution, SolveError>> =
        volumes.par_iter().map(|v| solver.solve(&v.0)).collect();
    seconds.pass1_nss = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let params = SequenceParams {
        fps: subject.fps,
        track: Some(TrackParams::default()),
        ..SequenceParams::default()
    };
    let names: Vec<String> = (0..n).map(|t| format!("frame_{t:04}")).collect();
    let mut sequence = Sequence::new(params.clone())?;
    sequence.extend(
        names
            .par_iter()
            .zip(&results)
            .map(|(name, r)| SequenceFrame::of(name.clone(), r))
            .collect(),
    )?;
    let out = sequence.finish(&Progress::none())?;
    seconds.passes2_4 = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let sub = dir.join(folder);
    std::fs::create_dir_all(&sub)?;
    let bvh_text = Bvh::from_motion(&out.motion, Units::M.mm_per_unit()).to_text();
    std::fs::write(sub.join("motion.bvh"), &bvh_text)?;
    let curves: Vec<Option<voxkin::viewer::CurveOverlay>> = results
        .iter()
        .map(|r| {
            r.as_ref().ok().map(|s| voxkin::viewer::CurveOverlay {
                points: s
                    .skeleton
                    .nodes
                    .iter()
                    .map(|n| n.position.map(|x| x / Units::M.mm_per_unit()))
                    .collect(),
                parents: s.skeleton.nodes.iter().map(|n| n.parent).collect(),
            })
        })
        .collect();
    let page = voxkin::viewer::html(
        &bvh_text,
        &format!("voxkin demo: {folder} ({preset_name})"),
        Some(&curves),
    );
    std::fs::write(sub.join("viewer.html"), page)?;
    let report = voxkin::sequence::report::sidecar(
        &sequence.records(),
        &out,
        &voxkin::sequence::report::SidecarMeta {
            fps: subject.fps,
            bvh_mm_per_unit: Units::M.mm_per_unit(),
            rest_pose: params.rest_pose,
            up: Up::Y,
            cutoff_hz: params.cutoff_hz,
            timings: json!(&seconds),
        },
    );
    std::fs::write(sub.join("motion.json"), serde_json::to_vec_pretty(&report)?)?;
    let figdir = sub.join("figures");
    std::fs::create_dir_all(&figdir)?;
    let figures = voxkin::figures::sequence_figures(
        &results,
        Up::Y,
        &out,
        &sequence.frame_models(),
        params.normalise.bandwidth,
    );
    let index = voxkin::figures::write_figures(&figdir, &figures)?;
    std::fs::write(
        figdir.join("index.json"),
        serde_json::to_vec_pretty(&index)?,
    )?;
    let mut truth = GroundTruth::new(&subject, vs, Up::Y);
    truth.frames = (0..n)
        .map(|t| {
            let closest = subject.closest_pair(t);
            TruthFrame {
                file: names[t].clone(),
                joints: subject.joint_positions(t),
                clearance_mm: closest.map(|c| c.0),
                closest_bodies: closest.map(|c| [subject.body_name(c.1), subject.body_name(c.2)]),
                limbs_apart: closest.is_none_or(|c| c.0 > 2.0 * vs),
                voxel_count: volumes[t].0.len(),
            }
        })
        .collect();
    std::fs::write(sub.join("truth.json"), serde_json::to_vec_pretty(&truth)?)?;
    seconds.write = t2.elapsed().as_secs_f64();
    Ok(SubjectRun {
        folder: folder.into(),
        preset: preset_name.into(),
        frames: n,
        mean_voxels: volumes.iter().map(|v| v.0.len() as f64).sum::<f64>() / n as f64,
        evaluation: evaluate(&subject, &out.motion),
        humanoid: out.motion.joints[0].name == "Hips",
        seconds,
    })
}

pub fn run(args: DemoArgs) -> Result<(), CliError> {
    if args.frames < 10 {
        return Err(format!(
            "--frames must be >= 10 (a model needs motion), got {}",
            args.frames
        )
        .into());
    }
    if !(3..=64).contains(&args.cameras) {
        return Err(format!("--cameras must be in 3..=64, got {}", args.cameras).into());
    }
    let start = Instant::now();
    // An earlier demo's folder is replaced: the README's first command can
    // be run again. Any other voxkin folder needs --force.
    let again = voxkin::fsutil::written_by(&args.out).as_deref() == Some("demo");
    let out = voxkin::fsutil::OutputDir::create(&args.out, args.force || again)?;
    let mut runs = Vec::new();
    for &(folder, name) in DEMO_SUBJECTS {
        runs.push(run_subject(folder, name, &args, out.path())?);
    }
    let summary = json!({
        "voxel_mm": DEMO_VOXEL_MM,
        "cameras": args.cameras,
        "image": [640, 480],
        "subjects": runs.iter().map(|r| json!({
            "folder": r.folder, "preset": r.preset, "frames": r.frames,
            "mean_voxels_per_frame": r.mean_voxels,
            "evaluation": r.evaluation,
            "mean_end_effector_mm": r.evaluation.mean_end_effector_mm(),
            "mean_moving_joint_mm": r.evaluation.mean_moving_joint_mm(),
            "humanoid_names": r.humanoid,
            "seconds": r.seconds,
        })).collect::<Vec<_>>(),
        "total_seconds": start.elapsed().as_secs_f64(),
    });
    voxkin::fsutil::write_atomic(
        &out.path().join("summary.json"),
        &serde_json::to_vec_pretty(&summary)?,
    )?;
    out.commit("demo")
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    if !args.quiet {
        println!(
            "voxkin demo: {} synthetic subjects, a ring of {} cameras (640x480), {} mm voxels",
            runs.len(),
            args.cameras,
            DEMO_VOXEL_MM
        );
        for r in &runs {
            let e = &r.evaluation;
            let worst = e
                .end_effectors
                .iter()
                .map(|j| j.worst_mm)
                .fold(0.0, f64::max);
            println!(
                "{} ({}): {} frames, {:.0} voxels a frame; {} joints and {} end sites found (truth: {} and {}); {} joint names",
                r.folder, r.preset, r.frames, r.mean_voxels, e.found_joints, e.found_terminals, e.truth_joints, e.truth_terminals,
                if r.humanoid { "humanoid" } else { "structural" }
            );
            println!(
                "  end effectors {:.1} mm mean ({:.2} voxels), worst frame {:.1} mm; moving joints {:.1} mm ({:.2} voxels)",
                e.mean_end_effector_mm(),
                e.mean_end_effector_mm() / DEMO_VOXEL_MM,
                worst,
                e.mean_moving_joint_mm(),
                e.mean_moving_joint_mm() / DEMO_VOXEL_MM
            );
            let s = &r.seconds;
            println!(
                "  time: render {:.2} s, carve {:.2} s, NSS {:.2} s, model + motion + tracking {:.2} s, write {:.2} s",
                s.render, s.carve, s.pass1_nss, s.passes2_4, s.write
            );
        }
        println!(
            "total {:.1} s; wrote {} (open {}/human/viewer.html)",
            start.elapsed().as_secs_f64(),
            args.out.display(),
            args.out.display()
        );
    }
    Ok(())
}

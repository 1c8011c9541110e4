//! `voxkin synth`: synthetic volume sequences with ground truth.

use super::{parse_bounds, parse_positive_mm, progress, CliError};
use clap::Args;
use rayon::prelude::*;
use std::path::PathBuf;
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};
use voxkin::synth::noise::NoiseSpec;
use voxkin::synth::presets::{self, PRESET_NAMES};
use voxkin::synth::{GroundTruth, Subject, TruthFrame, Up};
use voxkin::volume::PointVolume;

#[derive(Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["preset", "bvh"])), allow_negative_numbers = true)]
pub struct SynthArgs {
    /// Preset subject: human_waving, human_jumping_jacks, hexapod_walker, chain5, tripod_tail; with self-contact or a held object: human_arms_down, human_holding_stick, human_hands_on_hips, human_arms_folded.
    #[arg(long, value_name = "NAME")]
    preset: Option<String>,
    /// Drive a capsule human with this BVH motion file instead of a preset.
    #[arg(long, value_name = "FILE")]
    bvh: Option<PathBuf>,
    /// Length unit of the BVH file: auto (from the subject's height), mm, cm, m, inch, cmu.
    #[arg(long, value_name = "UNIT", default_value = "auto", value_parser = BvhUnits::parse)]
    bvh_units: BvhUnits,
    /// Voxel edge length in mm.
    #[arg(long, value_name = "MM", value_parser = parse_positive_mm)]
    voxel_size: f64,
    /// Number of frames to write [default: 60 for presets, all of a BVH].
    #[arg(long, value_name = "N")]
    frames: Option<usize>,
    /// First source frame to use.
    #[arg(long, value_name = "N", default_value_t = 0)]
    start: usize,
    /// Use every N-th source frame (the frame rate drops by N).
    #[arg(long, value_name = "N", default_value_t = 1)]
    step: usize,
    /// Carving artefacts: "none", "default" (flip=0.05,ghosts=2,holes=3) or key=value pairs
    /// flip=P, ghosts=N, ghost_radius=VOXELS, holes=N, hole_radius=VOXELS, seed=S.
    #[arg(long, value_name = "SPEC", default_value = "none", value_parser = NoiseSpec::parse)]
    noise: NoiseSpec,
    /// World up axis of the written volumes.
    #[arg(long, value_name = "y|z", default_value = "y")]
    up: Up,
    /// Keep only voxels inside x0,y0,z0,x1,y1,z1 (mm), like a capture volume.
    #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", allow_hyphen_values = true, value_parser = parse_bounds)]
    bounds: Option<([f64; 3], [f64; 3])>,
    /// Output directory: created if missing; an existing one must be empty
    /// (or, with --force, written by voxkin: it is then replaced as a whole
    /// when the run succeeds).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace the output folder when an earlier voxkin run wrote it.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn crop(v: &PointVolume, lo: [f64; 3], hi: [f64; 3]) -> PointVolume {
    let keep: Vec<bool> = v
        .voxels()
        .iter()
        .map(|&x| {
            let c = v.centre_of(x);
            (0..3).all(|a| c[a] >= lo[a] && c[a] <= hi[a])
        })
        .collect();
    v.select(&keep)
}

/// Most source frames a preset motion is built for (about 14 hours at 30 fps).
const MAX_SOURCE_FRAMES: usize = 1_500_000;

pub fn run(args: SynthArgs) -> Result<(), CliError> {
    if args.step == 0 {
        return Err("--step must be >= 1".into());
    }
    if args.frames == Some(0) {
        return Err("--frames must be >= 1".into());
    }
    let up = args.up;
    let subject: Subject = match (&args.preset, &args.bvh) {
        (Some(name), _) => {
            if !PRESET_NAMES.contains(&name.as_str())
                && !presets::CONTACT_PRESET_NAMES.contains(&name.as_str())
            {
                return Err(format!(
                    "unknown preset '{name}'; known presets: {}",
                    [PRESET_NAMES, presets::CONTACT_PRESET_NAMES]
                        .concat()
                        .join(", ")
                )
                .into());
            }
            // The preset is built up to the last frame asked for: checked and
            // bounded before anything is allocated.
            let count = args.frames.unwrap_or(presets::DEFAULT_FRAMES).max(1);
            let n = args
                .step
                .checked_mul(count - 1)
                .and_then(|x| x.checked_add(args.start))
                .and_then(|x| x.checked_add(1))
                .filter(|&n| n <= MAX_SOURCE_FRAMES)
                .ok_or_else(|| {
                    format!(
                        "--start {} --step {} --frames {count} reaches past frame {MAX_SOURCE_FRAMES}, the most a preset is built for",
                        args.start, args.step
                    )
                })?;
            presets::preset(name, n)?
        }
        (None, Some(path)) => {
            let bvh = voxkin::bvh::Bvh::read(path)?;
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            subject_from_bvh(&bvh, &name, args.bvh_units)?.0
        }
        (None, None) => unreachable!("clap requires --preset or --bvh"),
    };
    if args.frames == Some(0) {
        return Err("--frames must be >= 1".into());
    }
    if args.step == 0 {
        return Err("--step must be >= 1".into());
    }
    let subject = subject
        .resample(args.start, args.step, args.frames)?
        .with_up(up);
    let out = voxkin::fsutil::OutputDir::create(&args.out, args.force)?;
    let dir = out.path().to_path_buf();
    let n = subject.frame_count();
    let width = n.to_string().len().max(4);
    let pb = progress(n as u64, args.quiet, "synth");
    let frames: Vec<TruthFrame> = (0..n)
        .into_par_iter()
        .map(|t| -> Result<TruthFrame, CliError> {
            let clean = subject.scan(t, args.voxel_size)?;
            let mut vol = args.noise.apply(&clean, t as u64);
            if let Some((lo, hi)) = args.bounds {
                vol = crop(&vol, lo, hi);
            }
            let file = format!("frame_{t:0width$}.ply");
            voxkin::ply::write_volume(&dir.join(&file), &vol)?;
            pb.inc(1);
            let closest = subject.closest_pair(t);
            let clearance = closest.map_or(f64::INFINITY, |c| c.0);
            Ok(TruthFrame {
                file,
                joints: subject.joint_positions(t),
                clearance_mm: closest.map(|c| c.0),
                closest_bodies: closest.map(|c| [subject.body_name(c.1), subject.body_name(c.2)]),
                limbs_apart: clearance > 2.0 * args.voxel_size,
                voxel_count: vol.len(),
            })
        })
        .collect::<Result<_, _>>()?;
    pb.finish_and_clear();
    let mut truth = GroundTruth::new(&subject, args.voxel_size, up);
    truth.frames = frames;
    let json = serde_json::to_vec_pretty(&truth)?;
    let path = dir.join("truth.json");
    voxkin::fsutil::write_atomic(&path, &json).map_err(|e| format!("{}: {e}", path.display()))?;
    out.commit("synth")
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    if !args.quiet {
        eprintln!("wrote {n} frames and truth.json to {}", args.out.display());
    }
    Ok(())
}

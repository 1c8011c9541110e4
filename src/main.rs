//! The `voxkin` command-line tool.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod cli;

/// Model-free markerless motion capture from volume sequences.
///
/// Lengths are millimetres; the world is Y-up unless `--up z` is given.
#[derive(Parser)]
#[command(name = "voxkin", version, about, long_about = None)]
struct Cli {
    /// Largest estimated allocation allowed, e.g. 512M or 16G [default: 8G,
    /// or VOXKIN_MEMORY_LIMIT].
    #[arg(long, global = true, value_name = "SIZE", value_parser = voxkin::limits::parse_bytes)]
    memory_limit: Option<u64>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Writes a synthetic volume sequence (one PLY per frame) and truth.json.
    Synth(cli::synth::SynthArgs),
    /// Calibration tools.
    #[command(subcommand)]
    Calib(cli::carve::CalibCommand),
    /// Carves silhouette masks from calibrated cameras into a PLY volume sequence.
    Carve(cli::carve::CarveCmd),
    /// Carves and solves in one go: masks and calibration in, BVH out.
    Capture(cli::capture::CaptureCmd),
    /// Segments foreground masks from images by a median background model.
    Segment(cli::carve::SegmentCmd),
    /// Solves a PLY sequence into one kinematic model and its motion (BVH + JSON sidecar).
    Solve(cli::solve::SolveArgs),
    /// Solves every frame's skeleton curve and frame model (NSS) into a JSON file.
    Skeleton(cli::skeleton::SkeletonArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version go to stdout and succeed.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One line: clap's first line, then a pointer to --help.
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("invalid arguments");
            let first = first.strip_prefix("error: ").unwrap_or(first);
            eprintln!(
                "voxkin: error: {} (see 'voxkin --help')",
                voxkin::text::escape_message(first)
            );
            return ExitCode::from(2);
        }
    };
    if let Some(limit) = cli.memory_limit {
        voxkin::limits::set_memory_limit(limit);
    }
    let result = match cli.command {
        Command::Synth(args) => cli::synth::run(args),
        Command::Skeleton(args) => cli::skeleton::run(args),
        Command::Solve(args) => cli::solve::run(args),
        Command::Calib(cmd) => cli::carve::run_calib(cmd),
        Command::Carve(cmd) => cli::carve::run_carve(cmd),
        Command::Capture(cmd) => cli::capture::run(cmd),
        Command::Segment(cmd) => cli::carve::run_segment(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Messages quote file contents: control bytes are escaped.
            eprintln!(
                "voxkin: error: {}",
                voxkin::text::escape_message(&e.to_string())
            );
            ExitCode::FAILURE
        }
    }
}

//! The `voxkin` command-line tool.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod cli;

/// Model-free markerless motion capture from volume sequences.
///
/// Lengths are millimetres; the world is Y-up unless `--up z` is given.
#[derive(Parser)]
#[command(name = "voxkin", version, about, long_about = None, arg_required_else_help = true)]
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
    /// Runs the whole pipeline on built-in synthetic captures (no input, no
    /// network) and reports its error against the ground truth.
    Demo(cli::demo::DemoArgs),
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
    /// Writes a BVH motion as one self-contained HTML page that plays it in 3-D (and opens it).
    View(cli::view::ViewArgs),
    /// Solves every frame's skeleton curve and frame model (NSS) into a JSON file.
    Skeleton(cli::skeleton::SkeletonArgs),
    /// Lists the options of the solver, sequence, carver and tracker: the
    /// flags of these commands, the C ABI's `_set_option` keys and the
    /// Python binding's keyword arguments.
    Options(cli::options::OptionsArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version go to stdout and succeed.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            // Bare `voxkin` (or `voxkin calib`): the help, on stdout, exit 2.
            let _ = e.print();
            return ExitCode::from(2);
        }
        Err(e) => {
            // One line: clap's message with its details (the missing
            // arguments, "a similar argument exists") but not its usage block.
            let text = e.render().to_string();
            let mut parts: Vec<String> = Vec::new();
            for line in text.lines() {
                let l = line.trim();
                if l.starts_with("Usage:") || l.starts_with("For more information") {
                    break;
                }
                if !l.is_empty() {
                    parts.push(l.strip_prefix("error: ").unwrap_or(l).to_string());
                }
            }
            let msg = if parts.is_empty() {
                "invalid arguments".to_string()
            } else {
                parts.join(" ")
            };
            eprintln!(
                "voxkin: error: {} (see 'voxkin --help')",
                voxkin::text::escape_message(&msg)
            );
            return ExitCode::from(2);
        }
    };
    if let Some(limit) = cli.memory_limit {
        voxkin::limits::set_memory_limit(limit);
    }
    let result = match cli.command {
        Command::Demo(args) => cli::demo::run(args),
        Command::View(args) => cli::view::run(args),
        Command::Synth(args) => cli::synth::run(args),
        Command::Skeleton(args) => cli::skeleton::run(args),
        Command::Options(args) => cli::options::run(args),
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

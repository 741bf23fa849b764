//! The `olivar` command line: thin wrappers over the library; the only place that prints.

mod cli;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Fruit-grove mapping from 2-D LiDAR by constrained least squares.
#[derive(Parser)]
#[command(name = "olivar", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

// Parsed once per process: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Simulate the robot in a grove and map it (default: the paper's 10 x 30 regular grove).
    Map(Box<cli::map::Args>),
    /// Simulate a grove, the LiDAR and the robot's run; write the scan log and the truth.
    Simulate(cli::simulate::Args),
    /// Adjust a measurement set into a tree map.
    Adjust(cli::adjust::Args),
    /// Inspect a ROS 2 bag (MCAP).
    Bag(cli::bag::Args),
    /// Check a model file and print its diagnostics or a summary.
    Check(cli::check::Args),
    /// Solve a model file against a data file.
    Solve(cli::solve::Args),
    /// Solve a small built-in example with the engine.
    Example(cli::example::Args),
    /// Adjust a synthetic corridor by the reduced 4N+1 system and the full KKT systems.
    Corridor(cli::corridor::Args),
    /// Write a problem's KKT systems (start and solution) as Matrix Market files.
    Kkt(cli::kkt::Args),
    /// Benchmark reduced vs full KKT (corridors) or global vs two-stage (groves).
    Bench(cli::bench::Args),
}

/// Let a closed pipe end the process as it ends any Unix filter (`olivar check M | head`),
/// instead of every `println!` after it panicking with "Broken pipe".
#[cfg(unix)]
fn default_sigpipe() {
    // SAFETY: called first thing in main, before any thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE, and nothing in the process installed its own handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    #[cfg(unix)]
    default_sigpipe();
    let cli = Cli::parse();
    let result = match cli.command {
        None => cli::map::run(&cli::map::Args::default()),
        Some(Command::Map(a)) => cli::map::run(&a),
        Some(Command::Simulate(a)) => cli::simulate::run(&a),
        Some(Command::Adjust(a)) => cli::adjust::run(&a),
        Some(Command::Bag(a)) => cli::bag::run(&a),
        Some(Command::Check(a)) => cli::check::run(&a),
        Some(Command::Solve(a)) => cli::solve::run(&a),
        Some(Command::Example(a)) => cli::example::run(&a),
        Some(Command::Corridor(a)) => cli::corridor::run(&a),
        Some(Command::Kkt(a)) => cli::kkt::run(&a),
        Some(Command::Bench(a)) => cli::bench::run(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

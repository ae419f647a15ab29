//! The `robct` command line: clap definitions and dispatch only.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Robot-arm X-ray CT: plan, scan (simulate), calibrate, reconstruct.
#[derive(Parser)]
#[command(name = "robct", version, about, long_about = None)]
struct Cli {
    /// No progress bars or informational messages.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Speed figures of a named case (B1, B2: projector and CG throughput).
    Bench(robct::cli::bench::BenchArgs),
    /// Fit each frame's holder pose from its spheres and write calibration.json.
    Calibrate(robct::cli::calibrate::CalibrateArgs),
    /// Reconstruct a volume from the frames a calibration.json lists.
    Reconstruct(robct::cli::reconstruct::ReconstructArgs),
    /// Fit the holder's sphere helix; write the holder mesh as STL.
    Holder(robct::cli::holder::HolderArgs),
    /// Simulate an acquisition into a scan directory.
    Scan(Box<robct::cli::scan::ScanArgs>),
    /// Plan a trajectory: IK, collision and beam checks, joint paths, timing -> plan.json.
    Plan(robct::cli::plan::PlanArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ctx = robct::cli::Context { quiet: cli.quiet };
    let result: anyhow::Result<ExitCode> = match cli.command {
        Command::Bench(args) => robct::cli::bench::run(&ctx, args),
        Command::Calibrate(args) => robct::cli::calibrate::run(&ctx, args),
        Command::Reconstruct(args) => robct::cli::reconstruct::run(&ctx, args),
        Command::Holder(args) => robct::cli::holder::run(&ctx, args),
        Command::Scan(args) => robct::cli::scan::run(&ctx, *args),
        Command::Plan(args) => robct::cli::plan::run(&ctx, args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

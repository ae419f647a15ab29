//! The command line: one module per subcommand, each reading its inputs, calling the
//! library and writing its outputs. Every subcommand is
//! `run(&Context, Args) -> anyhow::Result<ExitCode>`. The clap definitions live here (not
//! in `main.rs`) so that `robct demo` can run the other subcommands with exactly the
//! arguments a user would type.

pub mod bench;
pub mod calibrate;
mod calibrate_holder;
pub mod demo;
pub mod holder;
pub mod plan;
pub mod reconstruct;
pub mod robot;
pub mod scan;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Exit status: some frames failed (each marked with its reason), the results are written.
pub const EXIT_FRAMES_FAILED: u8 = 1;
/// Exit status of a usage error (clap's own: unknown flag, missing argument).
pub const EXIT_USAGE: u8 = 2;
/// Exit status: an error; nothing usable was written (previous outputs are untouched).
pub const EXIT_ERROR: u8 = 3;

/// The exit status for "some frames failed, results written".
pub fn frames_failed() -> ExitCode {
    ExitCode::from(EXIT_FRAMES_FAILED)
}

/// Options shared by all subcommands.
#[derive(Debug, Clone, Copy, Default)]
pub struct Context {
    /// Silence progress bars and informational output.
    pub quiet: bool,
}

/// Robot-arm X-ray CT: plan, scan (simulate), calibrate, reconstruct.
#[derive(Debug, Parser)]
#[command(name = "robct", version, about, long_about = None)]
pub struct Cli {
    /// No progress bars or informational messages.
    #[arg(long, global = true)]
    pub quiet: bool,
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Plan a trajectory: IK, collision and beam checks, joint paths, timing -> plan.json.
    Plan(plan::PlanArgs),
    /// Simulate an acquisition into a scan directory (or import a lab's frames).
    Scan(Box<scan::ScanArgs>),
    /// Find the holder's spheres in every frame and fit each frame's pose.
    Calibrate(Box<calibrate::CalibrateArgs>),
    /// Reconstruct a volume from the frames a calibration.json lists.
    Reconstruct(reconstruct::ReconstructArgs),
    /// The whole chain on built-in defaults, with a report.
    Demo(demo::DemoArgs),
    /// Fit the holder's sphere helix; write the holder mesh as STL.
    Holder(holder::HolderArgs),
    /// The X-ray calibrates the robot: base, grasp and joint corrections -> setup.json.
    Robot(robot::RobotArgs),
    /// Speed figures of a named case (B1, B2, ik, collision, plan, render, calibrate).
    Bench(bench::BenchArgs),
}

/// Runs one subcommand.
pub fn run_command(ctx: &Context, command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Plan(args) => plan::run(ctx, args),
        Command::Scan(args) => scan::run(ctx, *args),
        Command::Calibrate(args) => calibrate::run(ctx, *args),
        Command::Reconstruct(args) => reconstruct::run(ctx, args),
        Command::Demo(args) => demo::run(ctx, args),
        Command::Holder(args) => holder::run(ctx, args),
        Command::Robot(args) => robot::run(ctx, args),
        Command::Bench(args) => bench::run(ctx, args),
    }
}

/// The most worker threads `--threads` may ask for (each costs a stack and, in
/// reconstruct, a partial volume).
const MAX_THREADS: usize = 1024;

/// A worker pool of `threads` threads (default: all cores), with the count it has.
pub fn thread_pool(threads: Option<usize>) -> anyhow::Result<(rayon::ThreadPool, usize)> {
    let threads =
        threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if !(1..=MAX_THREADS).contains(&threads) {
        anyhow::bail!("--threads must be 1 to {MAX_THREADS} (got {threads})");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start the worker threads: {e}"))?;
    Ok((pool, threads))
}

/// Parses `argv` (without the program name) as `robct` would and runs it.
pub fn dispatch(ctx: &Context, argv: &[String]) -> anyhow::Result<ExitCode> {
    let cli =
        Cli::try_parse_from(std::iter::once("robct".to_string()).chain(argv.iter().cloned()))?;
    let ctx = Context {
        quiet: ctx.quiet || cli.quiet,
    };
    run_command(&ctx, cli.command)
}

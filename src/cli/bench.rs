//! `robct bench --case NAME [--json] [--threads T]`: speed figures of one named case.
//!
//! The cases live in [`crate::bench`]: this parses the flags, runs [`crate::bench::run`] on
//! the requested threads and prints its report. Add a case there and its name here.

use super::Context;
use crate::bench::{BenchOptions, Case};
use crate::recon::SimdPath;
use std::process::ExitCode;

/// Arguments of `robct bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The case to run (B1, B2: projector and CG on the standard cone-beam scans; B1S:
    /// B1 on a full-sphere trajectory; B1Q, B1SQ: PSNR and time of each reconstruction
    /// method on B1's near-circle and full-sphere scans; paper: the paper's size,
    /// extrapolated).
    #[arg(long)]
    pub case: String,
    /// Projector kernels (scalar, avx2, avx512; default: the best this CPU runs, or
    /// ROBCT_SIMD). An error where the CPU lacks them.
    #[arg(long)]
    pub simd: Option<String>,
    /// Print exactly one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Problem size where a case has one (ik: number of poses; paper: frames measured,
    /// default 4, and twice as many; B1Q, B1SQ: voxels per axis, default 128).
    #[arg(long)]
    pub count: Option<usize>,
}

/// The case called `name` (its name or, for B1…B2, the name in lower case).
fn parse_case(name: &str) -> anyhow::Result<Case> {
    Case::ALL
        .into_iter()
        .find(|c| c.name() == name || c.name().to_lowercase() == name)
        .ok_or_else(|| {
            let names: Vec<&str> = Case::ALL.iter().map(|c| c.name()).collect();
            anyhow::anyhow!(
                "unknown bench case \"{name}\", expected one of: {}",
                names.join(", ")
            )
        })
}

/// Runs `robct bench`.
pub fn run(ctx: &Context, args: BenchArgs) -> anyhow::Result<ExitCode> {
    let case = parse_case(&args.case)?;
    let (pool, threads) = super::thread_pool(args.threads)?;
    if !args.json {
        crate::progress::info(
            ctx.quiet,
            format!("bench {} on {threads} threads", case.name()),
        );
    }
    let options = BenchOptions {
        simd: args.simd.as_deref().map(SimdPath::from_name).transpose()?,
        count: args.count,
    };
    let report = pool.install(|| {
        crate::bench::run(case, &options, &mut |s| {
            eprintln!(
                "{:<16} {:>7.2} dB {:>8.1} s ({:.1} s CPU)  {}",
                s.name, s.psnr_db, s.seconds, s.cpu_seconds, s.chosen
            )
        })
    })?;
    if args.json {
        println!("{}", report.to_json()?);
    } else {
        print!("{}", report.text()?);
    }
    Ok(ExitCode::SUCCESS)
}

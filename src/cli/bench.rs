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
    /// The case to run.
    #[arg(long, value_enum)]
    pub case: CaseArg,
    /// Projector kernels (default: the best this CPU runs, or ROBCT_SIMD). An error where
    /// the CPU lacks them.
    #[arg(long, value_enum, ignore_case = true)]
    pub simd: Option<SimdArg>,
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

/// `--case`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CaseArg {
    /// Projector and CG on the standard 128³ cone-beam circle.
    #[value(name = "B1", alias = "b1")]
    B1,
    /// B1 on a full-sphere trajectory.
    #[value(name = "B1S", alias = "b1s")]
    B1s,
    /// PSNR and time of each reconstruction method on B1's near circle.
    #[value(name = "B1Q", alias = "b1q")]
    B1q,
    /// The same on the full sphere.
    #[value(name = "B1SQ", alias = "b1sq")]
    B1sq,
    /// Projector and CG on the standard 256³ cone-beam circle.
    #[value(name = "B2", alias = "b2")]
    B2,
    /// The paper's size, extrapolated from a measured fraction of its frames.
    Paper,
    /// Detection and fitting per frame, and the holder as built.
    Calibrate,
    /// Collision checks of single configurations.
    Collision,
    /// Inverse kinematics of the holder pose.
    Ik,
    /// Planning the paper's circle.
    Plan,
    /// Rendering noisy frames.
    Render,
}

impl From<CaseArg> for Case {
    fn from(case: CaseArg) -> Case {
        match case {
            CaseArg::B1 => Case::B1,
            CaseArg::B1s => Case::B1s,
            CaseArg::B1q => Case::B1q,
            CaseArg::B1sq => Case::B1sq,
            CaseArg::B2 => Case::B2,
            CaseArg::Paper => Case::Paper,
            CaseArg::Calibrate => Case::Calibrate,
            CaseArg::Collision => Case::Collision,
            CaseArg::Ik => Case::Ik,
            CaseArg::Plan => Case::Plan,
            CaseArg::Render => Case::Render,
        }
    }
}

/// `--simd`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimdArg {
    /// One ray at a time.
    Scalar,
    /// Eight-lane AVX2 kernels.
    Avx2,
    /// Sixteen-lane AVX-512 kernels.
    Avx512,
}

impl From<SimdArg> for SimdPath {
    fn from(simd: SimdArg) -> SimdPath {
        match simd {
            SimdArg::Scalar => SimdPath::Scalar,
            SimdArg::Avx2 => SimdPath::Avx2,
            SimdArg::Avx512 => SimdPath::Avx512,
        }
    }
}

/// Runs `robct bench`.
pub fn run(ctx: &Context, args: BenchArgs) -> anyhow::Result<ExitCode> {
    let case = Case::from(args.case);
    let (pool, threads) = super::thread_pool(args.threads)?;
    if !args.json {
        crate::progress::info(
            ctx.quiet,
            format!("bench {} on {threads} threads", case.name()),
        );
    }
    let options = BenchOptions {
        simd: args.simd.map(SimdPath::from),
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Parser, ValueEnum};

    fn parse(argv: &[&str]) -> Result<super::super::Cli, clap::Error> {
        super::super::Cli::try_parse_from(["robct", "bench"].iter().chain(argv))
    }

    #[test]
    fn every_case_is_spelled_as_the_library_names_it_and_its_lower_case_alias_parses() {
        assert_eq!(CaseArg::value_variants().len(), Case::ALL.len());
        for arg in CaseArg::value_variants() {
            let name = arg.to_possible_value().unwrap().get_name().to_string();
            assert_eq!(name, Case::from(*arg).name());
            for spelling in [name.clone(), name.to_lowercase()] {
                let cli = parse(&["--case", &spelling]).unwrap();
                let super::super::Command::Bench(args) = cli.command else {
                    panic!("not bench")
                };
                assert_eq!(args.case, *arg, "{spelling}");
            }
        }
    }

    #[test]
    fn an_unknown_case_or_kernel_path_is_a_clap_error_listing_the_values() {
        let err = parse(&["--case", "B9"]).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue);
        let message = err.to_string();
        for name in Case::ALL.map(Case::name) {
            assert!(message.contains(name), "{name} missing from: {message}");
        }
        let err = parse(&["--case", "B1", "--simd", "sse9"]).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue);
        assert!(err.to_string().contains("avx512"), "{err}");
        // Kernel paths are case-insensitive, as ROBCT_SIMD is.
        let cli = parse(&["--case", "B1", "--simd", "AVX2"]).unwrap();
        let super::super::Command::Bench(args) = cli.command else {
            panic!("not bench")
        };
        assert_eq!(args.simd.map(SimdPath::from), Some(SimdPath::Avx2));
    }
}

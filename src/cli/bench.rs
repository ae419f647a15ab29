//! `robct bench --case NAME [--json]`: speed benchmarks of the library's hot paths.

use super::Context;
use std::process::ExitCode;

/// Arguments of `robct bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which benchmark: `ik`.
    #[arg(long)]
    pub case: String,
    /// Problem size (IK: number of poses).
    #[arg(long)]
    pub count: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs one benchmark case and prints its numbers.
pub fn run(_ctx: &Context, args: Args) -> anyhow::Result<ExitCode> {
    let report = match args.case.as_str() {
        "ik" => crate::robot::bench::ik(args.count.unwrap_or(2000)),
        other => anyhow::bail!("--case: unknown benchmark '{other}' (known: ik)"),
    };
    if args.json {
        println!("{report}");
    } else {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
}

//! `robct bench --case NAME [--json]`: speed benchmarks of the library's hot paths.

use super::Context;
use std::process::ExitCode;

/// Arguments of `robct bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which benchmark: `ik`, `render` (720 × 720 walnut + holder frames, 2 threads).
    #[arg(long)]
    pub case: String,
    /// Problem size (IK: number of poses; render: number of frames).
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
        "render" => crate::sim::bench::render(args.count.unwrap_or(8), 2)?,
        other => anyhow::bail!("--case: unknown benchmark '{other}' (known: ik, render)"),
    };
    if args.json {
        println!("{report}");
    } else {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
}

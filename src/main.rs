//! The `robct` binary: parse, run one subcommand, report errors (exit codes: see
//! `robct::cli::EXIT_*`).

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = robct::cli::Cli::parse();
    let ctx = robct::cli::Context { quiet: cli.quiet };
    match robct::cli::run_command(&ctx, cli.command) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(robct::cli::EXIT_ERROR)
        }
    }
}

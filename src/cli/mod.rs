//! One module per subcommand: each reads its inputs, calls the library and writes its
//! outputs. Every subcommand is `run(&Context, Args) -> anyhow::Result<ExitCode>`.

pub mod bench;
pub mod calibrate;
pub mod holder;
pub mod plan;
pub mod reconstruct;
pub mod scan;

/// Options shared by all subcommands.
#[derive(Debug, Clone, Copy, Default)]
pub struct Context {
    /// Silence progress bars and informational output.
    pub quiet: bool,
}

//! Pieces of `robct demo` that are not subcommand glue: the staging output folder and the
//! side-by-side figure.

mod figure;
mod outdir;

pub use figure::{write_side_by_side, Column};
pub use outdir::StagingDir;

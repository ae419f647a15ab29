//! Pieces of `robct demo` that are not subcommand glue: the staging output folder and the
//! side-by-side figure.

mod figure;

pub use crate::io::staging::StagingDir;
pub use figure::{write_side_by_side, Column};

//! Pieces of `robct demo` that are not subcommand glue: the staging output folder, the
//! scores of its reconstructions and calibrations, its report and the side-by-side figure.

mod figure;
pub mod report;
pub mod score;

pub use crate::io::staging::StagingDir;
pub use figure::{write_side_by_side, Column};

//! Reconstruction: the Joseph projector, the [`LinearOperator`] abstraction the solvers
//! see, and the solvers (conjugate gradients on the normal equations, and a separate
//! non-negative projected-gradient solver).

mod benchmark;
mod circular;
mod coverage;
mod joseph;
mod operator;
mod reconstruct;
mod solver;

pub use benchmark::{ProjectorCase, ProjectorTimings};
pub use circular::{circular_geometries, circular_pose};
pub use coverage::{coverage, Coverage};
pub use joseph::{cpu_features, JosephProjector, KernelCounts, SimdPath};
pub use operator::LinearOperator;
pub use reconstruct::{
    memory_needed_bytes, reconstruct, reconstruct_with_progress, ReconstructOptions, SolverKind,
};
pub use solver::{
    conjugate_gradient, projected_gradient, IterationReport, Solution, SolverOptions,
};

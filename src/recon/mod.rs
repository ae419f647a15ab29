//! Reconstruction: the Joseph projector, the [`LinearOperator`] abstraction the solvers
//! see, the solvers (conjugate gradients on the normal equations with λ and γ Tikhonov
//! terms, a non-negative projected-gradient solver, TV with non-negativity by ADMM), FDK
//! for near-circular scans, and the noise estimate the automatic parameters scale to.

mod benchmark;
mod circular;
mod fdk;
pub mod gradient;
mod joseph;
mod noise;
mod operator;
mod reconstruct;
mod solver;
mod tv;

#[cfg(test)]
mod quality_tests;

pub use benchmark::{ProjectorCase, ProjectorTimings};
pub use circular::{circular_geometries, circular_pose};
pub use fdk::{fdk, CircleFit};
pub use joseph::JosephProjector;
pub use noise::{counts_weights, line_integral_sigma};
pub use operator::LinearOperator;
pub use reconstruct::{
    memory_needed_bytes, reconstruct, reconstruct_with_progress, Choice, ReconstructOptions,
    Reconstruction, SolverKind,
};
pub use solver::{
    conjugate_gradient, projected_gradient, IterationReport, Solution, SolverOptions,
};
pub use tv::{total_variation, TvOptions};

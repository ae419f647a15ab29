//! Reconstruction: the Joseph projector, the [`LinearOperator`] abstraction the solvers
//! see, the solvers (conjugate gradients on the normal equations with λ and γ Tikhonov
//! terms, a non-negative projected-gradient solver, TV with non-negativity by ADMM), FDK
//! for near-circular scans, and the noise estimate the automatic parameters scale to.

mod auto_volume;
mod circular;
mod coverage;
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

pub use auto_volume::{
    holder_volume_size, matched_voxel_mm, plan_volume, VolumeChoice, VolumePlan, VolumeRequest,
    TIME_TARGET_S,
};
pub use circular::{circular_geometries, circular_pose};
pub use coverage::{coverage, Coverage};
pub use fdk::{fdk, CircleFit};
pub use joseph::{cpu_features, JosephProjector, KernelCounts, RayCensus, SimdPath};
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

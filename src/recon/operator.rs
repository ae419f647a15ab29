//! The abstraction the solvers see: a linear map and its adjoint.

/// A linear operator `A: R^domain -> R^range` with its adjoint `Aᵀ`.
///
/// Solvers take any `LinearOperator`, so a projector, a weighted projector or a small test
/// matrix can be plugged in. `forward` and `adjoint` overwrite their output.
pub trait LinearOperator: Sync {
    /// Length of the input of [`Self::forward`] (e.g. the number of voxels).
    fn domain_len(&self) -> usize;
    /// Length of the output of [`Self::forward`] (e.g. the number of detector pixels).
    fn range_len(&self) -> usize;
    /// `y = A x`; `x.len() == domain_len()`, `y.len() == range_len()`.
    fn forward(&self, x: &[f32], y: &mut [f32]);
    /// `x = Aᵀ y`; `y.len() == range_len()`, `x.len() == domain_len()`.
    fn adjoint(&self, y: &[f32], x: &mut [f32]);
}

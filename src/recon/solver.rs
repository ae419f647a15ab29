//! Iterative solvers for `min ‖W^½ (A x − b)‖² + λ ‖x‖² + γ ‖∇x‖²` over any
//! [`LinearOperator`].
//!
//! - [`conjugate_gradient`]: CGLS, conjugate gradients on the normal equations
//!   `(Aᵀ W A + λ I + γ DᵀD) x = Aᵀ W b` without forming them (D: the forward differences
//!   of [`super::gradient`], so DᵀD is the Laplacian RTK's `gamma` weights). The objective
//!   (and so the reported residual norm) decreases monotonically.
//! - [`projected_gradient`]: the same objective under `x >= 0`, by projected steepest
//!   descent with an exact line search. A separate solver on purpose: clamping inside CG
//!   would silently destroy its conjugacy.
//!
//! Vector reductions are summed in f64 over fixed-size chunks in index order, so results do
//! not depend on the thread count.

use super::LinearOperator;
use crate::error::{Error, Result};
use rayon::prelude::*;

/// What the solvers need besides the operator and the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverOptions {
    /// Maximum number of iterations (each costs one forward and one back projection, plus
    /// one more forward in a projected-gradient step that hits the bound).
    pub iterations: usize,
    /// Stop when the gradient norm of the objective has fallen to this fraction of its
    /// initial value (`‖Aᵀ W (b − A x) − λ x‖ / ‖Aᵀ W b‖`); 0 runs all iterations.
    pub tolerance: f64,
    /// Tikhonov weight λ ≥ 0 (in the units of ‖A x‖² / ‖x‖², i.e. mm²).
    pub lambda: f64,
    /// Gradient (Laplacian) Tikhonov weight γ ≥ 0 on ‖∇x‖², differences per voxel step
    /// (mm²); needs `volume_shape`.
    pub gamma: f64,
    /// The voxel counts `[nx, ny, nz]` of the operator's domain (x fastest), for γ.
    pub volume_shape: Option<[usize; 3]>,
}

impl Default for SolverOptions {
    /// The paper's setting: 50 iterations, no regularisation, a tolerance of 1e-6.
    fn default() -> Self {
        SolverOptions {
            iterations: 50,
            tolerance: 1e-6,
            lambda: 0.0,
            gamma: 0.0,
            volume_shape: None,
        }
    }
}

/// The state after one iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationReport {
    /// 1-based iteration number (0 = the starting point).
    pub iteration: usize,
    /// `sqrt(‖W^½ (b − A x)‖² + λ ‖x‖²)`, the square root of the objective.
    pub residual_norm: f64,
    /// `residual_norm / ‖W^½ b‖`.
    pub relative_residual: f64,
    /// The gradient norm relative to its initial value (the stopping quantity).
    pub relative_gradient: f64,
}

/// A solution and how it was reached.
#[derive(Debug, Clone)]
pub struct Solution {
    /// The solution, in the operator's domain.
    pub x: Vec<f32>,
    /// One report per iteration, starting with iteration 0 (the initial guess, x = 0).
    pub history: Vec<IterationReport>,
    /// Whether the tolerance was reached before the iteration limit.
    pub converged: bool,
}

/// Chunk length of the deterministic reductions.
pub(super) const CHUNK: usize = 1 << 15;

pub(super) fn dot(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "dot: lengths");
    dot_by(a, |i| b[i])
}

/// `Σ a_i b(i)` with the same chunks and order as [`dot`], for a `b` computed on the fly.
pub(super) fn dot_by(a: &[f32], b: impl Fn(usize) -> f32 + Sync) -> f64 {
    let partials: Vec<f64> = a
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, x)| chunk_dot(x, |i| b(c * CHUNK + i)))
        .collect();
    partials.iter().sum()
}

/// The f64 dot product of one chunk, over eight interleaved partial sums (independent
/// additions pipeline and vectorise; the order is fixed, so the result is too).
fn chunk_dot(x: &[f32], y: impl Fn(usize) -> f32) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut xs = x.chunks_exact(8);
    let mut base = 0;
    for x8 in &mut xs {
        for i in 0..8 {
            acc[i] += x8[i] as f64 * y(base + i) as f64;
        }
        base += 8;
    }
    let tail: f64 = xs
        .remainder()
        .iter()
        .enumerate()
        .map(|(i, &p)| p as f64 * y(base + i) as f64)
        .sum();
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

pub(super) fn norm2(a: &[f32]) -> f64 {
    dot(a, a)
}

/// `y += alpha * x`.
pub(super) fn axpy(alpha: f64, x: &[f32], y: &mut [f32]) {
    let alpha = alpha as f32;
    y.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(y, x)| y.iter_mut().zip(x).for_each(|(y, &x)| *y += alpha * x));
}

/// `y_i += alpha * x(i)`, as [`axpy`] for an `x` computed on the fly.
pub(super) fn axpy_by(alpha: f64, x: impl Fn(usize) -> f32 + Sync, y: &mut [f32]) {
    let alpha = alpha as f32;
    y.par_chunks_mut(CHUNK).enumerate().for_each(|(c, y)| {
        for (i, y) in y.iter_mut().enumerate() {
            *y += alpha * x(c * CHUNK + i);
        }
    });
}

/// `y = x + beta * y`.
pub(super) fn xpby(x: &[f32], beta: f64, y: &mut [f32]) {
    let beta = beta as f32;
    y.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(y, x)| y.iter_mut().zip(x).for_each(|(y, &x)| *y = x + beta * *y));
}

/// `v *= w` element-wise, when there are weights.
pub(super) fn scale(v: &mut [f32], w: Option<&[f32]>) {
    if let Some(w) = w {
        v.par_chunks_mut(CHUNK)
            .zip(w.par_chunks(CHUNK))
            .for_each(|(v, w)| v.iter_mut().zip(w).for_each(|(v, &w)| *v *= w));
    }
}

/// Checks the options against the operator: λ, γ, the iteration count and the volume
/// shape γ needs.
pub(crate) fn check_options<A: LinearOperator>(op: &A, options: &SolverOptions) -> Result<()> {
    if !(options.lambda >= 0.0 && options.lambda.is_finite()) {
        return Err(Error::invalid(format!(
            "solver: lambda must be a finite number >= 0 (got {})",
            options.lambda
        )));
    }
    if !(options.gamma >= 0.0 && options.gamma.is_finite()) {
        return Err(Error::invalid(format!(
            "solver: gamma must be a finite number >= 0 (got {})",
            options.gamma
        )));
    }
    if options.iterations == 0 {
        return Err(Error::invalid("solver: iterations must be at least 1"));
    }
    if options.gamma > 0.0 {
        match options.volume_shape {
            Some(shape) if shape.iter().product::<usize>() == op.domain_len() => {}
            Some(shape) => {
                return Err(Error::invalid(format!(
                    "solver: volume shape {shape:?} does not hold the operator's {} unknowns",
                    op.domain_len()
                )))
            }
            None => {
                return Err(Error::invalid(
                    "solver: gamma > 0 needs the volume shape for the gradient",
                ))
            }
        }
    }
    Ok(())
}

/// Checks lengths and weights and returns the square roots of the weights.
pub(super) fn prepare<A: LinearOperator>(
    op: &A,
    b: &[f32],
    weights: Option<&[f32]>,
    options: &SolverOptions,
) -> Result<Option<Vec<f32>>> {
    if b.len() != op.range_len() {
        return Err(Error::invalid(format!(
            "solver: {} data values for an operator with {} rows",
            b.len(),
            op.range_len()
        )));
    }
    check_options(op, options)?;
    let Some(w) = weights else {
        return Ok(None);
    };
    if w.len() != b.len() {
        return Err(Error::invalid(format!(
            "solver: {} weights for {} data values",
            w.len(),
            b.len()
        )));
    }
    if let Some(i) = w.iter().position(|&x| !(x >= 0.0 && x.is_finite())) {
        return Err(Error::invalid(format!(
            "solver: weight {i} is {} (weights must be finite and >= 0)",
            w[i]
        )));
    }
    Ok(Some(w.iter().map(|&x| x.sqrt()).collect()))
}

/// CGLS for `min ‖W^½ (A x − b)‖² + λ ‖x‖² + γ ‖∇x‖²` from x = 0.
///
/// `weights` are the per-ray W (not their roots); `on_iteration` sees every report
/// (iteration 0 first). Fails on mismatched lengths, negative weights, λ < 0 or γ < 0.
pub fn conjugate_gradient<A: LinearOperator>(
    op: &A,
    b: &[f32],
    weights: Option<&[f32]>,
    options: &SolverOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<Solution> {
    let root_w = prepare(op, b, weights, options)?;
    let root_w = root_w.as_deref();
    let lambda = options.lambda;
    let gamma_d = options.gamma;
    // DᵀD p and DᵀD x, kept only when the gradient term is on.
    let shape = options.volume_shape.filter(|_| gamma_d > 0.0);
    let mut lap_p = vec![0.0f32; if shape.is_some() { op.domain_len() } else { 0 }];
    let mut lap_x = lap_p.clone();
    let mut x = vec![0.0f32; op.domain_len()];
    // r = W^½ (b − A x), the weighted data residual.
    let mut r = b.to_vec();
    scale(&mut r, root_w);
    let b_norm = norm2(&r).sqrt();
    // q doubles as the scratch for W^½ r before each back projection.
    let mut q = r.clone();
    scale(&mut q, root_w);
    let mut s = vec![0.0f32; op.domain_len()];
    op.adjoint(&q, &mut s);
    let mut p = s.clone();
    let mut gamma = norm2(&s);
    let gradient0 = gamma.sqrt();
    let relative = |value: f64, reference: f64| {
        if reference > 0.0 {
            value / reference
        } else {
            0.0
        }
    };
    let mut history = vec![IterationReport {
        iteration: 0,
        residual_norm: b_norm,
        relative_residual: relative(b_norm, b_norm),
        relative_gradient: relative(gradient0, gradient0),
    }];
    on_iteration(&history[0]);
    let mut converged = gradient0 == 0.0;
    for iteration in 1..=options.iterations {
        if converged {
            break;
        }
        op.forward(&p, &mut q);
        scale(&mut q, root_w);
        let mut delta = norm2(&q)
            + if lambda > 0.0 {
                lambda * norm2(&p)
            } else {
                0.0
            };
        if let Some(shape) = shape {
            super::gradient::laplacian(shape, &p, &mut lap_p);
            delta += gamma_d * dot(&p, &lap_p);
        }
        if delta <= 0.0 {
            converged = true;
            break;
        }
        let alpha = gamma / delta;
        axpy(alpha, &p, &mut x);
        axpy(-alpha, &q, &mut r);
        q.copy_from_slice(&r);
        scale(&mut q, root_w);
        op.adjoint(&q, &mut s);
        if lambda > 0.0 {
            axpy(-lambda, &x, &mut s);
        }
        let mut smoothness = 0.0;
        if shape.is_some() {
            axpy(alpha, &lap_p, &mut lap_x);
            axpy(-gamma_d, &lap_x, &mut s);
            smoothness = gamma_d * dot(&x, &lap_x);
        }
        let gamma_new = norm2(&s);
        let residual = (norm2(&r)
            + if lambda > 0.0 {
                lambda * norm2(&x)
            } else {
                0.0
            }
            + smoothness)
            .sqrt();
        let report = IterationReport {
            iteration,
            residual_norm: residual,
            relative_residual: relative(residual, b_norm),
            relative_gradient: relative(gamma_new.sqrt(), gradient0),
        };
        history.push(report);
        on_iteration(&report);
        if report.relative_gradient <= options.tolerance {
            converged = true;
            break;
        }
        xpby(&s, gamma_new / gamma, &mut p);
        gamma = gamma_new;
    }
    Ok(Solution {
        x,
        history,
        converged,
    })
}

/// `d -= λ x`, then zero where x sits on the bound and d points below it: the descent
/// direction restricted to the free variables.
fn restrict_to_free(d: &mut [f32], x: &[f32], lam: f32) {
    d.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(d, x)| {
            for (d, &x) in d.iter_mut().zip(x) {
                *d -= lam * x;
                if x <= 0.0 && *d < 0.0 {
                    *d = 0.0;
                }
            }
        });
}

/// `trial = max(x + α d, 0)`; returns how many entries were clamped.
fn clamped_step(trial: &mut [f32], x: &[f32], d: &[f32], a32: f32) -> usize {
    trial
        .par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK).zip(d.par_chunks(CHUNK)))
        .map(|(t, (x, d))| {
            let mut count = 0;
            for ((t, &x), &d) in t.iter_mut().zip(x).zip(d) {
                let v = x + a32 * d;
                *t = if v < 0.0 {
                    count += 1;
                    0.0
                } else {
                    v
                };
            }
            count
        })
        .sum()
}

/// Projected steepest descent for `min ‖W^½ (A x − b)‖² + λ ‖x‖²` subject to `x >= 0`,
/// from x = 0.
///
/// Each step moves along the negative gradient restricted to the free variables (those
/// not held at 0 by a gradient pushing them below), with the exact line-search step, and
/// clamps at 0. If the clamped point is worse than the current one, the step is shortened
/// to the first bound it meets instead, so the objective never increases.
pub fn projected_gradient<A: LinearOperator>(
    op: &A,
    b: &[f32],
    weights: Option<&[f32]>,
    options: &SolverOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<Solution> {
    let root_w = prepare(op, b, weights, options)?;
    if options.gamma > 0.0 {
        return Err(Error::invalid(
            "solver: the non-negative projected gradient takes no gamma; use the TV solver",
        ));
    }
    let root_w = root_w.as_deref();
    let lambda = options.lambda;
    let n = op.domain_len();
    let mut x = vec![0.0f32; n];
    let mut r = b.to_vec();
    scale(&mut r, root_w);
    let b_norm = norm2(&r).sqrt();
    let mut objective = norm2(&r);
    let mut scratch = vec![0.0f32; op.range_len()];
    let mut q = vec![0.0f32; op.range_len()];
    let mut d = vec![0.0f32; n];
    let mut trial = vec![0.0f32; n];
    let mut history = Vec::new();
    let mut gradient0 = 0.0;
    let mut converged = false;
    for iteration in 0..=options.iterations {
        // d = Aᵀ W^½ r − λ x (the descent direction), zeroed where x sits on the bound
        // and the descent direction points below it.
        scratch.copy_from_slice(&r);
        scale(&mut scratch, root_w);
        op.adjoint(&scratch, &mut d);
        restrict_to_free(&mut d, &x, lambda as f32);
        let d_norm2 = norm2(&d);
        if iteration == 0 {
            gradient0 = d_norm2.sqrt();
        }
        let report = IterationReport {
            iteration,
            residual_norm: objective.sqrt(),
            relative_residual: if b_norm > 0.0 {
                objective.sqrt() / b_norm
            } else {
                0.0
            },
            relative_gradient: if gradient0 > 0.0 {
                d_norm2.sqrt() / gradient0
            } else {
                0.0
            },
        };
        history.push(report);
        on_iteration(&report);
        if report.relative_gradient <= options.tolerance || d_norm2 == 0.0 {
            converged = true;
            break;
        }
        if iteration == options.iterations {
            break;
        }
        op.forward(&d, &mut q);
        scale(&mut q, root_w);
        let delta = norm2(&q) + lambda * d_norm2;
        if delta <= 0.0 {
            converged = true;
            break;
        }
        let alpha = d_norm2 / delta;
        let clamped = clamped_step(&mut trial, &x, &d, alpha as f32);
        if clamped == 0 {
            std::mem::swap(&mut x, &mut trial);
            axpy(-alpha, &q, &mut r);
            objective = norm2(&r) + lambda * norm2(&x);
            continue;
        }
        // r_trial = W^½ (b − A x_trial)
        op.forward(&trial, &mut scratch);
        scratch
            .par_chunks_mut(CHUNK)
            .zip(b.par_chunks(CHUNK))
            .for_each(|(s, b)| s.iter_mut().zip(b).for_each(|(s, &b)| *s = b - *s));
        scale(&mut scratch, root_w);
        let trial_objective = norm2(&scratch) + lambda * norm2(&trial);
        if trial_objective <= objective {
            std::mem::swap(&mut x, &mut trial);
            std::mem::swap(&mut r, &mut scratch);
            objective = trial_objective;
            continue;
        }
        // Fall back to the feasible part of the step: up to the first bound hit.
        let to_bound = x
            .iter()
            .zip(&d)
            .filter(|(_, &d)| d < 0.0)
            .map(|(&x, &d)| x as f64 / -(d as f64))
            .fold(alpha, f64::min);
        axpy(to_bound, &d, &mut x);
        x.par_iter_mut().for_each(|v| *v = v.max(0.0));
        axpy(-to_bound, &q, &mut r);
        objective = norm2(&r) + lambda * norm2(&x);
    }
    Ok(Solution {
        x,
        history,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small dense matrix as an operator (row-major).
    struct Dense {
        rows: usize,
        cols: usize,
        a: Vec<f32>,
    }

    impl LinearOperator for Dense {
        fn domain_len(&self) -> usize {
            self.cols
        }
        fn range_len(&self) -> usize {
            self.rows
        }
        fn forward(&self, x: &[f32], y: &mut [f32]) {
            for (i, y) in y.iter_mut().enumerate() {
                *y = (0..self.cols)
                    .map(|j| self.a[i * self.cols + j] * x[j])
                    .sum();
            }
        }
        fn adjoint(&self, y: &[f32], x: &mut [f32]) {
            for (j, x) in x.iter_mut().enumerate() {
                *x = (0..self.rows)
                    .map(|i| self.a[i * self.cols + j] * y[i])
                    .sum();
            }
        }
    }

    fn example() -> Dense {
        // Full column rank, 6 × 4.
        Dense {
            rows: 6,
            cols: 4,
            a: vec![
                4.0, 1.0, 0.0, 0.5, 1.0, 3.0, 1.0, 0.0, 0.0, 1.0, 5.0, 1.0, 0.5, 0.0, 1.0, 2.0,
                1.0, 1.0, 1.0, 1.0, 2.0, -1.0, 0.0, 1.0,
            ],
        }
    }

    /// Solves (AᵀWA + λI + γL) x = AᵀWb directly in f64 (the independent truth), with L
    /// the 1-D Laplacian of a row of unknowns with free ends.
    fn normal_equations(op: &Dense, b: &[f32], w: &[f32], lambda: f64, gamma: f64) -> Vec<f64> {
        let n = op.cols;
        let m = nalgebra::DMatrix::from_fn(op.rows, n, |i, j| op.a[i * n + j] as f64);
        let wm = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            op.rows,
            w.iter().map(|&x| x as f64),
        ));
        let bv = nalgebra::DVector::from_iterator(op.rows, b.iter().map(|&x| x as f64));
        let laplacian = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            let degree = if i == 0 || i == n - 1 { 1.0 } else { 2.0 };
            match i.abs_diff(j) {
                0 => degree,
                1 => -1.0,
                _ => 0.0,
            }
        });
        let lhs = m.transpose() * &wm * &m
            + nalgebra::DMatrix::identity(n, n) * lambda
            + laplacian * gamma;
        let rhs = m.transpose() * &wm * bv;
        lhs.lu().solve(&rhs).unwrap().iter().copied().collect()
    }

    #[test]
    fn cg_solves_weighted_tikhonov_normal_equations() {
        let op = example();
        let b = [1.0, -2.0, 3.0, 0.5, 1.5, -1.0];
        let w = [1.0, 2.0, 0.5, 1.0, 3.0, 0.25];
        for (lambda, gamma) in [(0.3, 0.0), (0.3, 2.5), (0.0, 0.7)] {
            let options = SolverOptions {
                iterations: 20,
                tolerance: 1e-7,
                lambda,
                gamma,
                volume_shape: Some([4, 1, 1]),
            };
            let solution = conjugate_gradient(&op, &b, Some(&w), &options, &mut |_| {}).unwrap();
            let truth = normal_equations(&op, &b, &w, lambda, gamma);
            for (x, t) in solution.x.iter().zip(&truth) {
                assert!(
                    (*x as f64 - t).abs() < 1e-4,
                    "λ {lambda} γ {gamma}: {x} vs {t}"
                );
            }
            assert!(solution.converged);
            for pair in solution.history.windows(2) {
                assert!(pair[1].residual_norm <= pair[0].residual_norm * (1.0 + 1e-6));
            }
        }
    }

    #[test]
    fn bad_lambda_gamma_and_iterations_are_named() {
        let op = example();
        let b = [0.0; 6];
        let run = |options: SolverOptions| {
            conjugate_gradient(&op, &b, None, &options, &mut |_| {})
                .unwrap_err()
                .to_string()
        };
        let base = SolverOptions {
            volume_shape: Some([4, 1, 1]),
            ..SolverOptions::default()
        };
        assert!(run(SolverOptions {
            lambda: -1.0,
            ..base
        })
        .contains("lambda"));
        assert!(run(SolverOptions {
            gamma: -1.0,
            ..base
        })
        .contains("gamma"));
        assert!(run(SolverOptions {
            iterations: 0,
            ..base
        })
        .contains("iterations"));
        let unshaped = SolverOptions {
            gamma: 1.0,
            volume_shape: None,
            ..base
        };
        assert!(run(unshaped).contains("shape"));
    }

    #[test]
    fn projected_gradient_reaches_kkt_point() {
        let op = example();
        // Build b so that x* = (1, 0, 2, 0.5) is the constrained optimum: the gradient
        // Aᵀ(A x* − b) must be μ = (0, 0.7, 0, 0) (positive on the bound, 0 elsewhere).
        // With z = A (AᵀA)⁻¹ μ and b = A x* − z, Aᵀ(A x* − b) = Aᵀ z = μ.
        let m = nalgebra::DMatrix::from_fn(6, 4, |i, j| op.a[i * 4 + j] as f64);
        let x_star = nalgebra::DVector::from_vec(vec![1.0, 0.0, 2.0, 0.5]);
        let mu = nalgebra::DVector::from_vec(vec![0.0, 0.7, 0.0, 0.0]);
        let z = &m * (m.transpose() * &m).lu().solve(&mu).unwrap();
        let b: Vec<f32> = (&m * &x_star - z).iter().map(|&v| v as f32).collect();
        let options = SolverOptions {
            iterations: 3000,
            tolerance: 1e-6,
            ..SolverOptions::default()
        };
        let solution = projected_gradient(&op, &b, None, &options, &mut |_| {}).unwrap();
        assert!(solution.x.iter().all(|&v| v >= 0.0));
        for (x, t) in solution.x.iter().zip(x_star.iter()) {
            assert!((*x as f64 - t).abs() < 1e-3, "{:?} vs {x_star}", solution.x);
        }
        for pair in solution.history.windows(2) {
            assert!(pair[1].residual_norm <= pair[0].residual_norm * (1.0 + 1e-6));
        }
    }

    #[test]
    fn negative_weight_is_named() {
        let op = example();
        let err = conjugate_gradient(
            &op,
            &[0.0; 6],
            Some(&[1.0, 1.0, -1.0, 1.0, 1.0, 1.0]),
            &SolverOptions::default(),
            &mut |_| {},
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("weight 2"), "{err}");
    }
}

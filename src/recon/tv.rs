//! Total-variation reconstruction with non-negativity, by ADMM (split Bregman):
//!
//! `min ½ ‖W^½ (A x − b)‖² + μ Σ |∇x| subject to x ≥ 0`
//!
//! split as `D x = z` (isotropic TV on z) and `x = y` (y ≥ 0), with scaled duals u, v:
//! - x ← argmin ½‖W^½(Ax − b)‖² + ρ/2 ‖Dx − z + u‖² + ρ/2 ‖x − y + v‖², by a few
//!   warm-started conjugate-gradient steps on `(AᵀWA + ρ(DᵀD + I)) x = AᵀWb + ρDᵀ(z − u) + ρ(y − v)`;
//! - z ← shrink(Dx + u, μ/ρ), y ← max(x + v, 0);
//! - u ← u + Dx − z, v ← v + x − y.
//!
//! ADMM converges for any ρ > 0 (Boyd et al. 2011, §3.2); the inner solves need not be exact.
//! `AᵀWA x` and `A x` are carried along the CG updates, so each CG step costs exactly one
//! forward and one back projection, like a CGLS iteration, and the data misfit is known at
//! every step without another projection.

use super::gradient::{gradient, gradient_adjoint, laplacian, shrink_isotropic};
use super::solver::{axpy, dot, norm2, prepare, scale, xpby, CHUNK};
use super::{IterationReport, LinearOperator, Solution, SolverOptions};
use crate::error::{Error, Result};
use rayon::prelude::*;

/// Parameters of [`total_variation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TvOptions {
    /// Total conjugate-gradient steps (each one forward and one back projection).
    pub iterations: usize,
    /// Conjugate-gradient steps per ADMM update of z, y and the duals.
    pub inner_iterations: usize,
    /// TV weight μ > 0 (in the units of the weighted data term per voxel step).
    pub mu: f64,
    /// ADMM penalty ρ > 0 (same units as μ per unit attenuation).
    pub rho: f64,
}

/// Checks the TV parameters.
fn check(options: &TvOptions) -> Result<()> {
    for (name, value) in [("mu", options.mu), ("rho", options.rho)] {
        if !(value > 0.0 && value.is_finite()) {
            return Err(Error::invalid(format!(
                "TV solver: {name} must be a finite number > 0 (got {value})"
            )));
        }
    }
    if options.iterations == 0 || options.inner_iterations == 0 {
        return Err(Error::invalid(
            "TV solver: iterations and inner iterations must be at least 1",
        ));
    }
    Ok(())
}

/// `out = max(a + b, 0)`, the projection onto the non-negative orthant.
fn project_non_negative(a: &[f32], b: &[f32], out: &mut [f32]) {
    out.par_chunks_mut(CHUNK)
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(o, (a, b))| {
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o = (a + b).max(0.0);
            }
        });
}

/// `out = a − b`.
fn difference(a: &[f32], b: &[f32], out: &mut [f32]) {
    out.par_chunks_mut(CHUNK)
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(o, (a, b))| {
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o = a - b;
            }
        });
}

/// The ADMM state besides x: the splits, their duals and scratch of the same shapes.
struct Splits {
    z: Vec<f32>,
    u: Vec<f32>,
    dx: Vec<f32>,
    y: Vec<f32>,
    v: Vec<f32>,
}

impl Splits {
    fn new(shape: [usize; 3], x: &[f32]) -> Splits {
        let n = x.len();
        let mut z = vec![0.0f32; 3 * n];
        gradient(shape, x, &mut z);
        let zeros = vec![0.0f32; n];
        let mut y = vec![0.0f32; n];
        project_non_negative(x, &zeros, &mut y);
        Splits {
            dx: z.clone(),
            z,
            u: vec![0.0; 3 * n],
            y,
            v: zeros,
        }
    }

    /// `rhs = AᵀWb + ρ Dᵀ(z − u) + ρ (y − v)`.
    fn right_hand_side(&mut self, shape: [usize; 3], atb: &[f32], rho: f64, rhs: &mut [f32]) {
        difference(&self.z, &self.u, &mut self.dx);
        gradient_adjoint(shape, &self.dx, rhs);
        let mut yv = vec![0.0f32; rhs.len()];
        difference(&self.y, &self.v, &mut yv);
        axpy(1.0, &yv, rhs);
        xpby(atb, rho, rhs);
    }

    /// The z, y and dual updates after an x update.
    fn update(&mut self, shape: [usize; 3], x: &[f32], threshold: f32) {
        gradient(shape, x, &mut self.dx);
        // z = shrink(Dx + u); u += Dx − z.
        self.z
            .par_chunks_mut(CHUNK)
            .zip(self.dx.par_chunks(CHUNK).zip(self.u.par_chunks(CHUNK)))
            .for_each(|(z, (d, u))| {
                for ((z, &d), &u) in z.iter_mut().zip(d).zip(u) {
                    *z = d + u;
                }
            });
        shrink_isotropic(&mut self.z, threshold);
        self.u
            .par_chunks_mut(CHUNK)
            .zip(self.dx.par_chunks(CHUNK).zip(self.z.par_chunks(CHUNK)))
            .for_each(|(u, (d, z))| {
                for ((u, &d), &z) in u.iter_mut().zip(d).zip(z) {
                    *u += d - z;
                }
            });
        project_non_negative(x, &self.v, &mut self.y);
        self.v
            .par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(self.y.par_chunks(CHUNK)))
            .for_each(|(v, (x, y))| {
                for ((v, &x), &y) in v.iter_mut().zip(x).zip(y) {
                    *v += x - y;
                }
            });
    }
}

/// TV-regularised, non-negative weighted least squares by ADMM, from `start` (x = 0 when
/// `None`, e.g. an FDK volume otherwise).
///
/// `shape` is the volume's `[nx, ny, nz]`; `weights` the per-ray W. The returned x is the
/// non-negative split y, so it is ≥ 0 everywhere. Each report's `residual_norm` is the
/// weighted data misfit `‖W^½ (b − A x)‖` and `relative_gradient` the relative residual of
/// the current inner linear solve.
pub fn total_variation<A: LinearOperator>(
    op: &A,
    b: &[f32],
    weights: Option<&[f32]>,
    shape: [usize; 3],
    start: Option<Vec<f32>>,
    options: &TvOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<Solution> {
    check(options)?;
    let n = op.domain_len();
    if shape.iter().product::<usize>() != n {
        return Err(Error::invalid(format!(
            "TV solver: volume shape {shape:?} does not hold the operator's {n} unknowns"
        )));
    }
    let root_w = prepare(op, b, weights, &SolverOptions::default())?;
    let root_w = root_w.as_deref();
    let rho = options.rho;
    let mut x = start.unwrap_or_else(|| vec![0.0; n]);
    if x.len() != n {
        return Err(Error::invalid(format!(
            "TV solver: the start volume has {} voxels, the operator {n}",
            x.len()
        )));
    }
    // Weighted data w = W^½ b and the weighted projection of x, W^½ A x.
    let mut wb = b.to_vec();
    scale(&mut wb, root_w);
    let b_norm = norm2(&wb).sqrt();
    let mut ax = vec![0.0f32; b.len()];
    let mut q = vec![0.0f32; b.len()];
    let mut wap = vec![0.0f32; b.len()];
    // AᵀWb and AᵀWA x.
    let mut atb = vec![0.0f32; n];
    q.copy_from_slice(&wb);
    scale(&mut q, root_w);
    op.adjoint(&q, &mut atb);
    let mut atax = vec![0.0f32; n];
    if x.iter().any(|&v| v != 0.0) {
        op.forward(&x, &mut ax);
        scale(&mut ax, root_w);
        q.copy_from_slice(&ax);
        scale(&mut q, root_w);
        op.adjoint(&q, &mut atax);
    }
    let misfit = |ax: &[f32]| {
        let mut s = 0.0;
        for (a, b) in ax.chunks(CHUNK).zip(wb.chunks(CHUNK)) {
            s += a
                .iter()
                .zip(b)
                .map(|(&a, &b)| (b as f64 - a as f64).powi(2))
                .sum::<f64>();
        }
        s.sqrt()
    };
    let report0 = IterationReport {
        iteration: 0,
        residual_norm: misfit(&ax),
        relative_residual: if b_norm > 0.0 {
            misfit(&ax) / b_norm
        } else {
            0.0
        },
        relative_gradient: 1.0,
    };
    let mut history = vec![report0];
    on_iteration(&report0);

    let mut splits = Splits::new(shape, &x);
    let threshold = (options.mu / rho) as f32;
    let mut rhs = vec![0.0f32; n];
    let mut r = vec![0.0f32; n];
    let mut p = vec![0.0f32; n];
    let mut atap = vec![0.0f32; n];
    let mut hp = vec![0.0f32; n];
    let mut steps = 0;
    while steps < options.iterations {
        splits.right_hand_side(shape, &atb, rho, &mut rhs);
        let rhs_norm = norm2(&rhs).sqrt();
        // r = rhs − (AᵀWA x + ρ (DᵀD + I) x)
        laplacian(shape, &x, &mut r);
        axpy(1.0, &x, &mut r);
        xpby(&atax, rho, &mut r);
        xpby(&rhs, -1.0, &mut r);
        p.copy_from_slice(&r);
        let mut rr = norm2(&r);
        let steps_before = steps;
        for _ in 0..options.inner_iterations {
            if steps == options.iterations || rr == 0.0 {
                break;
            }
            op.forward(&p, &mut q);
            scale(&mut q, root_w);
            wap.copy_from_slice(&q);
            scale(&mut q, root_w);
            op.adjoint(&q, &mut atap);
            laplacian(shape, &p, &mut hp);
            axpy(1.0, &p, &mut hp);
            xpby(&atap, rho, &mut hp);
            let php = dot(&p, &hp);
            if php <= 0.0 {
                break;
            }
            let alpha = rr / php;
            axpy(alpha, &p, &mut x);
            axpy(alpha, &atap, &mut atax);
            axpy(alpha, &wap, &mut ax);
            axpy(-alpha, &hp, &mut r);
            let rr_new = norm2(&r);
            xpby(&r, rr_new / rr, &mut p);
            rr = rr_new;
            steps += 1;
            let residual = misfit(&ax);
            let report = IterationReport {
                iteration: steps,
                residual_norm: residual,
                relative_residual: if b_norm > 0.0 { residual / b_norm } else { 0.0 },
                relative_gradient: if rhs_norm > 0.0 {
                    rr.sqrt() / rhs_norm
                } else {
                    0.0
                },
            };
            history.push(report);
            on_iteration(&report);
        }
        splits.update(shape, &x, threshold);
        if steps == steps_before {
            // The inner system is solved exactly (or is singular along p): nothing moves.
            break;
        }
    }
    Ok(Solution {
        x: splits.y,
        history,
        converged: false,
    })
}

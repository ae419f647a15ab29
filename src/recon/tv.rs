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

use super::gradient::{adjoint_by, gradient, gradient_at, laplacian, laplacian_at, shrink_factor};
use super::solver::{axpy, axpy_by, dot_by, norm2, prepare, scale, xpby, CHUNK};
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

/// The ADMM state besides x: the TV split z, the duals u (of z) and v (of the
/// non-negativity split y). Neither y nor Dx is stored: each update computes them voxel by
/// voxel and leaves `y − v` in the caller's right-hand side buffer, which is all the next
/// x update needs of them, and the solution y is formed once at the end.
struct Splits {
    z: Vec<f32>,
    u: Vec<f32>,
    v: Vec<f32>,
}

impl Splits {
    /// z = Dx, u = v = 0, and `y − v` (with y = max(x, 0)) into `rhs`.
    fn new(shape: [usize; 3], x: &[f32], rhs: &mut [f32]) -> Splits {
        let n = x.len();
        let mut z = vec![0.0f32; 3 * n];
        gradient(shape, x, &mut z);
        let v = vec![0.0f32; n];
        rhs.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(v.par_chunks(CHUNK)))
            .for_each(|(o, (x, v))| {
                for ((o, &x), &v) in o.iter_mut().zip(x).zip(v) {
                    *o = (x + v).max(0.0) - v;
                }
            });
        Splits {
            z,
            u: vec![0.0; 3 * n],
            v,
        }
    }

    /// `rhs = AᵀWb + ρ Dᵀ(z − u) + ρ (y − v)`, with `rhs` holding `y − v` on entry.
    fn right_hand_side(&self, shape: [usize; 3], atb: &[f32], rho: f64, rhs: &mut [f32]) {
        let rho = rho as f32;
        let (z, u) = (&self.z, &self.u);
        adjoint_by(
            shape,
            rhs,
            |q| z[q] - u[q],
            |p, dt, y_minus_v| atb[p] + rho * (dt + y_minus_v),
        );
    }

    /// The z, u and v updates after an x update, voxel by voxel:
    /// z = shrink(Dx + u), u += Dx − z; y = max(x + v, 0), v += x − y; `y − v` into `rhs`.
    fn update(&mut self, shape: [usize; 3], x: &[f32], threshold: f32, rhs: &mut [f32]) {
        let [nx, ny, _] = shape;
        let n = x.len();
        let slice = nx * ny;
        let (zx, rest) = self.z.split_at_mut(n);
        let (zy, zz) = rest.split_at_mut(n);
        let (ux, rest) = self.u.split_at_mut(n);
        let (uy, uz) = rest.split_at_mut(n);
        let z = zx
            .par_chunks_mut(slice)
            .zip(zy.par_chunks_mut(slice))
            .zip(zz.par_chunks_mut(slice));
        let u = ux
            .par_chunks_mut(slice)
            .zip(uy.par_chunks_mut(slice))
            .zip(uz.par_chunks_mut(slice));
        z.zip(u)
            .enumerate()
            .for_each(|(k, (((zx, zy), zz), ((ux, uy), uz)))| {
                for j in 0..ny {
                    for i in 0..nx {
                        let at = j * nx + i;
                        let d = gradient_at(shape, x, i, j, k);
                        let w = [d[0] + ux[at], d[1] + uy[at], d[2] + uz[at]];
                        let factor = shrink_factor(w[0], w[1], w[2], threshold);
                        let s = [w[0] * factor, w[1] * factor, w[2] * factor];
                        [zx[at], zy[at], zz[at]] = s;
                        ux[at] += d[0] - s[0];
                        uy[at] += d[1] - s[1];
                        uz[at] += d[2] - s[2];
                    }
                }
            });
        rhs.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(self.v.par_chunks_mut(CHUNK)))
            .for_each(|(o, (x, v))| {
                for ((o, &x), v) in o.iter_mut().zip(x).zip(v) {
                    let y = (x + *v).max(0.0);
                    *v += x - y;
                    *o = y - *v;
                }
            });
    }

    /// The non-negative split y = max(x + v, 0) into `out`, as the next update would
    /// form it: the solution.
    fn solution(&self, x: &[f32], out: &mut [f32]) {
        out.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(self.v.par_chunks(CHUNK)))
            .for_each(|(o, (x, v))| {
                for ((o, &x), &v) in o.iter_mut().zip(x).zip(v) {
                    *o = (x + v).max(0.0);
                }
            });
    }
}

/// `(AᵀWA + ρ (DᵀD + I)) p` at voxel `index`, from `atap` = AᵀWA p, computed where it is
/// used instead of stored (the same arithmetic as forming it whole).
#[inline]
fn normal_at(shape: [usize; 3], p: &[f32], atap: &[f32], rho: f32, index: usize) -> f32 {
    let [nx, ny, _] = shape;
    let (i, j, k) = (index % nx, (index / nx) % ny, index / (nx * ny));
    atap[index] + rho * (laplacian_at(shape, p, i, j, k) + p[index])
}

/// The products the ADMM starts from: W^½ A x (carried along the CG updates), the
/// projection scratch q, ‖W^½ b‖, AᵀWb and AᵀWA x.
struct DataProducts {
    ax: Vec<f32>,
    q: Vec<f32>,
    b_norm: f64,
    atb: Vec<f32>,
    atax: Vec<f32>,
}

fn data_products<A: LinearOperator>(
    op: &A,
    b: &[f32],
    root_w: Option<&[f32]>,
    x: &[f32],
) -> DataProducts {
    let n = op.domain_len();
    let mut ax = vec![0.0f32; b.len()];
    let mut q = b.to_vec();
    scale(&mut q, root_w);
    let b_norm = norm2(&q).sqrt();
    let mut atb = vec![0.0f32; n];
    scale(&mut q, root_w);
    op.adjoint(&q, &mut atb);
    let mut atax = vec![0.0f32; n];
    if x.iter().any(|&v| v != 0.0) {
        op.forward(x, &mut ax);
        scale(&mut ax, root_w);
        q.copy_from_slice(&ax);
        scale(&mut q, root_w);
        op.adjoint(&q, &mut atax);
    }
    DataProducts {
        ax,
        q,
        b_norm,
        atb,
        atax,
    }
}

/// The start volume (zeros where none is given), checked against the shape and the
/// operator's `n` unknowns.
fn start_volume(shape: [usize; 3], n: usize, start: Option<Vec<f32>>) -> Result<Vec<f32>> {
    if shape.iter().product::<usize>() != n {
        return Err(Error::invalid(format!(
            "TV solver: volume shape {shape:?} does not hold the operator's {n} unknowns"
        )));
    }
    let x = start.unwrap_or_else(|| vec![0.0; n]);
    if x.len() != n {
        return Err(Error::invalid(format!(
            "TV solver: the start volume has {} voxels, the operator {n}",
            x.len()
        )));
    }
    Ok(x)
}

/// `value / reference`, 0 where the reference is 0.
fn ratio(value: f64, reference: f64) -> f64 {
    if reference > 0.0 {
        value / reference
    } else {
        0.0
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
    let mut x = start_volume(shape, n, start)?;
    let root_w = prepare(op, b, weights, &SolverOptions::default())?;
    let root_w = root_w.as_deref();
    let rho = options.rho;
    let DataProducts {
        mut ax,
        mut q,
        b_norm,
        atb,
        mut atax,
    } = data_products(op, b, root_w, &x);
    // ‖W^½ b − W^½ A x‖, with W^½ b formed where it is read.
    let weighted_data = |i: usize| root_w.map_or(b[i], |w| b[i] * w[i]);
    let misfit = |ax: &[f32]| {
        let mut s = 0.0;
        for (c, a) in ax.chunks(CHUNK).enumerate() {
            s += a
                .iter()
                .enumerate()
                .map(|(i, &a)| (weighted_data(c * CHUNK + i) as f64 - a as f64).powi(2))
                .sum::<f64>();
        }
        s.sqrt()
    };
    let report0 = IterationReport {
        iteration: 0,
        residual_norm: misfit(&ax),
        relative_residual: ratio(misfit(&ax), b_norm),
        relative_gradient: 1.0,
    };
    let mut history = vec![report0];
    on_iteration(&report0);

    let mut rhs = vec![0.0f32; n];
    let mut splits = Splits::new(shape, &x, &mut rhs);
    let threshold = (options.mu / rho) as f32;
    let rho_f32 = rho as f32;
    // W^½ A p, for the update of W^½ A x.
    let mut wap = vec![0.0f32; b.len()];
    let mut r = vec![0.0f32; n];
    let mut p = vec![0.0f32; n];
    let mut atap = vec![0.0f32; n];
    let mut steps = 0;
    let mut first = true;
    while steps < options.iterations {
        if !first {
            splits.update(shape, &x, threshold, &mut rhs);
        }
        first = false;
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
            let hp = |i: usize| normal_at(shape, &p, &atap, rho_f32, i);
            let php = dot_by(&p, hp);
            if php <= 0.0 {
                break;
            }
            let alpha = rr / php;
            axpy_by(-alpha, hp, &mut r);
            axpy(alpha, &p, &mut x);
            axpy(alpha, &atap, &mut atax);
            axpy(alpha, &wap, &mut ax);
            let rr_new = norm2(&r);
            xpby(&r, rr_new / rr, &mut p);
            rr = rr_new;
            steps += 1;
            let report = IterationReport {
                iteration: steps,
                residual_norm: misfit(&ax),
                relative_residual: ratio(misfit(&ax), b_norm),
                relative_gradient: ratio(rr.sqrt(), rhs_norm),
            };
            history.push(report);
            on_iteration(&report);
        }
        if steps == steps_before {
            // The inner system is solved exactly (or is singular along p): nothing moves.
            break;
        }
    }
    // The solution is the split y the update after the last x update would form.
    splits.solution(&x, &mut p);
    Ok(Solution {
        x: p,
        history,
        converged: false,
    })
}

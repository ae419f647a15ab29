//! The discrete gradient of a volume and what the regularisers build from it: forward
//! differences `D` (zero across the far faces, i.e. Neumann boundaries), their adjoint
//! `Dᵀ` (minus the divergence), the Laplacian `DᵀD` and the isotropic shrinkage that is the
//! proximal map of total variation.
//!
//! Differences are between neighbouring voxels, not divided by the voxel size, so the
//! weights γ and μ of the regularisers are in the units of the data term per voxel step.
//! Loops run in parallel over z slices; every output element is written by one thread.

use rayon::prelude::*;

/// The three forward differences of `x` (shape `[nx, ny, nz]`, x fastest) into `out`,
/// laid out as three consecutive volumes (d/dx, d/dy, d/dz).
pub fn gradient(shape: [usize; 3], x: &[f32], out: &mut [f32]) {
    let [nx, ny, nz] = shape;
    let n = nx * ny * nz;
    let slice = nx * ny;
    let (gx, rest) = out.split_at_mut(n);
    let (gy, gz) = rest.split_at_mut(n);
    gx.par_chunks_mut(slice)
        .zip(gy.par_chunks_mut(slice))
        .zip(gz.par_chunks_mut(slice))
        .enumerate()
        .for_each(|(k, ((gx, gy), gz))| {
            for j in 0..ny {
                for i in 0..nx {
                    let at = j * nx + i;
                    [gx[at], gy[at], gz[at]] = gradient_at(shape, x, i, j, k);
                }
            }
        });
}

/// `out = Dᵀ g` for `g` laid out as [`gradient`] writes it.
pub fn gradient_adjoint(shape: [usize; 3], g: &[f32], out: &mut [f32]) {
    adjoint_by(shape, out, |q| g[q], |_, value, _| value);
}

/// `out[p] = finish(p, (Dᵀ g)_p, out[p])` with `g` read through `g(index)` in the layout
/// [`gradient`] writes, so that a caller can take Dᵀ of a combination of fields, and
/// combine the result with what `out` holds, without forming either in memory.
pub(crate) fn adjoint_by(
    shape: [usize; 3],
    out: &mut [f32],
    g: impl Fn(usize) -> f32 + Sync,
    finish: impl Fn(usize, f32, f32) -> f32 + Sync,
) {
    let [nx, ny, nz] = shape;
    let n = out.len();
    let slice = nx * ny;
    let (gx, gy, gz) = (|p| g(p), |p| g(n + p), |p| g(2 * n + p));
    out.par_chunks_mut(slice).enumerate().for_each(|(k, out)| {
        let base = k * slice;
        for j in 0..ny {
            for i in 0..nx {
                let at = j * nx + i;
                let p = base + at;
                // (Dᵀg)_p = Σ_axes g_{p − e} − g_p over the differences that exist
                // (none leaves the volume), so any g is accepted.
                let mut v = 0.0;
                if i + 1 < nx {
                    v -= gx(p);
                }
                if j + 1 < ny {
                    v -= gy(p);
                }
                if k + 1 < nz {
                    v -= gz(p);
                }
                if i > 0 {
                    v += gx(p - 1);
                }
                if j > 0 {
                    v += gy(p - nx);
                }
                if k > 0 {
                    v += gz(p - slice);
                }
                out[at] = finish(p, v, out[at]);
            }
        }
    });
}

/// The forward differences of `x` at voxel (i, j, k), as [`gradient`] writes them.
#[inline]
pub(crate) fn gradient_at(shape: [usize; 3], x: &[f32], i: usize, j: usize, k: usize) -> [f32; 3] {
    let [nx, ny, nz] = shape;
    let slice = nx * ny;
    let p = k * slice + j * nx + i;
    let v = x[p];
    [
        if i + 1 < nx { x[p + 1] - v } else { 0.0 },
        if j + 1 < ny { x[p + nx] - v } else { 0.0 },
        if k + 1 < nz { x[p + slice] - v } else { 0.0 },
    ]
}

/// `(DᵀD x)` at voxel (i, j, k), as [`laplacian`] computes it.
#[inline]
pub(crate) fn laplacian_at(shape: [usize; 3], x: &[f32], i: usize, j: usize, k: usize) -> f32 {
    let [nx, ny, nz] = shape;
    let slice = nx * ny;
    let p = k * slice + j * nx + i;
    let v = x[p];
    let mut sum = 0.0;
    let mut neighbour = |q: usize| sum += v - x[q];
    if i > 0 {
        neighbour(p - 1);
    }
    if i + 1 < nx {
        neighbour(p + 1);
    }
    if j > 0 {
        neighbour(p - nx);
    }
    if j + 1 < ny {
        neighbour(p + nx);
    }
    if k > 0 {
        neighbour(p - slice);
    }
    if k + 1 < nz {
        neighbour(p + slice);
    }
    sum
}

/// The factor by which isotropic shrinkage by `threshold` scales the vector (a, b, c).
#[inline]
pub(crate) fn shrink_factor(a: f32, b: f32, c: f32, threshold: f32) -> f32 {
    let norm = (a * a + b * b + c * c).sqrt();
    if norm > threshold {
        1.0 - threshold / norm
    } else {
        0.0
    }
}

/// `out = DᵀD x`, the (negative, Neumann) 7-point Laplacian, without forming `D x`.
pub fn laplacian(shape: [usize; 3], x: &[f32], out: &mut [f32]) {
    let [nx, ny, _] = shape;
    out.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, out)| {
            for j in 0..ny {
                for i in 0..nx {
                    out[j * nx + i] = laplacian_at(shape, x, i, j, k);
                }
            }
        });
}

/// Isotropic shrinkage in place: each voxel's gradient vector `(gx, gy, gz)` is shortened
/// by `threshold` (to zero if shorter), the proximal map of `threshold · Σ |∇x|`.
pub fn shrink_isotropic(g: &mut [f32], threshold: f32) {
    let n = g.len() / 3;
    let (gx, rest) = g.split_at_mut(n);
    let (gy, gz) = rest.split_at_mut(n);
    gx.par_chunks_mut(1 << 14)
        .zip(gy.par_chunks_mut(1 << 14))
        .zip(gz.par_chunks_mut(1 << 14))
        .for_each(|((gx, gy), gz)| {
            for ((a, b), c) in gx.iter_mut().zip(gy.iter_mut()).zip(gz.iter_mut()) {
                let factor = shrink_factor(*a, *b, *c, threshold);
                *a *= factor;
                *b *= factor;
                *c *= factor;
            }
        });
}

/// `Σ |∇x|`, the isotropic total variation (f64).
pub fn total_variation(shape: [usize; 3], x: &[f32]) -> f64 {
    let mut g = vec![0.0f32; 3 * x.len()];
    gradient(shape, x, &mut g);
    let n = x.len();
    (0..n)
        .into_par_iter()
        .map(|p| {
            let (a, b, c) = (g[p] as f64, g[n + p] as f64, g[2 * n + p] as f64);
            (a * a + b * b + c * c).sqrt()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    #[test]
    fn adjoint_identity_and_laplacian() {
        let shape = [5, 4, 3];
        let n = 60;
        let x = pseudo_random(n, 1);
        let g = pseudo_random(3 * n, 2);
        let mut dx = vec![0.0; 3 * n];
        gradient(shape, &x, &mut dx);
        let mut dtg = vec![0.0; n];
        gradient_adjoint(shape, &g, &mut dtg);
        // <Dx, g> = <x, Dᵀg> for all x and g.
        let lhs: f64 = dx.iter().zip(&g).map(|(a, b)| (a * b) as f64).sum();
        let rhs: f64 = x.iter().zip(&dtg).map(|(a, b)| (a * b) as f64).sum();
        assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
        // DᵀD computed directly equals Dᵀ applied to D x; constants lie in its kernel.
        let mut dtdx = vec![0.0; n];
        gradient_adjoint(shape, &dx, &mut dtdx);
        let mut lap = vec![0.0; n];
        laplacian(shape, &x, &mut lap);
        for (a, b) in lap.iter().zip(&dtdx) {
            assert!((a - b).abs() < 1e-5);
        }
        laplacian(shape, &[1.0; 60], &mut lap);
        assert!(lap.iter().all(|&v| v.abs() < 1e-6));
    }

    #[test]
    fn shrinkage_shortens_gradient_vectors() {
        let mut g = vec![3.0, 0.1, 4.0, 0.0, 0.0, 0.0];
        shrink_isotropic(&mut g, 1.0);
        // (3, 4) of length 5 becomes (2.4, 3.2) of length 4; (0.1, 0) vanishes.
        assert!((g[0] - 2.4).abs() < 1e-6 && (g[2] - 3.2).abs() < 1e-6);
        assert_eq!(g[1], 0.0);
        let step = [0.0f32, 0.0, 1.0, 1.0];
        assert!((total_variation([4, 1, 1], &step) - 1.0).abs() < 1e-9);
    }
}

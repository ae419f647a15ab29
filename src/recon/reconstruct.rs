//! One call from frames to volume: build the projector, run the chosen solver, wrap the
//! result on its grid. The CLI's `reconstruct` and the demo both use it.

use super::{conjugate_gradient, projected_gradient, IterationReport, JosephProjector};
use super::{LinearOperator, SolverOptions};
use crate::error::{Error, Result};
use crate::geometry::{ProjectionGeometry, Volume, VolumeGrid};

/// Which solver [`reconstruct`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// CGLS on the Tikhonov-regularised weighted least-squares problem.
    #[default]
    ConjugateGradient,
    /// Projected gradient on the same problem with `x >= 0`.
    NonNegative,
}

/// Options of [`reconstruct`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReconstructOptions {
    /// The solver.
    pub solver: SolverKind,
    /// Iterations, tolerance and λ.
    pub solver_options: SolverOptions,
    /// Optional per-ray weights W (one per projection value, >= 0).
    pub weights: Option<Vec<f32>>,
}

/// Reconstructs attenuation per mm on `grid` from line integrals `projections` (f32,
/// frame-major, then row, then column) taken with `geometries`, on the current rayon pool.
pub fn reconstruct(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: &[f32],
    options: &ReconstructOptions,
) -> Result<Volume> {
    Ok(reconstruct_with_progress(geometries, grid, projections, options, &mut |_| {})?.0)
}

/// [`reconstruct`] with a callback per iteration; also returns the residual history.
pub fn reconstruct_with_progress(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: &[f32],
    options: &ReconstructOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<(Volume, Vec<IterationReport>)> {
    let projector = JosephProjector::new(geometries, grid)?;
    if projections.len() != projector.range_len() {
        return Err(Error::invalid(format!(
            "reconstruct: {} projection values for {} frames with {} pixels in all",
            projections.len(),
            geometries.len(),
            projector.range_len()
        )));
    }
    let weights = options.weights.as_deref();
    let solution = match options.solver {
        SolverKind::ConjugateGradient => conjugate_gradient(
            &projector,
            projections,
            weights,
            &options.solver_options,
            on_iteration,
        )?,
        SolverKind::NonNegative => projected_gradient(
            &projector,
            projections,
            weights,
            &options.solver_options,
            on_iteration,
        )?,
    };
    Ok((
        Volume {
            grid,
            data: solution.x,
        },
        solution.history,
    ))
}

/// Bytes a reconstruction holds at its peak, whatever the thread count: the solver's
/// volume-sized vectors (3), the projector's scratch ([`JosephProjector::scratch_bytes`]:
/// two padded volumes and the back projection's plan of the `detector_rows` of all
/// frames), and the projection-sized vectors (the data plus the solver's 2, or 3 for the
/// non-negative solver):
/// `4 · (3 n_x n_y n_z + 2 (n_x + 2)(n_y + 2)(n_z + 2) + k · pixels) + 24 · rows` bytes,
/// k = 3 (CG) or 4.
pub fn memory_needed_bytes(
    grid: &VolumeGrid,
    projection_values: usize,
    detector_rows: usize,
    solver: SolverKind,
) -> u128 {
    let projection = projection_values as u128 * 4;
    let range_vectors = match solver {
        SolverKind::ConjugateGradient => 3,
        SolverKind::NonNegative => 4,
    };
    grid.bytes() * 3
        + JosephProjector::scratch_bytes(grid, detector_rows)
        + projection * range_vectors
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{BeamKind, Detector, Setup};
    use crate::recon::circular_geometries;
    use nalgebra::{Point3, Vector3};

    /// An axis-aligned ellipsoid of constant attenuation (per mm).
    struct Ellipsoid {
        centre_mm: [f64; 3],
        semi_axes_mm: [f64; 3],
        attenuation: f64,
    }

    /// Exact chord length (mm) of the ray `start + s * dir` (dir unit) through `e`.
    fn chord_mm(e: &Ellipsoid, start: Point3<f64>, dir: Vector3<f64>) -> f64 {
        let q0 = Vector3::from_fn(|i, _| (start[i] - e.centre_mm[i]) / e.semi_axes_mm[i]);
        let q1 = Vector3::from_fn(|i, _| dir[i] / e.semi_axes_mm[i]);
        let (a, b, c) = (q1.dot(&q1), q0.dot(&q1), q0.dot(&q0) - 1.0);
        let disc = b * b - a * c;
        if disc <= 0.0 {
            0.0
        } else {
            2.0 * disc.sqrt() / a
        }
    }

    fn phantom() -> Vec<Ellipsoid> {
        vec![
            Ellipsoid {
                centre_mm: [0.0, 0.0, 0.0],
                semi_axes_mm: [6.5, 5.5, 7.0],
                attenuation: 0.02,
            },
            Ellipsoid {
                centre_mm: [2.0, -1.0, 1.5],
                semi_axes_mm: [2.0, 2.5, 3.0],
                attenuation: 0.03,
            },
            Ellipsoid {
                centre_mm: [-2.5, 1.5, -2.0],
                semi_axes_mm: [1.5, 1.5, 2.0],
                attenuation: -0.015,
            },
        ]
    }

    /// The phantom sampled at 3³ points per voxel.
    fn voxelised(grid: &VolumeGrid, phantom: &[Ellipsoid]) -> Vec<f32> {
        let mut data = vec![0.0f32; grid.len()];
        let sub = 3;
        for k in 0..grid.size[2] {
            for j in 0..grid.size[1] {
                for i in 0..grid.size[0] {
                    let c = grid.voxel_centre_mm(i, j, k);
                    let mut sum = 0.0;
                    for s in 0..sub * sub * sub {
                        let off = |n: usize, a: usize| {
                            ((n as f64 + 0.5) / sub as f64 - 0.5) * grid.voxel_mm[a]
                        };
                        let p = c + Vector3::new(
                            off(s % sub, 0),
                            off(s / sub % sub, 1),
                            off(s / sub / sub, 2),
                        );
                        for e in phantom {
                            let r2: f64 = (0..3)
                                .map(|a| ((p[a] - e.centre_mm[a]) / e.semi_axes_mm[a]).powi(2))
                                .sum();
                            if r2 <= 1.0 {
                                sum += e.attenuation;
                            }
                        }
                    }
                    data[grid.index(i, j, k)] = (sum / (sub * sub * sub) as f64) as f32;
                }
            }
        }
        data
    }

    fn rmse(a: &[f32], b: &[f32]) -> f64 {
        let s: f64 = a
            .iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
            .sum();
        (s / a.len() as f64).sqrt()
    }

    #[test]
    fn ellipsoid_phantom_from_exact_line_integrals() {
        let setup = Setup {
            sdd_mm: 2160.0,
            detector: Detector {
                cols: 48,
                rows: 48,
                pixel_mm: [2.7, 2.7],
                principal_px: [23.5, 23.5],
            },
            robot: None,
            obstacles: Vec::new(),
        };
        let geometries = circular_geometries(&setup, 48, 400.0, BeamKind::Cone);
        let grid = VolumeGrid::centred([32, 32, 32], 0.5, [0.0; 3]).unwrap();
        let phantom = phantom();
        // Exact line integrals, independent of the Joseph projector (no inverse crime).
        let mut projections = Vec::new();
        for g in &geometries {
            for row in 0..g.rows {
                for col in 0..g.cols {
                    let (start, dir) = g.ray(col as f64, row as f64);
                    let value: f64 = phantom
                        .iter()
                        .map(|e| e.attenuation * chord_mm(e, start, dir))
                        .sum();
                    projections.push(value as f32);
                }
            }
        }
        let options = ReconstructOptions {
            solver_options: SolverOptions {
                iterations: 30,
                tolerance: 0.0,
                lambda: 0.0,
            },
            ..ReconstructOptions::default()
        };
        let (volume, history) =
            reconstruct_with_progress(&geometries, grid, &projections, &options, &mut |_| {})
                .unwrap();
        let truth = voxelised(&grid, &phantom);
        let error = rmse(&volume.data, &truth);
        let scale = rmse(&truth, &vec![0.0; truth.len()]);
        // Stated accuracy after 30 CG iterations: RMSE below 0.0021 per mm (measured
        // 0.0018, i.e. 16 % of the truth's RMS value of 0.0113 per mm; the residue is
        // edge blur and ringing at the 0.5 mm voxel edges).
        assert!(
            error < 0.0021,
            "RMSE {error:.5} per mm (truth RMS {scale:.5})"
        );
        for pair in history.windows(2) {
            assert!(
                pair[1].residual_norm < pair[0].residual_norm,
                "residual rose at iteration {}: {:?}",
                pair[1].iteration,
                pair
            );
        }

        let nonneg = ReconstructOptions {
            solver: SolverKind::NonNegative,
            ..options.clone()
        };
        let positive = reconstruct(&geometries, grid, &projections, &nonneg).unwrap();
        assert!(positive.data.iter().all(|&v| v >= 0.0));
        let error = rmse(&positive.data, &truth);
        // Measured 0.0012 per mm: the bound damps the edge ringing.
        assert!(error < 0.0015, "non-negative RMSE {error:.5} per mm");
    }
}

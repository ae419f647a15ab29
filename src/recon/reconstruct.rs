//! One call from frames to volume: build the projector, choose the parameters the data
//! call for, run the chosen solver, wrap the result on its grid. The CLI's `reconstruct`
//! and the demo both use it.
//!
//! The default is TV-regularised non-negative weighted least squares ([`super::tv`]) whose
//! weight μ follows a law measured on analytic phantoms: `μ = 3 √h · σ^¼ · (0.0064 s)^¾`,
//! with σ the noise of the weighted data (estimated from the line integrals, or 1 when the
//! weights are the counts' inverse variances), s the data's scale (99th percentile of the
//! line integrals, in the weighted data's units) and `h = voxel · mean(AᵀW1)` the data
//! term's curvature per voxel over the well-seen voxels. √h makes a voxel-sized bump cost
//! the same in TV as in misfit at any voxel size, detector and frame count; σ and s enter
//! with the powers that put the automatic weight within 1 dB of the best fixed one from
//! σ 0.002 to 0.03 on near-circular and full-sphere scans (a weight in proportion to σ
//! over-smoothed by 8 dB at σ 0.02), and μ scales with the data as the objective does.
//! The CG-step budget is part of the regularisation: more steps fit more noise.

use super::fdk::{fdk, CircleFit};
use super::tv::{total_variation, TvOptions};
use super::{conjugate_gradient, projected_gradient, IterationReport, JosephProjector};
use super::{LinearOperator, SolverOptions};
use crate::error::{Error, Result};
use crate::geometry::{ProjectionGeometry, Volume, VolumeGrid};

/// Which solver [`reconstruct`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// TV-regularised non-negative least squares by ADMM, parameters from the noise.
    #[default]
    TotalVariation,
    /// CGLS on the Tikhonov (λ, γ) regularised weighted least-squares problem.
    ConjugateGradient,
    /// Projected gradient on the λ problem with `x >= 0`.
    NonNegative,
    /// Feldkamp filtered back projection (near-circular cone-beam scans only).
    Fdk,
}

impl SolverKind {
    /// The iterations this solver runs by default: 50 CG iterations (the paper's), or
    /// the TV solver's budget of CG steps that, with its set-up, takes about as long.
    pub fn default_iterations(self) -> usize {
        match self {
            SolverKind::TotalVariation => TV_STEPS,
            _ => 50,
        }
    }
}

/// The TV solver's default budget of CG steps, its steps per ADMM update, the factor on
/// the weight μ, the noise's share of μ's scale (its power), the fraction of the data's
/// scale that takes the rest, and the penalty ρ as a multiple of the curvature h. Fitted on
/// the walnut's analytic line integrals: 48³ with 60 frames at σ 0.002–0.03, checked at
/// 128³ with 180 frames at σ 0.005 (B1), near-circular and full-sphere scans.
const TV_STEPS: usize = 40;
const TV_INNER_STEPS: usize = 4;
const TV_MU_FACTOR: f64 = 3.0;
const TV_NOISE_SHARE: f64 = 0.25;
const TV_SIGNAL_FRACTION: f64 = 0.0064;
const TV_RHO_FACTOR: f64 = 1.0;

/// Options of [`reconstruct`].
#[derive(Debug, Clone, PartialEq)]
pub struct ReconstructOptions {
    /// The solver.
    pub solver: SolverKind,
    /// Iterations, tolerance, λ and γ (the volume shape is filled in from the grid).
    pub solver_options: SolverOptions,
    /// The TV weight as a multiple of the automatic one (1 = the automatic choice).
    pub tv_weight: f64,
    /// Whether the TV solver starts from an FDK volume when the scan is near-circular.
    pub fdk_start: bool,
    /// Optional per-ray weights W (one per projection value, >= 0): the inverse variances
    /// (the counts) for the statistically weighted problem.
    pub weights: Option<Vec<f32>>,
}

impl Default for ReconstructOptions {
    fn default() -> Self {
        ReconstructOptions {
            solver: SolverKind::default(),
            solver_options: SolverOptions {
                iterations: TV_STEPS,
                ..SolverOptions::default()
            },
            tv_weight: 1.0,
            fdk_start: true,
            weights: None,
        }
    }
}

/// What was chosen, and why, for the summary and the volume's sidecar.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Choice {
    /// The method ("tv", "cg", "nonneg", "fdk").
    pub method: String,
    /// Named parameters (λ, γ, μ, ρ, iterations, σ, ...).
    pub parameters: Vec<(String, f64)>,
    /// Sentences saying where each choice came from.
    pub reasons: Vec<String>,
}

impl Choice {
    fn new(method: &str) -> Choice {
        Choice {
            method: method.into(),
            parameters: Vec::new(),
            reasons: Vec::new(),
        }
    }

    fn set(&mut self, name: &str, value: f64) {
        self.parameters.push((name.into(), value));
    }

    /// One line: the method and its parameters.
    pub fn summary(&self) -> String {
        let params: Vec<String> = self
            .parameters
            .iter()
            .map(|(k, v)| format!("{k} {v:.4e}"))
            .collect();
        format!("{} ({})", self.method, params.join(", "))
    }
}

/// A reconstruction: the volume, the per-iteration history and what was chosen.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// The volume (attenuation per mm).
    pub volume: Volume,
    /// One report per iteration (empty for FDK).
    pub history: Vec<IterationReport>,
    /// The method and parameters used, with their reasons.
    pub choice: Choice,
}

/// Reconstructs attenuation per mm on `grid` from line integrals `projections` (f32,
/// frame-major, then row, then column) taken with `geometries`, on the current rayon pool.
pub fn reconstruct(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: &[f32],
    options: &ReconstructOptions,
) -> Result<Volume> {
    Ok(reconstruct_with_progress(geometries, grid, projections, options, &mut |_| {})?.volume)
}

/// The curvature scale `h = voxel · mean(AᵀW1)` over voxels seen at least half as much
/// as the best-seen one.
fn curvature_per_voxel(projector: &JosephProjector, weights: Option<&[f32]>, voxel_mm: f64) -> f64 {
    let ones;
    let w = match weights {
        Some(w) => w,
        None => {
            ones = vec![1.0f32; projector.range_len()];
            &ones
        }
    };
    let mut seen = vec![0.0f32; projector.domain_len()];
    projector.adjoint(w, &mut seen);
    let best = seen.iter().copied().fold(0.0f32, f32::max);
    let (sum, count) = seen
        .iter()
        .filter(|&&v| v >= 0.5 * best)
        .fold((0.0f64, 0usize), |(s, c), &v| (s + v as f64, c + 1));
    if count == 0 {
        0.0
    } else {
        voxel_mm * sum / count as f64
    }
}

/// The noise scale of the weighted data term: 1 when weights (inverse variances) are
/// given, else σ estimated from the line integrals.
fn noise_scale(
    geometries: &[ProjectionGeometry],
    projections: &[f32],
    weights: Option<&[f32]>,
    choice: &mut Choice,
) -> Result<f64> {
    if weights.is_some() {
        choice.reasons.push(
            "noise: the weights are the counts, the inverse variances of the line integrals \
             (Poisson), so the weighted residual is in units of its standard deviation"
                .into(),
        );
        return Ok(1.0);
    }
    let g = &geometries[0];
    let sigma = super::noise::line_integral_sigma(projections, g.cols, g.rows);
    let largest = projections.iter().fold(0.0f32, |m, &v| m.max(v.abs())) as f64;
    let floor = NOISE_FLOOR * largest;
    if sigma.is_nan() || sigma < floor {
        if floor <= 0.0 {
            return Err(Error::invalid(
                "reconstruct: the projections are all zero; there is nothing to reconstruct",
            ));
        }
        choice.set("sigma", floor);
        choice.reasons.push(format!(
            "noise: none measurable (σ estimate {sigma:.3e}); the TV weight is scaled to a \
             floor of {NOISE_FLOOR:e} × the largest line integral, {floor:.3e}"
        ));
        return Ok(floor);
    }
    choice.set("sigma", sigma);
    choice.reasons.push(format!(
        "noise: σ = {sigma:.3e} per line integral, from the median absolute second \
         difference of the projections"
    ));
    Ok(sigma)
}

/// The smallest noise level the TV weight is scaled to, relative to the largest line
/// integral (noise-free simulations still get a light TV weight).
const NOISE_FLOOR: f64 = 1e-4;

/// The line-integral scale of the (weighted) data: the 99th percentile of |b| (robust to a
/// few hot pixels, and set by the densest paths through the sample), times √(mean W) when
/// weighted so that it is in the same units as the weighted residual.
fn signal_scale(projections: &[f32], weights: Option<&[f32]>) -> f64 {
    // A fixed stride keeps the percentile's input to about a million values.
    let stride = projections.len().div_ceil(1 << 20).max(1);
    let mut values: Vec<f32> = projections
        .iter()
        .step_by(stride)
        .map(|v| v.abs())
        .collect();
    if values.is_empty() {
        return 0.0;
    }
    let at = (values.len() - 1) * 99 / 100;
    let (_, high, _) = values.select_nth_unstable_by(at, f32::total_cmp);
    let root_mean_weight = weights.map_or(1.0, |w| {
        (w.iter().map(|&v| v as f64).sum::<f64>() / w.len().max(1) as f64).sqrt()
    });
    *high as f64 * root_mean_weight
}

/// [`reconstruct`] with a callback per iteration; also returns the history and the
/// choice of parameters.
pub fn reconstruct_with_progress(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: &[f32],
    options: &ReconstructOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<Reconstruction> {
    if geometries.is_empty() {
        return Err(Error::invalid("reconstruct: no frames"));
    }
    if options.solver == SolverKind::Fdk {
        let (volume, circle) = fdk(geometries, grid, projections)?;
        let mut choice = Choice::new("fdk");
        describe_circle(&circle, &mut choice)?;
        return Ok(Reconstruction {
            volume,
            history: Vec::new(),
            choice,
        });
    }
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
    let solver_options = SolverOptions {
        volume_shape: Some(grid.size),
        ..options.solver_options
    };
    super::solver::check_options(&projector, &solver_options)?;
    let (solution, choice) = match options.solver {
        SolverKind::ConjugateGradient | SolverKind::NonNegative => {
            let cg = options.solver == SolverKind::ConjugateGradient;
            let mut choice = Choice::new(if cg { "cg" } else { "nonneg" });
            choice.set("iterations", solver_options.iterations as f64);
            choice.set("lambda", solver_options.lambda);
            choice.set("gamma", solver_options.gamma);
            choice
                .reasons
                .push("parameters: as given (the paper's Tikhonov least squares)".into());
            let solve = if cg {
                conjugate_gradient
            } else {
                projected_gradient
            };
            let solution = solve(
                &projector,
                projections,
                weights,
                &solver_options,
                on_iteration,
            )?;
            (solution, choice)
        }
        SolverKind::TotalVariation => tv_solve(
            geometries,
            grid,
            &projector,
            projections,
            options,
            on_iteration,
        )?,
        SolverKind::Fdk => unreachable!("handled above"),
    };
    Ok(Reconstruction {
        volume: Volume {
            grid,
            data: solution.x,
        },
        history: solution.history,
        choice,
    })
}

fn describe_circle(circle: &CircleFit, choice: &mut Choice) -> Result<()> {
    choice.set("circle_radius_mm", circle.radius_mm);
    choice.set("circle_plane_rms_mm", circle.plane_rms_mm);
    choice.set("circle_radius_rms_mm", circle.radius_rms_mm);
    match circle.check()? {
        Some(warning) => choice.reasons.push(format!("warning: {warning}")),
        None => choice.reasons.push(format!(
            "FDK: the sources lie on a circle of radius {:.1} mm within {:.2} mm RMS",
            circle.radius_mm,
            circle.plane_rms_mm.max(circle.radius_rms_mm)
        )),
    }
    Ok(())
}

/// The TV solve with its automatic parameters and optional FDK start.
fn tv_solve(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projector: &JosephProjector,
    projections: &[f32],
    options: &ReconstructOptions,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<(super::Solution, Choice)> {
    if !(options.tv_weight > 0.0 && options.tv_weight.is_finite()) {
        return Err(Error::invalid(format!(
            "reconstruct: the TV weight must be a finite number > 0 (got {})",
            options.tv_weight
        )));
    }
    let weights = options.weights.as_deref();
    let mut choice = Choice::new("tv");
    let noise = noise_scale(geometries, projections, weights, &mut choice)?;
    let voxel_mm = grid.voxel_mm.iter().product::<f64>().cbrt();
    let curvature = curvature_per_voxel(projector, weights, voxel_mm);
    let signal = signal_scale(projections, weights);
    let scale =
        noise.powf(TV_NOISE_SHARE) * (TV_SIGNAL_FRACTION * signal).powf(1.0 - TV_NOISE_SHARE);
    let tv = TvOptions {
        iterations: options.solver_options.iterations,
        inner_iterations: TV_INNER_STEPS,
        mu: options.tv_weight * TV_MU_FACTOR * scale * curvature.sqrt(),
        rho: TV_RHO_FACTOR * curvature,
    };
    choice.set("signal", signal);
    choice.set("mu", tv.mu);
    choice.set("rho", tv.rho);
    choice.set("tv_weight", options.tv_weight);
    choice.set("iterations", tv.iterations as f64);
    choice.reasons.push(format!(
        "TV weight: μ = {} × {TV_MU_FACTOR} × noise {noise:.3e}^{TV_NOISE_SHARE} × ({TV_SIGNAL_FRACTION} × \
         signal {signal:.3e})^{} × √h, h = {curvature:.3e} the data term's curvature per voxel \
         (the measured law: the best weight grows with the noise's fourth root, and in \
         proportion to the data's scale); ρ = {TV_RHO_FACTOR} h; {} CG steps, {TV_INNER_STEPS} \
         per ADMM update",
        options.tv_weight,
        1.0 - TV_NOISE_SHARE,
        tv.iterations
    ));
    let start = if options.fdk_start {
        match fdk(geometries, grid, projections) {
            Ok((volume, circle)) => {
                describe_circle(&circle, &mut choice)?;
                choice
                    .reasons
                    .push("start: FDK volume (the scan is near-circular)".into());
                Some(volume.data)
            }
            Err(why) => {
                choice
                    .reasons
                    .push(format!("start: zero volume (no FDK start: {why})"));
                None
            }
        }
    } else {
        None
    };
    let solution = total_variation(
        projector,
        projections,
        weights,
        grid.size,
        start,
        &tv,
        on_iteration,
    )?;
    if let Some(last) = solution.history.last() {
        // The discrepancy ratio: the misfit per ray in units of the noise (≈ 1 when the
        // data are fitted to the noise level).
        let ratio = last.residual_norm / noise / (projections.len() as f64).sqrt();
        choice.set("misfit_per_noise", ratio);
    }
    Ok((solution, choice))
}

/// Bytes a reconstruction holds at its peak, whatever the thread count and trajectory:
/// the solver's `v` volume-sized vectors, the projector's scratch
/// ([`JosephProjector::scratch_bytes`]: two padded volumes, six padded planes of each
/// for a split seam, and the plan of its
/// `plan_lines` pixel lines, at most rows plus columns per frame), and `k` projection-sized vectors (the data plus
/// the solver's own, and with `weighted` the weights and their square roots):
/// `4 · (v n_x n_y n_z + 2 (n_x + 2)(n_y + 2)(n_z + 8) + k · pixels) + 32 · plan_lines` bytes,
/// (v, k) = (3, 3) for CG (x, s, p; the data, r, q), (5, 3) with the gradient term γ
/// (`gradient_term`: DᵀDp and DᵀDx besides), (3, 4) projected gradient (x, d, trial; the
/// data, r, q, scratch), (14, 4) TV (x, AᵀWb, AᵀWAx, rhs, r, p, AᵀWAp; z and u of three
/// components each; v; the data, W½Ax, q, W½Ap), (1, 2) FDK (which takes no weights);
/// k + 2 with `weighted`.
pub fn memory_needed_bytes(
    grid: &VolumeGrid,
    projection_values: usize,
    plan_lines: usize,
    solver: SolverKind,
    weighted: bool,
    gradient_term: bool,
) -> u128 {
    let projection = projection_values as u128 * 4;
    let (volume_vectors, range_vectors) = match solver {
        SolverKind::ConjugateGradient if gradient_term => (5, 3),
        SolverKind::ConjugateGradient => (3, 3),
        SolverKind::NonNegative => (3, 4),
        SolverKind::TotalVariation => (14, 4),
        SolverKind::Fdk => (1, 2),
    };
    let weight_vectors = if weighted && solver != SolverKind::Fdk {
        2
    } else {
        0
    };
    grid.bytes() * volume_vectors
        + JosephProjector::scratch_bytes(grid, plan_lines)
        + projection * (range_vectors + weight_vectors)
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
            solver: SolverKind::ConjugateGradient,
            solver_options: SolverOptions {
                iterations: 30,
                tolerance: 0.0,
                ..SolverOptions::default()
            },
            ..ReconstructOptions::default()
        };
        let Reconstruction {
            volume, history, ..
        } = reconstruct_with_progress(&geometries, grid, &projections, &options, &mut |_| {})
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

//! Quality and time of the reconstruction methods on the B1 scan, from the walnut's exact
//! line integrals (analytic ellipsoid chords, never robct's projector) with N(0, σ²) noise:
//! `robct bench --case B1Q` (near circle) and `--case B1SQ` (full sphere) print, per
//! method, the PSNR against the phantom's partial-volume voxelisation and the wall and
//! processor seconds to solution.
//!
//! PSNR = 20 log10(0.15 / RMSE) over the holder bore (u² + v² ≤ 17.5² mm², |w| ≤ 18 mm).

use super::projector::timed;
use crate::error::Result;
use crate::geometry::{BeamKind, Detector, Pose, ProjectionGeometry, Setup, VolumeGrid};
use crate::recon::{circular_pose, reconstruct_with_progress, ReconstructOptions, SolverKind};
use crate::sim::AnalyticPhantom;
use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

/// A simulated scan of the walnut with its truth: geometries, noisy line integrals, the
/// voxelised phantom and the scored region.
#[derive(Debug, Clone)]
pub struct QualityScan {
    /// One geometry per frame.
    pub geometries: Vec<ProjectionGeometry>,
    /// The reconstruction grid.
    pub grid: VolumeGrid,
    /// Exact line integrals plus noise, frame-major.
    pub projections: Vec<f32>,
    /// The phantom's mean attenuation per voxel (4³ samples in voxels cut by a surface).
    pub truth: Vec<f32>,
    /// The voxels the PSNR is taken over.
    pub scored: Vec<bool>,
}

/// B1's lab scaled to `voxels` per axis: sdd 2160 mm, `voxels`² pixels of
/// 3.375 · 128 / `voxels` mm (0.625 · 128 / `voxels` mm at the holder, the voxel size).
pub fn b1_setup(voxels: usize) -> Setup {
    let centre = (voxels as f64 - 1.0) / 2.0;
    Setup {
        sdd_mm: 2160.0,
        detector: Detector {
            cols: voxels,
            rows: voxels,
            pixel_mm: [3.375 * 128.0 / voxels as f64; 2],
            principal_px: [centre, centre],
        },
        robot: None,
        obstacles: Vec::new(),
    }
}

/// A robot's near-circular scan: `frames` poses of the standard circle (source–holder
/// 400 mm), each tilted by a random 0.3° and shifted by a random 0.3 mm (per axis, normal),
/// seed `seed`.
pub fn near_circle_poses(frames: usize, seed: u64) -> Vec<Pose> {
    let mut rng = StdRng::seed_from_u64(seed);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let mut draw = || {
        Vector3::new(
            unit.sample(&mut rng),
            unit.sample(&mut rng),
            unit.sample(&mut rng),
        )
    };
    (0..frames)
        .map(|i| {
            let nominal = circular_pose(i as f64 * std::f64::consts::TAU / frames as f64, 400.0);
            let tilt = UnitQuaternion::from_scaled_axis(draw() * 0.3f64.to_radians());
            Pose::new(
                tilt * nominal.rotation(),
                nominal.translation_mm() + draw() * 0.3,
            )
        })
        .collect()
}

impl QualityScan {
    /// The walnut seen from `poses` in `setup`, reconstructed on a centred cube of
    /// `voxels`³ voxels of `voxel_mm`, with N(0, `sigma`²) added to each line integral.
    pub fn walnut(
        setup: &Setup,
        poses: &[Pose],
        voxels: usize,
        voxel_mm: f64,
        sigma: f64,
        seed: u64,
    ) -> Result<QualityScan> {
        let geometries: Vec<ProjectionGeometry> = poses
            .iter()
            .map(|p| ProjectionGeometry::from_pose(setup, p, BeamKind::Cone))
            .collect();
        let grid = VolumeGrid::centred([voxels; 3], voxel_mm, [0.0; 3])?;
        let walnut = AnalyticPhantom::walnut();
        let mut projections: Vec<f32> = geometries
            .par_iter()
            .flat_map_iter(|g| {
                let walnut = &walnut;
                (0..g.rows * g.cols).map(move |i| {
                    let (start, dir) = g.ray((i % g.cols) as f64, (i / g.cols) as f64);
                    walnut.line_integral(&start, &dir) as f32
                })
            })
            .collect();
        if sigma > 0.0 {
            let mut rng = StdRng::seed_from_u64(seed);
            let noise = Normal::new(0.0, sigma).map_err(|e| {
                crate::error::Error::invalid(format!("quality scan: noise σ {sigma}: {e}"))
            })?;
            for p in &mut projections {
                *p = (*p as f64 + noise.sample(&mut rng)) as f32;
            }
        }
        let truth = walnut.voxelise(&grid, 4).data;
        // The bore: the holder's interior cylinder (radius 17.5 mm, 36 mm tall).
        let scored = crate::eval::cylinder_mask(&grid, 17.5, 36.0);
        Ok(QualityScan {
            geometries,
            grid,
            projections,
            truth,
            scored,
        })
    }

    /// PSNR (dB) of `x` against the truth over the scored voxels.
    pub fn psnr(&self, x: &[f32]) -> f64 {
        let (mut sum, mut count) = (0.0, 0usize);
        for ((&a, &b), &inside) in x.iter().zip(&self.truth).zip(&self.scored) {
            if inside {
                sum += (a as f64 - b as f64).powi(2);
                count += 1;
            }
        }
        20.0 * (0.15 / (sum / count.max(1) as f64).sqrt()).log10()
    }
}

/// One method of the comparison: a name, the `robct reconstruct` flags it corresponds to
/// and its options.
#[derive(Debug, Clone)]
pub struct Method {
    /// Short name ("default", "cg 20", ...).
    pub name: String,
    /// The `robct reconstruct` flags beyond the volume's (empty for the default).
    pub flags: String,
    /// The options.
    pub options: ReconstructOptions,
}

/// What one method scored.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MethodScore {
    /// The method's name.
    pub name: String,
    /// Its `robct reconstruct` flags.
    pub flags: String,
    /// PSNR (dB); NaN where the method refused the scan.
    pub psnr_db: f64,
    /// Wall seconds to solution (projector set-up, parameter choice, solve).
    pub seconds: f64,
    /// Processor seconds (all threads); NaN where unknown.
    pub cpu_seconds: f64,
    /// The method's summary of what it chose, or why it refused.
    pub chosen: String,
}

/// The methods `robct bench --case B1Q|B1SQ` compares: the default, FDK, plain CG at 50
/// iterations (the time the default must not exceed), CG with RTK's gradient
/// regularisation (30 iterations, γ 4), and plain CG at 10 and 20 iterations (near its
/// best stopping point). More TV steps than the default's do not pay: on B1 80 steps
/// scored 39.0 dB against the default's 41.3 (the budget is part of the regularisation).
pub fn standard_methods() -> Vec<Method> {
    let cg = |iterations: usize, gamma: f64| {
        let mut options = ReconstructOptions {
            solver: SolverKind::ConjugateGradient,
            ..ReconstructOptions::default()
        };
        options.solver_options.iterations = iterations;
        options.solver_options.tolerance = 0.0;
        options.solver_options.gamma = gamma;
        options
    };
    let method = |name: &str, flags: &str, options: ReconstructOptions| Method {
        name: name.into(),
        flags: flags.into(),
        options,
    };
    vec![
        method("default", "", ReconstructOptions::default()),
        method(
            "fdk",
            "--solver fdk",
            ReconstructOptions {
                solver: SolverKind::Fdk,
                ..ReconstructOptions::default()
            },
        ),
        method("cg 50", "--solver cg", cg(50, 0.0)),
        method(
            "cg 30 + gamma 4",
            "--solver cg --iterations 30 --gamma 4",
            cg(30, 4.0),
        ),
        method("cg 10", "--solver cg --iterations 10", cg(10, 0.0)),
        method("cg 20", "--solver cg --iterations 20", cg(20, 0.0)),
    ]
}

/// Runs each method on `scan` and scores it; `on_method` hears each score as it comes.
pub fn score_methods(
    scan: &QualityScan,
    methods: &[Method],
    on_method: &mut dyn FnMut(&MethodScore),
) -> Vec<MethodScore> {
    methods
        .iter()
        .map(|m| {
            let mut outcome = None;
            let (seconds, cpu_seconds) = timed(&mut || {
                outcome = Some(reconstruct_with_progress(
                    &scan.geometries,
                    scan.grid,
                    &scan.projections,
                    &m.options,
                    &mut |_| {},
                ));
            });
            let (psnr_db, chosen) = match outcome.expect("timed ran the closure") {
                Ok(r) => (scan.psnr(&r.volume.data), r.choice.summary()),
                Err(why) => (f64::NAN, format!("refused: {why}")),
            };
            let score = MethodScore {
                name: m.name.clone(),
                flags: m.flags.clone(),
                psnr_db,
                seconds,
                cpu_seconds,
                chosen,
            };
            on_method(&score);
            score
        })
        .collect()
}

/// What B1Q or B1SQ measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct QualityReport {
    /// The trajectory in words.
    pub trajectory: &'static str,
    /// Voxels per axis.
    pub voxels: usize,
    /// Voxel size (mm).
    pub voxel_mm: f64,
    /// σ of the noise added to each line integral.
    pub noise_sigma: f64,
    /// Each method's score, in [`standard_methods`] order.
    pub methods: Vec<MethodScore>,
    /// The CPU's vector features.
    pub cpu_features: Vec<&'static str>,
}

/// σ of the noise the quality cases add to each line integral.
const QUALITY_NOISE_SIGMA: f64 = 0.005;

/// B1's reconstruction quality case on `poses` (180 views of the near circle, or of the
/// full sphere where `sphere`), at `voxels` per axis, N(0, 0.005²) noise; `on_method`
/// hears each score as it comes.
pub fn quality_case(
    sphere: bool,
    poses: &[Pose],
    voxels: usize,
    on_method: &mut dyn FnMut(&MethodScore),
) -> Result<QualityReport> {
    let voxel_mm = 0.625 * 128.0 / voxels as f64;
    let scan = QualityScan::walnut(
        &b1_setup(voxels),
        poses,
        voxels,
        voxel_mm,
        QUALITY_NOISE_SIGMA,
        5,
    )?;
    let methods = score_methods(&scan, &standard_methods(), on_method);
    Ok(QualityReport {
        trajectory: if sphere {
            "full sphere (180 Fibonacci views)"
        } else {
            "near circle (180 views, 0.3 deg / 0.3 mm wobble)"
        },
        voxels,
        voxel_mm,
        noise_sigma: QUALITY_NOISE_SIGMA,
        methods,
        cpu_features: crate::recon::cpu_features(),
    })
}

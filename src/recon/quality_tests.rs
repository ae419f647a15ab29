//! The solvers against independent truth: the walnut phantom's exact line integrals
//! (analytic ellipsoid chords, never robct's projector) with noise at lab levels, scored by
//! PSNR = 20 log10(0.15 / RMSE) over the holder's bore (u² + v² ≤ 17.5², |w| ≤ 18 mm)
//! against the phantom's partial-volume voxelisation (4³ samples per voxel).
//!
//! The scans are small (48³ voxels of 0.75 mm, 60 frames of 48² pixels) so the whole
//! module runs in seconds; the geometry keeps the paper's magnification (sdd 2160 mm,
//! source–holder 400 mm).

use super::*;
use crate::geometry::{BeamKind, Detector, Pose, ProjectionGeometry, Setup, VolumeGrid};
use crate::sim::AnalyticPhantom;
use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};

const N: usize = 48;
const FRAMES: usize = 60;
const VOXEL_MM: f64 = 0.75;

/// A scan of the walnut: geometries, noisy line integrals, the truth and the bore mask.
struct Case {
    geometries: Vec<ProjectionGeometry>,
    grid: VolumeGrid,
    truth: Vec<f32>,
    mask: Vec<bool>,
}

fn setup() -> Setup {
    // Pixels that magnify (×5.4) to the voxel size at the holder.
    Setup {
        sdd_mm: 2160.0,
        detector: Detector {
            cols: N,
            rows: N,
            pixel_mm: [VOXEL_MM * 5.4; 2],
            principal_px: [(N as f64 - 1.0) / 2.0; 2],
        },
        robot: None,
        obstacles: Vec::new(),
    }
}

/// A robot's near-circular scan (0.3° and 0.3 mm random wobble per frame) or a
/// full-sphere scan (views on a Fibonacci sphere, rolled).
fn poses(sphere: bool) -> Vec<Pose> {
    let mut rng = StdRng::seed_from_u64(11);
    let wobble = Normal::new(0.0, 1.0).unwrap();
    let mut draw = || {
        Vector3::new(
            wobble.sample(&mut rng),
            wobble.sample(&mut rng),
            wobble.sample(&mut rng),
        )
    };
    (0..FRAMES)
        .map(|i| {
            if sphere {
                let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / FRAMES as f64;
                let r = (1.0 - z * z).sqrt();
                let (s, c) = (golden * i as f64).sin_cos();
                let view = Vector3::new(r * c, r * s, z);
                let to_beam = UnitQuaternion::rotation_between(&view, &Vector3::z())
                    .unwrap_or_else(UnitQuaternion::identity);
                let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), i as f64 * 0.7);
                Pose::new(roll * to_beam, Vector3::new(0.0, 0.0, 400.0))
            } else {
                let angle = i as f64 * std::f64::consts::TAU / FRAMES as f64;
                let nominal = circular_pose(angle, 400.0);
                let tilt = UnitQuaternion::from_scaled_axis(draw() * 0.3f64.to_radians());
                Pose::new(
                    tilt * nominal.rotation(),
                    nominal.translation_mm() + draw() * 0.3,
                )
            }
        })
        .collect()
}

impl Case {
    fn new(sphere: bool) -> Case {
        let setup = setup();
        let geometries: Vec<ProjectionGeometry> = poses(sphere)
            .iter()
            .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
            .collect();
        let grid = VolumeGrid::centred([N; 3], VOXEL_MM, [0.0; 3]).unwrap();
        let truth = AnalyticPhantom::walnut().voxelise(&grid, 4).data;
        // The bore: the holder's interior cylinder (radius 17.5 mm, 36 mm tall).
        let mask = crate::eval::cylinder_mask(&grid, 17.5, 36.0);
        Case {
            geometries,
            grid,
            truth,
            mask,
        }
    }

    /// The exact line integrals of every pixel.
    fn exact(&self) -> Vec<f32> {
        let walnut = AnalyticPhantom::walnut();
        let mut out = Vec::new();
        for g in &self.geometries {
            for row in 0..g.rows {
                for col in 0..g.cols {
                    let (start, dir) = g.ray(col as f64, row as f64);
                    out.push(walnut.line_integral(&start, &dir) as f32);
                }
            }
        }
        out
    }

    /// Exact line integrals plus N(0, σ²).
    fn gaussian(&self, sigma: f64, seed: u64) -> Vec<f32> {
        let mut rng = StdRng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        self.exact()
            .iter()
            .map(|&p| (p as f64 + noise.sample(&mut rng)) as f32)
            .collect()
    }

    fn psnr(&self, x: &[f32]) -> f64 {
        let (mut sum, mut count) = (0.0, 0usize);
        for ((&a, &b), &inside) in x.iter().zip(&self.truth).zip(&self.mask) {
            if inside {
                sum += (a as f64 - b as f64).powi(2);
                count += 1;
            }
        }
        20.0 * (0.15 / (sum / count as f64).sqrt()).log10()
    }

    fn run(&self, projections: &[f32], options: &ReconstructOptions) -> (f64, Reconstruction) {
        let result = reconstruct_with_progress(
            &self.geometries,
            self.grid,
            projections,
            options,
            &mut |_| {},
        )
        .unwrap();
        (self.psnr(&result.volume.data), result)
    }
}

fn cg(iterations: usize, gamma: f64) -> ReconstructOptions {
    ReconstructOptions {
        solver: SolverKind::ConjugateGradient,
        solver_options: SolverOptions {
            iterations,
            tolerance: 0.0,
            gamma,
            ..SolverOptions::default()
        },
        ..ReconstructOptions::default()
    }
}

/// The best PSNR of plain CG over its stopping iteration (every 4th up to 24, each run
/// afresh: CG is deterministic, so run k is the k-th iterate; the peak is flat).
fn best_plain_cg(case: &Case, projections: &[f32]) -> (f64, usize) {
    (4..=24)
        .step_by(4)
        .map(|k| (case.run(projections, &cg(k, 0.0)).0, k))
        .fold((f64::MIN, 0), |a, b| if b.0 > a.0 { b } else { a })
}

#[test]
fn regularisers_beat_plain_cg_at_its_best_iteration() {
    for sphere in [false, true] {
        let case = Case::new(sphere);
        let data = case.gaussian(0.01, 5);
        let (cg_best, k) = best_plain_cg(&case, &data);
        let (gradient, _) = case.run(&data, &cg(50, 4.0));
        let (tv, result) = case.run(&data, &ReconstructOptions::default());
        let scan = if sphere { "full sphere" } else { "near circle" };
        eprintln!(
            "{scan}: plain CG best {cg_best:.2} dB (iteration {k}), CG + γ 4: {gradient:.2} dB, \
             default TV: {tv:.2} dB ({})",
            result.choice.summary()
        );
        assert!(
            gradient > cg_best + 0.5,
            "{scan}: γ {gradient:.2} vs CG {cg_best:.2}"
        );
        assert!(tv > cg_best + 1.5, "{scan}: TV {tv:.2} vs CG {cg_best:.2}");
        assert!(
            result.volume.data.iter().all(|&v| v >= 0.0),
            "TV output has negatives"
        );
    }
}

#[test]
fn automatic_tv_weight_is_within_1_db_of_the_best_on_a_grid() {
    // Three noise levels across the lab's range, both trajectories. The law was fitted on
    // this grid at σ 0.002–0.03 (both trajectories); the noise-proportional weight it
    // replaced lost 8 dB at σ 0.02 (30.8 dB automatic against 38.7 at a quarter of it).
    for (sphere, sigma) in [(false, 0.002), (true, 0.01), (false, 0.03)] {
        let case = Case::new(sphere);
        let data = case.gaussian(sigma, 9);
        let scores: Vec<(f64, f64)> = [0.5, 0.7, 1.0, 1.4, 2.0]
            .iter()
            .map(|&w| {
                let options = ReconstructOptions {
                    tv_weight: w,
                    ..ReconstructOptions::default()
                };
                (w, case.run(&data, &options).0)
            })
            .collect();
        let best = scores.iter().map(|s| s.1).fold(f64::MIN, f64::max);
        let automatic = scores[2].1;
        eprintln!("sphere {sphere}, σ {sigma}: PSNR by TV weight {scores:?}");
        assert!(
            automatic > best - 1.0,
            "sphere {sphere}, σ {sigma}: automatic {automatic:.2} dB, best {best:.2} dB"
        );
    }
}

#[test]
fn default_meets_its_stated_psnr_on_both_trajectories() {
    // The B1 property at 48³ (`robct bench --case B1Q` / `B1SQ` measure B1 itself): the
    // issue's noise, σ 0.005, and no tuning flags, on the near circle and the full sphere.
    for sphere in [false, true] {
        let case = Case::new(sphere);
        let data = case.gaussian(0.005, 17);
        let (psnr, result) = case.run(&data, &ReconstructOptions::default());
        let scan = if sphere { "full sphere" } else { "near circle" };
        eprintln!(
            "{scan}, default: {psnr:.2} dB ({})",
            result.choice.summary()
        );
        // Stated: at least 38.5 dB on both at this size.
        assert!(psnr > 38.5, "{scan}: default {psnr:.2} dB");
    }
}

#[test]
fn fdk_on_a_near_circle_reaches_stated_psnr_and_refuses_a_sphere() {
    let case = Case::new(false);
    let data = case.gaussian(0.005, 3);
    let options = ReconstructOptions {
        solver: SolverKind::Fdk,
        ..ReconstructOptions::default()
    };
    let (psnr, result) = case.run(&data, &options);
    eprintln!(
        "FDK near circle: {psnr:.2} dB ({})",
        result.choice.summary()
    );
    // Stated: at least 35 dB on this 48³ scan of 0.75 mm voxels (measured 36.0 dB).
    assert!(psnr > 35.0, "FDK {psnr:.2} dB");
    let sphere = Case::new(true);
    let err = reconstruct(
        &sphere.geometries,
        sphere.grid,
        &sphere.gaussian(0.005, 3),
        &options,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("near-circular"), "{err}");
}

#[test]
fn counts_weights_improve_a_low_dose_scan_behind_a_wedge() {
    // A wedge filter over the detector (in the flat field too, so the line integrals are
    // the walnut's alone) makes the open-beam counts fall from 1000 at the left edge to 50
    // at the right: the variance of a line integral, 1 / counts, varies twentyfold across
    // each frame, and threefold more behind the walnut's densest paths. Poisson counts of
    // the exact chords; the weights are the counts, as `robct reconstruct` takes them.
    let case = Case::new(false);
    let mut rng = StdRng::seed_from_u64(21);
    let mut weights = Vec::new();
    let data: Vec<f32> = case
        .exact()
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let col = (i % N) as f64 / (N - 1) as f64;
            let open = 1000.0 * (-(20f64.ln()) * col).exp();
            let counts = Poisson::new(open * (-p as f64).exp())
                .unwrap()
                .sample(&mut rng)
                .max(0.5);
            weights.push(counts as f32);
            -(counts / open).ln() as f32
        })
        .collect();
    let (unweighted, plain) = case.run(&data, &ReconstructOptions::default());
    let weighted_options = ReconstructOptions {
        weights: Some(weights),
        ..ReconstructOptions::default()
    };
    let (weighted, result) = case.run(&data, &weighted_options);
    eprintln!(
        "low dose behind a wedge: unweighted {unweighted:.2} dB ({}), counts-weighted \
         {weighted:.2} dB ({})",
        plain.choice.summary(),
        result.choice.summary()
    );
    assert!(
        weighted > unweighted + 0.5,
        "{weighted:.2} vs {unweighted:.2}"
    );
}

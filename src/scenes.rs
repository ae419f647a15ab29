//! Simulated calibration scenes: the scaffolding of the calibration tests and of `robct
//! bench`, kept out of the library's layers because it joins two of them — `sim` renders
//! the frames (holder spheres, PLA tube, walnut; Poisson counts with flat and dark; robot
//! placement errors), `calib` calibrates and scores them. No subcommand's result but the
//! benchmark's depends on it.

use crate::calib::camera::{increment, Camera};
use crate::calib::score::{interior_grid, pose_error, quantile};
use crate::calib::{calibrate_frame, Detections, FrameFit, FrameOptions, HolderModel};
use crate::geometry::Image;
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::sim::{AnalyticPhantom, Exposure, NoiseStream, RenderOptions, Renderer, Sample};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::sync::OnceLock;

/// How the nominal poses are laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SceneTrajectory {
    /// Upright holder turned about its axis.
    Circular,
    /// Uniformly random orientations.
    Random,
    /// Holder turned about its axis with the axis tilted by ±`tilt_deg` (sinusoidally
    /// over the turn), as a lab scans a holder it wants to refine.
    TiltedCircular { tilt_deg: f64 },
}

/// A scene's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneSpec {
    pub frames: usize,
    pub trajectory: SceneTrajectory,
    pub dose: f64,
    pub error_mm: f64,
    pub error_deg: f64,
    /// Every n-th frame is shifted sideways so that spheres fall off the detector edge.
    pub edge_shift_every: Option<usize>,
    pub seed: u64,
}

impl SceneSpec {
    pub fn default_circular(frames: usize) -> Self {
        SceneSpec {
            frames,
            trajectory: SceneTrajectory::Circular,
            dose: 20000.0,
            error_mm: 0.7,
            error_deg: 0.7,
            edge_shift_every: None,
            seed: 11,
        }
    }
}

/// One simulated frame.
pub struct SceneFrame {
    pub line_integrals: Image,
    pub nominal: Pose,
    pub truth: Pose,
}

/// The renderer of the CAD holder with the walnut inside, no blur.
pub fn renderer() -> &'static Renderer {
    static R: OnceLock<Renderer> = OnceLock::new();
    R.get_or_init(|| {
        Renderer::new(
            Some(&Holder::builtin()),
            Sample::Analytic(AnalyticPhantom::walnut()),
            RenderOptions::default(),
        )
        .expect("renderer")
    })
}

fn upright() -> Pose {
    Pose::from_rz_ry_rx(0.0, 0.0, 90f64.to_radians(), Vector3::new(0.0, 0.0, 400.0))
}

/// Nominal poses of the spec.
pub fn nominal_poses(spec: &SceneSpec) -> Vec<Pose> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed ^ 0x5eed);
    (0..spec.frames)
        .map(|k| match spec.trajectory {
            SceneTrajectory::Circular => {
                let theta = std::f64::consts::TAU * k as f64 / spec.frames as f64;
                upright().compose(&Pose::new(
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
                    Vector3::zeros(),
                ))
            }
            SceneTrajectory::TiltedCircular { tilt_deg } => {
                let turn = std::f64::consts::TAU * k as f64 / spec.frames as f64;
                let tilt = tilt_deg.to_radians() * turn.sin();
                Pose::from_rz_ry_rx(
                    0.0,
                    turn,
                    90f64.to_radians() + tilt,
                    Vector3::new(0.0, 0.0, 400.0),
                )
            }
            SceneTrajectory::Random => {
                // A uniform random rotation from a normalised Gaussian quaternion.
                let n = Normal::new(0.0, 1.0).unwrap();
                let q = nalgebra::Quaternion::new(
                    n.sample(&mut rng),
                    n.sample(&mut rng),
                    n.sample(&mut rng),
                    n.sample(&mut rng),
                );
                Pose::new(
                    UnitQuaternion::from_quaternion(q),
                    Vector3::new(0.0, 0.0, 400.0),
                )
            }
        })
        .collect()
}

/// Renders frame `k` of the spec (deterministic in the seed).
pub fn render_frame(spec: &SceneSpec, setup: &Setup, nominal: &Pose, k: usize) -> SceneFrame {
    render_frame_with(renderer(), spec, setup, nominal, k)
}

/// Renders frame `k` of the spec with `renderer` (e.g. of a holder as built, or with a
/// detector blur).
pub fn render_frame_with(
    renderer: &Renderer,
    spec: &SceneSpec,
    setup: &Setup,
    nominal: &Pose,
    k: usize,
) -> SceneFrame {
    let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed.wrapping_mul(1000) + k as u64);
    let rot = Normal::new(0.0, spec.error_deg.to_radians()).unwrap();
    let tr = Normal::new(0.0, spec.error_mm).unwrap();
    let omega = Vector3::new(
        rot.sample(&mut rng),
        rot.sample(&mut rng),
        rot.sample(&mut rng),
    );
    let delta = Vector3::new(
        tr.sample(&mut rng),
        tr.sample(&mut rng),
        tr.sample(&mut rng),
    );
    let mut nominal = *nominal;
    if spec.edge_shift_every.is_some_and(|n| k.is_multiple_of(n)) {
        // Push the holder sideways so its outer spheres leave the detector, in the nominal
        // pose too (the robot was told to go there).
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let shift = Vector3::new(side * 22.0, 0.0, 0.0);
        nominal = Pose::new(nominal.rotation(), nominal.translation_mm() + shift);
    }
    let truth = increment(&nominal, &omega, &delta);
    let exposure = Exposure {
        open_beam_counts: spec.dose,
        ..Exposure::default()
    };
    let transmission = renderer.transmission(setup, &truth).expect("render");
    let (cols, rows) = (transmission.cols, transmission.rows);
    let counts = exposure.counts(&transmission, spec.seed, NoiseStream::Frame(k as u64));
    let to_image = |v: Vec<u16>| Image {
        cols,
        rows,
        data: v.into_iter().map(|c| c as f32).collect(),
    };
    let flat = to_image(exposure.flat(cols, rows, spec.seed));
    let dark = to_image(exposure.dark(cols, rows));
    let li =
        crate::io::frames::counts_to_line_integrals(&to_image(counts), Some(&flat), Some(&dark));
    SceneFrame {
        line_integrals: li.image,
        nominal,
        truth,
    }
}

/// The outcome of calibrating a scene.
pub struct SceneResult {
    pub errors_um: Vec<f64>,
    pub fits: Vec<FrameFit>,
    pub detections: Vec<Detections>,
    pub visible: usize,
    pub detected_visible: usize,
    pub centre_errors_px: Vec<f64>,
}

impl SceneResult {
    pub fn median_um(&self) -> f64 {
        quantile(&self.errors_um, 0.5)
    }
    pub fn p95_um(&self) -> f64 {
        quantile(&self.errors_um, 0.95)
    }
    pub fn ok_worse_than(&self, limit_um: f64) -> usize {
        self.fits
            .iter()
            .zip(&self.errors_um)
            .filter(|(f, &e)| f.status.is_ok() && e > limit_um)
            .count()
    }
    pub fn detected_ratio(&self) -> f64 {
        self.detected_visible as f64 / self.visible.max(1) as f64
    }
    pub fn centre_rms_px(&self) -> f64 {
        let n = self.centre_errors_px.len().max(1) as f64;
        (self.centre_errors_px.iter().map(|e| e * e).sum::<f64>() / n).sqrt()
    }
}

/// Simulates and calibrates a scene; errors are of the pose each frame reports.
pub fn run_scene(spec: &SceneSpec, options: &FrameOptions) -> SceneResult {
    let setup = Setup::paper();
    let camera = Camera::new(&setup);
    let holder = HolderModel::new(&Holder::builtin());
    let grid = interior_grid();
    let nominals = nominal_poses(spec);
    let radius_px = holder.sphere_radius_mm * camera.px_per_mm_at(400.0);
    let mut result = SceneResult {
        errors_um: Vec::new(),
        fits: Vec::new(),
        detections: Vec::new(),
        visible: 0,
        detected_visible: 0,
        centre_errors_px: Vec::new(),
    };
    for (k, nominal) in nominals.iter().enumerate() {
        let frame = render_frame(spec, &setup, nominal, k);
        let (det, fit) = calibrate_frame(
            &frame.line_integrals,
            &camera,
            &holder,
            &frame.nominal,
            options,
        );
        // Visible: fully on the detector and clear of every other sphere's blob.
        let projected: Vec<_> = holder
            .spheres_mm
            .iter()
            .map(|p| camera.project(&frame.truth.apply(p).coords))
            .collect();
        for (i, p) in projected.iter().enumerate() {
            let clear = projected
                .iter()
                .enumerate()
                .all(|(j, o)| j == i || (o - p).norm() > 2.0 * radius_px + 1.5);
            if !clear || !camera.inside(p, radius_px + 1.0) {
                continue;
            }
            result.visible += 1;
            let nearest = det
                .spheres
                .iter()
                .map(|d| (d.col - p.x).hypot(d.row - p.y))
                .fold(f64::INFINITY, f64::min);
            if nearest < 1.0 {
                result.detected_visible += 1;
                result.centre_errors_px.push(nearest);
            }
        }
        let e = pose_error(&camera, &grid, &fit.pose, &frame.truth);
        result.errors_um.push(e.rms_displacement_mm * 1000.0);
        result.fits.push(fit);
        result.detections.push(det);
    }
    result
}

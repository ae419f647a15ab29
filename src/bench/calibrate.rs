//! `robct bench --case calibrate`: detection and fitting time per 720 × 720 frame on one
//! thread, and the accuracy of both costs on a simulated default scan; then the holder as
//! built: a 36-frame tilted circle of a holder whose spheres sit off their CAD positions,
//! calibrated with the CAD model, the holder refinement timed, and the frames scored
//! again with the refined holder.

use crate::calib::as_built::{refine_scan_holder, AsBuilt};
use crate::calib::holder_refine::HolderRefineOptions;
use crate::calib::refine::ScanFrameFit;
use crate::calib::score::{
    interior_grid, pose_error, quantile, raw_and_aligned_um, truth_in_cad_gauge,
};
use crate::calib::{detect_frame, fit_detections, FrameOptions};
use crate::calib::{Camera, Cost, Detections, FrameFit, HolderModel};
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::scenes::{
    nominal_poses, render_frame, render_frame_with, SceneFrame, SceneSpec, SceneTrajectory,
};
use crate::sim::{AnalyticPhantom, RenderOptions, Renderer, Sample};
use rayon::prelude::*;
use std::time::Instant;

/// CPU time of the calling thread (ms) from Linux's schedstat, when available: on a
/// shared machine wall time also counts other processes' turns.
fn thread_cpu_ms() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(text.split_whitespace().next()?.parse::<f64>().ok()? / 1e6)
}

/// What `robct bench --case calibrate` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CalibrateReport {
    /// The sphere-centre cost on the default circular scan.
    pub spheres: CostReport,
    /// The paper's helix cost on the same scan.
    pub helix: CostReport,
    /// The holder-as-built case ([`holder_as_built`]).
    pub holder_as_built: HolderAsBuiltReport,
}

/// One cost's time per frame (on the calling thread) and accuracy.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CostReport {
    /// Detection, wall ms per frame.
    pub detect_ms_per_frame: f64,
    /// Fitting, wall ms per frame.
    pub fit_ms_per_frame: f64,
    /// Detection, thread CPU ms per frame; null where unknown.
    pub detect_cpu_ms_per_frame: Option<f64>,
    /// Fitting, thread CPU ms per frame; null where unknown.
    pub fit_cpu_ms_per_frame: Option<f64>,
    /// Median RMS displacement of every fitted pose (whatever its status), µm.
    pub median_um: f64,
    /// Its 95th percentile, µm.
    pub p95_um: f64,
    /// Frames whose fit passed.
    pub frames_ok: usize,
    /// Frames scored.
    pub frames: usize,
}

/// The holder-as-built case, or why it could not run.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(untagged)]
pub enum HolderAsBuiltReport {
    /// The holder was refined and both holders scored.
    Scored(Box<HolderAsBuiltScores>),
    /// Why not.
    Failed {
        /// The reason.
        error: String,
    },
}

/// The holder-as-built case's refinement and both holders' scores.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HolderAsBuiltScores {
    /// Frames of the scan.
    pub frames: usize,
    /// Spread of the as-built spheres about CAD, mm per axis.
    pub sphere_sigma_mm: f64,
    /// Detector blur, px.
    pub blur_px: f64,
    /// Wall seconds of the holder refinement.
    pub refine_s: f64,
    /// Threads the refinement ran on.
    pub refine_threads: usize,
    /// Whether the refinement's result was applied.
    pub refinement_applied: bool,
    /// χ² per degree of freedom of the refinement.
    pub chi2_per_dof: f64,
    /// Median displacement of the refined spheres from CAD, mm.
    pub sphere_displacement_median_mm: f64,
    /// The frames calibrated with the CAD holder.
    pub cad_holder: FitScores,
    /// The frames calibrated again with the refined holder.
    pub refined_holder: FitScores,
}

/// Pose errors of one calibration of the holder-as-built scan, µm.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitScores {
    /// Median over every fit, whatever its status (how far off the rejected ones were).
    pub all_fits_raw_median_um: f64,
    /// Its 95th percentile.
    pub all_fits_raw_p95_um: f64,
    /// Frames whose fit passed; the scores below are over these.
    pub frames_ok: usize,
    /// Median against the truth.
    pub raw_median_um: f64,
    /// Its 95th percentile.
    pub raw_p95_um: f64,
    /// Median after the best rigid alignment to the truth.
    pub aligned_median_um: f64,
    /// Its 95th percentile.
    pub aligned_p95_um: f64,
    /// Median against the truth in the frame the CAD model pins.
    pub cad_gauge_median_um: f64,
    /// Its 95th percentile.
    pub cad_gauge_p95_um: f64,
}

/// Renders `frames` frames of the default circular scan (walnut inside, dose 20000,
/// errors 0.7 mm / 0.7°), then times detection and fitting per frame on the calling
/// thread and scores both costs; then runs [`holder_as_built`] on 36 frames.
pub fn calibrate(frames: usize) -> CalibrateReport {
    let spec = SceneSpec::default_circular(frames.max(1));
    let setup = Setup::paper();
    let scene: Vec<_> = nominal_poses(&spec)
        .iter()
        .enumerate()
        .map(|(k, n)| render_frame(&spec, &setup, n, k))
        .collect();
    let camera = Camera::new(&setup);
    let holder = HolderModel::new(&Holder::builtin());
    CalibrateReport {
        spheres: time_cost(&scene, &camera, &holder, Cost::Spheres),
        helix: time_cost(&scene, &camera, &holder, Cost::Helix),
        holder_as_built: holder_as_built(36),
    }
}

/// Detection and fitting of every frame of `scene` with `cost`, timed per frame on the
/// calling thread, and every fitted pose scored against the truth.
fn time_cost(
    scene: &[SceneFrame],
    camera: &Camera,
    holder: &HolderModel,
    cost: Cost,
) -> CostReport {
    let grid = interior_grid();
    let mut options = FrameOptions::default();
    options.fit.cost = cost;
    let (mut detect_s, mut fit_s) = (0.0, 0.0);
    let (mut detect_cpu, mut fit_cpu) = (Some(0.0), Some(0.0));
    let mut errors_um = Vec::new();
    let mut ok = 0;
    for f in scene {
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        let mut det = detect_frame(&f.line_integrals, camera, holder, &f.nominal, false);
        let (t1, c1) = (Instant::now(), thread_cpu_ms());
        let fit = fit_detections(
            &f.line_integrals,
            camera,
            holder,
            &f.nominal,
            &mut det,
            &options,
        );
        let (t2, c2) = (Instant::now(), thread_cpu_ms());
        let add = |acc: Option<f64>, a: Option<f64>, b: Option<f64>| Some(acc? + b? - a?);
        detect_cpu = add(detect_cpu, c0, c1);
        fit_cpu = add(fit_cpu, c1, c2);
        detect_s += (t1 - t0).as_secs_f64();
        fit_s += (t2 - t1).as_secs_f64();
        // The fitted pose is scored whatever the status, to show the cost's accuracy.
        errors_um
            .push(pose_error(camera, &grid, &fit.fitted, &f.truth).rms_displacement_mm * 1000.0);
        ok += usize::from(fit.status.is_ok());
    }
    let n = scene.len() as f64;
    CostReport {
        detect_ms_per_frame: 1000.0 * detect_s / n,
        fit_ms_per_frame: 1000.0 * fit_s / n,
        detect_cpu_ms_per_frame: detect_cpu.map(|c| c / n),
        fit_cpu_ms_per_frame: fit_cpu.map(|c| c / n),
        median_um: quantile(&errors_um, 0.5),
        p95_um: quantile(&errors_um, 0.95),
        frames_ok: ok,
        frames: scene.len(),
    }
}

/// Spread (mm, per axis) of the as-built sphere positions about CAD, the detector blur
/// (px) and the holder's seed of [`holder_as_built`]: a printed, hand-assembled holder.
const AS_BUILT_SIGMA_MM: f64 = 0.06;
const AS_BUILT_BLUR_PX: f64 = 0.6;
const AS_BUILT_SEED: u64 = 3;

/// Detections and fits of every frame with `holder` and `camera`.
fn calibrate_all(
    scene: &[SceneFrame],
    camera: &Camera,
    holder: &HolderModel,
    options: &FrameOptions,
) -> Vec<(Detections, FrameFit)> {
    scene
        .par_iter()
        .map(|f| {
            let mut det = detect_frame(&f.line_integrals, camera, holder, &f.nominal, false);
            let fit = fit_detections(
                &f.line_integrals,
                camera,
                holder,
                &f.nominal,
                &mut det,
                options,
            );
            (det, fit)
        })
        .collect()
}

/// The holder-as-built case: `frames` views of a ±20° tilted circle (walnut inside, dose
/// 20000, 0.6 px blur, robot errors 0.7 mm / 0.7°) of a holder whose spheres sit
/// N(0, 0.06 mm) off CAD; calibrated with the CAD model, the holder refined (timed on the
/// current pool), the frames calibrated again. Scores: raw, aligned, and against the
/// truth in the frame the CAD model pins (what the views can know).
pub fn holder_as_built(frames: usize) -> HolderAsBuiltReport {
    let failed = |error: String| HolderAsBuiltReport::Failed { error };
    let setup = Setup::paper();
    let cad_holder = Holder::builtin();
    let (built, scene) = match as_built_scene(&setup, &cad_holder, frames) {
        Ok(built_and_scene) => built_and_scene,
        Err(e) => return failed(e.to_string()),
    };
    let camera = Camera::new(&setup);
    let cad = HolderModel::new(&cad_holder);
    let options = FrameOptions::default();
    let first = calibrate_all(&scene, &camera, &cad, &options);
    let input: Vec<ScanFrameFit> = scene
        .iter()
        .zip(&first)
        .map(|(f, (det, fit))| ScanFrameFit {
            nominal: &f.nominal,
            detections: &det.spheres,
            fit,
        })
        .collect();
    let start = Instant::now();
    let outcome = refine_scan_holder(
        &camera,
        &cad,
        &input,
        &options.fit,
        &HolderRefineOptions::default(),
    );
    let refine_s = start.elapsed().as_secs_f64();
    let refined = match outcome {
        AsBuilt::Refined(refined) => refined,
        AsBuilt::NotRefined(reason) => return failed(format!("not refined: {reason}")),
    };
    let second = calibrate_all(&scene, &refined.camera, &refined.model, &options);
    let truth: Vec<Pose> = scene.iter().map(|f| f.truth).collect();
    let gauge = truth_in_cad_gauge(&cad.spheres_mm, &built.sphere_centres(), &truth);
    let displacements = refined.refinement.displacements_mm(&cad.spheres_mm);
    HolderAsBuiltReport::Scored(Box::new(HolderAsBuiltScores {
        frames: scene.len(),
        sphere_sigma_mm: AS_BUILT_SIGMA_MM,
        blur_px: AS_BUILT_BLUR_PX,
        refine_s,
        refine_threads: rayon::current_num_threads(),
        refinement_applied: refined.applied,
        chi2_per_dof: refined.refinement.chi2_per_dof,
        sphere_displacement_median_mm: quantile(&displacements, 0.5),
        cad_holder: score_fits(&camera, &first, &truth, &gauge),
        refined_holder: score_fits(&camera, &second, &truth, &gauge),
    }))
}

/// The as-built holder (`cad_holder` perturbed) and `frames` rendered views of it on the
/// tilted circle of [`holder_as_built`].
fn as_built_scene(
    setup: &Setup,
    cad_holder: &Holder,
    frames: usize,
) -> crate::error::Result<(Holder, Vec<SceneFrame>)> {
    let spec = SceneSpec {
        trajectory: SceneTrajectory::TiltedCircular { tilt_deg: 20.0 },
        seed: 7,
        ..SceneSpec::default_circular(frames.max(1))
    };
    let built = cad_holder.perturbed(AS_BUILT_SIGMA_MM, AS_BUILT_SEED)?;
    let renderer = Renderer::new(
        Some(&built),
        Sample::Analytic(AnalyticPhantom::walnut()),
        RenderOptions {
            blur_sigma_px: AS_BUILT_BLUR_PX,
            ..RenderOptions::default()
        },
    )?;
    let scene = nominal_poses(&spec)
        .par_iter()
        .enumerate()
        .map(|(k, n)| render_frame_with(&renderer, &spec, setup, n, k))
        .collect();
    Ok((built, scene))
}

/// Pose errors of `fits` against `truth` (raw, aligned) and against `gauge` (the truth
/// in the CAD model's frame), over the frames that passed; and of every fit.
fn score_fits(
    camera: &Camera,
    fits: &[(Detections, FrameFit)],
    truth: &[Pose],
    gauge: &[Pose],
) -> FitScores {
    let grid = interior_grid();
    let ok: Vec<usize> = (0..fits.len())
        .filter(|&i| fits[i].1.status.is_ok())
        .collect();
    let calibrated: Vec<Pose> = ok.iter().map(|&i| fits[i].1.pose).collect();
    let pick = |poses: &[Pose]| ok.iter().map(|&i| poses[i]).collect::<Vec<_>>();
    let (raw, aligned) = raw_and_aligned_um(camera, &grid, &calibrated, &pick(truth));
    let (in_gauge, _) = raw_and_aligned_um(camera, &grid, &calibrated, &pick(gauge));
    let all: Vec<f64> = fits
        .iter()
        .zip(truth)
        .map(|((_, f), t)| pose_error(camera, &grid, &f.fitted, t).rms_displacement_mm * 1000.0)
        .collect();
    FitScores {
        all_fits_raw_median_um: quantile(&all, 0.5),
        all_fits_raw_p95_um: quantile(&all, 0.95),
        frames_ok: ok.len(),
        raw_median_um: quantile(&raw, 0.5),
        raw_p95_um: quantile(&raw, 0.95),
        aligned_median_um: quantile(&aligned, 0.5),
        aligned_p95_um: quantile(&aligned, 0.95),
        cad_gauge_median_um: quantile(&in_gauge, 0.5),
        cad_gauge_p95_um: quantile(&in_gauge, 0.95),
    }
}

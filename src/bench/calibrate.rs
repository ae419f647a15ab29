//! `robct bench --case calibrate`: detection and fitting time per 720 × 720 frame on one
//! thread, and the accuracy of both costs on a simulated default scan; then the holder as
//! built: a 36-frame tilted circle of a holder whose spheres sit off their CAD positions,
//! calibrated with the CAD model, the holder refinement timed, and the frames scored
//! again with the refined holder.

use crate::calib::as_built::{refine_scan_holder, AsBuilt};
use crate::calib::holder_refine::HolderRefineOptions;
use crate::calib::refine::ScanFrameFit;
use crate::calib::scenes::{
    nominal_poses, render_frame, render_frame_with, SceneFrame, SceneSpec, SceneTrajectory,
};
use crate::calib::score::{
    interior_grid, pose_error, quantile, raw_and_aligned_um, truth_in_cad_gauge,
};
use crate::calib::{detect_frame, fit_detections, FrameOptions};
use crate::calib::{Camera, Cost, Detections, FrameFit, HolderModel};
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::sim::{AnalyticPhantom, RenderOptions, Renderer, Sample};
use rayon::prelude::*;
use std::time::Instant;

/// CPU time of the calling thread (ms) from Linux's schedstat, when available: on a
/// shared machine wall time also counts other processes' turns.
fn thread_cpu_ms() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(text.split_whitespace().next()?.parse::<f64>().ok()? / 1e6)
}

/// Renders `frames` frames of the default circular scan (walnut inside, dose 20000,
/// errors 0.7 mm / 0.7°), then times detection and fitting per frame on the calling
/// thread and scores both costs. Returns a JSON report.
pub fn calibrate(frames: usize) -> serde_json::Value {
    let frames = frames.max(1);
    let spec = SceneSpec::default_circular(frames);
    let setup = Setup::paper();
    let camera = Camera::new(&setup);
    let holder = HolderModel::new(&Holder::builtin());
    let grid = interior_grid();
    let scene: Vec<_> = nominal_poses(&spec)
        .iter()
        .enumerate()
        .map(|(k, n)| render_frame(&spec, &setup, n, k))
        .collect();
    let mut report = serde_json::Map::new();
    for (name, cost) in [("spheres", Cost::Spheres), ("helix", Cost::Helix)] {
        let mut options = FrameOptions::default();
        options.fit.cost = cost;
        let (mut detect_s, mut fit_s) = (0.0, 0.0);
        let (mut detect_cpu, mut fit_cpu) = (Some(0.0), Some(0.0));
        let mut errors_um = Vec::new();
        let mut ok = 0;
        for f in &scene {
            let (t0, c0) = (Instant::now(), thread_cpu_ms());
            let mut det = detect_frame(&f.line_integrals, &camera, &holder, &f.nominal, false);
            let (t1, c1) = (Instant::now(), thread_cpu_ms());
            let fit = fit_detections(
                &f.line_integrals,
                &camera,
                &holder,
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
            errors_um.push(
                pose_error(&camera, &grid, &fit.fitted, &f.truth).rms_displacement_mm * 1000.0,
            );
            ok += usize::from(fit.status.is_ok());
        }
        let n = scene.len() as f64;
        report.insert(
            name.to_string(),
            serde_json::json!({
                "detect_ms_per_frame": 1000.0 * detect_s / n,
                "fit_ms_per_frame": 1000.0 * fit_s / n,
                "detect_cpu_ms_per_frame": detect_cpu.map(|c| c / n),
                "fit_cpu_ms_per_frame": fit_cpu.map(|c| c / n),
                "median_um": quantile(&errors_um, 0.5),
                "p95_um": quantile(&errors_um, 0.95),
                "frames_ok": ok,
                "frames": scene.len(),
            }),
        );
    }
    report.insert("holder_as_built".to_string(), holder_as_built(36));
    serde_json::Value::Object(report)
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
pub fn holder_as_built(frames: usize) -> serde_json::Value {
    let spec = SceneSpec {
        trajectory: SceneTrajectory::TiltedCircular { tilt_deg: 20.0 },
        seed: 7,
        ..SceneSpec::default_circular(frames.max(1))
    };
    let setup = Setup::paper();
    let cad_holder = Holder::builtin();
    let built = match cad_holder.perturbed(AS_BUILT_SIGMA_MM, AS_BUILT_SEED) {
        Ok(b) => b,
        Err(e) => return serde_json::json!({ "error": e.to_string() }),
    };
    let renderer = match Renderer::new(
        Some(&built),
        Sample::Analytic(AnalyticPhantom::walnut()),
        RenderOptions {
            blur_sigma_px: AS_BUILT_BLUR_PX,
            ..RenderOptions::default()
        },
    ) {
        Ok(r) => r,
        Err(e) => return serde_json::json!({ "error": e.to_string() }),
    };
    let scene: Vec<SceneFrame> = nominal_poses(&spec)
        .par_iter()
        .enumerate()
        .map(|(k, n)| render_frame_with(&renderer, &spec, &setup, n, k))
        .collect();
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
    let AsBuilt::Refined(refined) = outcome else {
        let AsBuilt::NotRefined(reason) = outcome else {
            unreachable!()
        };
        return serde_json::json!({ "error": format!("not refined: {reason}") });
    };
    let second = calibrate_all(&scene, &refined.camera, &refined.model, &options);
    let truth: Vec<Pose> = scene.iter().map(|f| f.truth).collect();
    let gauge = truth_in_cad_gauge(&cad.spheres_mm, &built.sphere_centres(), &truth);
    let grid = interior_grid();
    let score = |fits: &[(Detections, FrameFit)]| {
        let ok: Vec<usize> = (0..fits.len())
            .filter(|&i| fits[i].1.status.is_ok())
            .collect();
        let calibrated: Vec<Pose> = ok.iter().map(|&i| fits[i].1.pose).collect();
        let pick = |poses: &[Pose]| ok.iter().map(|&i| poses[i]).collect::<Vec<_>>();
        let (raw, aligned) = raw_and_aligned_um(&camera, &grid, &calibrated, &pick(&truth));
        let (in_gauge, _) = raw_and_aligned_um(&camera, &grid, &calibrated, &pick(&gauge));
        let q = |v: &[f64], p: f64| quantile(v, p);
        // Every fit, whatever its status: how far off the rejected ones were.
        let all: Vec<f64> = fits
            .iter()
            .zip(&truth)
            .map(|((_, f), t)| {
                pose_error(&camera, &grid, &f.fitted, t).rms_displacement_mm * 1000.0
            })
            .collect();
        serde_json::json!({
            "all_fits_raw_median_um": q(&all, 0.5),
            "all_fits_raw_p95_um": q(&all, 0.95),
            "frames_ok": ok.len(),
            "raw_median_um": q(&raw, 0.5),
            "raw_p95_um": q(&raw, 0.95),
            "aligned_median_um": q(&aligned, 0.5),
            "aligned_p95_um": q(&aligned, 0.95),
            "cad_gauge_median_um": q(&in_gauge, 0.5),
            "cad_gauge_p95_um": q(&in_gauge, 0.95),
        })
    };
    let displacements = refined.refinement.displacements_mm(&cad.spheres_mm);
    serde_json::json!({
        "frames": scene.len(),
        "sphere_sigma_mm": AS_BUILT_SIGMA_MM,
        "blur_px": AS_BUILT_BLUR_PX,
        "refine_s": refine_s,
        "refine_threads": rayon::current_num_threads(),
        "refinement_applied": refined.applied,
        "chi2_per_dof": refined.refinement.chi2_per_dof,
        "sphere_displacement_median_mm": quantile(&displacements, 0.5),
        "cad_holder": score(&first),
        "refined_holder": score(&second),
    })
}

//! `robct calibrate`'s holder stage: the holder as built refined across the scan (on by
//! default), written as a reusable holder.json, and the score against truth.json when the
//! scan is simulated (printed only; truth never enters calibration.json).

use super::calibrate::FrameResult;
use super::calibrate::RefineArg;
use super::Context;
use crate::calib::as_built::{
    describe, refine_scan_holder, rms_gate_failures, AsBuilt, AsBuiltHolder,
};
use crate::calib::holder_refine::{DetectorRefinement, HolderRefineOptions};
use crate::calib::score::{
    interior_grid, quantile, raw_and_aligned_um, similarity_fit, truth_in_cad_gauge,
};
use crate::calib::{Camera, FitOptions, HolderModel, ScanFrameFit};
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::io::manifest::{load_truth, load_truth_holder, relative_path, CalibFrame, LoadedScan};
use crate::progress;
use anyhow::bail;
use std::path::{Path, PathBuf};

/// What the holder stage hands on when it refined and applied a holder.
pub(super) struct HolderStage {
    /// The refined model for the overlays and the detector refinement.
    pub model: HolderModel,
    /// The written holder.json.
    pub path: PathBuf,
    /// With `--refine`, the detector refined together with the holder: the setup to
    /// calibrate the frames with (refined when the change is significant) and the
    /// `detector_refinement` record.
    pub detector: Option<(Setup, serde_json::Value)>,
}

/// Refines the holder over the per-frame fits in `results`, writes it to `out` when it
/// differs from CAD (the frames are then to be calibrated again with the returned model),
/// and returns the `holder_refinement` record for calibration.json.
#[allow(clippy::too_many_arguments)]
pub(super) fn refine_holder_stage(
    ctx: &Context,
    camera: &Camera,
    detector: &[RefineArg],
    scan: &LoadedScan,
    cad: &Holder,
    input_holder: Option<&Path>,
    model: &HolderModel,
    nominals: &[Pose],
    results: &[FrameResult],
    fit: &FitOptions,
    out: &Path,
) -> anyhow::Result<(Option<HolderStage>, serde_json::Value)> {
    let fitted: Vec<usize> = (0..results.len())
        .filter(|&i| matches!(results[i], FrameResult::Fitted(..)))
        .collect();
    let input: Vec<ScanFrameFit> = fitted
        .iter()
        .filter_map(|&i| match &results[i] {
            FrameResult::Fitted(f) => Some(ScanFrameFit {
                nominal: &nominals[i],
                detections: &f.0.spheres,
                fit: &f.1,
            }),
            FrameResult::Unreadable(_) => None,
        })
        .collect();
    let options = HolderRefineOptions {
        refine_principal: detector.contains(&RefineArg::Principal),
        refine_sdd: detector.contains(&RefineArg::Sdd),
        ..HolderRefineOptions::default()
    };
    let outcome = refine_scan_holder(camera, model, &input, fit, &options);
    let built = match outcome {
        AsBuilt::NotRefined(reason) => {
            let fits: Vec<&crate::calib::FrameFit> = input.iter().map(|f| f.fit).collect();
            let gate = rms_gate_failures(&fits, fit);
            progress::info(ctx.quiet, format!("holder not refined: {reason}"));
            if gate.len() * 2 > input.len().max(1) {
                progress::info(
                    ctx.quiet,
                    format!(
                        "{} of {} frames fail the RMS gate with similar residuals (median {:.2} px): \
                         the holder probably differs from its CAD model. Refine it once with a scan of \
                         many well-spread views and pass the holder_as_built.json it writes with --holder.",
                        gate.len(),
                        input.len(),
                        quantile(&gate, 0.5)
                    ),
                );
            }
            return Ok((
                None,
                serde_json::json!({"refined": false, "reason": reason}),
            ));
        }
        AsBuilt::Refined(built) => built,
    };
    for line in describe(&model.spheres_mm, &built) {
        progress::info(ctx.quiet, line);
    }
    let r = &built.refinement;
    let displacements = r.displacements_mm(&model.spheres_mm);
    let mut record = serde_json::json!({
        "refined": true,
        "applied": built.applied,
        "frames": built.frames_used,
        "observations": r.observations,
        "iterations": r.iterations,
        "rms_before_px": r.rms_before_px,
        "rms_after_px": r.rms_after_px,
        "chi2_per_dof": r.chi2_per_dof,
        "displacement_median_mm": quantile(&displacements, 0.5),
        "displacement_max_mm": displacements.iter().copied().fold(0.0, f64::max),
    });
    if !built.applied {
        return Ok((None, record));
    }
    if let Some(input) = input_holder.filter(|p| same_file(p, out)) {
        bail!(
            "--holder-out {}: that is the holder file {} the calibration read; the refined holder must not overwrite its input",
            out.display(),
            input.display()
        );
    }
    let out_dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let as_built = cad.as_built(
        &r.spheres_mm,
        &r.spheres_std_mm,
        &relative_path(&scan.path, out_dir),
    );
    crate::io::write_json(out, &as_built)?;
    progress::info(
        ctx.quiet,
        format!("wrote the holder as built to {}", out.display()),
    );
    record["holder_as_built"] = serde_json::Value::String(out.display().to_string());
    let detector = built
        .refinement
        .detector
        .as_ref()
        .map(|d| detector_record(ctx, &scan.manifest.setup, detector, &built, d));
    Ok((
        Some(HolderStage {
            model: built.model.clone(),
            path: out.to_path_buf(),
            detector,
        }),
        record,
    ))
}

/// The setup to go on with and the `detector_refinement` record (the same fields as the
/// detector-only refinement's, plus `with_holder`) of a detector refined with the holder;
/// prints what changed.
fn detector_record(
    ctx: &Context,
    setup: &Setup,
    what: &[RefineArg],
    built: &AsBuiltHolder,
    d: &DetectorRefinement,
) -> (Setup, serde_json::Value) {
    let r = &built.refinement;
    let mut refined = setup.clone();
    refined.sdd_mm = setup.sdd_mm * d.magnification;
    refined.detector.principal_px = [d.camera.cx_px, d.camera.cy_px];
    let sdd_std_mm = d.magnification_std.map(|s| s * setup.sdd_mm);
    let mut lines = Vec::new();
    if let Some(std) = sdd_std_mm {
        lines.push(format!(
            "sdd {:.3} mm -> {:.3} ± {:.3} mm",
            setup.sdd_mm, refined.sdd_mm, std
        ));
    }
    if let Some([sx, sy]) = d.principal_std_px {
        let [bx, by] = setup.detector.principal_px;
        let [ax, ay] = refined.detector.principal_px;
        lines.push(format!(
            "principal point ({bx:.2}, {by:.2}) -> ({ax:.2} ± {sx:.2}, {ay:.2} ± {sy:.2}) px"
        ));
    }
    progress::info(
        ctx.quiet,
        format!(
            "detector refined with the holder: {}; change {:.1} σ: {}",
            lines.join(", "),
            d.change_sigma,
            if built.detector_applied {
                "applied, frames refitted"
            } else {
                "not significant, setup kept"
            }
        ),
    );
    let record = serde_json::json!({
        "refined": what.iter().map(|w| match w {
            RefineArg::Sdd => "sdd",
            RefineArg::Principal => "principal",
        }).collect::<Vec<_>>(),
        "with_holder": true,
        "applied": built.detector_applied,
        "change_sigma": d.change_sigma,
        "setup_sdd_mm": setup.sdd_mm,
        "sdd_mm": refined.sdd_mm,
        "sdd_std_mm": sdd_std_mm,
        "setup_principal_px": setup.detector.principal_px,
        "principal_px": refined.detector.principal_px,
        "principal_std_px": d.principal_std_px,
        "rms_before_px": r.rms_before_px,
        "rms_after_px": r.rms_after_px,
        "observations": r.observations,
        "iterations": r.iterations,
    });
    let setup_out = if built.detector_applied {
        refined
    } else {
        setup.clone()
    };
    (setup_out, record)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x == y,
        _ => std::path::absolute(a).ok() == std::path::absolute(b).ok(),
    }
}

/// Prints the raw and aligned pose errors (and, for a simulated holder as built, the
/// refined spheres' distance to the true ones) when the scan has a truth.json.
pub(super) fn print_truth_score(
    ctx: &Context,
    scan: &LoadedScan,
    camera: &Camera,
    frames: &[CalibFrame],
    spheres: &[nalgebra::Point3<f64>],
    cad: &Holder,
) {
    let path = scan.dir.join("truth.json");
    if ctx.quiet || !path.exists() {
        return;
    }
    let Ok(truth) = load_truth(&path) else {
        progress::info(
            ctx.quiet,
            format!("warning: {} is not readable; no score", path.display()),
        );
        return;
    };
    let (calibrated, true_poses): (Vec<Pose>, Vec<Pose>) = frames
        .iter()
        .filter(|f| f.is_ok())
        .filter_map(|f| {
            Some((
                Pose::from_json(&f.pose),
                Pose::from_json(truth.get(&f.file)?),
            ))
        })
        .unzip();
    if calibrated.is_empty() {
        return;
    }
    let (raw, aligned) = raw_and_aligned_um(camera, &interior_grid(), &calibrated, &true_poses);
    progress::info(
        ctx.quiet,
        format!(
            "against {} ({} ok frames; RMS displacement of the holder interior): raw median {:.1} µm, p95 {:.1} µm; \
             aligned (one common rigid correction removed) median {:.1} µm, p95 {:.1} µm",
            path.display(),
            calibrated.len(),
            quantile(&raw, 0.5),
            quantile(&raw, 0.95),
            quantile(&aligned, 0.5),
            quantile(&aligned, 0.95)
        ),
    );
    if let Ok(Some(t)) = load_truth_holder(&path) {
        let err = |s: &[nalgebra::Point3<f64>]| -> Vec<f64> {
            s.iter()
                .zip(&t.spheres_mm)
                .map(|(a, b)| (a.coords - nalgebra::Vector3::from(*b)).norm() * 1000.0)
                .collect()
        };
        let built: Vec<nalgebra::Point3<f64>> = t
            .spheres_mm
            .iter()
            .map(|&p| nalgebra::Point3::from(p))
            .collect();
        let cad_spheres = cad.sphere_centres();
        let gauge = truth_in_cad_gauge(&cad_spheres, &built, &true_poses);
        let grid = interior_grid();
        let (in_gauge, _) = raw_and_aligned_um(camera, &grid, &calibrated, &gauge);
        let (unknowable, _) = raw_and_aligned_um(camera, &grid, &gauge, &true_poses);
        let src: Vec<_> = cad_spheres.iter().map(|p| p.coords).collect();
        let dst: Vec<_> = built.iter().map(|p| p.coords).collect();
        let (scale, _) = similarity_fit(&src, &dst, true);
        progress::info(
            ctx.quiet,
            format!(
                "against the truth in the frame the CAD model pins (what any calibration can know): \
                 median {:.1} µm, p95 {:.1} µm; the CAD model's own error (the as-built scale differs by {:.1e}) \
                 moves every pose by {:.1} µm median",
                quantile(&in_gauge, 0.5),
                quantile(&in_gauge, 0.95),
                scale - 1.0,
                quantile(&unknowable, 0.5)
            ),
        );
        let cad_err = err(&cad_spheres);
        let used = err(spheres);
        progress::info(
            ctx.quiet,
            format!(
                "spheres vs the rendered holder as built: CAD median {:.0} µm (max {:.0}); used median {:.1} µm (max {:.1})",
                quantile(&cad_err, 0.5),
                cad_err.iter().copied().fold(0.0, f64::max),
                quantile(&used, 0.5),
                used.iter().copied().fold(0.0, f64::max)
            ),
        );
    }
}

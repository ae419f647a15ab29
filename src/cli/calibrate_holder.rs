//! `robct calibrate`'s holder stage: the holder as built refined across the scan (on by
//! default), written as a reusable holder.json, and the score against truth.json when the
//! scan is simulated (printed only; truth never enters calibration.json).

use super::Context;
use crate::calib::scan::{HolderOutcome, ScanCalibration};
use crate::calib::score::{
    interior_grid, quantile, raw_and_aligned_um, similarity_fit, truth_in_cad_gauge,
};
use crate::calib::Camera;
use crate::holder::Holder;
use crate::io::manifest::{
    load_truth, load_truth_holder, ok_poses_with_truth, relative_path, CalibFrame, LoadedScan,
};
use crate::progress;
use anyhow::bail;
use std::path::{Path, PathBuf};

/// Writes the holder as built to `out` when the calibration refined and applied one, and
/// names it in the `holder_refinement` record (relative to `calibration_dir`, where
/// calibration.json goes, so the record stays true when the folder moves); returns its
/// path. Refuses to overwrite the holder file the calibration read.
pub(super) fn write_holder_as_built(
    ctx: &Context,
    scan: &LoadedScan,
    cad: &Holder,
    input_holder: Option<&Path>,
    calibration: &mut ScanCalibration,
    (out, calibration_dir): (&Path, &Path),
) -> anyhow::Result<Option<PathBuf>> {
    let HolderOutcome::Refined(built) = &calibration.holder_outcome else {
        return Ok(None);
    };
    if !built.applied {
        return Ok(None);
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
    let r = &built.refinement;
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
    if let Some(record) = &mut calibration.holder_record {
        record.holder_as_built = Some(relative_path(out, calibration_dir));
    }
    Ok(Some(out.to_path_buf()))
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
    let (calibrated, true_poses) = ok_poses_with_truth(frames, &truth);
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

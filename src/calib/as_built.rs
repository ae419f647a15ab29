//! The holder as built, for a whole scan: which frames can teach the holder, the
//! refinement itself ([`super::holder_refine`]), whether the refined holder differs from
//! its CAD model by more than the noise, and every frame judged again with it.
//!
//! Frames are selected before the RMS gate: a frame fitted to a CAD model that is 0.1 mm
//! off fails the 0.3 px gate with ~0.5 px, yet its matches are right. Every frame is then
//! calibrated again with the refined holder, and only that fit is judged.

use super::fit::{match_nearest, project_all, usable_spheres, FitOptions, FrameFit, HolderModel};
use super::holder_refine::{
    check_support, refine_holder, HolderFrame, HolderRefineOptions, HolderRefinement,
    SphereObservation,
};
use super::refine::ScanFrameFit;
use super::Camera;
use crate::geometry::Pose;
use nalgebra::{Point3, Vector2};
use std::time::Instant;

/// The refined holder replaces the CAD model only when the sphere displacements are
/// this many times their noise (χ² per degree of freedom): a holder that matches its CAD
/// model is left as it is.
pub const SIGNIFICANT_CHI2_PER_DOF: f64 = 4.0;

/// A frame whose CAD fit has an RMS up to this (px) still teaches the holder: 0.2 mm of
/// sphere error is ~1.8 px, so the RMS of a right fit to a wrong model stays well below.
const TEACHING_RMS_PX: f64 = 2.0;

/// Gate (px) of the second pass's matches, at the first pass's poses and spheres: the
/// CAD fits' final gate of 1 px misses spheres more than ~0.1 mm off, the refined ones
/// land within a few hundredths of a pixel.
const REMATCH_GATE_PX: f64 = 2.5;

/// What the holder stage did.
#[derive(Debug, Clone)]
pub enum AsBuilt {
    /// Not refined, and why (in plain words).
    NotRefined(String),
    /// Refined.
    Refined(Box<AsBuiltHolder>),
}

/// A refined holder and the frames judged with it.
#[derive(Debug, Clone)]
pub struct AsBuiltHolder {
    /// The refinement of the last pass.
    pub refinement: HolderRefinement,
    /// Whether it differs from CAD by more than the noise (then `model` and `fits` use it).
    pub applied: bool,
    /// The holder model to calibrate the frames with (refined when applied, the input
    /// otherwise): every frame is then calibrated again with it and judged by that fit.
    pub model: HolderModel,
    /// Frames that taught the holder.
    pub frames_used: usize,
    /// Wall-clock time of the refinement and refits (s).
    pub seconds: f64,
    /// When the detector was refined with the holder: the camera the frames are to be
    /// calibrated again with — the refined one when its change is significant (then
    /// `detector_applied`), the input one otherwise — and the joint refinement's record.
    pub camera: Camera,
    /// Whether `camera` is the refined detector.
    pub detector_applied: bool,
}

/// Whether a CAD fit's matches can teach the holder: enough matches, converged near the
/// nominal pose, residuals of a model error rather than of wrong matches.
fn teaches(fit: &FrameFit, nominal: &Pose, options: &FitOptions) -> bool {
    let (angle, dist) = fit.fitted.distance_to(nominal);
    fit.matches.len() >= options.min_matches
        && fit.rms_reprojection_px <= TEACHING_RMS_PX
        && dist <= options.max_offset_mm
        && angle <= options.max_offset_rad
}

/// Frames that fail only the RMS gate (enough matches, an RMS above it).
pub fn rms_gate_failures(fits: &[&FrameFit], options: &FitOptions) -> Vec<f64> {
    fits.iter()
        .filter(|f| {
            !f.status.is_ok()
                && f.spheres_matched >= options.min_matches
                && f.rms_reprojection_px > options.max_rms_px
        })
        .map(|f| f.rms_reprojection_px)
        .collect()
}

fn holder_frames(
    holder: &HolderModel,
    frames: &[ScanFrameFit],
    fits: &[FrameFit],
    fit_options: &FitOptions,
) -> (Vec<usize>, Vec<HolderFrame>) {
    let mut used = Vec::new();
    let mut out = Vec::new();
    for (i, (f, fit)) in frames.iter().zip(fits).enumerate() {
        if !teaches(fit, f.nominal, fit_options) {
            continue;
        }
        used.push(i);
        out.push(HolderFrame {
            pose: fit.fitted,
            observations: fit
                .matches
                .iter()
                .filter(|&&(s, _)| s < holder.spheres_mm.len())
                .map(|&(sphere, det)| SphereObservation {
                    sphere,
                    uv_px: Vector2::new(f.detections[det].col, f.detections[det].row),
                })
                .collect(),
        });
    }
    (used, out)
}

/// The matches of `frames` at `poses` with the refined `spheres`: one-to-one nearest
/// detections within [`REMATCH_GATE_PX`], so that spheres the CAD fits left unmatched
/// (those furthest from their CAD position) join the second pass.
fn rematch(
    camera: &Camera,
    holder: &HolderModel,
    spheres: &[Point3<f64>],
    frames: &[ScanFrameFit],
    used: &[usize],
    poses: &[Pose],
) -> Vec<HolderFrame> {
    used.iter()
        .zip(poses)
        .map(|(&i, pose)| {
            let f = &frames[i];
            let radius_px = holder.sphere_radius_mm
                * camera.px_per_mm_at(f.nominal.translation_mm().z.max(1.0));
            let projected = project_all(camera, pose, spheres);
            let usable = usable_spheres(camera, &projected, radius_px);
            let matches = match_nearest(&projected, &usable, f.detections, REMATCH_GATE_PX);
            HolderFrame {
                pose: *pose,
                observations: matches
                    .iter()
                    .map(|&(sphere, det, _)| SphereObservation {
                        sphere,
                        uv_px: Vector2::new(f.detections[det].col, f.detections[det].row),
                    })
                    .collect(),
            }
        })
        .collect()
}

/// Refines the holder over the frames of a scan (their CAD fits in `frames`). Returns why
/// not when the scan cannot support it. The frames are then to be calibrated again with
/// the returned model (detection included: the tube-refined sphere centres depend on
/// which spheres the model matches).
pub fn refine_scan_holder(
    camera: &Camera,
    holder: &HolderModel,
    frames: &[ScanFrameFit],
    fit_options: &FitOptions,
    options: &HolderRefineOptions,
) -> AsBuilt {
    let start_time = Instant::now();
    let cad = &holder.spheres_mm;
    let cad_fits: Vec<FrameFit> = frames.iter().map(|f| f.fit.clone()).collect();
    let (used, observations) = holder_frames(holder, frames, &cad_fits, fit_options);
    if let Err(e) = check_support(&observations, options) {
        return AsBuilt::NotRefined(e.to_string());
    }
    let mut refinement = match refine_holder(camera, cad, cad, &observations, options) {
        Ok(r) => r,
        Err(e) => return AsBuilt::NotRefined(e.to_string()),
    };
    let applied = refinement.chi2_per_dof > SIGNIFICANT_CHI2_PER_DOF;
    if !applied {
        return AsBuilt::Refined(Box::new(AsBuiltHolder {
            refinement,
            applied,
            model: holder.clone(),
            frames_used: used.len(),
            seconds: start_time.elapsed().as_secs_f64(),
            camera: *camera,
            detector_applied: false,
        }));
    }
    let refined_camera = |r: &HolderRefinement| r.detector.as_ref().map_or(*camera, |d| d.camera);
    let second = rematch(
        &refined_camera(&refinement),
        holder,
        &refinement.spheres_mm,
        frames,
        &used,
        &refinement.poses,
    );
    if let Ok(r) = refine_holder(camera, cad, &refinement.spheres_mm, &second, options) {
        refinement = r;
    }
    // A detector change within the noise would only add noise to every pose (the per-frame
    // depth is known far better from the magnification): then the holder is refined
    // again with the detector held, and the joint record is kept for the report.
    let detector_applied = refinement
        .detector
        .as_ref()
        .is_some_and(|d| d.change_sigma > super::refine::SIGNIFICANT_SIGMA);
    if refinement.detector.is_some() && !detector_applied {
        let held = HolderRefineOptions {
            refine_principal: false,
            refine_sdd: false,
            ..*options
        };
        if let Ok(r) = refine_holder(camera, cad, &refinement.spheres_mm, &second, &held) {
            refinement = HolderRefinement {
                detector: refinement.detector,
                ..r
            };
        }
    }
    let final_camera = if detector_applied {
        refined_camera(&refinement)
    } else {
        *camera
    };
    let model = HolderModel {
        spheres_mm: refinement.spheres_mm.clone(),
        ..holder.clone()
    };
    AsBuilt::Refined(Box::new(AsBuiltHolder {
        refinement,
        applied,
        model,
        frames_used: used.len(),
        seconds: start_time.elapsed().as_secs_f64(),
        camera: final_camera,
        detector_applied,
    }))
}

/// Plain-words lines about a refined holder: how far it is from CAD, its largest
/// displacements with their standard deviations, and what changed for the frames.
pub fn describe(cad: &[Point3<f64>], a: &AsBuiltHolder) -> Vec<String> {
    let r = &a.refinement;
    let d = r.displacements_mm(cad);
    let mut sorted: Vec<(usize, f64)> = d
        .iter()
        .copied()
        .enumerate()
        .filter(|&(i, _)| r.refined[i])
        .collect();
    sorted.sort_by(|x, y| y.1.total_cmp(&x.1));
    let median = super::score::quantile(&sorted.iter().map(|s| s.1).collect::<Vec<_>>(), 0.5);
    let held = r.refined.iter().filter(|&&f| !f).count();
    let mut lines = vec![format!(
        "holder refinement over {} frames ({} matched spheres, {} steps, {:.2} s): RMS reprojection {:.3} -> {:.3} px",
        a.frames_used, r.observations, r.iterations, a.seconds, r.rms_before_px, r.rms_after_px
    )];
    if a.applied {
        lines.push(format!(
            "the holder as built differs from its CAD model by more than the noise ({:.0}× the noise level): \
             spheres moved by {:.0} µm median, {:.0} µm at most",
            r.chi2_per_dof.sqrt(),
            median * 1000.0,
            sorted.first().map_or(0.0, |s| s.1) * 1000.0,
        ));
        let largest: Vec<String> = sorted
            .iter()
            .take(5)
            .map(|&(i, m)| {
                let s = r.spheres_std_mm[i];
                let std = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
                format!("sphere {i} {:.0} ± {:.0} µm", m * 1000.0, std * 1000.0)
            })
            .collect();
        lines.push(format!("largest displacements: {}", largest.join(", ")));
    } else {
        lines.push(format!(
            "the holder matches its CAD model within the noise (spheres {:.1} µm median from CAD, \
             {:.1}× the noise level): CAD model kept",
            median * 1000.0,
            r.chi2_per_dof.sqrt()
        ));
    }
    if held > 0 {
        lines.push(format!(
            "{held} spheres seen in too few frames keep their CAD position"
        ));
    }
    lines
}

//! One frame from line integrals to pose: detection, then the pose fit.

use super::camera::Camera;
use super::detect::{detect_spheres, DetectOptions, Detections};
use super::fit::{fit_frame, FitOptions, FrameFit, HolderModel};
use crate::geometry::Pose;
use crate::holder::{fit_helix, Holder};
use crate::io::Image;

impl HolderModel {
    /// The model of `holder`: its sphere centres and the helix fitted through them.
    pub fn new(holder: &Holder) -> Self {
        let spheres_mm = holder.sphere_centres();
        HolderModel {
            helix: fit_helix(&spheres_mm).ok().map(|f| f.helix),
            spheres_mm,
            sphere_radius_mm: holder.sphere_radius_mm(),
        }
    }
}

/// Options of a frame's calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameOptions {
    /// Apply the paper's 5 × 5 median before detection.
    pub median: bool,
    /// The pose fit.
    pub fit: FitOptions,
}

/// Detects the spheres of one line-integral frame and fits its pose from `nominal`.
pub fn calibrate_frame(
    line_integrals: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    options: &FrameOptions,
) -> (Detections, FrameFit) {
    let detections = detect_frame(line_integrals, camera, holder, nominal, options.median);
    let fit = fit_frame(camera, holder, nominal, &detections.spheres, &options.fit);
    (detections, fit)
}

/// Detection alone, with the sphere radius expected at the nominal depth.
pub fn detect_frame(
    line_integrals: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    median: bool,
) -> Detections {
    let z = nominal.translation_mm().z.max(1.0);
    let mut options = DetectOptions::new(
        holder.sphere_radius_mm * camera.px_per_mm_at(z),
        holder.spheres_mm.len(),
    );
    options.median = median;
    detect_spheres(line_integrals, &options)
}

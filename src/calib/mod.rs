//! Calibration: per-frame holder poses from the projected spheres of the helix holder.
//!
//! The chain is [`preprocess`] (background removal on line integrals), [`detect`]
//! (candidates and a sub-pixel fit of the projected-sphere profile, [`sphere_model`]),
//! then pose fitting against the holder's sphere centres. [`scan::calibrate_scan`] runs
//! the whole scan: every frame, the holder as built ([`as_built`], [`holder_refine`]) and
//! the detector ([`refine`]).

pub mod as_built;
pub mod camera;
pub mod detect;
pub mod fit;
mod frame;
pub mod helix_cost;
pub mod holder_refine;
pub mod overlay;
pub mod preprocess;
pub mod refine;
pub mod report;
pub mod robust;
pub mod scan;
pub mod score;
pub mod sphere_model;
pub mod tube;

/// The RTK and ASTRA geometry writers live in [`crate::io::export`]; the calibration's
/// exports reach them here too.
pub use crate::io::export;
pub use camera::Camera;
pub use detect::{detect_spheres, DetectOptions, Detection, Detections};
pub use fit::{fit_frame, Cost, FitOptions, FrameFit, FrameStatus, HolderModel, PoseStd};
pub use frame::{calibrate_frame, detect_frame, fit_detections, FrameOptions};
pub use refine::{
    refine_detector, refine_scan, FrameObservations, Observation, RefineOptions, Refinement,
    ScanFrameFit,
};
pub use scan::{calibrate_scan, FittedFrame, FrameResult, ScanCalibration};
#[cfg(test)]
pub(crate) mod synthetic;

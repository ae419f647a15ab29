//! Calibration: per-frame holder poses from the projected spheres of the helix holder.
//!
//! The chain is [`preprocess`] (background removal on line integrals), [`detect`]
//! (candidates and a sub-pixel fit of the projected-sphere profile, [`sphere_model`]),
//! then pose fitting against the holder's sphere centres.

pub mod detect;
pub mod preprocess;
pub mod sphere_model;

pub use detect::{detect_spheres, DetectOptions, Detection, Detections};
#[cfg(test)]
pub(crate) mod synthetic;

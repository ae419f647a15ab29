//! robct: robot-arm X-ray CT — trajectory planning for a Franka Emika Panda, simulated
//! acquisition, per-frame pose calibration from a 50-sphere helix holder, and cone-beam
//! reconstruction with the calibrated poses.
//!
//! Layers: [`geometry`] and `io` at the bottom; `recon`, [`robot`], [`holder`], `sim`,
//! `calib`, [`scan_import`], [`projections`] on top of them; [`scenes`] (simulated calibration scenes for
//! tests and benches) joins `sim` and `calib`; [`bench`] times them; [`cli`] turns
//! command-line arguments into calls.

pub mod bench;
pub mod calib;
pub mod cli;
pub mod demo;
pub mod error;
pub mod eval;
pub mod figure;
pub mod geometry;
pub mod holder;
pub mod io;
pub mod progress;
pub mod projections;
pub mod recon;
pub mod robot;
pub mod scan_import;
pub mod scenes;
pub mod sim;

pub use error::{Error, Result};

//! Simulated acquisition: phantoms, the X-ray renderer, detector noise, the robot's
//! placement errors, and whole scans written as scan directories.
//!
//! Entry points: [`Renderer`] (one noiseless frame: [`Renderer::transmission`],
//! [`Renderer::line_integrals`]), [`Exposure::counts`] (noisy u16 counts),
//! [`PlacementModel::true_pose`], and [`simulate_scan`] (what `robct scan` does).

pub mod chord;
mod detector;
pub mod kinematic_error;
mod noise;
mod phantom;
mod placement;
mod render;
mod scan;

pub use detector::binned;
pub use kinematic_error::{KinematicError, TrueRobot};
pub use noise::{poisson, Exposure, NoiseStream};
pub use phantom::{AnalyticPhantom, Ellipsoid, Sample};
pub use placement::{PlacementModel, PoseError};
pub use render::{RenderOptions, Renderer};
pub use scan::{frame_file_name, simulate_scan, NominalFrame, ScanOutput, ScanSpec};

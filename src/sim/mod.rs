//! Simulated acquisition: phantoms, the X-ray renderer, detector noise and the robot's
//! placement errors.

pub mod bench;
pub mod chord;
mod image;
mod noise;
mod phantom;
mod render;

pub use image::Image;
pub use noise::{poisson, Exposure, NoiseStream};
pub use phantom::{AnalyticPhantom, Ellipsoid, Sample};
pub use render::{RenderOptions, Renderer};

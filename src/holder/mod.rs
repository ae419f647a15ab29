//! The calibration holder: 50 aluminium spheres along a helix on a PLA cylinder.

mod model;

pub use model::{Cylinder, Holder, HolderAttenuation};

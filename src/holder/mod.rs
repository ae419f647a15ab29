//! The calibration holder: 50 aluminium spheres along a helix on a PLA cylinder.

mod helix;
mod model;
mod stl;

pub use helix::{fit_helix, Helix, HelixFit};
pub use model::{Cylinder, Holder, HolderAttenuation};
pub use stl::{holder_mesh, write_holder_stl, GraspedBase, TriMesh};

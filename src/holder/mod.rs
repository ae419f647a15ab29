//! The calibration holder: 50 aluminium spheres along a helix on a PLA cylinder.

mod grasp;
mod helix;
mod model;
mod stl;

pub use grasp::{
    builtin_grasps, fused_grip_variant_mesh, grip_variant_mesh, holder_grasps, side_grip_box,
    write_grip_variant_stl, Grasp, GripBox, SIDE_AZIMUTHS_DEG, STEM_GRASP,
};
pub use helix::{fit_helix, Helix, HelixFit};
pub use model::{Cylinder, Holder, HolderAttenuation};
pub use stl::{holder_mesh, write_holder_stl, GraspedBase, TriMesh};

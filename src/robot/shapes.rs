//! Collision primitives shared by the robot model (link geometry from the URDF) and the
//! collision scene. All lengths in mm; poses map the shape's local frame into its parent.

use nalgebra::{Isometry3, Vector3};

/// A collision primitive in its own local frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Primitive {
    /// A capsule: the segment from -half_length to +half_length along local z, swept by a
    /// sphere of `radius_mm`.
    Capsule { half_length_mm: f64, radius_mm: f64 },
    /// A cylinder along local z, centred on the origin.
    Cylinder { half_height_mm: f64, radius_mm: f64 },
    /// A sphere centred on the origin.
    Sphere { radius_mm: f64 },
    /// A box centred on the origin.
    Cuboid { half_extents_mm: Vector3<f64> },
    /// A triangle mesh (vertices in mm, local frame).
    Mesh {
        vertices_mm: Vec<[f64; 3]>,
        triangles: Vec<[u32; 3]>,
    },
}

/// One collision shape attached to a robot link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkShape {
    /// Index of the link in the robot model's link list.
    pub link: usize,
    /// A readable name (e.g. "panda_link3" or "holder").
    pub name: String,
    /// Where the primitive sits in the link frame (mm).
    pub origin: Isometry3<f64>,
    /// The primitive.
    pub primitive: Primitive,
}

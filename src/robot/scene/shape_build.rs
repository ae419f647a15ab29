//! Building parry shapes: robct's primitives (parry's cylinder turned onto z), robot link
//! meshes (oriented when closed, with one convex hull per shell as their envelope) and STL
//! obstacle meshes.

use super::adapters::{aabb_distance, shape_distance};
use crate::error::{Error, Result};
use crate::io::stl::StlMesh;
use crate::robot::shapes::Primitive;
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Pose as PPose, Rotation, Vector};
use parry3d_f64::shape::{
    Ball, Capsule, ConvexPolyhedron, Cuboid, Cylinder, Shape, SharedShape, TriMesh, TriMeshFlags,
};
use std::path::Path;

/// One convex hull of a mesh shell, with a sphere around it (local frame) that bounds its
/// distance to anything in O(1) before GJK runs on its many vertices.
#[derive(Clone)]
pub(super) struct Hull {
    pub(super) shape: SharedShape,
    centre: Vector,
    radius_mm: f64,
}

impl Hull {
    pub(super) fn new(hull: ConvexPolyhedron) -> Hull {
        let points = hull.points();
        let lo = points
            .iter()
            .fold(Vector::splat(f64::INFINITY), |a, p| a.min(*p));
        let hi = points
            .iter()
            .fold(Vector::splat(f64::NEG_INFINITY), |a, p| a.max(*p));
        let centre = (lo + hi) * 0.5;
        let radius_mm = points
            .iter()
            .map(|p| (*p - centre).length())
            .fold(0.0, f64::max);
        Hull {
            shape: SharedShape::new(hull),
            centre,
            radius_mm,
        }
    }

    /// Distance from the hull at `pose` to a shape whose bounding box is `other_aabb` and
    /// that lies at `other_pose`: exact where it is below `needed` (and always for
    /// `needed` ≤ 0, which asks for the hull's exact distance as a tight bound), else a
    /// lower bound (the bounding sphere's distance to the box) that is ≥ `needed`.
    pub(super) fn distance_to(
        &self,
        pose: &PPose,
        other: &dyn Shape,
        other_pose: &PPose,
        other_aabb: &Aabb,
        needed: f64,
    ) -> f64 {
        let c = pose * self.centre;
        let lower = aabb_distance(other_aabb, c.to_array(), c.to_array()) - self.radius_mm;
        if needed > 0.0 && lower >= needed {
            return lower;
        }
        shape_distance(pose, &*self.shape, other_pose, other)
    }
}

pub(super) fn primitive_shape(primitive: &Primitive, what: &str) -> Result<(SharedShape, PPose)> {
    // parry's cylinder is along y; robct's primitives are along z.
    let y_to_z = PPose::from_rotation(Rotation::from_rotation_x(std::f64::consts::FRAC_PI_2));
    Ok(match primitive {
        Primitive::Capsule {
            half_length_mm,
            radius_mm,
        } => (
            SharedShape::new(Capsule::new_z(*half_length_mm, *radius_mm)),
            PPose::IDENTITY,
        ),
        Primitive::Cylinder {
            half_height_mm,
            radius_mm,
        } => (
            SharedShape::new(Cylinder::new(*half_height_mm, *radius_mm)),
            y_to_z,
        ),
        Primitive::Sphere { radius_mm } => {
            (SharedShape::new(Ball::new(*radius_mm)), PPose::IDENTITY)
        }
        Primitive::Cuboid { half_extents_mm } => (
            SharedShape::new(Cuboid::new(Vector::new(
                half_extents_mm.x,
                half_extents_mm.y,
                half_extents_mm.z,
            ))),
            PPose::IDENTITY,
        ),
        Primitive::Mesh {
            vertices_mm,
            triangles,
        } => (
            oriented_trimesh(vertices_mm, triangles, what)?,
            PPose::IDENTITY,
        ),
    })
}

/// A robot link mesh, with pseudo-normals when it is a closed oriented surface so that
/// point queries know its inside (a cloud point inside the mesh is at distance 0).
pub(super) fn oriented_trimesh(
    vertices_mm: &[[f64; 3]],
    triangles: &[[u32; 3]],
    what: &str,
) -> Result<SharedShape> {
    let vertices: Vec<Vector> = vertices_mm
        .iter()
        .map(|v| Vector::new(v[0], v[1], v[2]))
        .collect();
    match TriMesh::with_flags(vertices, triangles.to_vec(), TriMeshFlags::ORIENTED) {
        Ok(mesh) => Ok(SharedShape::new(mesh)),
        Err(_) => trimesh(vertices_mm, triangles, what),
    }
}

/// Convex hulls of the connected shells of a mesh (vertices joined by triangles). A shell
/// whose hull is degenerate (flat) is covered by no hull, and then the envelope is empty:
/// the mesh is always queried exactly.
pub(super) fn shell_hulls(vertices_mm: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<Hull> {
    let mut parent: Vec<usize> = (0..vertices_mm.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for t in triangles {
        let a = root(&mut parent, t[0] as usize);
        for &v in &t[1..] {
            let b = root(&mut parent, v as usize);
            parent[b] = a;
        }
    }
    let mut shells: std::collections::BTreeMap<usize, Vec<Vector>> = Default::default();
    let mut used = vec![false; vertices_mm.len()];
    for t in triangles {
        for &v in t {
            used[v as usize] = true;
        }
    }
    for (i, v) in vertices_mm.iter().enumerate() {
        if used[i] {
            let r = root(&mut parent, i);
            shells
                .entry(r)
                .or_default()
                .push(Vector::new(v[0], v[1], v[2]));
        }
    }
    let mut hulls = Vec::with_capacity(shells.len());
    for points in shells.values() {
        match ConvexPolyhedron::from_convex_hull(points) {
            Some(hull) => hulls.push(Hull::new(hull)),
            None => return Vec::new(),
        }
    }
    hulls
}

fn trimesh(vertices_mm: &[[f64; 3]], triangles: &[[u32; 3]], what: &str) -> Result<SharedShape> {
    let vertices = vertices_mm
        .iter()
        .map(|v| Vector::new(v[0], v[1], v[2]))
        .collect();
    TriMesh::new(vertices, triangles.to_vec())
        .map(SharedShape::new)
        .map_err(|e| Error::invalid(format!("{what}: not a usable triangle mesh: {e}")))
}

/// Reads an STL file (ascii or binary) as a triangle mesh in mm.
pub(super) fn read_stl(path: &Path, scale_to_mm: f64) -> Result<SharedShape> {
    let mesh = StlMesh::read_file(path)?.scaled([scale_to_mm; 3]);
    trimesh(&mesh.vertices, &mesh.triangles, &path.display().to_string())
}

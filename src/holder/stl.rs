//! The holder as a triangle mesh (holder frame, mm) and its binary STL, for collision
//! checks and for printing.
//!
//! Three closed, consistently outward-oriented shells (each watertight; together a
//! union, as collision checking wants):
//! - the PLA tube (inner and outer radius, height of `holder.json`), its outer wall a
//!   grid of 3° × ~1 mm quads in which one vertex per sphere is pulled in to the sphere's
//!   inner side: a pyramidal pocket (notch) centred on each sphere;
//! - a lid, a solid disc closing the tube's +w end;
//! - the grasped base: the stem the Franka Hand's fingers hold, a box from the lid's
//!   centre towards the hand, as the built-in Panda URDF's `holder_base` collision box.

use super::Holder;
use crate::error::{Error, Result};
use crate::geometry::Pose;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use std::path::Path;

/// A triangle mesh: vertices (mm, holder frame) and counter-clockwise (outward) triangles.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriMesh {
    /// Vertex positions (mm).
    pub vertices_mm: Vec<[f64; 3]>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// The part of the holder the gripper holds: a box (holder frame, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspedBase {
    /// Where the box's centre and axes sit in the holder frame.
    pub pose: Pose,
    /// Half extents of the box along its own axes (mm).
    pub half_extents_mm: Vector3<f64>,
    /// Thickness of the lid disc closing the tube's +w end (mm).
    pub lid_thickness_mm: f64,
}

impl Default for GraspedBase {
    /// The stem of the built-in Panda model (`assets/panda.urdf`, link `holder`): a
    /// 30 × 20 × 81.6 mm box at (20.4, 0, 63.33) mm, rpy (180°, 30°, 0°), whose near end
    /// meets the lid at the tube axis; lid 3 mm.
    fn default() -> Self {
        GraspedBase {
            pose: Pose::new(
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 30f64.to_radians(), 0.0),
                Vector3::new(20.4, 0.0, 63.333_836_474_405_1),
            ),
            half_extents_mm: Vector3::new(15.0, 10.0, 40.8),
            lid_thickness_mm: 3.0,
        }
    }
}

/// Angular steps of the tube walls.
const SEGMENTS: usize = 120;

impl TriMesh {
    fn push_vertex(&mut self, p: Point3<f64>) -> u32 {
        self.vertices_mm.push([p.x, p.y, p.z]);
        (self.vertices_mm.len() - 1) as u32
    }

    /// Adds quad a-b-c-d (counter-clockwise from outside) as two triangles.
    fn push_quad(&mut self, a: u32, b: u32, c: u32, d: u32) {
        self.triangles.push([a, b, c]);
        self.triangles.push([a, c, d]);
    }

    /// Binary STL bytes (f32 coordinates, mm).
    pub fn to_stl_bytes(&self) -> Result<Vec<u8>> {
        let vertex = |i: u32| {
            let v = self.vertices_mm[i as usize];
            Point3::new(v[0], v[1], v[2])
        };
        let triangles: Vec<stl_io::Triangle> = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(vertex);
                let n = (b - a).cross(&(c - a));
                let n = if n.norm() > 0.0 { n.normalize() } else { n };
                let f = |p: Point3<f64>| stl_io::Vertex::new([p.x as f32, p.y as f32, p.z as f32]);
                stl_io::Triangle {
                    normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
                    vertices: [f(a), f(b), f(c)],
                }
            })
            .collect();
        let mut bytes = Vec::new();
        stl_io::write_stl(&mut bytes, triangles.iter())
            .map_err(|e| Error::invalid(format!("cannot encode STL: {e}")))?;
        Ok(bytes)
    }
}

/// The holder mesh: tube with a pocket at every sphere, lid, grasped base.
pub fn holder_mesh(holder: &Holder, base: &GraspedBase) -> TriMesh {
    let mut mesh = TriMesh::default();
    add_notched_tube(&mut mesh, holder);
    let c = &holder.cylinder;
    let top = c.height_mm / 2.0;
    add_solid_cylinder(
        &mut mesh,
        c.outer_diameter_mm / 2.0,
        top,
        top + base.lid_thickness_mm,
    );
    add_box(&mut mesh, &base.pose, &base.half_extents_mm);
    mesh
}

/// Writes the holder mesh as binary STL to `path` (atomically).
pub fn write_holder_stl(path: &Path, holder: &Holder, base: &GraspedBase) -> Result<TriMesh> {
    let mesh = holder_mesh(holder, base);
    crate::io::atomic_write_bytes(path, &mesh.to_stl_bytes()?)?;
    Ok(mesh)
}

fn add_notched_tube(mesh: &mut TriMesh, holder: &Holder) {
    let c = &holder.cylinder;
    let (ri, ro, h) = (
        c.inner_diameter_mm / 2.0,
        c.outer_diameter_mm / 2.0,
        c.height_mm,
    );
    let rows = (h.round() as usize).max(2);
    let dtheta = 2.0 * std::f64::consts::PI / SEGMENTS as f64;
    let w_of = |j: usize| -h / 2.0 + h * j as f64 / rows as f64;
    let mut outer: Vec<Point3<f64>> = (0..=rows)
        .flat_map(|j| {
            (0..SEGMENTS).map(move |i| {
                let t = i as f64 * dtheta;
                Point3::new(ro * t.cos(), ro * t.sin(), w_of(j))
            })
        })
        .collect();
    // One pocket per sphere: the nearest interior grid vertex moves to the sphere's
    // (angle, w) at the depth of the sphere's inner side. A vertex moved within its half
    // cell keeps the grid's triangles valid; a vertex two spheres claim keeps the first.
    let mut taken = vec![false; outer.len()];
    for s in holder.sphere_centres() {
        let radial = s.x.hypot(s.y);
        if radial > ro + holder.sphere_radius_mm() || radial < ri || s.z.abs() >= h / 2.0 {
            continue;
        }
        let theta = s.y.atan2(s.x).rem_euclid(2.0 * std::f64::consts::PI);
        let i = (theta / dtheta).round() as usize % SEGMENTS;
        let j = (((s.z + h / 2.0) / h * rows as f64).round() as usize).clamp(1, rows - 1);
        let k = j * SEGMENTS + i;
        if taken[k] {
            continue;
        }
        taken[k] = true;
        let depth = (radial - holder.sphere_radius_mm()).max(ri + 0.1 * (ro - ri));
        outer[k] = Point3::new(depth * theta.cos(), depth * theta.sin(), s.z);
    }
    let base = mesh.vertices_mm.len() as u32;
    for p in &outer {
        mesh.push_vertex(*p);
    }
    let o = |i: usize, j: usize| base + (j * SEGMENTS + i % SEGMENTS) as u32;
    for j in 0..rows {
        for i in 0..SEGMENTS {
            mesh.push_quad(o(i, j), o(i + 1, j), o(i + 1, j + 1), o(i, j + 1));
        }
    }
    let inner_base = mesh.vertices_mm.len() as u32;
    for z in [-h / 2.0, h / 2.0] {
        for i in 0..SEGMENTS {
            let t = i as f64 * dtheta;
            mesh.push_vertex(Point3::new(ri * t.cos(), ri * t.sin(), z));
        }
    }
    let n = |i: usize, top: bool| inner_base + (usize::from(top) * SEGMENTS + i % SEGMENTS) as u32;
    for i in 0..SEGMENTS {
        // Inner wall faces the axis.
        mesh.push_quad(n(i, false), n(i, true), n(i + 1, true), n(i + 1, false));
        // Top ring faces +w, bottom ring −w.
        mesh.push_quad(o(i, rows), o(i + 1, rows), n(i + 1, true), n(i, true));
        mesh.push_quad(o(i, 0), n(i, false), n(i + 1, false), o(i + 1, 0));
    }
}

fn add_solid_cylinder(mesh: &mut TriMesh, radius_mm: f64, z0: f64, z1: f64) {
    let dtheta = 2.0 * std::f64::consts::PI / SEGMENTS as f64;
    let base = mesh.vertices_mm.len() as u32;
    for z in [z0, z1] {
        for i in 0..SEGMENTS {
            let t = i as f64 * dtheta;
            mesh.push_vertex(Point3::new(radius_mm * t.cos(), radius_mm * t.sin(), z));
        }
    }
    let bottom_centre = mesh.push_vertex(Point3::new(0.0, 0.0, z0));
    let top_centre = mesh.push_vertex(Point3::new(0.0, 0.0, z1));
    let v = |i: usize, top: bool| base + (usize::from(top) * SEGMENTS + i % SEGMENTS) as u32;
    for i in 0..SEGMENTS {
        mesh.push_quad(v(i, false), v(i + 1, false), v(i + 1, true), v(i, true));
        mesh.triangles
            .push([top_centre, v(i, true), v(i + 1, true)]);
        mesh.triangles
            .push([bottom_centre, v(i + 1, false), v(i, false)]);
    }
}

fn add_box(mesh: &mut TriMesh, pose: &Pose, half: &Vector3<f64>) {
    let base = mesh.vertices_mm.len() as u32;
    for k in 0..8 {
        let sign = |bit: usize| if k & bit == 0 { -1.0 } else { 1.0 };
        let local = Point3::new(sign(1) * half.x, sign(2) * half.y, sign(4) * half.z);
        mesh.push_vertex(pose.apply(&local));
    }
    // Corner k has x from bit 0, y from bit 1, z from bit 2; each face counter-clockwise
    // seen from outside.
    let faces = [
        [0, 2, 3, 1], // z−
        [4, 5, 7, 6], // z+
        [0, 1, 5, 4], // y−
        [2, 6, 7, 3], // y+
        [0, 4, 6, 2], // x−
        [1, 3, 7, 5], // x+
    ];
    for [a, b, c, d] in faces {
        mesh.push_quad(base + a, base + b, base + c, base + d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_holder_stl_is_the_generated_one() {
        // assets/holder.stl is the built-in robot's holder collision mesh (embedded in the
        // binary): it must not drift from what `robct holder --stl` writes.
        let generated = holder_mesh(&Holder::builtin(), &GraspedBase::default())
            .to_stl_bytes()
            .unwrap();
        let shipped = include_bytes!("../../assets/holder.stl");
        assert!(
            generated == shipped,
            "regenerate: robct holder --stl assets/holder.stl"
        );
    }

    #[test]
    fn holder_stl_is_closed_outward_and_small() {
        let holder = Holder::builtin();
        let mesh = holder_mesh(&holder, &GraspedBase::default());
        let bytes = mesh.to_stl_bytes().unwrap();
        assert!(bytes.len() < 1_000_000, "{} bytes", bytes.len());
        let read = stl_io::read_stl(&mut std::io::Cursor::new(bytes)).unwrap();
        read.validate().unwrap();
        // Signed volume (divergence theorem) of the union of shells: tube minus pockets,
        // plus lid and box, all counted positive because every shell faces outwards.
        let volume: f64 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Vector3::from(mesh.vertices_mm[i as usize]));
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum();
        let pi = std::f64::consts::PI;
        let tube = pi * (20.0f64.powi(2) - 17.5f64.powi(2)) * 56.0;
        let lid = pi * 400.0 * 3.0;
        let stem = 30.0 * 20.0 * 81.6;
        let polygon =
            (pi / SEGMENTS as f64).sin() * (pi / SEGMENTS as f64).cos() * SEGMENTS as f64 / pi;
        let expected = (tube + lid) * polygon + stem;
        // The 50 pockets remove about 50 × (1/3 × 2 mm² × 1.3 mm) ≈ 45 mm³.
        let pockets = expected - volume;
        assert!(
            pockets > 10.0 && pockets < 120.0,
            "volume {volume}, expected {expected}"
        );
    }

    #[test]
    fn stem_meets_the_lid_at_the_tube_axis() {
        let b = GraspedBase::default();
        let near_end = b.pose.apply(&Point3::new(0.0, 0.0, b.half_extents_mm.z));
        assert!(
            (near_end - Point3::new(0.0, 0.0, 28.0)).norm() < 1e-6,
            "{near_end}"
        );
    }
}

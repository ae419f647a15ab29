//! The holder as a triangle mesh (holder frame, mm) and its binary STL, for collision
//! checks and for printing.
//!
//! One closed, consistently outward-oriented shell (watertight: every edge has exactly two
//! faces, in opposite directions), the union a lab can 3D-print:
//! - the PLA tube (inner and outer radius, height of `holder.json`), its outer wall a
//!   grid of 3° × ~1 mm quads in which one vertex per sphere is pulled in to the sphere's
//!   inner side: a pyramidal pocket (notch) centred on each sphere;
//! - the lid, a disc of the tube's outer radius standing on the tube's +w rim, whose
//!   underside closes the bore;
//! - the grasped stem the Franka Hand's fingers hold: a box tilted towards the hand, cut
//!   by the lid's top face, so it stands on the lid and never reaches into the bore.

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
    /// 25 × 20 × 81.6 mm box at (20.4, 0, 63.33) mm, rpy (180°, 30°, 0°), whose near end
    /// meets the lid's underside at the tube axis, cut by the lid's top face (so its
    /// footprint, 21 × 20 mm, lies inside the lid); lid 3 mm.
    fn default() -> Self {
        GraspedBase {
            pose: Pose::new(
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 30f64.to_radians(), 0.0),
                Vector3::new(20.4, 0.0, 63.333_836_474_405_1),
            ),
            half_extents_mm: Vector3::new(12.5, 10.0, 40.8),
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

/// The holder mesh: tube with a pocket at every sphere, lid and stem, as one solid.
pub fn holder_mesh(holder: &Holder, base: &GraspedBase) -> TriMesh {
    let mut mesh = TriMesh::default();
    let c = &holder.cylinder;
    let top = c.height_mm / 2.0;
    let lid_top = top + base.lid_thickness_mm;
    let rim = add_notched_tube(&mut mesh, holder);
    let footprint = add_stem_above(&mut mesh, &base.pose, &base.half_extents_mm, lid_top);
    add_lid(
        &mut mesh,
        &rim,
        c.outer_diameter_mm / 2.0,
        lid_top,
        &footprint,
    );
    mesh
}

/// Writes the holder mesh as binary STL to `path` (atomically).
pub fn write_holder_stl(path: &Path, holder: &Holder, base: &GraspedBase) -> Result<TriMesh> {
    let mesh = holder_mesh(holder, base);
    crate::io::atomic_write_bytes(path, &mesh.to_stl_bytes()?)?;
    Ok(mesh)
}

/// The tube's open rings at its +w end, where the lid joins it: the outer rim and the
/// bore's edge (vertex indices, counter-clockwise about +w).
struct Rim {
    outer: Vec<u32>,
    inner: Vec<u32>,
}

/// The tube without its +w annulus (the lid closes it); returns that end's two rings.
fn add_notched_tube(mesh: &mut TriMesh, holder: &Holder) -> Rim {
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
        // Inner wall faces the axis; the −w ring faces −w.
        mesh.push_quad(n(i, false), n(i, true), n(i + 1, true), n(i + 1, false));
        mesh.push_quad(o(i, 0), n(i, false), n(i + 1, false), o(i + 1, 0));
    }
    Rim {
        outer: (0..SEGMENTS).map(|i| o(i, rows)).collect(),
        inner: (0..SEGMENTS).map(|i| n(i, true)).collect(),
    }
}

/// The lid on the tube's rim: its underside closes the bore (facing −w, into it), its
/// side continues the tube's outer wall up to `lid_top`, and its top face is stitched
/// around the stem's `footprint` (a convex loop in the plane w = `lid_top`).
fn add_lid(mesh: &mut TriMesh, rim: &Rim, radius_mm: f64, lid_top: f64, footprint: &[u32]) {
    let bore_z = mesh.vertices_mm[rim.inner[0] as usize][2];
    let centre = mesh.push_vertex(Point3::new(0.0, 0.0, bore_z));
    let n = rim.inner.len();
    for i in 0..n {
        mesh.triangles
            .push([centre, rim.inner[(i + 1) % n], rim.inner[i]]);
    }
    let dtheta = 2.0 * std::f64::consts::PI / SEGMENTS as f64;
    let top: Vec<u32> = (0..SEGMENTS)
        .map(|i| {
            let t = i as f64 * dtheta;
            mesh.push_vertex(Point3::new(
                radius_mm * t.cos(),
                radius_mm * t.sin(),
                lid_top,
            ))
        })
        .collect();
    for i in 0..SEGMENTS {
        let j = (i + 1) % SEGMENTS;
        mesh.push_quad(rim.outer[i], rim.outer[j], top[j], top[i]);
    }
    stitch_rings(mesh, &top, footprint);
}

/// The angle of vertex `v` about `c` in the plane of constant w.
fn angle_about(mesh: &TriMesh, c: [f64; 2], v: u32) -> f64 {
    let p = mesh.vertices_mm[v as usize];
    (p[1] - c[1]).atan2(p[0] - c[0])
}

/// Triangulates the flat ring between `outer` (a convex loop) and `hole` (a convex loop
/// inside it), both counter-clockwise about +w, facing +w: both loops are star-shaped
/// about the hole's centroid, so zipping them in order of angle about it covers the ring
/// once.
fn stitch_rings(mesh: &mut TriMesh, outer: &[u32], hole: &[u32]) {
    let centroid = hole.iter().fold([0.0, 0.0], |acc, &v| {
        let p = mesh.vertices_mm[v as usize];
        [
            acc[0] + p[0] / hole.len() as f64,
            acc[1] + p[1] / hole.len() as f64,
        ]
    });
    let tau = 2.0 * std::f64::consts::PI;
    let start_angle = angle_about(mesh, centroid, hole[0]);
    let unwrapped = |v: u32| (angle_about(mesh, centroid, v) - start_angle).rem_euclid(tau);
    let first_outer = (0..outer.len())
        .min_by(|&a, &b| unwrapped(outer[a]).total_cmp(&unwrapped(outer[b])))
        .expect("the lid has vertices");
    let ring = |loop_: &[u32], start: usize, k: usize| loop_[(start + k) % loop_.len()];
    let angle_of = |loop_: &[u32], start: usize, k: usize| {
        if k == loop_.len() {
            tau + unwrapped(loop_[start])
        } else {
            unwrapped(ring(loop_, start, k))
        }
    };
    let mut stitched = Vec::with_capacity(outer.len() + hole.len());
    let (mut p, mut q) = (0, 0);
    while p < outer.len() || q < hole.len() {
        let advance_outer = q == hole.len()
            || (p < outer.len() && angle_of(outer, first_outer, p + 1) <= angle_of(hole, 0, q + 1));
        let (a, b) = (ring(outer, first_outer, p), ring(hole, 0, q));
        if advance_outer {
            stitched.push([a, ring(outer, first_outer, p + 1), b]);
            p += 1;
        } else {
            stitched.push([a, ring(hole, 0, q + 1), b]);
            q += 1;
        }
    }
    mesh.triangles.extend(stitched);
}

/// The box `pose`·[−half, half] cut by the plane w = `cut`, without its face on that
/// plane: each box face is clipped to w ≥ `cut` (the cut points of an edge are computed
/// once, so neighbouring faces share them). Returns the cut face's loop, counter-clockwise
/// about +w (the lid's top face closes it).
fn add_stem_above(mesh: &mut TriMesh, pose: &Pose, half: &Vector3<f64>, cut: f64) -> Vec<u32> {
    let corners: Vec<Point3<f64>> = (0..8)
        .map(|k| {
            let sign = |bit: usize| if k & bit == 0 { -1.0 } else { 1.0 };
            pose.apply(&Point3::new(
                sign(1) * half.x,
                sign(2) * half.y,
                sign(4) * half.z,
            ))
        })
        .collect();
    let above = |k: usize| corners[k].z > cut;
    let mut corner_vertex = std::collections::HashMap::new();
    let mut cut_vertex = std::collections::HashMap::new();
    // Corner k has x from bit 0, y from bit 1, z from bit 2; each face counter-clockwise
    // seen from outside.
    let faces = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    // Each clipped face's edge along the cut, directed as that face runs it.
    let mut cut_edges: Vec<(u32, u32)> = Vec::new();
    for face in faces {
        // Sutherland–Hodgman against w ≥ cut, remembering which vertices lie on the cut.
        let mut polygon: Vec<(u32, bool)> = Vec::new();
        for e in 0..4 {
            let (a, b) = (face[e], face[(e + 1) % 4]);
            if above(a) {
                let v = *corner_vertex
                    .entry(a)
                    .or_insert_with(|| mesh.push_vertex(corners[a]));
                polygon.push((v, false));
            }
            if above(a) != above(b) {
                let key = (a.min(b), a.max(b));
                let v = *cut_vertex.entry(key).or_insert_with(|| {
                    let (p, q) = (corners[key.0], corners[key.1]);
                    let t = (cut - p.z) / (q.z - p.z);
                    mesh.push_vertex(Point3::from(p.coords + (q - p) * t))
                });
                polygon.push((v, true));
            }
        }
        let n = polygon.len();
        for k in 0..n {
            let ((a, a_cut), (b, b_cut)) = (polygon[k], polygon[(k + 1) % n]);
            if a_cut && b_cut {
                cut_edges.push((a, b));
            }
        }
        for k in 1..n.saturating_sub(1) {
            mesh.triangles
                .push([polygon[0].0, polygon[k].0, polygon[k + 1].0]);
        }
    }
    cut_loop(&cut_edges)
}

/// The cut loop, counter-clockwise about +w, from the stem faces' cut edges. Those run
/// counter-clockwise (the faces are outward and the solid lies above the cut), so the
/// chain is followed as is; the lid's triangles then run each edge the other way.
fn cut_loop(edges: &[(u32, u32)]) -> Vec<u32> {
    let next: std::collections::HashMap<u32, u32> = edges.iter().copied().collect();
    let mut ring = vec![edges[0].0];
    while ring.len() < edges.len() {
        ring.push(next[ring.last().expect("non-empty")]);
    }
    ring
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
        // Signed volume (divergence theorem) of the solid: tube minus pockets, plus lid,
        // plus the stem above the lid.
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
        // The stem box less its part below the lid's top (3 mm above its near end's
        // centre): along local x the box drops by sin 30° per mm, so the part cut off has
        // depth (3 + x sin 30°) / cos 30° along the box axis, for x from −6 to 12.5 mm.
        let (sin, cos) = (0.5, 30f64.to_radians().cos());
        let primitive = |x: f64| (3.0 * x + sin * x * x / 2.0) / cos;
        let stem = 25.0 * 20.0 * 81.6 - 20.0 * (primitive(12.5) - primitive(-6.0));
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

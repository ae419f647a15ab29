//! The collision scene: the lab's obstacles (boxes, cylinders, spheres, STL meshes, point
//! clouds) and the robot's link shapes, queried in f64 with parry3d-f64 (f32 distances are
//! off by up to 1.5 mm at lab scale).
//!
//! Frames and units: everything is placed in the source frame, in mm. A robot link shape
//! ([`LinkShape`]) is placed by the pose of its link in the source frame (base pose ∘ FK).
//!
//! Rules:
//! * robot vs. obstacle: a pair collides when its distance is below the scene's safety
//!   margin `margin_mm`, unless the obstacle lists the shape's name in `allowed_links`;
//! * robot vs. itself: shapes of links that the [`RobotBody`] does not exempt (adjacent
//!   links, the allowed-collision list) collide when they touch (distance ≤ 0): Franka's
//!   self-collision capsules already carry their 30 mm margin.

use super::pointcloud::PointGrid;
use super::shapes::{LinkShape, Primitive};
use super::RobotModel;
use crate::error::{Error, Result};
use crate::geometry::{Obstacle, ObstacleShape, Pose, Setup};
use crate::io::pointcloud::read_points;
use crate::io::stl::StlMesh;
use nalgebra::{Isometry3, Point3};
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose as PPose, Rotation, Vector};
use parry3d_f64::query;
use parry3d_f64::shape::{
    Ball, Capsule, ConvexPolyhedron, Cuboid, Cylinder, Segment, Shape, SharedShape, TriMesh,
    TriMeshFlags,
};
use std::path::Path;

/// Converts a nalgebra isometry (mm) into parry's pose type, by components.
pub fn to_parry(iso: &Isometry3<f64>) -> PPose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    PPose::from_parts(
        Vector::new(t.x, t.y, t.z),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

/// A parry vector from a nalgebra point.
pub fn to_parry_point(p: &Point3<f64>) -> Vector {
    Vector::new(p.x, p.y, p.z)
}

/// The closest pair found by a query: a robot shape and what it is close to.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// The robot shape's name (its link, e.g. "panda_link5" or "holder").
    pub link: String,
    /// The obstacle's name, or for self-collision the other robot shape's name.
    pub other: String,
    /// Distance in mm (0 when the shapes touch or overlap).
    pub distance_mm: f64,
}

/// Minimum clearances of one robot configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Clearance {
    /// The closest robot-shape/obstacle pair (allowed pairs excluded); `None` in an empty lab.
    pub obstacle: Option<Contact>,
    /// The closest checked pair of robot shapes; `None` when no pair is checked.
    pub self_pair: Option<Contact>,
}

/// Link pairs with at most this many moving joints between them are not checked for
/// self-collision (see [`RobotBody::from_model`]).
pub const SELF_EXEMPT_JOINTS: usize = 2;

/// One robot collision shape, ready for parry.
#[derive(Clone)]
struct BodyShape {
    link: usize,
    /// The link's name (what reports and `allowed_links` use).
    name: String,
    /// The collision element's own name (also accepted in `allowed_links`).
    shape_name: String,
    origin: PPose,
    shape: SharedShape,
    /// For a capsule: the local segment and radius, so capsule pairs use parry's exact
    /// segment–segment distance instead of GJK.
    capsule: Option<(Segment, f64)>,
    /// For a mesh: the convex hulls of its connected shells (same local frame as `shape`).
    /// Each hull contains its shell, so the nearest hull's distance is a lower bound of the
    /// mesh's: queries run on the hulls first and on the mesh only when a hull comes
    /// within the distance that matters. Empty for convex primitives.
    envelope: Vec<Hull>,
}

/// One convex hull of a mesh shell, with a sphere around it (local frame) that bounds its
/// distance to anything in O(1) before GJK runs on its many vertices.
#[derive(Clone)]
struct Hull {
    shape: SharedShape,
    centre: Vector,
    radius_mm: f64,
}

impl Hull {
    fn new(hull: ConvexPolyhedron) -> Hull {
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
    fn distance_to(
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

/// The robot's collision geometry: link shapes and the shape pairs checked for
/// self-collision.
#[derive(Clone)]
pub struct RobotBody {
    shapes: Vec<BodyShape>,
    self_pairs: Vec<(usize, usize)>,
}

/// The robot's shapes placed in the source frame for one configuration.
#[derive(Debug, Clone)]
pub struct PlacedBody {
    /// World pose of each shape (source frame, mm).
    pub poses: Vec<PPose>,
    /// World bounding box of each shape.
    pub aabbs: Vec<Aabb>,
}

fn primitive_shape(primitive: &Primitive, what: &str) -> Result<(SharedShape, PPose)> {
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
fn oriented_trimesh(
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
fn shell_hulls(vertices_mm: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<Hull> {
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

impl BodyShape {
    fn allowed_by(&self, allowed_links: &[String]) -> bool {
        allowed_links
            .iter()
            .any(|l| *l == self.name || *l == self.shape_name)
    }

    /// Convex parts whose union contains the shape: its hulls, or the shape itself.
    fn parts(&self) -> impl Iterator<Item = &dyn Shape> + '_ {
        let own = self.envelope.is_empty().then_some(&*self.shape);
        self.envelope.iter().map(|h| &*h.shape).chain(own)
    }

    /// Distance (mm, 0 when overlapping) of this shape at `pose` to `other` at
    /// `other_pose`: exact when it is below `needed`, else possibly a lower bound ≥ `needed`.
    /// (Convex primitives are always exact: [`Scene::clearance`] takes their bound as exact.)
    fn distance_to(
        &self,
        pose: &PPose,
        other: &dyn Shape,
        other_pose: &PPose,
        other_aabb: &Aabb,
        needed: f64,
    ) -> f64 {
        if self.envelope.is_empty() {
            return shape_distance(pose, &*self.shape, other_pose, other);
        }
        let bound = self
            .envelope
            .iter()
            .map(|h| h.distance_to(pose, other, other_pose, other_aabb, needed))
            .fold(f64::INFINITY, f64::min);
        if bound >= needed {
            return bound;
        }
        shape_distance_below(pose, &*self.shape, other_pose, other, needed)
    }

    /// Distance (mm) of a point in the shape's local frame (0 inside): exact when below
    /// `needed`, else possibly a lower bound ≥ `needed`.
    fn point_distance(&self, local: Vector, needed: f64) -> f64 {
        if !self.envelope.is_empty() {
            let bound = self
                .envelope
                .iter()
                .map(|h| h.shape.distance_to_local_point(local, true))
                .fold(f64::INFINITY, f64::min);
            if bound >= needed {
                return bound;
            }
        }
        solid_point_distance(&*self.shape, local)
    }
}

/// Distance (mm) from a point in a shape's local frame to the solid shape: 0 inside. A
/// mesh with pseudo-normals projects onto its surface and flags an inside point.
fn solid_point_distance(shape: &dyn Shape, local: Vector) -> f64 {
    let projection = shape.project_local_point(local, true);
    if projection.is_inside {
        0.0
    } else {
        (local - projection.point).length()
    }
}

/// parry's distance between two placed shapes (0 when they overlap).
fn shape_distance(pose_a: &PPose, a: &dyn Shape, pose_b: &PPose, b: &dyn Shape) -> f64 {
    query::distance(pose_a, a, pose_b, b)
        .expect("distances between primitives, convex hulls and meshes are supported")
        .distance
}

/// [`shape_distance`] where it is below `needed`, else a value ≥ `needed`. A collision check
/// only needs that answer: for a mesh, parry then skips every part of its bounding-volume
/// tree farther than `needed` and stops at the first overlap, instead of searching the
/// whole mesh for its closest triangle (what made mesh checks the planner's hot spot).
fn shape_distance_below(
    pose_a: &PPose,
    a: &dyn Shape,
    pose_b: &PPose,
    b: &dyn Shape,
    needed: f64,
) -> f64 {
    if !(needed > 0.0 && needed.is_finite()) {
        return shape_distance(pose_a, a, pose_b, b);
    }
    match query::closest_points(pose_a, a, pose_b, b, needed)
        .expect("closest points between primitives, convex hulls and meshes are supported")
    {
        query::ClosestPoints::Intersecting => 0.0,
        query::ClosestPoints::WithinMargin(p, q) => (p - q).length().min(needed),
        query::ClosestPoints::Disjoint => needed,
    }
}

/// Distances below this count as touching (a pair closer than a zero margin collides).
const TOUCH_MM: f64 = 1e-12;

impl RobotBody {
    /// The collision body of a robot model. Exempt from self-collision (the allowed
    /// list): link pairs separated by at most [`SELF_EXEMPT_JOINTS`] moving joints
    /// (fixed joints do not count), as MoveIt's Panda configuration disables them — their
    /// margin-inflated capsules overlap in ordinary configurations (link1/link3 at q2 = 0)
    /// although the real links never meet.
    pub fn from_model(model: &RobotModel) -> Result<RobotBody> {
        let links = model.links();
        let names: Vec<String> = links.iter().map(|l| l.name.clone()).collect();
        let path_to_root = |mut at: usize| {
            let mut path = vec![at];
            while let Some(p) = links[at].parent {
                path.push(p);
                at = p;
            }
            path
        };
        let moving_joints_between = |a: usize, b: usize| {
            let (pa, pb) = (path_to_root(a), path_to_root(b));
            let common = pa.iter().find(|x| pb.contains(x)).copied();
            let below = |path: &[usize]| {
                path.iter()
                    .take_while(|&&l| Some(l) != common)
                    .filter(|&&l| links[l].chain_joint.is_some())
                    .count()
            };
            below(&pa) + below(&pb)
        };
        RobotBody::new(model.shapes(), &names, |a, b| {
            model.is_adjacent(a, b) || moving_joints_between(a, b) <= SELF_EXEMPT_JOINTS
        })
    }

    /// Builds the body from link shapes; `link_names[shape.link]` names each shape's link.
    /// `skip_pair(link_a, link_b)` says which link pairs are exempt from self-collision
    /// (adjacent links, the allowed-collision list); shapes on the same link are never
    /// checked against each other.
    pub fn new(
        shapes: &[LinkShape],
        link_names: &[String],
        skip_pair: impl Fn(usize, usize) -> bool,
    ) -> Result<RobotBody> {
        let mut body_shapes = Vec::with_capacity(shapes.len());
        for s in shapes {
            let (shape, local) = primitive_shape(&s.primitive, &s.name)?;
            let capsule = match s.primitive {
                Primitive::Capsule {
                    half_length_mm,
                    radius_mm,
                } => Some((
                    Segment::new(
                        Vector::new(0.0, 0.0, -half_length_mm),
                        Vector::new(0.0, 0.0, half_length_mm),
                    ),
                    radius_mm,
                )),
                _ => None,
            };
            let envelope = match &s.primitive {
                Primitive::Mesh {
                    vertices_mm,
                    triangles,
                } => shell_hulls(vertices_mm, triangles),
                _ => Vec::new(),
            };
            body_shapes.push(BodyShape {
                link: s.link,
                name: link_names
                    .get(s.link)
                    .cloned()
                    .unwrap_or_else(|| s.name.clone()),
                shape_name: s.name.clone(),
                origin: to_parry(&s.origin) * local,
                shape,
                capsule,
                envelope,
            });
        }
        let mut self_pairs = Vec::new();
        for i in 0..body_shapes.len() {
            for j in i + 1..body_shapes.len() {
                let (a, b) = (body_shapes[i].link, body_shapes[j].link);
                if a != b && !skip_pair(a, b) && !skip_pair(b, a) {
                    self_pairs.push((i, j));
                }
            }
        }
        Ok(RobotBody {
            shapes: body_shapes,
            self_pairs,
        })
    }

    /// Number of shapes.
    pub fn len(&self) -> usize {
        self.shapes.len()
    }

    /// Whether the body has no shapes.
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// Link name of shape `i`.
    pub fn shape_name(&self, i: usize) -> &str {
        &self.shapes[i].name
    }

    /// Link index of shape `i`.
    pub fn shape_link(&self, i: usize) -> usize {
        self.shapes[i].link
    }

    /// The parry shape `i` (in its own local frame; see [`PlacedBody::poses`]).
    pub fn shape(&self, i: usize) -> &SharedShape {
        &self.shapes[i].shape
    }

    /// The self-collision pairs checked (shape indices).
    pub fn self_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// Places every shape by its link's pose in the source frame (mm), indexed by link.
    pub fn place(&self, link_poses_src: &[Isometry3<f64>]) -> PlacedBody {
        let mut poses = Vec::with_capacity(self.shapes.len());
        let mut aabbs = Vec::with_capacity(self.shapes.len());
        for s in &self.shapes {
            let pose = to_parry(&link_poses_src[s.link]) * s.origin;
            aabbs.push(s.shape.compute_aabb(&pose));
            poses.push(pose);
        }
        PlacedBody { poses, aabbs }
    }

    /// Distance (mm) between shapes `i` and `j` as placed (0 when overlapping): exact when
    /// below `needed`, else possibly a lower bound ≥ `needed`.
    fn pair_distance(&self, placed: &PlacedBody, i: usize, j: usize, needed: f64) -> f64 {
        let (a, b) = (&self.shapes[i], &self.shapes[j]);
        let (pa, pb) = (&placed.poses[i], &placed.poses[j]);
        if !a.envelope.is_empty() || !b.envelope.is_empty() {
            let bound = if b.envelope.is_empty() {
                a.distance_to(pa, &*b.shape, pb, &placed.aabbs[j], needed)
            } else if a.envelope.is_empty() {
                b.distance_to(pb, &*a.shape, pa, &placed.aabbs[i], needed)
            } else {
                a.parts()
                    .flat_map(|x| b.parts().map(move |y| shape_distance(pa, x, pb, y)))
                    .fold(f64::INFINITY, f64::min)
            };
            if bound >= needed {
                return bound;
            }
            return shape_distance_below(pa, &*a.shape, pb, &*b.shape, needed);
        }
        if let (Some((sa, ra)), Some((sb, rb))) = (&a.capsule, &b.capsule) {
            let d = query::distance(&placed.poses[i], sa, &placed.poses[j], sb)
                .expect("segment–segment distance is supported")
                .distance;
            return (d - ra - rb).max(0.0);
        }
        shape_distance(pa, &*a.shape, pb, &*b.shape)
    }

    /// The first self-colliding pair (distance ≤ 0), if any.
    pub fn self_collision(&self, placed: &PlacedBody) -> Option<Contact> {
        for &(i, j) in &self.self_pairs {
            if placed.aabbs[i].intersects(&placed.aabbs[j]) {
                let d = self.pair_distance(placed, i, j, TOUCH_MM);
                if d <= 0.0 {
                    return Some(self.contact(i, &self.shapes[j].name, d));
                }
            }
        }
        None
    }

    /// The closest checked self pair.
    pub fn self_clearance(&self, placed: &PlacedBody) -> Option<Contact> {
        let candidates = self
            .self_pairs
            .iter()
            .map(|&(i, j)| {
                let exact =
                    self.shapes[i].envelope.is_empty() && self.shapes[j].envelope.is_empty();
                (self.pair_distance(placed, i, j, 0.0), exact, (i, j))
            })
            .collect();
        closest(candidates, |&(i, j), below| {
            self.pair_distance(placed, i, j, below)
        })
        .map(|(d, (i, j))| self.contact(i, &self.shapes[j].name, d))
    }

    fn contact(&self, i: usize, other: &str, distance_mm: f64) -> Contact {
        Contact {
            link: self.shapes[i].name.clone(),
            other: other.to_string(),
            distance_mm,
        }
    }
}

/// A solid obstacle ready for parry.
struct Solid {
    name: String,
    shape: SharedShape,
    pose: PPose,
    aabb: Aabb,
    allowed_links: Vec<String>,
}

/// A point-cloud obstacle: points in the source frame bucketed in a grid.
struct Cloud {
    name: String,
    grid: PointGrid,
    point_radius_mm: f64,
    allowed_links: Vec<String>,
}

/// The lab's obstacles with a safety margin.
pub struct Scene {
    solids: Vec<Solid>,
    clouds: Vec<Cloud>,
    /// Robot–obstacle pairs closer than this (mm) collide.
    pub margin_mm: f64,
}

impl Scene {
    /// An empty scene.
    pub fn empty(margin_mm: f64) -> Scene {
        Scene {
            solids: Vec::new(),
            clouds: Vec::new(),
            margin_mm,
        }
    }

    /// The scene of a setup's obstacles (meshes and point clouds are read from their
    /// files, which the setup has already resolved against its own folder).
    pub fn from_setup(setup: &Setup, margin_mm: f64) -> Result<Scene> {
        if !(margin_mm >= 0.0 && margin_mm.is_finite()) {
            return Err(Error::invalid(format!(
                "the safety margin must be ≥ 0 mm (got {margin_mm})"
            )));
        }
        let mut scene = Scene::empty(margin_mm);
        for obstacle in &setup.obstacles {
            scene.add(obstacle)?;
        }
        Ok(scene)
    }

    /// Adds one obstacle (reading its file if it has one).
    pub fn add(&mut self, obstacle: &Obstacle) -> Result<()> {
        let pose = Pose::from_json(&obstacle.pose);
        let world = to_parry(&pose.iso);
        let allowed_links = obstacle.allowed_links.clone();
        let name = obstacle.name.clone();
        let shape = match &obstacle.shape {
            ObstacleShape::Box { size_mm } => SharedShape::new(Cuboid::new(Vector::new(
                size_mm[0] / 2.0,
                size_mm[1] / 2.0,
                size_mm[2] / 2.0,
            ))),
            ObstacleShape::Cylinder {
                radius_mm,
                height_mm,
            } => {
                let (shape, local) = primitive_shape(
                    &Primitive::Cylinder {
                        half_height_mm: height_mm / 2.0,
                        radius_mm: *radius_mm,
                    },
                    &name,
                )?;
                return self.push_solid(name, shape, world * local, allowed_links);
            }
            ObstacleShape::Sphere { radius_mm } => SharedShape::new(Ball::new(*radius_mm)),
            ObstacleShape::Mesh { file, scale_to_mm } => read_stl(Path::new(file), *scale_to_mm)?,
            ObstacleShape::PointCloud {
                file,
                scale_to_mm,
                point_radius_mm,
            } => {
                let points: Vec<Point3<f64>> = read_points(Path::new(file))?
                    .into_iter()
                    .map(|p| pose.apply(&Point3::from(p.coords * *scale_to_mm)))
                    .collect();
                self.add_cloud(&name, &points, *point_radius_mm, allowed_links);
                return Ok(());
            }
        };
        self.push_solid(name, shape, world, allowed_links)
    }

    fn push_solid(
        &mut self,
        name: String,
        shape: SharedShape,
        pose: PPose,
        allowed_links: Vec<String>,
    ) -> Result<()> {
        let aabb = shape.compute_aabb(&pose);
        self.solids.push(Solid {
            name,
            shape,
            pose,
            aabb,
            allowed_links,
        });
        Ok(())
    }

    /// Adds a point cloud given in the source frame (mm).
    pub fn add_cloud(
        &mut self,
        name: &str,
        points_src_mm: &[Point3<f64>],
        point_radius_mm: f64,
        allowed_links: Vec<String>,
    ) {
        self.clouds.push(Cloud {
            name: name.to_string(),
            grid: PointGrid::new(points_src_mm, 25.0),
            point_radius_mm,
            allowed_links,
        });
    }

    /// Names of the obstacles, solids first, then clouds.
    pub fn obstacle_names(&self) -> Vec<&str> {
        self.solids
            .iter()
            .map(|s| s.name.as_str())
            .chain(self.clouds.iter().map(|c| c.name.as_str()))
            .collect()
    }

    /// The first robot–obstacle pair closer than the margin, if any (allowed pairs skipped).
    pub fn obstacle_collision(&self, body: &RobotBody, placed: &PlacedBody) -> Option<Contact> {
        let margin = self.margin_mm;
        for (i, s) in body.shapes.iter().enumerate() {
            let aabb = placed.aabbs[i].loosened(margin);
            for solid in &self.solids {
                if !aabb.intersects(&solid.aabb) || s.allowed_by(&solid.allowed_links) {
                    continue;
                }
                let d = s.distance_to(
                    &placed.poses[i],
                    &*solid.shape,
                    &solid.pose,
                    &solid.aabb,
                    margin.max(TOUCH_MM),
                );
                if d < margin || d <= 0.0 {
                    return Some(body.contact(i, &solid.name, d));
                }
            }
            for cloud in &self.clouds {
                if s.allowed_by(&cloud.allowed_links) {
                    continue;
                }
                let reach = margin + cloud.point_radius_mm;
                if let Some(d) = cloud_distance_below(
                    cloud,
                    s,
                    &placed.poses[i],
                    &aabb.loosened(cloud.point_radius_mm),
                    reach,
                ) {
                    return Some(body.contact(i, &cloud.name, d));
                }
            }
        }
        None
    }

    /// Whether a placed robot is free of obstacle and self collisions; the first collision
    /// found otherwise.
    pub fn collision(&self, body: &RobotBody, placed: &PlacedBody) -> Option<Contact> {
        self.obstacle_collision(body, placed)
            .or_else(|| body.self_collision(placed))
    }

    /// Exact minimum clearances of a placed robot: to the obstacles and between its own
    /// checked shapes.
    pub fn clearance(&self, body: &RobotBody, placed: &PlacedBody) -> Clearance {
        let mut candidates = Vec::new();
        for (i, s) in body.shapes.iter().enumerate() {
            for (k, solid) in self.solids.iter().enumerate() {
                if !s.allowed_by(&solid.allowed_links) {
                    let bound = s.distance_to(
                        &placed.poses[i],
                        &*solid.shape,
                        &solid.pose,
                        &solid.aabb,
                        0.0,
                    );
                    candidates.push((bound, s.envelope.is_empty(), (i, k)));
                }
            }
        }
        let mut best = closest(candidates, |&(i, k), below| {
            let solid = &self.solids[k];
            body.shapes[i].distance_to(
                &placed.poses[i],
                &*solid.shape,
                &solid.pose,
                &solid.aabb,
                below,
            )
        })
        .map(|(d, (i, k))| body.contact(i, &self.solids[k].name, d));
        for (i, s) in body.shapes.iter().enumerate() {
            for cloud in &self.clouds {
                if s.allowed_by(&cloud.allowed_links) {
                    continue;
                }
                // Search only as far as the best distance so far (or the whole cloud).
                let (lo, hi) = cloud.grid.bounds_mm();
                // Every cloud point is within the gap plus both boxes' diagonals of every
                // point of the shape.
                let a = &placed.aabbs[i];
                let extent = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>().sqrt()
                    + (a.maxs - a.mins).length();
                let aabb_gap = aabb_distance(a, lo, hi);
                let limit = best
                    .as_ref()
                    .map_or(aabb_gap + extent + 1.0, |b| b.distance_mm)
                    + cloud.point_radius_mm;
                if aabb_gap > limit {
                    continue;
                }
                if let Some(d) = cloud_min_distance(
                    cloud,
                    s,
                    &placed.poses[i],
                    &placed.aabbs[i].loosened(limit),
                    limit,
                ) {
                    if best.as_ref().is_none_or(|b| d < b.distance_mm) {
                        best = Some(body.contact(i, &cloud.name, d));
                    }
                }
            }
        }
        Clearance {
            obstacle: best,
            self_pair: body.self_clearance(placed),
        }
    }

    /// The solid obstacles as (name, parry shape, world pose), for drawing.
    pub fn solids(&self) -> impl Iterator<Item = (&str, &SharedShape, &PPose)> {
        self.solids
            .iter()
            .map(|s| (s.name.as_str(), &s.shape, &s.pose))
    }

    /// The point clouds as (name, points in mm), for drawing.
    pub fn clouds(&self) -> impl Iterator<Item = (&str, &[[f64; 3]])> {
        self.clouds
            .iter()
            .map(|c| (c.name.as_str(), c.grid.points()))
    }
}

/// The candidate with the smallest exact distance, given for each one a lower bound of its
/// distance, whether that bound is already exact, and `exact(candidate, below)`, its exact
/// distance where it is below `below` (else any value ≥ `below`). The best exact bound is
/// taken first; the others are evaluated in order of their bounds, each only below the
/// best so far, until the next bound is no smaller: a mesh is queried exactly only when
/// its envelope could be the closest, and then only as far as the best distance found.
fn closest<K>(
    mut candidates: Vec<(f64, bool, K)>,
    exact: impl Fn(&K, f64) -> f64,
) -> Option<(f64, K)> {
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<(f64, usize)> = candidates
        .iter()
        .position(|c| c.1)
        .map(|i| (candidates[i].0, i));
    for (i, (bound, is_exact, key)) in candidates.iter().enumerate() {
        let below = best.map_or(f64::INFINITY, |b| b.0);
        if *bound >= below {
            break;
        }
        if *is_exact {
            continue;
        }
        let d = exact(key, below);
        if d < below {
            best = Some((d, i));
        }
    }
    best.map(|(d, i)| (d, candidates.swap_remove(i).2))
}

/// Distance between an AABB and the box [lo, hi] (0 when they overlap).
fn aabb_distance(a: &Aabb, lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let gap = |k: usize, amin: f64, amax: f64| (lo[k] - amax).max(amin - hi[k]).max(0.0);
    let g = [
        gap(0, a.mins.x, a.maxs.x),
        gap(1, a.mins.y, a.maxs.y),
        gap(2, a.mins.z, a.maxs.z),
    ];
    (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
}

/// Distance of a cloud point closer than `reach` (mm, surface of the point sphere
/// included) to the shape, if any: the first one found.
fn cloud_distance_below(
    cloud: &Cloud,
    s: &BodyShape,
    pose: &PPose,
    query: &Aabb,
    reach: f64,
) -> Option<f64> {
    let mut hit = None;
    let r = cloud.point_radius_mm;
    cloud.grid.any_in_box(
        [query.mins.x, query.mins.y, query.mins.z],
        [query.maxs.x, query.maxs.y, query.maxs.z],
        |cell| {
            for p in cell {
                let local = pose.inverse_transform_point(Vector::new(p[0], p[1], p[2]));
                let d = s.point_distance(local, reach);
                if d < reach {
                    hit = Some((d - r).max(0.0));
                    return true;
                }
            }
            false
        },
    );
    hit
}

/// The smallest distance (mm) from the shape to a cloud point within `limit`, if any.
fn cloud_min_distance(
    cloud: &Cloud,
    s: &BodyShape,
    pose: &PPose,
    query: &Aabb,
    limit: f64,
) -> Option<f64> {
    let mut best: Option<f64> = None;
    let r = cloud.point_radius_mm;
    cloud.grid.any_in_box(
        [query.mins.x, query.mins.y, query.mins.z],
        [query.maxs.x, query.maxs.y, query.maxs.z],
        |cell| {
            for p in cell {
                let local = pose.inverse_transform_point(Vector::new(p[0], p[1], p[2]));
                let d = (s.point_distance(local, limit + r) - r).max(0.0);
                if d <= limit && best.is_none_or(|b| d < b) {
                    best = Some(d);
                }
            }
            false
        },
    );
    best
}

/// Reads an STL file (ascii or binary) as a triangle mesh in mm.
fn read_stl(path: &Path, scale_to_mm: f64) -> Result<SharedShape> {
    let mesh = StlMesh::read_file(path)?.scaled([scale_to_mm; 3]);
    trimesh(&mesh.vertices, &mesh.triangles, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PoseJson;
    use nalgebra::Translation3;

    /// One capsule link ("arm", link 0) along z: half length 100, radius 30.
    fn capsule_body() -> RobotBody {
        let shapes = vec![LinkShape {
            link: 0,
            name: "arm".into(),
            origin: Isometry3::identity(),
            primitive: Primitive::Capsule {
                half_length_mm: 100.0,
                radius_mm: 30.0,
            },
        }];
        RobotBody::new(&shapes, &[], |_, _| false).unwrap()
    }

    fn at(x: f64, y: f64, z: f64) -> Vec<Isometry3<f64>> {
        vec![Isometry3::from_parts(
            Translation3::new(x, y, z),
            Default::default(),
        )]
    }

    fn wall_scene(margin_mm: f64) -> Scene {
        let mut scene = Scene::empty(margin_mm);
        // A wall whose face is the plane x = 100.
        scene
            .add(&Obstacle::cuboid(
                "wall",
                [150.0, 0.0, 0.0],
                [100.0, 1000.0, 1000.0],
            ))
            .unwrap();
        scene
    }

    #[test]
    fn box_clearance_is_exact_and_margin_decides_collision() {
        let body = capsule_body();
        let scene = wall_scene(10.0);
        let placed = body.place(&at(50.0, 0.0, 0.0));
        let c = scene.clearance(&body, &placed).obstacle.unwrap();
        assert_eq!((c.link.as_str(), c.other.as_str()), ("arm", "wall"));
        assert!((c.distance_mm - 20.0).abs() < 1e-9, "{}", c.distance_mm);
        assert!(scene.collision(&body, &placed).is_none());
        let placed = body.place(&at(62.0, 0.0, 0.0));
        let hit = scene.collision(&body, &placed).unwrap();
        assert!((hit.distance_mm - 8.0).abs() < 1e-9);
        assert!(wall_scene(5.0).collision(&body, &placed).is_none());
    }

    #[test]
    fn allowed_links_may_touch() {
        let body = capsule_body();
        let mut scene = Scene::empty(10.0);
        let mut table = Obstacle::cuboid("table", [0.0, 0.0, -150.0], [500.0, 500.0, 100.0]);
        table.allowed_links = vec!["arm".into()];
        scene.add(&table).unwrap();
        let placed = body.place(&at(0.0, 0.0, 0.0));
        assert!(scene.collision(&body, &placed).is_none());
        assert!(scene.clearance(&body, &placed).obstacle.is_none());
    }

    #[test]
    fn cylinder_sphere_and_posed_obstacles_are_placed_in_the_source_frame() {
        let body = capsule_body();
        let mut scene = Scene::empty(0.0);
        // A cylinder lying along source x (turned by Ry(90°)), centred at z = 300.
        scene
            .add(&Obstacle {
                name: "pipe".into(),
                pose: PoseJson {
                    rz_ry_rx_deg: [0.0, 90.0, 0.0],
                    t_mm: [0.0, 0.0, 300.0],
                },
                allowed_links: vec![],
                shape: ObstacleShape::Cylinder {
                    radius_mm: 50.0,
                    height_mm: 400.0,
                },
            })
            .unwrap();
        scene
            .add(&Obstacle {
                name: "ball".into(),
                pose: PoseJson {
                    rz_ry_rx_deg: [0.0; 3],
                    t_mm: [0.0, 400.0, 0.0],
                },
                allowed_links: vec![],
                shape: ObstacleShape::Sphere { radius_mm: 100.0 },
            })
            .unwrap();
        let placed = body.place(&at(0.0, 0.0, 0.0));
        let c = scene.clearance(&body, &placed).obstacle.unwrap();
        // Capsule tip at z = 130; the pipe's surface at z = 250: 120 mm. The ball: 400 −
        // 100 − 30 = 270 mm.
        assert_eq!(c.other, "pipe");
        assert!((c.distance_mm - 120.0).abs() < 1e-6, "{}", c.distance_mm);
    }

    #[test]
    fn point_cloud_wall_matches_brute_force_and_blocks() {
        let body = capsule_body();
        // 50 × 50 points on the plane x = 100, 10 mm apart.
        let points: Vec<Point3<f64>> = (0..2500)
            .map(|i| {
                Point3::new(
                    100.0,
                    (i % 50) as f64 * 10.0 - 250.0,
                    (i / 50) as f64 * 10.0 - 250.0,
                )
            })
            .collect();
        let mut scene = Scene::empty(10.0);
        scene.add_cloud("camera", &points, 0.0, vec![]);
        for x in [0.0, 40.0, 55.0, 65.0] {
            let placed = body.place(&at(x, 3.0, 0.0));
            let brute = points
                .iter()
                .map(|p| {
                    let local = placed.poses[0].inverse_transform_point(to_parry_point(p));
                    body.shapes[0].shape.distance_to_local_point(local, true)
                })
                .fold(f64::INFINITY, f64::min);
            let c = scene.clearance(&body, &placed).obstacle.unwrap();
            assert!(
                (c.distance_mm - brute).abs() < 1e-9,
                "x {x}: {} vs {brute}",
                c.distance_mm
            );
            assert_eq!(
                scene.collision(&body, &placed).is_some(),
                brute < 10.0,
                "x {x}"
            );
        }
    }

    #[test]
    fn stl_mesh_obstacle_is_read_relative_to_its_setup() {
        let dir = tempfile::tempdir().unwrap();
        let stl = "solid block\n\
            facet normal 0 0 -1\nouter loop\nvertex 0 0 0\nvertex 0 1 0\nvertex 1 0 0\nendloop\nendfacet\n\
            facet normal 0 -1 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 0 1\nendloop\nendfacet\n\
            facet normal -1 0 0\nouter loop\nvertex 0 0 0\nvertex 0 0 1\nvertex 0 1 0\nendloop\nendfacet\n\
            facet normal 1 1 1\nouter loop\nvertex 1 0 0\nvertex 0 1 0\nvertex 0 0 1\nendloop\nendfacet\n\
            endsolid block\n";
        std::fs::write(dir.path().join("tetra.stl"), stl).unwrap();
        let mut setup = Setup::paper();
        setup.obstacles = vec![Obstacle {
            name: "fixture".into(),
            pose: PoseJson {
                rz_ry_rx_deg: [0.0; 3],
                t_mm: [200.0, 0.0, 0.0],
            },
            allowed_links: vec![],
            shape: ObstacleShape::Mesh {
                file: "tetra.stl".into(),
                scale_to_mm: 100.0,
            },
        }];
        let text = serde_json::to_string(&setup).unwrap();
        let path = dir.path().join("setup.json");
        let setup = Setup::from_json_str(&text, &path).unwrap();
        let scene = Scene::from_setup(&setup, 0.0).unwrap();
        let body = capsule_body();
        let placed = body.place(&at(100.0, 50.0, 50.0));
        let c = scene.clearance(&body, &placed).obstacle.unwrap();
        // The mesh's face x = 200 is 70 mm from the capsule's side.
        assert!((c.distance_mm - 70.0).abs() < 1e-6, "{}", c.distance_mm);
        // A missing file is named.
        let mut bad = setup.clone();
        if let ObstacleShape::Mesh { file, .. } = &mut bad.obstacles[0].shape {
            *file = dir.path().join("nope.stl").display().to_string();
        }
        let err = Scene::from_setup(&bad, 0.0).err().unwrap().to_string();
        assert!(err.contains("nope.stl"), "{err}");
    }

    #[test]
    fn self_collision_skips_exempt_pairs() {
        let capsule = |link: usize, name: &str| LinkShape {
            link,
            name: name.into(),
            origin: Isometry3::identity(),
            primitive: Primitive::Capsule {
                half_length_mm: 50.0,
                radius_mm: 20.0,
            },
        };
        let shapes = vec![capsule(0, "a"), capsule(1, "b"), capsule(2, "c")];
        let body = RobotBody::new(&shapes, &[], |a, b| a.abs_diff(b) == 1).unwrap();
        assert_eq!(body.self_pairs(), &[(0, 2)]);
        let poses = |xc: f64| {
            vec![
                Isometry3::translation(0.0, 0.0, 0.0),
                Isometry3::translation(10.0, 0.0, 0.0),
                Isometry3::translation(xc, 0.0, 0.0),
            ]
        };
        let placed = body.place(&poses(60.0));
        let c = body.self_clearance(&placed).unwrap();
        assert!((c.distance_mm - 20.0).abs() < 1e-9);
        assert!(body.self_collision(&placed).is_none());
        let placed = body.place(&poses(30.0));
        let hit = body.self_collision(&placed).unwrap();
        assert_eq!((hit.link.as_str(), hit.other.as_str()), ("a", "c"));
    }
}

#[cfg(test)]
mod mesh_tests {
    use super::*;
    use crate::holder::{holder_mesh, GraspedBase, Holder};
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::{rngs::SmallRng, RngExt, SeedableRng};

    /// The holder mesh as the only robot shape (link 0), and the same mesh as a bare parry
    /// TriMesh for brute-force reference distances.
    fn holder_body() -> (RobotBody, SharedShape) {
        let mesh = holder_mesh(&Holder::builtin(), &GraspedBase::default());
        let shapes = vec![LinkShape {
            link: 0,
            name: "holder".into(),
            origin: Isometry3::identity(),
            primitive: Primitive::Mesh {
                vertices_mm: mesh.vertices_mm.clone(),
                triangles: mesh.triangles.clone(),
            },
        }];
        let body = RobotBody::new(&shapes, &[], |_, _| false).unwrap();
        let reference = oriented_trimesh(&mesh.vertices_mm, &mesh.triangles, "holder").unwrap();
        (body, reference)
    }

    #[test]
    fn holder_mesh_has_one_hull_per_shell() {
        let (body, _) = holder_body();
        // Tube, lid and grasped stem are one solid.
        assert_eq!(body.shapes[0].envelope.len(), 1);
    }

    #[test]
    fn mesh_collisions_and_clearances_match_the_exact_mesh_distance() {
        let (body, reference) = holder_body();
        let mut rng = SmallRng::seed_from_u64(7);
        let margin = 5.0;
        let (mut near, mut far) = (0, 0);
        for _ in 0..150 {
            let centre: [f64; 3] = std::array::from_fn(|_| rng.random_range(-70.0..70.0));
            let size: [f64; 3] = std::array::from_fn(|_| rng.random_range(2.0..30.0));
            let mut scene = Scene::empty(margin);
            scene.add(&Obstacle::cuboid("block", centre, size)).unwrap();
            let rot = UnitQuaternion::from_euler_angles(
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.0..3.0),
            );
            let placement = Isometry3::from_parts(Translation3::new(1.0, -2.0, 3.0), rot);
            let placed = body.place(&[placement]);
            let solid = &scene.solids[0];
            let exact = shape_distance(&placed.poses[0], &*reference, &solid.pose, &*solid.shape);
            let clearance = scene.clearance(&body, &placed).obstacle.unwrap();
            assert!(
                (clearance.distance_mm - exact).abs() < 1e-9,
                "clearance {} vs exact {exact}",
                clearance.distance_mm
            );
            let collides = scene.collision(&body, &placed).is_some();
            assert_eq!(collides, exact < margin, "exact distance {exact}");
            if exact < margin {
                near += 1;
            } else {
                far += 1;
            }
        }
        assert!(near > 10 && far > 10, "near {near}, far {far}");
    }

    #[test]
    fn the_tube_is_hollow_where_a_solid_cylinder_would_collide() {
        let (body, _) = holder_body();
        let placed = body.place(&[Isometry3::identity()]);
        // A 10 mm cube on the axis inside the tube (inner radius 17.5 mm): 10.4 mm from the
        // inner wall at most, and well below the lid.
        let mut scene = Scene::empty(3.0);
        scene
            .add(&Obstacle::cuboid("sample", [0.0, 0.0, -10.0], [10.0; 3]))
            .unwrap();
        let d = scene
            .clearance(&body, &placed)
            .obstacle
            .unwrap()
            .distance_mm;
        let corner = (5.0f64).hypot(5.0);
        assert!(d > 17.5 - corner - 0.5 && d < 17.5 - 5.0 + 1e-6, "{d}");
        assert!(scene.collision(&body, &placed).is_none());

        // Cloud points: one in the cavity, one inside the PLA wall (distance 0: solid).
        let wall_r = (17.5 + 20.0) / 2.0;
        let mut cloud = Scene::empty(0.5);
        cloud.add_cloud("cavity", &[Point3::new(0.0, 0.0, -10.0)], 0.0, Vec::new());
        assert!(cloud.collision(&body, &placed).is_none());
        let c = cloud.clearance(&body, &placed).obstacle.unwrap();
        assert!((c.distance_mm - 17.5).abs() < 0.1, "{c:?}");
        let mut wall = Scene::empty(0.5);
        // Between two notches' columns: at angle 1.5° (mid-facet of the 3° grid), w = -20.
        let a = 1.5f64.to_radians();
        let p = Point3::new(wall_r * a.cos(), wall_r * a.sin(), -20.0);
        wall.add_cloud("wall", &[p], 0.0, Vec::new());
        let hit = wall
            .collision(&body, &placed)
            .expect("a point in the wall collides");
        assert_eq!(hit.distance_mm, 0.0);
    }
}

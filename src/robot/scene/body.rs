//! The robot's collision body: its link shapes ready for parry, placed per configuration,
//! their distances to any shape and point, and self-collision between the checked pairs.

use super::adapters::{
    closest, shape_distance, shape_distance_below, solid_point_distance, to_parry,
};
use super::shape_build::{primitive_shape, shell_hulls, Hull};
use super::Contact;
use crate::error::Result;
use crate::robot::shapes::{LinkShape, Primitive};
use crate::robot::RobotModel;
use nalgebra::Isometry3;
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::query;
use parry3d_f64::shape::{Segment, Shape, SharedShape};

/// Link pairs with at most this many moving joints between them are not checked for
/// self-collision (see [`RobotBody::from_model`]).
pub const SELF_EXEMPT_JOINTS: usize = 2;

/// One robot collision shape, ready for parry.
#[derive(Clone)]
pub(super) struct BodyShape {
    link: usize,
    /// The link's name (what reports and `allowed_links` use).
    pub(super) name: String,
    /// The collision element's own name (also accepted in `allowed_links`).
    shape_name: String,
    origin: PPose,
    pub(super) shape: SharedShape,
    /// For a capsule: the local segment and radius, so capsule pairs use parry's exact
    /// segment–segment distance instead of GJK.
    capsule: Option<(Segment, f64)>,
    /// For a mesh: the convex hulls of its connected shells (same local frame as `shape`).
    /// Each hull contains its shell, so the nearest hull's distance is a lower bound of the
    /// mesh's: queries run on the hulls first and on the mesh only when a hull comes
    /// within the distance that matters. Empty for convex primitives.
    pub(super) envelope: Vec<Hull>,
}

/// The robot's collision geometry: link shapes and the shape pairs checked for
/// self-collision.
#[derive(Clone)]
pub struct RobotBody {
    pub(super) shapes: Vec<BodyShape>,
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

impl BodyShape {
    pub(super) fn allowed_by(&self, allowed_links: &[String]) -> bool {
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
    pub(super) fn distance_to(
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
    pub(super) fn point_distance(&self, local: Vector, needed: f64) -> f64 {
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

/// Distances below this count as touching (a pair closer than a zero margin collides).
pub(super) const TOUCH_MM: f64 = 1e-12;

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

    pub(super) fn contact(&self, i: usize, other: &str, distance_mm: f64) -> Contact {
        Contact {
            link: self.shapes[i].name.clone(),
            other: other.to_string(),
            distance_mm,
        }
    }
}

//! parry adapters: nalgebra poses and points as parry's types, parry's distance queries as
//! the scene asks them (exact, or exact only below what a check needs), and the search
//! that evaluates bounded candidates in order until none can be closer.

use nalgebra::{Isometry3, Point3};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Pose as PPose, Rotation, Vector};
use parry3d_f64::query;
use parry3d_f64::shape::Shape;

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

/// Distance (mm) from a point in a shape's local frame to the solid shape: 0 inside. A
/// mesh with pseudo-normals projects onto its surface and flags an inside point.
pub(super) fn solid_point_distance(shape: &dyn Shape, local: Vector) -> f64 {
    let projection = shape.project_local_point(local, true);
    if projection.is_inside {
        0.0
    } else {
        (local - projection.point).length()
    }
}

/// parry's distance between two placed shapes (0 when they overlap).
pub(super) fn shape_distance(pose_a: &PPose, a: &dyn Shape, pose_b: &PPose, b: &dyn Shape) -> f64 {
    query::distance(pose_a, a, pose_b, b)
        .expect("distances between primitives, convex hulls and meshes are supported")
        .distance
}

/// [`shape_distance`] where it is below `needed`, else a value ≥ `needed`. A collision check
/// only needs that answer: for a mesh, parry then skips every part of its bounding-volume
/// tree farther than `needed` and stops at the first overlap, instead of searching the
/// whole mesh for its closest triangle (what made mesh checks the planner's hot spot).
pub(super) fn shape_distance_below(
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

/// The candidate with the smallest exact distance, given for each one a lower bound of its
/// distance, whether that bound is already exact, and `exact(candidate, below)`, its exact
/// distance where it is below `below` (else any value ≥ `below`). The best exact bound is
/// taken first; the others are evaluated in order of their bounds, each only below the
/// best so far, until the next bound is no smaller: a mesh is queried exactly only when
/// its envelope could be the closest, and then only as far as the best distance found.
pub(super) fn closest<K>(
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
pub(super) fn aabb_distance(a: &Aabb, lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let gap = |k: usize, amin: f64, amax: f64| (lo[k] - amax).max(amin - hi[k]).max(0.0);
    let g = [
        gap(0, a.mins.x, a.maxs.x),
        gap(1, a.mins.y, a.maxs.y),
        gap(2, a.mins.z, a.maxs.z),
    ];
    (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
}

//! Distances from a robot shape to a point-cloud obstacle, walking only the grid cells
//! near the shape.
//!
//! Two walks, kept separate for speed: [`cloud_distance_below`] answers a collision check
//! (the planner's hot loop, run at every 2 mm step of every segment) and stops at the first
//! point within reach; [`cloud_min_distance`] answers a clearance and visits every point
//! in its box. One shared walk would carry the other's bookkeeping into every point of the
//! collision check.

use super::body::BodyShape;
use crate::robot::pointcloud::PointGrid;
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Pose as PPose, Vector};

/// A point-cloud obstacle: points in the source frame bucketed in a grid.
pub(super) struct Cloud {
    pub(super) name: String,
    pub(super) grid: PointGrid,
    pub(super) point_radius_mm: f64,
    pub(super) allowed_links: Vec<String>,
}

/// Distance of a cloud point closer than `reach` (mm, surface of the point sphere
/// included) to the shape, if any: the first one found.
pub(super) fn cloud_distance_below(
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
pub(super) fn cloud_min_distance(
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

//! The lab's obstacles as a [`Scene`]: solids and point clouds with a safety margin, the
//! first collision of a placed robot and its exact clearances.

use super::adapters::{aabb_distance, closest, to_parry};
use super::body::{PlacedBody, RobotBody, TOUCH_MM};
use super::cloud::{cloud_distance_below, cloud_min_distance, Cloud};
use super::shape_build::{primitive_shape, read_stl};
use super::{Clearance, Contact};
use crate::error::{Error, Result};
use crate::geometry::{Obstacle, ObstacleShape, Pose, Setup};
use crate::io::pointcloud::read_points;
use crate::robot::pointcloud::PointGrid;
use crate::robot::shapes::Primitive;
use nalgebra::Point3;
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::shape::{Ball, Cuboid, SharedShape};
use std::path::Path;

/// A solid obstacle ready for parry.
pub(super) struct Solid {
    name: String,
    pub(super) shape: SharedShape,
    pub(super) pose: PPose,
    aabb: Aabb,
    allowed_links: Vec<String>,
}

/// The lab's obstacles with a safety margin.
pub struct Scene {
    pub(super) solids: Vec<Solid>,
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

//! Beam occlusion: the X-ray cone from the focal spot to the detector footprint of the
//! holder cylinder, as a convex polyhedron in the source frame (mm). No robot link other
//! than the holder may intersect it, or the link would shadow the sample.
//!
//! The footprint is the shadow of the holder cylinder on the detector plane z = sdd: the
//! convex hull of its two rim circles projected through the focal spot (the projection of
//! a convex body from a point is convex). The rims are sampled with a polygon that
//! circumscribes the circle, so the cone contains the true one.

use super::scene::{to_parry_point, PlacedBody, RobotBody};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use nalgebra::{Point2, Point3};
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::query;
use parry3d_f64::shape::{ConvexPolyhedron, Shape};

/// Number of polygon sides per rim circle.
const RIM_SIDES: usize = 32;

/// The beam cone that images the holder at one pose.
pub struct BeamCone {
    polyhedron: ConvexPolyhedron,
    aabb: Aabb,
    /// Footprint polygon on the detector plane (x, y in mm, source frame), counter-clockwise.
    pub footprint_mm: Vec<Point2<f64>>,
}

impl BeamCone {
    /// The cone from the focal spot (origin) to the footprint of a cylinder of
    /// `radius_mm` and `height_mm` along the holder's w axis, centred on the holder origin,
    /// seen at `holder_pose` (holder → source), on a detector at z = `sdd_mm`.
    pub fn new(
        holder_pose: &Pose,
        radius_mm: f64,
        height_mm: f64,
        sdd_mm: f64,
    ) -> Result<BeamCone> {
        let grow = 1.0 / (std::f64::consts::PI / RIM_SIDES as f64).cos();
        let mut projected = Vec::with_capacity(2 * RIM_SIDES);
        for w in [-height_mm / 2.0, height_mm / 2.0] {
            for k in 0..RIM_SIDES {
                let phi = 2.0 * std::f64::consts::PI * k as f64 / RIM_SIDES as f64;
                let r = radius_mm * grow;
                let p = holder_pose.apply(&Point3::new(r * phi.cos(), r * phi.sin(), w));
                if p.z <= 1e-6 * sdd_mm {
                    return Err(Error::invalid(format!(
                        "the holder at t = {:?} mm is not in front of the source (z must be > 0)",
                        holder_pose.translation_mm().as_slice()
                    )));
                }
                projected.push(Point2::new(p.x * sdd_mm / p.z, p.y * sdd_mm / p.z));
            }
        }
        let footprint = convex_hull_2d(projected);
        let mut vertices = vec![Vector::ZERO];
        vertices.extend(footprint.iter().map(|p| Vector::new(p.x, p.y, sdd_mm)));
        let polyhedron = ConvexPolyhedron::from_convex_hull(&vertices)
            .ok_or_else(|| Error::invalid("the beam cone of the holder is degenerate"))?;
        let aabb = polyhedron.compute_aabb(&PPose::IDENTITY);
        Ok(BeamCone {
            polyhedron,
            aabb,
            footprint_mm: footprint,
        })
    }

    /// Whether a source-frame point (mm) lies in the cone.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        use parry3d_f64::query::PointQuery;
        self.polyhedron.contains_local_point(to_parry_point(p))
    }

    /// The robot shapes (names) that intersect the cone, skipping those on `holder_link`.
    pub fn occluding_shapes(
        &self,
        body: &RobotBody,
        placed: &PlacedBody,
        holder_link: usize,
    ) -> Vec<String> {
        let mut names: Vec<String> = Vec::new();
        for i in 0..body.len() {
            if body.shape_link(i) == holder_link || !placed.aabbs[i].intersects(&self.aabb) {
                continue;
            }
            let hit = query::intersection_test(
                &PPose::IDENTITY,
                &self.polyhedron,
                &placed.poses[i],
                &**body.shape(i),
            )
            .expect("convex polyhedron intersection tests are supported")
            .intersecting;
            if hit && !names.iter().any(|n| n == body.shape_name(i)) {
                names.push(body.shape_name(i).to_string());
            }
        }
        names
    }
}

/// Andrew's monotone chain: the convex hull of 2-D points, counter-clockwise, without
/// collinear points.
pub(crate) fn convex_hull_2d(mut points: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
    points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(points.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn upright_at(z_mm: f64) -> Pose {
        Pose::from_rz_ry_rx(
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
            Vector3::new(0.0, 0.0, z_mm),
        )
    }

    #[test]
    fn footprint_of_upright_cylinder_matches_its_magnified_silhouette() {
        let cone = BeamCone::new(&upright_at(400.0), 20.0, 56.0, 2160.0).unwrap();
        // Widest at the near side (z = 380, tangent rays), tallest at the near rims.
        let max_x = cone
            .footprint_mm
            .iter()
            .map(|p| p.x)
            .fold(f64::MIN, f64::max);
        let max_y = cone
            .footprint_mm
            .iter()
            .map(|p| p.y)
            .fold(f64::MIN, f64::max);
        // Tangent from the origin to a circle of radius 20 at distance 400: x/z = 20/sqrt(400² − 20²).
        let tangent = 20.0 / (400.0f64 * 400.0 - 400.0).sqrt() * 2160.0;
        assert!(
            max_x >= tangent - 1e-9 && max_x < tangent * 1.01,
            "{max_x} vs {tangent}"
        );
        let rim = 28.0 / 380.0 * 2160.0;
        assert!(
            max_y >= rim - 1e-9 && max_y < rim * 1.01,
            "{max_y} vs {rim}"
        );
    }

    #[test]
    fn cone_contains_the_rays_through_the_holder_and_not_beside_it() {
        let cone = BeamCone::new(&upright_at(400.0), 20.0, 56.0, 2160.0).unwrap();
        assert!(cone.contains(&Point3::new(0.0, 0.0, 100.0)));
        assert!(cone.contains(&Point3::new(0.0, 0.0, 2000.0)));
        assert!(cone.contains(&Point3::new(50.0, 60.0, 1500.0)));
        assert!(!cone.contains(&Point3::new(0.0, 40.0, 400.0)));
        assert!(!cone.contains(&Point3::new(30.0, 0.0, 400.0)));
        assert!(!cone.contains(&Point3::new(0.0, 0.0, 2200.0)));
    }

    #[test]
    fn link_placed_in_the_beam_is_reported_and_the_holder_is_not() {
        use crate::robot::shapes::{LinkShape, Primitive};
        use nalgebra::Isometry3;
        let shapes = vec![
            LinkShape {
                link: 0,
                name: "holder".into(),
                origin: Isometry3::identity(),
                primitive: Primitive::Cylinder {
                    half_height_mm: 28.0,
                    radius_mm: 20.0,
                },
            },
            LinkShape {
                link: 1,
                name: "panda_link5".into(),
                origin: Isometry3::identity(),
                primitive: Primitive::Capsule {
                    half_length_mm: 50.0,
                    radius_mm: 30.0,
                },
            },
        ];
        let body = RobotBody::new(&shapes, &[], |_, _| true).unwrap();
        let holder = upright_at(400.0);
        let cone = BeamCone::new(&holder, 20.0, 56.0, 2160.0).unwrap();
        let at = |x: f64, z: f64| vec![holder.iso, Isometry3::translation(x, 0.0, z)];
        // In the holder's shadow, between holder and detector.
        let placed = body.place(&at(0.0, 1000.0));
        assert_eq!(
            cone.occluding_shapes(&body, &placed, 0),
            vec!["panda_link5".to_string()]
        );
        // Beside the cone: the capsule surface is 200 − 30 − 54 mm away from the cone's edge.
        let placed = body.place(&at(200.0, 1000.0));
        assert!(cone.occluding_shapes(&body, &placed, 0).is_empty());
        // Just grazing the cone edge (x ≈ 54 mm at z = 1000) from outside by 5 mm: reported
        // only once it touches.
        let edge = 20.0 / (400.0f64 * 400.0 - 400.0).sqrt() * 1000.0;
        let placed = body.place(&at(edge + 30.0 + 5.0, 1000.0));
        assert!(cone.occluding_shapes(&body, &placed, 0).is_empty());
        let placed = body.place(&at(edge + 30.0 - 5.0, 1000.0));
        assert_eq!(cone.occluding_shapes(&body, &placed, 0).len(), 1);
    }

    #[test]
    fn holder_behind_the_source_is_an_error() {
        assert!(BeamCone::new(&upright_at(-10.0), 20.0, 56.0, 2160.0).is_err());
    }
}

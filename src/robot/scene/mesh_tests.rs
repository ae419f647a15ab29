//! Mesh tests on the holder: hull envelopes and pruned queries against parry's exact
//! distance to the bare mesh.

use super::adapters::shape_distance;
use super::shape_build::oriented_trimesh;
use super::*;
use crate::geometry::Obstacle;
use crate::holder::{holder_mesh, GraspedBase, Holder};
use crate::robot::shapes::{LinkShape, Primitive};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use parry3d_f64::shape::SharedShape;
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

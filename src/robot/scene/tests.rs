//! Scene and body tests on primitives, point clouds and STL obstacles, against distances
//! worked out by hand or by brute force.

use super::*;
use crate::geometry::{Obstacle, ObstacleShape, PoseJson, Setup};
use crate::robot::shapes::{LinkShape, Primitive};
use nalgebra::{Isometry3, Point3, Translation3};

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

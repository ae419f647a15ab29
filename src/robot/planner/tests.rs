use super::*;
use crate::geometry::ObstacleShape;
use crate::robot::RobotModel;
use nalgebra::{Point3, Vector3};
use std::path::Path;

fn paper() -> (Setup, PlacedRobot, Scene) {
    let setup = Setup::paper();
    let robot = PlacedRobot::from_setup(&setup).unwrap();
    let scene = Scene::from_setup(&setup, 10.0).unwrap();
    (setup, robot, scene)
}

#[test]
fn built_in_mount_is_the_urdf_mount() {
    let model = RobotModel::builtin_panda();
    let setup_mount = Pose::from_json(&crate::geometry::PAPER_HOLDER_IN_FLANGE);
    let (angle, dist) = setup_mount.distance_to(&Pose {
        iso: model.holder_in_flange(),
    });
    assert!(angle < 1e-9 && dist < 1e-9, "{angle} rad, {dist} mm");
}

#[test]
fn default_360_projection_circle_plans() {
    let (setup, robot, scene) = paper();
    let circle = Trajectory::paper_circle(360);
    let plan = plan_in(&setup, &robot, &scene, &circle, &PlanOptions::default()).unwrap();
    assert_eq!(plan.waypoints.len(), 360);
    assert!(plan.dropped.is_empty());
    assert_eq!(plan.segments.len(), 359);
    assert!(plan.summary.min_clearance_mm >= 10.0);
    assert!(plan.summary.motion_time_s > 0.0);
    assert_eq!(plan.summary.reconfigurations, 0, "one IK branch from 240°");
    for (w, target) in plan.waypoints.iter().zip(circle.poses()) {
        let (angle, dist) = Pose::from_json(&w.pose).distance_to(&target);
        assert!(
            angle < 1e-5 && dist < 1e-2,
            "waypoint {}: {angle} rad, {dist} mm",
            w.index
        );
        assert!(w.clearance_mm >= 10.0);
    }
    // Times increase and the segments chain up.
    for s in plan.segments.windows(2) {
        assert_eq!(s[0].to_index, s[1].from_index);
        assert!((s[0].start_s + s[0].duration_s - s[1].start_s).abs() < 1e-9);
    }
}

#[test]
fn circle_from_zero_degrees_plans_with_one_marked_reconfiguration() {
    let (setup, robot, scene) = paper();
    let t = Trajectory::from_json_str(r#"{"kind": "circle", "count": 120}"#, Path::new("t.json"))
        .unwrap();
    let plan = plan_in(&setup, &robot, &scene, &t, &PlanOptions::default()).unwrap();
    assert_eq!(plan.waypoints.len(), 120);
    let marked: Vec<&Segment> = plan.segments.iter().filter(|s| s.reconfiguration).collect();
    assert_eq!(marked.len(), 1);
    // Elsewhere consecutive waypoints are close in joint space.
    for s in plan.segments.iter().filter(|s| !s.reconfiguration) {
        let a = JointVector::from(s.points[0].joints_rad);
        let b = JointVector::from(s.points.last().unwrap().joints_rad);
        assert!(
            (b - a).amax() < 0.3,
            "segment {} -> {}",
            s.from_index,
            s.to_index
        );
    }
}

#[test]
fn trajectory_through_the_detector_is_rejected_naming_it() {
    let (mut setup, _, _) = paper();
    // Bring the detector box to 125 mm behind the isocentre: the arm turning the holder
    // sweeps through it.
    let detector = setup
        .obstacles
        .iter_mut()
        .find(|o| o.name == "detector")
        .unwrap();
    detector.pose.t_mm = [0.0, 0.0, 560.0];
    setup.sdd_mm = 525.0;
    let err = plan(
        &setup,
        &Trajectory::paper_circle(36),
        &PlanOptions::default(),
    )
    .unwrap_err()
    .to_string();
    let listed = err
        .lines()
        .filter(|l| l.trim_start().starts_with("waypoint "))
        .count();
    assert!(
        listed > 0 && err.contains(": collision: ") && err.contains("from detector"),
        "{err}"
    );
    // With --skip-unreachable the rest is planned and the dropped ones are listed.
    let options = PlanOptions {
        skip_unreachable: true,
        ..PlanOptions::default()
    };
    let plan = plan(&setup, &Trajectory::paper_circle(36), &options).unwrap();
    assert!(!plan.dropped.is_empty() && !plan.waypoints.is_empty());
    assert_eq!(plan.dropped.len() + plan.waypoints.len(), 36);
    assert!(plan.dropped.iter().all(|r| r.reason.contains("detector")));
}

#[test]
fn view_along_the_holder_axis_is_reported_as_occluded() {
    let (setup, robot, scene) = paper();
    // The beam along w, from the hand end: the hand sits between source and holder.
    let iso = Vector3::new(0.0, 0.0, 400.0);
    let pose = super::super::trajectory::view_pose(&-Vector3::z(), &-Vector3::y(), &iso);
    let t = Trajectory::Orientations {
        poses: vec![pose.to_json()],
    };
    let err = plan_in(&setup, &robot, &scene, &t, &PlanOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("waypoint 0: beam occluded by") && err.contains("panda_hand"),
        "{err}"
    );
}

#[test]
fn point_cloud_wall_blocks_the_straight_path_and_rrt_goes_around() {
    let (setup, robot, scene) = paper();
    // The holder moves 160 mm along the beam through the isocentre.
    let at = |z: f64| super::super::trajectory::upright_pose(&Vector3::new(0.0, 0.0, z)).to_json();
    let t = Trajectory::Orientations {
        poses: vec![at(320.0), at(480.0)],
    };
    let options = PlanOptions::default();
    let free = plan_in(&setup, &robot, &scene, &t, &options).unwrap();
    assert_eq!(free.segments[0].kind, "direct");
    // A patch of wall (points 5 mm apart in the plane z = 400) across the holder's way.
    let mut wall = Vec::new();
    for ix in 0..17 {
        for iy in 0..17 {
            wall.push(Point3::new(
                -40.0 + 5.0 * ix as f64,
                -40.0 + 5.0 * iy as f64,
                400.0,
            ));
        }
    }
    let mut blocked_scene = Scene::from_setup(&setup, 10.0).unwrap();
    blocked_scene.add_cloud("camera", &wall, 0.0, vec![]);
    let qa = JointVector::from(free.waypoints[0].joints_rad);
    let qb = JointVector::from(free.waypoints[1].joints_rad);
    let checker = SegmentChecker::new(&robot.model);
    let valid = |q: &JointVector| {
        blocked_scene
            .collision(&robot.body, &robot.place(q))
            .is_none()
    };
    assert!(valid(&qa) && valid(&qb));
    assert!(
        !checker.segment_valid(&qa, &qb, valid),
        "the wall blocks the straight path"
    );
    let detour = plan_in(&setup, &robot, &blocked_scene, &t, &options).unwrap();
    assert_ne!(detour.segments[0].kind, "direct");
    let path: Vec<JointVector> = detour.segments[0]
        .points
        .iter()
        .map(|p| JointVector::from(p.joints_rad))
        .collect();
    assert!(path.len() > 2 && checker.path_valid(&path, valid));
    assert!(detour.segments[0].duration_s > free.segments[0].duration_s);
}

#[test]
fn shipped_examples_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    let setup = Setup::load(&dir.join("setup.json")).unwrap();
    // (serde_json's default float parsing may be off by one ulp: compare to 1e-9.)
    assert_eq!(
        format!("{setup:.9?}"),
        format!("{:.9?}", Setup::paper()),
        "examples/setup.json is the built-in lab"
    );
    let with_camera = Setup::load(&dir.join("setup_with_camera.json")).unwrap();
    let scene = Scene::from_setup(&with_camera, 10.0).unwrap();
    let (name, points) = scene.clouds().next().unwrap();
    assert_eq!((name, points.len()), ("camera_wall", 2000));
    // The camera's metres became mm in the source frame: the wall is at x ≈ −1000 mm.
    assert!(points.iter().all(|p| (p[0] + 1000.0).abs() < 5.0));
    for kind in ["circle", "helix", "orientations", "sphere"] {
        let t = Trajectory::load(&dir.join(format!("trajectory_{kind}.json"))).unwrap();
        assert_eq!(t.kind(), kind);
    }
}

#[test]
fn setup_without_robot_or_with_a_missing_cloud_is_an_error() {
    let mut setup = Setup::paper();
    setup.robot = None;
    let err = plan(
        &setup,
        &Trajectory::paper_circle(4),
        &PlanOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("robot"), "{err}");
    let mut setup = Setup::paper();
    setup.obstacles.push(crate::geometry::Obstacle {
        name: "camera".into(),
        pose: Pose::identity().to_json(),
        allowed_links: vec![],
        shape: ObstacleShape::PointCloud {
            file: "/nonexistent/cam.ply".into(),
            scale_to_mm: 1000.0,
            point_radius_mm: 0.0,
        },
    });
    let err = plan(
        &setup,
        &Trajectory::paper_circle(4),
        &PlanOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("cam.ply"), "{err}");
}

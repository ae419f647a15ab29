use super::*;
use crate::calib::score::{interior_grid, pose_error};
use crate::calib::{calibrate_frame, FrameOptions};
use crate::calib::{Camera, HolderModel};
use crate::geometry::PAPER_HOLDER_IN_FLANGE;
use crate::holder::{builtin_grasps, STEM_GRASP};
use crate::robot::coverage::view_direction;
use crate::robot::occlusion::BeamCone;
use crate::robot::planner::Segment;
use crate::robot::trajectory::view_pose;
use crate::robot::{JointVector, RobotModel};
use crate::scenes::{render_frame, SceneSpec};
use nalgebra::{Isometry3, Vector3};
use std::sync::OnceLock;

fn grasps() -> Vec<Grasp> {
    builtin_grasps(
        &Holder::builtin(),
        &Pose::from_json(&PAPER_HOLDER_IN_FLANGE),
    )
}

/// The 400-view sphere over the built-in grasps, as written to plan.json.
fn sphere_plan_json() -> &'static str {
    static PLAN: OnceLock<String> = OnceLock::new();
    PLAN.get_or_init(|| {
        let t = Trajectory::Sphere {
            count: 400,
            grasp_direction: [0.0, -1.0, 0.0],
            isocentre_mm: crate::robot::trajectory::DEFAULT_ISOCENTRE_MM,
        };
        let plan = plan_grasps(
            &Setup::paper(),
            &Holder::builtin(),
            &grasps(),
            &t,
            &GraspChoice::Auto,
            &PlanOptions::default(),
        )
        .unwrap();
        serde_json::to_string(&plan).unwrap()
    })
}

/// A fresh robot per grasp, built from plan.json's own grasp list (FK, shapes).
fn checker_robot(setup: &Setup, grasp: &Grasp) -> (RobotModel, crate::robot::scene::RobotBody) {
    let mut model = RobotModel::builtin_panda();
    model.set_holder_in_flange(&grasp.mount().iso);
    let mesh = grip_variant_mesh(&Holder::builtin(), &grasps());
    model.set_holder_mesh(mesh.vertices_mm, mesh.triangles);
    let body = crate::robot::scene::RobotBody::from_model(&model).unwrap();
    let _ = setup;
    (model, body)
}

/// Re-checks a written plan apart from the planner: forward kinematics of every
/// waypoint against its pose and view, collisions and the beam at every waypoint, and
/// collisions along every segment sampled at most 0.002 rad per joint (not the
/// planner's segment checker). Returns the number of configurations checked.
fn independent_check(text: &str) -> usize {
    let plan: Plan = serde_json::from_str(text).unwrap();
    let setup = &plan.setup;
    let base = Pose::from_json(&setup.robot.as_ref().unwrap().base_pose);
    let scene = Scene::from_setup(setup, plan.margin_mm).unwrap();
    let robots: Vec<(String, RobotModel, crate::robot::scene::RobotBody)> = plan
        .grasps
        .iter()
        .map(|g| {
            let (m, b) = checker_robot(setup, g);
            (g.name.clone(), m, b)
        })
        .collect();
    let robot = |name: &str| robots.iter().find(|r| r.0 == name).unwrap();
    let place = |r: &(String, RobotModel, crate::robot::scene::RobotBody), q: &[f64; 7]| {
        let q = JointVector::from(*q);
        let mut poses = vec![Isometry3::identity(); r.1.links().len()];
        r.1.link_poses_into(&q, &mut poses);
        let poses: Vec<Isometry3<f64>> = poses.iter().map(|p| base.iso * p).collect();
        r.2.place(&poses)
    };
    let views = plan.trajectory.poses();
    let mut checked = 0;
    for w in &plan.waypoints {
        let r = robot(w.grasp.as_deref().unwrap());
        let q = JointVector::from(w.joints_rad);
        assert!(r.1.within_limits(&q), "waypoint {}", w.index);
        let fk = base.compose(&r.1.holder_pose(&q));
        let (angle, dist) = fk.distance_to(&Pose::from_json(&w.target));
        assert!(
            angle < 1e-5 && dist < 1e-2,
            "waypoint {}: {angle} rad {dist} mm",
            w.index
        );
        let seen = view_direction(&Pose::from_json(&w.target));
        assert!(
            (seen - view_direction(&views[w.index])).norm() < 1e-6,
            "waypoint {}",
            w.index
        );
        let placed = place(r, &w.joints_rad);
        assert!(
            scene.collision(&r.2, &placed).is_none(),
            "waypoint {}",
            w.index
        );
        let cone = BeamCone::new(&fk, 20.0, 56.0, setup.sdd_mm).unwrap();
        let occluding = cone.occluding_shapes(&r.2, &placed, r.1.holder_link());
        assert!(occluding.is_empty(), "waypoint {}: {occluding:?}", w.index);
        checked += 1;
    }
    let grasp_of = |index: usize| {
        plan.waypoints
            .iter()
            .find(|w| w.index == index)
            .unwrap()
            .grasp
            .clone()
            .unwrap()
    };
    for s in &plan.segments {
        let before = grasp_of(s.from_index);
        let after = grasp_of(s.to_index);
        let stop = s.regrasp.as_ref().map_or(usize::MAX, |r| r.stop_point);
        for (k, pair) in s.points.windows(2).enumerate() {
            if k == stop {
                continue; // the hand-over: the grasp changes, the arm does not move
            }
            let r = robot(if k < stop { &before } else { &after });
            let (a, b) = (
                JointVector::from(pair[0].joints_rad),
                JointVector::from(pair[1].joints_rad),
            );
            let steps = ((b - a).amax() / 0.002).ceil().max(1.0) as usize;
            for i in 0..=steps {
                let q = a + (b - a) * (i as f64 / steps as f64);
                let placed = place(r, &q.into());
                assert!(
                    scene.collision(&r.2, &placed).is_none(),
                    "segment {} -> {} point {k} step {i}",
                    s.from_index,
                    s.to_index
                );
                checked += 1;
            }
        }
    }
    checked
}

#[test]
fn full_sphere_is_planned_over_three_grasps_and_passes_an_independent_check() {
    let text = sphere_plan_json();
    let plan: Plan = serde_json::from_str(text).unwrap();
    let s = &plan.summary;
    assert!(s.planned_waypoints >= 380, "{} of 400", s.planned_waypoints);
    assert_eq!(
        plan.passes.len(),
        3,
        "{:?}",
        plan.passes.iter().map(|p| &p.grasp).collect::<Vec<_>>()
    );
    // Every view is planned once or listed with every grasp's reason.
    let mut seen: Vec<usize> = plan.waypoints.iter().map(|w| w.index).collect();
    seen.extend(plan.dropped.iter().map(|r| r.index));
    seen.sort_unstable();
    assert_eq!(seen, (0..400).collect::<Vec<_>>());
    for r in &plan.dropped {
        assert!(r.reason.starts_with("no grasp reaches it"), "{}", r.reason);
        for g in &plan.grasps {
            assert!(r.reason.contains(&format!("{}: ", g.name)), "{}", r.reason);
        }
    }
    // Coverage against the geometry: near ±w (the stem's axis) the hand of the stem
    // grasp is in the beam, so those views are taken by a side grasp.
    for w in &plan.waypoints {
        let d = view_direction(&Pose::from_json(&w.target));
        let grasp = w.grasp.as_deref().unwrap();
        if d.z.abs() > 0.9 {
            assert!(
                grasp.starts_with("side"),
                "view {} ({d}) in {grasp}",
                w.index
            );
        }
        if grasp == STEM_GRASP {
            assert!(d.z.abs() < 0.8, "stem view {} at {d}", w.index);
        }
    }
    let checked = independent_check(text);
    assert!(checked > plan.waypoints.len() * 10, "{checked}");
}

#[test]
fn coverage_figure_shows_each_grasp_and_each_unreachable_reason() {
    use crate::robot::coverage::{coverage_figure, coverage_legend, GRASP_COLOURS, REASON_CLASSES};
    let plan: Plan = serde_json::from_str(sphere_plan_json()).unwrap();
    let legend = coverage_legend(&plan);
    let per_grasp: usize = legend.grasps.iter().map(|g| g.1).sum();
    let unreachable: usize = legend.unreachable.iter().map(|u| u.1).sum();
    assert_eq!(
        (per_grasp, unreachable),
        (plan.waypoints.len(), plan.dropped.len())
    );
    let img = coverage_figure(&plan);
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    for (k, (name, n)) in legend.grasps.iter().enumerate() {
        // A dot is about 110 pixels; the legend adds one larger dot.
        assert!(count(GRASP_COLOURS[k]) > 100 * n, "{name}: {n} views");
    }
    for (c, (name, n)) in legend.unreachable.iter().enumerate() {
        let pixels = count(REASON_CLASSES[c].1);
        assert!(
            *n == 0 || pixels > 40 * (n + 1),
            "{name}: {n} views, {pixels} px"
        );
    }
}

#[test]
fn regrasp_steps_stop_at_a_safe_hand_over_pose_above_the_beam() {
    let plan: Plan = serde_json::from_str(sphere_plan_json()).unwrap();
    let steps: Vec<&Segment> = plan
        .segments
        .iter()
        .filter(|s| s.kind == "regrasp")
        .collect();
    assert_eq!(steps.len(), plan.passes.len() - 1);
    let scene = Scene::from_setup(&plan.setup, plan.margin_mm).unwrap();
    for (k, s) in steps.iter().enumerate() {
        let r = s.regrasp.as_ref().unwrap();
        assert!(r.stop && r.instruction.starts_with("stop"));
        assert_eq!(
            (r.from_grasp.as_str(), r.to_grasp.as_str()),
            (
                plan.passes[k].grasp.as_str(),
                plan.passes[k + 1].grasp.as_str()
            )
        );
        // Both configurations at the stop hold the holder at the hand-over pose, out of
        // the beam (above it) and clear of everything by the margin.
        let hand_over = Pose::from_json(&r.hand_over_pose);
        assert!(
            hand_over.translation_mm().y < -100.0,
            "{:?}",
            r.hand_over_pose
        );
        for (grasp, point) in [
            (&r.from_grasp, r.stop_point),
            (&r.to_grasp, r.stop_point + 1),
        ] {
            let g = plan.grasps.iter().find(|g| &g.name == grasp).unwrap();
            let robot = PlacedRobot::for_grasp(
                &plan.setup,
                &g.mount(),
                Some(&grip_variant_mesh(&Holder::builtin(), &grasps())),
            )
            .unwrap();
            let q = JointVector::from(s.points[point].joints_rad);
            let (angle, dist) = robot.holder_pose(&q).distance_to(&hand_over);
            assert!(
                angle < 1e-5 && dist < 1e-2,
                "{grasp}: {angle} rad {dist} mm"
            );
            assert!(scene.collision(&robot.body, &robot.place(&q)).is_none());
        }
        // The passes it joins: the step leaves the last view of one and reaches the
        // first of the next.
        assert_eq!(s.from_index, *plan.passes[k].indices.last().unwrap());
        assert_eq!(s.to_index, plan.passes[k + 1].indices[0]);
    }
}

#[test]
fn view_along_w_needs_a_side_grip_and_an_unreachable_view_is_listed() {
    let iso = Vector3::new(0.0, 0.0, 400.0);
    let up = -Vector3::y();
    let t = Trajectory::Orientations {
        poses: vec![
            view_pose(&Vector3::new(1.0, 1.0, 0.0), &up, &iso).to_json(),
            view_pose(&Vector3::z(), &up, &iso).to_json(),
            // Far beyond the arm's reach.
            view_pose(&Vector3::x(), &up, &Vector3::new(0.0, 0.0, 1500.0)).to_json(),
        ],
    };
    let run = |choice: GraspChoice| {
        plan_grasps(
            &Setup::paper(),
            &Holder::builtin(),
            &grasps(),
            &t,
            &choice,
            &PlanOptions::default(),
        )
        .unwrap()
    };
    let stem = run(GraspChoice::Named(vec![STEM_GRASP.into()]));
    assert_eq!(
        stem.waypoints.iter().map(|w| w.index).collect::<Vec<_>>(),
        [0]
    );
    assert_eq!(
        stem.dropped.iter().map(|r| r.index).collect::<Vec<_>>(),
        [1, 2]
    );
    assert!(
        stem.dropped[0].reason.contains("stem: beam occluded by")
            && stem.dropped[0].reason.contains("panda_hand"),
        "{}",
        stem.dropped[0].reason
    );
    let auto = run(GraspChoice::Auto);
    let along_w = auto
        .waypoints
        .iter()
        .find(|w| w.index == 1)
        .expect("the view along w is planned");
    assert!(
        along_w.grasp.as_deref().unwrap().starts_with("side"),
        "{:?}",
        along_w.grasp
    );
    let far = &auto
        .dropped
        .iter()
        .find(|r| r.index == 2)
        .expect("listed")
        .reason;
    for g in grasps() {
        assert!(far.contains(&format!("{}: ", g.name)), "{far}");
    }
    let err = plan_grasps(
        &Setup::paper(),
        &Holder::builtin(),
        &grasps(),
        &t,
        &GraspChoice::Named(vec!["lid".into()]),
        &PlanOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("\"lid\""), "{err}");
}

#[test]
fn frames_of_two_grasps_calibrate_into_one_holder_frame() {
    let plan: Plan = serde_json::from_str(sphere_plan_json()).unwrap();
    let setup = Setup::paper();
    let camera = Camera::new(&setup);
    let holder = HolderModel::new(&Holder::builtin());
    let spec = SceneSpec::default_circular(0);
    let grid = interior_grid();
    // Three views of the stem pass and three of the first side pass, near the axis.
    let stem = plan
        .waypoints
        .iter()
        .filter(|w| w.grasp.as_deref() == Some(STEM_GRASP));
    let side = plan
        .waypoints
        .iter()
        .filter(|w| w.grasp.as_deref() != Some(STEM_GRASP));
    for (k, w) in stem
        .step_by(13)
        .take(3)
        .chain(side.step_by(29).take(3))
        .enumerate()
    {
        let frame = render_frame(&spec, &setup, &Pose::from_json(&w.pose), k);
        let (_, fit) = calibrate_frame(
            &frame.line_integrals,
            &camera,
            &holder,
            &frame.nominal,
            &FrameOptions::default(),
        );
        assert!(
            fit.status.is_ok(),
            "view {} ({:?}): {:?}",
            w.index,
            w.grasp,
            fit.status
        );
        let e = pose_error(&camera, &grid, &fit.pose, &frame.truth).rms_displacement_mm * 1000.0;
        let before =
            pose_error(&camera, &grid, &frame.nominal, &frame.truth).rms_displacement_mm * 1000.0;
        assert!(
            e < 25.0 && before > 100.0,
            "view {} ({:?}): {e:.1} µm (nominal {before:.0} µm)",
            w.index,
            w.grasp
        );
    }
}

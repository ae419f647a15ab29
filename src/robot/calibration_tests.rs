//! Tests of the robot calibration: poses from the simulated true robot (kinematic error
//! plus repeatability), joint readings from real plans, no images.

use super::*;
use crate::geometry::Setup;
use crate::robot::planner::{plan, PlacedRobot, PlanOptions};
use crate::robot::scene::Scene;
use crate::robot::trajectory::Trajectory;
use crate::sim::{KinematicError, PlacementModel, TrueRobot};

/// The Panda's repeatability as per-frame placement noise (σ per holder axis).
fn repeatability() -> PlacementModel {
    PlacementModel::isotropic(0.04, 0.01)
}

fn planned(setup: &Setup, trajectory: &Trajectory) -> Vec<JointVector> {
    let options = PlanOptions {
        skip_unreachable: true,
        ..PlanOptions::default()
    };
    plan(setup, trajectory, &options)
        .unwrap()
        .waypoints
        .iter()
        .map(|w| JointVector::from(w.joints_rad))
        .collect()
}

fn calibration_views(count: usize) -> Trajectory {
    Trajectory::from_json_str(
        &format!(r#"{{"kind": "calibration", "count": {count}}}"#),
        std::path::Path::new("t.json"),
    )
    .unwrap()
}

/// What the X-ray measures: the true robot's pose plus repeatability noise.
fn observe(truth: &TrueRobot, qs: &[JointVector], seed: u64) -> Vec<Observation> {
    qs.iter()
        .enumerate()
        .map(|(i, q)| Observation {
            q: *q,
            pose: repeatability().true_pose(&truth.holder_pose(q), seed, i),
        })
        .collect()
}

fn with_robot(setup: &Setup, robot: &RobotSetup) -> Setup {
    Setup {
        robot: Some(robot.clone()),
        ..setup.clone()
    }
}

#[test]
fn realistic_robot_calibrated_from_36_views_is_accurate_on_a_new_trajectory() {
    let setup = Setup::paper();
    let nominal = setup.robot.clone().unwrap();
    // 40 views of which 36 plan in the built-in lab: a 36-frame calibration scan.
    let calibration_q = planned(&setup, &calibration_views(40));
    assert_eq!(calibration_q.len(), 36);
    let circle = Trajectory::paper_circle(36);
    let uncorrected_q = planned(&setup, &circle);
    let mut before_sum = 0.0;
    for seed in [1, 2, 3] {
        let truth = KinematicError::draw(1.0, seed)
            .unwrap()
            .true_robot(&nominal)
            .unwrap();
        let result = calibrate_robot(&nominal, &observe(&truth, &calibration_q, seed)).unwrap();
        // The new scan: the circle planned with each setup, seen by the true robot.
        let corrected = with_robot(&setup, &result.robot);
        let corrected_q = planned(&corrected, &circle);
        let before = pose_errors(&nominal, &observe(&truth, &uncorrected_q, 100 + seed)).unwrap();
        let after = pose_errors(&result.robot, &observe(&truth, &corrected_q, 100 + seed)).unwrap();
        eprintln!(
            "seed {seed}: fit {:.3} -> {:.3} mm; new circle: median {:.3} mm (p95 {:.3}) before, {:.3} mm (p95 {:.3}) after; {} identified",
            result.before.median_mm,
            result.after.median_mm,
            before.median_mm,
            before.p95_mm,
            after.median_mm,
            after.p95_mm,
            result.parameters.iter().filter(|p| p.identified).count()
        );
        assert!(
            before.median_mm >= 0.6,
            "uncorrected error {:.3} mm",
            before.median_mm
        );
        assert!(
            after.median_mm <= 0.15,
            "corrected error {:.3} mm",
            after.median_mm
        );
        before_sum += before.median_mm;
    }
    // A draw may be milder or worse; typically the uncorrected arm is ~1 mm off.
    assert!(
        before_sum / 3.0 >= 0.9,
        "mean uncorrected error {:.3} mm",
        before_sum / 3.0
    );
}

#[test]
fn identified_parameters_recover_the_truth_within_their_std() {
    let setup = Setup::paper();
    let nominal = setup.robot.clone().unwrap();
    let qs = planned(&setup, &calibration_views(40));
    let chain = Chain::new(&nominal).unwrap();
    let nominal_model = RobotModel::for_setup(&nominal).unwrap();
    let (mut within1, mut within2, mut total) = (0, 0, 0);
    for seed in 1..=6u64 {
        // A true robot that differs from nominal only in parameters these views identify,
        // drawn at their typical sizes, its poses by the model's own forward kinematics.
        let probe = calibrate_robot(
            &nominal,
            &qs.iter()
                .enumerate()
                .map(|(i, q)| Observation {
                    q: *q,
                    pose: repeatability().true_pose(
                        &Pose::from_json(&nominal.base_pose).compose(&nominal_model.holder_pose(q)),
                        seed,
                        i,
                    ),
                })
                .collect::<Vec<_>>(),
        )
        .unwrap();
        let mut rng = SmallRng::seed_from_u64(seed);
        let truth_p: Vec<f64> = (0..PARAMETER_COUNT)
            .map(|k| {
                let size = Kind::of(k).typical_size();
                if probe.parameters[k].identified {
                    rng.random_range(-size..size)
                } else {
                    0.0
                }
            })
            .collect();
        let true_setup = chain.setup(&nominal, &truth_p);
        let true_model = RobotModel::for_setup(&true_setup).unwrap();
        let true_base = Pose::from_json(&true_setup.base_pose);
        let observations: Vec<Observation> = qs
            .iter()
            .enumerate()
            .map(|(i, q)| Observation {
                q: *q,
                pose: repeatability().true_pose(
                    &true_base.compose(&true_model.holder_pose(q)),
                    1000 + seed,
                    i,
                ),
            })
            .collect();
        let result = calibrate_robot(&nominal, &observations).unwrap();
        for (k, p) in result.parameters.iter().enumerate() {
            let Some(std) = p.std else { continue };
            let to_unit = if Kind::of(k).is_angle() {
                180.0 / std::f64::consts::PI
            } else {
                1.0
            };
            let error = (p.value - truth_p[k] * to_unit).abs();
            assert!(
                error <= 4.0 * std,
                "seed {seed}: {} off by {error} {} (std {std})",
                p.name,
                p.unit
            );
            within1 += usize::from(error <= std);
            within2 += usize::from(error <= 2.0 * std);
            total += 1;
        }
    }
    let (f1, f2) = (within1 as f64 / total as f64, within2 as f64 / total as f64);
    eprintln!(
        "{total} estimates: {:.0} % within 1 std, {:.0} % within 2 std",
        100.0 * f1,
        100.0 * f2
    );
    assert!(total > 100);
    assert!(f1 >= 0.55 && f2 >= 0.88, "{f1} {f2}");
}

#[test]
fn a_circle_leaves_joint_parameters_unidentified_and_says_what_would_identify_them() {
    let setup = Setup::paper();
    let nominal = setup.robot.clone().unwrap();
    let qs = planned(&setup, &Trajectory::paper_circle(36));
    let truth = KinematicError::draw(1.0, 4)
        .unwrap()
        .true_robot(&nominal)
        .unwrap();
    let result = calibrate_robot(&nominal, &observe(&truth, &qs, 4)).unwrap();
    let not: Vec<&ParameterEstimate> = result.parameters.iter().filter(|p| !p.identified).collect();
    for p in &result.parameters {
        eprintln!("{:<24} {:>10.5} {:?} {}", p.name, p.value, p.std, p.note);
    }
    for p in &not {
        assert_eq!(p.value, 0.0, "{} is not fitted", p.name);
        assert!(!p.note.is_empty(), "{}", p.name);
    }
    let joint1 = &result.parameters[12];
    assert_eq!(joint1.name, "joint 1 zero offset");
    assert!(
        !joint1.identified && joint1.note.contains("redundant with the base"),
        "{}",
        joint1.note
    );
    let by_views: Vec<&&ParameterEstimate> = not
        .iter()
        .filter(|p| p.note.contains("wider range"))
        .collect();
    assert!(
        !by_views.is_empty(),
        "{} left to the trajectory",
        by_views.len()
    );
    assert!(result
        .suggestions
        .iter()
        .any(|s| s.contains("\"calibration\"")));
    // A richer trajectory identifies more.
    let rich = calibrate_robot(
        &nominal,
        &observe(&truth, &planned(&setup, &calibration_views(40)), 4),
    )
    .unwrap();
    let count = |r: &RobotCalibration| r.parameters.iter().filter(|p| p.identified).count();
    eprintln!(
        "circle identifies {}, calibration views {}",
        count(&result),
        count(&rich)
    );
    assert!(count(&rich) > count(&result));
    for p in result.parameters.iter().filter(|p| p.identified) {
        assert!(p.std.is_some_and(f64::is_finite), "{}", p.name);
    }
    assert!(result.after.median_mm < result.before.median_mm);
}

#[test]
fn plans_with_the_corrected_setup_keep_their_clearance_in_the_true_lab() {
    let setup = Setup::paper();
    let nominal = setup.robot.clone().unwrap();
    let truth = KinematicError::draw(1.0, 5)
        .unwrap()
        .true_robot(&nominal)
        .unwrap();
    let calibration_q = planned(&setup, &calibration_views(40));
    let result = calibrate_robot(&nominal, &observe(&truth, &calibration_q, 5)).unwrap();
    let corrected = with_robot(&setup, &result.robot);
    let options = PlanOptions::default();
    let the_plan = plan(&corrected, &Trajectory::paper_circle(36), &options).unwrap();
    let true_lab = with_robot(&setup, &truth.record.true_robot);
    let true_robot = PlacedRobot::from_setup(&true_lab).unwrap();
    let scene = Scene::from_setup(&true_lab, options.margin_mm).unwrap();
    let mut worst_mm: f64 = 0.0;
    let mut reached = Vec::new();
    for w in &the_plan.waypoints {
        let q = JointVector::from(w.joints_rad);
        let placed = true_robot.place(&q);
        let clearance = scene.clearance(&true_robot.body, &placed).obstacle.unwrap();
        assert!(
            clearance.distance_mm >= options.margin_mm,
            "waypoint {}: {} mm in the true lab",
            w.index,
            clearance.distance_mm
        );
        worst_mm = worst_mm.max((clearance.distance_mm - w.clearance_mm).abs());
        let (_, reached_mm) = true_robot
            .holder_pose(&q)
            .distance_to(&Pose::from_json(&w.target));
        assert!(
            reached_mm < 0.5,
            "waypoint {}: true holder {reached_mm} mm from the target",
            w.index
        );
        reached.push(reached_mm);
    }
    reached.sort_by(f64::total_cmp);
    eprintln!(
        "true holder from the target: median {:.3} mm, max {:.3} mm",
        reached[reached.len() / 2],
        reached[reached.len() - 1]
    );
    assert!(reached[reached.len() / 2] < 0.15);
    eprintln!("stated vs true clearance: at most {worst_mm:.3} mm apart");
    assert!(worst_mm < 0.3);
}

//! Step 4: the regrasp between two passes — a hand-over pose reachable in both grasps,
//! checked paths to and from it, and the timed `"regrasp"` segment with its stop.

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::robot::planner::{
    joint_path as checked_path, PlacedRobot, PlanOptions, RegraspStep, Segment, TimedPoint,
};
use crate::robot::scene::Scene;
use crate::robot::timing::{time_path, TimingLimits};
use crate::robot::trajectory::upright_pose;
use crate::robot::{IkOptions, IkSolver, JointVector, SegmentChecker, Tip};
use nalgebra::{UnitQuaternion, Vector3};

/// The hand-over pose between two grasps and the joints of both (step 4).
fn hand_over(
    from: &PlacedRobot,
    to: &PlacedRobot,
    scene: &Scene,
    q_from: &JointVector,
    q_to: &JointVector,
    isocentre: &Vector3<f64>,
) -> Option<(Pose, JointVector, JointVector)> {
    let solve = |robot: &PlacedRobot, pose: &Pose, seed: &JointVector| {
        let solver = IkSolver::new(&robot.model, Tip::Holder, IkOptions::default());
        let goal = robot.base.inverse().compose(pose).iso;
        let q = solver.solve(&goal, seed).ok()?.q;
        scene
            .collision(&robot.body, &robot.place(&q))
            .is_none()
            .then_some(q)
    };
    // Above the beam (−y is up), in front of the source, then nearer the robot.
    for up in [150.0, 200.0, 250.0] {
        for along in [0.0, -100.0, 100.0] {
            for turn_deg in [0.0f64, 90.0, -90.0, 180.0] {
                let upright = upright_pose(&(isocentre + Vector3::new(0.0, -up, along)));
                let spin =
                    UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), turn_deg.to_radians());
                let pose = Pose::new(spin * upright.rotation(), upright.translation_mm());
                if let (Some(a), Some(b)) = (solve(from, &pose, q_from), solve(to, &pose, q_to)) {
                    return Some((pose, a, b));
                }
            }
        }
    }
    None
}

/// A collision-checked joint path from `a` to `b` for `robot` (straight, one via point,
/// or RRT-Connect).
fn joint_path(
    robot: &PlacedRobot,
    scene: &Scene,
    options: &PlanOptions,
    a: &JointVector,
    b: &JointVector,
) -> Option<Vec<JointVector>> {
    let checker = SegmentChecker::with_max_step(&robot.model, options.check_step_mm);
    let mut buf = Vec::new();
    let mut is_valid = |q: &JointVector| {
        robot.link_poses_src(q, &mut buf);
        scene
            .collision(&robot.body, &robot.body.place(&buf))
            .is_none()
    };
    checked_path(&checker, a, b, &mut is_valid)
        .ok()
        .map(|(path, _)| path)
}

/// Appends `path`, timed for `robot`, to `points` from time `t` (skipping its first point
/// when `points` already ends there); returns the end time.
fn push_timed(
    points: &mut Vec<TimedPoint>,
    robot: &PlacedRobot,
    options: &PlanOptions,
    path: &[JointVector],
    t: f64,
    include_first: bool,
) -> f64 {
    let limits = TimingLimits::with_margins(
        &robot.model,
        options.velocity_scale,
        options.acceleration_scale,
    );
    let timed = time_path(path, &limits);
    if include_first {
        points.push(TimedPoint {
            t_s: t,
            joints_rad: path[0].into(),
        });
    }
    points.extend(timed.segments.iter().map(|s| TimedPoint {
        t_s: t + s.start_s + s.duration_s(),
        joints_rad: s.to.into(),
    }));
    t + timed.duration_s()
}

/// Step 4 between pass `a` (ending at `q_a`) and pass `b` (starting at `q_b`).
#[allow(clippy::too_many_arguments)]
pub(super) fn regrasp_segment(
    robots: (&PlacedRobot, &PlacedRobot),
    names: (&str, &str),
    indices: (usize, usize),
    scene: &Scene,
    options: &PlanOptions,
    (q_a, q_b): (&JointVector, &JointVector),
    isocentre: &Vector3<f64>,
    start_s: f64,
) -> Result<Segment> {
    let (from, to) = robots;
    let fail = |what: &str| {
        Error::invalid(format!(
            "regrasp from {} (after waypoint {}) to {} (before waypoint {}): {what}",
            names.0, indices.0, names.1, indices.1
        ))
    };
    let (pose, h_a, h_b) = hand_over(from, to, scene, q_a, q_b, isocentre)
        .ok_or_else(|| fail("no hand-over pose above the beam is reachable in both grasps"))?;
    let approach = joint_path(from, scene, options, q_a, &h_a)
        .ok_or_else(|| fail("no collision-free path to the hand-over pose"))?;
    let depart = joint_path(to, scene, options, &h_b, q_b)
        .ok_or_else(|| fail("no collision-free path from the hand-over pose"))?;
    let mut points = Vec::new();
    let t = push_timed(&mut points, from, options, &approach, start_s, true);
    let stop_point = points.len() - 1;
    let end = push_timed(&mut points, to, options, &depart, t, true);
    Ok(Segment {
        from_index: indices.0,
        to_index: indices.1,
        kind: "regrasp".to_string(),
        reconfiguration: false,
        start_s,
        duration_s: end - start_s,
        points,
        regrasp: Some(RegraspStep {
            stop: true,
            from_grasp: names.0.to_string(),
            to_grasp: names.1.to_string(),
            stop_point,
            hand_over_pose: pose.to_json(),
            instruction: format!(
                "stop: the holder is at the hand-over pose; put it into the fixture (or hold it), open the hand, regrasp it by the {} grip, then continue",
                names.1
            ),
        }),
    })
}

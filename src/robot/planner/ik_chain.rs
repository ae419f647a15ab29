//! IK along the waypoints: each solution seeded by the previous one, checked for
//! collisions and beam occlusion, failures given a reason; and the start seeds tried.

use super::{PlacedRobot, PlanOptions, Rejection};
use crate::geometry::Pose;
use crate::robot::occlusion::BeamCone;
use crate::robot::scene::{PlacedBody, Scene};
use crate::robot::{neutral_q, IkFailure, IkSolver, JointVector, RobotModel, DOF};

/// What is wrong with one configuration, if anything: collision or beam occlusion.
pub(crate) fn waypoint_problem(
    robot: &PlacedRobot,
    scene: &Scene,
    cone: &BeamCone,
    placed: &PlacedBody,
) -> Option<String> {
    if let Some(c) = scene.obstacle_collision(&robot.body, placed) {
        return Some(format!(
            "collision: {} is {:.1} mm from {} (margin {} mm)",
            c.link, c.distance_mm, c.other, scene.margin_mm
        ));
    }
    if let Some(c) = robot.body.self_collision(placed) {
        return Some(format!("self-collision: {} touches {}", c.link, c.other));
    }
    let occluding = cone.occluding_shapes(&robot.body, placed, robot.model.holder_link());
    if !occluding.is_empty() {
        return Some(format!(
            "beam occluded by {} (inside the X-ray cone of the holder)",
            occluding.join(", ")
        ));
    }
    None
}

fn ik_reason(model: &RobotModel, failure: &IkFailure) -> String {
    let (lo, hi) = (model.lower_rad(), model.upper_rad());
    let at_limit: Vec<String> = (0..DOF)
        .filter(|&j| {
            let q = failure.best_q[j];
            (q - lo[j]).abs() < 1e-6 || (hi[j] - q).abs() < 1e-6
        })
        .map(|j| format!("joint {}", j + 1))
        .collect();
    if at_limit.is_empty() || failure.position_error_mm > 50.0 {
        format!("unreachable: {failure}")
    } else {
        format!(
            "joint-limited ({} at a limit): {failure}",
            at_limit.join(", ")
        )
    }
}

/// One waypoint after IK and checks.
pub(super) struct Solved {
    pub(super) index: usize,
    pub(super) q: JointVector,
    pub(super) target: Pose,
    pub(super) reconfiguration: bool,
}

/// What the IK chain checks each waypoint against.
pub(super) struct Checks<'a> {
    pub(super) robot: &'a PlacedRobot,
    pub(super) scene: &'a Scene,
    pub(super) solver: &'a IkSolver<'a>,
    pub(super) options: &'a PlanOptions,
    pub(super) sdd_mm: f64,
}

/// IK along the waypoints from `start_seed`; returns solutions and rejections. Every
/// solution is collision-checked, and with `check_beam` also occlusion-checked.
pub(super) fn chain(
    checks: &Checks,
    targets: &[Pose],
    start_seed: &JointVector,
    check_beam: bool,
) -> (Vec<Solved>, Vec<Rejection>) {
    let Checks {
        robot,
        scene,
        solver,
        options,
        sdd_mm,
    } = *checks;
    let base_inv = robot.base.inverse();
    let mut seed = *start_seed;
    let mut solved = Vec::with_capacity(targets.len());
    let mut rejected = Vec::new();
    let mut buf = Vec::new();
    for (index, target) in targets.iter().enumerate() {
        let goal = base_inv.compose(target).iso;
        let solution = match solver.solve(&goal, &seed) {
            Ok(s) => s,
            Err(failure) => {
                rejected.push(Rejection {
                    index,
                    reason: ik_reason(&robot.model, &failure),
                });
                continue;
            }
        };
        robot.link_poses_src(&solution.q, &mut buf);
        let placed = robot.body.place(&buf);
        let problem = if check_beam {
            match BeamCone::new(
                target,
                options.holder_cylinder_mm.0 / 2.0,
                options.holder_cylinder_mm.1,
                sdd_mm,
            ) {
                Ok(cone) => waypoint_problem(robot, scene, &cone, &placed),
                Err(e) => Some(e.to_string()),
            }
        } else {
            scene
                .collision(&robot.body, &placed)
                .map(|c| format!("collision: {} / {}", c.link, c.other))
        };
        if let Some(reason) = problem {
            rejected.push(Rejection { index, reason });
            continue;
        }
        // The first waypoint's IK may search freely; later ones should follow the branch.
        let reconfiguration = !solved.is_empty() && solution.restarts > 0;
        seed = solution.q;
        solved.push(Solved {
            index,
            q: solution.q,
            target: *target,
            reconfiguration,
        });
    }
    (solved, rejected)
}

/// Seeds tried for the first waypoint: Franka's ready pose with joints 1 and 7 spread
/// over their ranges (a full circle needs joint 7 to start near the end of its range
/// opposite to the turn).
pub(crate) fn start_seeds() -> Vec<JointVector> {
    let mut seeds = Vec::new();
    for q7 in [-2.4, 0.0, 2.4] {
        for q1 in [-0.8, 0.0, 0.8] {
            let mut q = neutral_q();
            q[0] = q1;
            q[6] = q7;
            seeds.push(q);
        }
    }
    seeds
}

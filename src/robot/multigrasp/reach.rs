//! Step 1: how one grasp reaches each view — along the trajectory, IK seeded by the
//! previous reached view, each view retried at rolls about the beam (nearest to the
//! previous view's roll first), with the full waypoint checks.

use crate::geometry::{Pose, Setup};
use crate::robot::occlusion::BeamCone;
use crate::robot::planner::{start_seeds, waypoint_problem, PlacedRobot, PlanOptions};
use crate::robot::scene::Scene;
use crate::robot::{neutral_q, IkOptions, IkSolver, Tip, DOF};
use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};

/// Rolls (degrees) about the beam a view may be taken at, in order of preference.
const ROLLS_DEG: [f64; 12] = [
    0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0,
];

/// IK restarts of the first, quick try of every roll of a view.
const QUICK_IK_RESTARTS: usize = 3;

/// The holder pose `target` turned by `roll_rad` about the beam through its centre.
pub fn rolled_about_beam(target: &Pose, roll_rad: f64) -> Pose {
    let t = target.translation_mm();
    let axis = Unit::new_normalize(if t.norm() > 0.0 { t } else { Vector3::z() });
    let turn = UnitQuaternion::from_axis_angle(&axis, roll_rad);
    Pose::new(turn * target.rotation(), t)
}

/// How one grasp reaches each view: the roll (rad) it takes it at, or why it cannot.
pub(super) type Reach = Vec<std::result::Result<f64, String>>;

/// Rolls to try after `previous`, nearest first.
fn roll_order(previous: f64) -> Vec<f64> {
    let mut rolls: Vec<f64> = ROLLS_DEG.iter().map(|d| d.to_radians()).collect();
    let gap = |r: f64| {
        let d = (r - previous).rem_euclid(std::f64::consts::TAU);
        d.min(std::f64::consts::TAU - d)
    };
    rolls.sort_by(|a, b| gap(*a).total_cmp(&gap(*b)));
    rolls
}

/// Poses relative to the holder of the links rigid with it (joint 7's link and all below
/// it: flange, hand, holder); `None` for the links the other joints move.
fn rigid_with_holder(robot: &PlacedRobot) -> Vec<Option<Isometry3<f64>>> {
    let mut buf = Vec::new();
    robot.link_poses_src(&neutral_q(), &mut buf);
    let holder = buf[robot.model.holder_link()];
    let last = robot.model.joints()[DOF - 1].link;
    let links = robot.model.links();
    (0..links.len())
        .map(|l| {
            let mut at = Some(l);
            while let Some(a) = at {
                if a == last {
                    return Some(holder.inverse() * buf[l]);
                }
                at = links[a].parent;
            }
            None
        })
        .collect()
}

/// The shapes rigid with the holder that the beam cone of `pose` meets — known before any
/// IK, since they move with the holder (the other links are placed far away).
fn rigid_occluders(
    robot: &PlacedRobot,
    rigid: &[Option<Isometry3<f64>>],
    pose: &Pose,
    cone: &BeamCone,
    buf: &mut Vec<Isometry3<f64>>,
) -> Vec<String> {
    let far = Isometry3::translation(0.0, 0.0, -1e7);
    buf.clear();
    buf.extend(rigid.iter().map(|r| r.map_or(far, |r| pose.iso * r)));
    let placed = robot.body.place(buf);
    cone.occluding_shapes(&robot.body, &placed, robot.model.holder_link())
}

/// Step 1 of the module docs for one grasp: the roll each view is reached at, or why not.
pub(super) fn reach(
    setup: &Setup,
    robot: &PlacedRobot,
    scene: &Scene,
    targets: &[Pose],
    options: &PlanOptions,
) -> Reach {
    let solver = IkSolver::new(&robot.model, Tip::Holder, IkOptions::default());
    // Rolls are tried first with few IK restarts (a roll the previous solution's branch
    // reaches is also the one nearest in joint space), then with the full search.
    let quick = IkSolver::new(
        &robot.model,
        Tip::Holder,
        IkOptions {
            max_restarts: QUICK_IK_RESTARTS,
            max_far_restarts: QUICK_IK_RESTARTS,
            ..IkOptions::default()
        },
    );
    let base_inv = robot.base.inverse();
    let rigid = rigid_with_holder(robot);
    let mut seed = start_seeds()[0];
    let mut roll = 0.0;
    let mut buf = Vec::new();
    let (diameter, height) = options.holder_cylinder_mm;
    targets
        .iter()
        .map(|target| {
            // Turning about the beam turns the cone with the holder: whether the links
            // rigid with it occlude does not depend on the roll.
            let cone = BeamCone::new(target, diameter / 2.0, height, setup.sdd_mm)
                .map_err(|e| e.to_string())?;
            let occluding = rigid_occluders(robot, &rigid, target, &cone, &mut buf);
            if !occluding.is_empty() {
                return Err(format!(
                    "beam occluded by {} (inside the X-ray cone of the holder)",
                    occluding.join(", ")
                ));
            }
            let mut first_reason = None;
            // Rolls whose quick IK failed, for the full search.
            let mut unsolved = Vec::new();
            for (ik, rolls) in [(&quick, roll_order(roll)), (&solver, Vec::new())] {
                let rolls = if rolls.is_empty() {
                    std::mem::take(&mut unsolved)
                } else {
                    rolls
                };
                for r in rolls {
                    let pose = rolled_about_beam(target, r);
                    let cone = BeamCone::new(&pose, diameter / 2.0, height, setup.sdd_mm)
                        .map_err(|e| e.to_string())?;
                    let goal = base_inv.compose(&pose).iso;
                    let solution = match ik.solve(&goal, &seed) {
                        Ok(s) => s,
                        Err(failure) => {
                            if std::ptr::eq(ik, &quick) {
                                unsolved.push(r);
                            } else {
                                first_reason
                                    .get_or_insert_with(|| format!("unreachable: {failure}"));
                            }
                            continue;
                        }
                    };
                    robot.link_poses_src(&solution.q, &mut buf);
                    let placed = robot.body.place(&buf);
                    match waypoint_problem(robot, scene, &cone, &placed) {
                        Some(reason) => {
                            first_reason.get_or_insert(reason);
                        }
                        None => {
                            seed = solution.q;
                            roll = r;
                            return Ok(r);
                        }
                    }
                }
            }
            Err(first_reason.unwrap_or_else(|| "no roll tried".to_string()))
        })
        .collect()
}

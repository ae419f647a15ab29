//! The planner: trajectory waypoints → IK (each seeded by the previous solution) → collision
//! and beam-occlusion checks → joint-space paths between waypoints (straight segments
//! checked every 2 mm of robot motion, RRT-Connect where they are blocked) → timing.
//!
//! Frames: target and forward-kinematics poses are holder poses in the source frame (mm);
//! the robot works in its base frame, placed by the setup's `base_pose`.
//!
//! A waypoint whose seeded IK fails but that a random restart reaches is a
//! **reconfiguration**: the arm moves between two acquisitions through a joint path that
//! may turn the holder away and back (a circle needs one where the wrist runs out of
//! range). Such segments are marked in the plan, never hidden.

use super::occlusion::BeamCone;
use super::scene::{Clearance, PlacedBody, RobotBody, Scene};
use super::timing::{time_path, TimingLimits};
use super::trajectory::Trajectory;
use super::{
    neutral_q, rrt_connect, IkFailure, IkOptions, IkSolver, JointVector, RobotModel, RrtOptions,
    SegmentChecker, Tip, DOF,
};
use crate::error::{Error, Result};
use crate::geometry::{Pose, PoseJson, Setup};
use crate::holder::{Grasp, Holder, TriMesh};
use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Settings of [`plan`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOptions {
    /// Robot–obstacle safety margin (mm).
    pub margin_mm: f64,
    /// Drop waypoints that cannot be planned (and say which) instead of failing.
    pub skip_unreachable: bool,
    /// Largest robot motion (mm) between two collision checks along a path.
    pub check_step_mm: f64,
    /// Fraction of the joint velocity limits (after libfranka's margins) used by the
    /// timing, in (0, 1].
    pub velocity_scale: f64,
    /// Fraction of the joint acceleration and jerk limits (after libfranka's margins) used
    /// by the timing, in (0, 1].
    pub acceleration_scale: f64,
    /// Outer diameter and height (mm) of the holder cylinder whose beam cone links must
    /// not enter.
    pub holder_cylinder_mm: (f64, f64),
}

impl Default for PlanOptions {
    fn default() -> Self {
        let holder = Holder::builtin();
        PlanOptions {
            margin_mm: 10.0,
            skip_unreachable: false,
            check_step_mm: super::DEFAULT_MAX_STEP_MM,
            velocity_scale: 0.9,
            acceleration_scale: 0.9,
            holder_cylinder_mm: (holder.cylinder.outer_diameter_mm, holder.cylinder.height_mm),
        }
    }
}

/// One planned waypoint (`plan.json` `waypoints[]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedWaypoint {
    /// Index of the waypoint in the trajectory.
    pub index: usize,
    /// Joint angles (rad), joint 1 first.
    pub joints_rad: [f64; DOF],
    /// The trajectory's target holder pose (source frame).
    pub target: PoseJson,
    /// The forward-kinematics holder pose of `joints_rad` (source frame).
    pub pose: PoseJson,
    /// Smallest distance (mm) from any robot link to any obstacle.
    pub clearance_mm: f64,
    /// The link of that smallest distance.
    pub clearance_link: String,
    /// The obstacle of that smallest distance.
    pub clearance_obstacle: String,
    /// Smallest distance (mm) between checked pairs of the robot's own links.
    pub self_clearance_mm: f64,
    /// The grasp (`grasps[].name`) the waypoint is taken in; absent in a one-grasp plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<String>,
}

/// One joint-space configuration of a segment with its time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimedPoint {
    /// Time since the start of the plan (s).
    pub t_s: f64,
    /// Joint angles (rad).
    pub joints_rad: [f64; DOF],
}

/// The motion between two consecutive planned waypoints (`plan.json` `segments[]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Trajectory index of the waypoint the segment leaves.
    pub from_index: usize,
    /// Trajectory index of the waypoint it reaches.
    pub to_index: usize,
    /// "direct" (the straight joint path), "via" (two straight pieces through one via
    /// point) or "rrt" (RRT-Connect, shortcut).
    pub kind: String,
    /// Whether the IK had to leave the previous solution's branch (see the module docs).
    pub reconfiguration: bool,
    /// Start time (s since the start of the plan).
    pub start_s: f64,
    /// Duration (s).
    pub duration_s: f64,
    /// The path's corner configurations with their times; the arm moves along straight
    /// joint-space lines between them, stopping at each (a jerk-limited rest-to-rest
    /// profile per line, the same for all joints: see `robot::timing`).
    pub points: Vec<TimedPoint>,
    /// Only on a `"regrasp"` segment between two passes: where the executor stops and the
    /// grasp changes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regrasp: Option<RegraspStep>,
}

/// The hand-over between two passes of a multi-grasp plan (`segments[].regrasp`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegraspStep {
    /// Always true: an executor must stop here until the grasp has been changed.
    pub stop: bool,
    /// The grasp before the stop (`points[..=stop_point]` are joints in this grasp).
    pub from_grasp: String,
    /// The grasp after it (`points[stop_point + 1..]`).
    pub to_grasp: String,
    /// Index into `points` of the hand-over configuration in `from_grasp`; the next point
    /// is the same holder pose held in `to_grasp`.
    pub stop_point: usize,
    /// The holder pose at the hand-over (source frame).
    pub hand_over_pose: PoseJson,
    /// What the operator (or a fixture) does there.
    pub instruction: String,
}

/// One pass of a multi-grasp plan (`plan.json` `passes[]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pass {
    /// The grasp (`grasps[].name`).
    pub grasp: String,
    /// Trajectory indices of the pass's waypoints, in acquisition order.
    pub indices: Vec<usize>,
    /// Start time of its first waypoint (s since the start of the plan).
    pub start_s: f64,
    /// Motion time from its first to its last waypoint (s).
    pub duration_s: f64,
    /// Smallest robot–obstacle clearance over its waypoints (mm).
    pub min_clearance_mm: f64,
}

/// A waypoint left out of the plan and why (`plan.json` `dropped[]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rejection {
    /// Trajectory index.
    pub index: usize,
    /// What is wrong with it.
    pub reason: String,
}

/// The summary `robct plan` prints and `plan.json` carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanSummary {
    /// Waypoints in the trajectory.
    pub trajectory_waypoints: usize,
    /// Waypoints planned.
    pub planned_waypoints: usize,
    /// Smallest robot–obstacle clearance over the waypoints (mm).
    pub min_clearance_mm: f64,
    /// Where it is: "link / obstacle" at waypoint `min_clearance_index`.
    pub min_clearance_between: String,
    /// Trajectory index of that waypoint.
    pub min_clearance_index: usize,
    /// Total motion time (s).
    pub motion_time_s: f64,
    /// Segments planned by RRT-Connect.
    pub rrt_segments: usize,
    /// Segments that reconfigure the arm.
    pub reconfigurations: usize,
}

/// `plan.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Format tag: "robct-plan".
    pub format: String,
    /// The lab used (relative paths resolved).
    pub setup: Setup,
    /// The trajectory planned.
    pub trajectory: Trajectory,
    /// Robot–obstacle safety margin used (mm).
    pub margin_mm: f64,
    /// Totals.
    pub summary: PlanSummary,
    /// Waypoints in acquisition order.
    pub waypoints: Vec<PlannedWaypoint>,
    /// Motions between consecutive waypoints.
    pub segments: Vec<Segment>,
    /// Waypoints left out with `--skip-unreachable` (in a multi-grasp plan: the views no
    /// grasp reaches, with each grasp's reason).
    #[serde(default)]
    pub dropped: Vec<Rejection>,
    /// The grasps of a multi-grasp plan (absent in a one-grasp plan).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub grasps: Vec<Grasp>,
    /// Its passes, one per grasp, in acquisition order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub passes: Vec<Pass>,
}

/// The robot of a setup: model (built-in or the setup's URDF, holder re-mounted per
/// `holder_in_flange`), base pose, collision body.
pub struct PlacedRobot {
    /// The kinematic model.
    pub model: RobotModel,
    /// Base frame → source frame (mm).
    pub base: Pose,
    /// Collision shapes.
    pub body: RobotBody,
}

impl PlacedRobot {
    /// The robot a setup describes; an error if it has none.
    pub fn from_setup(setup: &Setup) -> Result<PlacedRobot> {
        let robot = setup.robot.as_ref().ok_or_else(|| {
            Error::invalid("the setup has no `robot` section: planning needs one")
        })?;
        PlacedRobot::for_grasp(setup, &Pose::from_json(&robot.holder_in_flange), None)
    }

    /// The robot of a setup holding the holder at `holder_in_flange` (a grasp), its
    /// holder's collision shape replaced by `holder_mesh` when given (a holder variant).
    pub fn for_grasp(
        setup: &Setup,
        holder_in_flange: &Pose,
        holder_mesh: Option<&TriMesh>,
    ) -> Result<PlacedRobot> {
        let robot = setup.robot.as_ref().ok_or_else(|| {
            Error::invalid("the setup has no `robot` section: planning needs one")
        })?;
        let mut model = RobotModel::for_setup(robot)?;
        model.set_holder_in_flange(&holder_in_flange.iso);
        if let Some(mesh) = holder_mesh {
            model.set_holder_mesh(mesh.vertices_mm.clone(), mesh.triangles.clone());
        }
        let body = RobotBody::from_model(&model)?;
        Ok(PlacedRobot {
            model,
            base: Pose::from_json(&robot.base_pose),
            body,
        })
    }

    /// Link poses in the source frame (mm) for joints `q`, written into `buf`.
    pub fn link_poses_src(&self, q: &JointVector, buf: &mut Vec<Isometry3<f64>>) {
        buf.resize(self.model.links().len(), Isometry3::identity());
        self.model.link_poses_into(q, buf);
        for pose in buf.iter_mut() {
            *pose = self.base.iso * *pose;
        }
    }

    /// The collision shapes placed for joints `q`.
    pub fn place(&self, q: &JointVector) -> PlacedBody {
        let mut buf = Vec::new();
        self.link_poses_src(q, &mut buf);
        self.body.place(&buf)
    }

    /// The holder pose in the source frame for joints `q`.
    pub fn holder_pose(&self, q: &JointVector) -> Pose {
        self.base.compose(&self.model.holder_pose(q))
    }
}

/// How a joint path between two waypoints was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PathKind {
    /// The straight joint-space segment.
    Direct,
    /// Two straight pieces through one via point.
    Via,
    /// RRT-Connect, shortcut.
    Rrt,
}

impl PathKind {
    /// The `segments[].kind` of plan.json.
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            PathKind::Direct => "direct",
            PathKind::Via => "via",
            PathKind::Rrt => "rrt",
        }
    }
}

/// Offsets (rad) of the via points tried before RRT-Connect, smallest first.
const VIA_OFFSETS_RAD: [f64; 3] = [0.3, 0.6, 1.0];

/// Random via points tried per offset after the one-joint ones.
const VIA_RANDOM_PER_OFFSET: usize = 24;

/// A path `a → m → b` through one via point `m`, each piece checked as any segment: the
/// straight line's midpoint with one joint moved by an offset, then (seeded, reproducible)
/// points of the line's middle third moved by up to the offset in every joint. Most
/// blocked segments between neighbouring views need only a small step aside, which this
/// finds with a few hundred checks where RRT-Connect needs tens of thousands.
fn via_path(
    checker: &SegmentChecker,
    a: &JointVector,
    b: &JointVector,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> Option<Vec<JointVector>> {
    use rand::{RngExt, SeedableRng};
    let mut try_via = |m: JointVector| {
        let path = [*a, m, *b];
        pieces_valid(checker, &path, &mut *is_valid).then(|| path.to_vec())
    };
    let middle = (a + b) * 0.5;
    for offset in VIA_OFFSETS_RAD {
        for joint in 0..DOF {
            for sign in [1.0, -1.0] {
                let mut m = middle;
                m[joint] += sign * offset;
                if let Some(path) = try_via(m) {
                    return Some(path);
                }
            }
        }
    }
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x7669_6131);
    for offset in VIA_OFFSETS_RAD {
        for _ in 0..VIA_RANDOM_PER_OFFSET {
            let along = rng.random_range(1.0 / 3.0..=2.0 / 3.0);
            let shift = JointVector::from_fn(|_, _| rng.random_range(-offset..=offset));
            if let Some(path) = try_via(a + (b - a) * along + shift) {
                return Some(path);
            }
        }
    }
    None
}

/// Whether every piece of the joint path `points` passes [`SegmentChecker::segment_valid`]
/// (the same configurations are checked), taken coarse to fine across all pieces at once:
/// a blocked candidate path fails at its coarsest blocked check, whichever piece it is in.
fn pieces_valid(
    checker: &SegmentChecker,
    points: &[JointVector],
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> bool {
    if !points
        .iter()
        .all(|p| checker.within_limits(p) && is_valid(p))
    {
        return false;
    }
    let pieces: Vec<(JointVector, JointVector, usize)> = points
        .windows(2)
        .map(|w| (w[0], w[1] - w[0], checker.steps(&w[0], &w[1])))
        .collect();
    let mut intervals: Vec<(usize, usize, usize)> =
        (0..pieces.len()).map(|k| (k, 0, pieces[k].2)).collect();
    let mut next = Vec::new();
    while !intervals.is_empty() {
        for &(k, lo, hi) in &intervals {
            if hi - lo < 2 {
                continue;
            }
            let mid = lo + (hi - lo) / 2;
            let (start, delta, n) = pieces[k];
            if !is_valid(&(start + delta * (mid as f64 / n as f64))) {
                return false;
            }
            next.push((k, lo, mid));
            next.push((k, mid, hi));
        }
        std::mem::swap(&mut intervals, &mut next);
        next.clear();
    }
    true
}

/// A checked joint path from `a` to `b`: the straight segment, else one via point, else
/// RRT-Connect (the expensive fallback). Every piece passes `checker` with `is_valid`.
pub(crate) fn joint_path(
    checker: &SegmentChecker,
    a: &JointVector,
    b: &JointVector,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> std::result::Result<(Vec<JointVector>, PathKind), super::RrtError> {
    if checker.segment_valid(a, b, &mut *is_valid) {
        return Ok((vec![*a, *b], PathKind::Direct));
    }
    if let Some(path) = via_path(checker, a, b, is_valid) {
        return Ok((path, PathKind::Via));
    }
    let path = rrt_connect(a, b, checker, &mut *is_valid, &RrtOptions::default())?;
    let kind = if path.len() > 2 {
        PathKind::Rrt
    } else {
        PathKind::Direct
    };
    Ok((path, kind))
}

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
struct Solved {
    index: usize,
    q: JointVector,
    target: Pose,
    reconfiguration: bool,
}

/// What the IK chain checks each waypoint against.
struct Checks<'a> {
    robot: &'a PlacedRobot,
    scene: &'a Scene,
    solver: &'a IkSolver<'a>,
    options: &'a PlanOptions,
    sdd_mm: f64,
}

/// IK along the waypoints from `start_seed`; returns solutions and rejections. Every
/// solution is collision-checked, and with `check_beam` also occlusion-checked.
fn chain(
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

/// Plans `trajectory` in `setup`: every waypoint reachable, collision-free (margin
/// `options.margin_mm`) and out of the beam, every path between them checked; or an error
/// listing each waypoint that is not (index and reason). With
/// `options.skip_unreachable` such waypoints are dropped and listed in [`Plan::dropped`].
pub fn plan(setup: &Setup, trajectory: &Trajectory, options: &PlanOptions) -> Result<Plan> {
    let robot = PlacedRobot::from_setup(setup)?;
    let scene = Scene::from_setup(setup, options.margin_mm)?;
    plan_in(setup, &robot, &scene, trajectory, options)
}

/// [`plan`] with the robot and scene already built (the benchmark reuses them).
pub fn plan_in(
    setup: &Setup,
    robot: &PlacedRobot,
    scene: &Scene,
    trajectory: &Trajectory,
    options: &PlanOptions,
) -> Result<Plan> {
    trajectory
        .validate()
        .map_err(|e| Error::invalid(format!("trajectory: {e}")))?;
    for (name, x) in [
        ("velocity_scale", options.velocity_scale),
        ("acceleration_scale", options.acceleration_scale),
    ] {
        if !(x > 0.0 && x <= 1.0) {
            return Err(Error::invalid(format!(
                "{name} must be in (0, 1] (got {x})"
            )));
        }
    }
    if !(options.check_step_mm > 0.0 && options.check_step_mm.is_finite()) {
        return Err(Error::invalid(format!(
            "check_step_mm must be a positive length (got {})",
            options.check_step_mm
        )));
    }
    let targets = trajectory.poses();
    let solver = IkSolver::new(&robot.model, Tip::Holder, IkOptions::default());
    let checks = Checks {
        robot,
        scene,
        solver: &solver,
        options,
        sdd_mm: setup.sdd_mm,
    };
    // Pick the start seed whose chain plans the most waypoints with the fewest
    // reconfigurations (IK and collisions only: cheap), then plan with it in full.
    let scores: Vec<(usize, usize, usize)> = start_seeds()
        .par_iter()
        .enumerate()
        .map(|(k, seed)| {
            let (solved, _) = chain(&checks, &targets, seed, false);
            let reconfigurations = solved.iter().filter(|s| s.reconfiguration).count();
            (usize::MAX - solved.len(), reconfigurations, k)
        })
        .collect();
    let best = scores.iter().min().expect("there are start seeds").2;
    let (solved, mut rejected) = chain(&checks, &targets, &start_seeds()[best], true);

    // Paths between consecutive solved waypoints, in parallel.
    let checker = SegmentChecker::with_max_step(&robot.model, options.check_step_mm);
    let paths: Vec<std::result::Result<(Vec<JointVector>, PathKind), String>> = solved
        .par_windows(2)
        .map_init(Vec::new, |buf, w| {
            let mut is_valid = |q: &JointVector| {
                robot.link_poses_src(q, buf);
                let placed = robot.body.place(buf);
                scene.collision(&robot.body, &placed).is_none()
            };
            joint_path(&checker, &w[0].q, &w[1].q, &mut is_valid).map_err(|e| e.to_string())
        })
        .collect();
    // A blocked path drops the waypoint it leads to (the next path then starts earlier).
    let mut keep = vec![true; solved.len()];
    for (k, p) in paths.iter().enumerate() {
        if let Err(reason) = p {
            keep[k + 1] = false;
            rejected.push(Rejection {
                index: solved[k + 1].index,
                reason: format!("no joint path from waypoint {}: {reason}", solved[k].index),
            });
        }
    }
    rejected.sort_by_key(|r| r.index);
    if !rejected.is_empty() && !options.skip_unreachable {
        let list: Vec<String> = rejected
            .iter()
            .map(|r| format!("  waypoint {}: {}", r.index, r.reason))
            .collect();
        return Err(Error::invalid(format!(
            "{} of {} waypoints cannot be planned (use --skip-unreachable to drop them):\n{}",
            rejected.len(),
            targets.len(),
            list.join("\n")
        )));
    }
    if keep.iter().all(|k| !k) || solved.is_empty() {
        return Err(Error::invalid(
            "no waypoint of the trajectory can be planned",
        ));
    }
    // Re-plan the paths that bridge dropped waypoints.
    let kept: Vec<&Solved> = solved
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(s, _)| s)
        .collect();
    let mut segment_paths = Vec::with_capacity(kept.len().saturating_sub(1));
    let mut buf = Vec::new();
    for w in kept.windows(2) {
        let direct = solved
            .iter()
            .position(|s| s.index == w[0].index)
            .filter(|&i| solved.get(i + 1).is_some_and(|n| n.index == w[1].index));
        let path = match direct.map(|i| &paths[i]) {
            Some(Ok(p)) => p.clone(),
            _ => {
                let mut is_valid = |q: &JointVector| {
                    robot.link_poses_src(q, &mut buf);
                    let placed = robot.body.place(&buf);
                    scene.collision(&robot.body, &placed).is_none()
                };
                joint_path(&checker, &w[0].q, &w[1].q, &mut is_valid).map_err(|e| {
                    Error::invalid(format!(
                        "no joint path from waypoint {} to {} after dropping the waypoints between: {e}",
                        w[0].index, w[1].index
                    ))
                })?
            }
        };
        segment_paths.push(path);
    }

    // Waypoint records with clearances (exact, in parallel).
    let waypoints: Vec<PlannedWaypoint> = kept
        .par_iter()
        .map(|s| {
            let placed = robot.place(&s.q);
            let Clearance {
                obstacle,
                self_pair,
            } = scene.clearance(&robot.body, &placed);
            let (clearance_mm, clearance_link, clearance_obstacle) = obstacle
                .map_or((f64::INFINITY, String::new(), String::new()), |c| {
                    (c.distance_mm, c.link, c.other)
                });
            PlannedWaypoint {
                index: s.index,
                joints_rad: s.q.into(),
                target: s.target.to_json(),
                pose: robot.holder_pose(&s.q).to_json(),
                clearance_mm,
                clearance_link,
                clearance_obstacle,
                self_clearance_mm: self_pair.map_or(f64::INFINITY, |c| c.distance_mm),
                grasp: None,
            }
        })
        .collect();

    // Timing: each straight piece rest to rest with a jerk-limited profile.
    let limits = TimingLimits::with_margins(
        &robot.model,
        options.velocity_scale,
        options.acceleration_scale,
    );
    let mut t = 0.0;
    let mut segments = Vec::with_capacity(segment_paths.len());
    for (w, (path, kind)) in kept.windows(2).zip(segment_paths) {
        let timed = time_path(&path, &limits);
        let start_s = t;
        let mut points = vec![TimedPoint {
            t_s: t,
            joints_rad: path[0].into(),
        }];
        points.extend(timed.segments.iter().map(|s| TimedPoint {
            t_s: start_s + s.start_s + s.duration_s(),
            joints_rad: s.to.into(),
        }));
        t += timed.duration_s();
        segments.push(Segment {
            from_index: w[0].index,
            to_index: w[1].index,
            kind: kind.as_str().to_string(),
            reconfiguration: w[1].reconfiguration,
            start_s,
            duration_s: t - start_s,
            points,
            regrasp: None,
        });
    }
    let min_w = waypoints
        .iter()
        .min_by(|a, b| a.clearance_mm.total_cmp(&b.clearance_mm))
        .expect("at least one waypoint");
    let summary = PlanSummary {
        trajectory_waypoints: targets.len(),
        planned_waypoints: waypoints.len(),
        min_clearance_mm: min_w.clearance_mm,
        min_clearance_between: format!("{} / {}", min_w.clearance_link, min_w.clearance_obstacle),
        min_clearance_index: min_w.index,
        motion_time_s: t,
        rrt_segments: segments.iter().filter(|s| s.kind == "rrt").count(),
        reconfigurations: segments.iter().filter(|s| s.reconfiguration).count(),
    };
    Ok(Plan {
        format: "robct-plan".to_string(),
        setup: setup.clone(),
        trajectory: trajectory.clone(),
        margin_mm: options.margin_mm,
        summary,
        waypoints,
        segments,
        dropped: rejected,
        grasps: Vec::new(),
        passes: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ObstacleShape;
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
        let t =
            Trajectory::from_json_str(r#"{"kind": "circle", "count": 120}"#, Path::new("t.json"))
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
        let at =
            |z: f64| super::super::trajectory::upright_pose(&Vector3::new(0.0, 0.0, z)).to_json();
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
}

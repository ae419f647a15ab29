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
//!
//! One file per concept: `plan_json` (the records of plan.json), `placed_robot` (the
//! setup's robot placed in the source frame), `ik_chain` (IK along the waypoints with
//! their checks), `joint_paths` (checked paths between two configurations); this file
//! holds the options and the pipeline, one named step per stage.

mod ik_chain;
mod joint_paths;
mod placed_robot;
mod plan_json;

#[cfg(test)]
mod tests;

pub(crate) use ik_chain::{start_seeds, waypoint_problem};
pub(crate) use joint_paths::{joint_path, PathKind};
pub use placed_robot::PlacedRobot;
pub use plan_json::{
    Pass, Plan, PlanSummary, PlannedWaypoint, RegraspStep, Rejection, Segment, TimedPoint,
};

use super::scene::{Clearance, Scene};
use super::timing::{time_path, TimingLimits};
use super::trajectory::Trajectory;
use super::{IkOptions, IkSolver, JointVector, SegmentChecker, Tip};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use ik_chain::{chain, Checks, Solved};
use nalgebra::Isometry3;
use rayon::prelude::*;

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
    check_inputs(trajectory, options)?;
    let targets = trajectory.poses();
    let solver = IkSolver::new(&robot.model, Tip::Holder, IkOptions::default());
    let checks = Checks {
        robot,
        scene,
        solver: &solver,
        options,
        sdd_mm: setup.sdd_mm,
    };
    let (solved, mut rejected) = solve_waypoints(&checks, &targets);
    let checker = SegmentChecker::with_max_step(&robot.model, options.check_step_mm);
    let paths = neighbour_paths(robot, scene, &checker, &solved);
    let keep = drop_blocked(&solved, &paths, &mut rejected);
    rejected.sort_by_key(|r| r.index);
    refuse_unplanned(&rejected, &keep, targets.len(), options)?;
    let kept: Vec<&Solved> = solved
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(s, _)| s)
        .collect();
    let segment_paths = bridge_paths(robot, scene, &checker, &solved, &paths, &kept)?;
    let waypoints = waypoint_records(robot, scene, &kept);
    let (segments, motion_time_s) = timed_segments(robot, options, &kept, segment_paths);
    let summary = summarise(targets.len(), &waypoints, &segments, motion_time_s);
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

/// A checked joint path and how it was found, or why none was.
type PathResult = std::result::Result<(Vec<JointVector>, PathKind), String>;

/// The trajectory valid, the timing scales in (0, 1] and the check step a positive length.
fn check_inputs(trajectory: &Trajectory, options: &PlanOptions) -> Result<()> {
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
    Ok(())
}

/// IK along the targets from the best start seed, with every check: the seed whose chain
/// plans the most waypoints with the fewest reconfigurations (IK and collisions only:
/// cheap), then the chain from it in full.
fn solve_waypoints(checks: &Checks, targets: &[Pose]) -> (Vec<Solved>, Vec<Rejection>) {
    let scores: Vec<(usize, usize, usize)> = start_seeds()
        .par_iter()
        .enumerate()
        .map(|(k, seed)| {
            let (solved, _) = chain(checks, targets, seed, false);
            let reconfigurations = solved.iter().filter(|s| s.reconfiguration).count();
            (usize::MAX - solved.len(), reconfigurations, k)
        })
        .collect();
    let best = scores.iter().min().expect("there are start seeds").2;
    chain(checks, targets, &start_seeds()[best], true)
}

/// Whether `robot` at `q` is free of obstacle and self collisions (`buf` holds its link
/// poses).
fn collision_free(
    robot: &PlacedRobot,
    scene: &Scene,
    q: &JointVector,
    buf: &mut Vec<Isometry3<f64>>,
) -> bool {
    robot.link_poses_src(q, buf);
    let placed = robot.body.place(buf);
    scene.collision(&robot.body, &placed).is_none()
}

/// Paths between consecutive solved waypoints, in parallel.
fn neighbour_paths(
    robot: &PlacedRobot,
    scene: &Scene,
    checker: &SegmentChecker,
    solved: &[Solved],
) -> Vec<PathResult> {
    solved
        .par_windows(2)
        .map_init(Vec::new, |buf, w| {
            let mut is_valid = |q: &JointVector| collision_free(robot, scene, q, buf);
            joint_path(checker, &w[0].q, &w[1].q, &mut is_valid).map_err(|e| e.to_string())
        })
        .collect()
}

/// Which solved waypoints stay: a blocked path drops the waypoint it leads to (the next
/// path then starts earlier), which is listed in `rejected` with the path's reason.
fn drop_blocked(
    solved: &[Solved],
    paths: &[PathResult],
    rejected: &mut Vec<Rejection>,
) -> Vec<bool> {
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
    keep
}

/// The error listing every rejected waypoint unless `options.skip_unreachable`; an error
/// too when nothing is left to plan.
fn refuse_unplanned(
    rejected: &[Rejection],
    keep: &[bool],
    trajectory_waypoints: usize,
    options: &PlanOptions,
) -> Result<()> {
    if !rejected.is_empty() && !options.skip_unreachable {
        let list: Vec<String> = rejected
            .iter()
            .map(|r| format!("  waypoint {}: {}", r.index, r.reason))
            .collect();
        return Err(Error::invalid(format!(
            "{} of {} waypoints cannot be planned (use --skip-unreachable to drop them):\n{}",
            rejected.len(),
            trajectory_waypoints,
            list.join("\n")
        )));
    }
    if keep.iter().all(|k| !k) {
        return Err(Error::invalid(
            "no waypoint of the trajectory can be planned",
        ));
    }
    Ok(())
}

/// The path of each segment between kept waypoints: the neighbour path where the two were
/// neighbours, else one planned again to bridge the dropped waypoints between them.
fn bridge_paths(
    robot: &PlacedRobot,
    scene: &Scene,
    checker: &SegmentChecker,
    solved: &[Solved],
    paths: &[PathResult],
    kept: &[&Solved],
) -> Result<Vec<(Vec<JointVector>, PathKind)>> {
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
                let mut is_valid = |q: &JointVector| collision_free(robot, scene, q, &mut buf);
                joint_path(checker, &w[0].q, &w[1].q, &mut is_valid).map_err(|e| {
                    Error::invalid(format!(
                        "no joint path from waypoint {} to {} after dropping the waypoints between: {e}",
                        w[0].index, w[1].index
                    ))
                })?
            }
        };
        segment_paths.push(path);
    }
    Ok(segment_paths)
}

/// Waypoint records with clearances (exact, in parallel).
fn waypoint_records(robot: &PlacedRobot, scene: &Scene, kept: &[&Solved]) -> Vec<PlannedWaypoint> {
    kept.par_iter()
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
        .collect()
}

/// The segments between kept waypoints, timed one after the other: each straight piece
/// rest to rest with a jerk-limited profile. Returns them and the total motion time (s).
fn timed_segments(
    robot: &PlacedRobot,
    options: &PlanOptions,
    kept: &[&Solved],
    segment_paths: Vec<(Vec<JointVector>, PathKind)>,
) -> (Vec<Segment>, f64) {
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
    (segments, t)
}

/// The plan's totals; the smallest clearance is the first waypoint's of equal ones.
fn summarise(
    trajectory_waypoints: usize,
    waypoints: &[PlannedWaypoint],
    segments: &[Segment],
    motion_time_s: f64,
) -> PlanSummary {
    let min_w = waypoints
        .iter()
        .min_by(|a, b| a.clearance_mm.total_cmp(&b.clearance_mm))
        .expect("at least one waypoint");
    PlanSummary {
        trajectory_waypoints,
        planned_waypoints: waypoints.len(),
        min_clearance_mm: min_w.clearance_mm,
        min_clearance_between: format!("{} / {}", min_w.clearance_link, min_w.clearance_obstacle),
        min_clearance_index: min_w.index,
        motion_time_s,
        rrt_segments: segments.iter().filter(|s| s.kind == "rrt").count(),
        reconfigurations: segments.iter().filter(|s| s.reconfiguration).count(),
    }
}

//! The records of `plan.json`: waypoints, timed segments, passes and regrasp steps of a
//! multi-grasp plan, dropped waypoints and the summary.

use crate::geometry::{PoseJson, Setup};
use crate::holder::Grasp;
use crate::robot::trajectory::Trajectory;
use crate::robot::DOF;
use serde::{Deserialize, Serialize};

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

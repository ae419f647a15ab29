//! Steps 3–4 put together into one plan.json (passes in order, regrasp segments between
//! them), and each waypoint's grasp and pass read back from such a plan.

use super::regrasp::regrasp_segment;
use super::PassPlan;
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::Grasp;
use crate::robot::planner::{Pass, PlacedRobot, Plan, PlanOptions, PlanSummary, Rejection};
use crate::robot::scene::Scene;
use crate::robot::trajectory::Trajectory;
use crate::robot::JointVector;

/// Steps 3–4 put together: one plan.json with the passes in order and regrasp segments.
#[allow(clippy::too_many_arguments)]
pub(super) fn assemble(
    setup: &Setup,
    trajectory: &Trajectory,
    options: &PlanOptions,
    grasps: &[Grasp],
    robots: &[PlacedRobot],
    scene: &Scene,
    passes: Vec<PassPlan>,
    dropped: Vec<Rejection>,
    view_count: usize,
) -> Result<Plan> {
    let passes: Vec<(usize, Vec<usize>, Plan)> = passes
        .into_iter()
        .filter_map(|p| p.plan.map(|plan| (p.grasp, p.views, plan)))
        .collect();
    if passes.is_empty() {
        return Err(Error::invalid(
            "no view of the trajectory can be planned in any grasp",
        ));
    }
    let isocentre = trajectory.isocentre_mm();
    let mut waypoints = Vec::new();
    let mut segments = Vec::new();
    let mut pass_records = Vec::new();
    let mut t = 0.0;
    for (k, (g, views, plan)) in passes.iter().enumerate() {
        let name = &grasps[*g].name;
        if k > 0 {
            let (pg, _, prev) = &passes[k - 1];
            let last = prev.waypoints.last().expect("a plan has waypoints");
            let first = &plan.waypoints[0];
            let segment = regrasp_segment(
                (&robots[*pg], &robots[*g]),
                (&grasps[*pg].name, name),
                (passes[k - 1].1[last.index], views[first.index]),
                scene,
                options,
                (
                    &JointVector::from(last.joints_rad),
                    &JointVector::from(first.joints_rad),
                ),
                &isocentre,
                t,
            )?;
            t += segment.duration_s;
            segments.push(segment);
        }
        let start_s = t;
        for w in &plan.waypoints {
            let mut w = w.clone();
            w.index = views[w.index];
            w.grasp = Some(name.clone());
            waypoints.push(w);
        }
        for s in &plan.segments {
            let mut s = s.clone();
            s.from_index = views[s.from_index];
            s.to_index = views[s.to_index];
            s.start_s += start_s;
            for p in &mut s.points {
                p.t_s += start_s;
            }
            segments.push(s);
        }
        t += plan.summary.motion_time_s;
        pass_records.push(Pass {
            grasp: name.clone(),
            indices: plan.waypoints.iter().map(|w| views[w.index]).collect(),
            start_s,
            duration_s: plan.summary.motion_time_s,
            min_clearance_mm: plan.summary.min_clearance_mm,
        });
    }
    let min_w = waypoints
        .iter()
        .min_by(|a, b| a.clearance_mm.total_cmp(&b.clearance_mm))
        .expect("at least one waypoint");
    let summary = PlanSummary {
        trajectory_waypoints: view_count,
        planned_waypoints: waypoints.len(),
        min_clearance_mm: min_w.clearance_mm,
        min_clearance_between: format!("{} / {}", min_w.clearance_link, min_w.clearance_obstacle),
        min_clearance_index: min_w.index,
        motion_time_s: t,
        rrt_segments: segments.iter().filter(|s| s.kind == "rrt").count(),
        reconfigurations: segments.iter().filter(|s| s.reconfiguration).count(),
    };
    let used: Vec<Grasp> = passes.iter().map(|(g, _, _)| grasps[*g].clone()).collect();
    Ok(Plan {
        format: "robct-plan".to_string(),
        setup: setup.clone(),
        trajectory: trajectory.clone(),
        margin_mm: options.margin_mm,
        summary,
        waypoints,
        segments,
        dropped,
        grasps: used,
        passes: pass_records,
    })
}

/// Each waypoint's grasp, pass (1 = the first) and that grasp's `holder_in_flange`, in
/// acquisition order: what `scan` tags each frame with. `None` throughout for a one-grasp
/// plan; an error names a waypoint whose grasp or pass the plan does not list.
pub fn waypoint_passes(plan: &Plan) -> Result<Vec<Option<(String, usize, Pose)>>> {
    if plan.passes.is_empty() {
        return Ok(vec![None; plan.waypoints.len()]);
    }
    plan.waypoints
        .iter()
        .map(|w| {
            let missing = |what: &str| {
                Error::invalid(format!(
                    "waypoint {} of a multi-grasp plan: {what}",
                    w.index
                ))
            };
            let name = w.grasp.as_deref().ok_or_else(|| missing("no `grasp`"))?;
            let pass = plan
                .passes
                .iter()
                .position(|p| p.grasp == name && p.indices.contains(&w.index))
                .ok_or_else(|| missing(&format!("no pass of grasp {name:?} lists it")))?;
            let grasp = plan
                .grasps
                .iter()
                .find(|g| g.name == name)
                .ok_or_else(|| missing(&format!("grasp {name:?} is not in `grasps`")))?;
            Ok(Some((name.to_string(), pass + 1, grasp.mount())))
        })
        .collect()
}

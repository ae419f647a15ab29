//! Multi-grasp planning: the views of one trajectory spread over several grasps of the
//! holder (`holder::Grasp`), one pass per grasp, with a regrasp step between passes.
//!
//! 1. **Reach.** For every candidate grasp, each view is tried along the trajectory (IK
//!    seeded by the previous reached view) with the full waypoint checks: collision,
//!    self-collision and beam occlusion. A view fixes only the beam direction in the
//!    holder frame; the holder's roll about the beam is free, so a view a grasp cannot take
//!    at the trajectory's roll is retried at rolls in 30° steps, nearest to the previous
//!    view's roll first (the detector sees the same direction, turned in its plane).
//! 2. **Grasps.** With `auto`, the fewest candidates whose reach together covers every view
//!    any candidate reaches (ties: most views in the first grasp, then candidate order);
//!    with a list, those grasps in that order. Each view goes to the first grasp that
//!    reaches it.
//! 3. **Passes.** Each grasp's views, in trajectory order, are planned by
//!    [`super::planner::plan_in`] with that grasp's robot: the same IK, collision, beam and
//!    path checks and timing as a one-grasp plan. A view a pass drops moves to another
//!    chosen grasp that reached it (that pass is planned again); a view no grasp keeps is
//!    listed in `dropped` with every grasp's reason.
//! 4. **Regrasp.** Between passes the arm brings the holder (still in the old grasp) to a
//!    hand-over pose — upright, above the beam, reachable and collision-free in both
//!    grasps — and stops; after the grasp has been changed it moves to the next pass's
//!    first view. The step is a `"regrasp"` segment whose `regrasp.stop` is true.
//!
//! One file per step: `reach` (1), `grasp_choice` (2), this file (3, the passes),
//! `regrasp` (4), and `assemble` (the passes and regrasps as one plan.json).

mod assemble;
mod grasp_choice;
mod reach;
mod regrasp;

#[cfg(test)]
mod tests;

pub use assemble::waypoint_passes;
pub use grasp_choice::GraspChoice;
pub use reach::rolled_about_beam;

use super::planner::{plan_in, PlacedRobot, Plan, PlanOptions, Rejection};
use super::scene::Scene;
use super::trajectory::Trajectory;
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::{grip_variant_mesh, Grasp, Holder};
use assemble::assemble;
use grasp_choice::choose;
use rayon::prelude::*;
use reach::{reach, Reach};

/// One pass: its grasp, the views it was planned with (`plan`'s waypoint `index` is a
/// position in `views`), and the plan.
struct PassPlan {
    grasp: usize,
    views: Vec<usize>,
    plan: Option<Plan>,
}

/// The views a pass's plan kept.
fn planned_views(p: &PassPlan) -> Vec<usize> {
    p.plan
        .iter()
        .flat_map(|pl| pl.waypoints.iter().map(|w| p.views[w.index]))
        .collect()
}

/// Plans `trajectory` over several grasps of `holder` (module docs). `options` apply to
/// every pass (`skip_unreachable` is implied: unreachable views are listed).
pub fn plan_grasps(
    setup: &Setup,
    holder: &Holder,
    grasps: &[Grasp],
    trajectory: &Trajectory,
    choice: &GraspChoice,
    options: &PlanOptions,
) -> Result<Plan> {
    trajectory
        .validate()
        .map_err(|e| Error::invalid(format!("trajectory: {e}")))?;
    if grasps.is_empty() {
        return Err(Error::invalid("the holder names no grasp"));
    }
    let mesh = grip_variant_mesh(holder, grasps);
    let scene = Scene::from_setup(setup, options.margin_mm)?;
    let robots: Vec<PlacedRobot> = grasps
        .iter()
        .map(|g| PlacedRobot::for_grasp(setup, &g.mount(), Some(&mesh)))
        .collect::<Result<_>>()?;
    let targets = trajectory.poses();
    let reaches: Vec<Reach> = robots
        .par_iter()
        .map(|robot| reach(setup, robot, &scene, &targets, options))
        .collect();
    let chosen = choose(grasps, &reaches, choice)?;
    let mut passes = first_assignment(&chosen, &reaches, &targets);
    let planner = PassPlanner {
        setup,
        robots: &robots,
        scene: &scene,
        targets: &targets,
        reaches: &reaches,
        options: PlanOptions {
            skip_unreachable: true,
            ..options.clone()
        },
    };
    let lost = planner.plan_passes(grasps, &mut passes);
    let dropped = unplanned_views(&passes, &chosen, grasps, &reaches, &lost, targets.len());
    assemble(
        setup,
        trajectory,
        options,
        grasps,
        &robots,
        &scene,
        passes,
        dropped,
        targets.len(),
    )
}

/// One pass per chosen grasp, each view given to the first chosen grasp that reaches it.
fn first_assignment(chosen: &[usize], reaches: &[Reach], targets: &[Pose]) -> Vec<PassPlan> {
    let mut passes: Vec<PassPlan> = chosen
        .iter()
        .map(|&g| PassPlan {
            grasp: g,
            views: Vec::new(),
            plan: None,
        })
        .collect();
    for (i, _) in targets.iter().enumerate() {
        if let Some(p) = passes.iter_mut().find(|p| reaches[p.grasp][i].is_ok()) {
            p.views.push(i);
        }
    }
    passes
}

/// What step 3 plans each pass with: the grasps' robots, the lab, the views and how each
/// grasp reaches them, and the one-grasp options (`skip_unreachable` set).
struct PassPlanner<'a> {
    setup: &'a Setup,
    robots: &'a [PlacedRobot],
    scene: &'a Scene,
    targets: &'a [Pose],
    reaches: &'a [Reach],
    options: PlanOptions,
}

impl PassPlanner<'_> {
    /// One pass planned by [`plan_in`]: its views at the rolls its grasp reached them at.
    fn plan_pass(&self, p: &PassPlan) -> std::result::Result<Plan, String> {
        let poses = p
            .views
            .iter()
            .map(|&i| {
                let roll = *self.reaches[p.grasp][i]
                    .as_ref()
                    .expect("assigned views are reached");
                rolled_about_beam(&self.targets[i], roll).to_json()
            })
            .collect();
        let pass_trajectory = Trajectory::Orientations { poses };
        plan_in(
            self.setup,
            &self.robots[p.grasp],
            self.scene,
            &pass_trajectory,
            &self.options,
        )
        .map_err(|e| e.to_string())
    }

    /// Plans every pass; a view a pass drops moves (once) to another chosen grasp that
    /// reached it, and that pass is planned again. Returns the views no pass kept, each
    /// with the reason of the grasp that dropped it last.
    fn plan_passes(&self, grasps: &[Grasp], passes: &mut [PassPlan]) -> Vec<Rejection> {
        let mut lost: Vec<Rejection> = Vec::new();
        let mut dirty = vec![true; passes.len()];
        for round in 0..2 {
            let results: Vec<Option<std::result::Result<Plan, String>>> = passes
                .par_iter()
                .zip(&dirty)
                .map(|(p, &d)| (d && !p.views.is_empty()).then(|| self.plan_pass(p)))
                .collect();
            let mut additions: Vec<(usize, usize)> = Vec::new();
            for (k, result) in results.into_iter().enumerate() {
                let Some(result) = result else { continue };
                let name = &grasps[passes[k].grasp].name;
                for (view, reason) in dropped_views(&passes[k].views, &result) {
                    let other = (round == 0)
                        .then(|| {
                            (0..passes.len())
                                .find(|&o| o != k && self.reaches[passes[o].grasp][view].is_ok())
                        })
                        .flatten();
                    match other {
                        Some(o) => additions.push((o, view)),
                        None => lost.push(Rejection {
                            index: view,
                            reason: format!("{name}: {reason}"),
                        }),
                    }
                }
                passes[k].plan = result.ok();
            }
            if additions.is_empty() {
                break;
            }
            dirty = move_views(passes, additions);
        }
        lost
    }
}

/// The views (positions in the trajectory) a pass's result dropped, with why: the plan's
/// dropped waypoints, or every view when the pass failed.
fn dropped_views(
    views: &[usize],
    result: &std::result::Result<Plan, String>,
) -> Vec<(usize, String)> {
    match result {
        Ok(plan) => plan
            .dropped
            .iter()
            .map(|r| (views[r.index], r.reason.clone()))
            .collect(),
        Err(e) => views.iter().map(|&v| (v, e.clone())).collect(),
    }
}

/// Adds each `(pass, view)` of `additions` to its pass, which keeps the views it planned
/// and is to be planned again; returns which passes changed.
fn move_views(passes: &mut [PassPlan], additions: Vec<(usize, usize)>) -> Vec<bool> {
    let mut dirty = vec![false; passes.len()];
    for (o, view) in additions {
        if !dirty[o] {
            passes[o].views = planned_views(&passes[o]);
            passes[o].plan = None;
            dirty[o] = true;
        }
        passes[o].views.push(view);
        passes[o].views.sort_unstable();
    }
    dirty
}

/// Every view no pass planned, in trajectory order, with each candidate grasp's reason.
fn unplanned_views(
    passes: &[PassPlan],
    chosen: &[usize],
    grasps: &[Grasp],
    reaches: &[Reach],
    lost: &[Rejection],
    view_count: usize,
) -> Vec<Rejection> {
    let planned: Vec<usize> = passes.iter().flat_map(planned_views).collect();
    let mut dropped: Vec<Rejection> = (0..view_count)
        .filter(|i| !planned.contains(i))
        .map(|i| Rejection {
            index: i,
            reason: unreachable_reason(i, chosen, grasps, reaches, lost),
        })
        .collect();
    dropped.sort_by_key(|r| r.index);
    dropped
}

/// Why no grasp planned view `i`: each candidate grasp's reason.
fn unreachable_reason(
    i: usize,
    chosen: &[usize],
    grasps: &[Grasp],
    reaches: &[Reach],
    lost: &[Rejection],
) -> String {
    let mut parts: Vec<String> = Vec::new();
    for (g, r) in reaches.iter().enumerate() {
        match (&r[i], lost.iter().find(|l| l.index == i)) {
            (Err(reason), _) => parts.push(format!("{}: {reason}", grasps[g].name)),
            (Ok(_), Some(l)) if chosen.contains(&g) => parts.push(l.reason.clone()),
            (Ok(_), _) => parts.push(format!(
                "{}: reached, but the grasp is not used",
                grasps[g].name
            )),
        }
    }
    format!("no grasp reaches it ({})", parts.join("; "))
}

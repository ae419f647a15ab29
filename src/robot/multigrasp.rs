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

use super::occlusion::BeamCone;
use super::planner::{
    joint_path as checked_path, plan_in, start_seeds, waypoint_problem, Pass, PlacedRobot, Plan,
    PlanOptions, PlanSummary, RegraspStep, Rejection, Segment, TimedPoint,
};
use super::scene::Scene;
use super::timing::{time_path, TimingLimits};
use super::trajectory::{upright_pose, Trajectory};
use super::{neutral_q, IkOptions, IkSolver, JointVector, SegmentChecker, Tip, DOF};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::{grip_variant_mesh, Grasp, Holder};
use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// Rolls (degrees) about the beam a view may be taken at, in order of preference.
const ROLLS_DEG: [f64; 12] = [
    0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0,
];

/// IK restarts of the first, quick try of every roll of a view.
const QUICK_IK_RESTARTS: usize = 3;

/// Which grasps to plan with.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspChoice {
    /// The fewest of the holder's grasps that reach the most views.
    Auto,
    /// These grasps (names), passes in this order.
    Named(Vec<String>),
}

impl GraspChoice {
    /// Parses `--grasps`: "auto" or a comma-separated list of names.
    pub fn parse(text: &str) -> GraspChoice {
        if text.trim() == "auto" {
            GraspChoice::Auto
        } else {
            GraspChoice::Named(
                text.split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .collect(),
            )
        }
    }
}

/// The holder pose `target` turned by `roll_rad` about the beam through its centre.
pub fn rolled_about_beam(target: &Pose, roll_rad: f64) -> Pose {
    let t = target.translation_mm();
    let axis = Unit::new_normalize(if t.norm() > 0.0 { t } else { Vector3::z() });
    let turn = UnitQuaternion::from_axis_angle(&axis, roll_rad);
    Pose::new(turn * target.rotation(), t)
}

/// How one grasp reaches each view: the roll (rad) it takes it at, or why it cannot.
type Reach = Vec<std::result::Result<f64, String>>;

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

/// Step 1 of the module docs for one grasp.
fn reach(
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

/// Step 2: the chosen grasp indices (into `candidates`), passes in order.
fn choose(candidates: &[Grasp], reaches: &[Reach], choice: &GraspChoice) -> Result<Vec<usize>> {
    if let GraspChoice::Named(names) = choice {
        return names
            .iter()
            .map(|n| {
                candidates.iter().position(|g| &g.name == n).ok_or_else(|| {
                    let known: Vec<&str> = candidates.iter().map(|g| g.name.as_str()).collect();
                    Error::invalid(format!(
                        "--grasps: no grasp named {n:?} (the holder has {})",
                        known.join(", ")
                    ))
                })
            })
            .collect();
    }
    let views = reaches.first().map_or(0, Vec::len);
    let covered = |set: &[usize]| {
        (0..views)
            .filter(|&i| set.iter().any(|&g| reaches[g][i].is_ok()))
            .count()
    };
    let all: Vec<usize> = (0..candidates.len()).collect();
    let best = covered(&all);
    // Subsets by size, then by the first grasp's own reach: few candidates, so all of them.
    let n = candidates.len().min(16);
    let mut subsets: Vec<Vec<usize>> = (1u32..(1 << n))
        .map(|mask| (0..n).filter(|&g| mask & (1 << g) != 0).collect())
        .filter(|set: &Vec<usize>| covered(set) == best)
        .collect();
    let own = |g: usize| reaches[g].iter().filter(|r| r.is_ok()).count();
    for set in &mut subsets {
        set.sort_by_key(|&g| (usize::MAX - own(g), g));
    }
    subsets.sort_by_key(|set| (set.len(), usize::MAX - own(set[0]), set.clone()));
    subsets
        .into_iter()
        .next()
        .ok_or_else(|| Error::invalid("no grasp of the holder reaches any view"))
}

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
    let pass_options = PlanOptions {
        skip_unreachable: true,
        ..options.clone()
    };
    let plan_pass = |p: &PassPlan| -> std::result::Result<Plan, String> {
        let poses = p
            .views
            .iter()
            .map(|&i| {
                let roll = *reaches[p.grasp][i]
                    .as_ref()
                    .expect("assigned views are reached");
                rolled_about_beam(&targets[i], roll).to_json()
            })
            .collect();
        let pass_trajectory = Trajectory::Orientations { poses };
        plan_in(
            setup,
            &robots[p.grasp],
            &scene,
            &pass_trajectory,
            &pass_options,
        )
        .map_err(|e| e.to_string())
    };
    // A view a pass drops moves (once) to another chosen grasp that reached it.
    let mut lost: Vec<Rejection> = Vec::new();
    let mut dirty = vec![true; passes.len()];
    for round in 0..2 {
        let results: Vec<Option<std::result::Result<Plan, String>>> = passes
            .par_iter()
            .zip(&dirty)
            .map(|(p, &d)| (d && !p.views.is_empty()).then(|| plan_pass(p)))
            .collect();
        let mut additions: Vec<(usize, usize)> = Vec::new();
        for (k, result) in results.into_iter().enumerate() {
            let Some(result) = result else { continue };
            let views = &passes[k].views;
            let dropped: Vec<(usize, String)> = match &result {
                Ok(plan) => plan
                    .dropped
                    .iter()
                    .map(|r| (views[r.index], r.reason.clone()))
                    .collect(),
                Err(e) => views.iter().map(|&v| (v, e.clone())).collect(),
            };
            let name = &grasps[passes[k].grasp].name;
            for (view, reason) in dropped {
                let other = (round == 0)
                    .then(|| {
                        (0..passes.len())
                            .find(|&o| o != k && reaches[passes[o].grasp][view].is_ok())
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
        dirty = vec![false; passes.len()];
        for (o, view) in additions {
            if !dirty[o] {
                passes[o].views = planned_views(&passes[o]);
                passes[o].plan = None;
                dirty[o] = true;
            }
            passes[o].views.push(view);
            passes[o].views.sort_unstable();
        }
    }
    let planned: Vec<usize> = passes.iter().flat_map(planned_views).collect();
    let mut dropped: Vec<Rejection> = (0..targets.len())
        .filter(|i| !planned.contains(i))
        .map(|i| Rejection {
            index: i,
            reason: unreachable_reason(i, &chosen, grasps, &reaches, &lost),
        })
        .collect();
    dropped.sort_by_key(|r| r.index);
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
fn regrasp_segment(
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

/// Steps 3–4 put together: one plan.json with the passes in order and regrasp segments.
#[allow(clippy::too_many_arguments)]
fn assemble(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::scenes::{render_frame, SceneSpec};
    use crate::calib::score::{interior_grid, pose_error};
    use crate::calib::{calibrate_frame, FrameOptions};
    use crate::calib::{Camera, HolderModel};
    use crate::geometry::PAPER_HOLDER_IN_FLANGE;
    use crate::holder::{builtin_grasps, STEM_GRASP};
    use crate::robot::coverage::view_direction;
    use crate::robot::trajectory::view_pose;
    use crate::robot::RobotModel;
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
        use crate::robot::coverage::{
            coverage_figure, coverage_legend, GRASP_COLOURS, REASON_CLASSES,
        };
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
            let e =
                pose_error(&camera, &grid, &fit.pose, &frame.truth).rms_displacement_mm * 1000.0;
            let before = pose_error(&camera, &grid, &frame.nominal, &frame.truth)
                .rms_displacement_mm
                * 1000.0;
            assert!(
                e < 25.0 && before > 100.0,
                "view {} ({:?}): {e:.1} µm (nominal {before:.0} µm)",
                w.index,
                w.grasp
            );
        }
    }
}

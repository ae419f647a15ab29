//! `robct plan`: trajectory.json (+ setup.json) → plan.json (+ a preview PNG, a glTF view).

use super::Context;
use crate::geometry::{Pose, Setup};
use crate::holder::{holder_grasps, Holder};
use crate::robot::coverage::{coverage_figure, coverage_legend};
use crate::robot::gltf::plan_glb;
use crate::robot::multigrasp::{plan_grasps, GraspChoice};
use crate::robot::planner::{plan_in, PlacedRobot, Plan, PlanOptions};
use crate::robot::preview::plan_preview;
use crate::robot::scene::Scene;
use crate::robot::trajectory::Trajectory;
use anyhow::Context as _;
use image::RgbImage;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `robct plan`.
#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// The trajectory (trajectory.json: circle, helix, orientations or sphere).
    #[arg(long)]
    pub trajectory: PathBuf,
    /// The lab (setup.json); the built-in paper-like lab when absent.
    #[arg(long)]
    pub setup: Option<PathBuf>,
    /// Where to write plan.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Drop waypoints that cannot be planned (and list them) instead of failing.
    #[arg(long)]
    pub skip_unreachable: bool,
    /// Also draw the plan (side and top views) into this PNG.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Also write an interactive 3-D view (binary glTF, .glb) of the lab and the arm's
    /// planned motion, for glTF viewers (Blender, three.js / Babylon.js viewers).
    #[arg(long)]
    pub gltf: Option<PathBuf>,
    /// Robot–obstacle safety margin in mm.
    #[arg(long, default_value_t = 10.0)]
    pub margin_mm: f64,
    /// Plan over several grasps of the holder: "auto" (the fewest that reach the most
    /// views) or a comma-separated list of grasp names (passes in that order). Unreachable
    /// views are listed, never silently dropped.
    #[arg(long, value_name = "auto|NAME,NAME")]
    pub grasps: Option<String>,
    /// The holder whose `grasps` are used (default: the built-in holder and grasps).
    #[arg(long, value_name = "holder.json", requires = "grasps")]
    pub holder: Option<PathBuf>,
    /// Draw the sphere of viewing directions (reached per grasp, unreachable and why).
    #[arg(long, value_name = "coverage.png")]
    pub coverage: Option<PathBuf>,
}

/// Runs `robct plan`.
pub fn run(ctx: &Context, args: PlanArgs) -> anyhow::Result<ExitCode> {
    let setup = match &args.setup {
        Some(path) => Setup::load(path)?,
        None => Setup::paper(),
    };
    let trajectory = Trajectory::load(&args.trajectory)?;
    check_outputs(&args, &setup)?;
    let options = PlanOptions {
        margin_mm: args.margin_mm,
        skip_unreachable: args.skip_unreachable,
        ..PlanOptions::default()
    };
    let robot = PlacedRobot::from_setup(&setup)?;
    let scene = Scene::from_setup(&setup, options.margin_mm)?;
    crate::progress::info(
        ctx.quiet,
        format!(
            "planning {} waypoints ({})",
            trajectory.poses().len(),
            trajectory.kind()
        ),
    );
    let plan = plan_trajectory(&args, &setup, &robot, &scene, &trajectory, &options)?;
    // Render before writing anything, so a failure leaves no plan.json behind.
    let figures = render(&args, &plan, &robot, &scene, &options)?;
    write_outputs(&args, &plan, &figures)?;
    print_summary(&args, &plan, &trajectory);
    Ok(ExitCode::SUCCESS)
}

/// Checked before planning: a preview into a missing folder must not fail after
/// plan.json is written, no output may replace an input, and no two outputs one file.
fn check_outputs(args: &PlanArgs, setup: &Setup) -> anyhow::Result<()> {
    let mut inputs = vec![args.trajectory.clone()];
    inputs.extend(args.setup.iter().cloned());
    inputs.extend(setup.referenced_files());
    let mut outputs = vec![(args.out.as_path(), "--out")];
    outputs.extend(args.preview.as_deref().map(|p| (p, "--preview")));
    outputs.extend(args.gltf.as_deref().map(|p| (p, "--gltf")));
    outputs.extend(args.coverage.as_deref().map(|p| (p, "--coverage")));
    crate::io::outputs::check_file_outputs(&outputs, &inputs)?;
    crate::io::outputs::check_distinct(&outputs)?;
    Ok(())
}

/// The plan: in the setup's one grasp, or over the holder's grasps `--grasps` chooses
/// (a planning failure names the trajectory).
fn plan_trajectory(
    args: &PlanArgs,
    setup: &Setup,
    robot: &PlacedRobot,
    scene: &Scene,
    trajectory: &Trajectory,
    options: &PlanOptions,
) -> anyhow::Result<Plan> {
    let cannot_plan = || format!("cannot plan {}", args.trajectory.display());
    let Some(choice) = &args.grasps else {
        return plan_in(setup, robot, scene, trajectory, options).with_context(cannot_plan);
    };
    let holder = match &args.holder {
        Some(path) => Holder::load(path)?,
        None => Holder::builtin(),
    };
    let mount = Pose::from_json(
        &setup
            .robot
            .as_ref()
            .context("the setup has no robot")?
            .holder_in_flange,
    );
    let grasps = holder_grasps(&holder, &mount);
    plan_grasps(
        setup,
        &holder,
        &grasps,
        trajectory,
        &GraspChoice::parse(choice),
        options,
    )
    .with_context(cannot_plan)
}

/// The figures asked for, rendered before anything is written.
struct Figures {
    /// The coverage figure (`--coverage`, and a multi-grasp plan's `--preview`).
    coverage: Option<RgbImage>,
    /// The one-grasp preview.
    preview: Option<RgbImage>,
    /// The glTF view.
    glb: Option<Vec<u8>>,
}

/// Renders the figures. A multi-grasp plan's preview is its coverage figure (the arm
/// differs per pass).
fn render(
    args: &PlanArgs,
    plan: &Plan,
    robot: &PlacedRobot,
    scene: &Scene,
    options: &PlanOptions,
) -> anyhow::Result<Figures> {
    let coverage = (args.coverage.is_some() || (args.preview.is_some() && !plan.passes.is_empty()))
        .then(|| coverage_figure(plan));
    let preview = match &args.preview {
        Some(_) if !plan.passes.is_empty() => None,
        Some(_) => Some(plan_preview(
            plan,
            robot,
            scene,
            options.holder_cylinder_mm,
        )?),
        None => None,
    };
    let glb = match &args.gltf {
        Some(_) => Some(plan_glb(plan, robot, scene, options.holder_cylinder_mm)?),
        None => None,
    };
    Ok(Figures {
        coverage,
        preview,
        glb,
    })
}

/// Writes plan.json, then the figures.
fn write_outputs(args: &PlanArgs, plan: &Plan, figures: &Figures) -> anyhow::Result<()> {
    crate::io::write_json(&args.out, plan)?;
    if let (Some(path), Some(img)) = (&args.preview, &figures.preview) {
        crate::io::png::write_rgb_png(path, img)?;
    }
    if let (Some(path), Some(bytes)) = (&args.gltf, &figures.glb) {
        crate::io::atomic_write_bytes(path, bytes)?;
    }
    if let Some(img) = &figures.coverage {
        for path in args
            .coverage
            .iter()
            .chain(args.preview.iter().filter(|_| figures.preview.is_none()))
        {
            crate::io::png::write_rgb_png(path, img)?;
        }
    }
    Ok(())
}

/// Prints what was planned: waypoints, dropped ones, clearance, time, passes, coverage.
fn print_summary(args: &PlanArgs, plan: &Plan, trajectory: &Trajectory) {
    let s = &plan.summary;
    println!(
        "planned {} of {} waypoints ({}) -> {}",
        s.planned_waypoints,
        s.trajectory_waypoints,
        trajectory.kind(),
        args.out.display()
    );
    if !plan.dropped.is_empty() {
        println!("dropped {} waypoints:", plan.dropped.len());
        for r in &plan.dropped {
            println!("  waypoint {}: {}", r.index, r.reason);
        }
    }
    println!(
        "min clearance {:.1} mm ({}) at waypoint {}",
        s.min_clearance_mm, s.min_clearance_between, s.min_clearance_index
    );
    println!(
        "motion time {:.1} s; {} RRT segments, {} reconfigurations",
        s.motion_time_s, s.rrt_segments, s.reconfigurations
    );
    for (k, pass) in plan.passes.iter().enumerate() {
        if k > 0 {
            println!("  regrasp: stop, hand over to grasp {:?}", pass.grasp);
        }
        println!(
            "pass {}: grasp {:?}, {} views, {:.1} s, min clearance {:.1} mm",
            k + 1,
            pass.grasp,
            pass.indices.len(),
            pass.duration_s,
            pass.min_clearance_mm
        );
    }
    if !plan.passes.is_empty() {
        print_coverage(plan);
    }
}

/// The coverage line of a multi-grasp plan: views reached and why the others were not.
fn print_coverage(plan: &Plan) {
    let s = &plan.summary;
    let legend = coverage_legend(plan);
    let why: Vec<String> = legend
        .unreachable
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(c, n)| format!("{n} {c}"))
        .collect();
    println!(
        "coverage: {} of {} views over {} grasps; unreachable: {}",
        s.planned_waypoints,
        s.trajectory_waypoints,
        plan.passes.len(),
        if why.is_empty() {
            "none".to_string()
        } else {
            why.join(", ")
        }
    );
}

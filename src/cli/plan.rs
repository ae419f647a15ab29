//! `robct plan`: trajectory.json (+ setup.json) → plan.json (+ a preview PNG).

use super::Context;
use crate::geometry::Setup;
use crate::robot::planner::{plan_in, PlacedRobot, PlanOptions};
use crate::robot::preview::plan_preview;
use crate::robot::scene::Scene;
use crate::robot::trajectory::Trajectory;
use anyhow::Context as _;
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
    /// Robot–obstacle safety margin in mm.
    #[arg(long, default_value_t = 10.0)]
    pub margin_mm: f64,
}

/// Runs `robct plan`.
pub fn run(ctx: &Context, args: PlanArgs) -> anyhow::Result<ExitCode> {
    let setup = match &args.setup {
        Some(path) => Setup::load(path)?,
        None => Setup::paper(),
    };
    let trajectory = Trajectory::load(&args.trajectory)?;
    // Checked before planning: a preview into a missing folder must not fail after
    // plan.json is written, and no output may replace an input.
    let mut inputs = vec![args.trajectory.clone()];
    inputs.extend(args.setup.iter().cloned());
    inputs.extend(setup.referenced_files());
    let mut outputs = vec![(args.out.as_path(), "--out")];
    outputs.extend(args.preview.as_deref().map(|p| (p, "--preview")));
    crate::io::outputs::check_file_outputs(&outputs, &inputs)?;
    if args.preview.as_ref() == Some(&args.out) {
        anyhow::bail!(
            "--out and --preview name the same file {}",
            args.out.display()
        );
    }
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
    let plan = plan_in(&setup, &robot, &scene, &trajectory, &options)
        .with_context(|| format!("cannot plan {}", args.trajectory.display()))?;
    // Render before writing anything, so a failure leaves no plan.json behind.
    let preview = match &args.preview {
        Some(_) => Some(plan_preview(
            &plan,
            &robot,
            &scene,
            options.holder_cylinder_mm,
        )?),
        None => None,
    };
    crate::io::write_json(&args.out, &plan)?;
    if let (Some(path), Some(img)) = (&args.preview, &preview) {
        crate::io::png::write_rgb_png(path, img)?;
    }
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
    Ok(ExitCode::SUCCESS)
}

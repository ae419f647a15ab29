//! `robct robot calibrate`: the X-ray calibrates the robot. Fits base pose, grasp
//! (`holder_in_flange`) and joint corrections to the ok frames of one or more calibrated
//! scans and writes a setup.json whose robot carries them.

use crate::cli::Context;
use crate::geometry::Setup;
use crate::io::outputs::check_file_outputs;
use crate::io::write_json;
use crate::progress;
use crate::robot::calibration::{
    calibrate_robot, observations_from, pose_errors, Observation, PoseErrorStats,
};
use anyhow::{bail, Context as _};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Work on the robot itself.
#[derive(Debug, clap::Args)]
pub struct RobotArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: RobotCommand,
}

/// Subcommands of `robct robot`.
#[derive(Debug, clap::Subcommand)]
pub enum RobotCommand {
    /// Fit base pose, grasp and joint corrections to calibrated scans -> setup.json.
    Calibrate(RobotCalibrateArgs),
}

/// Arguments of `robct robot calibrate`.
#[derive(Debug, clap::Args)]
pub struct RobotCalibrateArgs {
    /// Calibrations (robct calibrate's output) whose scans carry joint readings.
    #[arg(required = true, value_name = "calibration.json")]
    pub calibrations: Vec<PathBuf>,
    /// The corrected setup to write.
    #[arg(long, value_name = "setup_calibrated.json")]
    pub out: PathBuf,
    /// The lab to correct (default: the first calibration's setup, as its frames were written).
    #[arg(long, value_name = "setup.json")]
    pub setup: Option<PathBuf>,
    /// Calibrations NOT used in the fit, to measure the pose error before and after on
    /// other views (repeatable).
    #[arg(long, value_name = "calibration.json")]
    pub check: Vec<PathBuf>,
    /// Also write the parameter report (values, standard deviations, identifiability) as JSON.
    #[arg(long, value_name = "report.json")]
    pub report: Option<PathBuf>,
}

/// Runs `robct robot`.
pub fn run(ctx: &Context, args: RobotArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        RobotCommand::Calibrate(a) => run_calibrate(ctx, a),
    }
}

fn run_calibrate(ctx: &Context, args: RobotCalibrateArgs) -> anyhow::Result<ExitCode> {
    // Every file read: the calibrations, their scans, the setup.
    let mut inputs: Vec<PathBuf> = args
        .calibrations
        .iter()
        .chain(&args.check)
        .chain(args.setup.iter())
        .cloned()
        .collect();
    for path in args.calibrations.iter().chain(&args.check) {
        if let Ok(cal) = crate::io::manifest::LoadedCalibration::load(path) {
            inputs.push(cal.scan_path());
        }
    }
    let mut outputs: Vec<(&Path, &str)> = vec![(args.out.as_path(), "--out")];
    if let Some(report) = &args.report {
        outputs.push((report.as_path(), "--report"));
    }
    check_file_outputs(&outputs, &inputs)?;
    let mut observations: Vec<Observation> = Vec::new();
    let mut lab: Option<Setup> = None;
    for path in &args.calibrations {
        let set = observations_from(path)?;
        for s in &set.skipped {
            progress::info(ctx.quiet, format!("skipped {s}"));
        }
        progress::info(
            ctx.quiet,
            format!(
                "{}: {} frames used, {} skipped",
                path.display(),
                set.observations.len(),
                set.skipped.len()
            ),
        );
        observations.extend(set.observations);
        lab.get_or_insert(set.setup);
    }
    let mut setup = match &args.setup {
        Some(p) => Setup::load(p)?,
        None => lab.context("no calibration given")?,
    };
    let robot = setup.robot.clone().with_context(|| {
        format!(
            "{}: the setup has no \"robot\" to calibrate",
            args.setup
                .as_ref()
                .unwrap_or(&args.calibrations[0])
                .display()
        )
    })?;
    let result = calibrate_robot(&robot, &observations)
        .with_context(|| format!("robot calibration from {} frames", observations.len()))?;

    println!(
        "{:<24} {:>12} {:>10}  identified",
        "parameter", "correction", "std"
    );
    for p in &result.parameters {
        match p.std {
            Some(std) => println!(
                "{:<24} {:>9.4} {:<3}{:>9.4}  yes",
                p.name, p.value, p.unit, std
            ),
            None => println!("{:<24} {:>12} {:>10}  no: {}", p.name, "-", "-", p.note),
        }
    }
    let identified = result.parameters.iter().filter(|p| p.identified).count();
    println!(
        "{identified} of {} parameters identified; residual scatter {:.3} mm and {:.4}° per component",
        result.parameters.len(),
        result.residual_sigma_mm,
        result.residual_sigma_deg
    );
    print_stats("these frames, before", &result.before);
    print_stats("these frames, after ", &result.after);
    for path in &args.check {
        let set = observations_from(path)?;
        if set.observations.is_empty() {
            bail!(
                "{}: no ok frames with joint readings to check",
                path.display()
            );
        }
        print_stats(
            &format!("{} before", path.display()),
            &pose_errors(&robot, &set.observations)?,
        );
        print_stats(
            &format!("{} after ", path.display()),
            &pose_errors(&result.robot, &set.observations)?,
        );
    }
    for s in &result.suggestions {
        println!("{s}");
    }
    setup.robot = Some(result.robot.clone());
    write_json(&args.out, &setup)?;
    if let Some(report) = &args.report {
        let json = serde_json::json!({
            "frames": observations.len(),
            "residual_sigma_mm": result.residual_sigma_mm,
            "residual_sigma_deg": result.residual_sigma_deg,
            "before": result.before,
            "after": result.after,
            "parameters": result.parameters,
            "suggestions": result.suggestions,
        });
        write_json(report, &json)?;
    }
    progress::info(ctx.quiet, format!("wrote {}", args.out.display()));
    Ok(ExitCode::SUCCESS)
}

fn print_stats(label: &str, s: &PoseErrorStats) {
    println!(
        "pose error {label}: median {:.3} mm, p95 {:.3} mm, max {:.3} mm, median {:.4}° ({} frames)",
        s.median_mm, s.p95_mm, s.max_mm, s.median_deg, s.frames
    );
}

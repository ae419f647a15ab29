//! `robct scan`: a simulated acquisition written as a scan directory, or (`--import`) a
//! lab's own frames and recorded joint angles turned into one.
//!
//! Simulation ([`crate::sim::simulate_scan`]) takes its nominal poses from a trajectory
//! (`--trajectory`, planned first with `robot::planner::plan`), from a plan (`--plan
//! plan.json`, its waypoints' joints and forward-kinematics poses), or from a pose list
//! (`--poses poses.json`, [`crate::io::pose_list`]; holder → source poses in
//! docs/formats.md's convention, `joints_rad` optional, copied into scan.json).
//!
//! Import ([`crate::scan_import::import_scan`]) reads a folder of TIFF frames and one joint
//! reading per frame (`--joints`, [`crate::io::joints`]) and writes scan.json with the
//! nominal pose of each frame from forward kinematics of the setup's robot.

use crate::cli::Context;
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::io::manifest::{relative_path, HolderRef, ValuesKind};
use crate::progress;
use crate::robot::multigrasp::waypoint_passes;
use crate::robot::planner::{plan, Plan, PlanOptions};
use crate::robot::trajectory::Trajectory;
use crate::scan_import::{import_scan, load_plan, ImportSpec};
use crate::sim::{
    simulate_scan, AnalyticPhantom, Exposure, KinematicError, NominalFrame, PlacementModel,
    PoseError, RenderOptions, Sample, ScanSpec, TrueRobot,
};
use anyhow::{bail, Context as _};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Simulate an acquisition: render every frame of the holder (and sample) at its true
/// pose (nominal pose plus the robot's placement error), add photon noise, and write
/// frame_NNNN.tif, flat.tif, dark.tif, truth.json and scan.json.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["trajectory", "plan", "poses", "import"])))]
pub struct ScanArgs {
    /// A trajectory to plan first (robct plan's input); the frames are the planned
    /// waypoints, with their joint readings.
    #[arg(long, value_name = "trajectory.json")]
    pub trajectory: Option<PathBuf>,
    /// A plan (robct plan's output): the frames are its waypoints (nominal pose = forward
    /// kinematics of the joints, which scan.json records too). Its setup is used unless
    /// --setup is given.
    #[arg(long, value_name = "plan.json")]
    pub plan: Option<PathBuf>,
    /// Nominal holder poses: {"poses": [{"rz_ry_rx_deg": [..], "t_mm": [..]}, ...]}.
    #[arg(long, value_name = "poses.json")]
    pub poses: Option<PathBuf>,
    /// Import a lab's acquisition instead of simulating: a folder of TIFF frames.
    #[arg(long, value_name = "FRAMES_DIR", requires = "joints")]
    pub import: Option<PathBuf>,
    /// With --import: the recorded joint angles, one reading of 7 rad per frame (CSV or JSON).
    #[arg(long, value_name = "joints.csv", requires = "import")]
    pub joints: Option<PathBuf>,
    /// With --import: the multi-grasp plan the frames were taken with, in its waypoint
    /// order. Each frame gets its waypoint's grasp and pass, and its nominal pose uses that
    /// grasp's holder_in_flange.
    #[arg(long, value_name = "plan.json", requires = "import")]
    pub passes: Option<PathBuf>,
    /// With --import: what the frames hold.
    #[arg(long, value_enum, default_value_t = ValuesArg::Counts, requires = "import")]
    pub values: ValuesArg,
    /// With --import: the open-beam (flat) frame.
    #[arg(long, value_name = "flat.tif", requires = "import")]
    pub flat: Option<PathBuf>,
    /// With --import: the dark frame.
    #[arg(long, value_name = "dark.tif", requires = "import")]
    pub dark: Option<PathBuf>,
    /// Output scan directory (`robct calibrate frames/` reads it next).
    #[arg(long, value_name = "DIR", default_value = "frames")]
    pub out: PathBuf,
    /// The lab (default: the paper's: 720 × 720 of 0.6 mm, sdd 2160 mm). Its detector is
    /// the physical one; with --bin the frames (and scan.json) get the binned detector.
    #[arg(long, value_name = "setup.json")]
    pub setup: Option<PathBuf>,
    /// The holder (default: the built-in reference holder, written inline into scan.json).
    #[arg(long, value_name = "holder.json")]
    pub holder: Option<PathBuf>,
    /// The sample: "walnut" (analytic), "none", or a MetaImage volume (.mhd, attenuation
    /// per mm, placed in the holder frame by its Offset).
    #[arg(long, default_value = "walnut", value_name = "walnut|none|vol.mhd", value_parser = parse_phantom)]
    pub phantom: PhantomArg,
    /// Open-beam counts per pixel above dark (the dose).
    #[arg(long, default_value_t = 20000.0)]
    pub dose: f64,
    /// Dark offset (counts).
    #[arg(long, default_value_t = 100.0)]
    pub dark_counts: f64,
    /// σ of the per-frame placement error, translation per holder axis (mm).
    #[arg(long, default_value_t = 0.5)]
    pub error_mm: f64,
    /// σ of the per-frame placement error, rotation per holder axis (degrees).
    #[arg(long, default_value_t = 0.5)]
    pub error_deg: f64,
    /// Systematic placement error shared by all frames, translation "x,y,z" (mm, holder axes).
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', num_args = 3)]
    pub systematic_mm: Option<Vec<f64>>,
    /// Systematic placement error, rotation vector "x,y,z" (degrees, holder axes).
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', num_args = 3)]
    pub systematic_deg: Option<Vec<f64>>,
    /// Seed of placement errors and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulate a robot whose true kinematics differ from the nominal model: joint zero
    /// offsets, link length and twist errors, base and grasp errors of SCALE × the size
    /// published for uncalibrated arms (1 = typical; 0 = the nominal robot). Recorded in
    /// truth.json under "robot_kinematic_error". Every frame needs a joint reading.
    #[arg(long, default_value_t = 0.0, value_name = "SCALE")]
    pub kinematic_error: f64,
    /// Which simulated robot (seed of its kinematic error): keep it to scan the same robot
    /// again.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub robot_seed: u64,
    /// With --kinematic-error: the setup whose robot the true robot is drawn around (default:
    /// the scan's setup). Give the uncalibrated setup here when scanning with a calibrated one.
    #[arg(long, value_name = "setup.json")]
    pub true_setup: Option<PathBuf>,
    /// Bin frames B × B (the setup's principal point and pitch change as docs/formats.md says).
    #[arg(long, default_value_t = 1)]
    pub bin: usize,
    /// Rays per pixel along each axis for the holder (spheres, tube edges).
    #[arg(long, default_value_t = 3)]
    pub supersample: usize,
    /// Rays per pixel along each axis for the sample.
    #[arg(long, default_value_t = 1)]
    pub sample_supersample: usize,
    /// Simulate the holder as built: each sphere is rendered N(0, σ²) per axis (mm) away
    /// from the position --holder (or the built-in holder) gives, seeded by --seed; scan.json
    /// still names the CAD holder, truth.json records the rendered spheres under
    /// "holder_as_built". A 3D-printed holder with hand-pressed spheres: about 0.06.
    #[arg(long, default_value_t = 0.0, value_name = "SIGMA_MM")]
    pub holder_error_mm: f64,
    /// Seed of the holder-as-built error (default: --seed); the same value simulates the
    /// same physical holder in another scan.
    #[arg(long)]
    pub holder_seed: Option<u64>,
    /// Gaussian blur σ (pixels of the unbinned detector) for focal spot and detector.
    #[arg(long, default_value_t = 0.0)]
    pub blur_px: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Overwrite an existing scan in --out.
    #[arg(long)]
    pub force: bool,
}

/// The nominal frames of a pose list.
fn load_pose_list(path: &Path) -> anyhow::Result<Vec<NominalFrame>> {
    Ok(crate::io::pose_list::load_pose_list(path)?
        .into_iter()
        .map(|e| NominalFrame {
            pose: e.pose,
            joints_rad: e.joints_rad,
            pass: None,
        })
        .collect())
}

/// `--values`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ValuesArg {
    /// Detector counts (with --flat and --dark).
    Counts,
    /// Transmission I / I0.
    Transmission,
    /// Line integrals already.
    #[value(name = "line_integral")]
    LineIntegral,
}

impl From<ValuesArg> for ValuesKind {
    fn from(values: ValuesArg) -> ValuesKind {
        match values {
            ValuesArg::Counts => ValuesKind::Counts,
            ValuesArg::Transmission => ValuesKind::Transmission,
            ValuesArg::LineIntegral => ValuesKind::LineIntegral,
        }
    }
}

/// The built-in samples of `--phantom`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BuiltinPhantom {
    /// The analytic walnut (exact ellipsoid chords).
    Walnut,
    /// No sample: the holder alone.
    None,
}

/// `--phantom`: a built-in sample or a MetaImage volume.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PhantomArg {
    /// `walnut` or `none`.
    Builtin(BuiltinPhantom),
    /// Any other value: the path of a `.mhd` (or its `.raw`) or `.mha` volume.
    Volume(PathBuf),
}

impl std::fmt::Display for PhantomArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PhantomArg::Builtin(BuiltinPhantom::Walnut) => f.write_str("walnut"),
            PhantomArg::Builtin(BuiltinPhantom::None) => f.write_str("none"),
            PhantomArg::Volume(path) => write!(f, "{}", path.display()),
        }
    }
}

/// Parses `--phantom`: a built-in name, else a volume's path.
fn parse_phantom(text: &str) -> Result<PhantomArg, String> {
    use clap::ValueEnum as _;
    if text.is_empty() {
        return Err("expected walnut, none or a MetaImage volume (.mhd, .mha)".into());
    }
    Ok(match BuiltinPhantom::from_str(text, false) {
        Ok(builtin) => PhantomArg::Builtin(builtin),
        Err(_) => PhantomArg::Volume(PathBuf::from(text)),
    })
}

/// The sample named by `--phantom`.
fn load_phantom(phantom: &PhantomArg) -> anyhow::Result<Sample> {
    Ok(match phantom {
        PhantomArg::Builtin(BuiltinPhantom::Walnut) => Sample::Analytic(AnalyticPhantom::walnut()),
        PhantomArg::Builtin(BuiltinPhantom::None) => Sample::Empty,
        PhantomArg::Volume(path) => Sample::Voxels(crate::io::mhd::read_volume(path)?),
    })
}

/// Runs `robct scan`.
pub fn run(ctx: &Context, args: ScanArgs) -> anyhow::Result<ExitCode> {
    let given_setup = match &args.setup {
        Some(p) => Some(Setup::load(p)?),
        None => None,
    };
    let (holder, holder_ref) = holder_of(&args)?;
    if let Some(frames_dir) = &args.import {
        let joints_path = args.joints.as_ref().context("--import needs --joints")?;
        let setup = given_setup.unwrap_or_else(Setup::paper);
        return run_import(ctx, &args, frames_dir, joints_path, setup, holder_ref);
    }
    let (setup, frames) = if let Some(path) = &args.plan {
        let plan = load_plan(path)?;
        if !plan.passes.is_empty() && args.kinematic_error != 0.0 {
            bail!("{}: --kinematic-error simulates one grasp's robot; it is not available for a multi-grasp plan", path.display());
        }
        (
            given_setup.unwrap_or_else(|| plan.setup.clone()),
            frames_of_plan(&plan, path)?,
        )
    } else if let Some(path) = &args.trajectory {
        let setup = given_setup.unwrap_or_else(Setup::paper);
        let trajectory = Trajectory::load(path)?;
        progress::info(
            ctx.quiet,
            format!(
                "planning {} waypoints ({})",
                trajectory.poses().len(),
                trajectory.kind()
            ),
        );
        let plan = plan(&setup, &trajectory, &PlanOptions::default())
            .with_context(|| format!("cannot plan {}", path.display()))?;
        let frames = frames_of_plan(&plan, path)?;
        (setup, frames)
    } else {
        let poses = args
            .poses
            .as_ref()
            .context("scan needs --trajectory, --plan, --poses or --import")?;
        (
            given_setup.unwrap_or_else(Setup::paper),
            load_pose_list(poses)?,
        )
    };
    let sample = load_phantom(&args.phantom)?;
    let vec3 = |v: &Option<Vec<f64>>| {
        v.as_ref()
            .map_or(Vector3::zeros(), |v| Vector3::new(v[0], v[1], v[2]))
    };
    let mut placement = PlacementModel::isotropic(args.error_mm, args.error_deg);
    placement.systematic = PoseError {
        rotation_rad: vec3(&args.systematic_deg).map(f64::to_radians),
        translation_mm: vec3(&args.systematic_mm),
    };
    if !(args.error_mm >= 0.0 && args.error_deg >= 0.0) {
        bail!("--error-mm and --error-deg must be non-negative");
    }
    let robot_truth = robot_truth_of(&args, &setup)?;
    let spec = ScanSpec {
        setup,
        holder,
        holder_ref,
        holder_error_mm: args.holder_error_mm,
        holder_seed: args.holder_seed,
        sample,
        render: RenderOptions {
            supersample: args.supersample,
            sample_supersample: args.sample_supersample,
            blur_sigma_px: args.blur_px,
            bin: args.bin,
        },
        exposure: Exposure {
            open_beam_counts: args.dose,
            dark_counts: args.dark_counts,
            ..Exposure::default()
        },
        placement,
        robot_truth,
        seed: args.seed,
    };
    let outputs: Vec<PathBuf> = ["scan.json", "truth.json", "flat.tif", "dark.tif"]
        .into_iter()
        .map(String::from)
        .chain((0..frames.len()).map(crate::sim::frame_file_name))
        .map(|name| args.out.join(name))
        .collect();
    let outputs: Vec<(&Path, &str)> = outputs.iter().map(|p| (p.as_path(), "--out")).collect();
    crate::io::outputs::check_not_inputs(&outputs, &scan_inputs(&args))?;
    let bar = progress::bar(frames.len() as u64, "scan", ctx.quiet);
    let (pool, _) = super::thread_pool(args.threads)?;
    let written = pool.install(|| simulate_scan(&spec, &frames, &args.out, args.force, &bar))?;
    bar.finish_and_clear();
    let d = &written.manifest.setup.detector;
    progress::info(
        ctx.quiet,
        format!(
            "wrote {} frames of {} × {} to {} ({})\n  setup: {}; holder: {}; sample: {}; dose {} counts, dark {}; \
             placement error σ {} mm / {}° per axis, seed {}; bin {}",
            frames.len(),
            d.cols,
            d.rows,
            args.out.display(),
            written.manifest_path.display(),
            args.setup.as_ref().map_or("the built-in lab (720 × 720 of 0.6 mm, sdd 2160 mm)".into(), |p| p.display().to_string()),
            args.holder.as_ref().map_or("the built-in reference holder".into(), |p| p.display().to_string()),
            args.phantom,
            args.dose,
            args.dark_counts,
            args.error_mm,
            args.error_deg,
            args.seed,
            args.bin
        ),
    );
    Ok(ExitCode::SUCCESS)
}

/// The simulated true robot of `--kinematic-error` (none at scale 0).
fn robot_truth_of(args: &ScanArgs, setup: &Setup) -> anyhow::Result<Option<TrueRobot>> {
    if args.kinematic_error == 0.0 {
        return Ok(None);
    }
    let truth_setup = match &args.true_setup {
        Some(p) => Setup::load(p)?,
        None => setup.clone(),
    };
    let robot = truth_setup
        .robot
        .as_ref()
        .context("--kinematic-error: the setup has no \"robot\" to perturb")?;
    let error = KinematicError::draw(args.kinematic_error, args.robot_seed)?;
    Ok(Some(error.true_robot(robot)?))
}

/// The frames of a plan: each waypoint's forward-kinematics pose (in its grasp) and joint
/// reading. A multi-grasp plan's passes are one scan; at each regrasp step a real executor
/// stops, and the simulation says so and goes on as if the grasp had been changed.
fn frames_of_plan(plan: &Plan, path: &Path) -> anyhow::Result<Vec<NominalFrame>> {
    if plan.waypoints.is_empty() {
        bail!("{}: the plan has no waypoints", path.display());
    }
    let passes = waypoint_passes(plan).with_context(|| path.display().to_string())?;
    for step in plan
        .segments
        .iter()
        .filter_map(|s| s.regrasp.as_ref().map(|r| (s, r)))
    {
        let (segment, regrasp) = step;
        eprintln!(
            "regrasp stop after waypoint {} (grasp {} -> {}): simulated as done",
            segment.from_index, regrasp.from_grasp, regrasp.to_grasp
        );
    }
    Ok(plan
        .waypoints
        .iter()
        .zip(passes)
        .map(|(w, pass)| NominalFrame {
            pose: Pose::from_json(&w.pose),
            joints_rad: Some(w.joints_rad.to_vec()),
            pass: pass.map(|(grasp, number, _)| (grasp, number)),
        })
        .collect())
}

/// The holder of `--holder` (named by a path relative to the output directory), or the
/// built-in one (written inline).
fn holder_of(args: &ScanArgs) -> anyhow::Result<(Holder, HolderRef)> {
    Ok(match &args.holder {
        Some(p) => (
            Holder::load(p)?,
            HolderRef::Path(relative_path(p, &args.out)),
        ),
        None => {
            let holder = Holder::builtin();
            (holder.clone(), HolderRef::Inline(Box::new(holder)))
        }
    })
}

/// The input files of a scan command (what its output must never replace).
fn scan_inputs(args: &ScanArgs) -> Vec<PathBuf> {
    let mut inputs: Vec<PathBuf> = [
        &args.trajectory,
        &args.plan,
        &args.poses,
        &args.setup,
        &args.true_setup,
        &args.holder,
        &args.joints,
        &args.passes,
        &args.flat,
        &args.dark,
    ]
    .into_iter()
    .flatten()
    .cloned()
    .collect();
    if let PhantomArg::Volume(path) = &args.phantom {
        let (mhd, raw) = crate::io::mhd::volume_paths(path);
        inputs.extend([mhd, raw]);
    }
    inputs
}

/// `robct scan --import`: scan.json for a folder of real frames and their joint readings.
fn run_import(
    ctx: &Context,
    args: &ScanArgs,
    frames_dir: &Path,
    joints_path: &Path,
    setup: Setup,
    holder_ref: HolderRef,
) -> anyhow::Result<ExitCode> {
    let spec = ImportSpec {
        frames_dir: frames_dir.to_path_buf(),
        joints: joints_path.to_path_buf(),
        passes: args.passes.clone(),
        values: args.values.into(),
        flat: args.flat.clone(),
        dark: args.dark.clone(),
        setup,
        holder: holder_ref,
        out: args.out.clone(),
        force: args.force,
        inputs: scan_inputs(args),
    };
    let bar = progress::bar(0, "check", ctx.quiet);
    let imported = import_scan(&spec, &bar);
    bar.finish_and_clear();
    let imported = imported?;
    for warning in &imported.warnings {
        eprintln!("warning: {warning}");
    }
    progress::info(
        ctx.quiet,
        format!(
            "wrote {} for {} frames of {}",
            imported.manifest_path.display(),
            imported.frames,
            frames_dir.display()
        ),
    );
    Ok(if imported.unreadable.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn scan_args(extra: &[&str]) -> Result<ScanArgs, String> {
        let argv = ["robct", "scan", "--import", "raw", "--joints", "j.csv"];
        match Cli::try_parse_from(argv.iter().chain(extra)) {
            Ok(Cli {
                command: Command::Scan(args),
                ..
            }) => Ok(*args),
            Ok(_) => Err("not scan".into()),
            Err(e) => Err(e.to_string()),
        }
    }

    #[test]
    fn values_and_phantom_take_todays_spellings_and_a_bad_value_names_the_choices() {
        assert_eq!(scan_args(&[]).unwrap().values, ValuesArg::Counts);
        let line = scan_args(&["--values", "line_integral"]).unwrap().values;
        assert_eq!(ValuesKind::from(line), ValuesKind::LineIntegral);
        let e = scan_args(&["--values", "line-integrals"]).unwrap_err();
        assert!(
            e.contains("--values") && e.contains("counts, transmission, line_integral"),
            "{e}"
        );
        let phantom = |v: &str| scan_args(&["--phantom", v]).unwrap().phantom;
        assert_eq!(phantom("none"), PhantomArg::Builtin(BuiltinPhantom::None));
        assert_eq!(
            scan_args(&[]).unwrap().phantom,
            PhantomArg::Builtin(BuiltinPhantom::Walnut)
        );
        assert_eq!(phantom("vol.mhd"), PhantomArg::Volume("vol.mhd".into()));
        assert_eq!(phantom("vol.mhd").to_string(), "vol.mhd");
        assert_eq!(phantom("walnut").to_string(), "walnut");
        let e = scan_args(&["--phantom", ""]).unwrap_err();
        assert!(e.contains("--phantom") && e.contains("walnut, none"), "{e}");
    }
}

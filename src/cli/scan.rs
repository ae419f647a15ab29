//! `robct scan`: a simulated acquisition written as a scan directory, or (`--import`) a
//! lab's own frames and recorded joint angles turned into one.
//!
//! Simulation takes its nominal poses from a trajectory (`--trajectory`, planned first
//! with `robot::planner::plan`), from a plan (`--plan plan.json`, its waypoints' joints
//! and forward-kinematics poses), or from a pose list (`--poses poses.json`):
//! `{"poses": [{"rz_ry_rx_deg": [a, b, c], "t_mm": [x, y, z], "joints_rad": [...]}, ...]}`
//! (holder → source poses in docs/formats.md's convention; `joints_rad` optional, copied into
//! scan.json).
//!
//! Import reads a folder of TIFF frames (sorted by file name) and one joint reading per
//! frame (`--joints`: CSV with 7 angles in rad per row, an optional header row; or JSON,
//! `[[q1..q7], ...]` or `{"joints_rad": [[...], ...]}`), and writes scan.json with the
//! nominal pose of each frame from forward kinematics of the setup's robot:
//! `base_pose ∘ FK_flange(q) ∘ holder_in_flange`.

use crate::cli::Context;
use crate::geometry::{Pose, PoseJson, Setup};
use crate::holder::Holder;
use crate::io::manifest::{relative_path, HolderRef, ScanFrame, ScanManifest, ValuesKind};
use crate::io::tiff::read_tiff_frame;
use crate::io::write_json;
use crate::progress;
use crate::robot::multigrasp::waypoint_passes;
use crate::robot::planner::{plan, Plan, PlanOptions};
use crate::robot::trajectory::Trajectory;
use crate::robot::{JointVector, RobotModel};
use crate::sim::{
    simulate_scan, AnalyticPhantom, Exposure, KinematicError, NominalFrame, PlacementModel,
    PoseError, RenderOptions, Sample, ScanSpec, TrueRobot,
};
use anyhow::{bail, Context as _};
use nalgebra::Vector3;
use serde::Deserialize;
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
    #[arg(
        long,
        default_value = "counts",
        value_name = "counts|transmission|line_integral",
        requires = "import"
    )]
    pub values: String,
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
    #[arg(long, default_value = "walnut", value_name = "walnut|none|vol.mhd")]
    pub phantom: String,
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

/// One entry of a pose list.
#[derive(Debug, Deserialize)]
struct PoseEntry {
    rz_ry_rx_deg: [f64; 3],
    t_mm: [f64; 3],
    #[serde(default)]
    joints_rad: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct PoseList {
    poses: Vec<PoseEntry>,
}

/// Reads a pose list file into nominal frames.
pub fn load_pose_list(path: &Path) -> anyhow::Result<Vec<NominalFrame>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the pose list {}", path.display()))?;
    let list: PoseList = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a pose list ({{\"poses\": [...]}})", path.display()))?;
    if list.poses.is_empty() {
        bail!("{}: field \"poses\" is empty", path.display());
    }
    list.poses
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let json = PoseJson {
                rz_ry_rx_deg: e.rz_ry_rx_deg,
                t_mm: e.t_mm,
            };
            if !json.is_finite() {
                bail!("{}: poses[{i}] is not finite", path.display());
            }
            if let Some(q) = &e.joints_rad {
                if q.len() != 7 || !q.iter().all(|x| x.is_finite()) {
                    bail!(
                        "{}: poses[{i}].joints_rad must be 7 finite angles",
                        path.display()
                    );
                }
            }
            Ok(NominalFrame {
                pose: Pose::from_json(&json),
                joints_rad: e.joints_rad,
                pass: None,
            })
        })
        .collect()
}

/// The sample named by `--phantom`.
pub fn load_phantom(name: &str) -> anyhow::Result<Sample> {
    Ok(match name {
        "walnut" => Sample::Analytic(AnalyticPhantom::walnut()),
        "none" => Sample::Empty,
        path => Sample::Voxels(crate::io::mhd::read_volume(Path::new(path))?),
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

/// Reads a plan.json.
fn load_plan(path: &Path) -> anyhow::Result<Plan> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the plan {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a plan (robct plan's plan.json)", path.display()))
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

/// Parses recorded joint angles: CSV/whitespace rows of 7 numbers (rad) with an optional
/// header row and `#` comments, or JSON (`[[...], ...]` or `{"joints_rad": [[...], ...]}`).
pub fn parse_joints(text: &str, path: &Path) -> anyhow::Result<Vec<[f64; 7]>> {
    let rows: Vec<Vec<f64>> = if text.trim_start().starts_with(['[', '{']) {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum JointsJson {
            List(Vec<Vec<f64>>),
            Object { joints_rad: Vec<Vec<f64>> },
        }
        match serde_json::from_str(text)
            .with_context(|| format!("{}: not a JSON list of joint readings", path.display()))?
        {
            JointsJson::List(rows) | JointsJson::Object { joints_rad: rows } => rows,
        }
    } else {
        let mut rows = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line
                .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
                .filter(|f| !f.is_empty())
                .collect();
            match fields
                .iter()
                .map(|f| f.parse::<f64>())
                .collect::<Result<Vec<f64>, _>>()
            {
                Ok(values) => rows.push(values),
                Err(_) if rows.is_empty() => continue,
                Err(e) => bail!("{} line {}: not a number ({e})", path.display(), n + 1),
            }
        }
        rows
    };
    if rows.is_empty() {
        bail!("{}: no joint readings", path.display());
    }
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            let q: [f64; 7] = r.as_slice().try_into().map_err(|_| {
                anyhow::anyhow!(
                    "{} reading {}: {} angles, expected 7 (rad)",
                    path.display(),
                    i + 1,
                    r.len()
                )
            })?;
            if !q.iter().all(|x| x.is_finite()) {
                bail!("{} reading {}: not finite", path.display(), i + 1);
            }
            Ok(q)
        })
        .collect()
}

/// The nominal holder pose of each joint reading: `base_pose ∘ FK_flange(q) ∘
/// holder_in_flange` with the setup's robot (its URDF, or the built-in Panda).
pub fn poses_from_joints(
    setup: &Setup,
    joints: &[[f64; 7]],
    what: &str,
) -> anyhow::Result<Vec<Pose>> {
    poses_from_joints_in_grasps(setup, joints, &vec![None; joints.len()], what)
}

/// [`poses_from_joints`] with reading i held at `mounts[i]` (a grasp's holder_in_flange)
/// where given, else at the setup's.
fn poses_from_joints_in_grasps(
    setup: &Setup,
    joints: &[[f64; 7]],
    mounts: &[Option<Pose>],
    what: &str,
) -> anyhow::Result<Vec<Pose>> {
    let robot = setup
        .robot
        .as_ref()
        .with_context(|| format!("{what}: the setup has no \"robot\" (base_pose, holder_in_flange) for forward kinematics"))?;
    let readings: Vec<&[f64]> = joints.iter().map(|q| q.as_slice()).collect();
    Ok(crate::robot::nominal::holder_poses_in_grasps(
        robot, &readings, mounts, what,
    )?)
}

/// How far (rad, 1°) a recorded joint may lie outside its limit — encoder noise at a
/// limit — before the reading is refused as impossible for the robot.
const JOINT_LIMIT_TOLERANCE_RAD: f64 = 0.0175;

/// Warns about readings just outside the robot's joint limits and refuses readings the
/// robot cannot have (angles in degrees, another robot's file), naming them by index.
fn check_joint_limits(model: &RobotModel, joints: &[[f64; 7]], what: &str) -> anyhow::Result<()> {
    let mut impossible = Vec::new();
    for (i, q) in joints.iter().enumerate() {
        if let Some((_, excess, text)) = model.limit_excess(&JointVector::from_column_slice(q)) {
            if excess > JOINT_LIMIT_TOLERANCE_RAD {
                impossible.push(format!("reading {} (frame {i}): {text}", i + 1));
            } else {
                eprintln!("warning: {what} reading {} (frame {i}): {text}", i + 1);
            }
        }
    }
    if !impossible.is_empty() {
        let shown = impossible.len().min(5);
        bail!(
            "{what}: {} of {} readings lie outside the robot's joint limits (angles must be in rad, not degrees): {}{}",
            impossible.len(),
            joints.len(),
            impossible[..shown].join("; "),
            if impossible.len() > shown { "; ..." } else { "" }
        );
    }
    Ok(())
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
    if !matches!(args.phantom.as_str(), "walnut" | "none") {
        let (mhd, raw) = crate::io::mhd::volume_paths(Path::new(&args.phantom));
        inputs.extend([mhd, raw]);
    }
    inputs
}

/// The setup's robot model: its URDF, or the built-in Panda.
fn robot_model(setup: &Setup) -> anyhow::Result<RobotModel> {
    Ok(match setup.robot.as_ref() {
        Some(robot) => RobotModel::for_setup(robot)?,
        None => RobotModel::builtin_panda(),
    })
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
    let values = ValuesKind::parse(&args.values, Path::new("--values"))?;
    let skip: Vec<PathBuf> = [&args.flat, &args.dark]
        .into_iter()
        .flatten()
        .filter_map(|p| std::fs::canonicalize(p).ok())
        .collect();
    let mut files: Vec<PathBuf> = std::fs::read_dir(frames_dir)
        .with_context(|| format!("cannot read the frame folder {}", frames_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
        })
        .filter(|p| std::fs::canonicalize(p).map_or(true, |c| !skip.contains(&c)))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no .tif frames in this folder", frames_dir.display());
    }
    let text = std::fs::read_to_string(joints_path)
        .with_context(|| format!("cannot read the joint readings {}", joints_path.display()))?;
    let joints = parse_joints(&text, joints_path)?;
    if joints.len() != files.len() {
        bail!(
            "{} has {} joint readings but {} holds {} frames (name its flat and dark frames with --flat and --dark)",
            joints_path.display(),
            joints.len(),
            frames_dir.display(),
            files.len()
        );
    }
    let what = joints_path.display().to_string();
    check_joint_limits(&robot_model(&setup)?, &joints, &what)?;
    let passes = match &args.passes {
        Some(path) => {
            let plan = load_plan(path)?;
            if plan.waypoints.len() != joints.len() {
                bail!(
                    "{} has {} waypoints but {} has {} joint readings (the frames must be the plan's waypoints, in order)",
                    path.display(),
                    plan.waypoints.len(),
                    joints_path.display(),
                    joints.len()
                );
            }
            waypoint_passes(&plan).with_context(|| path.display().to_string())?
        }
        None => vec![None; joints.len()],
    };
    let mounts: Vec<Option<Pose>> = passes
        .iter()
        .map(|p| p.as_ref().map(|(_, _, mount)| *mount))
        .collect();
    let poses = poses_from_joints_in_grasps(&setup, &joints, &mounts, &what)?;
    let d = &setup.detector;
    let manifest_path = args.out.join("scan.json");
    let mut inputs = scan_inputs(args);
    inputs.extend(files.iter().cloned());
    crate::io::outputs::check_not_inputs(&[(&manifest_path, "--out")], &inputs)?;
    let bar = progress::bar(files.len() as u64, "check", ctx.quiet);
    for f in args.flat.iter().chain(args.dark.iter()) {
        read_tiff_frame(f, Some((d.cols, d.rows)))?;
    }
    // A frame that cannot be read fails only itself: it is listed (calibrate marks it
    // failed with the reason) and named here.
    let mut unreadable = Vec::new();
    for (i, f) in files.iter().enumerate() {
        if let Err(e) = read_tiff_frame(f, Some((d.cols, d.rows))) {
            unreadable.push(format!("frame {i}: {e}"));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if unreadable.len() == files.len() {
        bail!(
            "no frame of {} can be read: {}",
            frames_dir.display(),
            unreadable.join("; ")
        );
    }
    for problem in &unreadable {
        eprintln!("warning: {problem}");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    if manifest_path.exists() && !args.force {
        bail!(
            "{}: a scan is already here; pass --force to overwrite it",
            manifest_path.display()
        );
    }
    let rel = |p: &Path| relative_path(p, &args.out);
    let manifest = ScanManifest {
        setup,
        holder: holder_ref,
        values: values.as_str().to_string(),
        flat: args.flat.as_deref().map(rel),
        dark: args.dark.as_deref().map(rel),
        frames: files
            .iter()
            .zip(&poses)
            .zip(&joints)
            .zip(&passes)
            .map(|(((f, p), q), pass)| ScanFrame {
                file: rel(f),
                pose: Some(p.to_json()),
                joints_rad: Some(q.to_vec()),
                grasp: pass.as_ref().map(|p| p.0.clone()),
                pass: pass.as_ref().map(|p| p.1),
            })
            .collect(),
    };
    write_json(&manifest_path, &manifest)?;
    progress::info(
        ctx.quiet,
        format!(
            "wrote {} for {} frames of {}",
            manifest_path.display(),
            files.len(),
            frames_dir.display()
        ),
    );
    Ok(if unreadable.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RobotSetup;

    #[test]
    fn joint_readings_parse_from_csv_with_header_and_json() {
        let csv = "q1,q2,q3,q4,q5,q6,q7\n0,0.1,0.2,-1.5,0,1.6,0.7\n# comment\n1 2 3 4 5 6 7\n";
        let rows = parse_joints(csv, Path::new("j.csv")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        let json = r#"{"joints_rad": [[0,0,0,-1,0,1,0]]}"#;
        assert_eq!(parse_joints(json, Path::new("j.json")).unwrap().len(), 1);
        let bad = parse_joints("1,2,3\n", Path::new("j.csv"))
            .unwrap_err()
            .to_string();
        assert!(bad.contains("j.csv") && bad.contains("expected 7"), "{bad}");
    }

    #[test]
    fn forward_kinematics_of_zero_joints_is_the_published_flange_pose() {
        // docs/robot.md: q = 0 puts the flange at (88, 0, 926) mm with R = diag(1, -1, -1).
        let identity = Pose::identity().to_json();
        let mut setup = Setup::paper();
        setup.robot = Some(RobotSetup {
            urdf: None,
            base_pose: identity,
            holder_in_flange: identity,
            joint_corrections: Vec::new(),
        });
        let pose = poses_from_joints(&setup, &[[0.0; 7]], "test").unwrap()[0];
        assert!((pose.translation_mm() - Vector3::new(88.0, 0.0, 926.0)).norm() < 1e-6);
        let r = pose.rotation_matrix();
        let expected = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        assert!((r.matrix() - expected).norm() < 1e-9);
        setup.robot = None;
        assert!(poses_from_joints(&setup, &[[0.0; 7]], "test").is_err());
    }
}

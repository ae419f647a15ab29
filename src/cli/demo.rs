//! `robct demo`: the whole chain on built-in defaults, file to file, as a user would run it —
//! plan a trajectory in the default lab, scan the built-in walnut with robot placement
//! errors, calibrate, and reconstruct three ways (true poses = what a precision rotation
//! stage gives, nominal poses = the uncalibrated robot, calibrated poses), then score each
//! against the phantom inside the holder and write a report.

use super::Context;
use crate::calib::score::{interior_grid, pose_error, quantile};
use crate::calib::Camera;
use crate::demo::{write_side_by_side, Column, StagingDir};
use crate::eval::{compare, cylinder_mask, Scores};
use crate::geometry::{Pose, VolumeGrid};
use crate::io::manifest::{load_truth, LoadedCalibration};
use crate::io::{mhd, write_json};
use crate::progress::info;
use crate::sim::AnalyticPhantom;
use anyhow::{bail, Context as _};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// How big a demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoSize {
    /// A few minutes on 2 cores: 720 × 720 frames, coarse volume from 4 × 4 binned frames.
    Small,
    /// The paper's sizes: 720 × 720 frames, 1000 projections, a 720³ volume of 0.1 mm.
    Paper,
}

/// Which trajectory the robot runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoTrajectory {
    /// The paper's circle about the vertical holder axis.
    Circle,
    /// Viewing directions over the full sphere (what a rotation stage cannot do).
    Sphere,
}

/// Arguments of `robct demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder; refused when it exists and is not empty, unless --force.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// small (minutes) or paper (the paper's sizes; hours).
    #[arg(long, value_enum, default_value_t = DemoSize::Small)]
    pub size: DemoSize,
    /// circle (the paper's experiment) or sphere (full-sphere orientations).
    #[arg(long, value_enum, default_value_t = DemoTrajectory::Circle)]
    pub trajectory: DemoTrajectory,
    /// Seed of the robot placement errors and the photon noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of projections (default: 90 small circle, 150 small sphere, 1000 paper).
    #[arg(long)]
    pub projections: Option<usize>,
    /// Replace a non-empty output folder.
    #[arg(long)]
    pub force: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The sizes of one demo run.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    projections: usize,
    recon_bin: usize,
    volume: [usize; 3],
    voxel_mm: f64,
    iterations: usize,
    error_mm: f64,
    error_deg: f64,
}

impl Sizes {
    fn new(args: &DemoArgs) -> Sizes {
        let (projections, recon_bin, volume, voxel_mm) = match (args.size, args.trajectory) {
            // The holder is 40 mm wide and 56 mm tall: the volume covers all of it so that
            // the tube and spheres that every frame sees are inside the reconstruction.
            (DemoSize::Small, DemoTrajectory::Circle) => (90, 4, [86, 86, 118], 0.5),
            (DemoSize::Small, DemoTrajectory::Sphere) => (150, 4, [86, 86, 118], 0.5),
            (DemoSize::Paper, _) => (1000, 1, [720, 720, 720], 0.1),
        };
        Sizes {
            projections: args.projections.unwrap_or(projections),
            recon_bin,
            volume,
            voxel_mm,
            iterations: match args.size {
                DemoSize::Small => 30,
                DemoSize::Paper => 50,
            },
            error_mm: 0.5,
            error_deg: 0.5,
        }
    }
}

/// One row of the result table.
#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    name: &'static str,
    method: &'static str,
    volume_file: String,
    poses: &'static str,
    rmse_per_mm: f64,
    psnr_db: f64,
    ssim: f64,
    pose_error_median_um: f64,
    pose_error_p95_um: f64,
}

/// Runs one subcommand with the arguments a user would type, timing it.
fn stage(
    ctx: &Context,
    times: &mut Vec<(String, f64)>,
    name: &str,
    argv: &[String],
) -> anyhow::Result<ExitCode> {
    info(ctx.quiet, format!("\n== {name}: robct {}", argv.join(" ")));
    let start = Instant::now();
    let code = super::dispatch(ctx, argv).with_context(|| format!("demo stage {name}"))?;
    times.push((name.to_string(), start.elapsed().as_secs_f64()));
    Ok(code)
}

/// The `robct scan` stage of `plan` into `scan` with the demo's seed and robot errors.
fn scan_argv(plan: &Path, scan: &Path, seed: u64, sizes: &Sizes) -> Vec<String> {
    vec![
        "scan".into(),
        "--plan".into(),
        path_arg(plan),
        "--out".into(),
        path_arg(scan),
        "--seed".into(),
        seed.to_string(),
        "--error-mm".into(),
        sizes.error_mm.to_string(),
        "--error-deg".into(),
        sizes.error_deg.to_string(),
    ]
}

/// A path as a command-line argument of a demo stage.
fn path_arg(p: &Path) -> String {
    p.display().to_string()
}

/// Writes a calibration.json that gives every frame the pose `pick` chooses, so that
/// `robct reconstruct` can run on true or nominal poses exactly as on calibrated ones.
fn write_pose_variant(
    calibration: &LoadedCalibration,
    out: &Path,
    pick: impl Fn(&crate::io::manifest::CalibFrame) -> anyhow::Result<crate::geometry::PoseJson>,
) -> anyhow::Result<()> {
    let mut manifest = calibration.manifest.clone();
    for f in &mut manifest.frames {
        f.pose = pick(f)?;
        f.status = "ok".into();
    }
    write_json(out, &manifest)?;
    Ok(())
}

/// Runs `robct demo`.
pub fn run(ctx: &Context, args: DemoArgs) -> anyhow::Result<ExitCode> {
    let sizes = Sizes::new(&args);
    if sizes.projections < 8 {
        bail!("--projections must be at least 8");
    }
    if args.size == DemoSize::Paper {
        print_paper_estimate(&sizes);
    }
    let staging = StagingDir::new(&args.out, args.force)?;
    let dir = staging.path().to_path_buf();
    let threads: Vec<String> = args
        .threads
        .map(|t| vec!["--threads".to_string(), t.to_string()])
        .unwrap_or_default();
    let total = Instant::now();
    let mut times = Vec::new();

    // 1. The trajectory, as a user would write it.
    let trajectory = dir.join("trajectory.json");
    let spec = match args.trajectory {
        DemoTrajectory::Circle => {
            serde_json::json!({"kind": "circle", "count": sizes.projections, "range_deg": 360.0})
        }
        DemoTrajectory::Sphere => serde_json::json!({"kind": "sphere", "count": sizes.projections}),
    };
    write_json(&trajectory, &spec)?;

    // 2. Plan it in the default lab.
    let plan = dir.join("plan.json");
    let mut argv = vec![
        "plan".into(),
        "--trajectory".into(),
        path_arg(&trajectory),
        "--out".into(),
        path_arg(&plan),
    ];
    argv.extend(["--preview".into(), path_arg(&dir.join("plan.png"))]);
    if args.trajectory == DemoTrajectory::Sphere {
        // The full sphere needs several grasps; plan.png is then the coverage figure.
        argv.extend(["--grasps".into(), "auto".into()]);
    }
    stage(ctx, &mut times, "plan", &argv)?;

    // 3. Scan the walnut with robot placement errors.
    let scan = dir.join("scan");
    let mut argv = scan_argv(&plan, &scan, args.seed, &sizes);
    argv.extend([
        // A lab's holder as built: its spheres sit ~0.1 mm off the CAD model.
        "--holder-error-mm".into(),
        HOLDER_ERROR_MM.to_string(),
    ]);
    argv.extend(threads.iter().cloned());
    stage(ctx, &mut times, "scan", &argv)?;

    // 4a. Calibrate with the CAD holder as it is, for comparison.
    let calibration_cad = dir.join("calibration_cad_holder.json");
    let mut argv = vec![
        "calibrate".into(),
        path_arg(&scan),
        "--no-refine-holder".into(),
        "--out".into(),
        path_arg(&calibration_cad),
    ];
    argv.extend(threads.iter().cloned());
    stage(ctx, &mut times, "calibrate (CAD holder)", &argv)?;

    // 4. Calibrate (a failed frame is reported and keeps its nominal pose).
    let calibration = dir.join("calibration.json");
    let overlays = dir.join("overlays");
    let mut argv = vec![
        "calibrate".into(),
        path_arg(&scan),
        "--out".into(),
        path_arg(&calibration),
    ];
    argv.extend(["--overlays".into(), path_arg(&overlays)]);
    argv.extend(threads.iter().cloned());
    let calib_code = stage(ctx, &mut times, "calibrate", &argv)?;
    let loaded = LoadedCalibration::load(&calibration)?;
    let failed = loaded.manifest.frames.iter().filter(|f| !f.is_ok()).count();
    keep_first_overlay(&overlays)?;

    // 5. Reconstruct with true, nominal and calibrated poses.
    let truth = load_truth(&scan.join("truth.json"))?;
    let variants = [
        (
            "reference",
            "true poses (precision stage)",
            dir.join("poses_true.json"),
        ),
        (
            "uncalibrated",
            "nominal robot poses",
            dir.join("poses_nominal.json"),
        ),
        ("calibrated", "calibrated poses", calibration.clone()),
    ];
    write_pose_variant(&loaded, &variants[0].2, |f| {
        truth
            .get(&f.file)
            .copied()
            .with_context(|| format!("truth.json has no pose for {}", f.file))
    })?;
    write_pose_variant(&loaded, &variants[1].2, |f| {
        f.nominal
            .with_context(|| format!("calibration.json: {} has no nominal pose", f.file))
    })?;
    let size = format!(
        "{},{},{}",
        sizes.volume[0], sizes.volume[1], sizes.volume[2]
    );
    // Each pose set twice: the default reconstruction (after) and the plain CG the demo
    // ran before the automatic TV default (before), so the report shows what it gained.
    let before_iterations = sizes.iterations.to_string();
    let methods: [(&str, &str, Vec<String>); 2] = [
        ("", "default (TV, automatic)", Vec::new()),
        (
            "_cg",
            "before: plain CG",
            vec![
                "--solver".into(),
                "cg".into(),
                "--iterations".into(),
                before_iterations,
            ],
        ),
    ];
    let mut volumes = Vec::new();
    for (name, _, poses) in &variants {
        for (suffix, _, method_args) in &methods {
            let out = dir.join(format!("vol_{name}{suffix}.raw"));
            let mut argv = vec![
                "reconstruct".into(),
                "--calibration".into(),
                path_arg(poses),
                "--out".into(),
                path_arg(&out),
                "--size".into(),
                size.clone(),
                "--voxel-mm".into(),
                sizes.voxel_mm.to_string(),
                "--bin".into(),
                sizes.recon_bin.to_string(),
            ];
            argv.extend(method_args.iter().cloned());
            argv.extend(threads.iter().cloned());
            stage(
                ctx,
                &mut times,
                &format!("reconstruct ({name}{suffix})"),
                &argv,
            )?;
            volumes.push(mhd::read_volume(&out)?);
        }
    }

    // 6. Score against the phantom inside the holder.
    let grid = VolumeGrid::centred(sizes.volume, sizes.voxel_mm, [0.0; 3])?;
    let phantom = AnalyticPhantom::walnut().voxelise(&grid, 4);
    mhd::write_volume(&dir.join("phantom.raw"), &phantom)?;
    let holder = crate::holder::Holder::builtin();
    // The interior, kept half a millimetre off the tube's inner wall so that the wall's
    // partial-volume edge does not count as the sample.
    let mask_radius_mm = holder.cylinder.inner_diameter_mm / 2.0 - 0.5;
    let mask = cylinder_mask(&grid, mask_radius_mm, holder.cylinder.height_mm);
    let camera = Camera::new(&loaded.manifest.setup);
    let pose_grid = interior_grid();
    let mut rows = Vec::new();
    let runs = variants
        .iter()
        .flat_map(|v| methods.iter().map(move |m| (v, m.0, m.1)));
    for (((name, label, poses), suffix, method), volume) in runs.zip(&volumes) {
        let Scores {
            rmse,
            psnr_db,
            ssim,
        } = compare(volume, &phantom, &mask);
        let used = LoadedCalibration::load(poses)?;
        let errors_um = pose_errors_um(&used, &truth, &camera, &pose_grid);
        rows.push(Row {
            name,
            method,
            volume_file: format!("vol_{name}{suffix}.raw"),
            poses: label,
            rmse_per_mm: rmse,
            psnr_db,
            ssim,
            pose_error_median_um: quantile(&errors_um, 0.5),
            pose_error_p95_um: quantile(&errors_um, 0.95),
        });
    }
    let mut single_grasp = String::new();
    if args.trajectory == DemoTrajectory::Sphere {
        let (row, text) = single_grasp_comparison(
            ctx,
            &mut times,
            &dir,
            &args,
            &sizes,
            &threads,
            &trajectory,
            &phantom,
            &mask,
        )?;
        rows.push(row);
        single_grasp = text;
    }
    let calibration_rows = [
        ("CAD holder as drawn (--no-refine-holder)", &calibration_cad),
        (
            "holder as built, refined across the scan (default)",
            &calibration,
        ),
    ]
    .iter()
    .map(|(label, path)| calibration_row(label, path, &truth, &camera, &pose_grid))
    .collect::<anyhow::Result<Vec<_>>>()?;
    let columns: Vec<Column> = variants
        .iter()
        // The default reconstruction of each pose set (each has a "before" run too).
        .zip(volumes.iter().step_by(2))
        .map(|((name, detail, _), volume)| Column {
            name,
            detail,
            volume,
        })
        .chain([Column {
            name: "phantom",
            detail: "the truth, voxelised",
            volume: &phantom,
        }])
        .collect();
    write_side_by_side(&dir.join("figure_slices.png"), &columns, 3)?;
    let total_s = total.elapsed().as_secs_f64();
    times.push(("total".into(), total_s));

    let frames = loaded.manifest.frames.len();
    let planned: crate::robot::planner::Plan =
        serde_json::from_str(&std::fs::read_to_string(&plan)?)
            .with_context(|| format!("{}: not a plan", plan.display()))?;
    let requested = planned.summary.trajectory_waypoints;
    write_json(
        &dir.join("metrics.json"),
        &serde_json::json!({
            "trajectory": spec, "seed": args.seed, "requested_waypoints": requested, "frames": frames, "failed_frames": failed,
            "volume_size": sizes.volume, "voxel_mm": sizes.voxel_mm, "iterations": sizes.iterations,
            "reconstruction_bin": sizes.recon_bin, "error_mm": sizes.error_mm, "error_deg": sizes.error_deg,
            "mask": {"radius_mm": mask_radius_mm, "height_mm": holder.cylinder.height_mm},
            "rows": rows, "holder_error_mm": HOLDER_ERROR_MM, "calibration": calibration_rows,
        }),
    )?;
    let table = format!(
        "{}\n\nCalibration (holder spheres simulated N(0, {HOLDER_ERROR_MM} mm) per axis off the CAD model; \
         pose errors over the holder interior, µm; aligned: one common rigid correction removed):\n\n{}",
        table_markdown(&rows),
        calibration_markdown(&calibration_rows)
    );
    let timing = timing_markdown(&times);
    let mut coverage = pass_coverage(&plan)?;
    if requested as usize > frames {
        let _ = write!(
            coverage,
            " Of {requested} requested views, {} could not be reached in any grasp \
             (collision, or the hand in the beam); plan.json lists each with its reason.",
            requested as usize - frames
        );
    }
    coverage.push_str(&single_grasp);
    write_report(
        &dir,
        &args,
        &sizes,
        frames,
        failed,
        &table,
        &timing,
        calib_code != ExitCode::SUCCESS,
        &coverage,
    )?;
    let done = staging.finish()?;
    println!("\n{table}\n{timing}");
    println!(
        "{frames} frames, {failed} failed calibration; report: {}",
        done.join("report.md").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Per-pass coverage of a multi-grasp plan, for the report ("" for one grasp).
fn pass_coverage(plan: &Path) -> anyhow::Result<String> {
    let plan: crate::robot::planner::Plan =
        serde_json::from_str(&std::fs::read_to_string(plan)?)
            .with_context(|| format!("{}: not a plan", plan.display()))?;
    let passes: Vec<String> = plan
        .passes
        .iter()
        .enumerate()
        .map(|(k, p)| {
            format!(
                "pass {} ({} grasp) {} views",
                k + 1,
                p.grasp,
                p.indices.len()
            )
        })
        .collect();
    Ok(if passes.is_empty() {
        String::new()
    } else {
        format!(
            " The views were planned over {} grasps with a regrasp stop between passes: {}.",
            passes.len(),
            passes.join(", ")
        )
    })
}

/// The sphere demo's comparison: the same trajectory planned from the one stem grasp
/// (views the hand occludes dropped), scanned with the same seed, calibrated and
/// reconstructed; returns its table row and a sentence for the report.
#[allow(clippy::too_many_arguments)]
fn single_grasp_comparison(
    ctx: &Context,
    times: &mut Vec<(String, f64)>,
    dir: &Path,
    args: &DemoArgs,
    sizes: &Sizes,
    threads: &[String],
    trajectory: &Path,
    phantom: &crate::geometry::Volume,
    mask: &[bool],
) -> anyhow::Result<(Row, String)> {
    let single = dir.join("single_grasp");
    std::fs::create_dir_all(&single)?;
    let plan = single.join("plan.json");
    let argv: Vec<String> = vec![
        "plan".into(),
        "--trajectory".into(),
        path_arg(trajectory),
        "--out".into(),
        path_arg(&plan),
        "--skip-unreachable".into(),
    ];
    stage(ctx, times, "plan (single grasp)", &argv)?;
    let scan = single.join("scan");
    let mut argv = scan_argv(&plan, &scan, args.seed, sizes);
    argv.extend(threads.iter().cloned());
    stage(ctx, times, "scan (single grasp)", &argv)?;
    let calibration = single.join("calibration.json");
    let mut argv: Vec<String> = vec![
        "calibrate".into(),
        path_arg(&scan),
        "--out".into(),
        path_arg(&calibration),
    ];
    argv.extend(threads.iter().cloned());
    stage(ctx, times, "calibrate (single grasp)", &argv)?;
    let out = single.join("vol_calibrated.raw");
    let size = format!(
        "{},{},{}",
        sizes.volume[0], sizes.volume[1], sizes.volume[2]
    );
    let mut argv: Vec<String> = vec![
        "reconstruct".into(),
        "--calibration".into(),
        path_arg(&calibration),
        "--out".into(),
        path_arg(&out),
    ];
    argv.extend([
        "--size".into(),
        size,
        "--voxel-mm".into(),
        sizes.voxel_mm.to_string(),
    ]);
    argv.extend([
        "--iterations".into(),
        sizes.iterations.to_string(),
        "--bin".into(),
        sizes.recon_bin.to_string(),
    ]);
    argv.extend(threads.iter().cloned());
    stage(ctx, times, "reconstruct (single grasp)", &argv)?;
    let volume = mhd::read_volume(&out)?;
    let Scores {
        rmse,
        psnr_db,
        ssim,
    } = compare(&volume, phantom, mask);
    let loaded = LoadedCalibration::load(&calibration)?;
    let truth = load_truth(&scan.join("truth.json"))?;
    let camera = Camera::new(&loaded.manifest.setup);
    let pose_grid = interior_grid();
    let errors_um = pose_errors_um(&loaded, &truth, &camera, &pose_grid);
    let frames = loaded.manifest.frames.len();
    let row = Row {
        name: "single grasp",
        method: "default (TV, automatic)",
        volume_file: "single_grasp/vol_calibrated.raw".into(),
        poses: "calibrated poses, stem grasp only",
        rmse_per_mm: rmse,
        psnr_db,
        ssim,
        pose_error_median_um: quantile(&errors_um, 0.5),
        pose_error_p95_um: quantile(&errors_um, 0.95),
    };
    let text = format!(
        " For comparison, the stem grasp alone reaches {frames} of the views \
         (`single_grasp/`): the row \"single grasp\" is its calibrated reconstruction."
    );
    Ok((row, text))
}

/// Each frame's pose error (µm, RMS displacement of the interior grid) of a calibration's
/// poses against the truth; frames the truth does not know are left out.
fn pose_errors_um(
    calibration: &LoadedCalibration,
    truth: &crate::io::manifest::Truth,
    camera: &Camera,
    grid: &[nalgebra::Point3<f64>],
) -> Vec<f64> {
    calibration
        .manifest
        .frames
        .iter()
        .filter_map(|f| {
            let t = truth.get(&f.file)?;
            let e = pose_error(camera, grid, &Pose::from_json(&f.pose), &Pose::from_json(t));
            Some(e.rms_displacement_mm * 1000.0)
        })
        .collect()
}

/// σ per axis (mm) of the simulated holder as built (a 3D-printed holder with spheres
/// pressed in by hand).
const HOLDER_ERROR_MM: f64 = 0.06;

/// One calibration scored against the truth.
#[derive(Debug, Clone, serde::Serialize)]
struct CalibrationRow {
    holder: String,
    frames_ok: usize,
    frames: usize,
    raw_median_um: f64,
    raw_p95_um: f64,
    aligned_median_um: f64,
    aligned_p95_um: f64,
}

fn calibration_row(
    label: &str,
    path: &Path,
    truth: &crate::io::manifest::Truth,
    camera: &Camera,
    grid: &[nalgebra::Point3<f64>],
) -> anyhow::Result<CalibrationRow> {
    let cal = LoadedCalibration::load(path)?;
    let (calibrated, true_poses): (Vec<Pose>, Vec<Pose>) = cal
        .manifest
        .frames
        .iter()
        .filter(|f| f.is_ok())
        .filter_map(|f| {
            Some((
                Pose::from_json(&f.pose),
                Pose::from_json(truth.get(&f.file)?),
            ))
        })
        .unzip();
    let (raw, aligned) =
        crate::calib::score::raw_and_aligned_um(camera, grid, &calibrated, &true_poses);
    Ok(CalibrationRow {
        holder: label.to_string(),
        frames_ok: calibrated.len(),
        frames: cal.manifest.frames.len(),
        raw_median_um: quantile(&raw, 0.5),
        raw_p95_um: quantile(&raw, 0.95),
        aligned_median_um: quantile(&aligned, 0.5),
        aligned_p95_um: quantile(&aligned, 0.95),
    })
}

fn calibration_markdown(rows: &[CalibrationRow]) -> String {
    let mut out = String::from(
        "| holder model | frames ok | raw median | raw p95 | aligned median | aligned p95 |\n|---|---|---|---|---|---|\n",
    );
    // No ok frame means no score: a dash, not "NaN".
    let um = |v: f64| {
        if v.is_finite() {
            format!("{v:.1}")
        } else {
            "—".to_string()
        }
    };
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} / {} | {} | {} | {} | {} |",
            r.holder,
            r.frames_ok,
            r.frames,
            um(r.raw_median_um),
            um(r.raw_p95_um),
            um(r.aligned_median_um),
            um(r.aligned_p95_um)
        );
    }
    out
}

/// Keeps the overlay of the first frame only (the report shows one; a folder of hundreds
/// of 720 × 720 PNGs would dwarf the rest of the demo).
fn keep_first_overlay(dir: &Path) -> anyhow::Result<()> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    names.sort();
    for extra in names.iter().skip(1) {
        std::fs::remove_file(extra).with_context(|| format!("removing {}", extra.display()))?;
    }
    Ok(())
}

fn table_markdown(rows: &[Row]) -> String {
    let mut t = String::from(
        "| reconstruction | method | poses | RMSE (1/mm) | PSNR (dB) | SSIM | pose error median (µm) | p95 (µm) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {:.5} | {:.2} | {:.4} | {:.1} | {:.1} |",
            r.name,
            r.method,
            r.poses,
            r.rmse_per_mm,
            r.psnr_db,
            r.ssim,
            r.pose_error_median_um,
            r.pose_error_p95_um
        );
    }
    t
}

fn timing_markdown(times: &[(String, f64)]) -> String {
    let mut t = String::from("| stage | time (s) |\n|---|---|\n");
    for (name, secs) in times {
        let _ = writeln!(t, "| {name} | {secs:.1} |");
    }
    t
}

#[allow(clippy::too_many_arguments)]
fn write_report(
    dir: &Path,
    args: &DemoArgs,
    sizes: &Sizes,
    frames: usize,
    failed: usize,
    table: &str,
    timing: &str,
    any_failed: bool,
    coverage: &str,
) -> anyhow::Result<()> {
    let overlay = std::fs::read_dir(dir.join("overlays"))
        .ok()
        .and_then(|mut d| d.next())
        .and_then(|e| e.ok())
        .map(|e| format!("overlays/{}", e.file_name().to_string_lossy()));
    let mut r = String::new();
    let _ = writeln!(
        r,
        "# robct demo — {:?} trajectory, {:?} size, seed {}\n",
        args.trajectory, args.size, args.seed
    );
    let _ = writeln!(
        r,
        "{frames} projections of the built-in walnut in the calibration holder, robot placement \
         errors σ {} mm and {}° per axis; reconstructions of {}×{}×{} voxels of {} mm from frames \
         binned {}×{}, each by the default (TV with its weight scaled to the measured noise) and, \
         as before this default, by plain CG for {} iterations; scores inside the holder interior \
         (radius 17 mm).{coverage}\n",
        sizes.error_mm,
        sizes.error_deg,
        sizes.volume[0],
        sizes.volume[1],
        sizes.volume[2],
        sizes.voxel_mm,
        sizes.recon_bin,
        sizes.recon_bin,
        sizes.iterations
    );
    let _ = writeln!(r, "## Against the phantom\n\n{table}");
    let _ =
        writeln!(
        r,
        "Pose error: RMS 3-D displacement of a grid filling the holder interior between the poses \
         used and the true poses. {failed} of {frames} frames failed calibration{}.\n",
        if any_failed { " and kept their nominal poses" } else { "" }
    );
    let _ = writeln!(
        r,
        "## Centre slices\n\nColumns (default reconstructions): reference (true poses), uncalibrated \
         (nominal poses), calibrated, phantom. Rows: xy, xz, yz planes through the holder centre (one gray window for all).\n\n\
         ![centre slices](figure_slices.png)\n"
    );
    let _ = writeln!(
        r,
        "## Calibration report\n\nPer frame: RMS reprojection, matched spheres, pose standard deviations \
         and status; failed frames are shaded and listed with their reasons.\n\n\
         ![calibration report](calibration.png)\n"
    );
    if let Some(o) = overlay {
        let _ = writeln!(
            r,
            "## Calibration of one frame\n\nRed crosses: detected spheres; blue: the holder's spheres \
             projected at the nominal pose; green: at the calibrated pose.\n\n![overlay]({o})\n"
        );
    }
    let _ = writeln!(
        r,
        "## The plan\n\n![plan](plan.png)\n\n## Time per stage\n\n{timing}"
    );
    let _ = writeln!(
        r,
        "Files: `trajectory.json` → `plan.json` → `scan/` → `calibration.json` → `vol_*.raw/.mhd`; \
         `poses_true.json` and `poses_nominal.json` are calibration files with the true and nominal \
         poses; `metrics.json` holds the numbers of the table; `phantom.raw` is the voxelised phantom."
    );
    crate::io::atomic_write_bytes(&dir.join("report.md"), r.as_bytes())?;
    Ok(())
}

/// Prints how long the paper-size demo will take, from the benchmark throughputs of this
/// kind of machine scaled to the paper's sizes, before anything starts.
fn print_paper_estimate(sizes: &Sizes) {
    let frames = sizes.projections as f64;
    let pixels = 720.0 * 720.0;
    let updates = frames * pixels * sizes.volume[0] as f64;
    // Figures measured with `robct bench` on 2 cores (README "Performance").
    let (render_s, calib_s, forward_rate, back_rate) = (0.035, 0.03, 1.7e9, 1.3e9);
    let recon_s = sizes.iterations as f64 * (updates / forward_rate + updates / back_rate);
    // Three pose sets, each by the default and by plain CG (about as long).
    let total_s = frames * (render_s + calib_s) + 6.0 * recon_s;
    let volume_gb = sizes.volume.iter().product::<usize>() as f64 * 4.0 / 1e9;
    eprintln!(
        "paper size: {} frames of 720 × 720, {}³ volume of {} mm ({volume_gb:.1} GB per volume).\n\
         Estimated time on 2 cores: scan {:.0} min, calibrate {:.0} min, six reconstructions \
         {:.1} h each — about {:.1} h in all.",
        sizes.projections,
        sizes.volume[0],
        sizes.voxel_mm,
        frames * render_s / 60.0,
        frames * calib_s / 60.0,
        recon_s / 3600.0,
        total_s / 3600.0
    );
}

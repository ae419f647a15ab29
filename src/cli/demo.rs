//! `robct demo`: the whole chain on built-in defaults, file to file, as a user would run it —
//! plan a trajectory in the default lab, scan the built-in walnut with robot placement
//! errors, calibrate, and reconstruct three ways (true poses = what a precision rotation
//! stage gives, nominal poses = the uncalibrated robot, calibrated poses), then score each
//! against the phantom inside the holder and write a report.

use super::Context;
use crate::demo::report::{
    calibration_markdown, coverage_sentence, paper_estimate, table_markdown, timing_markdown,
    write_report, Report,
};
use crate::demo::score::{CalibrationRow, Row, RowLabels, Scorer};
use crate::demo::{write_side_by_side, Column, StagingDir};
use crate::geometry::{PoseJson, Volume};
use crate::io::manifest::{load_truth, CalibFrame, LoadedCalibration, Truth};
use crate::io::{mhd, write_json};
use crate::progress::info;
use crate::robot::planner::Plan;
use crate::scan_import::load_plan;
use anyhow::{bail, Context as _};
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

/// σ per axis (mm) of the simulated holder as built (a 3D-printed holder with spheres
/// pressed in by hand).
const HOLDER_ERROR_MM: f64 = 0.06;

/// One demo run: its folder, sizes and thread flags, and the time each stage took.
struct Demo<'a> {
    ctx: &'a Context,
    args: &'a DemoArgs,
    sizes: Sizes,
    dir: PathBuf,
    threads: Vec<String>,
    times: Vec<(String, f64)>,
}

/// The two calibrations of the scan: with the CAD holder as drawn, and the default.
struct Calibrations {
    cad: PathBuf,
    default: PathBuf,
    loaded: LoadedCalibration,
    failed: usize,
    any_failed: bool,
}

/// A pose set reconstructed: its name, what the poses are, and its calibration file.
type Variant = (&'static str, &'static str, PathBuf);

/// A reconstruction method: the volume name's suffix, its label and its flags.
type Method = (&'static str, &'static str, Vec<String>);

impl Demo<'_> {
    /// Runs one subcommand with the arguments a user would type, timing it.
    fn stage(&mut self, name: &str, argv: &[String]) -> anyhow::Result<ExitCode> {
        let ctx = self.ctx;
        info(ctx.quiet, format!("\n== {name}: robct {}", argv.join(" ")));
        let start = Instant::now();
        let code = super::dispatch(ctx, argv).with_context(|| format!("demo stage {name}"))?;
        self.times
            .push((name.to_string(), start.elapsed().as_secs_f64()));
        Ok(code)
    }

    /// `argv` followed by the demo's `--threads`.
    fn with_threads(&self, mut argv: Vec<String>) -> Vec<String> {
        argv.extend(self.threads.iter().cloned());
        argv
    }

    /// Step 1: the trajectory, as a user would write it: its path and its JSON.
    fn write_trajectory(&self) -> anyhow::Result<(PathBuf, serde_json::Value)> {
        let trajectory = self.dir.join("trajectory.json");
        let count = self.sizes.projections;
        let spec = match self.args.trajectory {
            DemoTrajectory::Circle => {
                serde_json::json!({"kind": "circle", "count": count, "range_deg": 360.0})
            }
            DemoTrajectory::Sphere => serde_json::json!({"kind": "sphere", "count": count}),
        };
        write_json(&trajectory, &spec)?;
        Ok((trajectory, spec))
    }

    /// Step 2: plans it in the default lab.
    fn plan(&mut self, trajectory: &Path) -> anyhow::Result<PathBuf> {
        let plan = self.dir.join("plan.json");
        let mut argv = vec![
            "plan".into(),
            "--trajectory".into(),
            path_arg(trajectory),
            "--out".into(),
            path_arg(&plan),
        ];
        argv.extend(["--preview".into(), path_arg(&self.dir.join("plan.png"))]);
        if self.args.trajectory == DemoTrajectory::Sphere {
            // The full sphere needs several grasps; plan.png is then the coverage figure.
            argv.extend(["--grasps".into(), "auto".into()]);
        }
        self.stage("plan", &argv)?;
        Ok(plan)
    }

    /// Step 3: scans the walnut with robot placement errors.
    fn scan(&mut self, plan: &Path) -> anyhow::Result<PathBuf> {
        let scan = self.dir.join("scan");
        let mut argv = scan_argv(plan, &scan, self.args.seed, &self.sizes);
        argv.extend([
            // A lab's holder as built: its spheres sit ~0.1 mm off the CAD model.
            "--holder-error-mm".into(),
            HOLDER_ERROR_MM.to_string(),
        ]);
        let argv = self.with_threads(argv);
        self.stage("scan", &argv)?;
        Ok(scan)
    }

    /// Step 4: calibrates with the CAD holder as it is, for comparison, then by default (a
    /// failed frame is reported and keeps its nominal pose).
    fn calibrate(&mut self, scan: &Path) -> anyhow::Result<Calibrations> {
        let cad = self.dir.join("calibration_cad_holder.json");
        let argv = self.with_threads(vec![
            "calibrate".into(),
            path_arg(scan),
            "--no-refine-holder".into(),
            "--out".into(),
            path_arg(&cad),
        ]);
        self.stage("calibrate (CAD holder)", &argv)?;
        let default = self.dir.join("calibration.json");
        let overlays = self.dir.join("overlays");
        let mut argv = vec![
            "calibrate".into(),
            path_arg(scan),
            "--out".into(),
            path_arg(&default),
        ];
        argv.extend(["--overlays".into(), path_arg(&overlays)]);
        let argv = self.with_threads(argv);
        let code = self.stage("calibrate", &argv)?;
        let loaded = LoadedCalibration::load(&default)?;
        let failed = loaded.manifest.frames.iter().filter(|f| !f.is_ok()).count();
        keep_first_overlay(&overlays)?;
        Ok(Calibrations {
            cad,
            default,
            loaded,
            failed,
            any_failed: code != ExitCode::SUCCESS,
        })
    }

    /// Step 5: reconstructs every pose set by every method, in that order.
    fn reconstruct(
        &mut self,
        variants: &[Variant],
        methods: &[Method],
    ) -> anyhow::Result<Vec<Volume>> {
        let size = volume_size_arg(&self.sizes);
        let mut volumes = Vec::new();
        for (name, _, poses) in variants {
            for (suffix, _, method_args) in methods {
                let out = self.dir.join(format!("vol_{name}{suffix}.raw"));
                let mut argv = vec![
                    "reconstruct".into(),
                    "--calibration".into(),
                    path_arg(poses),
                    "--out".into(),
                    path_arg(&out),
                    "--size".into(),
                    size.clone(),
                    "--voxel-mm".into(),
                    self.sizes.voxel_mm.to_string(),
                    "--bin".into(),
                    self.sizes.recon_bin.to_string(),
                ];
                argv.extend(method_args.iter().cloned());
                let argv = self.with_threads(argv);
                self.stage(&format!("reconstruct ({name}{suffix})"), &argv)?;
                volumes.push(mhd::read_volume(&out)?);
            }
        }
        Ok(volumes)
    }

    /// The sphere demo's comparison: the same trajectory planned from the one stem grasp
    /// (views the hand occludes dropped), scanned with the same seed, calibrated and
    /// reconstructed; returns its table row and a sentence for the report.
    fn single_grasp_comparison(
        &mut self,
        trajectory: &Path,
        scorer: &Scorer,
    ) -> anyhow::Result<(Row, String)> {
        let single = self.dir.join("single_grasp");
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
        self.stage("plan (single grasp)", &argv)?;
        let scan = single.join("scan");
        let argv = self.with_threads(scan_argv(&plan, &scan, self.args.seed, &self.sizes));
        self.stage("scan (single grasp)", &argv)?;
        let calibration = single.join("calibration.json");
        let argv = self.with_threads(vec![
            "calibrate".into(),
            path_arg(&scan),
            "--out".into(),
            path_arg(&calibration),
        ]);
        self.stage("calibrate (single grasp)", &argv)?;
        let out = single.join("vol_calibrated.raw");
        let argv = self.with_threads(vec![
            "reconstruct".into(),
            "--calibration".into(),
            path_arg(&calibration),
            "--out".into(),
            path_arg(&out),
            "--size".into(),
            volume_size_arg(&self.sizes),
            "--voxel-mm".into(),
            self.sizes.voxel_mm.to_string(),
            "--iterations".into(),
            self.sizes.iterations.to_string(),
            "--bin".into(),
            self.sizes.recon_bin.to_string(),
        ]);
        self.stage("reconstruct (single grasp)", &argv)?;
        let volume = mhd::read_volume(&out)?;
        let loaded = LoadedCalibration::load(&calibration)?;
        let truth = load_truth(&scan.join("truth.json"))?;
        let labels = RowLabels {
            name: "single grasp",
            method: "default (TV, automatic)",
            poses: "calibrated poses, stem grasp only",
        };
        let row = scorer.row(
            labels,
            "single_grasp/vol_calibrated.raw".into(),
            &volume,
            &loaded,
            &truth,
        );
        let frames = loaded.manifest.frames.len();
        let text = format!(
            " For comparison, the stem grasp alone reaches {frames} of the views \
             (`single_grasp/`): the row \"single grasp\" is its calibrated reconstruction."
        );
        Ok((row, text))
    }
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

/// `--size` of the demo's reconstructions.
fn volume_size_arg(sizes: &Sizes) -> String {
    format!(
        "{},{},{}",
        sizes.volume[0], sizes.volume[1], sizes.volume[2]
    )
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
    pick: impl Fn(&CalibFrame) -> anyhow::Result<PoseJson>,
) -> anyhow::Result<()> {
    let mut manifest = calibration.manifest.clone();
    for f in &mut manifest.frames {
        f.pose = pick(f)?;
        f.status = "ok".into();
    }
    write_json(out, &manifest)?;
    Ok(())
}

/// The three pose sets (true, nominal, calibrated), the first two written as calibration
/// files beside the calibration.
fn pose_variants(
    dir: &Path,
    calibrations: &Calibrations,
    truth: &Truth,
) -> anyhow::Result<[Variant; 3]> {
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
        (
            "calibrated",
            "calibrated poses",
            calibrations.default.clone(),
        ),
    ];
    write_pose_variant(&calibrations.loaded, &variants[0].2, |f| {
        truth
            .get(&f.file)
            .copied()
            .with_context(|| format!("truth.json has no pose for {}", f.file))
    })?;
    write_pose_variant(&calibrations.loaded, &variants[1].2, |f| {
        f.nominal
            .with_context(|| format!("calibration.json: {} has no nominal pose", f.file))
    })?;
    Ok(variants)
}

/// Each pose set twice: the default reconstruction (after) and the plain CG the demo ran
/// before the automatic TV default (before), so the report shows what it gained.
fn methods(sizes: &Sizes) -> [Method; 2] {
    [
        ("", "default (TV, automatic)", Vec::new()),
        (
            "_cg",
            "before: plain CG",
            vec![
                "--solver".into(),
                "cg".into(),
                "--iterations".into(),
                sizes.iterations.to_string(),
            ],
        ),
    ]
}

/// Runs `robct demo`.
pub fn run(ctx: &Context, args: DemoArgs) -> anyhow::Result<ExitCode> {
    let sizes = Sizes::new(&args);
    if sizes.projections < 8 {
        bail!("--projections must be at least 8");
    }
    if args.size == DemoSize::Paper {
        eprintln!(
            "{}",
            paper_estimate(
                sizes.projections,
                sizes.volume,
                sizes.voxel_mm,
                sizes.iterations
            )
        );
    }
    let staging = StagingDir::new(&args.out, args.force)?;
    let mut demo = Demo {
        ctx,
        args: &args,
        sizes,
        dir: staging.path().to_path_buf(),
        threads: args
            .threads
            .map(|t| vec!["--threads".to_string(), t.to_string()])
            .unwrap_or_default(),
        times: Vec::new(),
    };
    let total = Instant::now();
    let (trajectory, spec) = demo.write_trajectory()?;
    let plan_path = demo.plan(&trajectory)?;
    let scan = demo.scan(&plan_path)?;
    let calibrations = demo.calibrate(&scan)?;
    let truth = load_truth(&scan.join("truth.json"))?;
    let variants = pose_variants(&demo.dir, &calibrations, &truth)?;
    let methods = methods(&sizes);
    let volumes = demo.reconstruct(&variants, &methods)?;

    // Step 6: score against the phantom inside the holder.
    let scorer = Scorer::new(sizes.volume, sizes.voxel_mm)?;
    mhd::write_volume(&demo.dir.join("phantom.raw"), &scorer.phantom)?;
    let mut rows = score_rows(&scorer, &variants, &methods, &volumes, &truth)?;
    let mut single_grasp = String::new();
    if args.trajectory == DemoTrajectory::Sphere {
        let (row, text) = demo.single_grasp_comparison(&trajectory, &scorer)?;
        rows.push(row);
        single_grasp = text;
    }
    let calibration_rows = [
        (
            "CAD holder as drawn (--no-refine-holder)",
            &calibrations.cad,
        ),
        (
            "holder as built, refined across the scan (default)",
            &calibrations.default,
        ),
    ]
    .iter()
    .map(|(label, path)| scorer.calibration_row(label, path, &truth))
    .collect::<crate::Result<Vec<_>>>()?;
    write_figure(&demo.dir, &variants, &volumes, &scorer.phantom)?;
    demo.times
        .push(("total".into(), total.elapsed().as_secs_f64()));

    let plan = load_plan(&plan_path)?;
    let results = Results {
        spec,
        plan: &plan,
        calibrations: &calibrations,
        rows: &rows,
        calibration_rows: &calibration_rows,
        scorer: &scorer,
        single_grasp: &single_grasp,
    };
    let (table, timing) = write_results(&demo, &results)?;
    let done = staging.finish()?;
    let (frames, failed) = (
        calibrations.loaded.manifest.frames.len(),
        calibrations.failed,
    );
    println!("\n{table}\n{timing}");
    println!(
        "{frames} frames, {failed} failed calibration; report: {}",
        done.join("report.md").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The rows of the reconstructions, in the order they were made (every method of each
/// pose set).
fn score_rows(
    scorer: &Scorer,
    variants: &[Variant],
    methods: &[Method],
    volumes: &[Volume],
    truth: &Truth,
) -> anyhow::Result<Vec<Row>> {
    let runs = variants
        .iter()
        .flat_map(|v| methods.iter().map(move |m| (v, m.0, m.1)));
    runs.zip(volumes)
        .map(|(((name, label, poses), suffix, method), volume)| {
            let used = LoadedCalibration::load(poses)?;
            let labels = RowLabels {
                name,
                method,
                poses: label,
            };
            let file = format!("vol_{name}{suffix}.raw");
            Ok(scorer.row(labels, file, volume, &used, truth))
        })
        .collect()
}

/// The side-by-side figure of the default reconstruction of each pose set and the
/// phantom.
fn write_figure(
    dir: &Path,
    variants: &[Variant],
    volumes: &[Volume],
    phantom: &Volume,
) -> anyhow::Result<()> {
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
            volume: phantom,
        }])
        .collect();
    write_side_by_side(&dir.join("figure_slices.png"), &columns, 3)?;
    Ok(())
}

/// What the demo found, for metrics.json and report.md.
struct Results<'a> {
    spec: serde_json::Value,
    plan: &'a Plan,
    calibrations: &'a Calibrations,
    rows: &'a [Row],
    calibration_rows: &'a [CalibrationRow],
    scorer: &'a Scorer,
    single_grasp: &'a str,
}

/// Writes metrics.json and report.md; returns the tables and the timing as printed.
fn write_results(demo: &Demo, results: &Results) -> anyhow::Result<(String, String)> {
    let (args, sizes) = (demo.args, &demo.sizes);
    let frames = results.calibrations.loaded.manifest.frames.len();
    let failed = results.calibrations.failed;
    let requested = results.plan.summary.trajectory_waypoints;
    write_json(
        &demo.dir.join("metrics.json"),
        &serde_json::json!({
            "trajectory": results.spec, "seed": args.seed, "requested_waypoints": requested, "frames": frames, "failed_frames": failed,
            "volume_size": sizes.volume, "voxel_mm": sizes.voxel_mm, "iterations": sizes.iterations,
            "reconstruction_bin": sizes.recon_bin, "error_mm": sizes.error_mm, "error_deg": sizes.error_deg,
            "mask": {"radius_mm": results.scorer.mask_radius_mm, "height_mm": results.scorer.mask_height_mm},
            "rows": results.rows, "holder_error_mm": HOLDER_ERROR_MM, "calibration": results.calibration_rows,
        }),
    )?;
    let table = format!(
        "{}\n\nCalibration (holder spheres simulated N(0, {HOLDER_ERROR_MM} mm) per axis off the CAD model; \
         pose errors over the holder interior, µm; aligned: one common rigid correction removed):\n\n{}",
        table_markdown(results.rows),
        calibration_markdown(results.calibration_rows)
    );
    let timing = timing_markdown(&demo.times);
    let mut coverage = coverage_sentence(results.plan, requested, frames);
    coverage.push_str(results.single_grasp);
    let (trajectory, size) = (format!("{:?}", args.trajectory), format!("{:?}", args.size));
    let report = Report {
        trajectory: &trajectory,
        size: &size,
        seed: args.seed,
        frames,
        failed,
        error_mm: sizes.error_mm,
        error_deg: sizes.error_deg,
        volume: sizes.volume,
        voxel_mm: sizes.voxel_mm,
        recon_bin: sizes.recon_bin,
        iterations: sizes.iterations,
        table: &table,
        timing: &timing,
        any_failed: results.calibrations.any_failed,
        coverage: &coverage,
    };
    write_report(&demo.dir, &report)?;
    Ok((table, timing))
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

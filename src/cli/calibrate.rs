//! `robct calibrate scan/ [--out calibration.json] [--overlays dir/] [--threads T]
//! [--cost spheres|helix] [--median] [--export rtk|rtk-fdk geometry.xml] [--export astra vectors.txt]
//! [--refine sdd[,principal]]`:
//! detects the holder's spheres in every frame, fits each frame's pose, writes
//! calibration.json (docs/formats.md), its report figure (calibration.png beside it), optional
//! overlays and exports. Exits non-zero when any
//! frame failed, after writing everything.

use super::Context;
use crate::calib::{
    self, export, Camera, Cost, FrameOptions, HolderModel, RefineOptions, ScanFrameFit,
};
use crate::geometry::Pose;
use crate::io::frames::FrameReader;
use crate::io::manifest::{relative_path, CalibFrame, CalibrationManifest, HolderRef, LoadedScan};
use crate::progress;
use crate::robot::model::{JointVector, RobotModel};
use anyhow::{bail, Context as _};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `robct calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// The scan directory (or its scan.json).
    pub scan: PathBuf,
    /// Output calibration file.
    #[arg(long, default_value = "calibration.json")]
    pub out: PathBuf,
    /// Write one overlay PNG per frame into this folder (detections red, nominal blue,
    /// calibrated green).
    #[arg(long)]
    pub overlays: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Pose-fit cost: the individual spheres (default) or the paper's helix curve.
    #[arg(long, value_enum, default_value_t = CostArg::Spheres)]
    pub cost: CostArg,
    /// Apply the paper's 5 × 5 median filter before detection.
    #[arg(long)]
    pub median: bool,
    /// Export the calibrated geometry: `--export rtk geometry.xml` or
    /// `--export astra vectors.txt` (repeatable). `rtk-fdk` writes RTK's world as
    /// (u, w, −v) of the holder frame, so a circle about the holder axis turns about RTK's
    /// y as RTK's FDK expects (docs/formats.md, "Exports").
    #[arg(long, num_args = 2, value_names = ["KIND", "PATH"], action = clap::ArgAction::Append)]
    pub export: Vec<String>,
    /// After the per-frame fits, refine detector parameters jointly over all ok frames
    /// (with every pose), e.g. `--refine sdd` or `--refine sdd,principal`. A refined value
    /// replaces the setup's only when it differs by more than 3 standard deviations.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub refine: Vec<RefineArg>,
    /// The holder to calibrate with, instead of the one scan.json names (e.g. a
    /// holder_as_built.json an earlier calibration wrote).
    #[arg(long, value_name = "holder.json")]
    pub holder: Option<PathBuf>,
    /// Keep the holder model as it is: no refinement of the sphere positions across the
    /// frames (by default they are refined when the scan has enough well-spread views).
    #[arg(long)]
    pub no_refine_holder: bool,
    /// Where to write the refined holder (default: holder_as_built.json beside --out).
    #[arg(long, value_name = "holder.json")]
    pub holder_out: Option<PathBuf>,
}

/// `--refine`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RefineArg {
    /// The source–detector distance.
    Sdd,
    /// The principal point (nearly equivalent to turning the setup about the source, so
    /// only loosely determined; reported with its standard deviation).
    Principal,
}

/// `--cost`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CostArg {
    /// 50 individual spheres, gated nearest-neighbour matches, robust loss.
    Spheres,
    /// The paper's eq. 10: distance to the projected helix curve.
    Helix,
}

/// What the per-frame pass produced for one frame.
pub(super) enum FrameResult {
    /// The frame could not be read (the reason).
    Unreadable(String),
    /// Detections and the pose fit.
    Fitted(Box<(calib::Detections, calib::FrameFit)>),
}

/// What `--refine` hands on: the setup to write, the frames' final fits and the
/// `detector_refinement` record for calibration.json.
struct Refined {
    setup: crate::geometry::Setup,
    results: Vec<FrameResult>,
    record: (String, serde_json::Value),
}

/// Nominal poses of all frames: the given pose, or the robot's forward kinematics of the
/// joint reading (`base_pose * FK_flange(q) * holder_in_flange`).
fn nominal_poses(ctx: &Context, scan: &LoadedScan) -> anyhow::Result<Vec<Pose>> {
    let setup = &scan.manifest.setup;
    let needs_robot = scan.manifest.frames.iter().any(|f| f.joints_rad.is_some());
    let robot = match (&setup.robot, needs_robot) {
        (Some(r), true) => {
            if r.urdf.is_some() {
                None
            } else {
                Some((RobotModel::for_setup(r)?, Pose::from_json(&r.base_pose)))
            }
        }
        _ => None,
    };
    let fk = |i: usize, q: &[f64]| -> anyhow::Result<Option<Pose>> {
        let Some((model, base)) = &robot else {
            return Ok(None);
        };
        if q.len() != 7 {
            bail!(
                "{}: frames[{i}]: joints_rad has {} values, the Panda has 7",
                scan.path.display(),
                q.len()
            );
        }
        let q = JointVector::from_column_slice(q);
        Ok(Some(base.compose(&model.holder_pose(&q))))
    };
    let mut poses = Vec::with_capacity(scan.manifest.frames.len());
    for (i, f) in scan.manifest.frames.iter().enumerate() {
        let from_joints = match &f.joints_rad {
            Some(q) => fk(i, q)?,
            None => None,
        };
        match (f.pose.as_ref().map(Pose::from_json), from_joints) {
            (Some(p), Some(k)) => {
                let (angle, dist) = p.distance_to(&k);
                if dist > 1.0 || angle > 0.1f64.to_radians() {
                    progress::info(
                        ctx.quiet,
                        format!(
                            "warning: {}: frames[{i}] ({}): pose and joints_rad disagree by {dist:.2} mm / {:.2}°; using pose",
                            scan.path.display(),
                            f.file,
                            angle.to_degrees()
                        ),
                    );
                }
                poses.push(p);
            }
            (Some(p), None) => poses.push(p),
            (None, Some(k)) => poses.push(k),
            (None, None) => bail!(
                "{}: frames[{i}] ({}) has only joints_rad, and the setup has no built-in robot to turn them into a pose",
                scan.path.display(),
                f.file
            ),
        }
    }
    Ok(poses)
}

/// Runs `robct calibrate`.
pub fn run(ctx: &Context, args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let (pool, _) = super::thread_pool(args.threads)?;
    if !args.export.len().is_multiple_of(2) {
        bail!("--export takes a kind and a path, e.g. --export rtk geometry.xml");
    }
    for pair in args.export.chunks(2) {
        if !["rtk", "rtk-fdk", "astra"].contains(&pair[0].as_str()) {
            bail!(
                "--export {}: unknown kind (expected rtk, rtk-fdk or astra)",
                pair[0]
            );
        }
    }
    pool.install(|| calibrate(ctx, &args))
}

fn calibrate(ctx: &Context, args: &CalibrateArgs) -> anyhow::Result<ExitCode> {
    let scan = LoadedScan::load(&args.scan)?;
    let holder_desc = match &args.holder {
        Some(path) => crate::holder::Holder::load(path)?,
        None => scan.holder()?,
    };
    let input_holder = match (&args.holder, scan.manifest.holder.relocated(&scan.dir)) {
        (Some(p), _) => Some(p.clone()),
        (None, HolderRef::Path(p)) => Some(PathBuf::from(p)),
        (None, HolderRef::Inline(_)) => None,
    };
    let mut holder = HolderModel::new(&holder_desc);
    let setup = scan.manifest.setup.clone();
    let camera = Camera::new(&setup);
    check_outputs(args, &scan)?;
    let nominals = nominal_poses(ctx, &scan)?;
    let reader = FrameReader::new(&scan)?;
    let mut options = FrameOptions {
        median: args.median,
        ..FrameOptions::default()
    };
    options.fit.cost = match args.cost {
        CostArg::Spheres => Cost::Spheres,
        CostArg::Helix => Cost::Helix,
    };
    if let Some(dir) = &args.overlays {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    if !args.refine.is_empty() && options.fit.cost != Cost::Spheres {
        bail!("--refine needs the sphere cost (it uses the per-frame sphere matches)");
    }
    let n = scan.manifest.frames.len();
    // Overlays show the final fits: drawn while the frame is in memory in the last pass
    // over the frames, or after a detector refinement (then the frames are read again).
    let refine_holder = !args.no_refine_holder && options.fit.cost == Cost::Spheres;
    let mut overlays_drawn = !refine_holder && args.refine.is_empty();
    let pass = Pass {
        scan: &scan,
        reader: &reader,
        camera: &camera,
        nominals: &nominals,
        options: &options,
    };
    let first_overlays = args.overlays.as_deref().filter(|_| overlays_drawn);
    let results = pass.run(ctx, &holder, first_overlays, FIRST_PASS)?;
    let out_dir = match args.out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut results = results;
    let ok_before = count_ok(&results);
    let mut holder_used = None;
    let mut joint_detector = None;
    let mut extra = serde_json::Map::new();
    if refine_holder {
        let out = args
            .holder_out
            .clone()
            .unwrap_or_else(|| out_dir.join("holder_as_built.json"));
        let (stage, record) = super::calibrate_holder::refine_holder_stage(
            ctx,
            &camera,
            &args.refine,
            &scan,
            &holder_desc,
            input_holder.as_deref(),
            &holder,
            &nominals,
            &results,
            &options.fit,
            &out,
        )?;
        extra.insert("holder_refinement".to_string(), record);
        if let Some(stage) = stage {
            holder = stage.model;
            holder_used = Some(stage.path);
            overlays_drawn = args.refine.is_empty();
            let overlays = args.overlays.as_deref().filter(|_| overlays_drawn);
            results = match stage.detector {
                // Holder and detector were refined together: the frames are calibrated
                // with both, and the detector stage below has nothing left to do.
                Some((refined_setup, record)) => {
                    let refined_camera = Camera::new(&refined_setup);
                    let joint_pass = Pass {
                        camera: &refined_camera,
                        ..pass
                    };
                    let results = joint_pass.run(
                        ctx,
                        &holder,
                        overlays,
                        "calibrate with the holder as built",
                    )?;
                    joint_detector = Some((refined_setup, record));
                    results
                }
                None => pass.run(ctx, &holder, overlays, "calibrate with the holder as built")?,
            };
            progress::info(
                ctx.quiet,
                format!(
                    "frames ok: {ok_before} with the CAD holder, {} with the holder as built",
                    count_ok(&results)
                ),
            );
        }
    }

    let (setup, results, refinement) = if args.refine.is_empty() {
        (setup, results, None)
    } else if let Some((refined_setup, record)) = joint_detector {
        (
            refined_setup,
            results,
            Some(("detector_refinement".to_string(), record)),
        )
    } else {
        let r = refine(
            ctx,
            &setup,
            &holder,
            &nominals,
            results,
            &options,
            &args.refine,
        )?;
        (r.setup, r.results, Some(r.record))
    };
    let camera = Camera::new(&setup);

    let mut frames = Vec::with_capacity(n);
    let mut failed = Vec::new();
    for (i, result) in results.iter().enumerate() {
        let tagged = &scan.manifest.frames[i];
        let mut frame = calib_frame(&tagged.file, &nominals[i], result)?;
        if let (Some(grasp), Some(pass)) = (&tagged.grasp, tagged.pass) {
            frame.extra.insert("grasp".into(), grasp.as_str().into());
            frame.extra.insert("pass".into(), pass.into());
        }
        if frame.status != "ok" {
            failed.push(format!("{}: {}", frame.file, frame.status));
        }
        frames.push(frame);
    }
    if let (Some(dir), false) = (&args.overlays, overlays_drawn) {
        (0..n).into_par_iter().try_for_each(|i| {
            let FrameResult::Fitted(fitted) = &results[i] else {
                return Ok(());
            };
            let line_integrals = reader.read_frame(&scan, i)?.image;
            let view = OverlayFrame {
                line_integrals: &line_integrals,
                nominal: &nominals[i],
                detections: &fitted.0,
                fit: &fitted.1,
            };
            write_overlay(
                dir,
                &scan.manifest.frames[i].file,
                i,
                &camera,
                &holder,
                &view,
            )
        })?;
    }
    let holder_ref = match (&holder_used, &args.holder) {
        (Some(p), _) | (None, Some(p)) => HolderRef::Path(relative_path(p, &out_dir)),
        (None, None) => match scan.manifest.holder.relocated(&scan.dir) {
            HolderRef::Path(p) => HolderRef::Path(relative_path(Path::new(&p), &out_dir)),
            inline => inline,
        },
    };
    extra.extend(refinement);
    let manifest = CalibrationManifest {
        setup: setup.clone(),
        holder: holder_ref,
        scan: relative_path(&scan.path, &out_dir),
        frames,
        extra,
    };
    // Everything is computed before anything is written, and calibration.json, the file
    // the exports and the report figure describe, is renamed into place last: a run
    // interrupted while writing never leaves a new calibration.json beside old exports.
    let report = calib::report::report_path(&args.out);
    let name = args.out.file_name().map_or_else(
        || args.out.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let title = format!("{name} (scan {})", manifest.scan);
    let figure = calib::report::calibration_report(&manifest, &options.fit, &title);
    let poses: Vec<Pose> = manifest
        .frames
        .iter()
        .map(|f| Pose::from_json(&f.pose))
        .collect();
    let exports: Vec<(&Path, String)> = args
        .export
        .chunks(2)
        .map(|pair| {
            let text = match pair[0].as_str() {
                "rtk" => export::rtk_xml(&setup, &poses),
                "rtk-fdk" => export::rtk_xml_in(&setup, &poses, export::RtkFrame::AxisY),
                _ => export::astra_text(&setup, &poses),
            };
            (Path::new(&pair[1]), text)
        })
        .collect();
    crate::io::png::write_rgb_png(&report, &figure)?;
    for (path, text) in &exports {
        crate::io::atomic_write_bytes(path, text.as_bytes())?;
    }
    crate::io::write_json(&args.out, &manifest)?;
    progress::info(
        ctx.quiet,
        format!(
            "{n} frames: {} ok, {} failed; wrote {} and its report figure {}",
            n - failed.len(),
            failed.len(),
            args.out.display(),
            report.display()
        ),
    );
    for f in &failed {
        eprintln!("  {f}");
    }
    for pass in calib::report::pass_summaries(&manifest.frames) {
        progress::info(ctx.quiet, pass.line());
    }
    super::calibrate_holder::print_truth_score(
        ctx,
        &scan,
        &camera,
        &manifest.frames,
        &holder.spheres_mm,
        &holder_desc,
    );
    Ok(if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

/// The label of the first pass over the frames (which also reports clamped pixels).
const FIRST_PASS: &str = "calibrate";

/// One pass of detection and pose fitting over every frame of a scan.
struct Pass<'a> {
    scan: &'a LoadedScan,
    reader: &'a FrameReader,
    camera: &'a Camera,
    nominals: &'a [Pose],
    options: &'a FrameOptions,
}

impl Pass<'_> {
    /// Calibrates every frame with `holder`, drawing overlays into `overlays` if given.
    fn run(
        &self,
        ctx: &Context,
        holder: &HolderModel,
        overlays: Option<&Path>,
        label: &str,
    ) -> anyhow::Result<Vec<FrameResult>> {
        let n = self.scan.manifest.frames.len();
        let bar = progress::bar(n as u64, label, ctx.quiet);
        let clamped = crate::io::frames::ClampedTally::default();
        let results = (0..n)
            .into_par_iter()
            .map(|i| {
                let out = match self.reader.read_frame_counted(self.scan, i, &clamped) {
                    Ok(li) => {
                        let nominal = &self.nominals[i];
                        let (detections, fit) = calib::calibrate_frame(
                            &li.image,
                            self.camera,
                            holder,
                            nominal,
                            self.options,
                        );
                        if let Some(dir) = overlays {
                            let file = &self.scan.manifest.frames[i].file;
                            let view = OverlayFrame {
                                line_integrals: &li.image,
                                nominal,
                                detections: &detections,
                                fit: &fit,
                            };
                            write_overlay(dir, file, i, self.camera, holder, &view)?;
                        }
                        FrameResult::Fitted(Box::new((detections, fit)))
                    }
                    Err(e) => FrameResult::Unreadable(format!("cannot read the frame ({e})")),
                };
                bar.inc(1);
                Ok(out)
            })
            .collect::<anyhow::Result<_>>()?;
        bar.finish_and_clear();
        if let (Some(warning), true) = (clamped.warning(), label == FIRST_PASS) {
            eprintln!("{warning}");
        }
        Ok(results)
    }
}

fn count_ok(results: &[FrameResult]) -> usize {
    results
        .iter()
        .filter(|r| matches!(r, FrameResult::Fitted(f) if f.1.status.is_ok()))
        .count()
}

/// Refuses, before any work, outputs that are folders, lie in missing folders, or are one
/// of the scan's files (`--out scan/scan.json` would replace the manifest).
fn check_outputs(args: &CalibrateArgs, scan: &LoadedScan) -> anyhow::Result<()> {
    let report = calib::report::report_path(&args.out);
    let mut outputs = vec![
        (args.out.as_path(), "--out"),
        (report.as_path(), "--out (report figure)"),
    ];
    outputs.extend(args.holder_out.as_deref().map(|p| (p, "--holder-out")));
    outputs.extend(
        args.export
            .chunks(2)
            .map(|pair| (Path::new(&pair[1]), "--export")),
    );
    let inputs = scan.input_files();
    if let Some(dir) = &args.overlays {
        // Overlay PNGs are named after the frames; they must not land on an input either.
        let pngs: Vec<PathBuf> = scan
            .manifest
            .frames
            .iter()
            .filter_map(|f| {
                Path::new(&f.file)
                    .with_extension("png")
                    .file_name()
                    .map(|n| dir.join(n))
            })
            .collect();
        let pngs: Vec<(&Path, &str)> = pngs.iter().map(|p| (p.as_path(), "--overlays")).collect();
        crate::io::outputs::check_not_inputs(&pngs, &inputs)?;
    }
    crate::io::outputs::check_file_outputs(&outputs, &inputs)?;
    Ok(())
}

/// The joint refinement (`--refine`).
fn refine(
    ctx: &Context,
    setup: &crate::geometry::Setup,
    holder: &HolderModel,
    nominals: &[Pose],
    results: Vec<FrameResult>,
    options: &FrameOptions,
    what: &[RefineArg],
) -> anyhow::Result<Refined> {
    let refine_options = RefineOptions {
        principal: what.contains(&RefineArg::Principal),
        sdd: what.contains(&RefineArg::Sdd),
        ..RefineOptions::default()
    };
    let fitted: Vec<usize> = (0..results.len())
        .filter(|&i| matches!(results[i], FrameResult::Fitted(..)))
        .collect();
    let input: Vec<ScanFrameFit> = fitted
        .iter()
        .map(|&i| match &results[i] {
            FrameResult::Fitted(fitted) => ScanFrameFit {
                nominal: &nominals[i],
                detections: &fitted.0.spheres,
                fit: &fitted.1,
            },
            FrameResult::Unreadable(_) => unreachable!("only fitted frames are listed"),
        })
        .collect();
    let (r, fits) = calib::refine_scan(setup, holder, &input, &options.fit, &refine_options)
        .map_err(|e| anyhow::anyhow!("--refine: {e}"))?;
    let before = setup.detector.principal_px;
    let after = r.setup.detector.principal_px;
    let mut lines = Vec::new();
    if let Some(std) = r.sdd_std_mm {
        lines.push(format!(
            "sdd {:.3} mm -> {:.3} ± {:.3} mm",
            setup.sdd_mm, r.setup.sdd_mm, std
        ));
    }
    if let Some(std) = r.principal_std_px {
        lines.push(format!(
            "principal point ({:.2}, {:.2}) -> ({:.2} ± {:.2}, {:.2} ± {:.2}) px",
            before[0], before[1], after[0], std[0], after[1], std[1]
        ));
    }
    progress::info(
        ctx.quiet,
        format!(
            "joint refinement over {} frames ({} spheres): {}; change {:.1} σ: {}; RMS {:.4} -> {:.4} px",
            input.iter().filter(|f| f.fit.status.is_ok()).count(),
            r.observations,
            lines.join(", "),
            r.change_sigma,
            if r.applied {
                "applied, frames refitted"
            } else {
                "not significant, setup kept"
            },
            r.rms_before_px,
            r.rms_after_px
        ),
    );
    let record = serde_json::json!({
        "refined": what.iter().map(|w| match w {
            RefineArg::Sdd => "sdd",
            RefineArg::Principal => "principal",
        }).collect::<Vec<_>>(),
        "applied": r.applied,
        "change_sigma": r.change_sigma,
        "setup_sdd_mm": setup.sdd_mm,
        "sdd_mm": r.setup.sdd_mm,
        "sdd_std_mm": r.sdd_std_mm,
        "setup_principal_px": before,
        "principal_px": after,
        "principal_std_px": r.principal_std_px,
        "rms_before_px": r.rms_before_px,
        "rms_after_px": r.rms_after_px,
        "observations": r.observations,
        "iterations": r.iterations,
    });
    let setup_out = if r.applied {
        r.setup.clone()
    } else {
        setup.clone()
    };
    let mut fits = fits.into_iter();
    let results = results
        .into_iter()
        .map(|res| match res {
            FrameResult::Fitted(fitted) => {
                let fit = fits.next().expect("one fit per fitted frame");
                FrameResult::Fitted(Box::new((fitted.0, fit)))
            }
            unreadable => unreadable,
        })
        .collect();
    Ok(Refined {
        setup: setup_out,
        results,
        record: ("detector_refinement".to_string(), record),
    })
}

/// The calibration.json record of one frame.
fn calib_frame(file: &str, nominal: &Pose, result: &FrameResult) -> anyhow::Result<CalibFrame> {
    let fit = match result {
        FrameResult::Unreadable(reason) => {
            return Ok(CalibFrame {
                file: file.to_string(),
                status: format!("failed: {reason}"),
                pose: nominal.to_json(),
                nominal: Some(nominal.to_json()),
                circles_detected: None,
                spheres_matched: None,
                rms_reprojection_px: None,
                extra: serde_json::Map::new(),
            })
        }
        FrameResult::Fitted(fitted) => &fitted.1,
    };
    let mut extra = serde_json::Map::new();
    if let Some(std) = &fit.pose_std {
        extra.insert(
            "pose_std".to_string(),
            serde_json::json!({
                "rotation_deg": std.rotation_rad.map(f64::to_degrees),
                "t_mm": std.translation_mm,
            }),
        );
    }
    extra.insert(
        "fitted".to_string(),
        serde_json::to_value(fit.fitted.to_json())?,
    );
    Ok(CalibFrame {
        file: file.to_string(),
        status: fit.status.as_string(),
        pose: fit.pose.to_json(),
        nominal: Some(nominal.to_json()),
        circles_detected: Some(fit.circles_detected),
        spheres_matched: Some(fit.spheres_matched),
        rms_reprojection_px: fit
            .rms_reprojection_px
            .is_finite()
            .then_some(fit.rms_reprojection_px),
        extra,
    })
}

/// What an overlay shows of one frame.
struct OverlayFrame<'a> {
    line_integrals: &'a crate::io::Image,
    nominal: &'a Pose,
    detections: &'a calib::Detections,
    fit: &'a calib::FrameFit,
}

/// One overlay PNG like the paper's figure 3, named after the frame's file.
fn write_overlay(
    dir: &Path,
    file: &str,
    index: usize,
    camera: &Camera,
    holder: &HolderModel,
    frame: &OverlayFrame,
) -> anyhow::Result<()> {
    let radius_px =
        holder.sphere_radius_mm * camera.px_per_mm_at(frame.nominal.translation_mm().z.max(1.0));
    let calibrated = frame.fit.status.is_ok().then_some(&frame.fit.pose);
    let fit = frame.fit;
    let status = match calibrated {
        Some(_) => format!(
            "ok · {} of {} detections matched · RMS {:.3} px",
            fit.spheres_matched, fit.circles_detected, fit.rms_reprojection_px
        ),
        None => fit.status.as_string(),
    };
    let caption = calib::overlay::Caption {
        frame: &format!("frame {index} · {file}"),
        status: &status,
        ok: calibrated.is_some(),
    };
    let img = calib::overlay::overlay(
        frame.line_integrals,
        camera,
        &holder.spheres_mm,
        &frame.detections.spheres,
        frame.nominal,
        calibrated,
        radius_px,
        &caption,
    );
    let stem = Path::new(file).file_stem().map_or_else(
        || format!("frame_{index:04}"),
        |s| s.to_string_lossy().to_string(),
    );
    crate::io::png::write_rgb_png(&dir.join(format!("{stem}.png")), &img)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::scenes::{nominal_poses, render_frame, SceneSpec};
    use crate::geometry::Setup;
    use crate::io::manifest::{LoadedCalibration, ScanFrame, ScanManifest};
    use crate::io::tiff::write_tiff_f32;
    use crate::io::Image;

    fn args(scan: &Path, out: &Path) -> CalibrateArgs {
        CalibrateArgs {
            scan: scan.to_path_buf(),
            out: out.to_path_buf(),
            overlays: None,
            threads: Some(1),
            cost: CostArg::Spheres,
            median: false,
            export: Vec::new(),
            refine: Vec::new(),
            holder: None,
            no_refine_holder: false,
            holder_out: None,
        }
    }

    fn manifest(holder: HolderRef, frames: Vec<ScanFrame>) -> ScanManifest {
        ScanManifest {
            setup: Setup::paper(),
            holder,
            values: "line_integral".to_string(),
            flat: None,
            dark: None,
            frames,
        }
    }

    #[test]
    fn missing_scan_json_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let ctx = Context { quiet: true };
        let err = run(&ctx, args(dir.path(), &dir.path().join("c.json"))).unwrap_err();
        assert!(format!("{err:#}").contains("scan.json"), "{err:#}");
    }

    #[test]
    fn holder_without_spheres_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let holder = r#"{"sphere_diameter_mm": 0.678,
            "cylinder": {"inner_diameter_mm": 35, "outer_diameter_mm": 40, "height_mm": 56},
            "attenuation_per_mm": {"aluminium": 0.9, "PLA": 0.09}, "spheres_mm": []}"#;
        std::fs::write(dir.path().join("holder.json"), holder).unwrap();
        let frames = vec![ScanFrame {
            file: "f.tif".into(),
            pose: Some(crate::recon::circular_pose(0.0, 400.0).to_json()),
            joints_rad: None,
            grasp: None,
            pass: None,
        }];
        let m = manifest(HolderRef::Path("holder.json".into()), frames);
        crate::io::write_json(&dir.path().join("scan.json"), &m).unwrap();
        let ctx = Context { quiet: true };
        let err = run(&ctx, args(dir.path(), &dir.path().join("c.json"))).unwrap_err();
        assert!(format!("{err:#}").contains("spheres_mm"), "{err:#}");
    }

    /// One good frame, one missing, one of the wrong size, one with no spheres in view:
    /// every frame is in calibration.json, the bad ones failed with their reason, the
    /// exit status says so, and the overlays and exports are written.
    #[test]
    fn bad_frames_fail_with_reasons_and_nothing_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let spec = SceneSpec::default_circular(1);
        let setup = Setup::paper();
        let good = render_frame(&spec, &setup, &nominal_poses(&spec)[0], 0);
        write_tiff_f32(&dir.path().join("good.tif"), &good.line_integrals).unwrap();
        write_tiff_f32(&dir.path().join("small.tif"), &Image::zeros(100, 100)).unwrap();
        write_tiff_f32(&dir.path().join("empty.tif"), &Image::zeros(720, 720)).unwrap();
        let frame = |file: &str| ScanFrame {
            file: file.into(),
            pose: Some(good.nominal.to_json()),
            joints_rad: None,
            grasp: None,
            pass: None,
        };
        let frames = ["good.tif", "missing.tif", "small.tif", "empty.tif"]
            .map(frame)
            .to_vec();
        let holder = HolderRef::Inline(Box::new(crate::holder::Holder::builtin()));
        crate::io::write_json(&dir.path().join("scan.json"), &manifest(holder, frames)).unwrap();
        let out = dir.path().join("out").join("calibration.json");
        std::fs::create_dir_all(out.parent().unwrap()).unwrap();
        let mut a = args(dir.path(), &out);
        a.overlays = Some(dir.path().join("overlays"));
        let xml = dir.path().join("geometry.xml");
        let vec = dir.path().join("vectors.txt");
        let fdk = dir.path().join("geometry_fdk.xml");
        a.export = vec![
            "rtk".into(),
            xml.display().to_string(),
            "rtk-fdk".into(),
            fdk.display().to_string(),
            "astra".into(),
            vec.display().to_string(),
        ];
        let code = run(&Context { quiet: true }, a).unwrap();
        assert_eq!(code, crate::cli::frames_failed());
        let cal = LoadedCalibration::load(&out).unwrap();
        let status: Vec<&str> = cal
            .manifest
            .frames
            .iter()
            .map(|f| f.status.as_str())
            .collect();
        assert_eq!(status[0], "ok", "{status:?}");
        assert!(status[1].starts_with("failed: cannot read"), "{status:?}");
        assert!(
            status[2].starts_with("failed") && status[2].contains("100"),
            "{status:?}"
        );
        assert!(status[3].starts_with("failed: too few"), "{status:?}");
        // Failed frames keep their nominal pose; the scan path resolves from out/.
        assert_eq!(cal.manifest.frames[1].pose, good.nominal.to_json());
        assert!(cal.scan_path().exists());
        let (angle, dist) = Pose::from_json(&cal.manifest.frames[0].pose).distance_to(&good.truth);
        assert!(dist < 0.05 && angle < 1e-3, "{dist} mm");
        assert!(dir.path().join("overlays").join("good.png").exists());
        // The report figure sits beside calibration.json.
        let report = image::open(out.with_extension("png")).unwrap();
        assert!(report.width() >= 1000 && report.height() >= 700);
        assert_eq!(std::fs::read_to_string(&vec).unwrap().lines().count(), 4);
        let fdk_xml = std::fs::read_to_string(&fdk).unwrap();
        assert!(fdk_xml.contains("(u, w, -v)") && fdk_xml.matches("<Projection>").count() == 4);
        assert_eq!(
            std::fs::read_to_string(&xml)
                .unwrap()
                .matches("<Projection>")
                .count(),
            4
        );
    }
}

//! `robct calibrate scan/ [--out calibration.json] [--overlays dir/] [--threads T]
//! [--cost spheres|helix] [--median] [--export rtk|rtk-fdk geometry.xml] [--export astra vectors.txt]
//! [--refine sdd[,principal]]`:
//! detects the holder's spheres in every frame, fits each frame's pose, writes
//! calibration.json (docs/formats.md), its report figure (calibration.png beside it), optional
//! overlays and exports. Exits non-zero when any
//! frame failed, after writing everything.

use super::Context;
use crate::calib::scan::{DetectorChoice, ScanOptions};
use crate::calib::{self, export, Camera, Cost, FrameOptions, FrameResult, HolderModel};
use crate::geometry::Pose;
use crate::io::frames::FrameReader;
use crate::io::manifest::{relative_path, CalibFrame, CalibrationManifest, HolderRef, LoadedScan};
use crate::progress;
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

/// The KIND of `--export KIND PATH`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportKind {
    /// RTK's ThreeDCircularProjectionGeometry XML.
    Rtk,
    /// The same in RTK's world (u, w, −v), for RTK's FDK.
    RtkFdk,
    /// ASTRA `cone_vec` rows.
    Astra,
}

/// The (kind, path) pairs of `--export`, each kind parsed as [`ExportKind`]; a bad kind is
/// refused naming the flag and the kinds accepted.
fn export_pairs(export: &[String]) -> anyhow::Result<Vec<(ExportKind, &Path)>> {
    use clap::ValueEnum as _;
    if !export.len().is_multiple_of(2) {
        bail!("--export takes a kind and a path, e.g. --export rtk geometry.xml");
    }
    export
        .chunks(2)
        .map(|pair| match ExportKind::from_str(&pair[0], false) {
            Ok(kind) => Ok((kind, Path::new(&pair[1]))),
            Err(_) => {
                let names: Vec<String> = ExportKind::value_variants()
                    .iter()
                    .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
                    .collect();
                let (last, rest) = names.split_last().expect("three kinds");
                bail!(
                    "--export {}: unknown kind (expected {} or {last})",
                    pair[0],
                    rest.join(", ")
                )
            }
        })
        .collect()
}

/// Runs `robct calibrate`.
pub fn run(ctx: &Context, args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let (pool, _) = super::thread_pool(args.threads)?;
    export_pairs(&args.export)?;
    pool.install(|| calibrate(ctx, &args))
}

/// The per-frame and scan-level options the flags ask for.
fn scan_options(ctx: &Context, args: &CalibrateArgs) -> ScanOptions {
    let mut frame = FrameOptions {
        median: args.median,
        ..FrameOptions::default()
    };
    frame.fit.cost = match args.cost {
        CostArg::Spheres => Cost::Spheres,
        CostArg::Helix => Cost::Helix,
    };
    ScanOptions {
        frame,
        refine_holder: !args.no_refine_holder,
        detector: DetectorChoice {
            sdd: args.refine.contains(&RefineArg::Sdd),
            principal: args.refine.contains(&RefineArg::Principal),
        },
        quiet: ctx.quiet,
    }
}

/// calibration.json's `holder_refinement` and `detector_refinement` records, where the
/// scan refined them.
fn refinement_records(
    calibration: &calib::ScanCalibration,
) -> anyhow::Result<serde_json::Map<String, serde_json::Value>> {
    let mut extra = serde_json::Map::new();
    if let Some(record) = &calibration.holder_record {
        extra.insert(
            "holder_refinement".to_string(),
            serde_json::to_value(record)?,
        );
    }
    if let Some(record) = &calibration.detector_record {
        extra.insert(
            "detector_refinement".to_string(),
            serde_json::to_value(record)?,
        );
    }
    Ok(extra)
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
    let holder = HolderModel::new(&holder_desc);
    check_outputs(args, &scan)?;
    let nominals = crate::robot::nominal::nominal_poses(&scan, ctx.quiet)?;
    let reader = FrameReader::new(&scan)?;
    if let Some(dir) = &args.overlays {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let options = scan_options(ctx, args);
    let mut calibration = calib::calibrate_scan(&scan, &reader, &holder, &nominals, &options)?;
    let out_dir = match args.out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let holder_out = args
        .holder_out
        .clone()
        .unwrap_or_else(|| out_dir.join("holder_as_built.json"));
    let holder_used = super::calibrate_holder::write_holder_as_built(
        ctx,
        &scan,
        &holder_desc,
        input_holder.as_deref(),
        &mut calibration,
        (&holder_out, &out_dir),
    )?;
    let setup = calibration.setup.clone();
    let camera = Camera::new(&setup);
    let n = scan.manifest.frames.len();
    let mut frames = Vec::with_capacity(n);
    let mut failed = Vec::new();
    for (i, result) in calibration.results.iter().enumerate() {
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
    if let Some(dir) = &args.overlays {
        write_overlays(dir, &scan, &reader, &camera, &calibration, &nominals)?;
    }
    let holder_ref = match (&holder_used, &args.holder) {
        (Some(p), _) | (None, Some(p)) => HolderRef::Path(relative_path(p, &out_dir)),
        (None, None) => match scan.manifest.holder.relocated(&scan.dir) {
            HolderRef::Path(p) => HolderRef::Path(relative_path(Path::new(&p), &out_dir)),
            inline => inline,
        },
    };
    let extra = refinement_records(&calibration)?;
    let manifest = CalibrationManifest {
        setup: setup.clone(),
        holder: holder_ref,
        scan: relative_path(&scan.path, &out_dir),
        frames,
        extra,
    };
    write_outputs(args, &manifest, &options.frame.fit)?;
    progress::info(
        ctx.quiet,
        format!(
            "{n} frames: {} ok, {} failed; wrote {} and its report figure {}",
            n - failed.len(),
            failed.len(),
            args.out.display(),
            calib::report::report_path(&args.out).display()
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
        &calibration.holder.spheres_mm,
        &holder_desc,
    );
    Ok(if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

/// Writes the report figure, the exports and calibration.json. Everything is computed
/// before anything is written, and calibration.json, the file the exports and the report
/// figure describe, is renamed into place last: a run interrupted while writing never
/// leaves a new calibration.json beside old exports.
fn write_outputs(
    args: &CalibrateArgs,
    manifest: &CalibrationManifest,
    fit: &calib::FitOptions,
) -> anyhow::Result<()> {
    let report = calib::report::report_path(&args.out);
    let name = args.out.file_name().map_or_else(
        || args.out.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let title = format!("{name} (scan {})", manifest.scan);
    let figure = calib::report::calibration_report(manifest, fit, &title);
    let poses: Vec<Pose> = manifest
        .frames
        .iter()
        .map(|f| Pose::from_json(&f.pose))
        .collect();
    let setup = &manifest.setup;
    let exports: Vec<(&Path, String)> = export_pairs(&args.export)?
        .into_iter()
        .map(|(kind, path)| {
            let text = match kind {
                ExportKind::Rtk => export::rtk_xml(setup, &poses),
                ExportKind::RtkFdk => export::rtk_xml_in(setup, &poses, export::RtkFrame::AxisY),
                ExportKind::Astra => export::astra_text(setup, &poses),
            };
            (path, text)
        })
        .collect();
    crate::io::png::write_rgb_png(&report, &figure)?;
    for (path, text) in &exports {
        crate::io::atomic_write_bytes(path, text.as_bytes())?;
    }
    crate::io::write_json(&args.out, manifest)?;
    Ok(())
}

/// One overlay PNG per readable frame, of its final fit (the frames are read again).
fn write_overlays(
    dir: &Path,
    scan: &LoadedScan,
    reader: &FrameReader,
    camera: &Camera,
    calibration: &calib::ScanCalibration,
    nominals: &[Pose],
) -> anyhow::Result<()> {
    (0..scan.manifest.frames.len())
        .into_par_iter()
        .try_for_each(|i| {
            let Some(fitted) = calibration.results[i].fitted() else {
                return Ok(());
            };
            let line_integrals = reader.read_frame(scan, i)?.image;
            let view = OverlayFrame {
                line_integrals: &line_integrals,
                nominal: &nominals[i],
                detections: &fitted.detections,
                fit: &fitted.fit,
            };
            write_overlay(
                dir,
                &scan.manifest.frames[i].file,
                i,
                camera,
                &calibration.holder,
                &view,
            )
        })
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
        export_pairs(&args.export)?
            .into_iter()
            .map(|(_, path)| (path, "--export")),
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
        FrameResult::Fitted(fitted) => &fitted.fit,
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
    line_integrals: &'a crate::geometry::Image,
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
    use crate::geometry::Image;
    use crate::geometry::Setup;
    use crate::io::manifest::{LoadedCalibration, ScanFrame, ScanManifest};
    use crate::io::tiff::write_tiff_f32;
    use crate::scenes::{nominal_poses, render_frame, SceneSpec};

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
    fn export_kinds_keep_their_spellings_and_a_bad_kind_names_the_kinds() {
        let given: Vec<String> = ["rtk-fdk", "a.xml", "astra", "v.txt"]
            .map(String::from)
            .to_vec();
        let pairs = export_pairs(&given).unwrap();
        assert_eq!(pairs[0], (ExportKind::RtkFdk, Path::new("a.xml")));
        assert_eq!(pairs[1], (ExportKind::Astra, Path::new("v.txt")));
        let bad = ["vtk", "a.xml"].map(String::from).to_vec();
        let e = export_pairs(&bad).unwrap_err().to_string();
        assert_eq!(
            e,
            "--export vtk: unknown kind (expected rtk, rtk-fdk or astra)"
        );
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

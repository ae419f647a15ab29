//! A whole scan calibrated: every frame detected and fitted in parallel, the holder as
//! built refined across the frames (by default, when the scan can support it) and every
//! frame calibrated again with it, and the detector refined when asked for — jointly
//! with the holder when the holder is refined, alone otherwise. `robct calibrate` is this
//! entry point plus its files (calibration.json, the refined holder, figures, exports).

use super::as_built::{describe, refine_scan_holder, rms_gate_failures, AsBuilt, AsBuiltHolder};
use super::holder_refine::{DetectorRefinement, HolderRefineOptions};
use super::refine::{refine_scan, RefineOptions, Refinement, ScanFrameFit};
use super::score::quantile;
use super::{calibrate_frame, Camera, Cost, Detections, FrameFit, FrameOptions, HolderModel};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::io::frames::{ClampedTally, FrameReader};
use crate::io::manifest::LoadedScan;
use crate::progress;
use rayon::prelude::*;
use serde::Serialize;

/// One frame's detections and pose fit.
#[derive(Debug, Clone)]
pub struct FittedFrame {
    pub detections: Detections,
    pub fit: FrameFit,
}

/// What calibration made of one frame.
#[derive(Debug, Clone)]
pub enum FrameResult {
    /// The frame could not be read (the reason).
    Unreadable(String),
    /// Detections and the pose fit.
    Fitted(Box<FittedFrame>),
}

impl FrameResult {
    /// The fit, when the frame could be read.
    pub fn fitted(&self) -> Option<&FittedFrame> {
        match self {
            FrameResult::Fitted(f) => Some(f),
            FrameResult::Unreadable(_) => None,
        }
    }

    /// Whether the frame was calibrated.
    pub fn is_ok(&self) -> bool {
        self.fitted().is_some_and(|f| f.fit.status.is_ok())
    }
}

/// The frames whose fit is ok.
pub fn count_ok(results: &[FrameResult]) -> usize {
    results.iter().filter(|r| r.is_ok()).count()
}

/// Which detector parameters to refine over the scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DetectorChoice {
    /// The source–detector distance.
    pub sdd: bool,
    /// The principal point.
    pub principal: bool,
}

impl DetectorChoice {
    /// Whether anything is to be refined.
    pub fn any(&self) -> bool {
        self.sdd || self.principal
    }

    /// The names of what is refined ("sdd", "principal"), for the record.
    pub fn names(&self) -> Vec<&'static str> {
        let mut names = Vec::new();
        if self.sdd {
            names.push("sdd");
        }
        if self.principal {
            names.push("principal");
        }
        names
    }
}

/// How to calibrate a scan.
#[derive(Debug, Clone)]
pub struct ScanOptions {
    /// Per-frame detection and fit.
    pub frame: FrameOptions,
    /// Refine the holder as built across the frames when the scan supports it.
    pub refine_holder: bool,
    /// Detector parameters to refine.
    pub detector: DetectorChoice,
    /// No progress bars or summary lines.
    pub quiet: bool,
}

/// What the holder stage did.
#[derive(Debug, Clone)]
pub enum HolderOutcome {
    /// The refinement was turned off (or the cost has no sphere matches).
    Off,
    /// The scan could not support a refinement (why, in plain words).
    NotRefined(String),
    /// Refined; `applied` says whether the frames were calibrated again with it.
    Refined(Box<AsBuiltHolder>),
}

/// calibration.json's `holder_refinement` record.
#[derive(Debug, Clone, Serialize)]
pub struct HolderRecord {
    pub refined: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub applied: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub observations: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iterations: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_before_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_after_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chi2_per_dof: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub displacement_median_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub displacement_max_mm: Option<f64>,
    /// The written holder file (set by whoever writes it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holder_as_built: Option<String>,
}

/// calibration.json's `detector_refinement` record.
#[derive(Debug, Clone, Serialize)]
pub struct DetectorRecord {
    pub refined: Vec<&'static str>,
    /// Refined together with the holder (absent: alone).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub with_holder: Option<bool>,
    pub applied: bool,
    pub change_sigma: f64,
    pub setup_sdd_mm: f64,
    pub sdd_mm: f64,
    pub sdd_std_mm: Option<f64>,
    pub setup_principal_px: [f64; 2],
    pub principal_px: [f64; 2],
    pub principal_std_px: Option<[f64; 2]>,
    pub rms_before_px: f64,
    pub rms_after_px: f64,
    pub observations: usize,
    pub iterations: usize,
}

/// A calibrated scan.
#[derive(Debug, Clone)]
pub struct ScanCalibration {
    /// The setup the frames were finally calibrated with (the refined detector, or the
    /// scan's).
    pub setup: Setup,
    /// The holder model they were finally calibrated with.
    pub holder: HolderModel,
    /// Every frame, in the scan's order.
    pub results: Vec<FrameResult>,
    /// Frames ok with the input holder (before any refinement).
    pub ok_with_input_holder: usize,
    /// The holder stage.
    pub holder_outcome: HolderOutcome,
    /// Its record (None when it was off).
    pub holder_record: Option<HolderRecord>,
    /// The detector refinement's record, when asked for.
    pub detector_record: Option<DetectorRecord>,
}

/// The frames of one scan with what every pass needs.
struct Pass<'a> {
    scan: &'a LoadedScan,
    reader: &'a FrameReader,
    nominals: &'a [Pose],
    options: &'a FrameOptions,
    quiet: bool,
}

/// The label of the first pass over the frames (which also reports clamped pixels).
const FIRST_PASS: &str = "calibrate";

impl Pass<'_> {
    /// Calibrates every frame with `camera` and `holder`.
    fn run(&self, camera: &Camera, holder: &HolderModel, label: &str) -> Vec<FrameResult> {
        let n = self.scan.manifest.frames.len();
        let bar = progress::bar(n as u64, label, self.quiet);
        let clamped = ClampedTally::default();
        let results = (0..n)
            .into_par_iter()
            .map(|i| {
                let out = match self.reader.read_frame_counted(self.scan, i, &clamped) {
                    Ok(li) => {
                        let (detections, fit) = calibrate_frame(
                            &li.image,
                            camera,
                            holder,
                            &self.nominals[i],
                            self.options,
                        );
                        FrameResult::Fitted(Box::new(FittedFrame { detections, fit }))
                    }
                    Err(e) => FrameResult::Unreadable(format!("cannot read the frame ({e})")),
                };
                bar.inc(1);
                out
            })
            .collect();
        bar.finish_and_clear();
        if let (Some(warning), true) = (clamped.warning(), label == FIRST_PASS) {
            // A warning about the data, printed even with --quiet.
            eprintln!("{warning}");
        }
        results
    }
}

/// The fitted frames of `results` as the refinements take them.
fn scan_fits<'a>(results: &'a [FrameResult], nominals: &'a [Pose]) -> Vec<ScanFrameFit<'a>> {
    results
        .iter()
        .zip(nominals)
        .filter_map(|(r, nominal)| {
            r.fitted().map(|f| ScanFrameFit {
                nominal,
                detections: &f.detections.spheres,
                fit: &f.fit,
            })
        })
        .collect()
}

/// Calibrates every frame of `scan` (nominal poses `nominals`, one per frame) with the
/// `holder` model; see the module notes for the stages.
pub fn calibrate_scan(
    scan: &LoadedScan,
    reader: &FrameReader,
    holder: &HolderModel,
    nominals: &[Pose],
    options: &ScanOptions,
) -> Result<ScanCalibration> {
    if nominals.len() != scan.manifest.frames.len() {
        return Err(Error::invalid(format!(
            "{}: {} nominal poses for {} frames",
            scan.path.display(),
            nominals.len(),
            scan.manifest.frames.len()
        )));
    }
    if options.detector.any() && options.frame.fit.cost != Cost::Spheres {
        return Err(Error::invalid(
            "--refine needs the sphere cost (it uses the per-frame sphere matches)",
        ));
    }
    let pass = Pass {
        scan,
        reader,
        nominals,
        options: &options.frame,
        quiet: options.quiet,
    };
    let mut setup = scan.manifest.setup.clone();
    let camera = Camera::new(&setup);
    let mut results = pass.run(&camera, holder, FIRST_PASS);
    let ok_with_input_holder = count_ok(&results);
    let mut model = holder.clone();
    let mut detector_record = None;
    let (holder_outcome, holder_record) = if options.refine_holder
        && options.frame.fit.cost == Cost::Spheres
    {
        let outcome = holder_stage(&camera, holder, &results, nominals, options);
        let record = holder_record(&outcome, &holder.spheres_mm);
        if let HolderOutcome::Refined(built) = &outcome {
            if built.applied {
                model = built.model.clone();
                if let Some(d) = &built.refinement.detector {
                    let (refined, record) = joint_detector(&setup, options, built, d);
                    setup = refined;
                    detector_record = Some(record);
                }
                results = pass.run(
                    &Camera::new(&setup),
                    &model,
                    "calibrate with the holder as built",
                );
                progress::info(
                        options.quiet,
                        format!(
                            "frames ok: {ok_with_input_holder} with the CAD holder, {} with the holder as built",
                            count_ok(&results)
                        ),
                    );
            }
        }
        (outcome, Some(record))
    } else {
        (HolderOutcome::Off, None)
    };
    if options.detector.any() && detector_record.is_none() {
        let (refined, refits, record) = detector_stage(&setup, &model, nominals, results, options)?;
        setup = refined;
        results = refits;
        detector_record = Some(record);
    }
    Ok(ScanCalibration {
        setup,
        holder: model,
        results,
        ok_with_input_holder,
        holder_outcome,
        holder_record,
        detector_record,
    })
}

/// Refines the holder (and the detector, when asked) over the first pass's fits and
/// prints what it found; when it cannot, says why and whether the CAD model looks wrong.
fn holder_stage(
    camera: &Camera,
    holder: &HolderModel,
    results: &[FrameResult],
    nominals: &[Pose],
    options: &ScanOptions,
) -> HolderOutcome {
    let input = scan_fits(results, nominals);
    let refine_options = HolderRefineOptions {
        refine_principal: options.detector.principal,
        refine_sdd: options.detector.sdd,
        ..HolderRefineOptions::default()
    };
    match refine_scan_holder(camera, holder, &input, &options.frame.fit, &refine_options) {
        AsBuilt::NotRefined(reason) => {
            let fits: Vec<&FrameFit> = input.iter().map(|f| f.fit).collect();
            let gate = rms_gate_failures(&fits, &options.frame.fit);
            progress::info(options.quiet, format!("holder not refined: {reason}"));
            if gate.len() * 2 > input.len().max(1) {
                progress::info(
                    options.quiet,
                    format!(
                        "{} of {} frames fail the RMS gate with similar residuals (median {:.2} px): \
                         the holder probably differs from its CAD model. Refine it once with a scan of \
                         many well-spread views and pass the holder_as_built.json it writes with --holder.",
                        gate.len(),
                        input.len(),
                        quantile(&gate, 0.5)
                    ),
                );
            }
            HolderOutcome::NotRefined(reason)
        }
        AsBuilt::Refined(built) => {
            for line in describe(&holder.spheres_mm, &built) {
                progress::info(options.quiet, line);
            }
            HolderOutcome::Refined(built)
        }
    }
}

/// The `holder_refinement` record of a holder stage (`cad`: the input model's spheres).
fn holder_record(outcome: &HolderOutcome, cad: &[nalgebra::Point3<f64>]) -> HolderRecord {
    let mut record = HolderRecord {
        refined: false,
        reason: None,
        applied: None,
        frames: None,
        observations: None,
        iterations: None,
        rms_before_px: None,
        rms_after_px: None,
        chi2_per_dof: None,
        displacement_median_mm: None,
        displacement_max_mm: None,
        holder_as_built: None,
    };
    match outcome {
        HolderOutcome::Off => {}
        HolderOutcome::NotRefined(reason) => record.reason = Some(reason.clone()),
        HolderOutcome::Refined(built) => {
            let r = &built.refinement;
            let displacements = r.displacements_mm(cad);
            record = HolderRecord {
                refined: true,
                applied: Some(built.applied),
                frames: Some(built.frames_used),
                observations: Some(r.observations),
                iterations: Some(r.iterations),
                rms_before_px: Some(r.rms_before_px),
                rms_after_px: Some(r.rms_after_px),
                chi2_per_dof: Some(r.chi2_per_dof),
                displacement_median_mm: Some(quantile(&displacements, 0.5)),
                displacement_max_mm: Some(displacements.iter().copied().fold(0.0, f64::max)),
                ..record
            };
        }
    }
    record
}

/// Summary words of a detector change.
fn detector_lines(
    setup: &Setup,
    refined: &Setup,
    sdd_std_mm: Option<f64>,
    principal_std_px: Option<[f64; 2]>,
) -> String {
    let mut lines = Vec::new();
    if let Some(std) = sdd_std_mm {
        lines.push(format!(
            "sdd {:.3} mm -> {:.3} ± {:.3} mm",
            setup.sdd_mm, refined.sdd_mm, std
        ));
    }
    if let Some([sx, sy]) = principal_std_px {
        let [bx, by] = setup.detector.principal_px;
        let [ax, ay] = refined.detector.principal_px;
        lines.push(format!(
            "principal point ({bx:.2}, {by:.2}) -> ({ax:.2} ± {sx:.2}, {ay:.2} ± {sy:.2}) px"
        ));
    }
    lines.join(", ")
}

/// The setup to go on with and the record of a detector refined with the holder; prints
/// what changed.
fn joint_detector(
    setup: &Setup,
    options: &ScanOptions,
    built: &AsBuiltHolder,
    d: &DetectorRefinement,
) -> (Setup, DetectorRecord) {
    let r = &built.refinement;
    let mut refined = setup.clone();
    refined.sdd_mm = setup.sdd_mm * d.magnification;
    refined.detector.principal_px = [d.camera.cx_px, d.camera.cy_px];
    let sdd_std_mm = d.magnification_std.map(|s| s * setup.sdd_mm);
    progress::info(
        options.quiet,
        format!(
            "detector refined with the holder: {}; change {:.1} σ: {}",
            detector_lines(setup, &refined, sdd_std_mm, d.principal_std_px),
            d.change_sigma,
            if built.detector_applied {
                "applied, frames refitted"
            } else {
                "not significant, setup kept"
            }
        ),
    );
    let record = DetectorRecord {
        refined: options.detector.names(),
        with_holder: Some(true),
        applied: built.detector_applied,
        change_sigma: d.change_sigma,
        setup_sdd_mm: setup.sdd_mm,
        sdd_mm: refined.sdd_mm,
        sdd_std_mm,
        setup_principal_px: setup.detector.principal_px,
        principal_px: refined.detector.principal_px,
        principal_std_px: d.principal_std_px,
        rms_before_px: r.rms_before_px,
        rms_after_px: r.rms_after_px,
        observations: r.observations,
        iterations: r.iterations,
    };
    let setup_out = if built.detector_applied {
        refined
    } else {
        setup.clone()
    };
    (setup_out, record)
}

/// The detector refined alone over the fitted frames (`--refine` without a holder
/// refinement): the setup to go on with, every frame's final result and the record.
fn detector_stage(
    setup: &Setup,
    holder: &HolderModel,
    nominals: &[Pose],
    results: Vec<FrameResult>,
    options: &ScanOptions,
) -> Result<(Setup, Vec<FrameResult>, DetectorRecord)> {
    let refine_options = RefineOptions {
        principal: options.detector.principal,
        sdd: options.detector.sdd,
        ..RefineOptions::default()
    };
    let input = scan_fits(&results, nominals);
    let (r, fits) = refine_scan(setup, holder, &input, &options.frame.fit, &refine_options)
        .map_err(|e| Error::invalid(format!("--refine: {e}")))?;
    report_alone(
        setup,
        &r,
        input.iter().filter(|f| f.fit.status.is_ok()).count(),
        options.quiet,
    );
    let record = DetectorRecord {
        refined: options.detector.names(),
        with_holder: None,
        applied: r.applied,
        change_sigma: r.change_sigma,
        setup_sdd_mm: setup.sdd_mm,
        sdd_mm: r.setup.sdd_mm,
        sdd_std_mm: r.sdd_std_mm,
        setup_principal_px: setup.detector.principal_px,
        principal_px: r.setup.detector.principal_px,
        principal_std_px: r.principal_std_px,
        rms_before_px: r.rms_before_px,
        rms_after_px: r.rms_after_px,
        observations: r.observations,
        iterations: r.iterations,
    };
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
                FrameResult::Fitted(Box::new(FittedFrame {
                    detections: fitted.detections,
                    fit,
                }))
            }
            unreadable => unreadable,
        })
        .collect();
    Ok((setup_out, results, record))
}

/// Prints the summary line of a detector refined alone.
fn report_alone(setup: &Setup, r: &Refinement, ok_frames: usize, quiet: bool) {
    progress::info(
        quiet,
        format!(
            "joint refinement over {ok_frames} frames ({} spheres): {}; change {:.1} σ: {}; RMS {:.4} -> {:.4} px",
            r.observations,
            detector_lines(setup, &r.setup, r.sdd_std_mm, r.principal_std_px),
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::manifest::{HolderRef, ScanFrame, ScanManifest};
    use crate::io::tiff::write_tiff_f32;
    use crate::scenes::{nominal_poses as scene_poses, render_frame, SceneSpec};

    /// The library entry point without the CLI: three rendered frames and one missing
    /// calibrate to the truth, the missing one is kept as unreadable with its reason, and
    /// a scan this short is said to be too short for a holder refinement.
    #[test]
    fn a_short_scan_calibrates_without_the_cli() {
        let dir = tempfile::tempdir().unwrap();
        let spec = SceneSpec::default_circular(3);
        let setup = Setup::paper();
        let scene: Vec<_> = scene_poses(&spec)
            .iter()
            .enumerate()
            .map(|(k, n)| render_frame(&spec, &setup, n, k))
            .collect();
        let mut frames = Vec::new();
        for (k, f) in scene.iter().enumerate() {
            let file = format!("f{k}.tif");
            write_tiff_f32(&dir.path().join(&file), &f.line_integrals).unwrap();
            frames.push(ScanFrame {
                file,
                pose: Some(f.nominal.to_json()),
                joints_rad: None,
                grasp: None,
                pass: None,
            });
        }
        frames.push(ScanFrame {
            file: "missing.tif".into(),
            pose: Some(scene[0].nominal.to_json()),
            joints_rad: None,
            grasp: None,
            pass: None,
        });
        let manifest = ScanManifest {
            setup: setup.clone(),
            holder: HolderRef::Inline(Box::new(crate::holder::Holder::builtin())),
            values: "line_integral".to_string(),
            flat: None,
            dark: None,
            frames,
        };
        crate::io::write_json(&dir.path().join("scan.json"), &manifest).unwrap();
        let scan = LoadedScan::load(dir.path()).unwrap();
        let reader = FrameReader::new(&scan).unwrap();
        let nominals: Vec<Pose> = scene.iter().map(|f| f.nominal).collect();
        let nominals = [nominals, vec![scene[0].nominal]].concat();
        let holder = HolderModel::new(&scan.holder().unwrap());
        let options = ScanOptions {
            frame: FrameOptions::default(),
            refine_holder: true,
            detector: DetectorChoice::default(),
            quiet: true,
        };
        let c = calibrate_scan(&scan, &reader, &holder, &nominals, &options).unwrap();
        assert_eq!(c.results.len(), 4);
        assert_eq!(count_ok(&c.results), 3);
        assert!(
            matches!(&c.results[3], FrameResult::Unreadable(r) if r.contains("cannot read")),
            "{:?}",
            c.results[3]
        );
        for (r, f) in c.results.iter().zip(&scene) {
            let (angle, dist) = r.fitted().unwrap().fit.pose.distance_to(&f.truth);
            assert!(dist < 0.05 && angle < 1e-3, "{dist} mm");
        }
        let HolderOutcome::NotRefined(reason) = &c.holder_outcome else {
            panic!("{:?}", c.holder_outcome);
        };
        assert!(reason.contains("too short"), "{reason}");
        assert_eq!(c.setup.sdd_mm, setup.sdd_mm);
        assert_eq!(c.setup.detector, setup.detector);
        assert!(c.detector_record.is_none());
        // Asking for a detector refinement with the helix cost is refused up front.
        let helix = ScanOptions {
            detector: DetectorChoice {
                sdd: true,
                principal: false,
            },
            frame: FrameOptions {
                fit: crate::calib::FitOptions {
                    cost: Cost::Helix,
                    ..crate::calib::FitOptions::default()
                },
                ..FrameOptions::default()
            },
            ..options
        };
        let e = calibrate_scan(&scan, &reader, &holder, &nominals, &helix).unwrap_err();
        assert!(e.to_string().contains("sphere cost"), "{e}");
    }
}

//! A whole simulated acquisition written as a scan directory (docs/formats.md "The scan
//! directory"): `frame_NNNN.tif` (u16 counts), `flat.tif`, `dark.tif`, `truth.json`, and
//! `scan.json` last.
//!
//! The scan is built in a hidden folder beside `out` and swapped into place when complete,
//! so a scan interrupted half way never leaves a manifest that lists frames missing from
//! the disk, and `--force` keeps the previous scan until the new one is whole.

use super::kinematic_error::{TrueRobot, TRUTH_KINEMATIC_ERROR_KEY};
use super::noise::{Exposure, NoiseStream};
use super::placement::PlacementModel;
use super::render::{RenderOptions, Renderer};
use super::Sample;
use crate::error::{Error, Result};
use crate::geometry::Image;
use crate::geometry::{Detector, Pose, Setup};
use crate::holder::Holder;
use crate::io::manifest::{HolderRef, ScanFrame, ScanManifest, TruthHolder, TRUTH_HOLDER_KEY};
use crate::io::staging::StagingDir;
use crate::io::tiff::write_frame_u16;
use crate::io::write_json;
use indicatif::ProgressBar;
use rayon::prelude::*;
use std::collections::HashSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// Everything about a simulated scan except its poses.
#[derive(Debug, Clone)]
pub struct ScanSpec {
    /// The lab, with the physical detector (frames are binned by `render.bin`; scan.json
    /// records the binned detector).
    pub setup: Setup,
    /// The holder as drawn (CAD), which scan.json names.
    pub holder: Holder,
    /// σ per axis (mm) of each sphere's error from the CAD position in the holder that is
    /// rendered (a 3D-printed holder with hand-pressed spheres: ~0.06); 0 renders CAD.
    pub holder_error_mm: f64,
    /// Seeds the holder-as-built error (the same seed is the same physical holder in
    /// another scan); `None` uses `seed`.
    pub holder_seed: Option<u64>,
    /// How scan.json names the holder (a path relative to the scan directory, or inline).
    pub holder_ref: HolderRef,
    /// What sits in the holder.
    pub sample: Sample,
    /// Pixel integration, blur and binning.
    pub render: RenderOptions,
    /// Dose, dark offset, flat averaging.
    pub exposure: Exposure,
    /// The robot's placement error (repeatability, and any systematic error).
    pub placement: PlacementModel,
    /// The simulated true robot when its kinematics differ from the nominal model (then
    /// every frame needs a joint reading); `None` = the nominal poses are the robot's.
    pub robot_truth: Option<TrueRobot>,
    /// Seeds placement errors and photon noise.
    pub seed: u64,
}

/// One commanded frame: the nominal holder pose and, when it came from the robot, the
/// joint reading (rad) it is the forward kinematics of.
#[derive(Debug, Clone, PartialEq)]
pub struct NominalFrame {
    /// Nominal holder pose (holder → source).
    pub pose: Pose,
    /// The 7 joint angles (rad), if known.
    pub joints_rad: Option<Vec<f64>>,
    /// In a multi-grasp scan: the frame's grasp and pass (1 = the first).
    pub pass: Option<(String, usize)>,
}

/// What [`simulate_scan`] wrote.
#[derive(Debug, Clone)]
pub struct ScanOutput {
    /// The written `scan.json`.
    pub manifest_path: PathBuf,
    /// Its content.
    pub manifest: ScanManifest,
    /// The true holder pose of each frame (also in `truth.json`).
    pub true_poses: Vec<Pose>,
}

fn to_value<T: serde::Serialize>(v: &T) -> Result<serde_json::Value> {
    serde_json::to_value(v).map_err(|e| Error::invalid(format!("truth.json: {e}")))
}

/// Bytes a simulated frame needs per physical detector pixel while it renders (the f64
/// transmission, supersampling and blur buffers, the counts), per worker thread.
const RENDER_BYTES_PER_PIXEL: u128 = 40;

/// Refuses a detector whose frames would not fit in the available memory, before any
/// allocation (a 100000² detector would otherwise abort).
fn check_memory(setup: &Setup) -> Result<()> {
    let d = &setup.detector;
    let workers = rayon::current_num_threads() as u128 + 1;
    let needed = d.cols as u128 * d.rows as u128 * RENDER_BYTES_PER_PIXEL * workers;
    match crate::io::available_memory_bytes() {
        Some(available) if needed > available => Err(Error::invalid(format!(
            "a detector of {} × {} pixels needs about {} MB to simulate on {workers} workers, \
             but only {} MB are available; use a smaller detector or fewer --threads",
            d.cols,
            d.rows,
            needed >> 20,
            available >> 20
        ))),
        _ => Ok(()),
    }
}

/// Names of the files in `out` that belong to the scan there (its manifest, truth,
/// flat, dark and frames, also stale `frame_NNNN.tif`), which a new scan replaces; the
/// rest of the folder is the user's and is kept.
fn old_scan_files(out: &Path) -> HashSet<OsString> {
    let mut own: HashSet<OsString> = ["scan.json", "truth.json", "flat.tif", "dark.tif"]
        .into_iter()
        .map(OsString::from)
        .collect();
    if let Ok(text) = std::fs::read_to_string(out.join("scan.json")) {
        if let Ok(old) = serde_json::from_str::<ScanManifest>(&text) {
            let named = old.frames.into_iter().map(|f| f.file);
            own.extend(named.chain(old.flat).chain(old.dark).map(OsString::from));
        }
    }
    if let Ok(entries) = std::fs::read_dir(out) {
        for entry in entries.flatten() {
            let name = entry.file_name();
            let text = name.to_string_lossy();
            let is_frame = text
                .strip_prefix("frame_")
                .and_then(|r| r.strip_suffix(".tif"))
                .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
            if is_frame || (text.starts_with(".robct-") && text.ends_with(".part")) {
                own.insert(name);
            }
        }
    }
    own
}

/// The file name of frame `index`.
pub fn frame_file_name(index: usize) -> String {
    format!("frame_{index:04}.tif")
}

/// Simulates the acquisition of `frames` into the directory `out` (created if needed).
///
/// Refuses a directory that already holds a `scan.json` unless `force`. Frames render in
/// parallel; `progress` advances once per frame written. Errors name the frame whose
/// nominal or true pose puts the holder behind the source or off the detector.
pub fn simulate_scan(
    spec: &ScanSpec,
    frames: &[NominalFrame],
    out: &Path,
    force: bool,
    progress: &ProgressBar,
) -> Result<ScanOutput> {
    check_spec(spec, frames)?;
    let as_built = spec
        .holder
        .perturbed(spec.holder_error_mm, spec.holder_seed.unwrap_or(spec.seed))?;
    let renderer = Renderer::new(Some(&as_built), spec.sample.clone(), spec.render)?;
    let true_poses = true_poses_of(spec, frames)?;
    check_poses(&renderer, &spec.setup, frames, &true_poses)?;
    let detector = renderer.output_detector(&spec.setup);
    check_binning(spec)?;

    let manifest_path = out.join("scan.json");
    if manifest_path.exists() && !force {
        return Err(Error::file(
            &manifest_path,
            "a scan is already here; pass --force to overwrite it",
        ));
    }
    check_memory(&spec.setup)?;
    // Built beside the old scan and swapped in when complete: interrupted, the old scan
    // stays as it was; replaced, none of its frames is left behind.
    let staging = StagingDir::beside(out)?;
    let dir = staging.path();
    write_frames(spec, &renderer, &true_poses, &detector, dir, progress)?;
    write_json(
        &dir.join("truth.json"),
        &truth_record(spec, &true_poses, &as_built)?,
    )?;
    let manifest = manifest_of(spec, frames, detector);
    write_json(&dir.join("scan.json"), &manifest)?;
    let old_files = old_scan_files(out);
    staging.finish_keeping(|name| !old_files.contains(name))?;
    Ok(ScanOutput {
        manifest_path,
        manifest,
        true_poses,
    })
}

/// At least one frame, a valid exposure and setup, and a finite holder error ≥ 0.
fn check_spec(spec: &ScanSpec, frames: &[NominalFrame]) -> Result<()> {
    if frames.is_empty() {
        return Err(Error::invalid("a scan needs at least one frame"));
    }
    spec.exposure.validate()?;
    spec.setup.validate("setup")?;
    if !(spec.holder_error_mm >= 0.0 && spec.holder_error_mm.is_finite()) {
        return Err(Error::invalid(format!(
            "holder error {} mm must be a finite value ≥ 0",
            spec.holder_error_mm
        )));
    }
    Ok(())
}

/// Every frame's nominal and true pose in front of the source and on the detector; the
/// error names the frame and which pose.
fn check_poses(
    renderer: &Renderer,
    setup: &Setup,
    frames: &[NominalFrame],
    true_poses: &[Pose],
) -> Result<()> {
    for (i, (frame, tru)) in frames.iter().zip(true_poses).enumerate() {
        renderer
            .check_pose(setup, &frame.pose)
            .map_err(|e| Error::invalid(format!("frame {i} (nominal pose): {e}")))?;
        renderer.check_pose(setup, tru).map_err(|e| {
            Error::invalid(format!(
                "frame {i} (true pose, after the placement error): {e}"
            ))
        })?;
    }
    Ok(())
}

/// The physical detector a whole number of bins across and down.
fn check_binning(spec: &ScanSpec) -> Result<()> {
    let d = &spec.setup.detector;
    if !d.cols.is_multiple_of(spec.render.bin) || !d.rows.is_multiple_of(spec.render.bin) {
        return Err(Error::invalid(format!(
            "detector {} × {} is not a multiple of the binning {}",
            d.cols, d.rows, spec.render.bin
        )));
    }
    Ok(())
}

/// Renders and writes every frame (counts, in parallel), then the flat and the dark, as
/// u16 TIFFs of the (binned) `detector` in `dir`.
fn write_frames(
    spec: &ScanSpec,
    renderer: &Renderer,
    true_poses: &[Pose],
    detector: &Detector,
    dir: &Path,
    progress: &ProgressBar,
) -> Result<()> {
    let as_image = |data: Vec<u16>| Image {
        cols: detector.cols,
        rows: detector.rows,
        data: data.into_iter().map(f32::from).collect(),
    };
    true_poses
        .par_iter()
        .enumerate()
        .try_for_each(|(i, pose)| -> Result<()> {
            let transmission = renderer
                .transmission(&spec.setup, pose)
                .map_err(|e| Error::invalid(format!("frame {i}: {e}")))?;
            let counts =
                spec.exposure
                    .counts(&transmission, spec.seed, NoiseStream::Frame(i as u64));
            write_frame_u16(
                &dir.join(frame_file_name(i)),
                &as_image(counts),
                Some(detector.pixel_mm),
            )?;
            progress.inc(1);
            Ok(())
        })?;
    let flat = spec.exposure.flat(detector.cols, detector.rows, spec.seed);
    write_frame_u16(
        &dir.join("flat.tif"),
        &as_image(flat),
        Some(detector.pixel_mm),
    )?;
    write_frame_u16(
        &dir.join("dark.tif"),
        &as_image(spec.exposure.dark(detector.cols, detector.rows)),
        Some(detector.pixel_mm),
    )
}

/// `truth.json`: each frame's true pose by file name, and the true robot's kinematic
/// error and the holder as built where the scan has them.
fn truth_record(
    spec: &ScanSpec,
    true_poses: &[Pose],
    as_built: &Holder,
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let mut truth: serde_json::Map<String, serde_json::Value> = true_poses
        .iter()
        .enumerate()
        .map(|(i, p)| (frame_file_name(i), serde_json::json!(p.to_json())))
        .collect();
    if let Some(robot) = &spec.robot_truth {
        truth.insert(
            TRUTH_KINEMATIC_ERROR_KEY.to_string(),
            serde_json::to_value(&robot.record)
                .map_err(|e| Error::invalid(format!("kinematic error record: {e}")))?,
        );
    }
    if spec.holder_error_mm > 0.0 {
        let holder = TruthHolder {
            spheres_mm: as_built.spheres_mm.clone(),
            holder_error_mm: spec.holder_error_mm,
        };
        truth.insert(TRUTH_HOLDER_KEY.to_string(), to_value(&holder)?);
    }
    Ok(truth)
}

/// `scan.json`: the setup with the binned `detector`, the holder reference, the counts
/// with flat and dark, and each frame's nominal pose, joints and pass.
fn manifest_of(spec: &ScanSpec, frames: &[NominalFrame], detector: Detector) -> ScanManifest {
    ScanManifest {
        setup: Setup {
            detector,
            ..spec.setup.clone()
        },
        holder: spec.holder_ref.clone(),
        values: "counts".to_string(),
        flat: Some("flat.tif".to_string()),
        dark: Some("dark.tif".to_string()),
        frames: frames
            .iter()
            .enumerate()
            .map(|(i, f)| ScanFrame {
                file: frame_file_name(i),
                pose: Some(f.pose.to_json()),
                joints_rad: f.joints_rad.clone(),
                grasp: f.pass.as_ref().map(|p| p.0.clone()),
                pass: f.pass.as_ref().map(|p| p.1),
            })
            .collect(),
    }
}

/// The true pose of every frame: the true robot's forward kinematics of the joint reading
/// (or the nominal pose when the robot has no kinematic error), then the placement error.
fn true_poses_of(spec: &ScanSpec, frames: &[NominalFrame]) -> Result<Vec<Pose>> {
    frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let commanded = match (&spec.robot_truth, &f.joints_rad) {
                (None, _) => f.pose,
                (Some(robot), Some(q)) if q.len() == crate::robot::DOF => {
                    robot.holder_pose(&crate::robot::JointVector::from_column_slice(q))
                }
                (Some(_), _) => {
                    return Err(Error::invalid(format!(
                        "frame {i}: a robot with a kinematic error needs the frame's 7 joint readings (plan the trajectory, or give joints_rad)"
                    )))
                }
            };
            Ok(spec.placement.true_pose(&commanded, spec.seed, i))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Detector, PoseJson};
    use crate::io::frames::FrameReader;
    use crate::io::manifest::{load_truth, LoadedScan};
    use crate::sim::AnalyticPhantom;

    fn small_spec() -> ScanSpec {
        let mut setup = Setup::paper();
        // A 240 × 240 detector of 1.8 mm: the whole holder at a third of the paper's
        // resolution keeps the test fast.
        setup.detector = Detector {
            cols: 240,
            rows: 240,
            pixel_mm: [1.8, 1.8],
            principal_px: [119.5, 119.5],
        };
        ScanSpec {
            setup,
            holder: Holder::builtin(),
            holder_ref: HolderRef::Inline(Box::new(Holder::builtin())),
            holder_error_mm: 0.0,
            holder_seed: None,
            sample: Sample::Analytic(AnalyticPhantom::walnut()),
            render: RenderOptions::default(),
            exposure: Exposure::default(),
            placement: PlacementModel::default(),
            robot_truth: None,
            seed: 5,
        }
    }

    fn frames(n: usize) -> Vec<NominalFrame> {
        (0..n)
            .map(|i| NominalFrame {
                pose: Pose::from_json(&PoseJson {
                    rz_ry_rx_deg: [0.0, 40.0 * i as f64, 90.0],
                    t_mm: [0.0, 0.0, 400.0],
                }),
                joints_rad: (i == 1).then(|| vec![0.1, -0.2, 0.3, -1.5, 0.0, 1.6, 0.7]),
                pass: None,
            })
            .collect()
    }

    #[test]
    fn three_frame_scan_is_readable_by_the_manifest_and_frame_readers() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        let spec = small_spec();
        let written =
            simulate_scan(&spec, &frames(3), &out, false, &ProgressBar::hidden()).unwrap();
        let scan = LoadedScan::load(&out).unwrap();
        assert_eq!(scan.manifest.frames.len(), 3);
        assert_eq!(
            scan.manifest.frames[1].joints_rad.as_ref().unwrap().len(),
            7
        );
        assert!(scan.holder().unwrap().spheres_mm.len() == 50);
        let reader = FrameReader::new(&scan).unwrap();
        for i in 0..3 {
            let li = reader.read_frame(&scan, i).unwrap();
            assert_eq!((li.image.cols, li.image.rows), (240, 240));
            // Open beam at the corner, the holder and walnut in the middle.
            assert!(li.image.at(3, 3).abs() < 0.05);
            let centre = li.image.at(120, 120);
            assert!(centre > 0.5 && centre < 2.5, "frame {i}: centre {centre}");
        }
        let truth = load_truth(&out.join("truth.json")).unwrap();
        assert_eq!(truth.len(), 3);
        let t0 = Pose::from_json(&truth["frame_0000.tif"]);
        assert!(t0.distance_to(&written.true_poses[0]).1 < 1e-9);
        // Rewriting needs --force.
        let again = simulate_scan(&spec, &frames(3), &out, false, &ProgressBar::hidden());
        assert!(again.unwrap_err().to_string().contains("--force"));
    }

    #[test]
    fn truth_differs_from_nominal_by_the_configured_error_statistics() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        let mut spec = small_spec();
        // A coarse 16 × 16 detector: this test is about poses, not pixels.
        spec.setup.detector = Detector {
            cols: 16,
            rows: 16,
            pixel_mm: [30.0, 30.0],
            principal_px: [7.5, 7.5],
        };
        spec.sample = Sample::Empty;
        spec.placement = PlacementModel::isotropic(1.0, 2.0);
        spec.placement.systematic.translation_mm = nalgebra::Vector3::new(0.0, 0.0, 1.5);
        let n = 200;
        let nominal: Vec<NominalFrame> = (0..n)
            .map(|i| NominalFrame {
                pose: Pose::from_json(&PoseJson {
                    rz_ry_rx_deg: [0.0, 1.8 * i as f64, 90.0],
                    t_mm: [0.0, 0.0, 400.0],
                }),
                joints_rad: None,
                pass: None,
            })
            .collect();
        simulate_scan(&spec, &nominal, &out, false, &ProgressBar::hidden()).unwrap();
        let scan = LoadedScan::load(&out).unwrap();
        let truth = load_truth(&out.join("truth.json")).unwrap();
        let (mut t_sum, mut t_sq, mut r_sq) = (
            nalgebra::Vector3::zeros(),
            nalgebra::Vector3::zeros(),
            nalgebra::Vector3::zeros(),
        );
        for f in &scan.manifest.frames {
            let nom = Pose::from_json(f.pose.as_ref().unwrap());
            let tru = Pose::from_json(&truth[&f.file]);
            let e = nom.inverse().compose(&tru);
            let t = e.translation_mm();
            let r = e.rotation().scaled_axis().map(f64::to_degrees);
            t_sum += t;
            t_sq += t.component_mul(&t);
            r_sq += r.component_mul(&r);
        }
        let nf = n as f64;
        for a in 0..3 {
            let mean = t_sum[a] / nf;
            let sd = (t_sq[a] / nf - mean * mean).sqrt();
            let expected_mean = if a == 2 { 1.5 } else { 0.0 };
            assert!(
                (mean - expected_mean).abs() < 4.0 / nf.sqrt(),
                "axis {a}: mean {mean}"
            );
            assert!((sd - 1.0).abs() < 0.2, "axis {a}: translation sd {sd}");
            let rot_sd = (r_sq[a] / nf).sqrt();
            assert!(
                (rot_sd - 2.0).abs() < 0.4,
                "axis {a}: rotation sd {rot_sd} deg"
            );
        }
    }

    #[test]
    fn bad_poses_and_doses_are_refused_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        let mut spec = small_spec();
        let mut f = frames(2);
        f[1].pose = Pose::from_json(&PoseJson {
            rz_ry_rx_deg: [0.0, 0.0, 90.0],
            t_mm: [0.0, 0.0, -50.0],
        });
        let err = simulate_scan(&spec, &f, &out, false, &ProgressBar::hidden()).unwrap_err();
        assert!(
            err.to_string().contains("frame 1") && err.to_string().contains("behind"),
            "{err}"
        );
        spec.exposure.open_beam_counts = 0.0;
        let err =
            simulate_scan(&spec, &frames(1), &out, false, &ProgressBar::hidden()).unwrap_err();
        assert!(err.to_string().contains("dose"), "{err}");
        assert!(!out.join("scan.json").exists());
    }
}

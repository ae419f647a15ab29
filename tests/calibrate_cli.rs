//! `robct calibrate --refine sdd` end to end: a scan simulated with the detector 10 mm
//! farther away than its scan.json says (a tape-measured sdd), calibrated per frame and
//! jointly; the joint fit finds the true sdd and the poses move back to the truth.

use robct::calib::score::{interior_grid, pose_error};
use robct::calib::Camera;
use robct::geometry::Pose;
use robct::io::manifest::{load_truth, LoadedCalibration};
use std::path::Path;

mod common;
use common::{assert_success, robct};

/// Median RMS displacement (µm) of the cylinder interior between calibrated and true poses.
fn median_error_um(calibration: &Path, truth: &Path) -> f64 {
    let cal = LoadedCalibration::load(calibration).unwrap();
    let truth = load_truth(truth).unwrap();
    let camera = Camera::new(&cal.manifest.setup);
    let grid = interior_grid();
    let mut errors: Vec<f64> = cal
        .manifest
        .frames
        .iter()
        .map(|f| {
            assert_eq!(f.status, "ok", "{}", f.file);
            let t = Pose::from_json(&truth[&f.file]);
            pose_error(&camera, &grid, &Pose::from_json(&f.pose), &t).rms_displacement_mm * 1000.0
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    errors[errors.len() / 2]
}

/// Simulates `poses` (robct's pose-list JSON entries) with `scan_args` on a detector at
/// 2170 mm into `dir/scan`, then makes its scan.json say 2160 mm (a tape-measured sdd).
fn mismeasured_scan(dir: &Path, poses: &[String], scan_args: &[&str]) -> std::path::PathBuf {
    let poses_path = dir.join("poses.json");
    std::fs::write(
        &poses_path,
        format!(r#"{{"poses": [{}]}}"#, poses.join(",")),
    )
    .unwrap();
    let true_setup = dir.join("setup.json");
    std::fs::write(
        &true_setup,
        r#"{"sdd_mm": 2170.0, "detector": {"cols": 720, "rows": 720,
            "pixel_mm": [0.6, 0.6], "principal_px": [359.5, 359.5]}}"#,
    )
    .unwrap();
    let scan = dir.join("scan");
    let out = robct()
        .arg("scan")
        .args(scan_args)
        .arg("--poses")
        .arg(&poses_path)
        .arg("--setup")
        .arg(&true_setup)
        .arg("--out")
        .arg(&scan)
        .output()
        .unwrap();
    assert_success(&out);
    // The lab believes the detector is at 2160 mm.
    let manifest_path = scan.join("scan.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    manifest["setup"]["sdd_mm"] = serde_json::json!(2160.0);
    std::fs::write(&manifest_path, serde_json::to_string(&manifest).unwrap()).unwrap();
    scan
}

#[test]
fn joint_sdd_refinement_recovers_a_mismeasured_detector_distance() {
    let dir = tempfile::tempdir().unwrap();
    let poses: Vec<String> = (0..16)
        .map(|k| {
            format!(
                r#"{{"rz_ry_rx_deg": [0, {}, 90], "t_mm": [0, 0, 400]}}"#,
                k as f64 * 22.5
            )
        })
        .collect();
    let scan = mismeasured_scan(dir.path(), &poses, &["--seed", "5"]);

    let calibrate = |out: &Path, extra: &[&str]| {
        let o = robct()
            .arg("calibrate")
            .arg(&scan)
            .arg("--out")
            .arg(out)
            .args(extra)
            .output()
            .unwrap();
        assert_success(&o);
    };
    let per_frame = dir.path().join("per_frame.json");
    calibrate(&per_frame, &[]);
    let joint = dir.path().join("joint.json");
    calibrate(&joint, &["--refine", "sdd"]);

    let truth = scan.join("truth.json");
    let before = median_error_um(&per_frame, &truth);
    let after = median_error_um(&joint, &truth);
    let cal = LoadedCalibration::load(&joint).unwrap();
    let record = &cal.manifest.extra["detector_refinement"];
    eprintln!("per frame {before:.1} µm, joint {after:.1} µm; {record}");
    assert_eq!(record["applied"], serde_json::json!(true));
    assert!((cal.manifest.setup.sdd_mm - 2170.0).abs() < 3.0);
    assert_eq!(record["setup_sdd_mm"].as_f64(), Some(2160.0));
    assert!(before > 1000.0, "{before}");
    assert!(after < before / 4.0, "{after}");
    // The per-frame calibration keeps the scan's setup and has no refinement record.
    let plain = LoadedCalibration::load(&per_frame).unwrap();
    assert_eq!(plain.manifest.setup.sdd_mm, 2160.0);
    assert!(!plain.manifest.extra.contains_key("detector_refinement"));
}

/// A holder as built (spheres N(0, 0.06 mm) off CAD, 0.6 px blur) on a detector 10 mm
/// farther than scan.json says: with `--refine sdd` the holder and the sdd are refined
/// together, the true sdd is found within its standard deviation and every frame
/// calibrates to within what that standard deviation allows.
#[test]
fn a_holder_as_built_and_a_mismeasured_sdd_are_refined_together() {
    use robct::calib::score::{quantile, raw_and_aligned_um, truth_in_cad_gauge};
    use robct::holder::Holder;
    use robct::io::manifest::load_truth_holder;
    let dir = tempfile::tempdir().unwrap();
    let n = 16;
    let poses: Vec<String> = (0..n)
        .map(|k| {
            let turn = 360.0 * k as f64 / n as f64;
            let tilt = 20.0 * turn.to_radians().sin();
            format!(
                r#"{{"rz_ry_rx_deg": [0, {turn}, {}], "t_mm": [0, 0, 400]}}"#,
                90.0 + tilt
            )
        })
        .collect();
    let scan_args = [
        "--seed",
        "6",
        "--blur-px",
        "0.6",
        "--holder-error-mm",
        "0.06",
        "--holder-seed",
        "3",
    ];
    let scan = mismeasured_scan(dir.path(), &poses, &scan_args);

    let cal_path = dir.path().join("calibration.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_robct"))
        .arg("calibrate")
        .arg(&scan)
        .args(["--refine", "sdd", "--out"])
        .arg(&cal_path)
        .output()
        .unwrap();
    assert_success(&o);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("detector refined with the holder"), "{log}");
    let cal = LoadedCalibration::load(&cal_path).unwrap();
    let record = &cal.manifest.extra["detector_refinement"];
    eprintln!("{record}");
    assert_eq!(record["with_holder"], serde_json::json!(true));
    assert_eq!(record["applied"], serde_json::json!(true));
    assert!((cal.manifest.setup.sdd_mm - 2170.0).abs() < 2.0, "{record}");
    assert_eq!(
        cal.manifest.extra["holder_refinement"]["applied"],
        serde_json::json!(true)
    );

    let truth = load_truth(&scan.join("truth.json")).unwrap();
    let built: Vec<_> = load_truth_holder(&scan.join("truth.json"))
        .unwrap()
        .unwrap()
        .spheres_mm
        .iter()
        .map(|&p| nalgebra::Point3::from(p))
        .collect();
    let (calibrated, true_poses): (Vec<Pose>, Vec<Pose>) = cal
        .manifest
        .frames
        .iter()
        .filter(|f| f.is_ok())
        .map(|f| (Pose::from_json(&f.pose), Pose::from_json(&truth[&f.file])))
        .unzip();
    assert!(calibrated.len() >= n - 1, "{} of {n} ok", calibrated.len());
    let gauge = truth_in_cad_gauge(&Holder::builtin().sphere_centres(), &built, &true_poses);
    let camera = Camera::new(&cal.manifest.setup);
    let (in_gauge, _) = raw_and_aligned_um(&camera, &interior_grid(), &calibrated, &gauge);
    eprintln!(
        "in the CAD gauge: median {:.1} µm, p95 {:.1} µm",
        quantile(&in_gauge, 0.5),
        quantile(&in_gauge, 0.95)
    );
    // A relative sdd error moves every frame's depth by the same fraction of the source
    // distance: the 10 mm error left alone costs ≈ 1.8 mm; the refined sdd is known to
    // ±0.7 mm (3e-4), which bounds what remains (≈ 0.13 mm per σ).
    let sdd_std_mm = record["sdd_std_mm"].as_f64().unwrap();
    assert!((cal.manifest.setup.sdd_mm - 2170.0).abs() < 3.0 * sdd_std_mm);
    let bound_um =
        400.0 * ((cal.manifest.setup.sdd_mm - 2170.0).abs() + sdd_std_mm) / 2170.0 * 1000.0 + 30.0;
    assert!(
        quantile(&in_gauge, 0.5) <= bound_um,
        "{in_gauge:?} vs {bound_um}"
    );
}

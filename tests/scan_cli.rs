//! `robct holder` and `robct scan` end to end: the real binary on a small scene.

use robct::io::frames::FrameReader;
use robct::io::manifest::{load_truth, LoadedScan};

mod common;
use common::{assert_success, robct};

#[test]
fn holder_prints_the_helix_fit_and_writes_a_valid_stl() {
    let dir = tempfile::tempdir().unwrap();
    let stl = dir.path().join("holder.stl");
    let out = robct()
        .args(["holder", "--json", "--stl"])
        .arg(&stl)
        .output()
        .unwrap();
    assert_success(&out);
    let fit: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((fit["r_mm"].as_f64().unwrap() - 19.0).abs() < 0.1);
    assert!(fit["rms_residual_um"].as_f64().unwrap() < 200.0);
    let mesh = stl_io::read_stl(&mut std::fs::File::open(&stl).unwrap()).unwrap();
    mesh.validate().unwrap();
}

#[test]
fn scan_writes_a_directory_the_readers_accept_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("poses.json");
    std::fs::write(
        &poses,
        r#"{"poses": [
            {"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]},
            {"rz_ry_rx_deg": [0, 60, 90], "t_mm": [0, 0, 400]},
            {"rz_ry_rx_deg": [0, 120, 90], "t_mm": [0, 0, 400]}]}"#,
    )
    .unwrap();
    let setup = dir.path().join("setup.json");
    std::fs::write(
        &setup,
        r#"{"sdd_mm": 2160, "detector": {"cols": 160, "rows": 160, "pixel_mm": [0.6, 0.6],
            "principal_px": [79.5, 79.5]}}"#,
    )
    .unwrap();
    let out_dir = dir.path().join("scan");
    let run = |extra: &[&str]| {
        robct()
            .arg("scan")
            .arg("--poses")
            .arg(&poses)
            .arg("--setup")
            .arg(&setup)
            .arg("--out")
            .arg(&out_dir)
            .args(["--bin", "2", "--seed", "3"])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run(&[]);
    assert_success(&out);
    let scan = LoadedScan::load(&out_dir).unwrap();
    let d = &scan.manifest.setup.detector;
    // docs/formats.md binning: 160 → 80 columns, cx (79.5 - 0.5) / 2, pitch doubled.
    assert_eq!((d.cols, d.rows), (80, 80));
    assert!((d.principal_px[0] - 39.5).abs() < 1e-12 && (d.pixel_mm[0] - 1.2).abs() < 1e-12);
    let reader = FrameReader::new(&scan).unwrap();
    for i in 0..3 {
        let li = reader.read_frame(&scan, i).unwrap();
        assert_eq!((li.image.cols, li.image.rows), (80, 80));
    }
    assert_eq!(load_truth(&out_dir.join("truth.json")).unwrap().len(), 3);

    let refused = run(&[]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--force"));
    let dose = run(&["--force", "--dose=-1"]);
    assert!(String::from_utf8_lossy(&dose.stderr).contains("dose"));
    let phantom = run(&["--force", "--phantom", "missing.mhd"]);
    assert!(String::from_utf8_lossy(&phantom.stderr).contains("missing.mhd"));
}

#[test]
fn scan_plans_a_trajectory_and_records_the_joint_readings() {
    let dir = tempfile::tempdir().unwrap();
    let trajectory = dir.path().join("t.json");
    std::fs::write(
        &trajectory,
        r#"{"kind": "circle", "count": 3, "start_deg": 0, "range_deg": 20,
            "axis": [0, -1, 0], "isocentre_mm": [0, 0, 400]}"#,
    )
    .unwrap();
    // The built-in lab with a small detector.
    let mut lab = robct::geometry::Setup::paper();
    lab.detector = robct::geometry::Detector {
        cols: 120,
        rows: 120,
        pixel_mm: [1.8, 1.8],
        principal_px: [59.5, 59.5],
    };
    let setup = dir.path().join("setup.json");
    std::fs::write(&setup, serde_json::to_string(&lab).unwrap()).unwrap();
    let out_dir = dir.path().join("scan");
    let out = robct()
        .arg("scan")
        .arg("--trajectory")
        .arg(&trajectory)
        .arg("--setup")
        .arg(&setup)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert_success(&out);
    let scan = LoadedScan::load(&out_dir).unwrap();
    assert_eq!(scan.manifest.frames.len(), 3);
    for f in &scan.manifest.frames {
        assert_eq!(f.joints_rad.as_ref().unwrap().len(), 7);
        let t = f.pose.unwrap().t_mm;
        assert!((t[2] - 400.0).abs() < 1e-3, "{t:?}");
    }
}

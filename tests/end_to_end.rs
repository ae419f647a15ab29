//! The four subcommands end to end, file to file, through the real binary on a tiny scene
//! (a 12-projection circle): plan → scan → calibrate → reconstruct with calibrated, true
//! and nominal poses. Asserts that calibration brings the reconstruction much closer to the
//! true-pose reference than the nominal poses do, that every file written follows
//! docs/formats.md, and that the demo refuses a non-empty output folder.

use robct::geometry::Pose;
use robct::io::manifest::{load_truth, LoadedCalibration, LoadedScan};
use robct::io::{mhd, tiff};
use std::path::{Path, PathBuf};
use std::process::Command;

fn robct(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_robct"))
        .arg("--quiet")
        .args(args)
        .output()
        .expect("run robct");
    out
}

fn ok(args: &[&str]) {
    let out = robct(args);
    assert!(
        out.status.success(),
        "robct {} failed:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn assert_pose_field(v: &serde_json::Value, what: &str) {
    let a = v["rz_ry_rx_deg"]
        .as_array()
        .unwrap_or_else(|| panic!("{what}: rz_ry_rx_deg"));
    let t = v["t_mm"]
        .as_array()
        .unwrap_or_else(|| panic!("{what}: t_mm"));
    assert_eq!((a.len(), t.len()), (3, 3), "{what}");
    assert!(
        a.iter()
            .chain(t)
            .all(|x| x.as_f64().is_some_and(f64::is_finite)),
        "{what}"
    );
}

/// Writes a copy of `calibration` whose frames carry `pose_of(file)`.
fn with_poses(
    calibration: &Path,
    out: &Path,
    pose_of: impl Fn(&serde_json::Value) -> serde_json::Value,
) {
    let mut c = json(calibration);
    for f in c["frames"].as_array_mut().unwrap() {
        f["pose"] = pose_of(f);
        f["status"] = "ok".into();
    }
    std::fs::write(out, serde_json::to_string(&c).unwrap()).unwrap();
}

fn rmse(a: &[f32], b: &[f32]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    (sum / a.len() as f64).sqrt()
}

#[test]
fn plan_scan_calibrate_reconstruct_file_to_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let trajectory = d.join("trajectory.json");
    std::fs::write(
        &trajectory,
        r#"{"kind": "circle", "count": 12, "start_deg": 240}"#,
    )
    .unwrap();
    let plan = d.join("plan.json");
    ok(&[
        "plan",
        "--trajectory",
        s(&trajectory),
        "--out",
        s(&plan),
        "--preview",
        s(&d.join("plan.png")),
    ]);
    assert!(d.join("plan.png").exists());

    let scan = d.join("scan");
    ok(&[
        "scan",
        "--plan",
        s(&plan),
        "--out",
        s(&scan),
        "--seed",
        "3",
        "--error-mm",
        "0.7",
        "--error-deg",
        "0.7",
    ]);

    // scan/ as docs/formats.md describes it.
    let manifest = json(&scan.join("scan.json"));
    assert_eq!(manifest["values"], "counts");
    for key in ["sdd_mm", "detector"] {
        assert!(manifest["setup"].get(key).is_some(), "setup.{key}");
    }
    let frames = manifest["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 12);
    let loaded = LoadedScan::load(&scan).unwrap();
    let d_ = loaded.manifest.setup.detector;
    for (i, f) in frames.iter().enumerate() {
        let file = f["file"].as_str().unwrap();
        assert_eq!(file, format!("frame_{i:04}.tif"));
        assert_pose_field(&f["pose"], file);
        assert_eq!(f["joints_rad"].as_array().unwrap().len(), 7);
        let img = tiff::read_tiff(&scan.join(file)).unwrap();
        assert_eq!((img.cols, img.rows), (d_.cols, d_.rows));
        assert!(
            img.data
                .iter()
                .all(|v| v.fract() == 0.0 && (0.0..=65535.0).contains(v)),
            "u16 counts"
        );
    }
    for extra in ["flat", "dark"] {
        let name = manifest[extra].as_str().unwrap();
        assert!(scan.join(name).exists(), "{name}");
    }
    let truth = load_truth(&scan.join("truth.json")).unwrap();
    assert_eq!(truth.len(), 12);

    // Calibrate (with both exports).
    let calibration = d.join("calibration.json");
    ok(&[
        "calibrate",
        s(&scan),
        "--out",
        s(&calibration),
        "--overlays",
        s(&d.join("overlays")),
        "--export",
        "astra",
        s(&d.join("vectors.txt")),
        "--export",
        "rtk",
        s(&d.join("geometry.xml")),
    ]);
    let cal = json(&calibration);
    let scan_ref = cal["scan"].as_str().unwrap();
    assert_eq!(
        std::fs::canonicalize(d.join(scan_ref)).unwrap(),
        std::fs::canonicalize(scan.join("scan.json")).unwrap()
    );
    for f in cal["frames"].as_array().unwrap() {
        assert_eq!(f["status"], "ok", "{f}");
        assert_pose_field(&f["pose"], "pose");
        assert_pose_field(&f["nominal"], "nominal");
        assert!(f["circles_detected"].as_u64().unwrap() >= f["spheres_matched"].as_u64().unwrap());
        assert!(f["rms_reprojection_px"].as_f64().unwrap() < 0.3);
    }
    assert_eq!(std::fs::read_dir(d.join("overlays")).unwrap().count(), 12);
    let astra = std::fs::read_to_string(d.join("vectors.txt")).unwrap();
    let rows: Vec<&str> = astra
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(rows.len(), 12);
    assert!(rows.iter().all(|r| r.split_whitespace().count() == 12));
    assert!(std::fs::read_to_string(d.join("geometry.xml"))
        .unwrap()
        .contains("Projection"));

    // Calibrated poses are close to the truth, nominal ones are not.
    let loaded_cal = LoadedCalibration::load(&calibration).unwrap();
    for f in &loaded_cal.manifest.frames {
        let t = Pose::from_json(&truth[&f.file]);
        let (_, dist_mm) = Pose::from_json(&f.pose).distance_to(&t);
        assert!(
            dist_mm < 0.05,
            "{}: calibrated pose {dist_mm} mm from the truth",
            f.file
        );
    }

    // Reconstruct three ways from the same frames.
    let variants: [(&str, PathBuf); 3] = [
        ("calibrated", calibration.clone()),
        ("reference", d.join("poses_true.json")),
        ("nominal", d.join("poses_nominal.json")),
    ];
    with_poses(&calibration, &variants[1].1, |f| {
        serde_json::to_value(truth[f["file"].as_str().unwrap()]).unwrap()
    });
    with_poses(&calibration, &variants[2].1, |f| f["nominal"].clone());
    let mut volumes = Vec::new();
    for (name, poses) in &variants {
        let out = d.join(format!("vol_{name}.raw"));
        ok(&[
            "reconstruct",
            "--calibration",
            s(poses),
            "--out",
            s(&out),
            "--size",
            "48,48,64",
            "--voxel-mm",
            "0.9",
            "--iterations",
            "12",
            "--bin",
            "4",
        ]);
        let header = std::fs::read_to_string(out.with_extension("mhd")).unwrap();
        for key in [
            "ObjectType = Image",
            "NDims = 3",
            "DimSize = 48 48 64",
            "ElementSpacing = 0.9 0.9 0.9",
            "ElementType = MET_FLOAT",
            "ElementDataFile = ",
        ] {
            assert!(
                header.contains(key),
                "{name}: vol.mhd lacks {key}:\n{header}"
            );
        }
        let offset = -(48.0 - 1.0) / 2.0 * 0.9;
        assert!(
            header.contains(&format!(
                "Offset = {offset} {offset} {}",
                -(64.0 - 1.0) / 2.0 * 0.9
            )),
            "{header}"
        );
        assert_eq!(std::fs::metadata(&out).unwrap().len(), 48 * 48 * 64 * 4);
        for plane in ["xy", "xz", "yz"] {
            assert!(d.join(format!("vol_{name}_{plane}.png")).exists());
        }
        volumes.push(mhd::read_volume(&out).unwrap());
    }
    let (calibrated, reference, nominal) = (&volumes[0], &volumes[1], &volumes[2]);
    let e_cal = rmse(&calibrated.data, &reference.data);
    let e_nom = rmse(&nominal.data, &reference.data);
    assert!(
        e_cal * 4.0 < e_nom,
        "calibrated {e_cal} vs nominal {e_nom} (RMSE to the true-pose reconstruction)"
    );
}

#[test]
fn demo_refuses_a_non_empty_output_folder() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("keep.txt"), "mine").unwrap();
    let out = robct(&["demo", "--out", s(dir.path())]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--force") && err.contains(s(dir.path())),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("keep.txt")).unwrap(),
        "mine"
    );
}

#[test]
fn demo_table_and_report_agree_with_the_files_it_writes() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    ok(&[
        "demo",
        "--out",
        s(&out_dir),
        "--projections",
        "12",
        "--seed",
        "5",
    ]);
    // Nothing half-finished is left beside the result.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["demo".to_string()]);
    let metrics = json(&out_dir.join("metrics.json"));
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    let phantom = mhd::read_volume(&out_dir.join("phantom.raw")).unwrap();
    let mask = robct::eval::cylinder_mask(
        &phantom.grid,
        metrics["mask"]["radius_mm"].as_f64().unwrap(),
        metrics["mask"]["height_mm"].as_f64().unwrap(),
    );
    let rows = metrics["rows"].as_array().unwrap();
    // Three pose sets, each by the default and by plain CG.
    assert_eq!(rows.len(), 6);
    for row in rows {
        let name = row["name"].as_str().unwrap();
        let volume = mhd::read_volume(&out_dir.join(row["volume_file"].as_str().unwrap())).unwrap();
        let scores = robct::eval::compare(&volume, &phantom, &mask);
        let psnr = row["psnr_db"].as_f64().unwrap();
        assert!(
            (scores.psnr_db - psnr).abs() < 1e-9,
            "{name}: {} vs {psnr}",
            scores.psnr_db
        );
        assert!((scores.rmse - row["rmse_per_mm"].as_f64().unwrap()).abs() < 1e-12);
        assert!((scores.ssim - row["ssim"].as_f64().unwrap()).abs() < 1e-9);
        let line = format!(
            "| {name} | {} | {} | {:.5} | {psnr:.2} | {:.4} |",
            row["method"].as_str().unwrap(),
            row["poses"].as_str().unwrap(),
            scores.rmse,
            scores.ssim
        );
        assert!(report.contains(&line), "report.md lacks {line}");
    }
    for picture in ["figure_slices.png", "plan.png", "calibration.png"] {
        assert!(out_dir.join(picture).exists(), "{picture}");
    }
}

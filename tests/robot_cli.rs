//! `robct robot calibrate` end to end through the real binary: a simulated robot with a
//! kinematic error is scanned along a calibration trajectory, the scan is calibrated, the
//! robot is calibrated from it, and a new circle planned with the corrected setup lands
//! where the plan says (judged against truth.json, which the binary never reads).

use robct::geometry::Pose;
use robct::io::manifest::{load_truth, LoadedCalibration, LoadedScan};
use std::path::Path;

mod common;
use common::{assert_success, robct};

fn run(args: &[&str]) -> std::process::Output {
    let out = robct().args(args).output().unwrap();
    assert_success(&out);
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Median distance (mm) between each frame's nominal pose in scan.json and its true pose.
fn nominal_error_mm(scan: &Path) -> f64 {
    let truth = load_truth(&scan.join("truth.json")).unwrap();
    let loaded = LoadedScan::load(&scan.join("scan.json")).unwrap();
    let mut errors: Vec<f64> = loaded
        .manifest
        .frames
        .iter()
        .map(|f| {
            let nominal = Pose::from_json(f.pose.as_ref().unwrap());
            nominal.distance_to(&Pose::from_json(&truth[&f.file])).1
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    errors[errors.len() / 2]
}

/// Plans `trajectory` (with `setup`, if given) and scans it with the same simulated robot
/// (repeatability-level placement noise unless `extra` says otherwise).
fn plan_and_scan(dir: &Path, name: &str, trajectory: &str, setup: Option<&Path>, extra: &[&str]) {
    let t = dir.join(format!("{name}_trajectory.json"));
    std::fs::write(&t, trajectory).unwrap();
    let plan = dir.join(format!("{name}_plan.json"));
    let mut args = vec![
        "plan",
        "--trajectory",
        s(&t),
        "--out",
        s(&plan),
        "--skip-unreachable",
    ];
    if let Some(setup) = setup {
        args.extend(["--setup", s(setup)]);
    }
    run(&args);
    let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/setup.json");
    let scan = dir.join(name);
    let seed = name.len().to_string();
    let mut args = vec![
        "scan",
        "--plan",
        s(&plan),
        "--out",
        s(&scan),
        "--phantom",
        "none",
        "--kinematic-error",
        "1",
        "--robot-seed",
        "2",
        "--true-setup",
        s(&lab),
        "--seed",
        &seed,
    ];
    if !extra.contains(&"--error-mm") {
        args.extend(["--error-mm", "0.04", "--error-deg", "0.01"]);
    }
    args.extend(extra);
    run(&args);
}

/// Median calibrated-pose error (mm), frames ok, and median distance from the nominal pose
/// to the calibrated one (what calibrate had to bridge), of a calibrated scan.
fn calibrated(scan: &Path, calibration: &Path) -> (f64, usize, f64) {
    let truth = load_truth(&scan.join("truth.json")).unwrap();
    let cal = LoadedCalibration::load(calibration).unwrap();
    let (mut errors, mut searched) = (Vec::new(), Vec::new());
    for f in cal.manifest.frames.iter().filter(|f| f.is_ok()) {
        let pose = Pose::from_json(&f.pose);
        errors.push(pose.distance_to(&Pose::from_json(&truth[&f.file])).1);
        searched.push(
            pose.distance_to(&Pose::from_json(f.nominal.as_ref().unwrap()))
                .1,
        );
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let ok = errors.len();
    (median(&mut errors), ok, median(&mut searched))
}

#[test]
fn the_x_ray_calibrates_the_robot_and_the_next_plan_lands_where_it_says() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    plan_and_scan(
        d,
        "calib",
        r#"{"kind": "calibration", "count": 24}"#,
        None,
        &[],
    );
    let truth_text = std::fs::read_to_string(d.join("calib/truth.json")).unwrap();
    assert!(truth_text.contains("\"robot_kinematic_error\""));
    // Every planned view is a frame; the kinematic-error record is not.
    let frames = LoadedScan::load(&d.join("calib/scan.json"))
        .unwrap()
        .manifest
        .frames
        .len();
    assert!(frames >= 20, "{frames} of 24 views planned");
    assert_eq!(
        load_truth(&d.join("calib/truth.json")).unwrap().len(),
        frames
    );
    let uncorrected_mm = nominal_error_mm(&d.join("calib"));

    let cal = d.join("calibration.json");
    run(&["calibrate", s(&d.join("calib")), "--out", s(&cal)]);
    let corrected = d.join("setup_calibrated.json");
    let report = d.join("report.json");
    let out = run(&[
        "robot",
        "calibrate",
        s(&cal),
        "--out",
        s(&corrected),
        "--report",
        s(&report),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(
        stdout.contains("joint 1 zero offset")
            && stdout.contains("before")
            && stdout.contains("after")
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(report["parameters"].as_array().unwrap().len(), 54);
    let setup: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&corrected).unwrap()).unwrap();
    assert_eq!(
        setup["robot"]["joint_corrections"]
            .as_array()
            .unwrap()
            .len(),
        7
    );

    // A new trajectory, planned with the corrected setup: the nominal poses are right.
    let circle = r#"{"kind": "circle", "count": 12, "start_deg": 240}"#;
    plan_and_scan(
        d,
        "circle_corrected",
        circle,
        Some(&corrected),
        &["--bin", "4"],
    );
    plan_and_scan(d, "circle_nominal", circle, None, &["--bin", "4"]);
    let before = nominal_error_mm(&d.join("circle_nominal"));
    let after = nominal_error_mm(&d.join("circle_corrected"));
    eprintln!("nominal pose error: calibration scan {uncorrected_mm:.3} mm; new circle {before:.3} mm uncorrected, {after:.3} mm corrected");
    assert!(
        before >= 0.8 && uncorrected_mm >= 0.8,
        "{before} {uncorrected_mm}"
    );
    assert!(after <= 0.15, "{after}");

    // The hard case (dose 3000, 2 mm / 2° placement errors on top): calibrate has less to
    // bridge with the corrected setup and calibrates at least as well.
    let hard = ["--dose", "3000", "--error-mm", "2", "--error-deg", "2"];
    let mut results = Vec::new();
    for (name, setup) in [
        ("hard_nominal", None),
        ("hard_corrected", Some(corrected.as_path())),
    ] {
        plan_and_scan(d, name, circle, setup, &hard);
        let cal = d.join(format!("{name}.json"));
        let out = robct()
            .args(["calibrate", s(&d.join(name)), "--out", s(&cal)])
            .output()
            .unwrap();
        assert!(
            out.status.code().is_some_and(|c| c <= 1),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        results.push(calibrated(&d.join(name), &cal));
    }
    let [(e_nom, ok_nom, bridged_nom), (e_cor, ok_cor, bridged_cor)] = [results[0], results[1]];
    eprintln!(
        "hard case: uncorrected {ok_nom}/12 ok, median {:.1} µm, bridged {bridged_nom:.2} mm; corrected {ok_cor}/12 ok, median {:.1} µm, bridged {bridged_cor:.2} mm",
        e_nom * 1e3,
        e_cor * 1e3
    );
    assert!(ok_cor >= ok_nom);
    assert!(e_cor <= (1.5 * e_nom).max(0.02), "{e_cor} vs {e_nom}");

    // Bad input: an output onto an input is refused; a missing file is named.
    let refused = robct()
        .args(["robot", "calibrate", s(&cal), "--out", s(&cal)])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("destroy the input"));
    let missing = d.join("missing.json");
    let out = robct()
        .args([
            "robot",
            "calibrate",
            s(&missing),
            "--out",
            s(&d.join("x.json")),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.json"));
    assert!(!d.join("x.json").exists());
}

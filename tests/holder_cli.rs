//! The holder as built, end to end through the binary: a 24-frame tilted circle of a
//! holder whose spheres sit N(0, 0.06 mm) per axis off their CAD positions, rendered with
//! a 0.6 px detector blur at dose 20000 with the walnut inside, calibrated with the
//! default command and the CAD holder. Then the holder it wrote calibrates a 3-frame scan
//! that is too short to refine the holder itself.

use robct::calib::score::{
    interior_grid, quantile, raw_and_aligned_um, similarity_fit, truth_in_cad_gauge,
};
use robct::calib::Camera;
use robct::geometry::Pose;
use robct::holder::Holder;
use robct::io::manifest::{load_truth, load_truth_holder, LoadedCalibration};
use std::path::Path;

mod common;
use common::{assert_success, robct};

/// The binary without --quiet: the calibration summary is what the test reads.
fn robct_loud() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_robct"))
}

/// Poses of a circle about the holder axis with the axis tilted ±20° over the turn.
fn tilted_circle(path: &Path, n: usize, first_deg: f64) {
    let poses: Vec<String> = (0..n)
        .map(|k| {
            let turn = first_deg + 360.0 * k as f64 / n as f64;
            let tilt = 20.0 * turn.to_radians().sin();
            format!(
                r#"{{"rz_ry_rx_deg": [0, {turn}, {}], "t_mm": [0, 0, 400]}}"#,
                90.0 + tilt
            )
        })
        .collect();
    std::fs::write(path, format!(r#"{{"poses": [{}]}}"#, poses.join(","))).unwrap();
}

fn scan(dir: &Path, name: &str, n: usize, first_deg: f64, seed: &str) -> std::path::PathBuf {
    let poses = dir.join(format!("{name}.json"));
    tilted_circle(&poses, n, first_deg);
    let out = dir.join(name);
    let o = robct()
        .args([
            "scan",
            "--holder-error-mm",
            "0.06",
            "--holder-seed",
            "3",
            "--blur-px",
            "0.6",
        ])
        .args(["--seed", seed, "--poses"])
        .arg(&poses)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_success(&o);
    out
}

/// Per-frame errors (µm) of the ok frames: raw, aligned, and against the truth in the
/// frame the CAD model pins; and the number of ok frames.
fn scores(calibration: &Path, scan: &Path) -> (Vec<f64>, Vec<f64>, Vec<f64>, usize) {
    let cal = LoadedCalibration::load(calibration).unwrap();
    let truth = load_truth(&scan.join("truth.json")).unwrap();
    let built: Vec<_> = load_truth_holder(&scan.join("truth.json"))
        .unwrap()
        .expect("the scan simulated a holder as built")
        .spheres_mm
        .iter()
        .map(|&p| nalgebra::Point3::from(p))
        .collect();
    let camera = Camera::new(&cal.manifest.setup);
    let (cal_poses, true_poses): (Vec<Pose>, Vec<Pose>) = cal
        .manifest
        .frames
        .iter()
        .filter(|f| f.is_ok())
        .map(|f| (Pose::from_json(&f.pose), Pose::from_json(&truth[&f.file])))
        .unzip();
    let grid = interior_grid();
    let (raw, aligned) = raw_and_aligned_um(&camera, &grid, &cal_poses, &true_poses);
    let gauge = truth_in_cad_gauge(&Holder::builtin().sphere_centres(), &built, &true_poses);
    let (in_gauge, _) = raw_and_aligned_um(&camera, &grid, &cal_poses, &gauge);
    (raw, aligned, in_gauge, cal_poses.len())
}

#[test]
fn a_holder_as_built_is_refined_by_default_and_reused_on_a_short_scan() {
    let dir = tempfile::tempdir().unwrap();
    let long = scan(dir.path(), "long", 24, 0.0, "3");
    let cal = dir.path().join("calibration.json");
    let o = robct_loud()
        .arg("calibrate")
        .arg(&long)
        .arg("--out")
        .arg(&cal)
        .output()
        .unwrap();
    assert_success(&o);
    let log = String::from_utf8_lossy(&o.stderr);
    eprintln!("{log}");
    assert!(log.contains("differs from its CAD model"), "{log}");
    assert!(log.contains("largest displacements: sphere"), "{log}");
    let (raw, aligned, in_gauge, ok) = scores(&cal, &long);
    let q = |v: &[f64], p: f64| quantile(v, p);
    eprintln!(
        "24 frames: {ok} ok; raw {:.1} / {:.1} µm, aligned {:.1} / {:.1} µm, in the CAD gauge {:.1} / {:.1} µm (median / p95)",
        q(&raw, 0.5), q(&raw, 0.95), q(&aligned, 0.5), q(&aligned, 0.95), q(&in_gauge, 0.5), q(&in_gauge, 0.95)
    );
    assert!(ok >= 23, "{ok} of 24 ok");
    // Against what the views can know (the truth in the frame the CAD model pins): the
    // same scan calibrated with the true spheres gives 9.3 / 23.3 µm. The rest of the raw
    // error is the CAD model's own scale error (8.3e-4 for this holder, 2.3 σ), which
    // every pose inherits along its ray (see README "Your holder as built").
    assert!(
        q(&in_gauge, 0.5) <= 15.0 && q(&in_gauge, 0.95) <= 35.0,
        "{in_gauge:?}"
    );

    // The refined spheres land on the true ones as the CAD frame sees them.
    let as_built_path = dir.path().join("holder_as_built.json");
    let as_built = Holder::load(&as_built_path).unwrap();
    assert!(as_built
        .source_scan
        .as_deref()
        .is_some_and(|s| s.ends_with("scan.json")));
    let truth_holder = load_truth_holder(&long.join("truth.json"))
        .unwrap()
        .unwrap();
    let cad: Vec<_> = Holder::builtin()
        .spheres_mm
        .iter()
        .map(|&p| nalgebra::Vector3::from(p))
        .collect();
    let built: Vec<_> = truth_holder
        .spheres_mm
        .iter()
        .map(|&p| nalgebra::Vector3::from(p))
        .collect();
    let (scale, s) = similarity_fit(&cad, &built, true);
    let errors_um: Vec<f64> = as_built
        .spheres_mm
        .iter()
        .zip(&built)
        .map(|(p, b)| {
            let expected = s.inverse().apply(&nalgebra::Point3::from(*b)).coords / scale;
            (nalgebra::Vector3::from(*p) - expected).norm() * 1000.0
        })
        .collect();
    eprintln!(
        "refined spheres vs truth in the CAD frame: median {:.1} µm, max {:.1} µm",
        q(&errors_um, 0.5),
        q(&errors_um, 1.0)
    );
    assert!(
        q(&errors_um, 0.5) <= 4.0 && q(&errors_um, 1.0) <= 12.0,
        "{errors_um:?}"
    );
    let cal_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(cal_json["holder"], "holder_as_built.json");
    assert_eq!(cal_json["holder_refinement"]["applied"], true);
    // The record names the file relative to calibration.json, so it stays true when the
    // folder moves (the demo writes in a staging folder that it then renames).
    assert_eq!(
        cal_json["holder_refinement"]["holder_as_built"],
        "holder_as_built.json"
    );

    // robct holder --compare lists every sphere's displacement.
    let o = robct()
        .args(["holder", "--compare", "assets/holder.json"])
        .arg(&as_built_path)
        .output()
        .unwrap();
    assert_success(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        text.lines()
            .filter(|l| l.trim_start().starts_with(char::is_numeric))
            .count(),
        50,
        "{text}"
    );
    assert!(text.contains("median"), "{text}");

    // A 3-frame scan of the same holder cannot refine it, says so, and fails the gate
    // with the CAD model; with the holder as built it calibrates.
    let short = scan(dir.path(), "short", 3, 10.0, "4");
    let cal_short = dir.path().join("short_cad.json");
    let o = robct_loud()
        .arg("calibrate")
        .arg(&short)
        .arg("--out")
        .arg(&cal_short)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(
        log.contains("holder not refined") && log.contains("too short"),
        "{log}"
    );
    assert!(log.contains("probably differs from its CAD model"), "{log}");
    let cal_reused = dir.path().join("short_as_built.json");
    let o = robct()
        .arg("calibrate")
        .arg(&short)
        .arg("--holder")
        .arg(&as_built_path)
        .arg("--out")
        .arg(&cal_reused)
        .output()
        .unwrap();
    assert_success(&o);
    let (_, _, in_gauge, ok) = scores(&cal_reused, &short);
    eprintln!(
        "3 frames with the holder as built: {ok} ok, in the CAD gauge {:?} µm",
        in_gauge
    );
    assert_eq!(ok, 3);
    assert!(q(&in_gauge, 1.0) <= 40.0, "{in_gauge:?}");
}

//! `robct reconstruct` end to end on a small simulated scan of a ball (exact line
//! integrals written as f32 TIFF frames), and its refusals of bad input.

mod common;

use robct::geometry::Image;
use robct::geometry::{BeamKind, ProjectionGeometry, Setup};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::Command;

const FRAMES: usize = 8;
const DETECTOR_PX: usize = 24;
const BALL_RADIUS_MM: f64 = 5.0;
const BALL_ATTENUATION: f64 = 0.02;

fn setup_json() -> serde_json::Value {
    json!({"sdd_mm": 2160.0, "detector": {"cols": DETECTOR_PX, "rows": DETECTOR_PX,
           "pixel_mm": [5.4, 5.4], "principal_px": [11.5, 11.5]}})
}

/// Writes scan/ (frames, scan.json) and calibration.json into `dir`; frame 3 is marked
/// failed. Returns the calibration path.
fn write_scene(dir: &Path) -> PathBuf {
    let setup: Setup = serde_json::from_value(setup_json()).unwrap();
    let scan_dir = dir.join("scan");
    std::fs::create_dir_all(&scan_dir).unwrap();
    let mut scan_frames = Vec::new();
    let mut calib_frames = Vec::new();
    for i in 0..FRAMES {
        let pose =
            robct::recon::circular_pose(i as f64 * std::f64::consts::TAU / FRAMES as f64, 400.0);
        let g = ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone);
        let mut image = Image::zeros(DETECTOR_PX, DETECTOR_PX);
        for row in 0..DETECTOR_PX {
            for col in 0..DETECTOR_PX {
                let (start, dir) = g.ray(col as f64, row as f64);
                let to_centre = -start.coords;
                let miss2 = (to_centre - dir * to_centre.dot(&dir)).norm_squared();
                let chord = 2.0 * (BALL_RADIUS_MM.powi(2) - miss2).max(0.0).sqrt();
                image.data[row * DETECTOR_PX + col] = (BALL_ATTENUATION * chord) as f32;
            }
        }
        let file = format!("frame_{i:04}.tif");
        robct::io::tiff::write_tiff_f32(&scan_dir.join(&file), &image).unwrap();
        let pose_json = serde_json::to_value(pose.to_json()).unwrap();
        scan_frames.push(json!({"file": file, "pose": pose_json}));
        let status = if i == 3 {
            "failed: too few spheres"
        } else {
            "ok"
        };
        calib_frames.push(json!({"file": file, "status": status, "pose": pose_json}));
    }
    let scan = json!({"setup": setup_json(), "holder": "holder.json", "values": "line_integral",
                      "frames": scan_frames});
    std::fs::write(scan_dir.join("scan.json"), scan.to_string()).unwrap();
    let calibration = json!({"setup": setup_json(), "holder": "holder.json",
                             "scan": "scan/scan.json", "frames": calib_frames});
    let path = dir.join("calibration.json");
    std::fs::write(&path, calibration.to_string()).unwrap();
    path
}

fn reconstruct(calibration: &Path, out: &Path, size: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_robct"))
        .args([
            "reconstruct",
            "--quiet",
            "--iterations",
            "8",
            "--voxel-mm",
            "1.0",
        ])
        .arg("--size")
        .arg(size)
        .arg("--calibration")
        .arg(calibration)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn reconstructs_a_ball_and_writes_volume_and_previews() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let out = dir.path().join("vol.raw");
    let result = reconstruct(&calibration, &out, "16");
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    assert!(stderr.contains("skipping 1 of 8"), "{stderr}");
    let volume = robct::io::mhd::read_volume(&dir.path().join("vol.mhd")).unwrap();
    assert_eq!(volume.grid.size, [16, 16, 16]);
    for name in ["vol_xy.png", "vol_xz.png", "vol_yz.png"] {
        assert!(dir.path().join(name).exists(), "{name} missing");
    }
    // Inside the ball (radius 5 mm) the attenuation is 0.02 per mm; well outside it is 0.
    let g = volume.grid;
    let value_at = |i, j, k| volume.data[g.index(i, j, k)];
    let centre = (value_at(7, 7, 7) + value_at(8, 8, 8)) / 2.0;
    assert!((centre - 0.02).abs() < 0.004, "centre {centre}");
    assert!(
        value_at(0, 0, 8).abs() < 0.004,
        "corner {}",
        value_at(0, 0, 8)
    );
}

/// Runs a broken scene and checks: failure, the message names `expected`, no vol.raw.
fn assert_refused(dir: &Path, calibration: &Path, size: &str, expected: &str) {
    let out = dir.join("vol.raw");
    let result = reconstruct(calibration, &out, size);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "accepted; stderr: {stderr}");
    assert!(
        stderr.contains(expected),
        "message lacks {expected:?}: {stderr}"
    );
    assert!(!out.exists(), "partial vol.raw left behind");
    assert!(!dir.join("vol.mhd").exists());
}

/// Runs a scene with one unusable frame: that frame alone fails (named, exit status 1) and
/// the volume of the others is written.
fn assert_frame_skipped(dir: &Path, calibration: &Path, frame: &str) {
    let result = reconstruct(calibration, &dir.join("vol.raw"), "16");
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(frame), "message lacks {frame:?}: {stderr}");
    assert!(dir.join("vol.mhd").exists() && dir.join("vol.raw").exists());
}

#[test]
fn refuses_bad_input_naming_the_culprit() {
    // Missing frame file: fails only itself.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    std::fs::remove_file(dir.path().join("scan/frame_0005.tif")).unwrap();
    assert_frame_skipped(dir.path(), &calibration, "frame_0005.tif");

    // A frame of the wrong size.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let small = Image::zeros(10, 12);
    robct::io::tiff::write_tiff_f32(&dir.path().join("scan/frame_0002.tif"), &small).unwrap();
    assert_frame_skipped(dir.path(), &calibration, "frame_0002.tif");

    // A NaN pixel.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let mut nan = Image::zeros(DETECTOR_PX, DETECTOR_PX);
    nan.data[40] = f32::NAN;
    robct::io::tiff::write_tiff_f32(&dir.path().join("scan/frame_0001.tif"), &nan).unwrap();
    assert_frame_skipped(dir.path(), &calibration, "frame_0001.tif");

    // An unknown `values` kind.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let scan_path = dir.path().join("scan/scan.json");
    let text = std::fs::read_to_string(&scan_path).unwrap();
    std::fs::write(&scan_path, text.replace("line_integral", "photons")).unwrap();
    assert_refused(dir.path(), &calibration, "16", "values");

    // An empty frame list.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let empty = json!({"setup": setup_json(), "holder": "holder.json",
                       "scan": "scan/scan.json", "frames": []});
    std::fs::write(&calibration, empty.to_string()).unwrap();
    assert_refused(dir.path(), &calibration, "16", "frames");

    // A volume larger than the memory.
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    assert_refused(dir.path(), &calibration, "6000", "available");
}

/// vol.json of a reconstruction written into `dir`.
fn read_sidecar(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("vol.json")).unwrap()).unwrap()
}

fn reconstruct_with(calibration: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_robct"))
        .args([
            "reconstruct",
            "--quiet",
            "--voxel-mm",
            "1.0",
            "--size",
            "16",
        ])
        .arg("--calibration")
        .arg(calibration)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn bad_solver_flags_are_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let out = dir.path().join("vol.raw");
    for (extra, flag) in [
        (&["--solver", "cg", "--lambda", "-1"][..], "--lambda"),
        (&["--solver", "cg", "--gamma", "-0.5"][..], "--gamma"),
        (&["--iterations", "0"][..], "--iterations"),
        (&["--iterations", "-3"][..], "--iterations"),
        (&["--tv-weight", "-2"][..], "--tv-weight"),
        (&["--lambda", "1"][..], "--lambda"),
        (&["--weights", "counts"][..], "--weights"),
    ] {
        let result = reconstruct_with(&calibration, &out, extra);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "{extra:?} accepted: {stderr}");
        assert!(
            stderr.contains(flag),
            "{extra:?}: message lacks {flag}: {stderr}"
        );
        assert!(!out.exists(), "{extra:?}: partial vol.raw left behind");
    }
}

#[test]
fn counts_scans_are_weighted_by_default_and_the_choice_is_recorded() {
    // The ball scene as counts: I = 4000 exp(-p) over a dark of 100 (noise-free).
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let scan_dir = dir.path().join("scan");
    for i in 0..FRAMES {
        let path = scan_dir.join(format!("frame_{i:04}.tif"));
        let line = robct::io::tiff::read_tiff(&path).unwrap();
        let mut counts = line.clone();
        for v in &mut counts.data {
            *v = (100.0 + 4000.0 * (-*v).exp()).round();
        }
        robct::io::tiff::write_tiff_u16(&path, &counts).unwrap();
    }
    for (name, value) in [("flat.tif", 4100.0), ("dark.tif", 100.0)] {
        let image = Image::filled(DETECTOR_PX, DETECTOR_PX, value);
        robct::io::tiff::write_tiff_u16(&scan_dir.join(name), &image).unwrap();
    }
    let scan_path = scan_dir.join("scan.json");
    let mut scan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scan_path).unwrap()).unwrap();
    scan["values"] = json!("counts");
    scan["flat"] = json!("flat.tif");
    scan["dark"] = json!("dark.tif");
    std::fs::write(&scan_path, scan.to_string()).unwrap();
    let out = dir.path().join("vol.raw");
    for (extra, weights) in [(&[][..], "counts"), (&["--weights", "none"][..], "none")] {
        let result = reconstruct_with(&calibration, &out, extra);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(result.status.success(), "{stderr}");
        let sidecar = read_sidecar(dir.path());
        assert_eq!(sidecar["method"], "tv", "{sidecar}");
        assert_eq!(sidecar["weights"], weights, "{sidecar}");
        assert!(
            sidecar["parameters"]["mu"].as_f64().unwrap() > 0.0,
            "{sidecar}"
        );
        assert!(!sidecar["reasons"].as_array().unwrap().is_empty());
        let volume = robct::io::mhd::read_volume(&dir.path().join("vol.mhd")).unwrap();
        let g = volume.grid;
        let centre = (volume.data[g.index(7, 7, 7)] + volume.data[g.index(8, 8, 8)]) / 2.0;
        assert!((centre - 0.02).abs() < 0.004, "{weights}: centre {centre}");
    }
}

/// The default reconstruction's peak memory is what `robct reconstruct` estimates (the
/// estimate its refusal of too-large volumes uses), and does not grow with threads.
#[test]
fn peak_memory_matches_the_estimate_and_not_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = write_scene(dir.path());
    let out = dir.path().join("vol.raw");
    let mut peaks = Vec::new();
    for threads in ["1", "4"] {
        // 160³ voxels: the solver's volumes (≈ 0.25 GB) dwarf the process's own memory.
        let result = Command::new(env!("CARGO_BIN_EXE_robct"))
            .args([
                "reconstruct",
                "--quiet",
                "--iterations",
                "2",
                "--voxel-mm",
                "0.2",
            ])
            .args(["--size", "160", "--threads", threads, "--calibration"])
            .arg(&calibration)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(result.status.success(), "{stderr}");
        let sidecar = read_sidecar(dir.path());
        assert_eq!(sidecar["method"], "tv", "{sidecar}");
        let estimated = sidecar["memory_mb"]["estimated"].as_f64().unwrap();
        let Some(peak) = sidecar["memory_mb"]["peak_resident"].as_f64() else {
            common::say_skipped("this system does not report peak resident memory");
            return;
        };
        eprintln!("threads {threads}: estimated {estimated:.1} MB, peak {peak:.1} MB");
        // The estimate counts the solver and projector; the process adds its code, the
        // frames and thread stacks (a few tens of MB).
        assert!(
            peak <= estimated + 40.0,
            "peak {peak} MB over estimate {estimated} MB"
        );
        assert!(
            peak >= 0.8 * estimated,
            "peak {peak} MB far under estimate {estimated} MB"
        );
        peaks.push(peak);
    }
    assert!(
        peaks[1] <= 1.1 * peaks[0],
        "4 threads {} MB vs 1 thread {} MB",
        peaks[1],
        peaks[0]
    );
}

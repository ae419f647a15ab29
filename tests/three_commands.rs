//! The three commands robct is known by, exactly as the README gives them, in an empty
//! folder holding only circle.json:
//!
//! ```text
//! robct scan --trajectory circle.json
//! robct calibrate frames/
//! robct reconstruct --out vol.raw
//! ```
//!
//! and the volume they produce: the documented size and voxel, and a reconstruction of the
//! simulated walnut that correlates with the analytic phantom (never voxels of the
//! projector that reconstructs it).

use robct::geometry::{Pose, VolumeGrid};
use robct::io::manifest::LoadedCalibration;
use robct::sim::AnalyticPhantom;
use std::path::Path;
use std::process::{Command, Output};

/// Runs `robct ARGS…` in `dir` as a user would (no extra flags), asserting success.
fn run_in(dir: &Path, args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_robct"))
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "robct {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Pearson correlation of `a` and `b` over the indices `mask` keeps.
fn correlation(a: &[f32], b: &[f32], mask: &[bool]) -> f64 {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|((&x, &y), _)| (x as f64, y as f64))
        .collect();
    let n = pairs.len() as f64;
    let (mx, my) = pairs
        .iter()
        .fold((0.0, 0.0), |(sx, sy), (x, y)| (sx + x / n, sy + y / n));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (x, y) in &pairs {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx).powi(2);
        syy += (y - my).powi(2);
    }
    sxy / (sxx * syy).sqrt()
}

#[test]
fn the_three_documented_commands_run_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path();
    // A user's circle; few frames keep the test quick (the automatic volume is the finest
    // whose reconstruction takes about a minute, so fewer frames get finer voxels). 12
    // noisy views on 0.22 mm voxels correlate about 0.72 with the phantom (seed 0).
    std::fs::write(
        folder.join("circle.json"),
        r#"{"kind": "circle", "count": 12, "range_deg": 360.0}"#,
    )
    .unwrap();

    run_in(folder, &["scan", "--trajectory", "circle.json"]);
    assert!(folder.join("frames/scan.json").is_file());
    run_in(folder, &["calibrate", "frames/"]);
    assert!(folder.join("calibration.json").is_file());
    let reconstructed = run_in(folder, &["reconstruct", "--out", "vol.raw"]);
    let summary = String::from_utf8_lossy(&reconstructed.stderr);
    assert!(summary.contains("voxels of"), "{summary}");

    // The documented choice: voxel = pixel · source–object / source–detector · bin, the
    // holder's tube (40 mm across, 56 mm tall) plus 2 voxels each side.
    let calibration = LoadedCalibration::load(&folder.join("calibration.json")).unwrap();
    let ok = robct::projections::ok_frames(&calibration).unwrap();
    assert_eq!(ok.len(), 12, "every simulated frame calibrates");
    let mut sod: Vec<f64> = ok
        .iter()
        .map(|f| Pose::from_json(&f.pose).translation_mm().norm())
        .collect();
    sod.sort_by(f64::total_cmp);
    let setup = &calibration.manifest.setup;
    let matched = setup.detector.pixel_mm[0] * sod[sod.len() / 2] / setup.sdd_mm;
    let volume = robct::io::mhd::read_volume(&folder.join("vol.mhd")).unwrap();
    let grid = volume.grid;
    let voxel = grid.voxel_mm[0];
    let bin = (voxel / matched).round();
    assert!(
        bin >= 1.0 && (voxel / matched - bin).abs() < 1e-6,
        "{voxel} vs {matched}"
    );
    let across = (40.0 / voxel).ceil() as usize + 4;
    let along = (56.0 / voxel).ceil() as usize + 4;
    assert_eq!(grid.size, [across, across, along]);
    assert!(summary.contains(&format!("bin {bin}")), "{summary}");

    // The walnut, scored inside the holder's bore (radius 17 mm), against the analytic
    // phantom voxelised on the same grid.
    let same = VolumeGrid::centred(grid.size, voxel, [0.0; 3]).unwrap();
    assert_eq!(same, grid, "the volume is centred on the holder");
    let phantom = AnalyticPhantom::walnut().voxelise(&grid, 3);
    let mask: Vec<bool> = (0..grid.len())
        .map(|idx| {
            let (i, j, k) = (
                idx % grid.size[0],
                idx / grid.size[0] % grid.size[1],
                idx / (grid.size[0] * grid.size[1]),
            );
            let p = grid.voxel_centre_mm(i, j, k);
            p.x.hypot(p.y) < 17.0 && p.z.abs() < 20.0
        })
        .collect();
    let r = correlation(&volume.data, &phantom.data, &mask);
    eprintln!(
        "volume {:?} of {voxel:.4} mm (bin {bin}), correlation with the walnut {r:.3}",
        grid.size
    );
    assert!(r > 0.6, "correlation with the analytic walnut {r:.3}");
}

//! The projections of a calibrated scan as the solvers take them: the frames calibrated
//! "ok", their line integrals binned to the reconstruction's detector, their counts weights
//! and geometries, with every frame that cannot be read reported by name (what `robct
//! reconstruct` reads before it reconstructs).

use crate::error::{Error, Result};
use crate::geometry::{ProjectionGeometry, Setup};
use crate::io::frames::FrameReader;
use crate::io::manifest::{CalibFrame, LoadedCalibration, LoadedScan};
use crate::io::tiff::read_tiff;
use rayon::prelude::*;

/// Refuses a calibration whose detector is not the size of the scan's frames.
pub fn check_frame_size(calibration: &LoadedCalibration, scan: &LoadedScan) -> Result<()> {
    let setup = &calibration.manifest.setup;
    let scan_detector = &scan.manifest.setup.detector;
    if (setup.detector.cols, setup.detector.rows) != (scan_detector.cols, scan_detector.rows) {
        return Err(Error::invalid(format!(
            "{}: setup.detector is {} × {} but the scan's frames ({}) are {} × {}",
            calibration.path.display(),
            setup.detector.cols,
            setup.detector.rows,
            scan.path.display(),
            scan_detector.cols,
            scan_detector.rows
        )));
    }
    Ok(())
}

/// The frames calibrated "ok" (the others skipped with a warning that counts them); an
/// error when there is none.
pub fn ok_frames(calibration: &LoadedCalibration) -> Result<Vec<&CalibFrame>> {
    let frames: Vec<_> = calibration
        .manifest
        .frames
        .iter()
        .filter(|f| f.is_ok())
        .collect();
    let skipped = calibration.manifest.frames.len() - frames.len();
    if skipped > 0 {
        eprintln!(
            "warning: skipping {skipped} of {} frames whose status is not \"ok\" ({})",
            calibration.manifest.frames.len(),
            calibration.path.display()
        );
    }
    if frames.is_empty() {
        return Err(Error::invalid(format!(
            "{}: no frame has status \"ok\"; nothing to reconstruct",
            calibration.path.display()
        )));
    }
    Ok(frames)
}

/// The setup with its detector binned `bin` × `bin`; refused when the pixels do not divide.
pub fn binned_setup(setup: &Setup, bin: usize) -> Result<Setup> {
    let mut binned_setup = setup.clone();
    if bin > 1 {
        let d = &setup.detector;
        if !d.cols.is_multiple_of(bin) || !d.rows.is_multiple_of(bin) {
            return Err(Error::invalid(format!(
                "binning {} (--bin): the detector's {} × {} pixels are not a multiple of it",
                bin, d.cols, d.rows
            )));
        }
        binned_setup.detector = d.binned(bin);
    }
    Ok(binned_setup)
}

/// The binned line integrals of the frames that could be read, their geometries and
/// statistical weights, and why the others could not be used.
pub struct Projections {
    /// Line integrals, frame-major (the frames that could be read).
    pub projections: Vec<f32>,
    /// Their geometries.
    pub geometries: Vec<ProjectionGeometry>,
    /// Their counts weights (empty when unweighted).
    pub weights: Vec<f32>,
    /// Why each unreadable frame could not be used.
    pub unreadable: Vec<String>,
}

/// Reads every frame's line integrals (binned `bin` × `bin`, `pixels` each) and, with
/// `use_weights`, its counts weights, in parallel; a frame that cannot be read fails only
/// itself (warned about and dropped with its geometry).
pub fn read_projections(
    quiet: bool,
    scan: &LoadedScan,
    frames: &[&CalibFrame],
    mut geometries: Vec<ProjectionGeometry>,
    pixels: usize,
    bin: usize,
    use_weights: bool,
) -> Result<Projections> {
    let reader = FrameReader::new(scan)?;
    let dark = match (&scan.manifest.dark, use_weights) {
        (Some(name), true) => Some(read_tiff(&scan.dir.join(name))?),
        _ => None,
    };
    let reading = crate::progress::bar(frames.len() as u64, "reading", quiet);
    let mut projections = vec![0.0f32; pixels * frames.len()];
    let clamped = crate::io::frames::ClampedTally::default();
    // Each frame's statistical weights (empty when unweighted), or why it cannot be used.
    let read: Vec<Result<Vec<f32>>> = projections
        .par_chunks_mut(pixels)
        .zip(frames.par_iter())
        .map(|(out, frame)| {
            let path = scan.dir.join(&frame.file);
            let line = reader.read_counted(&path, &clamped)?;
            let image = crate::sim::binned(&line.image, bin)?;
            out.copy_from_slice(&image.data);
            let weights = if use_weights {
                crate::recon::counts_weights(&read_tiff(&path)?, dark.as_ref(), bin)?
            } else {
                Vec::new()
            };
            reading.inc(1);
            Ok(weights)
        })
        .collect();
    reading.finish_and_clear();
    if let Some(warning) = clamped.warning() {
        eprintln!("{warning}");
    }
    let unreadable = drop_unreadable(&read, &mut projections, pixels, &mut geometries)?;
    let weights: Vec<f32> = read.into_iter().filter_map(Result::ok).flatten().collect();
    for problem in &unreadable {
        eprintln!("warning: skipping a frame that cannot be used: {problem}");
    }
    Ok(Projections {
        projections,
        geometries,
        weights,
        unreadable,
    })
}

/// Removes the frames that could not be read (one failed frame fails only itself) from
/// the projections and geometries; their reasons, or an error when none is left.
fn drop_unreadable<T>(
    read: &[Result<T>],
    projections: &mut Vec<f32>,
    pixels: usize,
    geometries: &mut Vec<ProjectionGeometry>,
) -> Result<Vec<String>> {
    let mut problems = Vec::new();
    let mut kept = 0;
    for (i, result) in read.iter().enumerate() {
        match result {
            Ok(_) => {
                projections.copy_within(i * pixels..(i + 1) * pixels, kept * pixels);
                geometries[kept] = geometries[i];
                kept += 1;
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    if kept == 0 {
        return Err(Error::invalid(format!(
            "no frame could be read: {}",
            problems.join("; ")
        )));
    }
    projections.truncate(kept * pixels);
    geometries.truncate(kept);
    Ok(problems)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{BeamKind, Image, Pose};
    use serde_json::json;

    /// A scan of three 8 × 8 frames of known line integrals: frame 1 calibrated as failed,
    /// frame 2 calibrated ok but its file is not a TIFF.
    fn scene(dir: &std::path::Path) -> (LoadedCalibration, LoadedScan) {
        let setup = json!({"sdd_mm": 2160.0, "detector": {"cols": 8, "rows": 8,
                           "pixel_mm": [5.4, 5.4], "principal_px": [3.5, 3.5]}});
        let mut scan_frames = Vec::new();
        let mut calib_frames = Vec::new();
        for i in 0..3 {
            let file = format!("frame_{i}.tif");
            let mut image = Image::zeros(8, 8);
            for (p, v) in image.data.iter_mut().enumerate() {
                *v = (i * 100 + p) as f32;
            }
            if i == 2 {
                std::fs::write(dir.join(&file), b"not a tiff").unwrap();
            } else {
                crate::io::tiff::write_tiff_f32(&dir.join(&file), &image).unwrap();
            }
            let pose = serde_json::to_value(crate::recon::circular_pose(i as f64, 400.0).to_json())
                .unwrap();
            scan_frames.push(json!({"file": file, "pose": pose}));
            let status = if i == 1 {
                "failed: too few spheres"
            } else {
                "ok"
            };
            calib_frames.push(json!({"file": file, "status": status, "pose": pose}));
        }
        let scan = json!({"setup": setup, "holder": "holder.json", "values": "line_integral",
                          "frames": scan_frames});
        std::fs::write(dir.join("scan.json"), scan.to_string()).unwrap();
        let calibration = json!({"setup": setup, "holder": "holder.json", "scan": "scan.json",
                                 "frames": calib_frames});
        std::fs::write(dir.join("calibration.json"), calibration.to_string()).unwrap();
        (
            LoadedCalibration::load(&dir.join("calibration.json")).unwrap(),
            LoadedScan::load(&dir.join("scan.json")).unwrap(),
        )
    }

    #[test]
    fn ok_frames_are_read_binned_and_the_unreadable_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let (calibration, scan) = scene(dir.path());
        check_frame_size(&calibration, &scan).unwrap();
        let frames = ok_frames(&calibration).unwrap();
        assert_eq!(frames.len(), 2, "frame 1 failed calibration");
        let setup = binned_setup(&calibration.manifest.setup, 2).unwrap();
        assert_eq!((setup.detector.cols, setup.detector.rows), (4, 4));
        assert!(binned_setup(&calibration.manifest.setup, 3)
            .unwrap_err()
            .to_string()
            .contains("binning 3"));
        let geometries: Vec<ProjectionGeometry> = frames
            .iter()
            .map(|f| {
                ProjectionGeometry::from_pose(&setup, &Pose::from_json(&f.pose), BeamKind::Cone)
            })
            .collect();
        let data = read_projections(true, &scan, &frames, geometries, 16, 2, false).unwrap();
        assert_eq!(data.geometries.len(), 1);
        assert_eq!(data.projections.len(), 16);
        assert!(data.weights.is_empty());
        assert_eq!(data.unreadable.len(), 1);
        assert!(
            data.unreadable[0].contains("frame_2.tif"),
            "{:?}",
            data.unreadable
        );
        // Frame 0 holds value p at pixel p (row-major, 8 wide): a 2 × 2 block at (r, c)
        // of the binned frame averages 16 r + 2 c + {0, 1, 8, 9}.
        for r in 0..4 {
            for c in 0..4 {
                let expected = (16 * r + 2 * c) as f32 + 4.5;
                assert_eq!(data.projections[r * 4 + c], expected, "pixel ({r}, {c})");
            }
        }
    }
}

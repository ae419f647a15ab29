//! The demo's scores: each reconstruction against the voxelised phantom inside the holder,
//! each calibration's poses against the scan's truth.

use crate::calib::score::{interior_grid, pose_error, quantile, raw_and_aligned_um};
use crate::calib::Camera;
use crate::error::Result;
use crate::eval::{compare, cylinder_mask, Scores};
use crate::geometry::{Pose, Volume, VolumeGrid};
use crate::holder::Holder;
use crate::io::manifest::{ok_poses_with_truth, LoadedCalibration, Truth};
use crate::sim::AnalyticPhantom;
use nalgebra::Point3;
use std::path::Path;

/// One row of the reconstruction table (metrics.json `rows[]`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Row {
    /// The pose set ("reference", "uncalibrated", "calibrated", "single grasp").
    pub name: &'static str,
    /// The reconstruction method.
    pub method: &'static str,
    /// The volume's file, relative to the demo folder.
    pub volume_file: String,
    /// What the poses are.
    pub poses: &'static str,
    /// RMSE against the phantom inside the mask (1/mm).
    pub rmse_per_mm: f64,
    /// PSNR inside the mask (dB).
    pub psnr_db: f64,
    /// SSIM inside the mask.
    pub ssim: f64,
    /// Median pose error over the frames (µm, interior grid).
    pub pose_error_median_um: f64,
    /// Its 95th percentile (µm).
    pub pose_error_p95_um: f64,
}

/// The labels of a [`Row`].
#[derive(Debug, Clone, Copy)]
pub struct RowLabels {
    /// [`Row::name`].
    pub name: &'static str,
    /// [`Row::method`].
    pub method: &'static str,
    /// [`Row::poses`].
    pub poses: &'static str,
}

/// One calibration scored against the truth (metrics.json `calibration[]`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct CalibrationRow {
    /// Which holder model the calibration used.
    pub holder: String,
    /// Frames calibrated "ok".
    pub frames_ok: usize,
    /// All frames.
    pub frames: usize,
    /// Median pose error of the ok frames (µm).
    pub raw_median_um: f64,
    /// Its 95th percentile (µm).
    pub raw_p95_um: f64,
    /// Median after one common rigid correction (µm).
    pub aligned_median_um: f64,
    /// Its 95th percentile (µm).
    pub aligned_p95_um: f64,
}

/// What every reconstruction is scored against: the walnut voxelised on the demo's grid
/// and the holder interior.
pub struct Scorer {
    /// The walnut, voxelised (4 × 4 × 4 samples per voxel).
    pub phantom: Volume,
    /// The voxels scored.
    pub mask: Vec<bool>,
    /// The mask's radius: half a millimetre inside the tube's inner wall (mm).
    pub mask_radius_mm: f64,
    /// The mask's height: the holder's (mm).
    pub mask_height_mm: f64,
    /// Points filling the holder interior, whose displacement is a pose error.
    pub pose_grid: Vec<Point3<f64>>,
}

impl Scorer {
    /// The scorer of volumes of `size` voxels of `voxel_mm` centred on the holder.
    pub fn new(size: [usize; 3], voxel_mm: f64) -> Result<Scorer> {
        let grid = VolumeGrid::centred(size, voxel_mm, [0.0; 3])?;
        let phantom = AnalyticPhantom::walnut().voxelise(&grid, 4);
        let holder = Holder::builtin();
        // The interior, kept half a millimetre off the tube's inner wall so that the wall's
        // partial-volume edge does not count as the sample.
        let mask_radius_mm = holder.cylinder.inner_diameter_mm / 2.0 - 0.5;
        let mask = cylinder_mask(&grid, mask_radius_mm, holder.cylinder.height_mm);
        Ok(Scorer {
            phantom,
            mask,
            mask_radius_mm,
            mask_height_mm: holder.cylinder.height_mm,
            pose_grid: interior_grid(),
        })
    }

    /// The row of `volume`, reconstructed from the poses of `calibration` (frames of the
    /// scan whose true poses are `truth`), written as `volume_file`.
    pub fn row(
        &self,
        labels: RowLabels,
        volume_file: String,
        volume: &Volume,
        calibration: &LoadedCalibration,
        truth: &Truth,
    ) -> Row {
        let Scores {
            rmse,
            psnr_db,
            ssim,
        } = compare(volume, &self.phantom, &self.mask);
        let camera = Camera::new(&calibration.manifest.setup);
        let errors_um = pose_errors_um(calibration, truth, &camera, &self.pose_grid);
        Row {
            name: labels.name,
            method: labels.method,
            volume_file,
            poses: labels.poses,
            rmse_per_mm: rmse,
            psnr_db,
            ssim,
            pose_error_median_um: quantile(&errors_um, 0.5),
            pose_error_p95_um: quantile(&errors_um, 0.95),
        }
    }

    /// The calibration at `path` scored against `truth`, labelled `label`.
    pub fn calibration_row(
        &self,
        label: &str,
        path: &Path,
        truth: &Truth,
    ) -> Result<CalibrationRow> {
        let cal = LoadedCalibration::load(path)?;
        let camera = Camera::new(&cal.manifest.setup);
        let (calibrated, true_poses) = ok_poses_with_truth(&cal.manifest.frames, truth);
        let (raw, aligned) = raw_and_aligned_um(&camera, &self.pose_grid, &calibrated, &true_poses);
        Ok(CalibrationRow {
            holder: label.to_string(),
            frames_ok: calibrated.len(),
            frames: cal.manifest.frames.len(),
            raw_median_um: quantile(&raw, 0.5),
            raw_p95_um: quantile(&raw, 0.95),
            aligned_median_um: quantile(&aligned, 0.5),
            aligned_p95_um: quantile(&aligned, 0.95),
        })
    }
}

/// Each frame's pose error (µm, RMS displacement of the interior grid) of a calibration's
/// poses against the truth; frames the truth does not know are left out.
pub fn pose_errors_um(
    calibration: &LoadedCalibration,
    truth: &Truth,
    camera: &Camera,
    grid: &[Point3<f64>],
) -> Vec<f64> {
    calibration
        .manifest
        .frames
        .iter()
        .filter_map(|f| {
            let t = truth.get(&f.file)?;
            let e = pose_error(camera, grid, &Pose::from_json(&f.pose), &Pose::from_json(t));
            Some(e.rms_displacement_mm * 1000.0)
        })
        .collect()
}

//! Scoring a calibrated pose against the truth: how far the sample region moves.
//!
//! The sample sits inside the holder's cylinder, so the score is taken over a grid that
//! fills the cylinder interior (radius 17.5 mm, height 56 mm for the reference holder):
//! the RMS 3D displacement between the calibrated and the true pose, and the mean
//! reprojection error of the grid points on the detector.

use super::camera::Camera;
use crate::geometry::Pose;
use nalgebra::Point3;

/// Points on a regular grid (spacing `step_mm`) inside a cylinder of radius `radius_mm`
/// and height `height_mm` about the holder's w axis, centred on the holder origin.
pub fn cylinder_grid(radius_mm: f64, height_mm: f64, step_mm: f64) -> Vec<Point3<f64>> {
    let n_r = (radius_mm / step_mm).floor() as i64;
    let n_w = (height_mm / 2.0 / step_mm).floor() as i64;
    let mut points = Vec::new();
    for k in -n_w..=n_w {
        for j in -n_r..=n_r {
            for i in -n_r..=n_r {
                let (u, v) = (i as f64 * step_mm, j as f64 * step_mm);
                if u * u + v * v <= radius_mm * radius_mm {
                    points.push(Point3::new(u, v, k as f64 * step_mm));
                }
            }
        }
    }
    points
}

/// The grid of the reference holder's interior (radius 17.5 mm, height 56 mm, 2 mm step).
pub fn interior_grid() -> Vec<Point3<f64>> {
    cylinder_grid(17.5, 56.0, 2.0)
}

/// Error of one frame's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseError {
    /// RMS 3D displacement of the grid between the two poses (mm).
    pub rms_displacement_mm: f64,
    /// Mean distance between the grid's projections under the two poses (px).
    pub mean_reprojection_px: f64,
}

/// Compares `calibrated` with `truth` over `grid` (holder frame).
pub fn pose_error(
    camera: &Camera,
    grid: &[Point3<f64>],
    calibrated: &Pose,
    truth: &Pose,
) -> PoseError {
    let mut sq = 0.0;
    let mut reproj = 0.0;
    for p in grid {
        let a = calibrated.apply(p).coords;
        let b = truth.apply(p).coords;
        sq += (a - b).norm_squared();
        reproj += (camera.project(&a) - camera.project(&b)).norm();
    }
    let n = grid.len().max(1) as f64;
    PoseError {
        rms_displacement_mm: (sq / n).sqrt(),
        mean_reprojection_px: reproj / n,
    }
}

/// The value at quantile `q` (0..1) of `values` (nearest rank; NaN for none).
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let idx = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[idx]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn pure_translation_displaces_every_point_equally() {
        let cam = Camera::new(&crate::geometry::Setup::paper());
        let truth = Pose::new(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, 400.0));
        let moved = Pose::new(
            UnitQuaternion::identity(),
            Vector3::new(0.003, 0.004, 400.0),
        );
        let grid = interior_grid();
        let e = pose_error(&cam, &grid, &moved, &truth);
        assert!((e.rms_displacement_mm - 0.005).abs() < 1e-9);
        assert!(grid
            .iter()
            .all(|p| p.x.hypot(p.y) <= 17.5 && p.z.abs() <= 28.0));
        // A lateral 5 µm shift at 400 mm projects to 5e-3 · 2160/400/0.6 = 0.045 px
        // (points nearer or farther vary slightly).
        assert!(
            (e.mean_reprojection_px - 0.045).abs() < 0.003,
            "{}",
            e.mean_reprojection_px
        );
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), 2.0);
    }
}

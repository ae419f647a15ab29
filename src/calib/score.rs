//! Scoring a calibrated pose against the truth: how far the sample region moves.
//!
//! The sample sits inside the holder's cylinder, so the score is taken over a grid that
//! fills the cylinder interior (radius 17.5 mm, height 56 mm for the reference holder):
//! the RMS 3D displacement between the calibrated and the true pose, and the mean
//! reprojection error of the grid points on the detector.

use super::camera::Camera;
use crate::geometry::Pose;
use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector3};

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

/// The best similarity `x ↦ scale · R x + t` mapping `src` onto `dst` in least squares
/// (Umeyama); `with_scale` false fixes the scale at 1 (Kabsch). Returns (scale, pose).
pub fn similarity_fit(src: &[Vector3<f64>], dst: &[Vector3<f64>], with_scale: bool) -> (f64, Pose) {
    if src.is_empty() || src.len() != dst.len() {
        return (1.0, Pose::identity());
    }
    let n = src.len() as f64;
    let cs = src.iter().sum::<Vector3<f64>>() / n;
    let cd = dst.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    let mut spread = 0.0;
    for (s, d) in src.iter().zip(dst) {
        h += (d - cd) * (s - cs).transpose();
        spread += (s - cs).norm_squared();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut fix = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        fix[(2, 2)] = -1.0;
    }
    let r = u * fix * v_t;
    let scale = if with_scale && spread > 0.0 {
        (svd.singular_values.component_mul(&fix.diagonal())).sum() / spread
    } else {
        1.0
    };
    let rotation = UnitQuaternion::from_matrix(&r);
    (scale, Pose::new(rotation, cd - r * cs * scale))
}

/// The one rigid correction G of the holder frame that best maps the true poses onto the
/// calibrated ones (`calibrated ≈ truth ∘ G`, least squares over `grid` of every frame).
///
/// A model error of the holder legitimately moves every pose by the same rigid
/// correction; the reconstruction moves with it and stays sharp. Because the poses are
/// rigid, `|cal(g) − truth(G g)| = |truth⁻¹(cal(g)) − G g|`, so G is the Kabsch fit of the
/// grid onto its calibrated positions expressed in each true holder frame.
pub fn common_correction(grid: &[Point3<f64>], calibrated: &[Pose], truth: &[Pose]) -> Pose {
    let mut src = Vec::with_capacity(grid.len() * calibrated.len());
    let mut dst = Vec::with_capacity(src.capacity());
    for (c, t) in calibrated.iter().zip(truth) {
        let back = t.inverse().compose(c);
        for g in grid {
            src.push(g.coords);
            dst.push(back.apply(g).coords);
        }
    }
    similarity_fit(&src, &dst, false).1
}

/// The true poses expressed in the frame that the CAD model pins (the gauge of a holder
/// refinement). With the as-built spheres regressed on the CAD ones, `as_built ≈
/// σ Q cad + d` (noise in the as-built positions only, so σ is unbiased — the same
/// condition the refinement's gauge imposes), the CAD-frame point x' stands for the
/// as-built point σ Q x' + d, and the images are unchanged when it is placed by
/// `T(σ Q x' + d) / σ` — a rigid pose. Its difference from the true pose is what no
/// calibration can see (the CAD model's own error); the rest is the calibration's.
pub fn truth_in_cad_gauge(
    cad: &[Point3<f64>],
    as_built: &[Point3<f64>],
    truth: &[Pose],
) -> Vec<Pose> {
    let src: Vec<Vector3<f64>> = cad.iter().map(|p| p.coords).collect();
    let dst: Vec<Vector3<f64>> = as_built.iter().map(|p| p.coords).collect();
    let (scale, s) = similarity_fit(&src, &dst, true);
    let (q, d) = (s.rotation(), s.translation_mm());
    truth
        .iter()
        .map(|t| {
            let rotation = t.rotation() * q;
            Pose::new(rotation, (t.rotation() * d + t.translation_mm()) / scale)
        })
        .collect()
}

/// Raw and aligned errors (µm, RMS displacement over `grid`) of each frame: raw against
/// the true pose, aligned against the true pose after the common correction of
/// [`common_correction`] (fitted over the same frames).
pub fn raw_and_aligned_um(
    camera: &Camera,
    grid: &[Point3<f64>],
    calibrated: &[Pose],
    truth: &[Pose],
) -> (Vec<f64>, Vec<f64>) {
    let g = common_correction(grid, calibrated, truth);
    let err = |c: &Pose, t: &Pose| pose_error(camera, grid, c, t).rms_displacement_mm * 1000.0;
    calibrated
        .iter()
        .zip(truth)
        .map(|(c, t)| (err(c, t), err(c, &t.compose(&g))))
        .unzip()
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

    #[test]
    fn a_common_rigid_correction_is_removed_and_frame_errors_stay() {
        let cam = Camera::new(&crate::geometry::Setup::paper());
        let grid = interior_grid();
        let g = Pose::from_rz_ry_rx(0.001, -0.0005, 0.002, Vector3::new(0.03, -0.02, 0.01));
        let truth: Vec<Pose> = (0..6)
            .map(|k| Pose::from_rz_ry_rx(0.0, k as f64, 1.5, Vector3::new(1.0, 0.0, 400.0)))
            .collect();
        let calibrated: Vec<Pose> = truth.iter().map(|t| t.compose(&g)).collect();
        let found = common_correction(&grid, &calibrated, &truth);
        let (angle, dist) = found.distance_to(&g);
        assert!(angle < 1e-9 && dist < 1e-9, "{angle} {dist}");
        let (raw, aligned) = raw_and_aligned_um(&cam, &grid, &calibrated, &truth);
        assert!(raw.iter().all(|&e| e > 20.0), "{raw:?}");
        assert!(aligned.iter().all(|&e| e < 1e-6), "{aligned:?}");
        // A per-frame error on top of G stays in the aligned score.
        let mut moved = calibrated.clone();
        moved[2] = Pose::new(
            moved[2].rotation(),
            moved[2].translation_mm() + Vector3::new(0.005, 0.0, 0.0),
        );
        let (_, aligned) = raw_and_aligned_um(&cam, &grid, &moved, &truth);
        assert!(aligned[2] > 3.5 && aligned[2] < 5.5, "{aligned:?}");
    }

    #[test]
    fn truth_in_the_cad_gauge_projects_like_the_truth() {
        let cam = Camera::new(&crate::geometry::Setup::paper());
        let cad = crate::holder::Holder::builtin().sphere_centres();
        let built = crate::holder::Holder::builtin()
            .perturbed(0.06, 1)
            .unwrap()
            .sphere_centres();
        let truth = vec![Pose::from_rz_ry_rx(
            0.2,
            0.4,
            1.4,
            Vector3::new(2.0, -1.0, 405.0),
        )];
        let gauge = truth_in_cad_gauge(&cad, &built, &truth);
        let src: Vec<Vector3<f64>> = cad.iter().map(|p| p.coords).collect();
        let dst: Vec<Vector3<f64>> = built.iter().map(|p| p.coords).collect();
        let (scale, s) = similarity_fit(&src, &dst, true);
        assert!((scale - 1.0).abs() < 2e-3 && (scale - 1.0).abs() > 0.0);
        for x in &cad {
            // The CAD point x' placed in the gauge projects where the truth puts the
            // as-built point it stands for, σ Q x' + d.
            let built_point = Point3::from(s.rotation() * x.coords * scale + s.translation_mm());
            let a = cam.project(&truth[0].apply(&built_point).coords);
            let b = cam.project(&gauge[0].apply(x).coords);
            assert!((a - b).norm() < 1e-9, "{a} {b}");
        }
    }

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

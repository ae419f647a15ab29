//! The pinhole projection of docs/formats.md with its derivative, and small-rotation algebra
//! for pose increments.

use crate::geometry::{Pose, Setup};
use nalgebra::{Matrix2x3, Matrix2x6, Matrix3, Rotation3, Vector2, Vector3};

/// docs/formats.md's projection `col = sdd/du · x/z + cx`, `row = sdd/dv · y/z + cy` for points
/// in the source frame (mm), on a detector of `cols × rows`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// sdd / du (px).
    pub fu_px: f64,
    /// sdd / dv (px).
    pub fv_px: f64,
    /// Principal point column (px).
    pub cx_px: f64,
    /// Principal point row (px).
    pub cy_px: f64,
    /// Detector width (px).
    pub cols: usize,
    /// Detector height (px).
    pub rows: usize,
}

impl Camera {
    /// The camera of a setup.
    pub fn new(setup: &Setup) -> Self {
        let d = &setup.detector;
        Camera {
            fu_px: setup.sdd_mm / d.pixel_mm[0],
            fv_px: setup.sdd_mm / d.pixel_mm[1],
            cx_px: d.principal_px[0],
            cy_px: d.principal_px[1],
            cols: d.cols,
            rows: d.rows,
        }
    }

    /// (col, row) of a source-frame point in front of the source.
    #[inline]
    pub fn project(&self, q: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(
            self.fu_px * q.x / q.z + self.cx_px,
            self.fv_px * q.y / q.z + self.cy_px,
        )
    }

    /// The projection and its 2 × 3 derivative with respect to q.
    #[inline]
    pub fn project_with_jacobian(&self, q: &Vector3<f64>) -> (Vector2<f64>, Matrix2x3<f64>) {
        let iz = 1.0 / q.z;
        let (x, y) = (q.x * iz, q.y * iz);
        let j = Matrix2x3::new(
            self.fu_px * iz,
            0.0,
            -self.fu_px * x * iz,
            0.0,
            self.fv_px * iz,
            -self.fv_px * y * iz,
        );
        (
            Vector2::new(self.fu_px * x + self.cx_px, self.fv_px * y + self.cy_px),
            j,
        )
    }

    /// The projection of `rotated + translation` (source frame, mm) and its 2 × 6
    /// derivative with respect to a pose increment (ω, δ) of [`increment`]: columns 0–2 by
    /// ω (`-[rotated]× · left`, with `left` = [`left_jacobian`]`(ω)`, the identity at
    /// ω = 0), columns 3–5 by δ.
    #[inline]
    pub fn project_with_pose_jacobian(
        &self,
        rotated: &Vector3<f64>,
        translation: &Vector3<f64>,
        left: &Matrix3<f64>,
    ) -> (Vector2<f64>, Matrix2x6<f64>) {
        let (uv, dq) = self.project_with_jacobian(&(rotated + translation));
        let mut j = Matrix2x6::zeros();
        j.fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(dq * (-skew(rotated) * left)));
        j.fixed_view_mut::<2, 3>(0, 3).copy_from(&dq);
        (uv, j)
    }

    /// Whether (col, row) lies at least `margin_px` inside the detector.
    #[inline]
    pub fn inside(&self, uv: &Vector2<f64>, margin_px: f64) -> bool {
        uv.x >= -0.5 + margin_px
            && uv.y >= -0.5 + margin_px
            && uv.x <= self.cols as f64 - 0.5 - margin_px
            && uv.y <= self.rows as f64 - 0.5 - margin_px
    }

    /// Pixels per mm at depth `z_mm` (mean of both axes).
    pub fn px_per_mm_at(&self, z_mm: f64) -> f64 {
        0.5 * (self.fu_px + self.fv_px) / z_mm
    }
}

/// The skew matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The left Jacobian of SO(3): `exp(ω + dω) ≈ exp(J_l(ω) dω) exp(ω)`.
pub fn left_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = omega.norm_squared();
    let w = skew(omega);
    let (a, b) = if theta2 < 1e-8 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    Matrix3::identity() + w * a + w * w * b
}

/// The pose `q = exp(ω) R p + t + δ`: a rotation by ω about the holder origin (expressed
/// in the source frame) and a shift δ (mm), applied to `base`.
pub fn increment(base: &Pose, omega_rad: &Vector3<f64>, delta_mm: &Vector3<f64>) -> Pose {
    let rotation = Rotation3::from_scaled_axis(*omega_rad) * base.rotation_matrix();
    Pose::new(
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
        base.translation_mm() + delta_mm,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let omega = Vector3::new(0.3, -0.2, 0.5);
        let a = Vector3::new(1.0, 2.0, -0.5);
        let analytic = -skew(&(Rotation3::from_scaled_axis(omega) * a)) * left_jacobian(&omega);
        let h = 1e-6;
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let f = |o: Vector3<f64>| Rotation3::from_scaled_axis(o) * a;
            let fd = (f(omega + d) - f(omega - d)) / (2.0 * h);
            assert!((fd - analytic.column(k)).norm() < 1e-8, "{k}");
        }
    }

    #[test]
    fn projection_matches_setup_and_its_jacobian() {
        let setup = Setup::paper();
        let cam = Camera::new(&setup);
        let q = Vector3::new(12.0, -7.0, 405.0);
        let (uv, j) = cam.project_with_jacobian(&q);
        let expected = setup.project_source_point(&nalgebra::Point3::from(q));
        assert!((uv - expected).norm() < 1e-12);
        let h = 1e-5;
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let fd = (cam.project(&(q + d)) - cam.project(&(q - d))) / (2.0 * h);
            assert!((fd - j.column(k)).norm() < 1e-7);
        }
    }
}

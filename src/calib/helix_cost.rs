//! The paper's cost (its eq. 10), kept for comparison: for every detected centre, the
//! distance to the nearest of H points of the fitted helix projected at the current pose,
//! squared loss, Levenberg–Marquardt from the nominal pose, no correspondences.
//!
//! The fitted helix is invariant under a screw motion along its axis, so this cost barely
//! constrains that motion; the hand-placed spheres sit tens of µm off the curve; and any
//! spurious detection pulls the squared-loss fit. robct reproduces that behaviour here on
//! purpose: it is the baseline the sphere cost is measured against.

use super::camera::{left_jacobian, Camera};
use super::detect::Detection;
use super::fit::{pose_std, FitOptions, FrameFit, FrameStatus, HolderModel};
use crate::geometry::Pose;
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DVector, Dyn, Owned, Point3, Rotation3, Vector2, Vector3, Vector6, U6};

/// Points sampled along the fitted helix (the paper's H).
pub const HELIX_POINTS: usize = 4000;

struct HelixProblem<'a> {
    camera: &'a Camera,
    rotation0: Rotation3<f64>,
    translation_mm: Vector3<f64>,
    curve_mm: &'a [Vector3<f64>],
    detections: Vec<Vector2<f64>>,
    x: Vector6<f64>,
}

impl HelixProblem<'_> {
    fn pose_parts(&self) -> (Rotation3<f64>, Vector3<f64>, Vector3<f64>) {
        let omega = self.x.fixed_rows::<3>(0).into_owned();
        let delta = self.x.fixed_rows::<3>(3).into_owned();
        (
            Rotation3::from_scaled_axis(omega) * self.rotation0,
            self.translation_mm + delta,
            omega,
        )
    }

    /// For each detection, the index of the nearest projected curve point.
    fn nearest(&self) -> Option<(Vec<Vector2<f64>>, Vec<usize>)> {
        let (rot, t, _) = self.pose_parts();
        let mut projected = Vec::with_capacity(self.curve_mm.len());
        for p in self.curve_mm {
            let q = rot * p + t;
            if q.z <= 0.0 {
                return None;
            }
            projected.push(self.camera.project(&q));
        }
        let idx = self
            .detections
            .iter()
            .map(|d| {
                let mut best = (f64::INFINITY, 0);
                for (k, p) in projected.iter().enumerate() {
                    let dist = (p - d).norm_squared();
                    if dist < best.0 {
                        best = (dist, k);
                    }
                }
                best.1
            })
            .collect();
        Some((projected, idx))
    }
}

impl LeastSquaresProblem<f64, Dyn, U6> for HelixProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U6>;
    type ParameterStorage = Owned<f64, U6>;

    fn set_params(&mut self, x: &Vector6<f64>) {
        self.x = *x;
    }

    fn params(&self) -> Vector6<f64> {
        self.x
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let (projected, idx) = self.nearest()?;
        let mut r = DVector::zeros(2 * self.detections.len());
        for (i, d) in self.detections.iter().enumerate() {
            let e = projected[idx[i]] - d;
            r[2 * i] = e.x;
            r[2 * i + 1] = e.y;
        }
        Some(r)
    }

    fn jacobian(&self) -> Option<nalgebra::OMatrix<f64, Dyn, U6>> {
        let (_, idx) = self.nearest()?;
        let (rot, t, omega) = self.pose_parts();
        let jl = left_jacobian(&omega);
        let mut j = nalgebra::OMatrix::<f64, Dyn, U6>::zeros(2 * self.detections.len());
        for (i, &k) in idx.iter().enumerate() {
            let (_, jp) =
                self.camera
                    .project_with_pose_jacobian(&(rot * self.curve_mm[k]), &t, &jl);
            j.fixed_rows_mut::<2>(2 * i).copy_from(&jp);
        }
        Some(j)
    }
}

/// Fits one frame with the paper's helix-curve cost.
pub fn fit_helix_cost(
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    detections: &[Detection],
    options: &FitOptions,
) -> FrameFit {
    let fail = |reason: String| FrameFit {
        pose: *nominal,
        fitted: *nominal,
        status: FrameStatus::Failed(reason),
        circles_detected: detections.len(),
        spheres_matched: 0,
        rms_reprojection_px: f64::NAN,
        pose_std: None,
        matches: Vec::new(),
    };
    let Some(helix) = holder.helix else {
        return fail("the helix cost needs a fitted helix".to_string());
    };
    if detections.len() < options.min_matches {
        return fail(format!(
            "too few spheres detected ({}, need {})",
            detections.len(),
            options.min_matches
        ));
    }
    let [w0, w1] = helix.w_range_mm;
    let curve: Vec<Vector3<f64>> = (0..HELIX_POINTS)
        .map(|k| {
            helix
                .point(w0 + (w1 - w0) * k as f64 / (HELIX_POINTS - 1) as f64)
                .coords
        })
        .collect();
    let problem = HelixProblem {
        camera,
        rotation0: nominal.rotation_matrix(),
        translation_mm: nominal.translation_mm(),
        curve_mm: &curve,
        detections: detections
            .iter()
            .map(|d| Vector2::new(d.col, d.row))
            .collect(),
        x: Vector6::zeros(),
    };
    let (solved, report) = LevenbergMarquardt::new()
        .with_patience(50)
        .minimize(problem);
    let (rot, t, _) = solved.pose_parts();
    let pose = Pose::new(nalgebra::UnitQuaternion::from_rotation_matrix(&rot), t);
    let Some(residuals) = solved.residuals() else {
        return fail("pose fit left the source side".to_string());
    };
    let m = detections.len();
    let sq = residuals.norm_squared();
    let rms = (sq / m as f64).sqrt();
    let points: Vec<Point3<f64>> = solved
        .nearest()
        .map(|(_, idx)| idx.iter().map(|&k| Point3::from(curve[k])).collect())
        .unwrap_or_default();
    let std = pose_std(
        camera,
        &pose,
        &points,
        (sq / (2 * m - 6).max(1) as f64).max(1e-6),
    );
    let (angle, dist) = pose.distance_to(nominal);
    let reason = if !report.termination.was_successful() {
        Some("pose fit did not converge".to_string())
    } else if rms.is_nan() || rms > options.max_rms_px {
        Some(format!(
            "RMS distance to the helix {rms:.3} px above the gate of {} px",
            options.max_rms_px
        ))
    } else if dist > options.max_offset_mm || angle > options.max_offset_rad {
        Some(format!(
            "pose {dist:.1} mm / {:.1}° from nominal",
            angle.to_degrees()
        ))
    } else {
        None
    };
    FrameFit {
        pose: if reason.is_some() { *nominal } else { pose },
        fitted: pose,
        status: reason.map_or(FrameStatus::Ok, FrameStatus::Failed),
        circles_detected: m,
        spheres_matched: m,
        rms_reprojection_px: rms,
        pose_std: std,
        matches: Vec::new(),
    }
}

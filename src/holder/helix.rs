//! The helix the holder's spheres follow (the paper's eq. 1), and its least-squares fit.
//!
//! In the holder frame (u, v, w) the helix is
//! `p(t) = (r cos(ρ t + φ), r sin(ρ t + φ), t)`: radius `r` (mm) about the w axis,
//! `ρ` radians of turn per mm along w (the sign says the handedness), phase `φ` (rad) at
//! w = 0, over a range of w. This is the parametrisation of `holder.json`'s `design_helix`
//! (its first sphere, at w = -24.47 mm, sits at angle 0.30 rad = ρ w + φ + 2π).
//!
//! [`fit_helix`] is an orthogonal-distance fit: every sphere gets its own curve parameter
//! `t_i`, and Levenberg–Marquardt minimises the sum of squared 3-D distances between the
//! sphere centres and their foot points `p(t_i)` over (r, ρ, φ, t_1 … t_n). The spheres
//! were placed by hand, so the residual is tens of µm: calibration uses the sphere
//! centres, never the fitted curve.

use crate::error::{Error, Result};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned, Point3};
use serde::Serialize;
use std::f64::consts::PI;

/// A helix about the holder's w axis (lengths in mm, angles in rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Helix {
    /// Radius about the w axis (mm).
    pub r_mm: f64,
    /// Turn per unit of w (rad/mm); positive = counter-clockwise seen from +w.
    pub rho_rad_per_mm: f64,
    /// Angle at w = 0 (rad), in (-π, π].
    pub phi_rad: f64,
    /// The w range the helix covers, [w_min, w_max] (mm).
    pub w_range_mm: [f64; 2],
}

/// The result of [`fit_helix`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HelixFit {
    /// The fitted helix; its w range spans the spheres' foot points.
    pub helix: Helix,
    /// Distance of each sphere centre from the fitted curve (mm), in input order.
    pub residuals_mm: Vec<f64>,
    /// Root-mean-square of `residuals_mm` (mm).
    pub rms_mm: f64,
    /// Largest of `residuals_mm` (mm).
    pub max_mm: f64,
}

impl Helix {
    /// The point of the helix at w = `t_mm` (holder frame, mm).
    pub fn point(&self, t_mm: f64) -> Point3<f64> {
        let angle = self.rho_rad_per_mm * t_mm + self.phi_rad;
        Point3::new(self.r_mm * angle.cos(), self.r_mm * angle.sin(), t_mm)
    }
}

/// The least-squares problem: parameters [r, ρ, φ, t_1 … t_n], residuals
/// `p(t_i) - c_i` (three per sphere).
struct HelixProblem<'a> {
    centres: &'a [Point3<f64>],
    params: DVector<f64>,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for HelixProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.params.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.params.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let (r, rho, phi) = (self.params[0], self.params[1], self.params[2]);
        let mut res = DVector::zeros(3 * self.centres.len());
        for (i, c) in self.centres.iter().enumerate() {
            let t = self.params[3 + i];
            let a = rho * t + phi;
            res[3 * i] = r * a.cos() - c.x;
            res[3 * i + 1] = r * a.sin() - c.y;
            res[3 * i + 2] = t - c.z;
        }
        Some(res)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let n = self.centres.len();
        let (r, rho, phi) = (self.params[0], self.params[1], self.params[2]);
        let mut jac = DMatrix::zeros(3 * n, 3 + n);
        for i in 0..n {
            let t = self.params[3 + i];
            let a = rho * t + phi;
            let (s, c) = a.sin_cos();
            let (rx, ry, rz) = (3 * i, 3 * i + 1, 3 * i + 2);
            jac[(rx, 0)] = c;
            jac[(ry, 0)] = s;
            jac[(rx, 1)] = -r * s * t;
            jac[(ry, 1)] = r * c * t;
            jac[(rx, 2)] = -r * s;
            jac[(ry, 2)] = r * c;
            jac[(rx, 3 + i)] = -r * s * rho;
            jac[(ry, 3 + i)] = r * c * rho;
            jac[(rz, 3 + i)] = 1.0;
        }
        Some(jac)
    }
}

/// Fits a helix about the w axis to sphere centres (holder frame, mm), which must follow
/// the helix less than half a turn apart from one to the next in w order.
///
/// The start is the linear fit of the unwrapped polar angle against w; LM then refines
/// (r, ρ, φ) together with each sphere's foot point.
pub fn fit_helix(centres: &[Point3<f64>]) -> Result<HelixFit> {
    if centres.len() < 3 {
        return Err(Error::invalid(format!(
            "a helix fit needs at least 3 sphere centres (got {})",
            centres.len()
        )));
    }
    let mut order: Vec<usize> = (0..centres.len()).collect();
    order.sort_by(|&a, &b| centres[a].z.total_cmp(&centres[b].z));
    // Unwrapped polar angle along w, for the linear start θ = ρ w + φ.
    let mut angles = vec![0.0; centres.len()];
    let mut previous: Option<f64> = None;
    for &i in &order {
        let raw = centres[i].y.atan2(centres[i].x);
        let angle = match previous {
            None => raw,
            Some(p) => p + wrap_angle(raw - p),
        };
        angles[i] = angle;
        previous = Some(angle);
    }
    let n = centres.len() as f64;
    let mean_w = centres.iter().map(|c| c.z).sum::<f64>() / n;
    let mean_a = angles.iter().sum::<f64>() / n;
    let (mut sww, mut swa) = (0.0, 0.0);
    for (c, a) in centres.iter().zip(&angles) {
        sww += (c.z - mean_w) * (c.z - mean_w);
        swa += (c.z - mean_w) * (a - mean_a);
    }
    if sww <= 0.0 || sww.is_nan() {
        return Err(Error::invalid(
            "a helix fit needs sphere centres at different heights w",
        ));
    }
    let rho0 = swa / sww;
    let phi0 = mean_a - rho0 * mean_w;
    let r0 = centres.iter().map(|c| c.x.hypot(c.y)).sum::<f64>() / n;

    let mut start = DVector::zeros(3 + centres.len());
    start[0] = r0;
    start[1] = rho0;
    start[2] = phi0;
    for (i, c) in centres.iter().enumerate() {
        start[3 + i] = c.z;
    }
    let problem = HelixProblem {
        centres,
        params: start,
    };
    let (solved, report) = LevenbergMarquardt::new().minimize(problem);
    if report.termination.was_usage_issue() {
        return Err(Error::invalid(format!(
            "helix fit failed: {:?}",
            report.termination
        )));
    }
    let p = &solved.params;
    let helix_unwrapped = Helix {
        r_mm: p[0],
        rho_rad_per_mm: p[1],
        phi_rad: p[2],
        w_range_mm: [0.0; 2],
    };
    let ts: Vec<f64> = (0..centres.len()).map(|i| p[3 + i]).collect();
    let residuals_mm: Vec<f64> = centres
        .iter()
        .zip(&ts)
        .map(|(c, &t)| (helix_unwrapped.point(t) - c).norm())
        .collect();
    let rms_mm = (residuals_mm.iter().map(|d| d * d).sum::<f64>() / n).sqrt();
    let max_mm = residuals_mm.iter().cloned().fold(0.0, f64::max);
    if !rms_mm.is_finite() || helix_unwrapped.r_mm <= 0.0 || helix_unwrapped.r_mm.is_nan() {
        return Err(Error::invalid(
            "helix fit did not converge: the sphere centres do not follow a helix about w",
        ));
    }
    let w_min = ts.iter().cloned().fold(f64::INFINITY, f64::min);
    let w_max = ts.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    Ok(HelixFit {
        helix: Helix {
            phi_rad: wrap_angle(helix_unwrapped.phi_rad),
            w_range_mm: [w_min, w_max],
            ..helix_unwrapped
        },
        residuals_mm,
        rms_mm,
        max_mm,
    })
}

/// The angle `a` wrapped into (-π, π].
fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w - 2.0 * PI
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::holder::Holder;

    fn helix_points(h: &Helix, n: usize) -> Vec<Point3<f64>> {
        let [a, b] = h.w_range_mm;
        (0..n)
            .map(|i| h.point(a + (b - a) * i as f64 / (n - 1) as f64))
            .collect()
    }

    #[test]
    fn recovers_known_helix_from_exact_points() {
        for truth in [
            Helix {
                r_mm: 19.0,
                rho_rad_per_mm: 0.2565,
                phi_rad: 0.3,
                w_range_mm: [-24.5, 24.5],
            },
            Helix {
                r_mm: 12.5,
                rho_rad_per_mm: -0.41,
                phi_rad: -2.9,
                w_range_mm: [-10.0, 18.0],
            },
        ] {
            let fit = fit_helix(&helix_points(&truth, 50)).unwrap();
            let h = fit.helix;
            assert!((h.r_mm - truth.r_mm).abs() < 1e-9, "{h:?}");
            assert!((h.rho_rad_per_mm - truth.rho_rad_per_mm).abs() < 1e-10);
            assert!(wrap_angle(h.phi_rad - truth.phi_rad).abs() < 1e-9);
            assert!((h.w_range_mm[0] - truth.w_range_mm[0]).abs() < 1e-8);
            assert!((h.w_range_mm[1] - truth.w_range_mm[1]).abs() < 1e-8);
            assert!(fit.rms_mm < 1e-9);
        }
    }

    #[test]
    fn residual_measures_an_offset_sphere() {
        let truth = Helix {
            r_mm: 19.0,
            rho_rad_per_mm: 0.2565,
            phi_rad: 0.3,
            w_range_mm: [-24.5, 24.5],
        };
        let mut points = helix_points(&truth, 50);
        // Push one sphere 0.05 mm radially outwards: the curve barely moves, so that
        // sphere's residual is close to 0.05 mm and the others stay small.
        let p = points[20];
        let radial = nalgebra::Vector3::new(p.x, p.y, 0.0).normalize();
        points[20] = p + radial * 0.05;
        let fit = fit_helix(&points).unwrap();
        assert!(
            (fit.residuals_mm[20] - 0.05).abs() < 0.003,
            "{:?}",
            fit.residuals_mm[20]
        );
        assert!((fit.max_mm - fit.residuals_mm[20]).abs() < 1e-12);
    }

    #[test]
    fn reference_holder_fits_design_helix_within_tens_of_micrometres() {
        let fit = fit_helix(&Holder::builtin().sphere_centres()).unwrap();
        let h = fit.helix;
        assert!((h.r_mm - 19.0).abs() < 0.1, "{h:?}");
        assert!((h.rho_rad_per_mm - 0.2565).abs() < 0.005, "{h:?}");
        assert!(wrap_angle(h.phi_rad - 0.3).abs() < 0.05, "{h:?}");
        assert!(fit.rms_mm > 0.005 && fit.rms_mm < 0.2, "rms {}", fit.rms_mm);
    }

    #[test]
    fn too_few_points_is_an_error() {
        assert!(fit_helix(&[Point3::origin(), Point3::new(1.0, 0.0, 1.0)]).is_err());
    }
}

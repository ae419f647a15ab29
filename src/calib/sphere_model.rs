//! The projected-sphere profile: the line integral through a sphere is its chord length,
//! `2 sqrt(R² - ρ²)` at distance ρ from the projected centre (a disc seen edge-on is a
//! hemisphere of values), averaged over the square pixel.
//!
//! The pixel average and its derivatives with respect to the centre (x0, y0) and the
//! radius R are all needed by the sub-pixel fit. The derivatives are taken exactly, not by
//! differentiating samples (whose 1/sqrt singularity at the rim would spoil them):
//! * `∂P/∂x0 = ∫ f(left edge) − f(right edge) dy` (the fundamental theorem), likewise y0;
//! * f is homogeneous of degree 1 in (X, Y, R), so `X f_X + Y f_Y + R f_R = f`; integrating
//!   `X f_X` by parts over the pixel gives `∂P/∂R = (3P − Ex − Ey) / R` with
//!   `Ex = ∫ X f |_{left}^{right} dy`, `Ey` likewise.
//!
//! The 1D integrals along y of the chord are exact (`∫ 2 sqrt(a² − y²) dy =
//! y sqrt(a² − y²) + a² asin(y / a)`), so every derivative is exact; only the area average
//! integrates those exact line integrals over x with an S-point midpoint rule.

/// Midpoint samples across the pixel for the area average.
const SAMPLES: usize = 6;

/// `∫_lo^hi 2 sqrt(a2 − t²) dt` (zero outside |t| < sqrt(a2)).
#[inline]
fn segment(a2: f64, lo: f64, hi: f64) -> f64 {
    if a2 <= 0.0 {
        return 0.0;
    }
    let a = a2.sqrt();
    let (lo, hi) = (lo.clamp(-a, a), hi.clamp(-a, a));
    if hi <= lo {
        return 0.0;
    }
    // A clamped end (the rim) has asin(±1) = ±π/2 exactly: skip the libm call there, as
    // about half of all ends in a fit window are clamped.
    let antiderivative = |t: f64| {
        let s = (t / a).clamp(-1.0, 1.0);
        let angle = if s.abs() == 1.0 {
            s * std::f64::consts::FRAC_PI_2
        } else {
            s.asin()
        };
        t * (a2 - t * t).max(0.0).sqrt() + a2 * angle
    };
    antiderivative(hi) - antiderivative(lo)
}

/// The pixel-averaged chord (in px) of a sphere of projected radius `r_px` whose centre
/// lies at (−dx, −dy) from the pixel centre, i.e. `dx = col − x0`, `dy = row − y0`, and its
/// derivatives: `[P, ∂P/∂x0, ∂P/∂y0, ∂P/∂R]`.
#[inline]
pub fn pixel_chord(dx: f64, dy: f64, r_px: f64) -> [f64; 4] {
    let reach = r_px + std::f64::consts::FRAC_1_SQRT_2;
    if dx * dx + dy * dy >= reach * reach {
        return [0.0; 4];
    }
    let r2 = r_px * r_px;
    let (xl, xr, yb, yt) = (dx - 0.5, dx + 0.5, dy - 0.5, dy + 0.5);
    // Exact line integrals along the four edges.
    let left = segment(r2 - xl * xl, yb, yt);
    let right = segment(r2 - xr * xr, yb, yt);
    let bottom = segment(r2 - yb * yb, xl, xr);
    let top = segment(r2 - yt * yt, xl, xr);
    let s = SAMPLES as f64;
    let mut area = 0.0;
    for a in 0..SAMPLES {
        let x = xl + (a as f64 + 0.5) / s;
        area += segment(r2 - x * x, yb, yt);
    }
    let p = area / s;
    let ex = xr * right - xl * left;
    let ey = yt * top - yb * bottom;
    [p, left - right, bottom - top, (3.0 * p - ex - ey) / r_px]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[inline]
    fn chord(x: f64, y: f64, r2: f64) -> f64 {
        let q = r2 - x * x - y * y;
        if q > 0.0 {
            2.0 * q.sqrt()
        } else {
            0.0
        }
    }

    /// The pixel average by a fine midpoint rule (independent of the S-point rule).
    fn fine_average(dx: f64, dy: f64, r: f64) -> f64 {
        let n = 400;
        let mut sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                let x = dx - 0.5 + (i as f64 + 0.5) / n as f64;
                let y = dy - 0.5 + (j as f64 + 0.5) / n as f64;
                sum += chord(x, y, r * r);
            }
        }
        sum / (n * n) as f64
    }

    #[test]
    fn total_chord_is_sphere_volume() {
        // Σ over all pixels of the pixel average = ∫∫ chord = (4/3) π R³.
        let r = 3.05;
        let (x0, y0) = (0.37, -0.21);
        let mut total = 0.0;
        for c in -6..=6 {
            for rr in -6..=6 {
                total += pixel_chord(c as f64 - x0, rr as f64 - y0, r)[0];
            }
        }
        let volume = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
        assert!(
            (total - volume).abs() < 0.01 * volume,
            "{total} vs {volume}"
        );
    }

    #[test]
    fn average_matches_fine_integration() {
        for &(dx, dy) in &[(0.0, 0.0), (1.3, -0.4), (2.6, 1.1), (-3.0, 0.2)] {
            let p = pixel_chord(dx, dy, 3.05)[0];
            let fine = fine_average(dx, dy, 3.05);
            assert!((p - fine).abs() < 0.02, "({dx},{dy}): {p} vs {fine}");
        }
    }

    #[test]
    fn derivatives_match_finite_differences_of_fine_average() {
        let r = 3.05;
        let h = 1e-3;
        for &(dx, dy) in &[(0.4, 0.2), (1.7, -1.2), (2.5, 0.9), (-1.0, -2.3)] {
            let [_, gx, gy, gr] = pixel_chord(dx, dy, r);
            // x0 enters as dx = col − x0, so ∂/∂x0 = −∂/∂dx.
            let fx = -(fine_average(dx + h, dy, r) - fine_average(dx - h, dy, r)) / (2.0 * h);
            let fy = -(fine_average(dx, dy + h, r) - fine_average(dx, dy - h, r)) / (2.0 * h);
            let fr = (fine_average(dx, dy, r + h) - fine_average(dx, dy, r - h)) / (2.0 * h);
            for (a, b) in [(gx, fx), (gy, fy), (gr, fr)] {
                assert!(
                    (a - b).abs() < 0.03 * (1.0 + b.abs()),
                    "({dx},{dy}): {a} vs {b}"
                );
            }
        }
    }
}

//! Sphere detection: candidates from the top-hat image, then a sub-pixel fit of the
//! projected-sphere profile ([`super::sphere_model`]) on the line integrals themselves,
//! over a local quadratic background.

use super::preprocess::{median5, row_of, top_hat};
use super::sphere_model::pixel_chord;
use crate::geometry::Image;
use nalgebra::{SMatrix, SVector};

/// How to look for spheres in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// The expected projected sphere radius (px); about 3 px in the paper's lab.
    pub sphere_radius_px: f64,
    /// Apply the paper's 5 × 5 median filter before the top-hat (off by default: it
    /// blurs the blob edges the sub-pixel fit relies on, and the fit itself averages noise).
    pub median: bool,
    /// How many spheres the holder has (sets the adaptive threshold).
    pub expected_spheres: usize,
    /// Convergence tolerance of the profile fit's centre and radius (px). The default is
    /// loose because the sphere cost refits every matched sphere over the projected tube.
    pub tolerance_px: f64,
    /// Where to look for candidates (the preprocessing is the costliest step, so only
    /// this rectangle is filtered); `None` for the whole image. The profile fits still
    /// read the full image.
    pub region: Option<Region>,
}

/// A pixel rectangle: columns `col0..col0 + cols`, rows `row0..row0 + rows`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    /// First column (px).
    pub col0: usize,
    /// First row (px).
    pub row0: usize,
    /// Width (px).
    pub cols: usize,
    /// Height (px).
    pub rows: usize,
}

impl Region {
    /// The copy of `image` inside the rectangle (clipped to the image).
    fn crop(&self, image: &Image) -> Image {
        let col0 = self.col0.min(image.cols);
        let col1 = (self.col0 + self.cols).min(image.cols);
        let row1 = (self.row0 + self.rows).min(image.rows);
        let row0 = self.row0.min(row1);
        let mut data = Vec::with_capacity((col1 - col0) * (row1 - row0));
        for r in row0..row1 {
            data.extend_from_slice(&row_of(image, r)[col0..col1]);
        }
        Image {
            cols: col1 - col0,
            rows: row1 - row0,
            data,
        }
    }
}

impl DetectOptions {
    /// Defaults for spheres of projected radius `sphere_radius_px`.
    pub fn new(sphere_radius_px: f64, expected_spheres: usize) -> Self {
        DetectOptions {
            sphere_radius_px,
            median: false,
            expected_spheres,
            tolerance_px: 1e-3,
            region: None,
        }
    }
}

/// One detected sphere projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Sub-pixel centre (col, row), px.
    pub col: f64,
    /// Sub-pixel centre row, px.
    pub row: f64,
    /// Fitted projected radius (px).
    pub radius_px: f64,
    /// Fitted peak line integral above the local background (2 A R).
    pub peak: f64,
    /// Standard deviation of the centre per axis from the fit (px).
    pub sigma_px: f64,
    /// Another detection lies close enough that the two blobs touch: the centre may be
    /// biased, so pose fitting leaves it out.
    pub crowded: bool,
}

/// The result of detection on one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Detections {
    /// Accepted sphere centres.
    pub spheres: Vec<Detection>,
    /// Candidate maxima examined.
    pub candidates: usize,
    /// Robust pixel-noise estimate of the line integrals.
    pub noise_sigma: f64,
}

/// Robust standard deviation of pixel noise from horizontal neighbour differences
/// (the median absolute difference, scaled for a Gaussian; smooth structure cancels).
pub fn noise_sigma(image: &Image) -> f64 {
    let mut diffs: Vec<f32> = Vec::with_capacity(image.data.len() / 5 + 1);
    for r in (0..image.rows).step_by(3) {
        let row = row_of(image, r);
        for c in (0..image.cols.saturating_sub(1)).step_by(2) {
            diffs.push((row[c + 1] - row[c]).abs());
        }
    }
    if diffs.is_empty() {
        return 0.0;
    }
    let mid = diffs.len() / 2;
    let (_, m, _) = diffs.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * *m as f64 / std::f64::consts::SQRT_2
}

/// Finds sphere projections in a line-integral image.
pub fn detect_spheres(line_integrals: &Image, options: &DetectOptions) -> Detections {
    let r0 = options.sphere_radius_px;
    let cropped;
    let (region, origin) = match options.region {
        Some(region) => {
            cropped = region.crop(line_integrals);
            (&cropped, (region.col0, region.row0))
        }
        None => (line_integrals, (0, 0)),
    };
    let filtered;
    let source = if options.median {
        filtered = median5(region);
        &filtered
    } else {
        region
    };
    let noise = noise_sigma(line_integrals);
    let half = (r0.ceil() as usize) + 1;
    let smooth = top_hat(source, half).gaussian_blurred(1.0);
    let candidates: Vec<(usize, usize)> = local_maxima(&smooth, noise, options.expected_spheres)
        .into_iter()
        .map(|(c, r)| (c + origin.0, r + origin.1))
        .collect();
    let mut fits: Vec<(Detection, f64)> = Vec::with_capacity(candidates.len());
    for &(c, r) in &candidates {
        let others: Vec<(usize, usize)> = candidates
            .iter()
            .copied()
            .filter(|&(oc, or)| (oc, or) != (c, r) && oc.abs_diff(c) <= 12 && or.abs_diff(r) <= 12)
            .collect();
        if let Some(fit) = fit_sphere(
            line_integrals,
            c,
            r,
            r0,
            &others,
            noise,
            None,
            None,
            options.tolerance_px,
        ) {
            fits.push(fit);
        }
    }
    // Two candidates on one blob converge to the same centre: keep the better fit.
    fits.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut spheres: Vec<Detection> = Vec::with_capacity(fits.len());
    for (fit, _) in fits {
        if spheres
            .iter()
            .all(|s| (s.col - fit.col).hypot(s.row - fit.row) > 0.5 * r0)
        {
            spheres.push(fit);
        }
    }
    let touch = 2.0 * r0 + 1.5;
    let positions: Vec<(f64, f64)> = spheres.iter().map(|s| (s.col, s.row)).collect();
    for (i, s) in spheres.iter_mut().enumerate() {
        s.crowded = positions
            .iter()
            .enumerate()
            .any(|(j, p)| j != i && (p.0 - s.col).hypot(p.1 - s.row) < touch);
    }
    spheres.sort_by(|a, b| a.row.total_cmp(&b.row).then(a.col.total_cmp(&b.col)));
    Detections {
        spheres,
        candidates: candidates.len(),
        noise_sigma: noise,
    }
}

/// Local maxima of the smoothed top-hat that are round (both Hessian eigenvalues negative
/// and comparable: the tube's rim leaves ridges, not blobs) and above an adaptive threshold.
fn local_maxima(smooth: &Image, noise: f64, expected: usize) -> Vec<(usize, usize)> {
    let (cols, rows) = (smooth.cols, smooth.rows);
    // The blur (σ = 1 px) divides white noise by about 2√π ≈ 3.5.
    let noise_floor = (6.0 * noise / 3.5) as f32;
    let mut maxima: Vec<(f32, usize, usize)> = Vec::new();
    for r in 2..rows.saturating_sub(2) {
        for c in 2..cols.saturating_sub(2) {
            let row = row_of(smooth, r);
            let v = row[c];
            if v <= noise_floor || v < row[c - 1] || v < row[c + 1] {
                continue;
            }
            let mut is_max = true;
            'window: for rr in r - 2..=r + 2 {
                for cc in c - 2..=c + 2 {
                    let o = smooth.at(cc, rr);
                    // Ties broken towards the first pixel in storage order.
                    if o > v || (o == v && (rr, cc) < (r, c)) {
                        is_max = false;
                        break 'window;
                    }
                }
            }
            if !is_max {
                continue;
            }
            let dxx = (smooth.at(c + 1, r) + smooth.at(c - 1, r) - 2.0 * v) as f64;
            let dyy = (smooth.at(c, r + 1) + smooth.at(c, r - 1) - 2.0 * v) as f64;
            let dxy = ((smooth.at(c + 1, r + 1) + smooth.at(c - 1, r - 1))
                - (smooth.at(c + 1, r - 1) + smooth.at(c - 1, r + 1))) as f64
                / 4.0;
            let mean = 0.5 * (dxx + dyy);
            let spread = (0.25 * (dxx - dyy) * (dxx - dyy) + dxy * dxy).sqrt();
            let (flat, steep) = (mean + spread, mean - spread);
            if steep < 0.0 && flat < 0.25 * steep {
                maxima.push((v, c, r));
            }
        }
    }
    maxima.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Spheres are the brightest blobs; anything far dimmer than a typical one is noise or
    // sample texture.
    let k = (expected / 2).min(maxima.len());
    if k > 0 {
        let typical = maxima[k - 1].0;
        maxima.retain(|m| m.0 >= 0.3 * typical);
    }
    maxima.into_iter().map(|(_, c, r)| (c, r)).collect()
}

/// Profile parameters: centre, radius, amplitude, six quadratic background terms and the
/// scale of an optional known background (the projected tube).
const PARAMS: usize = 11;
type Params = SVector<f64, PARAMS>;

/// The linear background terms: six quadratic terms and the known background's scale.
const LINEAR: usize = PARAMS - 4;

/// Residuals and normal equations of the profile model at `p` over the window.
struct WindowFit {
    /// Window pixels (col, row) with their measured line integral.
    pixels: Vec<(f64, f64, f64)>,
    /// Per pixel, the linear terms' regressors (the quadratic basis relative to the window
    /// centre, then the known background or 0).
    basis: Vec<[f64; LINEAR]>,
    /// `Σ basis basisᵀ`: the linear block of JᵀJ does not depend on the parameters, so it
    /// is summed once per window instead of once per iteration.
    linear_jtj: SMatrix<f64, LINEAR, LINEAR>,
    has_known: bool,
}

impl WindowFit {
    fn new(
        image: &Image,
        pixels: &[(usize, usize)],
        known: Option<Vec<f64>>,
        centre: (f64, f64),
    ) -> Self {
        let mut linear_jtj = SMatrix::<f64, LINEAR, LINEAR>::zeros();
        let basis: Vec<[f64; LINEAR]> = pixels
            .iter()
            .enumerate()
            .map(|(n, &(c, r))| {
                let dx = c as f64 - centre.0;
                let dy = r as f64 - centre.1;
                let k = known.as_ref().map_or(0.0, |k| k[n]);
                let b = [1.0, dx, dy, dx * dx, dx * dy, dy * dy, k];
                for a in 0..LINEAR {
                    for e in a..LINEAR {
                        linear_jtj[(a, e)] += b[a] * b[e];
                    }
                }
                b
            })
            .collect();
        WindowFit {
            pixels: pixels
                .iter()
                .map(|&(c, r)| (c as f64, r as f64, image.at(c, r) as f64))
                .collect(),
            basis,
            linear_jtj,
            has_known: known.is_some(),
        }
    }

    /// Model: `A P(col − x0, row − y0; R) + b0 + bx dx + by dy + bxx dx² + bxy dx dy + byy dy²`
    /// `+ s known` with (dx, dy) relative to the window centre;
    /// p = [x0, y0, R, A, b0, bx, by, bxx, bxy, byy, s].
    fn normal_equations(&self, p: &Params) -> (f64, SMatrix<f64, PARAMS, PARAMS>, Params) {
        let mut cost = 0.0;
        let mut jtj = SMatrix::<f64, PARAMS, PARAMS>::zeros();
        let mut jtr = Params::zeros();
        for (&(cf, rf, value), b) in self.pixels.iter().zip(&self.basis) {
            let [pv, gx, gy, gr] = pixel_chord(cf - p[0], rf - p[1], p[2]);
            let mut model = p[3] * pv;
            for (k, bk) in b[..LINEAR - 1].iter().enumerate() {
                model += p[4 + k] * bk;
            }
            model += p[10] * b[LINEAR - 1];
            let res = model - value;
            cost += res * res;
            for (k, bk) in b.iter().enumerate() {
                jtr[4 + k] += bk * res;
            }
            if pv == 0.0 && gx == 0.0 && gy == 0.0 && gr == 0.0 {
                // Outside the sphere's reach the profile terms have no derivative.
                continue;
            }
            let j = [p[3] * gx, p[3] * gy, p[3] * gr, pv];
            // Only the upper triangle; mirrored below.
            for a in 0..4 {
                jtr[a] += j[a] * res;
                for e in a..4 {
                    jtj[(a, e)] += j[a] * j[e];
                }
                for (k, bk) in b.iter().enumerate() {
                    jtj[(a, 4 + k)] += j[a] * bk;
                }
            }
        }
        for a in 0..LINEAR {
            for e in a..LINEAR {
                jtj[(4 + a, 4 + e)] = self.linear_jtj[(a, e)];
            }
        }
        for a in 0..PARAMS {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
        if !self.has_known {
            // The unused scale: keep the normal equations regular.
            jtj[(10, 10)] = 1.0;
        }
        (cost, jtj, jtr)
    }
}

/// Convergence tolerance of a refined fit's centre and radius (px).
const REFINED_TOLERANCE_PX: f64 = 1e-5;

/// A known background of the window (line integral per pixel up to a free scale).
pub type KnownBackground<'a> = &'a dyn Fn(usize, usize) -> f64;

/// Refits a detection with a known background term (e.g. the projected tube at a fitted
/// pose), starting from its centre; `others` are the other detections, whose pixels are
/// masked out. `None` when the refit no longer looks like a sphere.
pub fn refine_detection(
    image: &Image,
    detection: &Detection,
    r0: f64,
    others: &[(usize, usize)],
    noise: f64,
    known: KnownBackground,
) -> Option<Detection> {
    let (c, r) = (detection.col.round(), detection.row.round());
    if c < 0.0 || r < 0.0 || c >= image.cols as f64 || r >= image.rows as f64 {
        return None;
    }
    fit_sphere(
        image,
        c as usize,
        r as usize,
        r0,
        others,
        noise,
        Some(detection),
        Some(known),
        REFINED_TOLERANCE_PX,
    )
    .map(|(d, _)| Detection {
        crowded: detection.crowded,
        ..d
    })
}

/// Fits one sphere profile in the window around pixel (c, r), starting at the centre,
/// radius and peak of `start` (or the pixel and the expected radius); `others` are nearby candidates whose pixels are masked out. Returns the
/// detection and its residual RMS relative to the peak, or `None` when the fit does not
/// look like a sphere.
#[allow(clippy::too_many_arguments)]
fn fit_sphere(
    image: &Image,
    c: usize,
    r: usize,
    r0: f64,
    others: &[(usize, usize)],
    noise: f64,
    start: Option<&Detection>,
    known: Option<KnownBackground>,
    tolerance_px: f64,
) -> Option<(Detection, f64)> {
    let half = (r0 + 2.5).ceil() as isize;
    let mask_radius = r0 + 1.5;
    let mut pixels = Vec::with_capacity(((2 * half + 1) * (2 * half + 1)) as usize);
    for rr in r as isize - half..=r as isize + half {
        for cc in c as isize - half..=c as isize + half {
            if cc < 0 || rr < 0 || cc >= image.cols as isize || rr >= image.rows as isize {
                continue;
            }
            let near_other = others.iter().any(|&(oc, or)| {
                (cc as f64 - oc as f64).hypot(rr as f64 - or as f64) < mask_radius
            });
            if !near_other {
                pixels.push((cc as usize, rr as usize));
            }
        }
    }
    if pixels.len() < 3 * PARAMS {
        return None;
    }
    let known = known.map(|k| pixels.iter().map(|&(pc, pr)| k(pc, pr)).collect());
    let fit = WindowFit::new(image, &pixels, known, (c as f64, r as f64));
    // Start: the background from the window's low values, the amplitude from the peak.
    let mut values: Vec<f32> = pixels.iter().map(|&(pc, pr)| image.at(pc, pr)).collect();
    let mid = values.len() / 4;
    let (_, low, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    let background = *low as f64;
    let peak = image.at(c, r) as f64 - background;
    let mut p = Params::zeros();
    let (x0, y0, radius, peak) = start.map_or((c as f64, r as f64, r0, peak), |d| {
        (d.col, d.row, d.radius_px, d.peak)
    });
    p[0] = x0;
    p[1] = y0;
    p[2] = radius;
    p[3] = peak.max(1e-6) / (2.0 * radius);
    p[4] = background;
    let (mut cost, mut jtj, mut jtr) = fit.normal_equations(&p);
    let mut lambda = 1e-3;
    let mut converged = false;
    for _ in 0..40 {
        let mut damped = jtj;
        for a in 0..PARAMS {
            damped[(a, a)] += lambda * jtj[(a, a)].max(1e-12);
        }
        let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-jtr))) else {
            lambda *= 10.0;
            continue;
        };
        let trial = p + step;
        if !(trial[2] > 0.3 * r0 && trial[2] < 3.0 * r0) {
            lambda *= 10.0;
            continue;
        }
        let (trial_cost, trial_jtj, trial_jtr) = fit.normal_equations(&trial);
        if trial_cost <= cost {
            let small = step[0].abs() < tolerance_px
                && step[1].abs() < tolerance_px
                && step[2].abs() < tolerance_px;
            p = trial;
            cost = trial_cost;
            jtj = trial_jtj;
            jtr = trial_jtr;
            lambda = (lambda / 3.0).max(1e-9);
            if small {
                converged = true;
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e8 {
                converged = true;
                break;
            }
        }
    }
    let n = fit.pixels.len() as f64;
    let residual_rms = (cost / n).sqrt();
    let peak = 2.0 * p[3] * p[2];
    let shift = (p[0] - x0).hypot(p[1] - y0);
    let plausible = converged
        && shift < 2.0
        && p[2] > 0.6 * r0
        && p[2] < 1.6 * r0
        && peak > 6.0 * noise
        && residual_rms < 0.2 * peak;
    if !plausible {
        return None;
    }
    let variance = cost / (n - PARAMS as f64);
    let cov = jtj.try_inverse()?;
    let sigma_px = (0.5 * variance * (cov[(0, 0)] + cov[(1, 1)]))
        .max(0.0)
        .sqrt();
    Some((
        Detection {
            col: p[0],
            row: p[1],
            radius_px: p[2],
            peak,
            sigma_px,
            crowded: false,
        },
        residual_rms / peak,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::synthetic::{render, Blob};
    use rand::{RngExt, SeedableRng};

    /// Spheres at random sub-pixel positions on a sloped, curved background with the
    /// noise of ~20000 counts behind a thick sample.
    #[test]
    fn subpixel_centres_within_target_at_default_noise() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut blobs = Vec::new();
        for i in 0..40 {
            blobs.push(Blob {
                col: 20.0 + (i % 8) as f64 * 22.0 + rng.random::<f64>(),
                row: 20.0 + (i / 8) as f64 * 22.0 + rng.random::<f64>(),
                radius_px: 2.9 + 0.3 * rng.random::<f64>(),
                per_px: 0.1,
            });
        }
        let background = |c: f64, r: f64| 0.8 + 0.004 * c - 0.002 * r + 0.3 * (c / 40.0).sin();
        let img = render(200, 140, &blobs, background, 0.012, 3);
        let found = detect_spheres(&img, &DetectOptions::new(3.05, 40));
        assert_eq!(found.spheres.len(), 40, "{:?}", found.spheres.len());
        let mut sq = 0.0;
        for b in &blobs {
            let d = found
                .spheres
                .iter()
                .map(|s| (s.col - b.col).hypot(s.row - b.row))
                .fold(f64::INFINITY, f64::min);
            sq += d * d;
        }
        let rms = (sq / blobs.len() as f64).sqrt();
        assert!(rms < 0.05, "centre RMS {rms} px");
        assert!(
            (found.noise_sigma - 0.012).abs() < 0.003,
            "noise {}",
            found.noise_sigma
        );
        // Filtering only a rectangle well around the blobs finds the same spheres.
        let mut options = DetectOptions::new(3.05, 40);
        options.region = Some(Region {
            col0: 3,
            row0: 2,
            cols: 194,
            rows: 130,
        });
        let in_region = detect_spheres(&img, &options);
        assert_eq!(in_region.spheres, found.spheres);
    }

    #[test]
    fn ridge_is_not_a_sphere_and_touching_blobs_are_crowded() {
        let blobs = [
            Blob {
                col: 30.0,
                row: 30.0,
                radius_px: 3.0,
                per_px: 0.1,
            },
            Blob {
                col: 35.5,
                row: 30.2,
                radius_px: 3.0,
                per_px: 0.1,
            },
        ];
        // A sharp vertical ridge like the tube's inner tangent.
        let ridge = |c: f64, _r: f64| {
            if c > 60.0 {
                0.5 * (0.0f64).max(1.0 - (c - 60.0) / 3.0)
            } else {
                0.0
            }
        };
        let img = render(90, 60, &blobs, ridge, 0.01, 5);
        let found = detect_spheres(&img, &DetectOptions::new(3.0, 2));
        assert!(
            found.spheres.iter().all(|s| s.col < 50.0),
            "{:?}",
            found.spheres
        );
        assert!(found.spheres.iter().all(|s| s.crowded));
    }
}

//! The noise level of line-integral data, which the automatic parameter choice scales
//! its regularisation to.
//!
//! - With counts, a line integral `−ln(N / N0)` has variance ≈ 1 / N (Poisson), so the
//!   statistical weights are the counts themselves and the weighted residual of a ray is
//!   in units of its own standard deviation.
//! - Without counts, the standard deviation σ is estimated from the data: the median
//!   absolute second difference along detector rows and columns, over all frames. A
//!   second difference cancels the smooth part of a projection (background, and most of
//!   an object's shadow); the median ignores the edges. For white noise of standard
//!   deviation σ, `p[i] − (p[i−1] + p[i+1]) / 2` has standard deviation σ √1.5.

use crate::error::Result;
use crate::geometry::Image;
use rayon::prelude::*;

/// The MAD-to-σ factor of a normal distribution.
const MAD_TO_SIGMA: f64 = 1.482_602_2;

/// Estimated σ of line integrals `projections` (frame-major, rows of `cols`), from
/// frames of `cols × rows` pixels. Returns 0 for data too small to tell.
pub fn line_integral_sigma(projections: &[f32], cols: usize, rows: usize) -> f64 {
    let pixels = cols * rows;
    if pixels == 0 || cols < 3 || rows < 3 {
        return 0.0;
    }
    // Every frame contributes its interior second differences along both axes; a fixed
    // stride keeps the median's input to about 4 million values.
    let frames = projections.len() / pixels;
    let per_frame = 2 * (cols - 2) * (rows - 2);
    let stride = (frames * per_frame).div_ceil(1 << 22).max(1);
    let mut values: Vec<f32> = projections
        .par_chunks(pixels)
        .flat_map_iter(|frame| {
            let mut out = Vec::with_capacity(per_frame / stride + 1);
            let mut counter = 0usize;
            for r in 1..rows - 1 {
                for c in 1..cols - 1 {
                    counter += 1;
                    if !counter.is_multiple_of(stride) {
                        continue;
                    }
                    let at = |c: usize, r: usize| frame[r * cols + c];
                    let p = at(c, r);
                    out.push((p - 0.5 * (at(c - 1, r) + at(c + 1, r))).abs());
                    out.push((p - 0.5 * (at(c, r - 1) + at(c, r + 1))).abs());
                }
            }
            out
        })
        .collect();
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let (_, median, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    *median as f64 * MAD_TO_SIGMA / 1.5f64.sqrt()
}

/// The statistical weights of one frame's line integrals from its counts and dark:
/// W = N − dark (the inverse variance of `−ln(N / N0)`), at least half a count so a dark
/// pixel keeps a small weight. With `bin` > 1 the weights are those of the B × B block
/// means: B² / mean(1 / N) (the variance of a mean of B² independent values).
pub fn counts_weights(counts: &Image, dark: Option<&Image>, bin: usize) -> Result<Vec<f32>> {
    let variance = Image {
        cols: counts.cols,
        rows: counts.rows,
        data: counts
            .data
            .iter()
            .enumerate()
            .map(|(i, &n)| 1.0 / (n - dark.map_or(0.0, |d| d.data[i])).max(0.5))
            .collect(),
    };
    let binned = crate::sim::binned(&variance, bin)?;
    let blocks = (bin * bin) as f32;
    Ok(binned.data.iter().map(|&v| blocks / v).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    #[test]
    fn sigma_of_noisy_projections_of_a_sphere() {
        // Two 64 × 64 frames: the exact projection of a sphere (radius 20 px, μ = 0.03
        // per px, the walnut's shell at the paper's magnification) over a flat
        // background, plus N(0, 0.005).
        let (cols, rows) = (64, 64);
        let mut rng = StdRng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.005).unwrap();
        let mut data = Vec::new();
        for _ in 0..2 {
            for r in 0..rows {
                for c in 0..cols {
                    let d2 = (c as f64 - 31.5).powi(2) + (r as f64 - 30.0).powi(2);
                    let chord = 2.0 * (400.0 - d2).max(0.0).sqrt();
                    data.push((0.03 * chord + noise.sample(&mut rng)) as f32);
                }
            }
        }
        let sigma = line_integral_sigma(&data, cols, rows);
        // The shadow's own curvature biases the estimate upwards (measured +15 % here,
        // +7 % on the walnut's projections); the TV weight's factor is tuned with it.
        assert!(sigma > 0.005 && sigma < 0.006, "σ estimate {sigma}");
    }
}

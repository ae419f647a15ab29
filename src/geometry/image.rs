//! The detector image: one frame's pixel values on a detector grid, as calibration,
//! simulation and reconstruction pass them around (files are read and written by `io`),
//! and the one Gaussian blur both the simulated detector and sphere detection use.

use rayon::prelude::*;

/// A single-channel image, row-major (`data[row * cols + col]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub cols: usize,
    /// Height in pixels.
    pub rows: usize,
    /// Pixel values.
    pub data: Vec<f32>,
}

impl Image {
    /// An image of `cols × rows` zeros.
    pub fn zeros(cols: usize, rows: usize) -> Self {
        Image::filled(cols, rows, 0.0)
    }

    /// An image of `cols × rows` pixels all equal to `value`.
    pub fn filled(cols: usize, rows: usize, value: f32) -> Self {
        Image {
            cols,
            rows,
            data: vec![value; cols * rows],
        }
    }

    /// Value at (col, row).
    pub fn at(&self, col: usize, row: usize) -> f32 {
        self.data[row * self.cols + col]
    }

    /// The image convolved with a normalised Gaussian of `sigma_px` (separable, kernel cut
    /// at 4σ, where the lost tail narrows σ by 0.05 %; edges extended by their border
    /// value; sums in f64); `sigma_px <= 0` returns a copy.
    pub fn gaussian_blurred(&self, sigma_px: f64) -> Image {
        if sigma_px.is_nan() || sigma_px <= 0.0 {
            return self.clone();
        }
        let radius = (4.0 * sigma_px).ceil() as isize;
        let mut kernel: Vec<f64> = (-radius..=radius)
            .map(|k| (-(k as f64).powi(2) / (2.0 * sigma_px * sigma_px)).exp())
            .collect();
        let total: f64 = kernel.iter().sum();
        kernel.iter_mut().for_each(|k| *k /= total);
        let (cols, rows) = (self.cols, self.rows);
        let mut horizontal = vec![0.0f32; cols * rows];
        horizontal
            .par_chunks_mut(cols)
            .enumerate()
            .for_each(|(r, out)| {
                let line = &self.data[r * cols..(r + 1) * cols];
                for (c, o) in out.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for (k, w) in kernel.iter().enumerate() {
                        let cc = (c as isize + k as isize - radius).clamp(0, cols as isize - 1);
                        acc += w * line[cc as usize] as f64;
                    }
                    *o = acc as f32;
                }
            });
        let mut data = vec![0.0f32; cols * rows];
        data.par_chunks_mut(cols).enumerate().for_each(|(r, out)| {
            for (c, o) in out.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (k, w) in kernel.iter().enumerate() {
                    let rr = (r as isize + k as isize - radius).clamp(0, rows as isize - 1);
                    acc += w * horizontal[rr as usize * cols + c] as f64;
                }
                *o = acc as f32;
            }
        });
        Image { cols, rows, data }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sampled Gaussian of `sigma` cut at 4σ and normalised, at integer offset `k`.
    fn kernel_weight(k: i64, sigma: f64) -> f64 {
        let radius = (4.0 * sigma).ceil() as i64;
        let g = |x: i64| (-((x * x) as f64) / (2.0 * sigma * sigma)).exp();
        if k.abs() > radius {
            return 0.0;
        }
        g(k) / (-radius..=radius).map(g).sum::<f64>()
    }

    #[test]
    fn blurred_impulse_is_the_separable_sampled_gaussian() {
        let (n, centre, sigma) = (41, 20usize, 2.0);
        let mut img = Image::zeros(n, n);
        img.data[centre * n + centre] = 1.0;
        let b = img.gaussian_blurred(sigma);
        let mut worst: f64 = 0.0;
        for r in 0..n {
            for c in 0..n {
                let expected = kernel_weight(c as i64 - centre as i64, sigma)
                    * kernel_weight(r as i64 - centre as i64, sigma);
                worst = worst.max((b.at(c, r) as f64 - expected).abs());
            }
        }
        assert!(worst < 1e-8, "impulse response off by {worst}");
        let mass: f64 = b.data.iter().map(|&v| v as f64).sum();
        assert!((mass - 1.0).abs() < 1e-6, "mass {mass}");
        // The 4σ cut keeps the spread within 0.1 % of σ² = 4.
        let var: f64 = (0..n)
            .map(|c| b.at(c, centre) as f64 * (c as f64 - centre as f64).powi(2))
            .sum::<f64>()
            / (0..n).map(|c| b.at(c, centre) as f64).sum::<f64>();
        assert!((var - 4.0).abs() < 4e-3, "{var}");
    }

    #[test]
    fn blur_keeps_constants_and_ramps_and_extends_edges() {
        // A symmetric kernel leaves a linear ramp unchanged away from the edges; at the
        // edges the border value is extended, so a constant stays constant everywhere.
        let (cols, rows) = (30, 12);
        let ramp = Image {
            cols,
            rows,
            data: (0..cols * rows)
                .map(|i| 0.5 * (i % cols) as f32 + 3.0)
                .collect(),
        };
        let b = ramp.gaussian_blurred(1.5);
        let radius: usize = 6;
        for r in 0..rows {
            for c in radius..cols - radius {
                assert!((b.at(c, r) - ramp.at(c, r)).abs() < 1e-5, "({c}, {r})");
            }
        }
        // At column 0 the ramp is clamped: the blur is Σ w_k · value(max(k, 0)) > value(0).
        let expected_edge: f64 = (-(radius as i64)..=radius as i64)
            .map(|k| kernel_weight(k, 1.5) * (0.5 * k.max(0) as f64 + 3.0))
            .sum();
        assert!((b.at(0, 5) as f64 - expected_edge).abs() < 1e-5);
        let flat = Image::filled(7, 5, 2.0).gaussian_blurred(3.0);
        assert!(flat.data.iter().all(|v| (v - 2.0).abs() < 1e-6));
        assert_eq!(ramp.gaussian_blurred(0.0), ramp);
    }
}

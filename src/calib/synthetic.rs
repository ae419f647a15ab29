//! Test images made from the analytic sphere chord (not a renderer: no cylinder, no sample;
//! a smooth background and Gaussian noise stand in for them).

use crate::geometry::Image;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// A sphere blob: centre (col, row) px, projected radius px, line integral per px of chord.
#[derive(Debug, Clone, Copy)]
pub struct Blob {
    pub col: f64,
    pub row: f64,
    pub radius_px: f64,
    pub per_px: f64,
}

/// Renders blobs with 10 × 10 samples per pixel over `background(col, row)`, plus white
/// Gaussian noise of `noise_sigma`.
pub fn render(
    cols: usize,
    rows: usize,
    blobs: &[Blob],
    background: impl Fn(f64, f64) -> f64,
    noise_sigma: f64,
    seed: u64,
) -> Image {
    let mut img = Image::zeros(cols, rows);
    for r in 0..rows {
        for c in 0..cols {
            img.data[r * cols + c] = background(c as f64, r as f64) as f32;
        }
    }
    let n = 10;
    for b in blobs {
        let reach = b.radius_px.ceil() as isize + 1;
        for r in b.row.round() as isize - reach..=b.row.round() as isize + reach {
            for c in b.col.round() as isize - reach..=b.col.round() as isize + reach {
                if c < 0 || r < 0 || c >= cols as isize || r >= rows as isize {
                    continue;
                }
                let mut sum = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        let x = c as f64 - 0.5 + (i as f64 + 0.5) / n as f64 - b.col;
                        let y = r as f64 - 0.5 + (j as f64 + 0.5) / n as f64 - b.row;
                        let q = b.radius_px * b.radius_px - x * x - y * y;
                        if q > 0.0 {
                            sum += 2.0 * q.sqrt();
                        }
                    }
                }
                img.data[r as usize * cols + c as usize] +=
                    (b.per_px * sum / (n * n) as f64) as f32;
            }
        }
    }
    if noise_sigma > 0.0 {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let normal = Normal::new(0.0, noise_sigma).expect("valid sigma");
        for v in &mut img.data {
            *v += normal.sample(&mut rng) as f32;
        }
    }
    img
}

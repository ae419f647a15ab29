//! The detector's own effects on an image: Gaussian blur (focal spot and scintillator)
//! and pixel binning.

use crate::error::{Error, Result};
use crate::geometry::Image;
use rayon::prelude::*;

/// The mean of each `factor × factor` block of `image` (docs/formats.md: the principal point
/// moves to `(c - (factor - 1) / 2) / factor`, see [`crate::geometry::Detector::binned`]).
pub fn binned(image: &Image, factor: usize) -> Result<Image> {
    if factor == 0 || !image.cols.is_multiple_of(factor) || !image.rows.is_multiple_of(factor) {
        return Err(Error::invalid(format!(
            "cannot bin a {} × {} image by {factor}: the size must be a multiple of the factor",
            image.cols, image.rows
        )));
    }
    if factor == 1 {
        return Ok(image.clone());
    }
    let (cols, rows) = (image.cols / factor, image.rows / factor);
    let scale = 1.0 / (factor * factor) as f64;
    let mut data = vec![0.0f32; cols * rows];
    data.par_chunks_mut(cols).enumerate().for_each(|(r, out)| {
        for (c, o) in out.iter_mut().enumerate() {
            let mut sum = 0.0f64;
            for rr in r * factor..(r + 1) * factor {
                let line =
                    &image.data[rr * image.cols + c * factor..rr * image.cols + (c + 1) * factor];
                sum += line.iter().map(|&v| v as f64).sum::<f64>();
            }
            *o = (sum * scale) as f32;
        }
    });
    Ok(Image { cols, rows, data })
}

/// `image` convolved with a normalised Gaussian of `sigma_px` (separable, kernel cut at
/// 4σ, edges extended by their border value); `sigma_px <= 0` returns a copy.
pub fn blurred(image: &Image, sigma_px: f64) -> Image {
    if sigma_px.is_nan() || sigma_px <= 0.0 {
        return image.clone();
    }
    let radius = (4.0 * sigma_px).ceil() as isize;
    let mut kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k as f64).powi(2) / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let (cols, rows) = (image.cols, image.rows);
    let mut horizontal = vec![0.0f32; cols * rows];
    horizontal
        .par_chunks_mut(cols)
        .enumerate()
        .for_each(|(r, out)| {
            let line = &image.data[r * cols..(r + 1) * cols];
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binning_averages_blocks() {
        let img = Image {
            cols: 4,
            rows: 2,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
        };
        let b = binned(&img, 2).unwrap();
        assert_eq!((b.cols, b.rows), (2, 1));
        assert_eq!(b.data, vec![3.5, 5.5]);
        assert!(binned(&img, 3).is_err());
    }

    #[test]
    fn blur_keeps_mass_and_spreads_by_sigma() {
        let mut img = Image::zeros(41, 41);
        img.data[20 * 41 + 20] = 1.0;
        let b = blurred(&img, 2.0);
        let mass: f64 = b.data.iter().map(|&v| v as f64).sum();
        assert!((mass - 1.0).abs() < 1e-6);
        let var: f64 = (0..41)
            .map(|c| b.at(c, 20) as f64 * (c as f64 - 20.0).powi(2))
            .sum::<f64>()
            / (0..41).map(|c| b.at(c, 20) as f64).sum::<f64>();
        assert!((var - 4.0).abs() < 0.05, "{var}");
    }
}

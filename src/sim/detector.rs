//! Pixel binning, the detector's own averaging of B × B pixels (its blur, focal spot and
//! scintillator, is [`Image::gaussian_blurred`]).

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
}

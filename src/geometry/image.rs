//! The detector image: one frame's pixel values on a detector grid, as calibration,
//! simulation and reconstruction pass them around (files are read and written by `io`).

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
}

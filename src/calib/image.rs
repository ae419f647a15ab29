//! A single-channel f32 image in detector pixels: (col, row) with col fastest.

/// A detector image of `cols × rows` f32 values, row-major (col fastest); pixel (col, row)
/// has its centre at integer coordinates (FORMATS.md "Detector").
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub cols: usize,
    /// Height in pixels.
    pub rows: usize,
    /// Values, `data[row * cols + col]`.
    pub data: Vec<f32>,
}

impl Image {
    /// An image of zeros.
    pub fn zeros(cols: usize, rows: usize) -> Self {
        Image {
            cols,
            rows,
            data: vec![0.0; cols * rows],
        }
    }

    /// Wraps row-major values; `None` when the length is not `cols × rows`.
    pub fn from_vec(cols: usize, rows: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == cols * rows).then_some(Image { cols, rows, data })
    }

    /// The value at (col, row).
    #[inline]
    pub fn at(&self, col: usize, row: usize) -> f32 {
        self.data[row * self.cols + col]
    }

    /// One row as a slice.
    #[inline]
    pub fn row(&self, row: usize) -> &[f32] {
        &self.data[row * self.cols..(row + 1) * self.cols]
    }
}

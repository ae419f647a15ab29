//! Files: manifests (docs/formats.md), TIFF frames, MetaImage volumes, PNG previews, STL
//! meshes, and the atomic write that keeps partial outputs from ever looking complete.

mod atomic;
pub mod frames;
pub mod manifest;
pub mod mhd;
pub mod outputs;
pub mod png;
pub mod staging;
pub mod stl;
pub mod tiff;

pub use atomic::{atomic_write, atomic_write_bytes, write_json};

/// MemAvailable from /proc/meminfo in bytes; `None` where it cannot be read.
pub fn available_memory_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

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

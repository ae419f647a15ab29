//! The demo's side-by-side figure (the paper's figure 4): centre slices of several volumes
//! in one PNG, one column per volume, one row per slice plane, one shared window.

use crate::error::Result;
use crate::geometry::Volume;
use crate::io::png::{centre_slices, percentile_window, to_gray, write_rgb_png};
use image::{Rgb, RgbImage};
use std::path::Path;

/// Gap between panels (px).
const GAP_PX: u32 = 4;

/// Writes `columns` (each a volume on the same grid) as a grid of centre slices
/// (rows: xy, xz, yz) to `path`, every panel scaled by `zoom` (nearest neighbour) and
/// windowed with the 0.5 / 99.5 percentiles of the first volume.
pub fn write_side_by_side(path: &Path, columns: &[&Volume], zoom: u32) -> Result<()> {
    let (lo, hi) = percentile_window(&columns[0].data, 0.5, 99.5);
    let panels: Vec<Vec<image::GrayImage>> = columns
        .iter()
        .map(|v| {
            centre_slices(v)
                .into_iter()
                .map(|(w, h, values)| to_gray(w, h, &values, lo, hi))
                .collect()
        })
        .collect();
    let col_width = panels[0].iter().map(|p| p.width()).max().unwrap_or(1) * zoom;
    let row_heights: Vec<u32> = panels[0].iter().map(|p| p.height() * zoom).collect();
    let width = columns.len() as u32 * (col_width + GAP_PX) + GAP_PX;
    let height = row_heights.iter().map(|h| h + GAP_PX).sum::<u32>() + GAP_PX;
    let mut canvas = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    for (c, column) in panels.iter().enumerate() {
        let x0 = GAP_PX + c as u32 * (col_width + GAP_PX);
        let mut y0 = GAP_PX;
        for (r, panel) in column.iter().enumerate() {
            for y in 0..panel.height() * zoom {
                for x in 0..panel.width() * zoom {
                    let g = panel.get_pixel(x / zoom, y / zoom)[0];
                    canvas.put_pixel(x0 + x, y0 + y, Rgb([g, g, g]));
                }
            }
            y0 += row_heights[r] + GAP_PX;
        }
    }
    write_rgb_png(path, &canvas)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VolumeGrid;

    #[test]
    fn figure_has_one_column_per_volume() {
        let grid = VolumeGrid::centred([6, 5, 4], 1.0, [0.0; 3]).unwrap();
        let a = Volume {
            grid,
            data: (0..grid.len()).map(|i| i as f32).collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("fig.png");
        write_side_by_side(&p, &[&a, &a, &a], 2).unwrap();
        let img = image::open(&p).unwrap();
        assert_eq!(img.width(), 3 * (12 + GAP_PX) + GAP_PX);
        assert_eq!(
            img.height(),
            (10 + GAP_PX) + (8 + GAP_PX) + (8 + GAP_PX) + GAP_PX
        );
    }
}

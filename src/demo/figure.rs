//! The demo's side-by-side figure (the paper's figure 4): centre slices of several volumes
//! in one PNG, one labelled column per volume, one labelled row per slice plane, one shared
//! grey window shown as a bar, and a scale bar.

use crate::error::Result;
use crate::figure::slices::{annotate_slice, centre_views, draw_slice, SliceView};
use crate::figure::{draw_text, draw_text_vertical, grey_bar, Anchor, Rect, BLACK, GREY, WHITE};
use crate::geometry::Volume;
use crate::io::png::{percentile_window, write_rgb_png};
use image::{Rgb, RgbImage};
use std::path::Path;

/// Gap between panels (px).
const GAP_PX: u32 = 4;
/// Room left of the panels for the row labels (px).
const LEFT_PX: u32 = 34;
/// Room above the panels for the title and the column headers (px).
const TOP_PX: u32 = 84;
/// Room under the panels for the grey bar (px).
const BOTTOM_PX: u32 = 66;
const TEXT_PX: f32 = 15.0;

/// One column of the figure: a name ("calibrated"), what it is ("calibrated poses") and
/// the volume.
pub struct Column<'a> {
    /// Short name, the column's header.
    pub name: &'a str,
    /// A second header line saying what the volume is.
    pub detail: &'a str,
    /// The volume (all columns on the same grid).
    pub volume: &'a Volume,
}

/// Writes `columns` as a grid of centre slices (rows: xy, xz, yz) to `path`, every panel
/// scaled by `zoom` (nearest neighbour) and windowed with the 0.5 / 99.5 percentiles of
/// the first volume.
pub fn write_side_by_side(path: &Path, columns: &[Column], zoom: u32) -> Result<()> {
    write_rgb_png(path, &side_by_side(columns, zoom))
}

/// The figure of [`write_side_by_side`].
pub fn side_by_side(columns: &[Column], zoom: u32) -> RgbImage {
    let window = percentile_window(&columns[0].volume.data, 0.5, 99.5);
    let views: Vec<[SliceView; 3]> = columns.iter().map(|c| centre_views(c.volume)).collect();
    let col_width = views[0].iter().map(|v| v.width as u32).max().unwrap_or(1) * zoom;
    let row_heights: Vec<u32> = views[0].iter().map(|v| v.height as u32 * zoom).collect();
    let width = LEFT_PX + columns.len() as u32 * (col_width + GAP_PX) + GAP_PX;
    let height = TOP_PX + row_heights.iter().map(|h| h + GAP_PX).sum::<u32>() + GAP_PX + BOTTOM_PX;
    let mut canvas = RgbImage::from_pixel(width, height, Rgb(WHITE));
    let g = &columns[0].volume.grid;
    let title = format!(
        "Centre slices: {} × {} × {} voxels of {} mm",
        g.size[0], g.size[1], g.size[2], g.voxel_mm[0]
    );
    draw_text(
        &mut canvas,
        &title,
        (LEFT_PX as i32, 6),
        Anchor::TopLeft,
        19.0,
        BLACK,
    );
    for (c, (column, planes)) in columns.iter().zip(&views).enumerate() {
        let x0 = (LEFT_PX + GAP_PX + c as u32 * (col_width + GAP_PX)) as i32;
        let mid = x0 + col_width as i32 / 2;
        draw_text(
            &mut canvas,
            column.name,
            (mid, TOP_PX as i32 - 26),
            Anchor::BottomCentre,
            17.0,
            BLACK,
        );
        draw_text(
            &mut canvas,
            column.detail,
            (mid, TOP_PX as i32 - 6),
            Anchor::BottomCentre,
            TEXT_PX - 2.0,
            GREY,
        );
        let mut y0 = (TOP_PX + GAP_PX) as i32;
        for (r, view) in planes.iter().enumerate() {
            let rect = draw_slice(&mut canvas, view, (x0, y0), zoom, window);
            let last = c + 1 == columns.len();
            annotate_slice(&mut canvas, rect, view, zoom, last, TEXT_PX - 2.0);
            if c == 0 {
                let label = format!("{} plane, {}", view.plane, view.at);
                let at = (LEFT_PX as i32 / 2, y0 + row_heights[r] as i32 / 2);
                draw_text_vertical(
                    &mut canvas,
                    &label,
                    at,
                    Anchor::Centre,
                    TEXT_PX - 1.0,
                    BLACK,
                );
            }
            y0 += (row_heights[r] + GAP_PX) as i32;
        }
    }
    let bar_w = (width - LEFT_PX - 2 * GAP_PX).min(520);
    let bar = Rect::new(
        (LEFT_PX + GAP_PX) as i32,
        (height - BOTTOM_PX + 10) as i32,
        bar_w,
        12,
    );
    let caption = format!(
        "grey window (1/mm), all panels: 0.5–99.5 percentiles of the {}",
        columns[0].name
    );
    grey_bar(
        &mut canvas,
        bar,
        (window.0 as f64, window.1 as f64),
        &caption,
        TEXT_PX - 2.0,
    );
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VolumeGrid;

    /// One column per volume, each headed by its name: the header strip above a column
    /// carries ink, the gap between headers does not.
    #[test]
    fn figure_has_one_labelled_column_per_volume() {
        let grid = VolumeGrid::centred([60, 50, 40], 0.5, [0.0; 3]).unwrap();
        let a = Volume {
            grid,
            data: (0..grid.len()).map(|i| i as f32).collect(),
        };
        let names = ["reference", "uncalibrated", "calibrated"];
        let columns: Vec<Column> = names
            .iter()
            .map(|n| Column {
                name: n,
                detail: "poses",
                volume: &a,
            })
            .collect();
        let img = side_by_side(&columns, 2);
        let col_w = 120;
        assert_eq!(img.width(), LEFT_PX + 3 * (col_w + GAP_PX) + GAP_PX);
        assert_eq!(
            img.height(),
            TOP_PX + (100 + GAP_PX) + (80 + GAP_PX) + (80 + GAP_PX) + GAP_PX + BOTTOM_PX
        );
        let header_y = TOP_PX - 34;
        for c in 0..3 {
            let x0 = LEFT_PX + GAP_PX + c * (col_w + GAP_PX);
            let ink = (x0..x0 + col_w)
                .filter(|&x| img.get_pixel(x, header_y)[0] < 128)
                .count();
            assert!(ink > 3, "column {c} has no header");
        }
    }
}

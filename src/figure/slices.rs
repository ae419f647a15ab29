//! Labelled slice panels of volumes: the centre planes with their axis directions, the
//! plane's position, a scale bar and the grey-level window, for `reconstruct`'s previews
//! and the demo's side-by-side figure.

use super::text::{draw_label, draw_text, Anchor};
use super::{grey_bar, scale_bar, Rect, BLACK, WHITE};
use crate::geometry::Volume;
use image::RgbImage;

/// One centre slice and what a reader needs to know about it.
pub struct SliceView {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// Values, row by row.
    pub values: Vec<f32>,
    /// Millimetres per pixel across (the voxel size along the horizontal axis).
    pub mm_per_px: f64,
    /// The plane's name, e.g. "xy".
    pub plane: &'static str,
    /// Where it cuts, e.g. "z = 0.2 mm".
    pub at: String,
    /// Axis along the width (increasing to the right) and down the height.
    pub axes: (&'static str, &'static str),
}

/// The three centre slices (xy, xz, yz) of `volume` with their labels.
pub fn centre_views(volume: &Volume) -> [SliceView; 3] {
    let g = &volume.grid;
    let centre = |axis: usize| {
        let k = g.size[axis] / 2;
        g.origin_mm[axis] + k as f64 * g.voxel_mm[axis]
    };
    let [xy, xz, yz] = crate::io::png::centre_slices(volume);
    let view =
        |(w, h, values): (usize, usize, Vec<f32>), plane, cut: usize, across: usize, axes| {
            SliceView {
                width: w,
                height: h,
                values,
                mm_per_px: g.voxel_mm[across],
                plane,
                at: format!("{} = {:.1} mm", ["x", "y", "z"][cut], centre(cut)),
                axes,
            }
        };
    [
        view(xy, "xy", 2, 0, ("x", "y")),
        view(xz, "xz", 1, 0, ("x", "z")),
        view(yz, "yz", 0, 1, ("y", "z")),
    ]
}

/// Draws `view` windowed to [lo, hi] and scaled by `zoom` (nearest neighbour) with its
/// top-left corner at (x, y); returns the panel's rectangle.
pub fn draw_slice(
    img: &mut RgbImage,
    view: &SliceView,
    (x, y): (i32, i32),
    zoom: u32,
    (lo, hi): (f32, f32),
) -> Rect {
    let scale = 255.0 / (hi - lo);
    let rect = Rect::new(x, y, view.width as u32 * zoom, view.height as u32 * zoom);
    for py in 0..rect.h {
        for px in 0..rect.w {
            let v = view.values[(py / zoom) as usize * view.width + (px / zoom) as usize];
            let g = ((v - lo) * scale).clamp(0.0, 255.0) as u8;
            let (ix, iy) = (x + px as i32, y + py as i32);
            if ix >= 0 && iy >= 0 && (ix as u32) < img.width() && (iy as u32) < img.height() {
                img.put_pixel(ix as u32, iy as u32, image::Rgb([g, g, g]));
            }
        }
    }
    rect
}

/// Marks a drawn slice: the axis directions in its top-left corner and, if `scale`, a
/// scale bar in its bottom-left corner (`zoom` screen pixels per slice pixel).
pub fn annotate_slice(
    img: &mut RgbImage,
    rect: Rect,
    view: &SliceView,
    zoom: u32,
    scale: bool,
    size_px: f32,
) {
    let label = format!("{} →, {} ↓", view.axes.0, view.axes.1);
    draw_label(
        img,
        &label,
        (rect.x + 3, rect.y + 3),
        Anchor::TopLeft,
        size_px,
        WHITE,
        BLACK,
        0.55,
    );
    if scale {
        let px_per_mm = zoom as f64 / view.mm_per_px;
        let at = (rect.x + 10, rect.bottom() - 10);
        scale_bar(img, at, px_per_mm, rect.w / 3, size_px, [255, 220, 0]);
    }
}

/// An integer zoom that makes a `w` × `h` slice at least `min_px` on its longer side
/// (at most 8).
pub fn zoom_for(w: usize, h: usize, min_px: usize) -> u32 {
    let longest = w.max(h).max(1);
    min_px.div_ceil(longest).clamp(1, 8) as u32
}

/// A single labelled slice figure: `title` over the slice, its axes and scale, and the
/// grey-level window `(lo, hi)` as a bar under it.
pub fn slice_figure(
    view: &SliceView,
    title: &str,
    window: (f32, f32),
    window_note: &str,
) -> RgbImage {
    const TEXT_PX: f32 = 15.0;
    let zoom = zoom_for(view.width, view.height, 360);
    let (w, h) = (view.width as u32 * zoom, view.height as u32 * zoom);
    let margin = 16;
    let title_w = super::text_size(17.0, title).0;
    let width = (w + 2 * margin).max(title_w + 2 * margin).max(420);
    let height = h + 48 + 80;
    let mut img = RgbImage::from_pixel(width, height, image::Rgb(WHITE));
    draw_text(
        &mut img,
        title,
        (margin as i32, 6),
        Anchor::TopLeft,
        17.0,
        BLACK,
    );
    let subtitle = format!("{} plane at {}", view.plane, view.at);
    draw_text(
        &mut img,
        &subtitle,
        (margin as i32, 27),
        Anchor::TopLeft,
        TEXT_PX,
        BLACK,
    );
    let x0 = ((width - w) / 2) as i32;
    let rect = draw_slice(&mut img, view, (x0, 48), zoom, window);
    annotate_slice(&mut img, rect, view, zoom, true, TEXT_PX);
    let bar = Rect::new(margin as i32, rect.bottom() + 12, width - 2 * margin, 12);
    let caption = format!("grey window (1/mm){window_note}");
    grey_bar(
        &mut img,
        bar,
        (window.0 as f64, window.1 as f64),
        &caption,
        TEXT_PX - 1.0,
    );
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VolumeGrid;

    #[test]
    fn views_name_their_planes_and_positions() {
        let grid = VolumeGrid::centred([4, 6, 8], 0.5, [0.0; 3]).unwrap();
        let vol = Volume::zeros(grid);
        let [xy, xz, yz] = centre_views(&vol);
        assert_eq!((xy.plane, xy.axes), ("xy", ("x", "y")));
        assert_eq!((yz.width, yz.height), (6, 8));
        assert_eq!(
            xz.at,
            format!("y = {:.1} mm", grid.origin_mm[1] + 3.0 * 0.5)
        );
        let img = slice_figure(&xy, "vol.raw", (0.0, 1.0), "");
        let zoom = zoom_for(4, 6, 360);
        assert_eq!(zoom, 8);
        assert!(img.height() >= 6 * 8 + 100);
        // The title is inked in the top strip; the slice (all zeros) is black.
        let top_ink = (0..img.width())
            .filter(|&x| img.get_pixel(x, 14)[0] < 128)
            .count();
        assert!(top_ink > 5);
    }
}

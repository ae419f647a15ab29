//! Legends, scale bars and grey-level bars.

use super::text::{draw_text, text_size, Anchor};
use super::{draw_line, fill_rect, format_value, stroke_rect, Colour, Rect, BLACK, WHITE};
use image::RgbImage;
use imageproc::drawing::{draw_cross_mut, draw_filled_circle_mut, draw_hollow_circle_mut};

/// The symbol of a legend entry, drawn as in the figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Marker {
    /// A short solid line.
    Line,
    /// A short dashed line.
    Dashed,
    /// A filled square (areas, silhouettes).
    Patch,
    /// A hollow circle.
    Circle,
    /// A filled dot.
    Dot,
    /// An upright cross.
    Cross,
    /// A diagonal cross (failed frames).
    XMark,
}

/// Draws `marker` centred at (x, y), `size` px across.
pub fn draw_marker(img: &mut RgbImage, marker: Marker, (x, y): (i32, i32), size: i32, c: Colour) {
    let r = (size / 2).max(2);
    let (fx, fy, fr) = (x as f32, y as f32, r as f32);
    match marker {
        Marker::Line => draw_line(img, (fx - fr * 1.5, fy), (fx + fr * 1.5, fy), c, 2, None),
        Marker::Dashed => draw_line(
            img,
            (fx - fr * 1.5, fy),
            (fx + fr * 1.5, fy),
            c,
            2,
            Some(3.0),
        ),
        Marker::Patch => fill_rect(
            img,
            Rect::new(x - r, y - r, 2 * r as u32, 2 * r as u32),
            c,
            1.0,
        ),
        Marker::Circle => draw_hollow_circle_mut(img, (x, y), r, image::Rgb(c)),
        Marker::Dot => draw_filled_circle_mut(img, (x, y), (r / 2).max(2), image::Rgb(c)),
        Marker::Cross => {
            draw_cross_mut(img, image::Rgb(c), x, y);
            draw_line(img, (fx - fr, fy), (fx + fr, fy), c, 1, None);
            draw_line(img, (fx, fy - fr), (fx, fy + fr), c, 1, None);
        }
        Marker::XMark => {
            draw_line(img, (fx - fr, fy - fr), (fx + fr, fy + fr), c, 2, None);
            draw_line(img, (fx - fr, fy + fr), (fx + fr, fy - fr), c, 2, None);
        }
    }
}

/// A boxed legend: one row per entry, its marker then its label.
#[derive(Debug, Clone)]
pub struct Legend {
    size_px: f32,
    entries: Vec<(Marker, Colour, String)>,
}

impl Legend {
    /// An empty legend with text `size_px` high.
    pub fn new(size_px: f32) -> Self {
        Legend {
            size_px,
            entries: Vec::new(),
        }
    }

    /// Adds an entry.
    pub fn entry(mut self, marker: Marker, colour: Colour, label: impl Into<String>) -> Self {
        self.entries.push((marker, colour, label.into()));
        self
    }

    /// Width of the marker column (px).
    fn marker_px(&self) -> u32 {
        (self.size_px * 1.8).ceil() as u32
    }

    /// Size of the drawn legend (px).
    pub fn size(&self) -> (u32, u32) {
        let line = self.size_px.ceil() as u32 + 4;
        let text_w = self
            .entries
            .iter()
            .map(|e| text_size(self.size_px, &e.2).0)
            .max()
            .unwrap_or(0);
        (
            self.marker_px() + text_w + 16,
            line * self.entries.len() as u32 + 10,
        )
    }

    /// Draws the legend with its `anchor` point at `at` on a white, slightly see-through
    /// box; returns the box, and the centre of each entry's marker (for tests).
    pub fn draw_anchored(&self, img: &mut RgbImage, at: (i32, i32), anchor: Anchor) -> Rect {
        let (w, h) = self.size();
        let (x0, y0) = anchor.top_left(at.0, at.1, w, h);
        let rect = Rect::new(x0, y0, w, h);
        fill_rect(img, rect, WHITE, 0.88);
        stroke_rect(img, rect, [90, 90, 90]);
        let line = self.size_px.ceil() as i32 + 4;
        for (k, (marker, colour, label)) in self.entries.iter().enumerate() {
            let cy = y0 + 5 + line * k as i32 + line / 2;
            let mx = x0 + 6 + self.marker_px() as i32 / 2;
            draw_marker(img, *marker, (mx, cy), (self.size_px * 0.8) as i32, *colour);
            let tx = x0 + 10 + self.marker_px() as i32;
            draw_text(img, label, (tx, cy), Anchor::Left, self.size_px, BLACK);
        }
        rect
    }

    /// Draws the legend with its top-left corner at `at`.
    pub fn draw(&self, img: &mut RgbImage, at: (i32, i32)) -> Rect {
        self.draw_anchored(img, at, Anchor::TopLeft)
    }

    /// Centre of entry `k`'s marker when drawn at `rect` (as returned by `draw`).
    pub fn marker_centre(&self, rect: Rect, k: usize) -> (i32, i32) {
        let line = self.size_px.ceil() as i32 + 4;
        (
            rect.x + 6 + self.marker_px() as i32 / 2,
            rect.y + 5 + line * k as i32 + line / 2,
        )
    }
}

/// The longest "round" length (1, 2 or 5 × 10ⁿ mm) not longer than `max_mm`.
pub fn nice_length_mm(max_mm: f64) -> f64 {
    if max_mm <= 0.0 || !max_mm.is_finite() {
        return 0.0;
    }
    let decade = 10f64.powf(max_mm.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * decade)
        .find(|&l| l <= max_mm * (1.0 + 1e-9))
        .unwrap_or(decade)
}

/// Draws a scale bar of a round length at most `max_px` long, its left end at (x, y),
/// labelled with its length above it; returns the length (mm).
pub fn scale_bar(
    img: &mut RgbImage,
    (x, y): (i32, i32),
    px_per_mm: f64,
    max_px: u32,
    size_px: f32,
    colour: Colour,
) -> f64 {
    let len_mm = nice_length_mm(max_px as f64 / px_per_mm);
    let len_px = (len_mm * px_per_mm).round() as i32;
    let (fx, fy) = (x as f32, y as f32);
    draw_line(img, (fx, fy), (fx + len_px as f32, fy), colour, 3, None);
    draw_line(img, (fx, fy - 4.0), (fx, fy + 4.0), colour, 2, None);
    let end = fx + len_px as f32;
    draw_line(img, (end, fy - 4.0), (end, fy + 4.0), colour, 2, None);
    let label = format!("{} mm", format_value(len_mm));
    draw_text(
        img,
        &label,
        (x + len_px / 2, y - 5),
        Anchor::BottomCentre,
        size_px,
        colour,
    );
    len_mm
}

/// Draws a horizontal grey ramp in `rect` from black (`lo`) to white (`hi`), with the two
/// values under its ends and `caption` (e.g. "attenuation (1/mm)") on the line below.
pub fn grey_bar(img: &mut RgbImage, rect: Rect, (lo, hi): (f64, f64), caption: &str, size_px: f32) {
    for dx in 0..rect.w {
        let g = (255.0 * dx as f32 / (rect.w.max(2) - 1) as f32).round() as u8;
        fill_rect(
            img,
            Rect::new(rect.x + dx as i32, rect.y, 1, rect.h),
            [g; 3],
            1.0,
        );
    }
    stroke_rect(img, rect, BLACK);
    let below = rect.bottom() + 2;
    draw_text(
        img,
        &format_value(lo),
        (rect.x, below),
        Anchor::TopLeft,
        size_px,
        BLACK,
    );
    draw_text(
        img,
        &format_value(hi),
        (rect.right(), below),
        Anchor::TopRight,
        size_px,
        BLACK,
    );
    let caption_y = below + size_px.ceil() as i32 + 2;
    draw_text(
        img,
        caption,
        (rect.x, caption_y),
        Anchor::TopLeft,
        size_px,
        BLACK,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_lengths_are_round() {
        assert_eq!(nice_length_mm(7.3), 5.0);
        assert_eq!(nice_length_mm(23.0), 20.0);
        assert_eq!(nice_length_mm(100.0), 100.0);
        assert_eq!(nice_length_mm(0.9), 0.5);
    }

    /// Every entry's marker is drawn in its colour at its row, the labels are inked to
    /// the right of the markers, and nothing is drawn outside the legend's box.
    #[test]
    fn legend_draws_each_entry_in_its_colour() {
        let mut img = RgbImage::from_pixel(400, 200, image::Rgb([255, 255, 255]));
        let colours = [[220, 0, 0], [0, 160, 0], [0, 0, 220]];
        let legend = Legend::new(16.0)
            .entry(Marker::Patch, colours[0], "detected")
            .entry(Marker::Patch, colours[1], "calibrated")
            .entry(Marker::Patch, colours[2], "nominal");
        let rect = legend.draw(&mut img, (20, 30));
        for (k, c) in colours.iter().enumerate() {
            let (x, y) = legend.marker_centre(rect, k);
            assert_eq!(img.get_pixel(x as u32, y as u32).0, *c, "entry {k}");
            let text_ink = (x + 20..rect.right() - 2)
                .filter(|&tx| img.get_pixel(tx as u32, y as u32)[1] < 128)
                .count();
            assert!(text_ink > 3, "entry {k} has no label ink");
        }
        for (x, y, p) in img.enumerate_pixels() {
            if !rect.contains(x as i32, y as i32) {
                assert_eq!(p.0, [255, 255, 255], "ink at ({x}, {y}) outside {rect:?}");
            }
        }
    }

    #[test]
    fn grey_bar_runs_from_black_to_white() {
        let mut img = RgbImage::from_pixel(300, 80, image::Rgb([255, 255, 255]));
        grey_bar(
            &mut img,
            Rect::new(20, 10, 200, 12),
            (0.0, 0.05),
            "1/mm",
            12.0,
        );
        assert!(img.get_pixel(22, 16)[0] < 10);
        assert!(img.get_pixel(217, 16)[0] > 245);
    }
}

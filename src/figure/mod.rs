//! Figure building blocks for every PNG robct writes: text ([`text`]), legends, scale bars
//! and grey-level bars ([`annotate`]), and small charts against the frame index ([`chart`]).
//!
//! Other modules draw their figures with these, so titles, legends and scales look the
//! same everywhere; e.g. a legend:
//! `Legend::new(14.0).entry(Marker::Cross, RED, "detected").draw(&mut img, (8, 8))`.

pub mod annotate;
pub mod chart;
pub mod slices;
pub mod text;

pub use annotate::{grey_bar, scale_bar, Legend, Marker};
pub use text::{draw_label, draw_text, draw_text_vertical, text_size, Anchor};

use image::{GrayImage, Luma, RgbImage};
use imageproc::point::Point;

/// An sRGB colour.
pub type Colour = [u8; 3];

/// Black.
pub const BLACK: Colour = [0, 0, 0];
/// White.
pub const WHITE: Colour = [255, 255, 255];
/// Mid grey for grid lines and secondary text.
pub const GREY: Colour = [120, 120, 120];

/// Distinct colours for data series and waypoints (Okabe–Ito, readable with the common
/// colour-vision deficiencies).
pub const SERIES: [Colour; 7] = [
    [0, 114, 178],
    [213, 94, 0],
    [0, 158, 115],
    [204, 121, 167],
    [230, 159, 0],
    [86, 180, 233],
    [120, 90, 40],
];

/// An axis-aligned pixel rectangle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Left edge.
    pub x: i32,
    /// Top edge.
    pub y: i32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

impl Rect {
    /// A rectangle from its top-left corner and size.
    pub fn new(x: i32, y: i32, w: u32, h: u32) -> Self {
        Rect { x, y, w, h }
    }

    /// Whether pixel (x, y) lies inside.
    pub fn contains(&self, x: i32, y: i32) -> bool {
        x >= self.x && y >= self.y && x < self.x + self.w as i32 && y < self.y + self.h as i32
    }

    /// One past the right edge.
    pub fn right(&self) -> i32 {
        self.x + self.w as i32
    }

    /// One past the bottom edge.
    pub fn bottom(&self) -> i32 {
        self.y + self.h as i32
    }
}

/// Blends `colour` over pixel (x, y) with `alpha` (0..=1); outside the image nothing.
pub fn blend_pixel(img: &mut RgbImage, x: i32, y: i32, colour: Colour, alpha: f32) {
    if x < 0 || y < 0 || x >= img.width() as i32 || y >= img.height() as i32 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for c in 0..3 {
        p[c] = (p[c] as f32 * (1.0 - alpha) + colour[c] as f32 * alpha).round() as u8;
    }
}

/// Fills `rect` with `colour` blended with `alpha` (1 = opaque).
pub fn fill_rect(img: &mut RgbImage, rect: Rect, colour: Colour, alpha: f32) {
    for y in rect.y..rect.bottom() {
        for x in rect.x..rect.right() {
            blend_pixel(img, x, y, colour, alpha);
        }
    }
}

/// Outlines `rect` one pixel wide.
pub fn stroke_rect(img: &mut RgbImage, rect: Rect, colour: Colour) {
    for x in rect.x..rect.right() {
        blend_pixel(img, x, rect.y, colour, 1.0);
        blend_pixel(img, x, rect.bottom() - 1, colour, 1.0);
    }
    for y in rect.y..rect.bottom() {
        blend_pixel(img, rect.x, y, colour, 1.0);
        blend_pixel(img, rect.right() - 1, y, colour, 1.0);
    }
}

/// Fills the polygon `pts` (pixel coordinates) with `colour` blended with `alpha`, so
/// shapes behind it stay visible; clipped to the image.
pub fn fill_polygon(img: &mut RgbImage, pts: &[(f32, f32)], colour: Colour, alpha: f32) {
    if pts.len() < 3 {
        return;
    }
    let (w, h) = (img.width() as f32, img.height() as f32);
    let x0 = pts
        .iter()
        .map(|p| p.0)
        .fold(f32::INFINITY, f32::min)
        .max(0.0)
        .floor();
    let y0 = pts
        .iter()
        .map(|p| p.1)
        .fold(f32::INFINITY, f32::min)
        .max(0.0)
        .floor();
    let x1 = pts
        .iter()
        .map(|p| p.0)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(w - 1.0)
        .ceil();
    let y1 = pts
        .iter()
        .map(|p| p.1)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(h - 1.0)
        .ceil();
    if x1 < x0 || y1 < y0 {
        return;
    }
    // The polygon is filled into a mask of its clipped bounding box only, then blended.
    let mut mask = GrayImage::new((x1 - x0) as u32 + 1, (y1 - y0) as u32 + 1);
    let mut poly: Vec<Point<i32>> = pts
        .iter()
        .map(|&(x, y)| Point::new((x - x0).round() as i32, (y - y0).round() as i32))
        .collect();
    poly.dedup();
    while poly.len() > 1 && poly.first() == poly.last() {
        poly.pop();
    }
    if poly.len() < 3 {
        return;
    }
    imageproc::drawing::draw_polygon_mut(&mut mask, &poly, Luma([255]));
    for (mx, my, m) in mask.enumerate_pixels() {
        if m[0] > 0 {
            blend_pixel(
                img,
                x0 as i32 + mx as i32,
                y0 as i32 + my as i32,
                colour,
                alpha,
            );
        }
    }
}

/// Draws a line `width_px` wide (a square brush), optionally dashed (`dash_px` on, as
/// many off).
pub fn draw_line(
    img: &mut RgbImage,
    a: (f32, f32),
    b: (f32, f32),
    colour: Colour,
    width_px: u32,
    dash_px: Option<f32>,
) {
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    let steps = (len.ceil() as usize).max(1);
    let half = (width_px as i32 - 1) / 2;
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        if let Some(d) = dash_px {
            if ((t * len) / d) as usize % 2 == 1 {
                continue;
            }
        }
        let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        for dy in -half..=(width_px as i32 - 1 - half) {
            for dx in -half..=(width_px as i32 - 1 - half) {
                blend_pixel(
                    img,
                    x.round() as i32 + dx,
                    y.round() as i32 + dy,
                    colour,
                    1.0,
                );
            }
        }
    }
}

/// A number with about three significant digits, without trailing zeros or a
/// scientific exponent for the values a figure shows (1e-3 … 1e5).
pub fn format_value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return if v.is_nan() {
            "–".into()
        } else {
            format!("{v}")
        };
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        return format!("{v:.2e}");
    }
    let decimals = (2 - mag).max(0) as usize;
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    s.replace('-', "−")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_keep_three_significant_digits() {
        assert_eq!(format_value(0.04512), "0.0451");
        assert_eq!(format_value(2170.004), "2170");
        assert_eq!(format_value(-1.5), "−1.5");
        assert_eq!(format_value(10.0), "10");
        assert_eq!(format_value(0.0), "0");
    }

    #[test]
    fn translucent_polygon_keeps_what_is_behind() {
        let mut img = RgbImage::from_pixel(50, 50, image::Rgb([0, 0, 255]));
        fill_polygon(
            &mut img,
            &[(10.0, 10.0), (40.0, 10.0), (40.0, 40.0), (10.0, 40.0)],
            [255, 0, 0],
            0.5,
        );
        let inside = img.get_pixel(25, 25);
        assert!(inside[0] > 100 && inside[2] > 100, "{inside:?}");
        assert_eq!(img.get_pixel(5, 5).0, [0, 0, 255]);
    }
}

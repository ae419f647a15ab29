//! Small charts: values against an index (e.g. the frame number), with ticks, grid lines,
//! axis labels and a legend.

use super::annotate::{draw_marker, Marker};
use super::text::{draw_text, draw_text_vertical, Anchor};
use super::{draw_line, fill_rect, format_value, stroke_rect, Colour, Rect, BLACK};
use image::RgbImage;

/// Round tick values covering [lo, hi], at most about `max_count` of them.
pub fn nice_ticks(lo: f64, hi: f64, max_count: usize) -> Vec<f64> {
    if hi <= lo || !lo.is_finite() || !hi.is_finite() {
        return vec![lo];
    }
    let raw = (hi - lo) / max_count.max(1) as f64;
    let decade = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * decade)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * decade);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A plot area: data ranges mapped onto a pixel rectangle (y up).
#[derive(Debug, Clone, Copy)]
pub struct Axes {
    /// The plot area (inside the axis lines).
    pub area: Rect,
    /// Data range along x.
    pub x_range: (f64, f64),
    /// Data range along y.
    pub y_range: (f64, f64),
}

impl Axes {
    /// Axes over `area` for the given ranges (a zero-width range is widened).
    pub fn new(area: Rect, x_range: (f64, f64), y_range: (f64, f64)) -> Self {
        let widen = |(a, b): (f64, f64)| if b > a { (a, b) } else { (a - 0.5, a + 0.5) };
        Axes {
            area,
            x_range: widen(x_range),
            y_range: widen(y_range),
        }
    }

    /// Pixel position of data point (x, y); y is clamped into the area.
    pub fn px(&self, x: f64, y: f64) -> (f32, f32) {
        let fx = (x - self.x_range.0) / (self.x_range.1 - self.x_range.0);
        let fy = ((y - self.y_range.0) / (self.y_range.1 - self.y_range.0)).clamp(0.0, 1.0);
        (
            self.area.x as f32 + fx as f32 * (self.area.w - 1) as f32,
            self.area.bottom() as f32 - 1.0 - fy as f32 * (self.area.h - 1) as f32,
        )
    }

    /// Pixel column of data x.
    pub fn px_x(&self, x: f64) -> f32 {
        self.px(x, self.y_range.0).0
    }

    /// Draws the frame, grid lines, tick labels (no y ticks under 40 px high), the y label (vertical, left) and the x
    /// label (under the ticks, if any).
    pub fn draw_frame(
        &self,
        img: &mut RgbImage,
        x_label: Option<&str>,
        y_label: &str,
        size_px: f32,
    ) {
        let a = self.area;
        fill_rect(img, a, [250, 250, 250], 1.0);
        let small = size_px * 0.85;
        // A strip too low for y ticks (the status strip) gets none.
        let y_ticks = if a.h >= 40 {
            nice_ticks(self.y_range.0, self.y_range.1, 5)
        } else {
            Vec::new()
        };
        for t in y_ticks {
            let (_, y) = self.px(self.x_range.0, t);
            draw_line(
                img,
                (a.x as f32, y),
                (a.right() as f32 - 1.0, y),
                [225, 225, 225],
                1,
                None,
            );
            let label = format_value(t);
            draw_text(
                img,
                &label,
                (a.x - 5, y as i32),
                Anchor::Right,
                small,
                BLACK,
            );
        }
        for t in nice_ticks(self.x_range.0, self.x_range.1, 10) {
            let x = self.px_x(t);
            draw_line(
                img,
                (x, a.y as f32),
                (x, a.bottom() as f32 - 1.0),
                [235, 235, 235],
                1,
                None,
            );
            draw_line(
                img,
                (x, a.bottom() as f32),
                (x, a.bottom() as f32 + 4.0),
                BLACK,
                1,
                None,
            );
            if x_label.is_some() {
                let at = (x as i32, a.bottom() + 5);
                draw_text(img, &format_value(t), at, Anchor::TopCentre, small, BLACK);
            }
        }
        stroke_rect(img, a, BLACK);
        let y_mid = a.y + a.h as i32 / 2;
        draw_text_vertical(
            img,
            y_label,
            (a.x - 52, y_mid),
            Anchor::Centre,
            size_px,
            BLACK,
        );
        if let Some(label) = x_label {
            let at = (a.x + a.w as i32 / 2, a.bottom() + 8 + small as i32);
            draw_text(img, label, at, Anchor::TopCentre, size_px, BLACK);
        }
    }

    /// Draws each finite point with `marker`.
    pub fn points(&self, img: &mut RgbImage, pts: &[(f64, f64)], marker: Marker, colour: Colour) {
        for &(x, y) in pts.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
            let (px, py) = self.px(x, y);
            draw_marker(
                img,
                marker,
                (px.round() as i32, py.round() as i32),
                7,
                colour,
            );
        }
    }

    /// Joins consecutive finite points with a line (a gap where a value is missing).
    pub fn polyline(&self, img: &mut RgbImage, pts: &[(f64, f64)], colour: Colour) {
        for w in pts.windows(2) {
            if [w[0].0, w[0].1, w[1].0, w[1].1]
                .iter()
                .all(|v| v.is_finite())
            {
                let (a, b) = (self.px(w[0].0, w[0].1), self.px(w[1].0, w[1].1));
                draw_line(img, a, b, colour, 1, None);
            }
        }
    }

    /// A horizontal line at data y, dashed, labelled at its right end.
    pub fn threshold(&self, img: &mut RgbImage, y: f64, colour: Colour, label: &str, size_px: f32) {
        let (x0, py) = self.px(self.x_range.0, y);
        let x1 = self.area.right() as f32 - 1.0;
        draw_line(img, (x0, py), (x1, py), colour, 2, Some(6.0));
        let at = (self.area.right() - 4, py as i32 - 2);
        draw_text(img, label, at, Anchor::BottomRight, size_px * 0.85, colour);
    }

    /// Shades the column of data x (one index wide) over the whole plot height.
    pub fn shade_index(&self, img: &mut RgbImage, x: f64, colour: Colour, alpha: f32) {
        let (l, r) = (self.px_x(x - 0.5), self.px_x(x + 0.5));
        let (l, r) = (
            l.max(self.area.x as f32),
            r.min(self.area.right() as f32 - 1.0),
        );
        let w = ((r - l).round() as u32).max(2);
        let rect = Rect::new(l.round() as i32, self.area.y + 1, w, self.area.h - 2);
        fill_rect(img, rect, colour, alpha);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(
            nice_ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        let t = nice_ticks(0.0, 89.0, 10);
        assert_eq!(t.first(), Some(&0.0));
        assert_eq!(t[1], 10.0);
        assert!(t.iter().all(|&v| (0.0..=89.0).contains(&v)));
    }

    /// A point is drawn where its data coordinates map, and the ends of the ranges map to
    /// the corners of the area.
    #[test]
    fn points_land_at_their_data_coordinates() {
        let mut img = RgbImage::from_pixel(300, 200, image::Rgb([255, 255, 255]));
        let axes = Axes::new(Rect::new(60, 10, 201, 101), (0.0, 100.0), (0.0, 1.0));
        assert_eq!(axes.px(0.0, 0.0), (60.0, 110.0));
        assert_eq!(axes.px(100.0, 1.0), (260.0, 10.0));
        axes.draw_frame(&mut img, Some("frame"), "RMS (px)", 12.0);
        axes.points(&mut img, &[(50.0, 0.5)], Marker::Dot, [200, 0, 0]);
        assert_eq!(img.get_pixel(160, 60).0, [200, 0, 0]);
        assert_ne!(img.get_pixel(100, 30).0, [200, 0, 0]);
    }
}

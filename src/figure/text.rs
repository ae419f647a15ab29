//! Text in figures: DejaVu Sans, embedded in the binary (`assets/fonts/DejaVuSans.ttf`,
//! Bitstream Vera licence with public-domain DejaVu changes, `assets/fonts/LICENSE-DejaVu.txt`:
//! free to embed and redistribute), rasterised anti-aliased by ab_glyph through imageproc.
//!
//! Text is drawn as a coverage mask blended in the text colour, so the same code draws
//! horizontal and vertical (axis) labels on any background.

use super::{Colour, Rect};
use ab_glyph::FontRef;
use image::{GrayImage, Luma, RgbImage};
use std::sync::OnceLock;

static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| {
        FontRef::try_from_slice(FONT_BYTES).expect("the embedded DejaVu Sans parses (tested)")
    })
}

/// Which point of the text's box (x, y) names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    /// Top-left corner.
    TopLeft,
    /// Middle of the top edge.
    TopCentre,
    /// Top-right corner.
    TopRight,
    /// Middle of the left edge.
    Left,
    /// Centre.
    Centre,
    /// Middle of the right edge.
    Right,
    /// Bottom-left corner.
    BottomLeft,
    /// Middle of the bottom edge.
    BottomCentre,
    /// Bottom-right corner.
    BottomRight,
}

impl Anchor {
    /// The top-left corner of a `w` × `h` box anchored at (x, y).
    pub fn top_left(self, x: i32, y: i32, w: u32, h: u32) -> (i32, i32) {
        let (w, h) = (w as i32, h as i32);
        let dx = match self {
            Anchor::TopLeft | Anchor::Left | Anchor::BottomLeft => 0,
            Anchor::TopCentre | Anchor::Centre | Anchor::BottomCentre => w / 2,
            Anchor::TopRight | Anchor::Right | Anchor::BottomRight => w,
        };
        let dy = match self {
            Anchor::TopLeft | Anchor::TopCentre | Anchor::TopRight => 0,
            Anchor::Left | Anchor::Centre | Anchor::Right => h / 2,
            Anchor::BottomLeft | Anchor::BottomCentre | Anchor::BottomRight => h,
        };
        (x - dx, y - dy)
    }
}

/// Width and height (px) of `text` at a font size of `size_px` (the line height).
pub fn text_size(size_px: f32, text: &str) -> (u32, u32) {
    imageproc::drawing::text_size(size_px, font(), text)
}

/// The coverage mask (0 = no ink, 255 = full ink) of `text`, horizontal.
pub fn text_mask(size_px: f32, text: &str) -> GrayImage {
    let (w, h) = text_size(size_px, text);
    let mut mask = GrayImage::new(w.max(1), h.max(1));
    imageproc::drawing::draw_text_mut(&mut mask, Luma([255]), 0, 0, size_px, font(), text);
    mask
}

/// Blends `colour` into `img` through `mask` placed with its top-left corner at (x, y);
/// the parts outside the image are clipped.
pub fn blend_mask(img: &mut RgbImage, mask: &GrayImage, x: i32, y: i32, colour: Colour) {
    for (mx, my, m) in mask.enumerate_pixels() {
        let (px, py) = (x + mx as i32, y + my as i32);
        if m[0] == 0 || px < 0 || py < 0 || px >= img.width() as i32 || py >= img.height() as i32 {
            continue;
        }
        let a = m[0] as f32 / 255.0;
        let p = img.get_pixel_mut(px as u32, py as u32);
        for c in 0..3 {
            p[c] = (p[c] as f32 * (1.0 - a) + colour[c] as f32 * a).round() as u8;
        }
    }
}

/// Draws `text` with its `anchor` point at (x, y); returns the box it occupies.
pub fn draw_text(
    img: &mut RgbImage,
    text: &str,
    (x, y): (i32, i32),
    anchor: Anchor,
    size_px: f32,
    colour: Colour,
) -> Rect {
    let mask = text_mask(size_px, text);
    let (x0, y0) = anchor.top_left(x, y, mask.width(), mask.height());
    blend_mask(img, &mask, x0, y0, colour);
    Rect::new(x0, y0, mask.width(), mask.height())
}

/// Draws `text` turned 90° counter-clockwise (reading upwards, as a y-axis label), with
/// its `anchor` point (of the turned box) at (x, y); returns the box.
pub fn draw_text_vertical(
    img: &mut RgbImage,
    text: &str,
    (x, y): (i32, i32),
    anchor: Anchor,
    size_px: f32,
    colour: Colour,
) -> Rect {
    let mask = image::imageops::rotate270(&text_mask(size_px, text));
    let (x0, y0) = anchor.top_left(x, y, mask.width(), mask.height());
    blend_mask(img, &mask, x0, y0, colour);
    Rect::new(x0, y0, mask.width(), mask.height())
}

/// Draws `text` on a box of `background` (blended with `opacity`) with a small padding, so
/// it stays readable over an image; returns the box with its padding.
pub fn draw_label(
    img: &mut RgbImage,
    text: &str,
    (x, y): (i32, i32),
    anchor: Anchor,
    size_px: f32,
    colour: Colour,
    background: Colour,
    opacity: f32,
) -> Rect {
    let mask = text_mask(size_px, text);
    let pad = (size_px / 5.0).ceil() as i32;
    let (bw, bh) = (
        mask.width() + 2 * pad as u32,
        mask.height() + 2 * pad as u32,
    );
    let (x0, y0) = anchor.top_left(x, y, bw, bh);
    let rect = Rect::new(x0, y0, bw, bh);
    super::fill_rect(img, rect, background, opacity);
    blend_mask(img, &mask, x0 + pad, y0 + pad, colour);
    rect
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ink(img: &RgbImage, rect: Option<Rect>) -> (usize, usize) {
        let (mut inside, mut outside) = (0, 0);
        for (x, y, p) in img.enumerate_pixels() {
            if p[0] < 200 {
                if rect.is_some_and(|r| r.contains(x as i32, y as i32)) {
                    inside += 1;
                } else {
                    outside += 1;
                }
            }
        }
        (inside, outside)
    }

    /// A label leaves ink inside the box it reports and nowhere else, and each anchor puts
    /// the box where it says.
    #[test]
    fn text_inks_its_box_and_nothing_else() {
        let mut img = RgbImage::from_pixel(300, 100, image::Rgb([255, 255, 255]));
        let rect = draw_text(
            &mut img,
            "RMS 0.08 px",
            (150, 50),
            Anchor::Centre,
            20.0,
            [0; 3],
        );
        let (inside, outside) = ink(&img, Some(rect));
        assert!(inside > 100, "{inside} dark pixels in {rect:?}");
        assert_eq!(outside, 0);
        assert!((rect.x + rect.w as i32 / 2 - 150).abs() <= 1, "{rect:?}");
        assert!((rect.y + rect.h as i32 / 2 - 50).abs() <= 1, "{rect:?}");
        // The ink spans most of the box: the text is really there, not a dot.
        let cols: Vec<u32> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| p[0] < 200)
            .map(|(x, _, _)| x)
            .collect();
        let span = cols.iter().max().unwrap() - cols.iter().min().unwrap();
        assert!(
            span as f64 > 0.8 * rect.w as f64,
            "ink spans {span} of {}",
            rect.w
        );

        let mut img = RgbImage::from_pixel(300, 100, image::Rgb([255, 255, 255]));
        let r = draw_text(&mut img, "x", (299, 99), Anchor::BottomRight, 16.0, [0; 3]);
        assert_eq!((r.x + r.w as i32, r.y + r.h as i32), (299, 99));
        assert_eq!(ink(&img, Some(r)).1, 0);
    }

    #[test]
    fn vertical_text_is_taller_than_wide() {
        let mut img = RgbImage::from_pixel(60, 300, image::Rgb([255, 255, 255]));
        let r = draw_text_vertical(
            &mut img,
            "pose σ (µm)",
            (30, 150),
            Anchor::Centre,
            16.0,
            [0; 3],
        );
        assert!(r.h > 3 * r.w, "{r:?}");
        let (inside, outside) = ink(&img, Some(r));
        assert!(inside > 50 && outside == 0, "{inside} {outside}");
    }

    #[test]
    fn the_symbols_robct_writes_are_in_the_font() {
        use ab_glyph::Font;
        for c in "µσ°±→↓−⁻¹²³×·–—≥≤ΔθÅ".chars() {
            assert_ne!(font().glyph_id(c).0, 0, "{c} is missing from the font");
        }
    }
}

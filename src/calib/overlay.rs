//! Overlay images like the paper's figure 3: the frame in grey, detections as red
//! crosses, the nominal projection of the spheres in blue, the calibrated one in green,
//! with the frame's name, its calibration status and a legend.

use super::camera::Camera;
use super::detect::Detection;
use crate::figure::{draw_label, Anchor, Colour, LabelStyle, Legend, Marker, WHITE};
use crate::geometry::Image;
use crate::geometry::Pose;
use crate::io::png::{percentile_window, to_gray};
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_cross_mut, draw_hollow_circle_mut};
use nalgebra::Point3;

/// Detected sphere centres.
pub const DETECTED: Colour = [255, 30, 30];
/// The spheres projected at the nominal (robot) pose.
pub const NOMINAL: Colour = [60, 110, 255];
/// The spheres projected at the calibrated pose.
pub const CALIBRATED: Colour = [40, 220, 40];

/// The text of an overlay: which frame, and how its calibration went.
pub struct Caption<'a> {
    /// E.g. "frame 12 · frame_0012.tif".
    pub frame: &'a str,
    /// E.g. "ok · 50 of 50 detections matched · RMS 0.071 px", or the failure reason.
    pub status: &'a str,
    /// Whether the frame calibrated (the status is drawn green, else red).
    pub ok: bool,
}

/// Frames smaller than this (px, longer side) are drawn enlarged so the marks and the
/// text stay readable.
const MIN_SIDE_PX: usize = 600;

/// Draws one frame's overlay.
#[allow(clippy::too_many_arguments)]
pub fn overlay(
    line_integrals: &Image,
    camera: &Camera,
    spheres_mm: &[Point3<f64>],
    detections: &[Detection],
    nominal: &Pose,
    calibrated: Option<&Pose>,
    sphere_radius_px: f64,
    caption: &Caption,
) -> RgbImage {
    let (lo, hi) = percentile_window(&line_integrals.data, 1.0, 99.5);
    let (cols, rows) = (line_integrals.cols, line_integrals.rows);
    let gray = to_gray(cols, rows, &line_integrals.data, lo, hi);
    let zoom = crate::figure::slices::zoom_for(cols, rows, MIN_SIDE_PX).min(4);
    let mut rgb = RgbImage::from_fn(gray.width() * zoom, gray.height() * zoom, |c, r| {
        let v = gray.get_pixel(c / zoom, r / zoom)[0];
        Rgb([v, v, v])
    });
    // Pixel centres of the frame in the (enlarged) picture.
    let at = |u: f64, v: f64| {
        let z = zoom as f64;
        (
            ((u + 0.5) * z - 0.5).round() as i32,
            ((v + 0.5) * z - 0.5).round() as i32,
        )
    };
    let radius = (sphere_radius_px * zoom as f64).round().max(2.0) as i32 + 2;
    let mut circles = |pose: &Pose, colour: Colour, r: i32| {
        for p in spheres_mm {
            let q = pose.apply(p).coords;
            if q.z <= 0.0 {
                continue;
            }
            let uv = camera.project(&q);
            if uv.x.is_finite() && uv.y.is_finite() && uv.x.abs() < 1e6 && uv.y.abs() < 1e6 {
                draw_hollow_circle_mut(&mut rgb, at(uv.x, uv.y), r, Rgb(colour));
            }
        }
    };
    circles(nominal, NOMINAL, radius + 2);
    if let Some(pose) = calibrated {
        circles(pose, CALIBRATED, radius);
    }
    for d in detections {
        let (x, y) = at(d.col, d.row);
        draw_cross_mut(&mut rgb, Rgb(DETECTED), x, y);
    }
    let text_px = 15.0;
    // Frame and status at the bottom left, the legend at the top right: the holder's
    // spheres sit in the middle of the frame.
    let status_colour = if caption.ok { CALIBRATED } else { DETECTED };
    let bottom = rgb.height() as i32 - 6;
    let style = LabelStyle::on_dark(text_px, status_colour);
    let status = draw_label(
        &mut rgb,
        caption.status,
        (6, bottom),
        Anchor::BottomLeft,
        style,
    );
    let style = LabelStyle::on_dark(text_px + 2.0, WHITE);
    draw_label(
        &mut rgb,
        caption.frame,
        (6, status.y - 2),
        Anchor::BottomLeft,
        style,
    );
    let mut legend = Legend::new(text_px)
        .entry(
            Marker::Cross,
            DETECTED,
            format!("detected sphere ({})", detections.len()),
        )
        .entry(Marker::Circle, NOMINAL, "projected at the nominal pose");
    if calibrated.is_some() {
        legend = legend.entry(
            Marker::Circle,
            CALIBRATED,
            "projected at the calibrated pose",
        );
    }
    let width = rgb.width() as i32;
    legend.draw_anchored(&mut rgb, (width - 6, 6), Anchor::TopRight);
    rgb
}

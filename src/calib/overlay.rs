//! Overlay images like the paper's figure 3: the frame in grey, detections as red
//! crosses, the nominal projection of the spheres in blue, the calibrated one in green.

use super::camera::Camera;
use super::detect::Detection;
use crate::geometry::Pose;
use crate::io::png::{percentile_window, to_gray};
use crate::io::Image;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_cross_mut, draw_hollow_circle_mut};
use nalgebra::Point3;

/// Draws one frame's overlay.
pub fn overlay(
    line_integrals: &Image,
    camera: &Camera,
    spheres_mm: &[Point3<f64>],
    detections: &[Detection],
    nominal: &Pose,
    calibrated: Option<&Pose>,
    sphere_radius_px: f64,
) -> RgbImage {
    let (lo, hi) = percentile_window(&line_integrals.data, 1.0, 99.5);
    let gray = to_gray(
        line_integrals.cols,
        line_integrals.rows,
        &line_integrals.data,
        lo,
        hi,
    );
    let mut rgb = RgbImage::from_fn(gray.width(), gray.height(), |c, r| {
        let v = gray.get_pixel(c, r)[0];
        Rgb([v, v, v])
    });
    let radius = sphere_radius_px.round().max(2.0) as i32 + 2;
    let mut circles = |pose: &Pose, colour: Rgb<u8>, r: i32| {
        for p in spheres_mm {
            let q = pose.apply(p).coords;
            if q.z <= 0.0 {
                continue;
            }
            let uv = camera.project(&q);
            if uv.x.is_finite() && uv.y.is_finite() && uv.x.abs() < 1e6 && uv.y.abs() < 1e6 {
                draw_hollow_circle_mut(
                    &mut rgb,
                    (uv.x.round() as i32, uv.y.round() as i32),
                    r,
                    colour,
                );
            }
        }
    };
    circles(nominal, Rgb([60, 110, 255]), radius + 2);
    if let Some(pose) = calibrated {
        circles(pose, Rgb([40, 220, 40]), radius);
    }
    for d in detections {
        draw_cross_mut(
            &mut rgb,
            Rgb([255, 30, 30]),
            d.col.round() as i32,
            d.row.round() as i32,
        );
    }
    rgb
}

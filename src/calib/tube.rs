//! The projected PLA tube: the line integral through a hollow cylinder, averaged over a
//! pixel. Its inner tangent is a sharp ridge (the chord grows like a square root towards
//! it) that no smooth local background can follow, so the refined sphere fit takes it as
//! a known basis function with a free scale.

use super::camera::Camera;
use crate::geometry::Pose;
use nalgebra::{Point3, Vector3};

/// A hollow cylinder about the holder's w axis, centred on the origin (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tube {
    /// Inner radius (mm).
    pub inner_radius_mm: f64,
    /// Outer radius (mm).
    pub outer_radius_mm: f64,
    /// Half of the height along w (mm).
    pub half_height_mm: f64,
}

/// Length (mm) of the ray `o + s d` (|d| = 1) inside the solid cylinder of `radius_mm`
/// about w, clipped to |w| ≤ `half_height_mm`.
fn solid_chord(o: &Point3<f64>, d: &Vector3<f64>, radius_mm: f64, half_height_mm: f64) -> f64 {
    let a = d.x * d.x + d.y * d.y;
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    if a > 1e-15 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - radius_mm * radius_mm;
        let disc = b * b - a * c;
        if disc <= 0.0 {
            return 0.0;
        }
        let root = disc.sqrt();
        lo = (-b - root) / a;
        hi = (-b + root) / a;
    } else if o.x * o.x + o.y * o.y >= radius_mm * radius_mm {
        return 0.0;
    }
    if d.z.abs() > 1e-15 {
        let (s1, s2) = ((-half_height_mm - o.z) / d.z, (half_height_mm - o.z) / d.z);
        lo = lo.max(s1.min(s2));
        hi = hi.min(s1.max(s2));
    } else if o.z.abs() > half_height_mm {
        return 0.0;
    }
    (hi - lo).max(0.0)
}

/// A tube seen at one pose: what every pixel's rays need, computed once.
#[derive(Debug, Clone, Copy)]
pub struct TubeView<'a> {
    tube: Tube,
    camera: &'a Camera,
    to_holder: Pose,
    source: Point3<f64>,
}

impl<'a> TubeView<'a> {
    /// The tube at `pose` (holder → source) seen by `camera`.
    pub fn new(tube: Tube, camera: &'a Camera, pose: &Pose) -> Self {
        let to_holder = pose.inverse();
        TubeView {
            tube,
            camera,
            source: to_holder.apply(&Point3::origin()),
            to_holder,
        }
    }

    /// Wall chord (mm) of the rays through pixel (col, row), averaged over
    /// `samples × samples` rays across the pixel.
    pub fn pixel_chord_mm(&self, col: f64, row: f64, samples: usize) -> f64 {
        let (camera, to_holder, source) = (self.camera, &self.to_holder, self.source);
        let mut sum = 0.0;
        for a in 0..samples {
            for b in 0..samples {
                let c = col - 0.5 + (a as f64 + 0.5) / samples as f64;
                let r = row - 0.5 + (b as f64 + 0.5) / samples as f64;
                let dir_src = Vector3::new(
                    (c - camera.cx_px) / camera.fu_px,
                    (r - camera.cy_px) / camera.fv_px,
                    1.0,
                );
                let d = to_holder.apply_vector(&dir_src).normalize();
                let t = &self.tube;
                sum += solid_chord(&source, &d, t.outer_radius_mm, t.half_height_mm)
                    - solid_chord(&source, &d, t.inner_radius_mm, t.half_height_mm);
            }
        }
        sum / (samples * samples) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chord_through_axis_and_tangent() {
        let tube = Tube {
            inner_radius_mm: 17.5,
            outer_radius_mm: 20.0,
            half_height_mm: 28.0,
        };
        // A ray along x through the axis crosses the wall twice: 2 × 2.5 mm.
        let o = Point3::new(-100.0, 0.0, 0.0);
        let d = Vector3::x();
        let wall = solid_chord(&o, &d, 20.0, 28.0) - solid_chord(&o, &d, 17.5, 28.0);
        assert!((wall - 5.0).abs() < 1e-9);
        // At the inner tangent the chord is 2 sqrt(20² − 17.5²).
        let o = Point3::new(-100.0, 17.5, 0.0);
        let wall = solid_chord(&o, &d, 20.0, 28.0) - solid_chord(&o, &d, 17.5, 28.0);
        assert!((wall - 2.0 * (400.0f64 - 306.25).sqrt()).abs() < 1e-9);
        // Above the tube nothing.
        assert_eq!(
            solid_chord(&Point3::new(-100.0, 0.0, 30.0), &d, 20.0, 28.0),
            0.0
        );
        let _ = tube;
    }
}

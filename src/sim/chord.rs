//! Exact chord lengths of rays through quadrics: spheres, ellipsoids and finite cylinders.
//!
//! A ray is the line `o + s d` with `d` not necessarily unit; the chord is the length (mm)
//! of the part of that line inside the solid. Rays from the focal spot enter each solid in
//! front of the source (the renderer checks that), so whole-line chords are exact.

use nalgebra::{Matrix3, Point3, Vector3};

/// Chord (mm) of the line `o + s d` through the sphere of radius `radius_mm` centred on
/// `centre`: `2 sqrt(radius² - distance²)` where the line passes within the radius.
#[inline]
pub fn sphere_chord(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    centre: &Point3<f64>,
    radius_mm: f64,
) -> f64 {
    let oc = o - centre;
    let a = d.dot(d);
    let b = oc.dot(d);
    let dist2 = oc.dot(&oc) - b * b / a;
    let h2 = radius_mm * radius_mm - dist2;
    if h2 > 0.0 {
        2.0 * h2.sqrt()
    } else {
        0.0
    }
}

/// A solid ellipsoid: `|M (p - centre)| <= 1` with `M = diag(1/a, 1/b, 1/c) Rᵀ`, where R
/// turns the ellipsoid's own axes into the frame's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EllipsoidShape {
    /// Centre (mm).
    pub centre: Point3<f64>,
    /// Maps a frame vector into the unit-sphere space of the ellipsoid.
    pub to_unit: Matrix3<f64>,
    /// Half extents of the axis-aligned bounding box (mm).
    pub half_extent_mm: Vector3<f64>,
    /// The smallest semi-axis (mm).
    pub min_semi_axis_mm: f64,
}

impl EllipsoidShape {
    /// An ellipsoid with semi-axes `semi_axes_mm` along the columns of `rotation`.
    pub fn new(centre: Point3<f64>, semi_axes_mm: Vector3<f64>, rotation: Matrix3<f64>) -> Self {
        let inv = Matrix3::from_diagonal(&semi_axes_mm.map(|a| 1.0 / a));
        let scaled = rotation * Matrix3::from_diagonal(&semi_axes_mm);
        let half_extent_mm = Vector3::from_fn(|i, _| scaled.row(i).norm());
        EllipsoidShape {
            centre,
            to_unit: inv * rotation.transpose(),
            half_extent_mm,
            min_semi_axis_mm: semi_axes_mm.min(),
        }
    }

    /// Chord (mm) of the line `o + s d`.
    #[inline]
    pub fn chord(&self, o: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        let ou = self.to_unit * (o - self.centre);
        let du = self.to_unit * d;
        unit_sphere_chord_scaled(&ou, &du, d.norm())
    }

    /// Whether `p` lies inside.
    #[inline]
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (self.to_unit * (p - self.centre)).norm_squared() <= 1.0
    }

    /// `|M (p - centre)|`: below 1 inside, above outside.
    #[inline]
    pub fn unit_radius(&self, p: &Point3<f64>) -> f64 {
        (self.to_unit * (p - self.centre)).norm()
    }

    /// The largest stretch of `M` (1 / smallest semi-axis): moving p by δ changes
    /// [`Self::unit_radius`] by at most `δ * lipschitz()`.
    pub fn lipschitz(&self) -> f64 {
        1.0 / self.min_semi_axis_mm
    }
}

/// Chord through the unit sphere of the line `ou + s du` (unit-sphere space), converted to
/// frame mm by `d_norm = |d|` (the same parameter s runs along the frame line).
#[inline]
pub fn unit_sphere_chord_scaled(ou: &Vector3<f64>, du: &Vector3<f64>, d_norm: f64) -> f64 {
    let a = du.dot(du);
    let b = ou.dot(du);
    let c = ou.dot(ou) - 1.0;
    let disc = b * b - a * c;
    if disc > 0.0 {
        2.0 * disc.sqrt() / a * d_norm
    } else {
        0.0
    }
}

/// Parameter interval `[s0, s1]` of the line `o + s d` inside the infinite cylinder of
/// radius `radius_mm` about the z axis, or `None`.
#[inline]
pub fn z_cylinder_interval(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    radius_mm: f64,
) -> Option<(f64, f64)> {
    let a = d.x * d.x + d.y * d.y;
    if a <= 0.0 {
        return (o.x * o.x + o.y * o.y <= radius_mm * radius_mm)
            .then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let b = o.x * d.x + o.y * d.y;
    let c = o.x * o.x + o.y * o.y - radius_mm * radius_mm;
    let disc = b * b - a * c;
    if disc <= 0.0 {
        return None;
    }
    let root = disc.sqrt();
    Some(((-b - root) / a, (-b + root) / a))
}

/// Parameter interval of the line `o + s d` inside the slab `|z| <= half_height_mm`.
#[inline]
pub fn z_slab_interval(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    half_height_mm: f64,
) -> Option<(f64, f64)> {
    if d.z == 0.0 {
        return (o.z.abs() <= half_height_mm).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let s0 = (-half_height_mm - o.z) / d.z;
    let s1 = (half_height_mm - o.z) / d.z;
    Some(if s0 < s1 { (s0, s1) } else { (s1, s0) })
}

/// Chord (mm) of the line `o + s d` through the solid cylinder of radius `radius_mm` about
/// z, `|z| <= half_height_mm`.
#[inline]
pub fn finite_cylinder_chord(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    radius_mm: f64,
    half_height_mm: f64,
) -> f64 {
    match (
        z_cylinder_interval(o, d, radius_mm),
        z_slab_interval(o, d, half_height_mm),
    ) {
        (Some((a0, a1)), Some((b0, b1))) => (a1.min(b1) - a0.max(b0)).max(0.0) * d.norm(),
        _ => 0.0,
    }
}

/// Chord (mm) of the line `o + s d` through a tube (hollow cylinder about z between
/// `inner_radius_mm` and `outer_radius_mm`, `|z| <= half_height_mm`): the outer solid
/// cylinder's chord minus the inner one's (the inner lies inside the outer).
#[inline]
pub fn tube_chord(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    inner_radius_mm: f64,
    outer_radius_mm: f64,
    half_height_mm: f64,
) -> f64 {
    let Some((b0, b1)) = z_slab_interval(o, d, half_height_mm) else {
        return 0.0;
    };
    let Some((a0, a1)) = z_cylinder_interval(o, d, outer_radius_mm) else {
        return 0.0;
    };
    let outer = (a1.min(b1) - a0.max(b0)).max(0.0);
    if outer == 0.0 {
        return 0.0;
    }
    let inner = match z_cylinder_interval(o, d, inner_radius_mm) {
        Some((c0, c1)) => (c1.min(b1) - c0.max(b0)).max(0.0),
        None => 0.0,
    };
    (outer - inner) * d.norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Chord by marching: counts the length of the line inside `inside` on a fine step.
    fn marched(
        o: Point3<f64>,
        d: Vector3<f64>,
        s_max: f64,
        inside: impl Fn(&Point3<f64>) -> bool,
    ) -> f64 {
        let dn = d.normalize();
        let step = 1e-4;
        let n = (s_max / step) as usize;
        (0..n)
            .filter(|&i| inside(&(o + dn * ((i as f64 + 0.5) * step))))
            .count() as f64
            * step
    }

    #[test]
    fn sphere_chord_through_centre_is_diameter() {
        let c = Point3::new(1.0, 2.0, 50.0);
        let o = Point3::origin();
        let d = (c - o) * 0.37;
        assert!((sphere_chord(&o, &d, &c, 0.339) - 0.678).abs() < 1e-12);
        // A ray at distance 0.2 from the centre.
        let o2 = Point3::new(1.2, 2.0, 0.0);
        let chord = sphere_chord(&o2, &Vector3::z(), &c, 0.339);
        assert!((chord - 2.0 * (0.339f64.powi(2) - 0.04).sqrt()).abs() < 1e-12);
        assert_eq!(
            sphere_chord(&Point3::new(2.0, 2.0, 0.0), &Vector3::z(), &c, 0.339),
            0.0
        );
    }

    #[test]
    fn ellipsoid_chord_matches_marching() {
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.5, 1.1).into_inner();
        let e = EllipsoidShape::new(
            Point3::new(0.5, -1.0, 2.0),
            Vector3::new(3.0, 1.5, 2.0),
            rot,
        );
        let o = Point3::new(-10.0, -3.0, -5.0);
        for target in [
            Point3::new(0.5, -1.0, 2.0),
            Point3::new(1.0, -0.2, 2.5),
            Point3::new(-0.8, -1.5, 1.0),
        ] {
            let d = (target - o) * 2.0;
            let exact = e.chord(&o, &d);
            let approx = marched(o, d, 30.0, |p| e.contains(p));
            assert!((exact - approx).abs() < 1e-3, "{exact} vs {approx}");
        }
        // Bounding box: every sampled boundary point lies inside it.
        for i in 0..100 {
            let dir = Vector3::new(
                (i as f64).sin(),
                (i as f64 * 1.7).cos(),
                (i as f64 * 0.3).sin(),
            )
            .normalize();
            let inv = e.to_unit.try_inverse().unwrap();
            let p = inv * dir;
            assert!((0..3).all(|k| p[k].abs() <= e.half_extent_mm[k] + 1e-9));
        }
    }

    #[test]
    fn tube_chord_matches_marching() {
        let o = Point3::new(3.0, -400.0, 7.0);
        let inside = |p: &Point3<f64>| {
            let r = p.x.hypot(p.y);
            (17.5..=20.0).contains(&r) && p.z.abs() <= 28.0
        };
        for target in [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(18.0, 0.0, 27.0),
            Point3::new(19.5, 0.0, -10.0),
            Point3::new(-5.0, 0.0, 29.0),
        ] {
            let d = target - o;
            let exact = tube_chord(&o, &d, 17.5, 20.0, 28.0);
            let approx = marched(o, d, 440.0, inside);
            assert!(
                (exact - approx).abs() < 1e-3,
                "{target}: {exact} vs {approx}"
            );
        }
        // Along the axis: the wall is never crossed; through the wall lengthwise: 56 mm.
        assert_eq!(
            tube_chord(
                &Point3::new(0.0, 0.0, -100.0),
                &Vector3::z(),
                17.5,
                20.0,
                28.0
            ),
            0.0
        );
        let along = tube_chord(
            &Point3::new(19.0, 0.0, -100.0),
            &Vector3::z(),
            17.5,
            20.0,
            28.0,
        );
        assert!((along - 56.0).abs() < 1e-12);
        let solid =
            finite_cylinder_chord(&Point3::new(0.0, -100.0, 0.0), &Vector3::y(), 20.0, 28.0);
        assert!((solid - 40.0).abs() < 1e-12);
    }
}

//! Samples to scan: the built-in analytic walnut, and voxel volumes a user brings.
//!
//! The walnut is a sum of ellipsoids (each adds its attenuation where it is present, as in
//! the Shepp–Logan phantom), so its line integrals are exact sums of ellipsoid chords: the
//! renderer never sees voxels of it, and a reconstruction compared with
//! [`AnalyticPhantom::voxelise`] does not commit the inverse crime.

use super::chord::EllipsoidShape;
use crate::geometry::{Volume, VolumeGrid};
use nalgebra::{Point3, Rotation3, Vector3};
use rayon::prelude::*;

/// One ellipsoid of an analytic phantom, holder frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    /// The solid.
    pub shape: EllipsoidShape,
    /// Attenuation (per mm) added inside it; negative values carve out earlier parts.
    pub attenuation_per_mm: f64,
}

/// A phantom made of additive ellipsoids (holder frame, mm, attenuation per mm).
#[derive(Debug, Clone, PartialEq)]
pub struct AnalyticPhantom {
    /// The parts; the attenuation at a point is the sum over the parts that contain it.
    pub parts: Vec<Ellipsoid>,
}

/// What sits inside the holder.
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    /// Nothing (holder only: calibration tests, flat-field-like frames of the holder).
    Empty,
    /// An analytic phantom, rendered with exact chords.
    Analytic(AnalyticPhantom),
    /// A voxel volume in the holder frame (attenuation per mm).
    Voxels(Volume),
}

impl Ellipsoid {
    /// An ellipsoid centred on `centre_mm` with semi-axes `semi_axes_mm`, turned by the
    /// rotation vector `rotation_rad`, adding `attenuation_per_mm`.
    pub fn new(
        centre_mm: [f64; 3],
        semi_axes_mm: [f64; 3],
        rotation_rad: [f64; 3],
        attenuation_per_mm: f64,
    ) -> Self {
        let rotation = Rotation3::from_scaled_axis(Vector3::from(rotation_rad)).into_inner();
        Ellipsoid {
            shape: EllipsoidShape::new(
                Point3::from(centre_mm),
                Vector3::from(semi_axes_mm),
                rotation,
            ),
            attenuation_per_mm,
        }
    }
}

impl AnalyticPhantom {
    /// A walnut about 26 mm × 24 mm × 30 mm (u × v × w), centred on the holder origin, so
    /// it fits the holder's 35 mm bore: a 1.2 mm shell (0.05/mm) around an air cavity, two
    /// kernel lobes (0.035/mm) split by a thin septum (0.045/mm) with air gaps between
    /// lobes, septum and shell, two air folds in each lobe, and three small dense
    /// inclusions (0.06/mm in total).
    pub fn walnut() -> Self {
        let shell = 0.05;
        let kernel = 0.035;
        let parts = vec![
            Ellipsoid::new([0.0, 0.0, 0.0], [13.0, 12.0, 15.0], [0.0, 0.0, 0.0], shell),
            Ellipsoid::new([0.0, 0.0, 0.0], [11.8, 10.8, 13.8], [0.0, 0.0, 0.0], -shell),
            // Kernel lobes either side of u = 0, slightly tilted like real halves.
            Ellipsoid::new(
                [-5.2, 0.0, -0.3],
                [4.4, 8.6, 11.4],
                [0.06, 0.0, 0.0],
                kernel,
            ),
            Ellipsoid::new([5.2, 0.0, 0.3], [4.4, 8.6, 11.4], [-0.06, 0.0, 0.0], kernel),
            // The septum between them.
            Ellipsoid::new([0.0, 0.0, 0.0], [0.25, 8.8, 11.8], [0.0, 0.0, 0.0], 0.045),
            // Air folds inside the lobes.
            Ellipsoid::new([-5.6, 3.5, 4.0], [1.2, 3.5, 0.8], [0.3, 0.0, 0.0], -kernel),
            Ellipsoid::new(
                [-5.0, -3.0, -5.0],
                [1.0, 3.0, 0.7],
                [-0.4, 0.0, 0.0],
                -kernel,
            ),
            Ellipsoid::new([5.6, 2.5, -3.5], [1.1, 3.2, 0.8], [0.2, 0.0, 0.0], -kernel),
            Ellipsoid::new([5.2, -3.5, 5.5], [0.9, 2.6, 0.7], [-0.3, 0.0, 0.0], -kernel),
            // Small dense inclusions.
            Ellipsoid::new([-4.5, -1.0, 1.5], [0.6, 0.6, 0.6], [0.0, 0.0, 0.0], 0.025),
            Ellipsoid::new([4.8, 1.5, 0.5], [0.9, 0.7, 0.8], [0.0, 0.0, 0.5], 0.025),
            Ellipsoid::new(
                [-6.0, 0.5, -8.0],
                [0.45, 0.45, 0.45],
                [0.0, 0.0, 0.0],
                0.025,
            ),
        ];
        AnalyticPhantom { parts }
    }

    /// Attenuation (per mm) at `p` (holder frame, mm).
    pub fn attenuation_at(&self, p: &Point3<f64>) -> f64 {
        self.parts
            .iter()
            .filter(|e| e.shape.contains(p))
            .map(|e| e.attenuation_per_mm)
            .sum()
    }

    /// Line integral (attenuation × mm, dimensionless) along the whole line `o + s d`.
    #[inline]
    pub fn line_integral(&self, o: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        self.parts
            .iter()
            .map(|e| e.attenuation_per_mm * e.shape.chord(o, d))
            .sum()
    }

    /// The smallest axis-aligned box holding every part: (min corner, max corner), mm.
    pub fn bounds_mm(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for e in &self.parts {
            let c = e.shape.centre;
            let h = e.shape.half_extent_mm;
            lo = lo.inf(&(c - h));
            hi = hi.sup(&(c + h));
        }
        (lo, hi)
    }

    /// The phantom sampled on `grid`: each voxel holds the mean attenuation over its cube.
    ///
    /// Exact where a voxel lies wholly inside or outside a part (decided from the distance
    /// bound of [`EllipsoidShape::lipschitz`]); voxels cut by a surface average
    /// `sub³` points of their cube (`sub` ≥ 1).
    pub fn voxelise(&self, grid: &VolumeGrid, sub: usize) -> Volume {
        let sub = sub.max(1);
        let [nx, ny, _] = grid.size;
        let half_diag = 0.5
            * (grid.voxel_mm[0].powi(2) + grid.voxel_mm[1].powi(2) + grid.voxel_mm[2].powi(2))
                .sqrt();
        let offsets: Vec<Vector3<f64>> = (0..sub * sub * sub)
            .map(|k| {
                let f = |i: usize, s: f64| ((i as f64 + 0.5) / sub as f64 - 0.5) * s;
                Vector3::new(
                    f(k % sub, grid.voxel_mm[0]),
                    f((k / sub) % sub, grid.voxel_mm[1]),
                    f(k / (sub * sub), grid.voxel_mm[2]),
                )
            })
            .collect();
        let mut data = vec![0.0f32; grid.len()];
        data.par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, slab)| {
                for e in &self.parts {
                    let c = e.shape.centre;
                    let h = e.shape.half_extent_mm;
                    let z = grid.origin_mm[2] + k as f64 * grid.voxel_mm[2];
                    if (z - c.z).abs() > h.z + half_diag {
                        continue;
                    }
                    let range = |axis: usize, n: usize| {
                        let lo = ((c[axis] - h[axis] - half_diag - grid.origin_mm[axis])
                            / grid.voxel_mm[axis])
                            .floor()
                            .max(0.0) as usize;
                        let hi = ((c[axis] + h[axis] + half_diag - grid.origin_mm[axis])
                            / grid.voxel_mm[axis])
                            .ceil()
                            .clamp(-1.0, n as f64 - 1.0);
                        (lo, hi as isize)
                    };
                    let (i0, i1) = range(0, nx);
                    let (j0, j1) = range(1, ny);
                    let margin = half_diag * e.shape.lipschitz();
                    for j in j0 as isize..=j1 {
                        for i in i0 as isize..=i1 {
                            let p = grid.voxel_centre_mm(i as usize, j as usize, k);
                            let rho = e.shape.unit_radius(&p);
                            let fraction = if rho + margin <= 1.0 {
                                1.0
                            } else if rho - margin >= 1.0 {
                                0.0
                            } else {
                                let inside = offsets
                                    .iter()
                                    .filter(|o| e.shape.contains(&(p + **o)))
                                    .count();
                                inside as f64 / offsets.len() as f64
                            };
                            if fraction > 0.0 {
                                slab[i as usize + nx * j as usize] +=
                                    (fraction * e.attenuation_per_mm) as f32;
                            }
                        }
                    }
                }
            });
        Volume { grid: *grid, data }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walnut_is_organic_non_negative_and_fits_the_bore() {
        let w = AnalyticPhantom::walnut();
        let (mut max, mut argmax) = (0.0, Point3::origin());
        for i in 0..60 {
            for j in 0..60 {
                for k in 0..60 {
                    let p = Point3::new(
                        -18.0 + 0.61 * i as f64,
                        -18.0 + 0.61 * j as f64,
                        -20.0 + 0.67 * k as f64,
                    );
                    let mu = w.attenuation_at(&p);
                    assert!(mu > -1e-12, "negative attenuation {mu} at {p}");
                    assert!(
                        mu == 0.0 || p.x.hypot(p.y) < 17.0,
                        "walnut outside the bore at {p}"
                    );
                    if mu > max {
                        max = mu;
                        argmax = p;
                    }
                }
            }
        }
        assert!((0.05..=0.0601).contains(&max), "max {max} at {argmax}");
    }

    #[test]
    fn voxelised_walnut_integrates_to_the_analytic_mass() {
        let w = AnalyticPhantom::walnut();
        let grid = VolumeGrid::centred([64, 64, 72], 0.45, [0.0, 0.0, 0.0]).unwrap();
        let vol = w.voxelise(&grid, 4);
        let voxel = 0.45f64.powi(3);
        let mass: f64 = vol.data.iter().map(|&v| v as f64).sum::<f64>() * voxel;
        // Exact mass: sum of attenuation × ellipsoid volume (4/3 π abc = 4/3 π / det M).
        let exact: f64 = w
            .parts
            .iter()
            .map(|e| {
                e.attenuation_per_mm * 4.0 / 3.0 * std::f64::consts::PI
                    / e.shape.to_unit.determinant().abs()
            })
            .sum();
        assert!((mass - exact).abs() < 2e-3 * exact, "{mass} vs {exact}");
        // A voxel well inside a lobe holds the kernel attenuation exactly.
        let k = grid.index(48, 32, 36);
        let p = grid.voxel_centre_mm(48, 32, 36);
        assert!(
            (vol.data[k] as f64 - w.attenuation_at(&p)).abs() < 1e-6,
            "{p}"
        );
    }
}

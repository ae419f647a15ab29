//! RMSE, PSNR and SSIM of a reconstruction against a reference volume, inside a mask.

use crate::geometry::{Volume, VolumeGrid};

/// Image-quality scores of one volume against a reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scores {
    /// Root-mean-square error inside the mask (per mm, the volume's unit).
    pub rmse: f64,
    /// Peak signal-to-noise ratio in dB: `20 log10(peak / rmse)` with peak the reference's
    /// value range inside the mask.
    pub psnr_db: f64,
    /// Mean structural similarity (3-D, 7³ box windows centred on masked voxels), with the
    /// usual constants `C1 = (0.01 L)²`, `C2 = (0.03 L)²` for the reference's range L.
    pub ssim: f64,
}

/// Voxels inside the holder's interior: a cylinder about the z (w) axis of `radius_mm`
/// and `height_mm`, centred on the holder origin.
pub fn cylinder_mask(grid: &VolumeGrid, radius_mm: f64, height_mm: f64) -> Vec<bool> {
    let [nx, ny, nz] = grid.size;
    let mut mask = vec![false; grid.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = grid.voxel_centre_mm(i, j, k);
                mask[grid.index(i, j, k)] =
                    p.x * p.x + p.y * p.y <= radius_mm * radius_mm && p.z.abs() <= height_mm / 2.0;
            }
        }
    }
    mask
}

/// Scores `volume` against `reference` (same grid) inside `mask`.
///
/// # Panics
/// When the grids differ or the mask has the wrong length (a programming error).
pub fn compare(volume: &Volume, reference: &Volume, mask: &[bool]) -> Scores {
    assert_eq!(volume.grid, reference.grid, "compare needs one grid");
    assert_eq!(mask.len(), volume.data.len());
    let (mut sum_sq, mut n) = (0.0f64, 0usize);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for ((&v, &r), &m) in volume.data.iter().zip(&reference.data).zip(mask) {
        if m {
            let d = v as f64 - r as f64;
            sum_sq += d * d;
            n += 1;
            lo = lo.min(r as f64);
            hi = hi.max(r as f64);
        }
    }
    let rmse = (sum_sq / n.max(1) as f64).sqrt();
    let peak = (hi - lo).max(f64::MIN_POSITIVE);
    let psnr_db = 20.0 * (peak / rmse.max(f64::MIN_POSITIVE)).log10();
    let ssim = ssim_3d(volume, reference, mask, peak);
    Scores {
        rmse,
        psnr_db,
        ssim,
    }
}

/// Mean SSIM over 7³ box windows centred on masked voxels, using summed-volume tables
/// so that the cost does not grow with the window.
fn ssim_3d(volume: &Volume, reference: &Volume, mask: &[bool], range: f64) -> f64 {
    const HALF: usize = 3;
    let g = &volume.grid;
    let [nx, ny, nz] = g.size;
    let (c1, c2) = ((0.01 * range).powi(2), (0.03 * range).powi(2));
    // Integral volumes of x, y, x², y², xy with a zero border (size (n+1)³).
    let (sx, sy, sz) = (nx + 1, ny + 1, nz + 1);
    let idx = |i: usize, j: usize, k: usize| i + sx * (j + sy * k);
    let mut tables = vec![[0.0f64; 5]; sx * sy * sz];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let a = volume.data[g.index(i, j, k)] as f64;
                let b = reference.data[g.index(i, j, k)] as f64;
                let own = [a, b, a * a, b * b, a * b];
                let mut t = [0.0; 5];
                for (c, t) in t.iter_mut().enumerate() {
                    *t = own[c]
                        + tables[idx(i, j + 1, k + 1)][c]
                        + tables[idx(i + 1, j, k + 1)][c]
                        + tables[idx(i + 1, j + 1, k)][c]
                        - tables[idx(i, j, k + 1)][c]
                        - tables[idx(i, j + 1, k)][c]
                        - tables[idx(i + 1, j, k)][c]
                        + tables[idx(i, j, k)][c];
                }
                tables[idx(i + 1, j + 1, k + 1)] = t;
            }
        }
    }
    let box_sum = |lo: [usize; 3], hi: [usize; 3], c: usize| {
        let t = |i, j, k| tables[idx(i, j, k)][c];
        t(hi[0], hi[1], hi[2])
            - t(lo[0], hi[1], hi[2])
            - t(hi[0], lo[1], hi[2])
            - t(hi[0], hi[1], lo[2])
            + t(lo[0], lo[1], hi[2])
            + t(lo[0], hi[1], lo[2])
            + t(hi[0], lo[1], lo[2])
            - t(lo[0], lo[1], lo[2])
    };
    let (mut total, mut count) = (0.0, 0usize);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if !mask[g.index(i, j, k)] {
                    continue;
                }
                let lo = [
                    i.saturating_sub(HALF),
                    j.saturating_sub(HALF),
                    k.saturating_sub(HALF),
                ];
                let hi = [
                    (i + HALF + 1).min(nx),
                    (j + HALF + 1).min(ny),
                    (k + HALF + 1).min(nz),
                ];
                let n = ((hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])) as f64;
                let s: Vec<f64> = (0..5).map(|c| box_sum(lo, hi, c) / n).collect();
                let (mx, my) = (s[0], s[1]);
                let vx = (s[2] - mx * mx).max(0.0);
                let vy = (s[3] - my * my).max(0.0);
                let cov = s[4] - mx * my;
                total += ((2.0 * mx * my + c1) * (2.0 * cov + c2))
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
                count += 1;
            }
        }
    }
    total / count.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ball(grid: VolumeGrid, radius: f64, value: f32) -> Volume {
        let mut v = Volume::zeros(grid);
        let [nx, ny, nz] = grid.size;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    if grid.voxel_centre_mm(i, j, k).coords.norm() <= radius {
                        v.data[grid.index(i, j, k)] = value;
                    }
                }
            }
        }
        v
    }

    #[test]
    fn identical_volumes_score_perfectly_and_noise_lowers_scores() {
        let grid = VolumeGrid::centred([20, 20, 20], 1.0, [0.0; 3]).unwrap();
        let reference = ball(grid, 6.0, 0.05);
        let mask = cylinder_mask(&grid, 9.0, 18.0);
        let same = compare(&reference, &reference, &mask);
        assert_eq!(same.rmse, 0.0);
        assert!((same.ssim - 1.0).abs() < 1e-9);
        let mut noisy = reference.clone();
        noisy
            .data
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v += if i % 2 == 0 { 0.005 } else { -0.005 });
        let s = compare(&noisy, &reference, &mask);
        assert!((s.rmse - 0.005).abs() < 1e-6, "{}", s.rmse);
        assert!((s.psnr_db - 20.0).abs() < 1e-3, "{}", s.psnr_db);
        assert!(s.ssim < 0.99 && s.ssim > 0.0);
        let shifted = ball(
            VolumeGrid {
                origin_mm: [-8.5, -9.5, -9.5],
                ..grid
            },
            6.0,
            0.05,
        );
        let moved = Volume {
            grid,
            data: shifted.data,
        };
        let m = compare(&moved, &reference, &mask);
        // The shifted ball differs by its full value 0.05 exactly where one of the two
        // balls has a voxel the other lacks.
        let (differing, inside) = mask
            .iter()
            .zip(moved.data.iter().zip(&reference.data))
            .filter(|(&m, _)| m)
            .fold((0usize, 0usize), |(d, n), (_, (a, b))| {
                (d + usize::from(a != b), n + 1)
            });
        let expected_rmse = 0.05 * (differing as f64 / inside as f64).sqrt();
        assert!(differing > 100, "{differing} voxels differ");
        assert!(
            (m.rmse - expected_rmse).abs() < 1e-9,
            "{} vs {expected_rmse}",
            m.rmse
        );
        assert!(
            (m.psnr_db - 20.0 * (0.05 / expected_rmse).log10()).abs() < 1e-6,
            "{}",
            m.psnr_db
        );
        assert!(m.rmse > 2.0 * s.rmse, "{} vs {}", m.rmse, s.rmse);
        // A one-voxel shift of a 6 mm ball is a larger defect than ±0.005 noise by SSIM
        // too: its surface windows lose their structure.
        assert!(m.ssim < 0.99, "shifted SSIM {}", m.ssim);
        assert!(m.ssim < s.ssim, "shifted {} vs noisy {}", m.ssim, s.ssim);
    }

    #[test]
    fn ssim_matches_a_direct_window_sum() {
        let grid = VolumeGrid::centred([9, 8, 10], 1.0, [0.0; 3]).unwrap();
        let a = Volume {
            grid,
            data: (0..grid.len())
                .map(|i| ((i * 7919) % 97) as f32 / 97.0)
                .collect(),
        };
        let b = Volume {
            grid,
            data: (0..grid.len())
                .map(|i| ((i * 104729) % 89) as f32 / 89.0)
                .collect(),
        };
        let mut mask = vec![false; grid.len()];
        let centre = grid.index(4, 4, 5);
        mask[centre] = true;
        let got = ssim_3d(&a, &b, &mask, 1.0);
        let (mut s, mut n) = ([0.0f64; 5], 0.0);
        for k in 2..=8 {
            for j in 1..=7 {
                for i in 1..=7 {
                    let (x, y) = (
                        a.data[grid.index(i, j, k)] as f64,
                        b.data[grid.index(i, j, k)] as f64,
                    );
                    for (c, v) in [x, y, x * x, y * y, x * y].into_iter().enumerate() {
                        s[c] += v;
                    }
                    n += 1.0;
                }
            }
        }
        let m: Vec<f64> = s.iter().map(|v| v / n).collect();
        let (c1, c2) = (1e-4, 9e-4);
        let want = ((2.0 * m[0] * m[1] + c1) * (2.0 * (m[4] - m[0] * m[1]) + c2))
            / ((m[0] * m[0] + m[1] * m[1] + c1) * (m[2] - m[0] * m[0] + m[3] - m[1] * m[1] + c2));
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
}

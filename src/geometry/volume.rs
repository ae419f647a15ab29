//! The reconstruction grid: voxels in the holder frame (x, y, z = u, v, w).

use crate::error::{Error, Result};
use nalgebra::Point3;

/// The smallest voxel robct accepts (mm): 0.1 µm, far below any X-ray detector's reach.
pub const MIN_VOXEL_MM: f64 = 1e-4;
/// The largest voxel robct accepts (mm): 10 m.
pub const MAX_VOXEL_MM: f64 = 1e4;
/// The most voxels a grid may have (2⁴⁰; memory is checked separately before use).
pub const MAX_VOXELS: u128 = 1 << 40;

/// A regular voxel grid. Voxel (i, j, k) has its centre at `origin_mm + (i, j, k) * voxel_mm`;
/// storage is x fastest, then y, then z (FORMATS.md "Volumes").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VolumeGrid {
    /// Voxel counts [nx, ny, nz].
    pub size: [usize; 3],
    /// Voxel size along x, y, z in mm.
    pub voxel_mm: [f64; 3],
    /// Centre of the first voxel (mm).
    pub origin_mm: [f64; 3],
}

/// A volume of linear attenuation per mm on a [`VolumeGrid`].
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// The grid.
    pub grid: VolumeGrid,
    /// Voxel values, x fastest.
    pub data: Vec<f32>,
}

impl VolumeGrid {
    /// A grid of `size` cubic voxels of `voxel_mm`, centred on `centre_mm`: the first voxel
    /// centre is at `c - (N - 1) / 2 * S`.
    pub fn centred(size: [usize; 3], voxel_mm: f64, centre_mm: [f64; 3]) -> Result<Self> {
        if size.contains(&0) {
            return Err(Error::invalid(format!(
                "volume size must be positive along every axis (got {size:?})"
            )));
        }
        if !(MIN_VOXEL_MM..=MAX_VOXEL_MM).contains(&voxel_mm) {
            return Err(Error::invalid(format!(
                "voxel size must be {MIN_VOXEL_MM} to {MAX_VOXEL_MM} mm (got {voxel_mm})"
            )));
        }
        let voxels: u128 = size.iter().map(|&n| n as u128).product();
        if voxels > MAX_VOXELS {
            return Err(Error::invalid(format!(
                "volume size {size:?} has {voxels} voxels, more than {MAX_VOXELS}"
            )));
        }
        let mut origin_mm = [0.0; 3];
        for a in 0..3 {
            origin_mm[a] = centre_mm[a] - (size[a] as f64 - 1.0) / 2.0 * voxel_mm;
            let far_mm = origin_mm[a] + (size[a] as f64 - 1.0) * voxel_mm;
            if !(origin_mm[a].is_finite() && far_mm.is_finite()) {
                return Err(Error::invalid(format!(
                    "volume of {size:?} voxels of {voxel_mm} mm centred on {centre_mm:?} mm does not have finite corners"
                )));
            }
        }
        Ok(VolumeGrid {
            size,
            voxel_mm: [voxel_mm; 3],
            origin_mm,
        })
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.size[0] * self.size[1] * self.size[2]
    }

    /// Whether the grid has no voxels (never true for a grid made by [`Self::centred`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index of voxel (i, j, k).
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.size[0] * (j + self.size[1] * k)
    }

    /// Centre of voxel (i, j, k), mm.
    pub fn voxel_centre_mm(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::new(
            self.origin_mm[0] + i as f64 * self.voxel_mm[0],
            self.origin_mm[1] + j as f64 * self.voxel_mm[1],
            self.origin_mm[2] + k as f64 * self.voxel_mm[2],
        )
    }

    /// Bytes needed for one f32 volume on this grid.
    pub fn bytes(&self) -> u128 {
        self.size.iter().map(|&n| n as u128).product::<u128>() * 4
    }
}

impl Volume {
    /// A zero volume on `grid`.
    pub fn zeros(grid: VolumeGrid) -> Self {
        Volume {
            data: vec![0.0; grid.len()],
            grid,
        }
    }
}

//! How much of a volume the frames' rays see, checked before reconstructing: a volume
//! outside every ray would come out all zero after "0 iterations" and look like a result.

use crate::error::{Error, Result};
use crate::geometry::{ProjectionGeometry, VolumeGrid};
use nalgebra::Point3;

/// Sample points per axis over the volume (its corner voxel centres included).
const SAMPLES_PER_AXIS: usize = 9;
/// Below this share of the volume inside at least one frame's beam, a warning is given.
const MIN_SEEN_SHARE: f64 = 0.5;

/// What the rays of a scan see of a volume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Share of sample points inside at least one frame's beam.
    pub seen_share: f64,
    /// Share of (sample point, frame) pairs where the point projects onto the detector.
    pub mean_frame_share: f64,
    /// Detector pixels whose ray may cross the volume, over all frames (the pixels inside
    /// the bounding rectangle of the projected volume corners).
    pub rays_through: u64,
    /// All detector pixels over all frames.
    pub rays_total: u64,
}

fn on_detector(g: &ProjectionGeometry, p: &Point3<f64>) -> bool {
    g.project(p).is_some_and(|(c, r)| {
        c >= -0.5 && r >= -0.5 && c <= g.cols as f64 - 0.5 && r <= g.rows as f64 - 0.5
    })
}

/// Pixels inside the bounding rectangle of the projected volume corners (the whole
/// detector when a corner lies behind the source).
fn rays_through(g: &ProjectionGeometry, grid: &VolumeGrid) -> u64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for corner in 0..8 {
        let idx = |a: usize| {
            if corner >> a & 1 == 1 {
                grid.size[a] - 1
            } else {
                0
            }
        };
        let p = grid.voxel_centre_mm(idx(0), idx(1), idx(2));
        let Some((c, r)) = g.project(&p) else {
            return (g.cols * g.rows) as u64;
        };
        for (a, v) in [c, r].into_iter().enumerate() {
            lo[a] = lo[a].min(v);
            hi[a] = hi[a].max(v);
        }
    }
    let count = |lo: f64, hi: f64, n: usize| {
        let first = lo.ceil().max(0.0);
        let last = hi.floor().min(n as f64 - 1.0);
        if last >= first {
            (last - first + 1.0) as u64
        } else {
            0
        }
    };
    count(lo[0], hi[0], g.cols) * count(lo[1], hi[1], g.rows)
}

/// Measures what `geometries` see of `grid`.
pub fn coverage(geometries: &[ProjectionGeometry], grid: &VolumeGrid) -> Coverage {
    let axis = |a: usize, k: usize| {
        let last = grid.size[a] - 1;
        (k * last) / (SAMPLES_PER_AXIS - 1)
    };
    let mut samples = Vec::with_capacity(SAMPLES_PER_AXIS.pow(3));
    for i in 0..SAMPLES_PER_AXIS {
        for j in 0..SAMPLES_PER_AXIS {
            for k in 0..SAMPLES_PER_AXIS {
                samples.push(grid.voxel_centre_mm(axis(0, i), axis(1, j), axis(2, k)));
            }
        }
    }
    let (mut seen, mut pairs) = (0usize, 0usize);
    for p in &samples {
        let frames = geometries.iter().filter(|g| on_detector(g, p)).count();
        seen += usize::from(frames > 0);
        pairs += frames;
    }
    let n = samples.len() as f64;
    Coverage {
        seen_share: seen as f64 / n,
        mean_frame_share: pairs as f64 / (n * geometries.len().max(1) as f64),
        rays_through: geometries.iter().map(|g| rays_through(g, grid)).sum(),
        rays_total: geometries.iter().map(|g| (g.cols * g.rows) as u64).sum(),
    }
}

impl Coverage {
    /// An error when no ray crosses the volume; otherwise the warnings to print (part of
    /// the volume outside every beam, fewer rays than voxels).
    pub fn check(&self, grid: &VolumeGrid) -> Result<Vec<String>> {
        if self.seen_share == 0.0 || self.rays_through == 0 {
            return Err(Error::invalid(format!(
                "the volume (first voxel centre {:?} mm, {:?} voxels of {:?} mm) lies outside every frame's rays: \
                 it would reconstruct to zeros; check --center-mm, --size and --voxel-mm",
                grid.origin_mm, grid.size, grid.voxel_mm
            )));
        }
        let mut warnings = Vec::new();
        if self.seen_share < MIN_SEEN_SHARE {
            warnings.push(format!(
                "warning: only {:.0} % of the volume lies inside any frame's beam; the rest stays 0",
                100.0 * self.seen_share
            ));
        }
        if (self.rays_through as u128) < grid.len() as u128 {
            warnings.push(format!(
                "warning: only {} rays ({:.1} % of the frames' pixels) cross the volume for its {} voxels: \
                 the problem is underdetermined (use fewer or larger voxels, or more frames)",
                self.rays_through,
                100.0 * self.rays_through as f64 / self.rays_total as f64,
                grid.len()
            ));
        }
        Ok(warnings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{BeamKind, Setup};

    fn frames() -> Vec<ProjectionGeometry> {
        let setup = Setup::paper();
        (0..8)
            .map(|k| {
                let pose = crate::recon::circular_pose(k as f64 * 45f64.to_radians(), 400.0);
                ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone)
            })
            .collect()
    }

    #[test]
    fn a_centred_volume_is_seen_and_a_distant_one_is_refused() {
        let g = frames();
        let inside = VolumeGrid::centred([32; 3], 0.5, [0.0; 3]).unwrap();
        let c = coverage(&g, &inside);
        assert_eq!(c.seen_share, 1.0);
        assert!(c.check(&inside).unwrap().is_empty(), "{c:?}");
        let far = VolumeGrid::centred([32; 3], 0.5, [1000.0, 0.0, 0.0]).unwrap();
        let c = coverage(&g, &far);
        assert_eq!(c.seen_share, 0.0);
        assert!(c
            .check(&far)
            .unwrap_err()
            .to_string()
            .contains("outside every"));
        let tiny = VolumeGrid::centred([32; 3], 1e-4, [0.0; 3]).unwrap();
        let warnings = coverage(&g, &tiny)
            .check(&tiny)
            .unwrap_or_else(|e| vec![e.to_string()]);
        assert!(!warnings.is_empty());
    }
}

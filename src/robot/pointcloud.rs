//! Point clouds (depth cameras watching the arm, read by [`crate::io::pointcloud`]) in a
//! uniform grid that buckets the points so a query near a link touches only the few cells
//! around it.

use nalgebra::Point3;

/// Points bucketed in a uniform grid over their bounding box (mm, source frame). Points of
/// one cell are stored contiguously (cells in x-fastest order), so a query over a box
/// visits only the cells it overlaps.
#[derive(Debug, Clone)]
pub struct PointGrid {
    min_mm: [f64; 3],
    max_mm: [f64; 3],
    cell_mm: f64,
    dims: [usize; 3],
    /// `cell_start[c]..cell_start[c + 1]` indexes `points` for cell c.
    cell_start: Vec<u32>,
    points: Vec<[f64; 3]>,
}

impl PointGrid {
    /// Buckets `points` (mm) with cells of about `cell_mm` (enlarged if the grid would
    /// exceed 4 M cells).
    pub fn new(points: &[Point3<f64>], cell_mm: f64) -> PointGrid {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                min[k] = min[k].min(p[k]);
                max[k] = max[k].max(p[k]);
            }
        }
        let mut cell = cell_mm.max(1e-3);
        let dims = loop {
            let d: [usize; 3] =
                std::array::from_fn(|k| ((max[k] - min[k]) / cell).floor() as usize + 1);
            if d[0] * d[1] * d[2] <= 4 << 20 {
                break d;
            }
            cell *= 1.5;
        };
        let ncells = dims[0] * dims[1] * dims[2];
        let cell_of = |p: &Point3<f64>| -> usize {
            let c: [usize; 3] =
                std::array::from_fn(|k| (((p[k] - min[k]) / cell) as usize).min(dims[k] - 1));
            c[0] + dims[0] * (c[1] + dims[1] * c[2])
        };
        let mut cell_start = vec![0u32; ncells + 1];
        for p in points {
            cell_start[cell_of(p) + 1] += 1;
        }
        for c in 0..ncells {
            cell_start[c + 1] += cell_start[c];
        }
        let mut fill = cell_start.clone();
        let mut sorted = vec![[0.0; 3]; points.len()];
        for p in points {
            let c = cell_of(p);
            sorted[fill[c] as usize] = [p.x, p.y, p.z];
            fill[c] += 1;
        }
        PointGrid {
            min_mm: min,
            max_mm: max,
            cell_mm: cell,
            dims,
            cell_start,
            points: sorted,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the grid holds no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The bounding box of the points (min, max) in mm.
    pub fn bounds_mm(&self) -> ([f64; 3], [f64; 3]) {
        (self.min_mm, self.max_mm)
    }

    /// All points (mm), in cell order.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// Calls `visit` with the points of every cell that overlaps the box [lo, hi] (mm);
    /// stops early and returns `true` as soon as `visit` does.
    pub fn any_in_box(
        &self,
        lo: [f64; 3],
        hi: [f64; 3],
        mut visit: impl FnMut(&[[f64; 3]]) -> bool,
    ) -> bool {
        let mut range = [(0usize, 0usize); 3];
        for k in 0..3 {
            if hi[k] < self.min_mm[k] || lo[k] > self.max_mm[k] {
                return false;
            }
            let a = ((lo[k] - self.min_mm[k]) / self.cell_mm).max(0.0) as usize;
            let b = ((hi[k] - self.min_mm[k]) / self.cell_mm).max(0.0) as usize;
            range[k] = (a.min(self.dims[k] - 1), b.min(self.dims[k] - 1));
        }
        for z in range[2].0..=range[2].1 {
            for y in range[1].0..=range[1].1 {
                let row = self.dims[0] * (y + self.dims[1] * z);
                let start = self.cell_start[row + range[0].0] as usize;
                let end = self.cell_start[row + range[0].1 + 1] as usize;
                if start < end && visit(&self.points[start..end]) {
                    return true;
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_box_query_finds_exactly_the_points_inside() {
        let points: Vec<Point3<f64>> = (0..2000)
            .map(|i| {
                let t = i as f64;
                Point3::new((t * 0.37).sin() * 300.0, (t * 0.11).cos() * 200.0, t * 0.5)
            })
            .collect();
        let grid = PointGrid::new(&points, 20.0);
        let (lo, hi) = ([-50.0, -60.0, 100.0], [80.0, 10.0, 600.0]);
        let inside = |p: &[f64; 3]| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]);
        let mut found = 0;
        grid.any_in_box(lo, hi, |cell| {
            found += cell.iter().filter(|p| inside(p)).count();
            false
        });
        let truth = points.iter().filter(|p| inside(&[p.x, p.y, p.z])).count();
        assert!(truth > 10);
        assert_eq!(found, truth);
    }
}

//! Per-frame projection geometry in the volume (holder) frame: the four vectors of
//! RTK's `AddProjection(source, detector, rowVector, columnVector)` and ASTRA's `cone_vec`.

use super::{Pose, Setup};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Cone beam (from a focal spot) or parallel beam (the paper's reconstructions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BeamKind {
    /// Rays diverge from the focal spot to each pixel centre.
    #[default]
    Cone,
    /// Rays parallel to the central ray; the detector is scaled to the plane through the
    /// holder origin (pixel pitch × source–object / source–detector distance).
    Parallel,
}

/// Where the rays of one frame come from, in the volume frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Beam {
    /// Focal-spot position (mm).
    Cone { source_mm: Point3<f64> },
    /// Unit ray direction (towards the detector).
    Parallel { direction: Vector3<f64> },
}

/// The geometry of one projection in the volume (holder) frame.
///
/// Pixel (col, row) has its centre at `detector_origin_mm + col * u_mm + row * v_mm`.
/// A cone-beam ray runs from the source to that point; a parallel-beam ray runs through
/// that point along the beam direction (the whole line counts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionGeometry {
    /// The ray origin (cone) or direction (parallel).
    pub beam: Beam,
    /// Centre of pixel (0, 0), mm.
    pub detector_origin_mm: Point3<f64>,
    /// One column step (col + 1), mm.
    pub u_mm: Vector3<f64>,
    /// One row step (row + 1), mm.
    pub v_mm: Vector3<f64>,
    /// Detector columns.
    pub cols: usize,
    /// Detector rows.
    pub rows: usize,
}

impl ProjectionGeometry {
    /// The geometry of a frame whose holder pose (holder → source) is `pose`.
    pub fn from_pose(setup: &Setup, pose: &Pose, kind: BeamKind) -> Self {
        let d = &setup.detector;
        let [du, dv] = d.pixel_mm;
        let [cx, cy] = d.principal_px;
        let to_holder = pose.inverse();
        let (scale, plane_z, beam) = match kind {
            BeamKind::Cone => (
                1.0,
                setup.sdd_mm,
                Beam::Cone {
                    source_mm: to_holder.apply(&Point3::origin()),
                },
            ),
            BeamKind::Parallel => {
                let object_z = pose.translation_mm().z;
                (
                    object_z / setup.sdd_mm,
                    object_z,
                    Beam::Parallel {
                        direction: to_holder.apply_vector(&Vector3::z()),
                    },
                )
            }
        };
        let origin_src = Point3::new(-cx * du * scale, -cy * dv * scale, plane_z);
        ProjectionGeometry {
            beam,
            detector_origin_mm: to_holder.apply(&origin_src),
            u_mm: to_holder.apply_vector(&Vector3::new(du * scale, 0.0, 0.0)),
            v_mm: to_holder.apply_vector(&Vector3::new(0.0, dv * scale, 0.0)),
            cols: d.cols,
            rows: d.rows,
        }
    }

    /// The centre of pixel (col, row) in the volume frame (fractional pixels allowed).
    pub fn pixel_mm(&self, col: f64, row: f64) -> Point3<f64> {
        self.detector_origin_mm + self.u_mm * col + self.v_mm * row
    }

    /// The centre of the detector (the point between the middle pixels), mm.
    pub fn detector_centre_mm(&self) -> Point3<f64> {
        self.pixel_mm(
            (self.cols as f64 - 1.0) / 2.0,
            (self.rows as f64 - 1.0) / 2.0,
        )
    }

    /// The ray of pixel (col, row) as (start point, unit direction). For a cone beam the
    /// start is the source; for a parallel beam it is the pixel point itself.
    pub fn ray(&self, col: f64, row: f64) -> (Point3<f64>, Vector3<f64>) {
        let pixel = self.pixel_mm(col, row);
        match self.beam {
            Beam::Cone { source_mm } => (source_mm, (pixel - source_mm).normalize()),
            Beam::Parallel { direction } => (pixel, direction),
        }
    }

    /// Projects a volume-frame point to fractional (col, row), or `None` when it lies
    /// behind the source (cone) — the inverse of [`Self::pixel_mm`] along the ray.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let normal = self.u_mm.cross(&self.v_mm);
        let (origin, dir) = match self.beam {
            Beam::Cone { source_mm } => (source_mm, p - source_mm),
            Beam::Parallel { direction } => (*p, direction),
        };
        let denom = dir.dot(&normal);
        if denom.abs() < 1e-300 {
            return None;
        }
        let s = (self.detector_origin_mm - origin).dot(&normal) / denom;
        if matches!(self.beam, Beam::Cone { .. }) && s <= 0.0 {
            return None;
        }
        let hit = origin + dir * s - self.detector_origin_mm;
        // Solve hit = col * u + row * v in the detector plane (u ⟂ v for a flat panel,
        // but solve the 2 × 2 system so skewed detectors work too).
        let (uu, uv, vv) = (
            self.u_mm.dot(&self.u_mm),
            self.u_mm.dot(&self.v_mm),
            self.v_mm.dot(&self.v_mm),
        );
        let (hu, hv) = (hit.dot(&self.u_mm), hit.dot(&self.v_mm));
        let det = uu * vv - uv * uv;
        Some(((hu * vv - hv * uv) / det, (hv * uu - hu * uv) / det))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PoseJson;

    #[test]
    fn projected_holder_point_matches_formats_formula() {
        let mut setup = Setup::paper();
        setup.detector.principal_px = [351.25, 367.8];
        let pose = Pose::from_json(&PoseJson {
            rz_ry_rx_deg: [12.0, -33.0, 97.0],
            t_mm: [3.0, -4.0, 410.0],
        });
        let g = ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone);
        for p in [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(18.0, -5.0, 24.0),
            Point3::new(-10.0, 7.0, -20.0),
        ] {
            let expected = setup.project(&pose, &p);
            let (c, r) = g.project(&p).unwrap();
            assert!((c - expected.x).abs() < 1e-9 && (r - expected.y).abs() < 1e-9);
            // And the ray through that pixel passes through p.
            let (s, dir) = g.ray(c, r);
            let off = (p - s) - dir * (p - s).dot(&dir);
            assert!(off.norm() < 1e-9);
        }
    }

    #[test]
    fn parallel_beam_matches_cone_at_holder_origin() {
        let setup = Setup::paper();
        let pose = Pose::from_json(&PoseJson {
            rz_ry_rx_deg: [40.0, 10.0, 80.0],
            t_mm: [0.0, 0.0, 400.0],
        });
        let cone = ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone);
        let par = ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Parallel);
        let o = Point3::origin();
        let (c1, r1) = cone.project(&o).unwrap();
        let (c2, r2) = par.project(&o).unwrap();
        assert!((c1 - c2).abs() < 1e-9 && (r1 - r2).abs() < 1e-9);
        // A point 1 mm along u at the object plane moves sdd/sod/du pixels in both.
        let p = Point3::from(pose.inverse().apply_vector(&Vector3::x()));
        let (c1b, _) = cone.project(&p).unwrap();
        let (c2b, _) = par.project(&p).unwrap();
        assert!((c1b - c1 - 9.0).abs() < 1e-6 && (c2b - c2 - 9.0).abs() < 1e-6);
    }
}

//! The lab: detector, source-to-detector distance, robot placement, obstacles
//! (FORMATS.md "setup.json").

use super::{Obstacle, Pose, PoseJson};
use crate::error::{Error, Result};
use nalgebra::{Point3, Vector2};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The most pixels along either side of a detector robct accepts.
pub const MAX_DETECTOR_PX: usize = 65536;
/// The largest pixel pitch robct accepts (mm).
pub const MAX_PIXEL_MM: f64 = 100.0;
/// The largest source-to-detector distance robct accepts (mm): 100 m.
pub const MAX_SDD_MM: f64 = 1e5;
/// How far from the detector's centre the principal point may lie, in detector widths.
const PRINCIPAL_RANGE_DETECTORS: f64 = 10.0;

/// A flat-panel detector perpendicular to the source frame's z axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detector {
    /// Number of columns (image width).
    pub cols: usize,
    /// Number of rows (image height).
    pub rows: usize,
    /// Pixel pitch [du, dv] in mm along columns and rows.
    pub pixel_mm: [f64; 2],
    /// Where the central ray hits the detector, [cx, cy] in pixels (may be fractional).
    pub principal_px: [f64; 2],
}

/// Where the robot stands and how the holder is mounted on its flange.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSetup {
    /// A lab's own URDF (path relative to the file that names it); `None` = built-in Panda.
    #[serde(default)]
    pub urdf: Option<String>,
    /// The robot base frame in the source frame: `p_src = base_pose * p_base` (mm).
    pub base_pose: PoseJson,
    /// The holder frame in the flange frame: `p_flange = holder_in_flange * p_holder` (mm).
    pub holder_in_flange: PoseJson,
}

/// The lab as `setup.json` describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    /// Source-to-detector distance in mm.
    pub sdd_mm: f64,
    /// The detector as written in the frames (after any binning).
    pub detector: Detector,
    /// The robot; needed by `plan` and `scan`, and by `calibrate` only for frames with
    /// joint readings but no pose.
    #[serde(default)]
    pub robot: Option<RobotSetup>,
    /// Obstacles of the lab (robct's extension, see `docs/setup.md`).
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
}

impl Detector {
    /// The paper's detector: 2880 × 2880 of 0.15 mm binned 4 × 4 to 720 × 720 of 0.6 mm.
    pub fn paper() -> Self {
        Detector {
            cols: 2880,
            rows: 2880,
            pixel_mm: [0.15, 0.15],
            principal_px: [1439.5, 1439.5],
        }
        .binned(4)
    }

    /// The detector after `factor × factor` binning: the pitch grows by `factor` and a
    /// principal point c becomes `(c - (factor - 1) / 2) / factor`.
    pub fn binned(&self, factor: usize) -> Self {
        let f = factor as f64;
        Detector {
            cols: self.cols / factor,
            rows: self.rows / factor,
            pixel_mm: [self.pixel_mm[0] * f, self.pixel_mm[1] * f],
            principal_px: [
                (self.principal_px[0] - (f - 1.0) / 2.0) / f,
                (self.principal_px[1] - (f - 1.0) / 2.0) / f,
            ],
        }
    }

    /// Whether a (fractional) pixel position lies on the detector, with `margin_px` inset.
    pub fn contains(&self, col: f64, row: f64, margin_px: f64) -> bool {
        col >= -0.5 + margin_px
            && row >= -0.5 + margin_px
            && col <= self.cols as f64 - 0.5 - margin_px
            && row <= self.rows as f64 - 0.5 - margin_px
    }

    /// Checks that the numbers make sense; `what` names the file for the message.
    pub fn validate(&self, what: &str) -> Result<()> {
        if self.cols == 0
            || self.rows == 0
            || self.cols > MAX_DETECTOR_PX
            || self.rows > MAX_DETECTOR_PX
        {
            return Err(Error::invalid(format!(
                "{what}: detector.cols and detector.rows must be 1 to {MAX_DETECTOR_PX} (got {} × {})",
                self.cols, self.rows
            )));
        }
        if self.cols as u64 * self.rows as u64 > crate::io::tiff::MAX_TIFF_PIXELS {
            return Err(Error::invalid(format!(
                "{what}: a detector of {} × {} pixels has more than the {} pixels a frame may have",
                self.cols,
                self.rows,
                crate::io::tiff::MAX_TIFF_PIXELS
            )));
        }
        if !self.pixel_mm.iter().all(|&p| p > 0.0 && p <= MAX_PIXEL_MM) {
            return Err(Error::invalid(format!(
                "{what}: detector.pixel_mm must be positive and at most {MAX_PIXEL_MM} mm (got {:?})",
                self.pixel_mm
            )));
        }
        let size = [self.cols as f64, self.rows as f64];
        let within = |a: usize| {
            let c = self.principal_px[a];
            c.is_finite() && (c - size[a] / 2.0).abs() <= PRINCIPAL_RANGE_DETECTORS * size[a]
        };
        if !(within(0) && within(1)) {
            return Err(Error::invalid(format!(
                "{what}: detector.principal_px must lie within {PRINCIPAL_RANGE_DETECTORS} detector widths of the detector (got {:?} for {} × {} pixels)",
                self.principal_px, self.cols, self.rows
            )));
        }
        Ok(())
    }
}

impl Default for Setup {
    fn default() -> Self {
        Setup::paper()
    }
}

impl Setup {
    /// The paper's lab: source–object 400 mm, object–detector 1760 mm, the binned
    /// 720 × 720 detector of 0.6 mm.
    pub fn paper() -> Self {
        Setup {
            sdd_mm: 2160.0,
            detector: Detector::paper(),
            robot: Some(RobotSetup::paper()),
            obstacles: super::lab::paper_obstacles(),
        }
    }

    /// Projects a point given in the source frame (mm) to detector (col, row) by
    /// FORMATS.md's eqs.: `col = sdd/du * x/z + cx`, `row = sdd/dv * y/z + cy`.
    pub fn project_source_point(&self, q: &Point3<f64>) -> Vector2<f64> {
        let d = &self.detector;
        Vector2::new(
            self.sdd_mm / d.pixel_mm[0] * q.x / q.z + d.principal_px[0],
            self.sdd_mm / d.pixel_mm[1] * q.y / q.z + d.principal_px[1],
        )
    }

    /// Projects a holder-frame point seen at `pose` (holder → source).
    pub fn project(&self, pose: &Pose, p_holder: &Point3<f64>) -> Vector2<f64> {
        self.project_source_point(&pose.apply(p_holder))
    }

    /// Parses `setup.json` text; `path` is used in messages and to resolve relative paths.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self> {
        let mut setup: Setup = serde_json::from_str(text)
            .map_err(|e| Error::file(path, format!("not a valid setup: {e}")))?;
        setup.validate(&path.display().to_string())?;
        if let Some(dir) = path.parent() {
            setup.resolve_paths(dir);
        }
        Ok(setup)
    }

    /// Reads and checks a `setup.json`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Setup::from_json_str(&text, path)
    }

    /// Checks the numbers; `what` names the file for the message.
    pub fn validate(&self, what: &str) -> Result<()> {
        if !(self.sdd_mm > 0.0 && self.sdd_mm <= MAX_SDD_MM) {
            return Err(Error::invalid(format!(
                "{what}: sdd_mm must be a positive number of mm, at most {MAX_SDD_MM} (got {})",
                self.sdd_mm
            )));
        }
        self.detector.validate(what)?;
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            obstacle.validate(what, i)?;
        }
        Ok(())
    }

    /// Why a holder whose origin sits at `pose` cannot have been imaged, if it cannot: the
    /// origin must lie between the source (z = 0) and the detector (z = sdd).
    pub fn pose_problem(&self, pose: &PoseJson) -> Option<String> {
        let z = pose.t_mm[2];
        if !pose.is_finite() {
            Some("the pose is not finite".into())
        } else if z <= 0.0 {
            Some(format!(
                "the holder is at or behind the X-ray source (t_mm z = {z} mm; the source is at z = 0)"
            ))
        } else if z >= self.sdd_mm {
            Some(format!(
                "the holder is at or behind the detector (t_mm z = {z} mm; the detector is at z = {} mm)",
                self.sdd_mm
            ))
        } else {
            None
        }
    }

    /// The files this setup names (the robot's URDF, obstacle meshes and point clouds).
    pub fn referenced_files(&self) -> Vec<std::path::PathBuf> {
        let mut files: Vec<std::path::PathBuf> = self
            .robot
            .iter()
            .filter_map(|r| r.urdf.as_ref().map(Into::into))
            .collect();
        for obstacle in &self.obstacles {
            if let super::ObstacleShape::Mesh { file, .. }
            | super::ObstacleShape::PointCloud { file, .. } = &obstacle.shape
            {
                files.push(file.into());
            }
        }
        files
    }

    /// Makes relative paths inside the setup (the robot's URDF, obstacle meshes and point
    /// clouds) absolute against `dir`,
    /// so that the setup can be copied into another file without breaking them.
    pub fn resolve_paths(&mut self, dir: &Path) {
        if let Some(robot) = &mut self.robot {
            if let Some(urdf) = &robot.urdf {
                let p = Path::new(urdf);
                if p.is_relative() {
                    robot.urdf = Some(dir.join(p).display().to_string());
                }
            }
        }
        for obstacle in &mut self.obstacles {
            if let super::ObstacleShape::Mesh { file, .. }
            | super::ObstacleShape::PointCloud { file, .. } = &mut obstacle.shape
            {
                if Path::new(file.as_str()).is_relative() {
                    *file = dir.join(file.as_str()).display().to_string();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binning_moves_principal_point_as_formats_md_says() {
        let d = Detector::paper();
        assert_eq!((d.cols, d.rows), (720, 720));
        assert!((d.pixel_mm[0] - 0.6).abs() < 1e-12);
        assert!((d.principal_px[0] - 359.5).abs() < 1e-12);
    }

    #[test]
    fn missing_field_names_it() {
        let err = Setup::from_json_str(r#"{"detector": {"cols": 4, "rows": 4, "pixel_mm": [1, 1], "principal_px": [1.5, 1.5]}}"#, Path::new("lab.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("lab.json") && err.contains("sdd_mm"), "{err}");
    }

    #[test]
    fn centre_projects_to_principal_point() {
        let s = Setup::paper();
        let c = s.project_source_point(&Point3::new(0.0, 0.0, 400.0));
        assert!((c.x - 359.5).abs() < 1e-12 && (c.y - 359.5).abs() < 1e-12);
        let off = s.project_source_point(&Point3::new(1.0, -2.0, 400.0));
        assert!((off.x - (359.5 + 2160.0 / 0.6 / 400.0)).abs() < 1e-9);
        assert!((off.y - (359.5 - 2.0 * 2160.0 / 0.6 / 400.0)).abs() < 1e-9);
    }
}

//! Obstacles of the lab as `setup.json` lists them (robct's extension of docs/formats.md
//! "setup.json"; the schema is in `docs/setup.md`).
//!
//! Every obstacle has a `name` (used in clearance and collision reports), a `kind`, an
//! optional `pose` placing the obstacle's local frame in the source frame (docs/formats.md pose,
//! mm; identity when absent), and optional `allowed_links`: robot links that may touch it
//! (the robot's base links on the table it stands on).

use super::PoseJson;
use serde::{Deserialize, Serialize};

/// One obstacle: a named shape placed in the source frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Name used in reports ("table", "detector", ...).
    pub name: String,
    /// Local frame → source frame (mm). Identity when absent.
    #[serde(default = "identity_pose")]
    pub pose: PoseJson,
    /// Robot link names allowed to touch this obstacle (allowed-collision list).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub allowed_links: Vec<String>,
    /// The shape, tagged by `kind`.
    #[serde(flatten)]
    pub shape: ObstacleShape,
}

/// The shape of an obstacle in its local frame (mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ObstacleShape {
    /// A box centred on the local origin with full edge lengths `size_mm` along x, y, z.
    Box { size_mm: [f64; 3] },
    /// A cylinder along local z, centred on the origin.
    Cylinder { radius_mm: f64, height_mm: f64 },
    /// A sphere centred on the origin.
    Sphere { radius_mm: f64 },
    /// A triangle mesh from an STL file (ascii or binary); `file` is relative to the file
    /// that names it. Vertex coordinates are multiplied by `scale_to_mm` (1 for an STL in mm,
    /// 1000 for one in metres).
    Mesh {
        file: String,
        #[serde(default = "unit_scale")]
        scale_to_mm: f64,
    },
    /// A point cloud (PLY ascii or binary little-endian, or plain `x y z` text, chosen by
    /// the extension `.ply`; anything else is read as text), e.g. from a depth camera whose
    /// extrinsics are the obstacle's `pose`. Coordinates are multiplied by `scale_to_mm`
    /// (1000 for a RealSense cloud in metres). Each point counts as a sphere of
    /// `point_radius_mm`.
    PointCloud {
        file: String,
        #[serde(default = "unit_scale")]
        scale_to_mm: f64,
        #[serde(default)]
        point_radius_mm: f64,
    },
}

fn identity_pose() -> PoseJson {
    PoseJson {
        rz_ry_rx_deg: [0.0; 3],
        t_mm: [0.0; 3],
    }
}

fn unit_scale() -> f64 {
    1.0
}

impl Obstacle {
    /// A box obstacle with its centre at `center_mm` (axis-aligned in the source frame).
    pub fn cuboid(name: &str, center_mm: [f64; 3], size_mm: [f64; 3]) -> Obstacle {
        Obstacle {
            name: name.to_string(),
            pose: PoseJson {
                rz_ry_rx_deg: [0.0; 3],
                t_mm: center_mm,
            },
            allowed_links: Vec::new(),
            shape: ObstacleShape::Box { size_mm },
        }
    }

    /// The file this obstacle reads (meshes and point clouds), if any.
    pub fn file(&self) -> Option<&str> {
        match &self.shape {
            ObstacleShape::Mesh { file, .. } | ObstacleShape::PointCloud { file, .. } => Some(file),
            _ => None,
        }
    }

    /// Checks the numbers; `what` names the file and `index` the entry for the message.
    pub fn validate(&self, what: &str, index: usize) -> crate::Result<()> {
        let field = |f: &str| format!("{what}: obstacles[{index}] ({}).{f}", self.name);
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !self.pose.is_finite() {
            return Err(crate::Error::invalid(format!(
                "{} must be finite",
                field("pose")
            )));
        }
        let bad = match &self.shape {
            ObstacleShape::Box { size_mm } => (!size_mm.iter().all(|&s| positive(s)))
                .then(|| format!("{} must be positive (got {size_mm:?})", field("size_mm"))),
            ObstacleShape::Cylinder {
                radius_mm,
                height_mm,
            } => (!(positive(*radius_mm) && positive(*height_mm))).then(|| {
                format!(
                    "{} and height_mm must be positive (got {radius_mm}, {height_mm})",
                    field("radius_mm")
                )
            }),
            ObstacleShape::Sphere { radius_mm } => (!positive(*radius_mm))
                .then(|| format!("{} must be positive (got {radius_mm})", field("radius_mm"))),
            ObstacleShape::Mesh { scale_to_mm, .. } => (!positive(*scale_to_mm)).then(|| {
                format!(
                    "{} must be positive (got {scale_to_mm})",
                    field("scale_to_mm")
                )
            }),
            ObstacleShape::PointCloud {
                scale_to_mm,
                point_radius_mm,
                ..
            } => (!(positive(*scale_to_mm)
                && *point_radius_mm >= 0.0
                && point_radius_mm.is_finite()))
            .then(|| {
                format!(
                    "{} must be positive and point_radius_mm ≥ 0 (got {scale_to_mm}, {point_radius_mm})",
                    field("scale_to_mm")
                )
            }),
        };
        match bad {
            Some(message) => Err(crate::Error::invalid(message)),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Setup;
    use std::path::Path;

    fn with_obstacle(obstacle: &str) -> String {
        format!(
            r#"{{"sdd_mm": 2160, "detector": {{"cols": 4, "rows": 4, "pixel_mm": [1, 1],
                "principal_px": [1.5, 1.5]}}, "obstacles": [{obstacle}]}}"#
        )
    }

    #[test]
    fn obstacles_parse_with_defaults_and_resolve_files() {
        let text = with_obstacle(
            r#"{"name": "cam", "kind": "point_cloud", "file": "cam.ply", "scale_to_mm": 1000}"#,
        );
        let setup = Setup::from_json_str(&text, Path::new("/lab/setup.json")).unwrap();
        let o = &setup.obstacles[0];
        assert_eq!(o.pose.t_mm, [0.0; 3]);
        assert_eq!(o.file(), Some("/lab/cam.ply"));
        assert!(o.allowed_links.is_empty());
    }

    #[test]
    fn bad_obstacles_name_file_entry_and_field() {
        let cases = [
            (r#"{"name": "b", "kind": "pyramid"}"#, "pyramid"),
            (r#"{"name": "b", "kind": "box"}"#, "size_mm"),
            (
                r#"{"name": "b", "kind": "box", "size_mm": [1, -1, 1]}"#,
                "obstacles[0] (b).size_mm",
            ),
            (
                r#"{"name": "b", "kind": "sphere", "radius_mm": 0}"#,
                "radius_mm",
            ),
            (r#"{"kind": "sphere", "radius_mm": 3}"#, "name"),
        ];
        for (obstacle, field) in cases {
            let err = Setup::from_json_str(&with_obstacle(obstacle), Path::new("lab.json"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("lab.json") && err.contains(field),
                "{obstacle}: {err}"
            );
        }
    }
}

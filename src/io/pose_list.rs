//! Pose lists (`robct scan --poses poses.json`): nominal holder → source poses, one per
//! frame, each with an optional joint reading copied into scan.json:
//! `{"poses": [{"rz_ry_rx_deg": [a, b, c], "t_mm": [x, y, z], "joints_rad": [...]}, ...]}`.

use crate::error::{Error, Result};
use crate::geometry::{Pose, PoseJson};
use serde::Deserialize;
use std::path::Path;

/// One frame of a pose list.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseListEntry {
    /// The nominal holder → source pose.
    pub pose: Pose,
    /// The robot's joint reading (7 angles, rad), when the list gives one.
    pub joints_rad: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct EntryJson {
    rz_ry_rx_deg: [f64; 3],
    t_mm: [f64; 3],
    #[serde(default)]
    joints_rad: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct PoseListJson {
    poses: Vec<EntryJson>,
}

/// Reads a pose list; errors name the file and the entry (`poses[i]`).
pub fn load_pose_list(path: &Path) -> Result<Vec<PoseListEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_pose_list(&text, path)
}

/// Parses the text of a pose list read from `path` ([`load_pose_list`]).
pub fn parse_pose_list(text: &str, path: &Path) -> Result<Vec<PoseListEntry>> {
    let list: PoseListJson = serde_json::from_str(text)
        .map_err(|e| Error::file(path, format!("not a pose list ({{\"poses\": [...]}}): {e}")))?;
    if list.poses.is_empty() {
        return Err(Error::file(path, "field \"poses\" is empty"));
    }
    list.poses
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let json = PoseJson {
                rz_ry_rx_deg: e.rz_ry_rx_deg,
                t_mm: e.t_mm,
            };
            if !json.is_finite() {
                return Err(Error::file(path, format!("poses[{i}] is not finite")));
            }
            if let Some(q) = &e.joints_rad {
                if q.len() != 7 || !q.iter().all(|x| x.is_finite()) {
                    return Err(Error::file(
                        path,
                        format!("poses[{i}].joints_rad must be 7 finite angles"),
                    ));
                }
            }
            Ok(PoseListEntry {
                pose: Pose::from_json(&json),
                joints_rad: e.joints_rad,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_list_parses_and_its_errors_name_the_file_and_entry() {
        let text = r#"{"poses": [{"rz_ry_rx_deg": [90, 0, 0], "t_mm": [0, 0, 400]},
            {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [1, 2, 400], "joints_rad": [0, 0, 0, -1.5, 0, 1.5, 0.7]}]}"#;
        let list = parse_pose_list(text, Path::new("p.json")).unwrap();
        assert_eq!(list.len(), 2);
        assert!((list[0].pose.translation_mm().z - 400.0).abs() < 1e-12);
        assert_eq!(list[1].joints_rad.as_ref().map(Vec::len), Some(7));
        let cases = [
            (r#"{"poses": []}"#, "field \"poses\" is empty"),
            (r#"{"pose": []}"#, "not a pose list"),
            (
                r#"{"poses": [{"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 0, 1], "joints_rad": [0, 1]}]}"#,
                "poses[0].joints_rad must be 7",
            ),
        ];
        for (text, needle) in cases {
            let e = parse_pose_list(text, Path::new("p.json"))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("p.json: ") && e.contains(needle), "{e}");
        }
    }
}

//! serde types for the files docs/formats.md fixes: `scan.json`, `calibration.json`,
//! `truth.json`. Unknown fields are ignored; missing required fields are errors naming the
//! field and the file; relative paths resolve against the folder of the file naming them.

use crate::error::{Error, Result};
use crate::geometry::{Pose, PoseJson, Setup};
use crate::holder::Holder;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What the frames of a scan hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValuesKind {
    /// Detector counts; line integrals are `-ln((I - dark) / (flat - dark))`.
    Counts,
    /// Transmission I / I0; line integrals are `-ln(T)`.
    Transmission,
    /// Line integrals already.
    LineIntegral,
}

impl ValuesKind {
    /// Parses the `values` field; `path` names the file in the message.
    pub fn parse(text: &str, path: &Path) -> Result<ValuesKind> {
        match text {
            "counts" => Ok(ValuesKind::Counts),
            "transmission" => Ok(ValuesKind::Transmission),
            "line_integral" => Ok(ValuesKind::LineIntegral),
            other => Err(Error::file(
                path,
                format!(
                    "field \"values\" is \"{other}\"; expected \"counts\", \"transmission\" or \"line_integral\""
                ),
            )),
        }
    }

    /// The file spelling.
    pub fn as_str(&self) -> &'static str {
        match self {
            ValuesKind::Counts => "counts",
            ValuesKind::Transmission => "transmission",
            ValuesKind::LineIntegral => "line_integral",
        }
    }
}

/// The holder of a scan: a path (relative to the file naming it) or the object inline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum HolderRef {
    /// Path to a `holder.json`.
    Path(String),
    /// The holder description inline.
    Inline(Box<Holder>),
}

impl HolderRef {
    /// Loads the holder; a relative path resolves against `dir`.
    pub fn load(&self, dir: &Path) -> Result<Holder> {
        match self {
            HolderRef::Path(p) => Holder::load(&dir.join(p)),
            HolderRef::Inline(h) => Ok((**h).clone()),
        }
    }

    /// The same reference made valid for a file in any folder: a path relative to
    /// `old_dir` (the folder of the file it was read from) becomes absolute.
    pub fn relocated(&self, old_dir: &Path) -> HolderRef {
        match self {
            HolderRef::Path(p) if Path::new(p).is_relative() => {
                HolderRef::Path(absolute(&old_dir.join(p)).display().to_string())
            }
            other => other.clone(),
        }
    }
}

/// One frame of `scan.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanFrame {
    /// Frame file, relative to scan.json's folder.
    pub file: String,
    /// Nominal holder pose; wins over `joints_rad` when both are given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseJson>,
    /// The robot's joint reading (rad) the frame was taken at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints_rad: Option<Vec<f64>>,
    /// Multi-grasp scans: the grasp (plan.json `grasps[].name`) the frame was taken in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<String>,
    /// Multi-grasp scans: the pass the frame belongs to (1 = the first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pass: Option<usize>,
}

/// `scan.json`: the manifest of a scan directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanManifest {
    /// The lab as the frames were written (after binning).
    pub setup: Setup,
    /// The calibration holder.
    pub holder: HolderRef,
    /// "counts" | "transmission" | "line_integral".
    pub values: String,
    /// Open-beam frame (counts only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flat: Option<String>,
    /// Dark frame (counts only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dark: Option<String>,
    /// The frames, in acquisition order.
    pub frames: Vec<ScanFrame>,
}

/// A `scan.json` read from disk, with the folder its relative paths resolve against.
#[derive(Debug, Clone)]
pub struct LoadedScan {
    /// Path of scan.json.
    pub path: PathBuf,
    /// Its folder.
    pub dir: PathBuf,
    /// The parsed manifest.
    pub manifest: ScanManifest,
    /// The parsed `values` field.
    pub values: ValuesKind,
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

impl LoadedScan {
    /// Reads `scan.json` (or the `scan.json` inside a directory) and checks it.
    pub fn load(path: &Path) -> Result<LoadedScan> {
        let path = if path.is_dir() {
            path.join("scan.json")
        } else {
            path.to_path_buf()
        };
        if !path.exists() {
            return Err(Error::file(
                &path,
                "no scan manifest here (a scan directory needs scan.json)",
            ));
        }
        let manifest: ScanManifest = super::read_json(&path, "scan manifest")?;
        let dir = folder_of(&path);
        LoadedScan::from_manifest(manifest, path, dir)
    }

    /// Checks a manifest that names `path` and resolves against `dir`.
    pub fn from_manifest(
        mut manifest: ScanManifest,
        path: PathBuf,
        dir: PathBuf,
    ) -> Result<LoadedScan> {
        let values = ValuesKind::parse(&manifest.values, &path)?;
        manifest.setup.validate(&path.display().to_string())?;
        manifest.setup.resolve_paths(&dir);
        if manifest.frames.is_empty() {
            return Err(Error::file(
                &path,
                "field \"frames\" is empty: a scan needs frames",
            ));
        }
        for (i, f) in manifest.frames.iter().enumerate() {
            let name = || format!("frames[{i}] ({})", f.file);
            match (&f.pose, &f.joints_rad) {
                (None, None) => {
                    return Err(Error::file(
                        &path,
                        format!("{} has neither \"pose\" nor \"joints_rad\"", name()),
                    ))
                }
                (Some(p), _) if !p.is_finite() => {
                    return Err(Error::file(
                        &path,
                        format!("{}: pose is not finite", name()),
                    ))
                }
                (_, Some(q)) if !q.iter().all(|x| x.is_finite()) => {
                    return Err(Error::file(
                        &path,
                        format!("{}: joints_rad is not finite", name()),
                    ))
                }
                (Some(p), _) => {
                    if let Some(problem) = manifest.setup.pose_problem(p) {
                        return Err(Error::file(&path, format!("{}: {problem}", name())));
                    }
                }
                _ => {}
            }
        }
        Ok(LoadedScan {
            path,
            dir,
            manifest,
            values,
        })
    }

    /// The path of frame `index`'s file.
    pub fn frame_path(&self, index: usize) -> PathBuf {
        self.dir.join(&self.manifest.frames[index].file)
    }

    /// Every file this scan reads: scan.json, its holder file, frames, flat, dark and the
    /// setup's files — what no command may overwrite.
    pub fn input_files(&self) -> Vec<PathBuf> {
        let mut files = vec![self.path.clone()];
        if let HolderRef::Path(p) = &self.manifest.holder {
            files.push(self.dir.join(p));
        }
        let m = &self.manifest;
        let named = m
            .frames
            .iter()
            .map(|f| &f.file)
            .chain(&m.flat)
            .chain(&m.dark);
        files.extend(named.map(|f| self.dir.join(f)));
        files.extend(m.setup.referenced_files());
        files
    }

    /// The holder of this scan.
    pub fn holder(&self) -> Result<Holder> {
        self.manifest.holder.load(&self.dir)
    }

    /// Nominal poses of the frames that carry one (`None` for joint-only frames, which
    /// the caller resolves with the robot's forward kinematics).
    pub fn given_poses(&self) -> Vec<Option<Pose>> {
        self.manifest
            .frames
            .iter()
            .map(|f| f.pose.as_ref().map(Pose::from_json))
            .collect()
    }
}

/// One frame of `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibFrame {
    /// Same string as in scan.json; resolved against scan.json's folder.
    pub file: String,
    /// "ok" or "failed: <reason>".
    pub status: String,
    /// Calibrated pose (the nominal one for failed frames).
    pub pose: PoseJson,
    /// Nominal pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal: Option<PoseJson>,
    /// Circles found in the frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub circles_detected: Option<usize>,
    /// Spheres matched to detections and used in the fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spheres_matched: Option<usize>,
    /// RMS reprojection error of the matched spheres (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_reprojection_px: Option<f64>,
    /// robct's extension fields (and any other tool's), kept as they are.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl CalibFrame {
    /// Whether the frame's status is "ok".
    pub fn is_ok(&self) -> bool {
        self.status == "ok"
    }
}

/// `calibration.json`: what `calibrate` writes and `reconstruct` reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationManifest {
    /// The setup (overrides the scan's where calibration refined it).
    pub setup: Setup,
    /// The holder.
    pub holder: HolderRef,
    /// Path of the scan.json the frames come from (relative to this file's folder).
    pub scan: String,
    /// Per-frame results, one per scan frame.
    pub frames: Vec<CalibFrame>,
    /// robct's extension fields (e.g. `detector_refinement`) and any other tool's, kept.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// A `calibration.json` read from disk.
#[derive(Debug, Clone)]
pub struct LoadedCalibration {
    /// Path of calibration.json.
    pub path: PathBuf,
    /// Its folder.
    pub dir: PathBuf,
    /// The parsed manifest.
    pub manifest: CalibrationManifest,
}

impl LoadedCalibration {
    /// Reads and checks a `calibration.json`.
    pub fn load(path: &Path) -> Result<LoadedCalibration> {
        let mut manifest: CalibrationManifest = super::read_json(path, "calibration file")?;
        let dir = folder_of(path);
        manifest.setup.validate(&path.display().to_string())?;
        manifest.setup.resolve_paths(&dir);
        if manifest.frames.is_empty() {
            return Err(Error::file(
                path,
                "field \"frames\" is empty: nothing to reconstruct",
            ));
        }
        for (i, f) in manifest.frames.iter().enumerate() {
            if !f.pose.is_finite() {
                return Err(Error::file(
                    path,
                    format!("frames[{i}] ({}): pose is not finite", f.file),
                ));
            }
            // Failed frames keep their nominal pose and are never used; an "ok" frame's
            // pose must be one the holder can have been imaged at, as scan requires.
            if let (true, Some(problem)) = (f.is_ok(), manifest.setup.pose_problem(&f.pose)) {
                return Err(Error::file(
                    path,
                    format!("frames[{i}] ({}) has status \"ok\" but {problem}", f.file),
                ));
            }
        }
        Ok(LoadedCalibration {
            path: path.to_path_buf(),
            dir,
            manifest,
        })
    }

    /// The scan.json this calibration names.
    pub fn scan_path(&self) -> PathBuf {
        self.dir.join(&self.manifest.scan)
    }
}

/// `truth.json`: the true holder pose of each frame, keyed by file name.
pub type Truth = BTreeMap<String, PoseJson>;

/// Reads a `truth.json`: every key whose value is a pose (has `rz_ry_rx_deg`) is a frame;
/// other keys (a simulated robot's kinematic error, other tools' records) are skipped.
/// The calibrated and the true pose of every frame calibrated `ok` that `truth` knows, in
/// frame order (what the pose-error scores compare).
pub fn ok_poses_with_truth(
    frames: &[CalibFrame],
    truth: &Truth,
) -> (Vec<crate::geometry::Pose>, Vec<crate::geometry::Pose>) {
    use crate::geometry::Pose;
    frames
        .iter()
        .filter(|f| f.is_ok())
        .filter_map(|f| {
            Some((
                Pose::from_json(&f.pose),
                Pose::from_json(truth.get(&f.file)?),
            ))
        })
        .unzip()
}

pub fn load_truth(path: &Path) -> Result<Truth> {
    let all: serde_json::Map<String, serde_json::Value> = super::read_json(path, "truth file")?;
    let mut truth = Truth::new();
    for (key, value) in all {
        if value.get("rz_ry_rx_deg").is_none() {
            continue;
        }
        let pose: PoseJson = serde_json::from_value(value)
            .map_err(|e| Error::file(path, format!("\"{key}\" is not a valid pose: {e}")))?;
        truth.insert(key, pose);
    }
    Ok(truth)
}

/// The key of truth.json under which a simulated scan records the holder as built (the
/// sphere centres it rendered). Frames are TIFF files (`….tif`), so no frame's file name
/// can equal it; readers of the per-frame poses skip it.
pub const TRUTH_HOLDER_KEY: &str = "holder_as_built";

/// The holder as built that a simulated scan rendered (truth.json's [`TRUTH_HOLDER_KEY`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthHolder {
    /// The sphere centres rendered (holder frame, mm).
    pub spheres_mm: Vec<[f64; 3]>,
    /// σ per axis of their error from the CAD model (mm).
    pub holder_error_mm: f64,
}

/// The holder as built recorded in a `truth.json`, if the scan simulated one.
pub fn load_truth_holder(path: &Path) -> Result<Option<TruthHolder>> {
    let mut all: BTreeMap<String, serde_json::Value> = super::read_json(path, "truth file")?;
    all.remove(TRUTH_HOLDER_KEY)
        .map(|v| {
            serde_json::from_value(v).map_err(|e| {
                Error::file(path, format!("\"{TRUTH_HOLDER_KEY}\" is not a holder: {e}"))
            })
        })
        .transpose()
}

/// A path to `target` written relative to folder `from_dir` when both are relative or share
/// a prefix; absolute otherwise.
pub fn relative_path(target: &Path, from_dir: &Path) -> String {
    let (t, f) = (absolute(target), absolute(from_dir));
    let tc: Vec<_> = t.components().collect();
    let fc: Vec<_> = f.components().collect();
    let common = tc.iter().zip(&fc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return t.display().to_string();
    }
    let mut rel = PathBuf::new();
    for _ in common..fc.len() {
        rel.push("..");
    }
    for c in &tc[common..] {
        rel.push(c);
    }
    rel.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const SETUP: &str = r#"{"sdd_mm": 2160, "detector": {"cols": 8, "rows": 6,
        "pixel_mm": [0.6, 0.6], "principal_px": [3.5, 2.5]}}"#;

    #[test]
    fn scan_manifest_parses_formats_md_example() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::copy("assets/holder.json", dir.path().join("holder.json")).unwrap();
        let text = format!(
            r#"{{"setup": {SETUP}, "holder": "holder.json", "values": "counts",
            "flat": "flat.tif", "dark": "dark.tif", "extra_field": 1,
            "frames": [{{"file": "frame_0000.tif",
              "pose": {{"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]}},
              "joints_rad": [0, 0, 0, -1.5, 0, 1.5, 0]}},
              {{"file": "frame_0001.tif", "joints_rad": [0, 0, 0, -1.5, 0, 1.5, 0.1]}}]}}"#
        );
        let p = write(dir.path(), "scan.json", &text);
        let scan = LoadedScan::load(dir.path()).unwrap();
        assert_eq!(scan.path, p);
        assert_eq!(scan.values, ValuesKind::Counts);
        assert_eq!(scan.holder().unwrap().spheres_mm.len(), 50);
        let poses = scan.given_poses();
        assert!(poses[0].is_some() && poses[1].is_none());
        assert_eq!(scan.frame_path(1), dir.path().join("frame_0001.tif"));
    }

    #[test]
    fn bad_scan_manifests_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let err = LoadedScan::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("scan.json"), "{err}");
        let cases = [
            (
                r#""values": "photons", "frames": [{"file": "a.tif", "pose": {"rz_ry_rx_deg": [0,0,0], "t_mm": [0,0,400]}}]"#,
                "values",
            ),
            (r#""values": "counts", "frames": []"#, "frames"),
            (
                r#""values": "counts", "frames": [{"file": "a.tif"}]"#,
                "joints_rad",
            ),
            (r#""values": "counts""#, "frames"),
        ];
        for (body, needle) in cases {
            let text = format!(r#"{{"setup": {SETUP}, "holder": "h.json", {body}}}"#);
            let p = write(dir.path(), "scan.json", &text);
            let err = LoadedScan::load(&p).unwrap_err().to_string();
            assert!(
                err.contains("scan.json") && err.contains(needle),
                "{needle}: {err}"
            );
        }
    }

    #[test]
    fn calibration_round_trip_keeps_extension_fields() {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            r#"{{"setup": {SETUP}, "holder": "h.json", "scan": "scan/scan.json",
            "frames": [{{"file": "frame_0000.tif", "status": "ok",
              "pose": {{"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]}},
              "pose_std": {{"t_mm": [0.001, 0.001, 0.01]}}}}]}}"#
        );
        let p = write(dir.path(), "calibration.json", &text);
        let cal = LoadedCalibration::load(&p).unwrap();
        assert_eq!(cal.scan_path(), dir.path().join("scan/scan.json"));
        assert!(cal.manifest.frames[0].is_ok());
        assert!(cal.manifest.frames[0].extra.contains_key("pose_std"));
        let again = serde_json::to_string(&cal.manifest).unwrap();
        assert!(again.contains("pose_std"));
    }

    #[test]
    fn relative_paths_between_folders() {
        assert_eq!(
            relative_path(Path::new("/a/b/scan.json"), Path::new("/a/c")),
            "../b/scan.json"
        );
        assert_eq!(
            relative_path(Path::new("/a/scan.json"), Path::new("/a")),
            "scan.json"
        );
    }
}

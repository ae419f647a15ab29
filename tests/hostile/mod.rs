//! Hand-made inputs for the hostile-input tests: a tiny simulated scan, a calibration
//! listing its nominal poses as "ok", a TIFF bomb, and exit-code helpers.

#![allow(dead_code)]

use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `robct` binary with `--quiet`.
pub fn robct() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_robct"));
    c.arg("--quiet");
    c
}

/// Exit status of a finished command (a signal counts as -1).
pub fn code(out: &Output) -> i32 {
    out.status.code().unwrap_or(-1)
}

/// stderr as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Asserts the exit status, showing stderr when it differs.
pub fn assert_code(out: &Output, expected: i32) {
    assert_eq!(code(out), expected, "stderr: {}", stderr(out));
}

/// A 160 × 160 lab (frames binned 2 × 2 to 80 × 80).
pub const SETUP: &str = r#"{"sdd_mm": 2160, "detector": {"cols": 160, "rows": 160,
    "pixel_mm": [0.6, 0.6], "principal_px": [79.5, 79.5]}}"#;

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A pose list of `n` frames around the vertical axis at 400 mm.
pub fn poses(dir: &Path, n: usize) -> PathBuf {
    let list: Vec<Value> = (0..n)
        .map(|i| json!({"rz_ry_rx_deg": [0, i as f64 * 360.0 / n as f64, 90], "t_mm": [0, 0, 400]}))
        .collect();
    write(
        dir,
        &format!("poses{n}.json"),
        &json!({ "poses": list }).to_string(),
    )
}

/// `robct scan` of `n` frames (no sample, one thread) into `out`, with extra flags.
pub fn scan_command(dir: &Path, out: &Path, n: usize, extra: &[&str]) -> Command {
    let setup = write(dir, "setup.json", SETUP);
    let mut c = robct();
    c.arg("scan")
        .arg("--poses")
        .arg(poses(dir, n))
        .arg("--setup")
        .arg(setup)
        .arg("--out")
        .arg(out)
        .args([
            "--bin",
            "2",
            "--phantom",
            "none",
            "--threads",
            "1",
            "--supersample",
            "1",
        ])
        .args(extra);
    c
}

/// A simulated scan of `n` frames in `dir/scan`.
pub fn tiny_scan(dir: &Path, n: usize) -> PathBuf {
    let out = dir.join("scan");
    let run = scan_command(dir, &out, n, &[]).output().unwrap();
    assert_code(&run, 0);
    out
}

/// calibration.json beside the scan, every frame "ok" at its nominal pose; `edit` may
/// change the frames first.
pub fn calibration(dir: &Path, scan: &Path, edit: impl FnOnce(&mut Vec<Value>)) -> PathBuf {
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(scan.join("scan.json")).unwrap()).unwrap();
    let mut frames: Vec<Value> = manifest["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| json!({"file": f["file"], "status": "ok", "pose": f["pose"]}))
        .collect();
    edit(&mut frames);
    let cal = json!({"setup": manifest["setup"], "holder": manifest["holder"],
                     "scan": "scan/scan.json", "frames": frames});
    write(dir, "calibration.json", &cal.to_string())
}

/// `robct reconstruct` of a calibration into `out` with a 16³ volume of 1 mm unless the
/// extra flags say otherwise.
pub fn reconstruct(cal: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut c = robct();
    c.arg("reconstruct")
        .arg("--calibration")
        .arg(cal)
        .arg("--out")
        .arg(out)
        .args(["--threads", "1", "--iterations", "3"]);
    if !extra.contains(&"--size") {
        c.args(["--size", "16"]);
    }
    if !extra.contains(&"--voxel-mm") {
        c.args(["--voxel-mm", "1"]);
    }
    c.args(extra).output().unwrap()
}

/// A 16-bit TIFF whose header declares `cols × rows` pixels in one strip of 32 bytes —
/// 166 bytes that would ask for cols·rows·2 bytes if decoded blindly.
pub fn tiff_bomb(cols: u32, rows: u32) -> Vec<u8> {
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    let entries: [(u16, u16, u32); 8] = [
        (256, 4, cols),
        (257, 4, rows),
        (258, 3, 16),
        (259, 3, 1),
        (262, 3, 1),
        (273, 4, 8 + 2 + 8 * 12 + 4),
        (278, 4, rows),
        (279, 4, 32),
    ];
    b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, value) in entries {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&1u32.to_le_bytes());
        if kind == 3 {
            b.extend_from_slice(&(value as u16).to_le_bytes());
            b.extend_from_slice(&[0, 0]);
        } else {
            b.extend_from_slice(&value.to_le_bytes());
        }
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&[7u8; 32]);
    b
}

/// The status strings of a calibration.json.
pub fn statuses(cal: &Path) -> Vec<String> {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(cal).unwrap()).unwrap();
    v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["status"].as_str().unwrap().to_string())
        .collect()
}

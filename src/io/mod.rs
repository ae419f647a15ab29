//! Files: manifests (docs/formats.md), pose lists and joint readings, TIFF frames,
//! MetaImage volumes, PNG previews, STL meshes, point clouds (PLY, `x y z`), the RTK and
//! ASTRA geometry exports, and the atomic write that keeps partial outputs from ever
//! looking complete.

mod atomic;
pub mod export;
pub mod frames;
pub mod joints;
pub mod manifest;
pub mod mhd;
pub mod outputs;
pub mod png;
pub mod pointcloud;
pub mod pose_list;
pub mod staging;
pub mod stl;
pub mod tiff;

pub use atomic::{atomic_write, atomic_write_bytes, write_json};

use crate::error::{Error, Result};
use std::path::Path;

/// Reads the JSON file at `path` as a `T`; `what` names the file's kind in the error
/// (which also names the path and serde's field and line).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::file(path, format!("not a valid {what}: {e}")))
}

/// MemAvailable from /proc/meminfo in bytes; `None` where it cannot be read.
pub fn available_memory_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// This process's peak resident memory so far (VmHWM in /proc/self/status), bytes; `None`
/// where the system does not say.
pub fn peak_resident_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

//! MetaImage volumes: `vol.mhd` (text header) beside `vol.raw` (little-endian samples,
//! x fastest), as 3D Slicer, Fiji, ParaView and ITK read them.

use super::atomic_write;
use crate::error::{Error, Result};
use crate::geometry::{Volume, VolumeGrid, MAX_VOXEL_MM, MIN_VOXEL_MM};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The (header, raw) pair of paths for an output named either `x.raw` or `x.mhd`.
pub fn volume_paths(out: &Path) -> (PathBuf, PathBuf) {
    (out.with_extension("mhd"), out.with_extension("raw"))
}

/// Writes `vol.raw` (f32 LE) and `vol.mhd` for `out` (either name), each atomically, as
/// one unit: an old header is removed first and the new one written last, so that at no
/// moment a header pairs with a raw file it does not describe (interrupted, the folder
/// holds a raw file without header — never a volume that looks finished).
pub fn write_volume(out: &Path, volume: &Volume) -> Result<()> {
    let (mhd, raw) = volume_paths(out);
    match std::fs::remove_file(&mhd) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(Error::io(&mhd, e)),
        _ => {}
    }
    atomic_write(&raw, |w| {
        let mut bytes = Vec::with_capacity(volume.data.len() * 4);
        for v in &volume.data {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&bytes).map_err(|e| Error::io(&raw, e))
    })?;
    let g = &volume.grid;
    let raw_name = raw
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let header = format!(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
         CompressedData = False\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nOffset = {} {} {}\n\
         CenterOfRotation = 0 0 0\nAnatomicalOrientation = RAI\nElementSpacing = {} {} {}\n\
         DimSize = {} {} {}\nElementType = MET_FLOAT\nElementDataFile = {}\n",
        g.origin_mm[0],
        g.origin_mm[1],
        g.origin_mm[2],
        g.voxel_mm[0],
        g.voxel_mm[1],
        g.voxel_mm[2],
        g.size[0],
        g.size[1],
        g.size[2],
        raw_name
    );
    atomic_write(&mhd, |w| {
        w.write_all(header.as_bytes())
            .map_err(|e| Error::io(&mhd, e))
    })
}

fn numbers<T: std::str::FromStr>(path: &Path, key: &str, value: &str, n: usize) -> Result<Vec<T>> {
    let parsed: std::result::Result<Vec<T>, _> = value.split_whitespace().map(str::parse).collect();
    match parsed {
        Ok(v) if v.len() == n => Ok(v),
        _ => Err(Error::file(
            path,
            format!("{key} must be {n} numbers, found \"{value}\""),
        )),
    }
}

/// Reads a MetaImage volume (header `.mhd` or the `.raw` beside it). Element types
/// MET_FLOAT, MET_DOUBLE, MET_USHORT, MET_SHORT and MET_UCHAR are accepted and converted
/// to f32; only an identity TransformMatrix is supported.
pub fn read_volume(path: &Path) -> Result<Volume> {
    let (mhd, _) = volume_paths(path);
    let text = std::fs::read_to_string(&mhd).map_err(|e| Error::io(&mhd, e))?;
    let mut fields = HashMap::new();
    for line in text.lines() {
        if let Some((k, v)) = line.split_once('=') {
            fields.insert(k.trim().to_string(), v.trim().to_string());
        }
    }
    let get = |key: &str| {
        fields
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| Error::file(&mhd, format!("MetaImage header lacks {key}")))
    };
    if get("NDims")? != "3" {
        return Err(Error::file(&mhd, "NDims must be 3"));
    }
    let size: Vec<usize> = numbers(&mhd, "DimSize", get("DimSize")?, 3)?;
    let spacing: Vec<f64> = match fields.get("ElementSpacing").or(fields.get("ElementSize")) {
        Some(v) => numbers(&mhd, "ElementSpacing", v, 3)?,
        None => vec![1.0; 3],
    };
    let offset: Vec<f64> = match fields.get("Offset").or(fields.get("Position")) {
        Some(v) => numbers(&mhd, "Offset", v, 3)?,
        None => vec![0.0; 3],
    };
    if size.contains(&0) {
        return Err(Error::file(
            &mhd,
            format!("DimSize {size:?} has an empty axis"),
        ));
    }
    if !spacing
        .iter()
        .all(|s| (MIN_VOXEL_MM..=MAX_VOXEL_MM).contains(s))
    {
        return Err(Error::file(
            &mhd,
            format!("ElementSpacing {spacing:?} must be {MIN_VOXEL_MM} to {MAX_VOXEL_MM} mm along every axis"),
        ));
    }
    if !offset.iter().all(|o| o.is_finite()) {
        return Err(Error::file(
            &mhd,
            format!("Offset {offset:?} is not finite"),
        ));
    }
    if let Some(m) = fields.get("TransformMatrix") {
        let m: Vec<f64> = numbers(&mhd, "TransformMatrix", m, 9)?;
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        if m.iter().zip(identity).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(Error::file(
                &mhd,
                "only an identity TransformMatrix is supported (axes must be the holder axes)",
            ));
        }
    }
    if fields
        .get("CompressedData")
        .is_some_and(|v| v.eq_ignore_ascii_case("true"))
    {
        return Err(Error::file(&mhd, "CompressedData = True is not supported"));
    }
    let msb = fields
        .get("BinaryDataByteOrderMSB")
        .or(fields.get("ElementByteOrderMSB"))
        .is_some_and(|v| v.eq_ignore_ascii_case("true"));
    let element = get("ElementType")?;
    let width = match element {
        "MET_FLOAT" => 4,
        "MET_DOUBLE" => 8,
        "MET_USHORT" | "MET_SHORT" => 2,
        "MET_UCHAR" => 1,
        other => {
            return Err(Error::file(
                &mhd,
                format!("ElementType {other} is not supported (MET_FLOAT, MET_DOUBLE, MET_USHORT, MET_SHORT, MET_UCHAR)"),
            ))
        }
    };
    let data_file = get("ElementDataFile")?;
    let raw_path = mhd.parent().unwrap_or(Path::new(".")).join(data_file);
    // Compared with the file's length before reading it, in u128: a header cannot make
    // robct allocate more than the raw file holds.
    let count: u128 = size.iter().map(|&n| n as u128).product();
    let needed = count * width as u128;
    let length = std::fs::metadata(&raw_path)
        .map_err(|e| Error::io(&raw_path, e))?
        .len() as u128;
    if length != needed {
        return Err(Error::file(
            &raw_path,
            format!("holds {length} bytes; DimSize {size:?} of {element} needs {needed}"),
        ));
    }
    let bytes = std::fs::read(&raw_path).map_err(|e| Error::io(&raw_path, e))?;
    let data: Vec<f32> = bytes
        .chunks_exact(width)
        .map(|c| {
            let mut b = [0u8; 8];
            b[..width].copy_from_slice(c);
            if msb {
                b[..width].reverse();
            }
            match element {
                "MET_FLOAT" => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                "MET_DOUBLE" => f64::from_le_bytes(b) as f32,
                "MET_USHORT" => u16::from_le_bytes([b[0], b[1]]) as f32,
                "MET_SHORT" => i16::from_le_bytes([b[0], b[1]]) as f32,
                _ => b[0] as f32,
            }
        })
        .collect();
    let grid = VolumeGrid {
        size: [size[0], size[1], size[2]],
        voxel_mm: [spacing[0], spacing[1], spacing[2]],
        origin_mm: [offset[0], offset[1], offset[2]],
    };
    Ok(Volume { grid, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn volume_round_trip_keeps_grid_and_values() {
        let dir = tempfile::tempdir().unwrap();
        let grid = VolumeGrid::centred([5, 4, 3], 0.25, [1.0, -2.0, 0.5]).unwrap();
        assert!((grid.origin_mm[0] - 0.5).abs() < 1e-12);
        let mut vol = Volume::zeros(grid);
        vol.data
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = i as f32 * 0.01 - 0.2);
        let out = dir.path().join("vol.raw");
        write_volume(&out, &vol).unwrap();
        let header = std::fs::read_to_string(dir.path().join("vol.mhd")).unwrap();
        assert!(header.contains("DimSize = 5 4 3") && header.contains("ElementDataFile = vol.raw"));
        assert_eq!(read_volume(&out).unwrap(), vol);
        assert_eq!(std::fs::metadata(&out).unwrap().len(), 60 * 4);
    }

    #[test]
    fn short_raw_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.raw");
        let vol = Volume::zeros(VolumeGrid::centred([2, 2, 2], 1.0, [0.0; 3]).unwrap());
        write_volume(&out, &vol).unwrap();
        std::fs::write(&out, [0u8; 5]).unwrap();
        let err = read_volume(&out).unwrap_err().to_string();
        assert!(err.contains("v.raw") && err.contains("needs 32"), "{err}");
    }
}

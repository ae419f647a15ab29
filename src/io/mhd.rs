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

/// The header file of a volume named `x.mhd`, `x.raw` (the header beside it) or `x.mha`
/// (header and data in one file, as ITK writes by default).
fn header_path(path: &Path) -> PathBuf {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("mha") => path.to_path_buf(),
        _ => volume_paths(path).0,
    }
}

/// The `key = value` lines of a MetaImage header, and where the data start when they
/// follow the header in the same file (`ElementDataFile = LOCAL`, always the last field).
fn parse_header(path: &Path, bytes: &[u8]) -> Result<(HashMap<String, String>, usize)> {
    let mut fields = HashMap::new();
    let mut at = 0;
    while at < bytes.len() {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |p| at + p);
        let line = std::str::from_utf8(&bytes[at..end])
            .map_err(|_| Error::file(path, "MetaImage header is not text"))?;
        at = (end + 1).min(bytes.len());
        if let Some((k, v)) = line.split_once('=') {
            let key = k.trim().to_string();
            let last = key == "ElementDataFile";
            fields.insert(key, v.trim().to_string());
            if last {
                break;
            }
        }
    }
    Ok((fields, at))
}

/// Refuses a non-identity direction matrix under any of MetaIO's three names for it: robct
/// volumes live on the holder axes, and reading a flipped or turned volume as if it were
/// not would place the sample wrongly without a word.
fn check_orientation(path: &Path, fields: &HashMap<String, String>) -> Result<()> {
    let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for key in ["TransformMatrix", "Orientation", "Rotation"] {
        if let Some(m) = fields.get(key) {
            let m: Vec<f64> = numbers(path, key, m, 9)?;
            if m.iter().zip(identity).any(|(a, b)| (a - b).abs() > 1e-9) {
                return Err(Error::file(
                    path,
                    format!(
                        "{key} = {} is not the identity: robct reads volumes on the holder axes \
                         only; resample the volume to an identity orientation first",
                        fields[key]
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Reads a MetaImage volume: a header `.mhd` (or the `.raw` beside it) naming its data
/// file, or a single-file `.mha` / `ElementDataFile = LOCAL`. Element types MET_FLOAT,
/// MET_DOUBLE, MET_USHORT, MET_SHORT and MET_UCHAR are accepted and converted to f32; a
/// non-identity TransformMatrix / Orientation / Rotation is refused.
pub fn read_volume(path: &Path) -> Result<Volume> {
    let mhd = header_path(path);
    let header_bytes = std::fs::read(&mhd).map_err(|e| Error::io(&mhd, e))?;
    let (fields, data_start) = parse_header(&mhd, &header_bytes)?;
    let grid = grid_of(&mhd, &fields)?;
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
    let element = field(&mhd, &fields, "ElementType")?;
    let width = element_width(&mhd, element)?;
    let data_file = field(&mhd, &fields, "ElementDataFile")?;
    let local = data_file.eq_ignore_ascii_case("LOCAL");
    let raw_path = if local {
        mhd.clone()
    } else {
        mhd.parent().unwrap_or(Path::new(".")).join(data_file)
    };
    // Compared with the data's length before reading it, in u128: a header cannot make
    // robct allocate more than the file holds.
    let count: u128 = grid.size.iter().map(|&n| n as u128).product();
    let needed = count * width as u128;
    let length = if local {
        (header_bytes.len() - data_start) as u128
    } else {
        std::fs::metadata(&raw_path)
            .map_err(|e| Error::io(&raw_path, e))?
            .len() as u128
    };
    if length != needed {
        return Err(Error::file(
            &raw_path,
            format!(
                "holds {length} bytes; DimSize {:?} of {element} needs {needed}",
                grid.size
            ),
        ));
    }
    let data = if local {
        decode(&header_bytes[data_start..], element, width, msb)
    } else {
        let external = std::fs::read(&raw_path).map_err(|e| Error::io(&raw_path, e))?;
        decode(&external, element, width, msb)
    };
    Ok(Volume { grid, data })
}

/// The header field `key`, or an error naming the header.
fn field<'a>(mhd: &Path, fields: &'a HashMap<String, String>, key: &str) -> Result<&'a str> {
    fields
        .get(key)
        .map(String::as_str)
        .ok_or_else(|| Error::file(mhd, format!("MetaImage header lacks {key}")))
}

/// The voxel grid a header describes (DimSize, ElementSpacing, Offset), checked, with an
/// identity orientation.
fn grid_of(mhd: &Path, fields: &HashMap<String, String>) -> Result<VolumeGrid> {
    if field(mhd, fields, "NDims")? != "3" {
        return Err(Error::file(mhd, "NDims must be 3"));
    }
    let size: Vec<usize> = numbers(mhd, "DimSize", field(mhd, fields, "DimSize")?, 3)?;
    let spacing: Vec<f64> = match fields.get("ElementSpacing").or(fields.get("ElementSize")) {
        Some(v) => numbers(mhd, "ElementSpacing", v, 3)?,
        None => vec![1.0; 3],
    };
    let offset: Vec<f64> = match fields.get("Offset").or(fields.get("Position")) {
        Some(v) => numbers(mhd, "Offset", v, 3)?,
        None => vec![0.0; 3],
    };
    if size.contains(&0) {
        return Err(Error::file(
            mhd,
            format!("DimSize {size:?} has an empty axis"),
        ));
    }
    if !spacing
        .iter()
        .all(|s| (MIN_VOXEL_MM..=MAX_VOXEL_MM).contains(s))
    {
        return Err(Error::file(
            mhd,
            format!("ElementSpacing {spacing:?} must be {MIN_VOXEL_MM} to {MAX_VOXEL_MM} mm along every axis"),
        ));
    }
    if !offset.iter().all(|o| o.is_finite()) {
        return Err(Error::file(mhd, format!("Offset {offset:?} is not finite")));
    }
    check_orientation(mhd, fields)?;
    Ok(VolumeGrid {
        size: [size[0], size[1], size[2]],
        voxel_mm: [spacing[0], spacing[1], spacing[2]],
        origin_mm: [offset[0], offset[1], offset[2]],
    })
}

/// Bytes per element of the MetaImage element types robct reads.
fn element_width(mhd: &Path, element: &str) -> Result<usize> {
    match element {
        "MET_FLOAT" => Ok(4),
        "MET_DOUBLE" => Ok(8),
        "MET_USHORT" | "MET_SHORT" => Ok(2),
        "MET_UCHAR" => Ok(1),
        other => Err(Error::file(
            mhd,
            format!("ElementType {other} is not supported (MET_FLOAT, MET_DOUBLE, MET_USHORT, MET_SHORT, MET_UCHAR)"),
        )),
    }
}

/// The elements of `bytes` (`width` bytes of `element` each, big-endian when `msb`) as f32.
fn decode(bytes: &[u8], element: &str, width: usize, msb: bool) -> Vec<f32> {
    bytes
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
        .collect()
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
    fn a_failed_raw_write_leaves_no_old_header_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.raw");
        let old = Volume::zeros(VolumeGrid::centred([2, 2, 2], 1.0, [0.0; 3]).unwrap());
        write_volume(&out, &old).unwrap();
        // The raw name taken by a non-empty folder: the rename of the new raw fails.
        std::fs::remove_file(&out).unwrap();
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("x"), "x").unwrap();
        let new = Volume::zeros(VolumeGrid::centred([3, 3, 3], 1.0, [0.0; 3]).unwrap());
        assert!(write_volume(&out, &new).is_err());
        assert!(!dir.path().join("v.mhd").exists());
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

    fn sample_volume() -> Volume {
        let mut vol = Volume::zeros(VolumeGrid::centred([3, 2, 2], 0.5, [0.0; 3]).unwrap());
        vol.data
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = i as f32 - 4.5);
        vol
    }

    /// A single-file MetaImage as ITK writes it: the header, then the samples.
    fn write_mha(path: &Path, header_extra: &str, vol: &Volume) {
        let g = &vol.grid;
        let mut bytes = format!(
            "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
             {header_extra}Offset = {} {} {}\nElementSpacing = 0.5 0.5 0.5\nDimSize = 3 2 2\n\
             ElementType = MET_FLOAT\nElementDataFile = LOCAL\n",
            g.origin_mm[0], g.origin_mm[1], g.origin_mm[2]
        )
        .into_bytes();
        for v in &vol.data {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(path, bytes).unwrap();
    }

    #[test]
    fn single_file_mha_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let vol = sample_volume();
        let p = dir.path().join("ball.mha");
        write_mha(&p, "TransformMatrix = 1 0 0 0 1 0 0 0 1\n", &vol);
        assert_eq!(read_volume(&p).unwrap(), vol);
        let mut short = std::fs::read(&p).unwrap();
        short.truncate(short.len() - 3);
        std::fs::write(&p, short).unwrap();
        let err = read_volume(&p).unwrap_err().to_string();
        assert!(
            err.contains("ball.mha") && err.contains("needs 48"),
            "{err}"
        );
    }

    #[test]
    fn a_missing_volume_is_named_once() {
        let dir = tempfile::tempdir().unwrap();
        let err = read_volume(&dir.path().join("ball.mha")).unwrap_err();
        let chain = format!("{:#}", anyhow::Error::from(err));
        assert_eq!(chain.matches("No such file").count(), 1, "{chain}");
        assert!(chain.contains("ball.mha"), "{chain}");
    }

    #[test]
    fn a_non_identity_orientation_is_refused_under_any_key() {
        let dir = tempfile::tempdir().unwrap();
        let vol = sample_volume();
        let flipped = "1 0 0 0 -1 0 0 0 1";
        for key in ["TransformMatrix", "Orientation", "Rotation"] {
            let p = dir.path().join(format!("{key}.mha"));
            write_mha(&p, &format!("{key} = {flipped}\n"), &vol);
            let err = read_volume(&p).unwrap_err().to_string();
            assert!(err.contains(key) && err.contains("identity"), "{err}");
            // The same key in a .mhd header beside its .raw.
            let out = dir.path().join(format!("{key}.raw"));
            write_volume(&out, &vol).unwrap();
            let mhd = out.with_extension("mhd");
            let header = std::fs::read_to_string(&mhd).unwrap().replace(
                "TransformMatrix = 1 0 0 0 1 0 0 0 1\n",
                &format!("{key} = {flipped}\n"),
            );
            std::fs::write(&mhd, header).unwrap();
            let err = read_volume(&mhd).unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
        let p = dir.path().join("identity.mha");
        write_mha(&p, "Orientation = 1 0 0 0 1 0 0 0 1\n", &vol);
        assert_eq!(read_volume(&p).unwrap(), vol);
    }
}

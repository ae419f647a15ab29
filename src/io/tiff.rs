//! Single-channel TIFF frames: read 8/16/32-bit unsigned and 32/64-bit float, uncompressed,
//! LZW or deflate; write 16-bit unsigned or 32-bit float.

use super::{atomic_write, Image};
use crate::error::{Error, Result};
use std::io::{BufReader, Seek, Write};
use std::path::Path;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::encoder::{colortype, TiffEncoder};
use tiff::ColorType;

/// Reads a single-channel TIFF as f32 values (counts keep their integer values).
pub fn read_tiff(path: &Path) -> Result<Image> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let bad = |e: tiff::TiffError| Error::file(path, format!("not a readable TIFF: {e}"));
    let mut decoder = Decoder::new(BufReader::new(file))
        .map_err(bad)?
        .with_limits(Limits::unlimited());
    let (cols, rows) = decoder.dimensions().map_err(bad)?;
    match decoder.colortype().map_err(bad)? {
        ColorType::Gray(_) => {}
        other => {
            return Err(Error::file(
                path,
                format!("expected a single-channel (grayscale) TIFF, found {other:?}"),
            ))
        }
    }
    let data: Vec<f32> = match decoder.read_image().map_err(bad)? {
        DecodingResult::U8(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U16(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I16(v) => v.into_iter().map(f32::from).collect(),
        _ => {
            return Err(Error::file(
                path,
                "unsupported TIFF sample type (expected 16-bit unsigned or 32-bit float)",
            ))
        }
    };
    let (cols, rows) = (cols as usize, rows as usize);
    if data.len() != cols * rows {
        return Err(Error::file(
            path,
            format!(
                "TIFF holds {} samples for {cols} × {rows} pixels (one channel expected)",
                data.len()
            ),
        ));
    }
    Ok(Image { cols, rows, data })
}

fn encode<W: Write + Seek>(path: &Path, writer: W, image: &Image, as_u16: bool) -> Result<()> {
    let bad = |e: tiff::TiffError| Error::file(path, format!("cannot write TIFF: {e}"));
    let mut encoder = TiffEncoder::new(writer).map_err(bad)?;
    let (w, h) = (image.cols as u32, image.rows as u32);
    if as_u16 {
        let data: Vec<u16> = image
            .data
            .iter()
            .map(|&v| v.round().clamp(0.0, 65535.0) as u16)
            .collect();
        encoder
            .write_image::<colortype::Gray16>(w, h, &data)
            .map_err(bad)
    } else {
        encoder
            .write_image::<colortype::Gray32Float>(w, h, &image.data)
            .map_err(bad)
    }
}

/// Writes a 16-bit unsigned TIFF (values rounded and clamped to 0..=65535), atomically.
pub fn write_tiff_u16(path: &Path, image: &Image) -> Result<()> {
    atomic_write(path, |w| encode(path, w, image, true))
}

/// Writes a 32-bit float TIFF, atomically.
pub fn write_tiff_f32(path: &Path, image: &Image) -> Result<()> {
    atomic_write(path, |w| encode(path, w, image, false))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiff::encoder::Compression;

    fn ramp(cols: usize, rows: usize) -> Image {
        Image {
            cols,
            rows,
            data: (0..cols * rows).map(|i| (i * 37 % 6000) as f32).collect(),
        }
    }

    #[test]
    fn u16_and_f32_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let img = ramp(13, 7);
        let p = dir.path().join("a.tif");
        write_tiff_u16(&p, &img).unwrap();
        assert_eq!(read_tiff(&p).unwrap(), img);
        let mut f = img.clone();
        f.data.iter_mut().for_each(|v| *v = *v * 0.001 - 1.25);
        write_tiff_f32(&p, &f).unwrap();
        assert_eq!(read_tiff(&p).unwrap(), f);
    }

    #[test]
    fn compressed_frames_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let img = ramp(64, 33);
        let data: Vec<u16> = img.data.iter().map(|&v| v as u16).collect();
        for (name, compression) in [
            ("lzw.tif", Compression::Lzw),
            ("deflate.tif", Compression::Deflate(Default::default())),
        ] {
            let p = dir.path().join(name);
            let file = std::fs::File::create(&p).unwrap();
            let mut enc = TiffEncoder::new(std::io::BufWriter::new(file))
                .unwrap()
                .with_compression(compression);
            enc.write_image::<colortype::Gray16>(64, 33, &data).unwrap();
            drop(enc);
            assert_eq!(read_tiff(&p).unwrap(), img, "{name}");
        }
    }

    #[test]
    fn rgb_and_garbage_are_refused_with_the_file_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.tif");
        let file = std::fs::File::create(&p).unwrap();
        let mut enc = TiffEncoder::new(std::io::BufWriter::new(file)).unwrap();
        enc.write_image::<colortype::RGB8>(2, 2, &[0u8; 12])
            .unwrap();
        drop(enc);
        let err = read_tiff(&p).unwrap_err().to_string();
        assert!(
            err.contains("rgb.tif") && err.contains("single-channel"),
            "{err}"
        );
        let g = dir.path().join("garbage.tif");
        std::fs::write(&g, b"not a tiff").unwrap();
        assert!(read_tiff(&g)
            .unwrap_err()
            .to_string()
            .contains("garbage.tif"));
    }
}

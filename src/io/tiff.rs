//! Single-channel TIFF frames: read 8/16/32-bit unsigned and 32/64-bit float, uncompressed,
//! LZW or deflate; write 16-bit unsigned or 32-bit float.

use super::{atomic_write, Image};
use crate::error::{Error, Result};
use std::io::{BufReader, Seek, Write};
use std::path::Path;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::encoder::{colortype, TiffEncoder};
use tiff::ColorType;

/// The largest frame any TIFF may declare (2²⁸ pixels, e.g. 16384²): a header asking for
/// more is refused before any pixel buffer is allocated.
pub const MAX_TIFF_PIXELS: u64 = 1 << 28;

/// A TIFF frame as read: the pixels as f32 and the sample type they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct TiffFrame {
    /// The pixels (counts keep their integer values).
    pub image: Image,
    /// Bits per sample as stored (8, 16, 32 or 64).
    pub bits_per_sample: u8,
}

/// Reads a single-channel TIFF as f32 values (counts keep their integer values). The
/// declared size is checked against [`MAX_TIFF_PIXELS`] before decoding.
pub fn read_tiff(path: &Path) -> Result<Image> {
    Ok(read_tiff_frame(path, None)?.image)
}

/// Reads a single-channel TIFF that must be `cols × rows` (when given): the declared size
/// is compared with it before any pixel is decoded, so a header that declares a huge image
/// costs nothing.
pub fn read_tiff_frame(path: &Path, expected: Option<(usize, usize)>) -> Result<TiffFrame> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    decode_tiff(BufReader::new(file), path, expected)
}

/// [`read_tiff_frame`] from any reader; `path` names the source in messages.
pub fn decode_tiff<R: std::io::Read + Seek>(
    reader: R,
    path: &Path,
    expected: Option<(usize, usize)>,
) -> Result<TiffFrame> {
    let bad = |e: tiff::TiffError| Error::file(path, format!("not a readable TIFF: {e}"));
    let mut decoder = Decoder::new(reader).map_err(bad)?;
    let (cols, rows) = decoder.dimensions().map_err(bad)?;
    let (cols, rows) = (cols as usize, rows as usize);
    if let Some((want_cols, want_rows)) = expected {
        if (cols, rows) != (want_cols, want_rows) {
            return Err(Error::file(
                path,
                format!(
                    "frame is {cols} × {rows} pixels; the setup's detector is {want_cols} × {want_rows}"
                ),
            ));
        }
    }
    if cols as u64 * rows as u64 > MAX_TIFF_PIXELS {
        return Err(Error::file(
            path,
            format!(
                "TIFF declares {cols} × {rows} pixels, more than robct reads ({MAX_TIFF_PIXELS})"
            ),
        ));
    }
    let bits_per_sample = match decoder.colortype().map_err(bad)? {
        ColorType::Gray(bits) => bits,
        other => {
            return Err(Error::file(
                path,
                format!("expected a single-channel (grayscale) TIFF, found {other:?}"),
            ))
        }
    };
    // Room for the declared image and no more: a strip or tile that would decode beyond
    // it is an error, not an allocation.
    let bytes_per_sample = usize::from(bits_per_sample.div_ceil(8).max(1));
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (cols * rows * bytes_per_sample).max(1 << 16);
    limits.intermediate_buffer_size = limits.decoding_buffer_size;
    let mut decoder = decoder.with_limits(limits);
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
    if data.len() != cols * rows {
        return Err(Error::file(
            path,
            format!(
                "TIFF holds {} samples for {cols} × {rows} pixels (one channel expected)",
                data.len()
            ),
        ));
    }
    Ok(TiffFrame {
        image: Image { cols, rows, data },
        bits_per_sample,
    })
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

    /// A 16-bit TIFF header declaring `cols × rows` pixels in one strip of 32 bytes.
    fn bomb(cols: u32, rows: u32) -> Vec<u8> {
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

    #[test]
    fn a_header_declaring_a_huge_image_is_refused_before_decoding() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bomb.tif");
        std::fs::write(&p, bomb(1_000_000, 1_000_000)).unwrap();
        let err = read_tiff(&p).unwrap_err().to_string();
        assert!(
            err.contains("bomb.tif") && err.contains("1000000 × 1000000"),
            "{err}"
        );
        let err = read_tiff_frame(&p, Some((8, 4))).unwrap_err().to_string();
        assert!(err.contains("detector is 8 × 4"), "{err}");
        // The right size but too few bytes in the strip: an error, not a panic.
        std::fs::write(&p, bomb(64, 64)).unwrap();
        assert!(read_tiff_frame(&p, Some((64, 64))).is_err());
        std::fs::write(&p, bomb(4, 4)).unwrap();
        let frame = read_tiff_frame(&p, Some((4, 4))).unwrap();
        assert_eq!(frame.bits_per_sample, 16);
    }
}

//! Single-channel TIFF frames: read 8/16/32-bit unsigned and 32/64-bit float, uncompressed,
//! LZW or deflate; write 16-bit unsigned or 32-bit float.

use super::atomic_write;
use crate::error::{Error, Result};
use crate::geometry::Image;
use std::io::{BufReader, Seek, Write};
use std::path::Path;
use tiff::decoder::{Decoder, DecodingResult, Limits};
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

/// Samples of a baseline TIFF robct writes.
enum Samples<'a> {
    U16(&'a [u16]),
    F32(&'a [f32]),
}

/// One IFD entry: tag, TIFF type (3 SHORT, 4 LONG, 5 RATIONAL), count, value or offset.
type Entry = (u16, u16, u32, u32);

/// Strips of about 64 KiB, as baseline readers prefer to full-image strips.
const STRIP_BYTES: usize = 1 << 16;

/// Writes a clean baseline TIFF: little-endian, one grayscale sample per pixel,
/// uncompressed (so no Predictor tag), SampleFormat uint or IEEE float, and the pixel
/// pitch as XResolution/YResolution in pixels per centimetre (ResolutionUnit 3), or
/// 1/1 with ResolutionUnit 1 ("none") where the pitch is not known.
fn encode<W: Write>(
    path: &Path,
    mut writer: W,
    cols: usize,
    rows: usize,
    samples: Samples,
    pixel_mm: Option<[f64; 2]>,
) -> Result<()> {
    let (bits, format, bytes): (u16, u16, Vec<u8>) = match samples {
        Samples::U16(v) => (16, 1, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        Samples::F32(v) => (32, 3, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
    };
    let too_big = || Error::file(path, "image too large for a baseline TIFF (4 GiB)");
    let row_bytes = cols * usize::from(bits / 8);
    let rows_per_strip = (STRIP_BYTES / row_bytes.max(1)).clamp(1, rows.max(1));
    let strips = rows.div_ceil(rows_per_strip);
    let resolution = |pitch_mm: f64| -> (u32, u32) {
        // pixels per cm = 10 / pitch; the denominator keeps 1 nm of the pitch.
        let denominator = (pitch_mm * 1e6).round();
        if pitch_mm.is_finite() && denominator >= 1.0 && denominator < f64::from(u32::MAX) {
            (10_000_000, denominator as u32)
        } else {
            (1, 1)
        }
    };
    let (x_res, y_res, unit) = match pixel_mm {
        Some([du, dv]) if resolution(du) != (1, 1) && resolution(dv) != (1, 1) => {
            (resolution(du), resolution(dv), 3)
        }
        _ => ((1, 1), (1, 1), 1),
    };
    const ENTRIES: usize = 13;
    let ifd_bytes = 2 + ENTRIES * 12 + 4;
    // Layout: header, IFD, strip offsets, strip byte counts, two rationals, image data.
    let offsets_at = 8 + ifd_bytes;
    let counts_at = offsets_at + 4 * strips;
    let rationals_at = counts_at + 4 * strips;
    let data_at = rationals_at + 16;
    let u32_of = |v: usize| u32::try_from(v).map_err(|_| too_big());
    let strip_len = |k: usize| (rows_per_strip.min(rows - k * rows_per_strip)) * row_bytes;
    let (offsets_value, counts_value) = if strips == 1 {
        (u32_of(data_at)?, u32_of(strip_len(0))?)
    } else {
        (u32_of(offsets_at)?, u32_of(counts_at)?)
    };
    let entries: [Entry; ENTRIES] = [
        (256, 4, 1, u32_of(cols)?),
        (257, 4, 1, u32_of(rows)?),
        (258, 3, 1, u32::from(bits)),
        (259, 3, 1, 1),
        (262, 3, 1, 1),
        (273, 4, u32_of(strips)?, offsets_value),
        (277, 3, 1, 1),
        (278, 4, 1, u32_of(rows_per_strip)?),
        (279, 4, u32_of(strips)?, counts_value),
        (282, 5, 1, u32_of(rationals_at)?),
        (283, 5, 1, u32_of(rationals_at + 8)?),
        (296, 3, 1, unit),
        (339, 3, 1, u32::from(format)),
    ];
    u32_of(data_at + bytes.len())?;
    let mut head = Vec::with_capacity(data_at);
    head.extend_from_slice(b"II");
    head.extend_from_slice(&42u16.to_le_bytes());
    head.extend_from_slice(&8u32.to_le_bytes());
    head.extend_from_slice(&(ENTRIES as u16).to_le_bytes());
    for (tag, kind, count, value) in entries {
        head.extend_from_slice(&tag.to_le_bytes());
        head.extend_from_slice(&kind.to_le_bytes());
        head.extend_from_slice(&count.to_le_bytes());
        // A SHORT value sits in the first two bytes of the field (little-endian).
        head.extend_from_slice(&value.to_le_bytes());
    }
    head.extend_from_slice(&0u32.to_le_bytes()); // no next IFD
    let mut at = data_at;
    for k in 0..strips {
        head.extend_from_slice(&u32_of(at)?.to_le_bytes());
        at += strip_len(k);
    }
    for k in 0..strips {
        head.extend_from_slice(&u32_of(strip_len(k))?.to_le_bytes());
    }
    for (n, d) in [x_res, y_res] {
        head.extend_from_slice(&n.to_le_bytes());
        head.extend_from_slice(&d.to_le_bytes());
    }
    debug_assert_eq!(head.len(), data_at);
    let io = |e| Error::io(path, e);
    writer.write_all(&head).map_err(io)?;
    writer.write_all(&bytes).map_err(io)
}

fn as_u16(image: &Image) -> Vec<u16> {
    image
        .data
        .iter()
        .map(|&v| v.round().clamp(0.0, 65535.0) as u16)
        .collect()
}

/// Writes a 16-bit unsigned TIFF (values rounded and clamped to 0..=65535), atomically.
pub fn write_tiff_u16(path: &Path, image: &Image) -> Result<()> {
    write_frame_u16(path, image, None)
}

/// Writes a 16-bit unsigned TIFF frame whose resolution tags carry the detector pitch
/// `pixel_mm` = [du, dv] (as pixels per cm), atomically.
pub fn write_frame_u16(path: &Path, image: &Image, pixel_mm: Option<[f64; 2]>) -> Result<()> {
    let data = as_u16(image);
    atomic_write(path, |w| {
        encode(
            path,
            w,
            image.cols,
            image.rows,
            Samples::U16(&data),
            pixel_mm,
        )
    })
}

/// Writes a 32-bit float TIFF, atomically.
pub fn write_tiff_f32(path: &Path, image: &Image) -> Result<()> {
    atomic_write(path, |w| {
        encode(
            path,
            w,
            image.cols,
            image.rows,
            Samples::F32(&image.data),
            None,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiff::encoder::{colortype, Compression, TiffEncoder};
    use tiff::tags::Tag;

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

    #[test]
    fn frames_are_baseline_tiff_with_the_pitch_as_resolution() {
        let dir = tempfile::tempdir().unwrap();
        // Tall enough for several 64 KiB strips.
        let img = ramp(300, 130);
        let p = dir.path().join("frame.tif");
        write_frame_u16(&p, &img, Some([0.6, 0.15])).unwrap();
        assert_eq!(read_tiff(&p).unwrap(), img);
        let mut d = Decoder::new(std::fs::File::open(&p).unwrap()).unwrap();
        assert!(
            d.find_tag(Tag::Predictor).unwrap().is_none(),
            "Predictor tag written"
        );
        assert_eq!(d.get_tag_u32(Tag::Compression).unwrap(), 1);
        assert_eq!(d.get_tag_u32(Tag::ResolutionUnit).unwrap(), 3);
        let mut per_cm = |tag| match d.get_tag(tag).unwrap() {
            tiff::decoder::ifd::Value::Rational(n, den) => f64::from(n) / f64::from(den),
            other => panic!("{other:?}"),
        };
        assert!((per_cm(Tag::XResolution) - 10.0 / 0.6).abs() < 1e-9);
        assert!((per_cm(Tag::YResolution) - 10.0 / 0.15).abs() < 1e-9);
        assert!(d.get_tag_u32_vec(Tag::StripOffsets).unwrap().len() > 1);
        // Without a pitch: no unit, and floats keep their sample format.
        let f = dir.path().join("f.tif");
        write_tiff_f32(&f, &img).unwrap();
        let mut d = Decoder::new(std::fs::File::open(&f).unwrap()).unwrap();
        assert!(d.find_tag(Tag::Predictor).unwrap().is_none());
        assert_eq!(d.get_tag_u32(Tag::ResolutionUnit).unwrap(), 1);
        assert_eq!(d.get_tag_u32(Tag::SampleFormat).unwrap(), 3);
        assert_eq!(read_tiff(&f).unwrap(), img);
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
